//! Sensor profiles: what turns the simulator's exact readings into what a
//! hand's electronics report (noise, per-cell offsets, 12-bit quantisation,
//! dead cells, encoder counts).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use handful_core::hand::Pad;
use handful_core::msg::{HandState, CELLS_PER_PAD};

use super::SimError;

/// Largest 12-bit tactile value, N/cm^2.
pub const TACTILE_MAX: f64 = 4095.0 / 256.0;
/// One tactile count, N/cm^2.
pub const TACTILE_STEP: f64 = 1.0 / 256.0;

/// Encoder counts per radian: inner 195,000 counts over 140 deg, outer
/// 78,000 over 48 deg, spread 36,000 over 180 deg.
pub fn counts_per_rad(joint: usize) -> f64 {
    match joint {
        0 => 36_000.0 / 180f64.to_radians(),
        j if j % 2 == 1 => 195_000.0 / 140f64.to_radians(),
        _ => 78_000.0 / 48f64.to_radians(),
    }
}

/// A named set of sensor imperfections.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorProfile {
    pub name: String,
    /// Standard deviation of each cell's noise, as a force on the cell, N.
    pub tactile_noise_n: f64,
    /// Each cell's constant offset is drawn once per hand from 0..this, N.
    pub tactile_offset_n: f64,
    /// Quantise to 1/256 N/cm^2 and clip to 12 bits.
    pub tactile_quantise: bool,
    /// Cells that always read 0.
    pub dead_cells: Vec<(Pad, usize)>,
    /// Strain gauge noise, N m.
    pub strain_noise: f64,
    /// Wrist force noise, N, and torque noise, N m.
    pub wrench_force_noise: f64,
    pub wrench_torque_noise: f64,
}

/// The sensor profile every command uses unless told otherwise.
pub const DEFAULT_PROFILE: &str = "ideal";

impl SensorProfile {
    /// Exact readings (joints still come in encoder counts).
    pub fn ideal() -> Self {
        SensorProfile {
            name: DEFAULT_PROFILE.into(),
            tactile_noise_n: 0.0,
            tactile_offset_n: 0.0,
            tactile_quantise: false,
            dead_cells: Vec::new(),
            strain_noise: 0.0,
            wrench_force_noise: 0.0,
            wrench_torque_noise: 0.0,
        }
    }

    /// Like the paper's real hand and arm: cell noise about one ping-pong
    /// ball's weight (0.026 N), offsets of the same size, 12-bit cells, two
    /// dead cells, and the UR5e's wrist sensor spread of about 4 N.
    pub fn bh8_real() -> Self {
        SensorProfile {
            name: "bh8-real".into(),
            tactile_noise_n: 0.02,
            tactile_offset_n: 0.03,
            tactile_quantise: true,
            dead_cells: vec![(Pad::Palm, 11), (Pad::F2, 20)],
            strain_noise: 0.01,
            wrench_force_noise: 2.0,
            wrench_torque_noise: 0.1,
        }
    }

    pub const NAMES: [&'static str; 2] = ["ideal", "bh8-real"];

    pub fn by_name(name: &str) -> Result<Self, SimError> {
        match name {
            "ideal" => Ok(Self::ideal()),
            "bh8-real" => Ok(Self::bh8_real()),
            other => Err(SimError::UnknownProfile(other.to_string())),
        }
    }
}

/// A profile applied to one hand: its offsets are fixed, its noise drawn
/// from a seeded stream, so the same seed gives the same readings.
pub struct SensorModel {
    pub profile: SensorProfile,
    offsets: [[f64; CELLS_PER_PAD]; 4],
    rng: ChaCha8Rng,
}

impl SensorModel {
    pub fn new(profile: SensorProfile, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5e75_0a11);
        let mut offsets = [[0.0; CELLS_PER_PAD]; 4];
        if profile.tactile_offset_n > 0.0 {
            for pad in offsets.iter_mut() {
                for v in pad.iter_mut() {
                    *v = rng.random_range(0.0..profile.tactile_offset_n);
                }
            }
        }
        SensorModel {
            profile,
            offsets,
            rng,
        }
    }

    fn normal(&mut self, sd: f64) -> f64 {
        if sd > 0.0 {
            Normal::new(0.0, sd).expect("sd > 0").sample(&mut self.rng)
        } else {
            0.0
        }
    }

