//! Pre-grasp grids: which pre-shapes (spread, F1, F2, F3 in degrees) a
//! collection or a bridge run goes through.

use serde::{Deserialize, Serialize};

/// Which pre-grasps to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grid {
    /// The paper's: spread 0..180 deg in 20-deg steps, each finger 30..90
    /// deg in 6-deg steps, mirror duplicates (F1 and F2 swapped) removed.
    Paper,
    /// Nine pre-grasps for tests and demos.
    Quick,
}

impl std::str::FromStr for Grid {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(Grid::Paper),
            "quick" => Ok(Grid::Quick),
            _ => Err(format!("unknown grid {s:?} (known: paper, quick)")),
        }
    }
}

/// A pre-grasp of the grid, degrees: spread, F1, F2, F3.
pub type PreShape = [f64; 4];

impl Grid {
    pub fn pre_shapes(self) -> Vec<PreShape> {
        match self {
            Grid::Paper => {
                let fingers: Vec<f64> = (0..=10).map(|i| 30.0 + 6.0 * i as f64).collect();
                let mut out = Vec::new();
                for s in (0..=9).map(|i| 20.0 * i as f64) {
                    for &f1 in &fingers {
                        for &f2 in fingers.iter().filter(|f2| **f2 >= f1) {
                            for &f3 in &fingers {
                                out.push([s, f1, f2, f3]);
                            }
                        }
                    }
                }
                out
            }
            Grid::Quick => {
                let mut out = Vec::new();
                for s in [0.0, 60.0, 120.0] {
                    for f in [45.0, 60.0, 75.0] {
                        out.push([s, f, f, f]);
                    }
                }
                out
            }
        }
    }
}
