//! The trained ensemble's forward pass in plain Rust, one hand state at a
//! time. Why not candle here: its matrix products take another summation
//! order for one row than for many, so a frame estimated live (alone) and
//! the same frame re-estimated offline (in a batch) differed in the last
//! bits. Here every frame goes through the same loops whatever the batch,
//! so live and offline agree bit for bit; and one frame costs no tensor
//! allocations. Training stays in candle; this reads its weights (equal to
//! candle's outputs to float rounding, tested).

use candle_nn::Linear;

use handful_core::msg::{HandState, COUNT_CLASSES};

use crate::autoencoder::{Autoencoder, GridConv};
use crate::ensemble::{raw_inputs, Ensemble, Normaliser, PartOutputs};
use crate::mlp::Mlp;

/// A layer `y = W x + b`, `W` row-major `n_out x n_in`; a convolution's
/// matrix is mostly zeros (a 3 x 3 kernel on a 4 x 6 grid), so its rows
/// are kept as their nonzero entries only.
#[derive(Clone, Debug)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    /// Per output: (input index, weight) of the nonzero weights, in input
    /// order; when set, `w` is unused.
    sparse: Option<Vec<Vec<(u32, f32)>>>,
}

/// `Σ w x[i]` over a sparse row, in its order.
fn sparse_dot(row: &[(u32, f32)], x: &[f32]) -> f32 {
    let mut acc = 0.0f32;
    for &(i, w) in row {
        acc += w * x[i as usize];
    }
    acc
}

/// Running sums in [`dot`]: lane `k` takes elements `k, k + 32, ...`.
const LANES: usize = 32;

/// Adds the 32 lanes and the tail in one fixed order: lanes `k`, `k + 8`,
/// `k + 16`, `k + 24` pairwise into 8, those 8 pairwise, then the tail.
#[inline(always)]
fn reduce(l: &[f32; LANES], tail: f32) -> f32 {
    let s: [f32; 8] = std::array::from_fn(|k| (l[k] + l[8 + k]) + (l[16 + k] + l[24 + k]));
    ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + tail
}

/// `a . b` in a fixed order (multiply, then add; no fused multiply-add,
/// no reassociation), so [`dot_avx2`] gives exactly the same bits.
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            lanes[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    reduce(&lanes, tail)
}

/// [`dot_lanes`] with four AVX registers of eight lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let full = n / LANES * LANES;
    let mut acc = [_mm256_setzero_ps(); 4];
    let mut i = 0;
    while i < full {
        for (r, acc) in acc.iter_mut().enumerate() {
            // SAFETY: i + 8 * r + 8 <= full <= n, inside both slices.
            let x = unsafe { _mm256_loadu_ps(a.as_ptr().add(i + 8 * r)) };
            let y = unsafe { _mm256_loadu_ps(b.as_ptr().add(i + 8 * r)) };
            *acc = _mm256_add_ps(*acc, _mm256_mul_ps(x, y));
        }
        i += LANES;
    }
    let mut lanes = [0.0f32; LANES];
    for (r, acc) in acc.iter().enumerate() {
        // SAFETY: lanes holds 32 floats; 8 * r + 8 <= 32.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr().add(8 * r), *acc) };
    }
    let mut tail = 0.0f32;
    for k in full..n {
        tail += a[k] * b[k];
    }
    reduce(&lanes, tail)
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { dot_avx2(a, b) };
        }
    }
    dot_lanes(a, b)
}

