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

/// The paper grid's steps, degrees: spread, and each finger.
pub const PAPER_SPREAD_STEP: f64 = 20.0;
pub const PAPER_FINGER_STEP: f64 = 6.0;

/// The pre-shapes one paper-grid step or less from `shape` in every angle
/// (up to 80, `shape` itself not among them), as the grid spells them: F1
/// and F2 swapped when F1 would be the larger (the same grasp mirrored).
/// Not checked against the grid's range: a caller looks them up.
pub fn paper_neighbours(shape: PreShape) -> Vec<PreShape> {
    let steps = [
        PAPER_SPREAD_STEP,
        PAPER_FINGER_STEP,
        PAPER_FINGER_STEP,
        PAPER_FINGER_STEP,
    ];
    let mut out = Vec::with_capacity(80);
    for code in 0..81u32 {
        let mut n = shape;
        let mut moved = false;
        for (i, a) in n.iter_mut().enumerate() {
            let d = (code / 3u32.pow(i as u32)) % 3;
            *a += (d as f64 - 1.0) * steps[i];
            moved |= d != 1;
        }
        if !moved {
            continue;
        }
        if n[1] > n[2] {
            n.swap(1, 2);
        }
        if n != shape && !out.contains(&n) {
            out.push(n);
        }
    }
    out
}

impl Grid {
    pub fn pre_shapes(self) -> Vec<PreShape> {
        match self {
            Grid::Paper => {
                let fingers: Vec<f64> = (0..=10)
                    .map(|i| 30.0 + PAPER_FINGER_STEP * i as f64)
                    .collect();
                let mut out = Vec::new();
                for s in (0..=9).map(|i| PAPER_SPREAD_STEP * i as f64) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbours_are_one_step_away_and_spelled_as_the_grid() {
        let inner = paper_neighbours([80.0, 42.0, 60.0, 54.0]);
        assert_eq!(inner.len(), 80);
        for n in &inner {
            assert!((n[0] - 80.0).abs() <= PAPER_SPREAD_STEP);
            for (a, b) in n[1..].iter().zip([42.0, 60.0, 54.0]) {
                assert!((a - b).abs() <= PAPER_FINGER_STEP);
            }
        }
        // F1 = F2: a step of F1 up or F2 down is the same grasp mirrored,
        // spelled with F1 the smaller; the grid holds every one of them.
        let grid = Grid::Paper.pre_shapes();
        let edge = paper_neighbours([20.0, 48.0, 48.0, 60.0]);
        assert!(edge.iter().all(|n| n[1] <= n[2]));
        assert!(edge.iter().all(|n| grid.contains(n)), "{edge:?}");
        assert!(edge.len() < 80);
        assert!(!edge.contains(&[20.0, 48.0, 48.0, 60.0]));
        assert!(edge.contains(&[20.0, 42.0, 48.0, 60.0]));
        assert!(edge.contains(&[20.0, 48.0, 54.0, 60.0]));
    }
}
