//! Our estimator's pieces: the closing-phase features and the calibration.

use handful_core::msg::HandState;
use handful_estimator::closing::*;

fn state(t_ms: u64, palm: f64, f1_inner: f64) -> HandState {
    let mut h = HandState {
        stamp_ns: t_ms * 1_000_000,
        ..Default::default()
    };
    h.tactile.palm[0] = palm;
    h.joints[1] = f1_inner;
    h
}

#[test]
fn a_trace_becomes_segment_means_peaks_and_duration() {
    let mut t = ClosingTrace::new();
    assert_eq!(t.features(), [0.0; CLOSING_FEATURES]);
    // 16 frames: palm load 0..15, F1 inner angle 0.1 per frame.
    for i in 0..16u64 {
        t.push(&state(i * 4, i as f64, 0.1 * i as f64));
    }
    let f = t.features();
    // Two frames per segment: palm means 0.5, 2.5, ..., F1 inner 0.05, ...
    for seg in 0..SEGMENTS {
        let palm = f[seg * 10];
        assert!(
            (palm - (2 * seg) as f32 - 0.5).abs() < 1e-5,
            "{seg}: {palm}"
        );
        let f1 = f[seg * 10 + 4];
        assert!(
            (f1 - 0.1 * (2 * seg) as f32 - 0.05).abs() < 1e-5,
            "{seg}: {f1}"
        );
    }
    assert_eq!(f[SEGMENTS * 10], 15.0, "palm peak");
    assert!(
        (f[CLOSING_FEATURES - 1] - 0.060).abs() < 1e-6,
        "duration 60 ms"
    );
}

#[test]
fn a_trace_shorter_than_the_segments_repeats_frames() {
    let mut t = ClosingTrace::new();
    for i in 0..3u64 {
        t.push(&state(i, 10.0 * (i + 1) as f64, 0.0));
    }
    let f = t.features();
    let palms: Vec<f32> = (0..SEGMENTS).map(|s| f[s * 10]).collect();
    assert_eq!(palms, [10.0, 10.0, 10.0, 20.0, 20.0, 20.0, 30.0, 30.0]);
}

#[test]
fn states_of_a_later_time_before_the_closing_are_dropped() {
    // A recording's trials need not be in time order: the trace of a trial
    // at 10 s that first took in states of one at 160 s keeps only its
    // own, as if it had seen only them.
    let mut mixed = ClosingTrace::new();
    let mut own = ClosingTrace::new();
    for i in 0..5u64 {
        mixed.push(&state(160_000 + i * 4, 99.0, 1.0));
    }
    for i in 0..12u64 {
        let h = state(10_000 + i * 4, i as f64, 0.1 * i as f64);
        mixed.push(&h);
        own.push(&h);
    }
    assert_eq!(mixed, own);
    assert_eq!(mixed.features(), own.features());
    assert!((own.features()[CLOSING_FEATURES - 1] - 0.044).abs() < 1e-6);
}

#[test]
fn the_temperature_is_recovered_from_overconfident_logits() {
    // Labels drawn from softmax(z); the model reports 3 z: T = 3 undoes it.
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let (mut logits, mut labels) = (Vec::new(), Vec::new());
    for _ in 0..4000 {
        let z: Vec<f32> = (0..5).map(|_| rng.random_range(-2.0f32..2.0)).collect();
        let e: Vec<f32> = z.iter().map(|v| v.exp()).collect();
        let s: f32 = e.iter().sum();
        let mut u = rng.random::<f32>() * s;
        let mut c = 4;
        for (k, v) in e.iter().enumerate() {
            if u < *v {
                c = k;
                break;
            }
            u -= v;
        }
        logits.push(z.iter().map(|v| 3.0 * v).collect());
        labels.push(c as u32);
    }
    let t = fit_temperature(&logits, &labels);
    assert!((t - 3.0).abs() < 0.3, "{t}");
}