impl Dense {
    fn from_linear(l: &Linear) -> candle_core::Result<Dense> {
        let w = l.weight().to_vec2::<f32>()?;
        let n_in = w.first().map_or(0, Vec::len);
        let b = match l.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => vec![0.0; w.len()],
        };
        Ok(Dense {
            w: w.into_iter().flatten().collect(),
            b,
            n_in,
            sparse: None,
        })
    }

    fn from_conv(c: &GridConv) -> candle_core::Result<Dense> {
        let (w, b, n_in, _) = c.dense()?;
        let sparse = w
            .chunks_exact(n_in)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, v)| **v != 0.0)
                    .map(|(i, v)| (i as u32, *v))
                    .collect()
            })
            .collect();
        Ok(Dense {
            w: Vec::new(),
            b,
            n_in,
            sparse: Some(sparse),
        })
    }

    /// The layer on each row of `xs`: output by output, each row in turn
    /// (a weight row stays in cache across the batch; every output of
    /// every row is the same [`dot`], whatever the batch).
    fn apply(&self, xs: &[Vec<f32>], relu: bool) -> Vec<Vec<f32>> {
        let mut ys = vec![vec![0.0f32; self.b.len()]; xs.len()];
        if let Some(rows) = &self.sparse {
            for (o, (b, row)) in self.b.iter().zip(rows).enumerate() {
                for (x, y) in xs.iter().zip(ys.iter_mut()) {
                    let v = b + sparse_dot(row, x);
                    y[o] = if relu { v.max(0.0) } else { v };
                }
            }
            return ys;
        }
        for (o, (b, row)) in self
            .b
            .iter()
            .zip(self.w.chunks_exact(self.n_in))
            .enumerate()
        {
            for (x, y) in xs.iter().zip(ys.iter_mut()) {
                debug_assert_eq!(x.len(), self.n_in);
                let v = b + dot(row, x);
                y[o] = if relu { v.max(0.0) } else { v };
            }
        }
        ys
    }
}

#[derive(Clone, Debug)]
struct Net(Vec<Dense>);

impl Net {
    fn from_mlp(m: &Mlp) -> candle_core::Result<Net> {
        Ok(Net(m
            .layers()
            .iter()
            .map(Dense::from_linear)
            .collect::<candle_core::Result<_>>()?))
    }

    fn apply(&self, xs: &[Vec<f32>]) -> Vec<Vec<f32>> {
        let last = self.0.len() - 1;
        let mut h = xs.to_vec();
        for (i, l) in self.0.iter().enumerate() {
            h = l.apply(&h, i < last);
        }
        h
    }
}

/// The encoding half of a pad autoencoder: conv 12, conv 6 (ReLU each),
/// 2x2 max-pool of the 4 x 6 grid, the 6-value code.
#[derive(Clone, Debug)]
struct Encoder {
    conv1: Dense,
    conv2: Dense,
    code: Dense,
}

impl Encoder {
    fn new(ae: &Autoencoder) -> candle_core::Result<Encoder> {
        let (c1, c2, code) = ae.encoder_layers();
        Ok(Encoder {
            conv1: Dense::from_conv(c1)?,
            conv2: Dense::from_conv(c2)?,
            code: Dense::from_linear(code)?,
        })
    }

    fn encode(&self, images: &[Vec<f32>]) -> Vec<Vec<f32>> {
        let h = self.conv1.apply(images, true);
        let h = self.conv2.apply(&h, true);
        // (6, 4, 6) -> (6, 2, 3), as candle's max_pool2d(2).
        let pooled: Vec<Vec<f32>> = h
            .iter()
            .map(|h| {
                let mut pooled = Vec::with_capacity(36);
                for c in 0..6 {
                    for py in 0..2 {
                        for px in 0..3 {
                            let at = |y: usize, x: usize| h[c * 24 + y * 6 + x];
                            let (y, x) = (2 * py, 2 * px);
                            pooled.push(
                                at(y, x)
                                    .max(at(y, x + 1))
                                    .max(at(y + 1, x))
                                    .max(at(y + 1, x + 1)),
                            );
                        }
                    }
                }
                pooled
            })
            .collect();
        self.code.apply(&pooled, false)
    }
}

fn softmax(logits: &[f32]) -> [f32; COUNT_CLASSES] {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|v| (v - m).exp()).collect();
    let z: f32 = e.iter().sum();
    std::array::from_fn(|k| e[k] / z)
}

/// An [`Ensemble`]'s inference, frame by frame.
#[derive(Clone, Debug)]
pub struct FrozenEnsemble {
    palm: Encoder,
    f3: Encoder,
    f12: Encoder,
    naive: Net,
    encoder: Net,
    regression: Net,
    raw_norm: Normaliser,
    coded_norm: Normaliser,
    pad_scale: f32,
}

impl FrozenEnsemble {
    pub fn new(e: &Ensemble) -> candle_core::Result<FrozenEnsemble> {
        Ok(FrozenEnsemble {
            palm: Encoder::new(&e.palm.model)?,
            f3: Encoder::new(&e.f3.model)?,
            f12: Encoder::new(&e.f12.model)?,
            naive: Net::from_mlp(&e.naive.1)?,
            encoder: Net::from_mlp(&e.encoder.1)?,
            regression: Net::from_mlp(&e.regression.1)?,
            raw_norm: e.raw_norm.clone(),
            coded_norm: e.coded_norm.clone(),
            pad_scale: e.pad_scale,
        })
    }