    /// Applies the profile to an exact hand state, in place. `areas_cm2`
    /// gives each pad's cell areas for turning forces into pressures.
    pub fn apply_hand(&mut self, h: &mut HandState, areas_cm2: &[[f64; CELLS_PER_PAD]; 4]) {
        for (j, v) in h.joints.iter_mut().enumerate() {
            let c = counts_per_rad(j);
            *v = (*v * c).round() / c;
        }
        let p = self.profile.clone();
        for (k, pad) in Pad::ALL.iter().enumerate() {
            for i in 0..CELLS_PER_PAD {
                let noise = self.normal(p.tactile_noise_n);
                let values = match pad {
                    Pad::Palm => &mut h.tactile.palm,
                    Pad::F1 => &mut h.tactile.f1,
                    Pad::F2 => &mut h.tactile.f2,
                    Pad::F3 => &mut h.tactile.f3,
                };
                let mut v = values[i] + (self.offsets[k][i] + noise) / areas_cm2[k][i];
                if p.tactile_quantise {
                    v = ((v / TACTILE_STEP).round() * TACTILE_STEP).clamp(0.0, TACTILE_MAX);
                } else {
                    v = v.max(0.0);
                }
                if p.dead_cells.contains(&(*pad, i)) {
                    v = 0.0;
                }
                values[i] = v;
            }
        }
        for s in h.strain.iter_mut() {
            *s += self.normal(p.strain_noise);
        }
    }

    /// Applies the profile to a wrist wrench, in place.
    pub fn apply_wrench(&mut self, w: &mut [f64; 6]) {
        let (f, t) = (
            self.profile.wrench_force_noise,
            self.profile.wrench_torque_noise,
        );
        for (i, v) in w.iter_mut().enumerate() {
            *v += self.normal(if i < 3 { f } else { t });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn areas() -> [[f64; CELLS_PER_PAD]; 4] {
        [[1.0; CELLS_PER_PAD]; 4]
    }

    #[test]
    fn ideal_keeps_forces_and_rounds_joints_to_encoder_counts() {
        let mut m = SensorModel::new(SensorProfile::ideal(), 1);
        let mut h = HandState::default();
        h.tactile.f1[3] = 0.123456;
        h.joints[1] = 1.0;
        m.apply_hand(&mut h, &areas());
        assert_eq!(h.tactile.f1[3], 0.123456);
        let c = counts_per_rad(1);
        assert_eq!(h.joints[1], (1.0 * c).round() / c);
        assert!((h.joints[1] - 1.0).abs() < 1.0 / c);
    }

    #[test]
    fn bh8_real_quantises_clips_and_kills_cells() {
        let mut m = SensorModel::new(SensorProfile::bh8_real(), 1);
        let mut h = HandState::default();
        h.tactile.palm[11] = 5.0; // a dead cell
        h.tactile.f1[0] = 100.0; // beyond 12 bits
        h.tactile.f3[5] = 1.0;
        m.apply_hand(&mut h, &areas());
        assert_eq!(h.tactile.palm[11], 0.0);
        assert_eq!(h.tactile.f1[0], TACTILE_MAX);
        let counts = h.tactile.f3[5] / TACTILE_STEP;
        assert!((counts - counts.round()).abs() < 1e-9, "{counts}");
        // Zero force reads the cell's offset plus noise: not zero everywhere.
        let nonzero = h.tactile.f2.iter().filter(|v| **v > 0.0).count();
        assert!(nonzero > 12, "{nonzero}");
        assert!(h.tactile.f2.iter().all(|v| *v >= 0.0 && *v <= TACTILE_MAX));
    }

    #[test]
    fn the_same_seed_gives_the_same_noise() {
        let run = |seed| {
            let mut m = SensorModel::new(SensorProfile::bh8_real(), seed);
            let mut h = HandState::default();
            m.apply_hand(&mut h, &areas());
            let mut w = [0.0; 6];
            m.apply_wrench(&mut w);
            (h, w)
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn unknown_profiles_are_named() {
        let e = SensorProfile::by_name("bh8").unwrap_err().to_string();
        assert!(e.contains("\"bh8\"") && e.contains("bh8-real"), "{e}");
        for n in SensorProfile::NAMES {
            assert_eq!(SensorProfile::by_name(n).unwrap().name, n);
        }
    }
}