    /// The three members' outputs for one hand state.
    pub fn predict_one(&self, h: &HandState) -> PartOutputs {
        self.predict_parts(std::slice::from_ref(h))[0]
    }

    /// The three members' outputs for each hand state (the same bits as
    /// one at a time).
    pub fn predict_parts(&self, hands: &[HandState]) -> Vec<PartOutputs> {
        if hands.is_empty() {
            return Vec::new();
        }
        let raw: Vec<Vec<f32>> = hands
            .iter()
            .map(|h| self.raw_norm.apply(&raw_inputs(h)))
            .collect();
        let naive = self.naive.apply(&raw);
        let pads: Vec<[[f32; 24]; 4]> = hands
            .iter()
            .map(|h| crate::ensemble::pad_images(h, self.pad_scale))
            .collect();
        let pad = |k: usize| -> Vec<Vec<f32>> { pads.iter().map(|p| p[k].to_vec()).collect() };
        let (palm, f1, f2, f3) = (
            self.palm.encode(&pad(0)),
            self.f12.encode(&pad(1)),
            self.f12.encode(&pad(2)),
            self.f3.encode(&pad(3)),
        );
        let coded: Vec<Vec<f32>> = hands
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let mut v: Vec<f32> = h.joints.iter().map(|x| *x as f32).collect();
                for c in [&palm[i], &f1[i], &f2[i], &f3[i]] {
                    v.extend_from_slice(c);
                }
                v.extend(h.strain.iter().map(|x| *x as f32));
                self.coded_norm.apply(&v)
            })
            .collect();
        let encoder = self.encoder.apply(&coded);
        let regression = self.regression.apply(&coded);
        (0..hands.len())
            .map(|i| PartOutputs {
                naive: softmax(&naive[i]),
                encoder: softmax(&encoder[i]),
                regression: regression[i][0],
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;

    /// Hand states with tactile load, joints and strain spread like real
    /// ones (a fixed pseudo-random sequence).
    fn hands(n: usize) -> Vec<HandState> {
        let mut x = 0x9e37_79b9_u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 10_000) as f64 / 10_000.0
        };
        (0..n)
            .map(|i| {
                let mut h = HandState {
                    seq: i as u64,
                    ..HandState::default()
                };
                for j in 0..7 {
                    h.joints[j] = next() * 2.0;
                }
                for pad in [
                    &mut h.tactile.palm,
                    &mut h.tactile.f1,
                    &mut h.tactile.f2,
                    &mut h.tactile.f3,
                ] {
                    for c in pad.iter_mut() {
                        *c = if next() < 0.3 { next() * 4.0 } else { 0.0 };
                    }
                }
                for s in &mut h.strain {
                    *s = next() * 0.5;
                }
                h
            })
            .collect()
    }

    #[test]
    fn frame_by_frame_matches_candle_and_ignores_the_batch() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ball");
        let model = Model::open(&dir).unwrap();
        let hs = hands(64);
        let candle = model.ensemble.predict_parts(&hs).unwrap();
        let ours = model.infer.predict_parts(&hs);
        for (c, o) in candle.iter().zip(&ours) {
            for k in 0..COUNT_CLASSES {
                assert!((c.naive[k] - o.naive[k]).abs() < 1e-5, "{c:?} {o:?}");
                assert!((c.encoder[k] - o.encoder[k]).abs() < 1e-5, "{c:?} {o:?}");
            }
            assert!((c.regression - o.regression).abs() < 1e-4, "{c:?} {o:?}");
        }
        // The AVX2 and the plain dot products agree bit for bit (a live
        // estimator and a re-estimation on another CPU give the same).
        let (a, b): (Vec<f32>, Vec<f32>) = (0..300)
            .map(|i| {
                (
                    ((i * 37) % 101) as f32 * 0.013 - 0.6,
                    ((i * 53) % 97) as f32 * 0.021 - 1.0,
                )
            })
            .unzip();
        for n in [0, 7, 32, 34, 64, 106, 256, 300] {
            assert_eq!(
                dot(&a[..n], &b[..n]).to_bits(),
                dot_lanes(&a[..n], &b[..n]).to_bits(),
                "{n}"
            );
        }
        // One at a time or all together: the same bits.
        for (h, o) in hs.iter().zip(&ours) {
            assert_eq!(model.infer.predict_one(h), *o);
        }
    }
}
