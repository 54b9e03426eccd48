//! The trained ensemble's forward pass in plain Rust, one hand state at a
//! time. Why not candle here: its matrix products take another summation
//! order for one row than for many, so a frame estimated live (alone) and
//! the same frame re-estimated offline (in a batch) differed in the last
//! bits. Here every output of every frame is its own chain of fused
//! multiply-adds in a fixed order (`Dense`, `Conv3` below), whatever the
//! batch and whichever kernel runs it (AVX-512, AVX2 + FMA, plain), so live
//! and offline agree bit for bit; and one frame costs no tensor
//! allocations. Training stays in candle; this reads its weights (equal to
//! candle's outputs to float rounding, tested).

use candle_nn::Linear;

use handful_core::msg::{HandState, COUNT_CLASSES};

use crate::autoencoder::{Autoencoder, GridConv};
use crate::ensemble::{raw_inputs, Ensemble, Normaliser, PartOutputs};
use crate::mlp::Mlp;

/// Outputs summed side by side: four AVX2 registers of eight lanes, or
/// two AVX-512 registers of sixteen.
const GROUP: usize = 32;

/// A layer `y = W x + b`, summed output by output in input order:
/// `y[o] = b[o] + fma(W[o,i2], x[i2], fma(W[o,i1], x[i1], fma(W[o,i0],
/// x[i0], 0)))...`, each step a fused multiply-add (one rounding, the same
/// in hardware and in the C library's `fmaf`). Every output is
/// its own running sum, so it can be one lane of a vector register, of any
/// width, beside other outputs and other frames, and give the same bits:
/// one frame live and a thousand offline, with AVX-512, AVX2 or neither.
#[derive(Clone, Debug)]
struct Dense {
    /// `W` transposed: row `i` holds input `i`'s weight into each output,
    /// zero-padded to `n_pad` (a multiple of [`GROUP`]).
    wt: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_pad: usize,
    /// Per group of [`GROUP`] outputs: the inputs with a nonzero weight
    /// into any of them, in input order (a convolution's matrix is mostly
    /// zeros; a skipped input would only have added `+0.0` to each sum,
    /// which leaves a finite sum as it was).
    inputs: Vec<Vec<u32>>,
}

impl Dense {
    /// From `w`, row-major `n_out x n_in`.
    fn new(w: &[f32], b: Vec<f32>, n_in: usize) -> Dense {
        let n_out = b.len();
        debug_assert_eq!(w.len(), n_out * n_in);
        let n_pad = n_out.div_ceil(GROUP) * GROUP;
        let mut wt = vec![0.0f32; n_in * n_pad];
        for o in 0..n_out {
            for i in 0..n_in {
                wt[i * n_pad + o] = w[o * n_in + i];
            }
        }
        let inputs = (0..n_pad / GROUP)
            .map(|g| {
                (0..n_in)
                    .filter(|&i| {
                        wt[i * n_pad + g * GROUP..][..GROUP]
                            .iter()
                            .any(|v| *v != 0.0)
                    })
                    .map(|i| i as u32)
                    .collect()
            })
            .collect();
        Dense {
            wt,
            b,
            n_in,
            n_pad,
            inputs,
        }
    }

    fn from_linear(l: &Linear) -> candle_core::Result<Dense> {
        let w = l.weight().to_vec2::<f32>()?;
        let n_in = w.first().map_or(0, Vec::len);
        let b = match l.bias() {
            Some(b) => b.to_vec1::<f32>()?,
            None => vec![0.0; w.len()],
        };
        let w: Vec<f32> = w.into_iter().flatten().collect();
        Ok(Dense::new(&w, b, n_in))
    }

    fn from_conv(c: &GridConv) -> candle_core::Result<Dense> {
        let (w, b, n_in, _) = c.dense()?;
        Ok(Dense::new(&w, b, n_in))
    }

    fn n_out(&self) -> usize {
        self.b.len()
    }

    /// The layer on each frame of `xs` (frames of `n_in` values, one after
    /// another), its outputs the same way.
    fn apply(&self, xs: &[f32], relu: bool) -> Vec<f32> {
        assert_eq!(
            xs.len() % self.n_in.max(1),
            0,
            "whole frames of {} inputs",
            self.n_in
        );
        let frames = xs.len() / self.n_in.max(1);
        let mut sums = vec![0.0f32; frames * self.n_pad];
        self.sums(xs, &mut sums);
        let n_out = self.n_out();
        let mut ys = vec![0.0f32; frames * n_out];
        for (y, s) in ys
            .chunks_exact_mut(n_out)
            .zip(sums.chunks_exact(self.n_pad))
        {
            for ((y, s), b) in y.iter_mut().zip(s).zip(&self.b) {
                let v = b + s;
                *y = if relu { relu_of(v) } else { v };
            }
        }
        ys
    }

    /// Each frame's running sums (`n_pad` per frame) into `sums`.
    fn sums(&self, xs: &[f32], sums: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                unsafe { self.sums_avx512(xs, sums) };
                return;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                unsafe { self.sums_avx2(xs, sums) };
                return;
            }
        }
        self.sums_plain(xs, sums);
    }

    /// [`Dense::sums`] one float at a time: the reference order.
    fn sums_plain(&self, xs: &[f32], sums: &mut [f32]) {
        for (x, s) in xs
            .chunks_exact(self.n_in)
            .zip(sums.chunks_exact_mut(self.n_pad))
        {
            for (g, inputs) in self.inputs.iter().enumerate() {
                let s = &mut s[g * GROUP..][..GROUP];
                for &i in inputs {
                    let i = i as usize;
                    let w = &self.wt[i * self.n_pad + g * GROUP..][..GROUP];
                    for (s, w) in s.iter_mut().zip(w) {
                        *s = w.mul_add(x[i], *s);
                    }
                }
            }
        }
    }

    /// [`Dense::sums_plain`] with eight outputs per register, two frames at
    /// a time (each weight row loaded once for both).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn sums_avx2(&self, xs: &[f32], sums: &mut [f32]) {
        let frames = xs.len() / self.n_in.max(1);
        assert!(sums.len() >= frames * self.n_pad);
        // Group by group, so its weights stay in the first-level cache
        // while every frame goes by; two frames at a time share each
        // weight load. A lone frame (live) takes two groups at a time when
        // they read the same inputs, for eight running sums in flight.
        let mut g = 0;
        while g < self.inputs.len() {
            let inputs = &self.inputs[g];
            let twin = self.inputs.get(g + 1) == Some(inputs);
            let mut f = 0;
            while f < frames {
                let pair = f + 1 < frames;
                let at = f * self.n_pad + g * GROUP;
                // SAFETY: frames f (and f + 1 for a pair) are inside xs,
                // every listed input is < n_in, groups g (and g + 1 for a
                // twin) are inside a row of n_pad, and sums holds
                // frames * n_pad.
                unsafe {
                    let x = xs.as_ptr().add(f * self.n_in);
                    let to = sums.as_mut_ptr().add(at);
                    if pair {
                        let [[a], [b]] = group_avx2::<2, 1>(
                            &self.wt,
                            self.n_pad,
                            g,
                            inputs,
                            [x, x.add(self.n_in)],
                        );
                        store_avx2(&a, to);
                        store_avx2(&b, to.add(self.n_pad));
                    } else if twin {
                        let [[a, b]] = group_avx2::<1, 2>(&self.wt, self.n_pad, g, inputs, [x]);
                        store_avx2(&a, to);
                        store_avx2(&b, to.add(GROUP));
                    } else {
                        let [[a]] = group_avx2::<1, 1>(&self.wt, self.n_pad, g, inputs, [x]);
                        store_avx2(&a, to);
                    }
                }
                f += if pair { 2 } else { 1 };
            }
            // A lone frame did both twins at once; with pairs of frames
            // the second twin still waits.
            g += if twin && frames == 1 { 2 } else { 1 };
        }
    }
}

impl Dense {
    /// [`Dense::sums_plain`] with sixteen outputs per register, four frames
    /// at a time (a lone frame: one at a time, two groups when they read
    /// the same inputs).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn sums_avx512(&self, xs: &[f32], sums: &mut [f32]) {
        let frames = xs.len() / self.n_in.max(1);
        assert!(sums.len() >= frames * self.n_pad);
        let (n_in, n_pad) = (self.n_in, self.n_pad);
        let mut g = 0;
        while g < self.inputs.len() {
            let inputs = &self.inputs[g];
            let twin = frames == 1 && self.inputs.get(g + 1) == Some(inputs);
            let mut f = 0;
            while f < frames {
                let left = frames - f;
                // SAFETY: frames f..f + 4 (as many as are left) are inside
                // xs, every listed input is < n_in, groups g (and g + 1 for
                // a twin) are inside a row of n_pad, and sums holds
                // frames * n_pad.
                unsafe {
                    let x = |k: usize| xs.as_ptr().add((f + k) * n_in);
                    let base = sums.as_mut_ptr();
                    let to = |k: usize| base.add((f + k) * n_pad + g * GROUP);
                    let wt = &self.wt;
                    match left {
                        4.. => {
                            let a = group_avx512::<4, 1>(
                                wt,
                                n_pad,
                                g,
                                inputs,
                                [x(0), x(1), x(2), x(3)],
                            );
                            for (k, [a]) in a.iter().enumerate() {
                                store_avx512(a, to(k));
                            }
                        }
                        3 => {
                            let a = group_avx512::<3, 1>(wt, n_pad, g, inputs, [x(0), x(1), x(2)]);
                            for (k, [a]) in a.iter().enumerate() {
                                store_avx512(a, to(k));
                            }
                        }
                        2 => {
                            let a = group_avx512::<2, 1>(wt, n_pad, g, inputs, [x(0), x(1)]);
                            for (k, [a]) in a.iter().enumerate() {
                                store_avx512(a, to(k));
                            }
                        }
                        _ if twin => {
                            let [[a, b]] = group_avx512::<1, 2>(wt, n_pad, g, inputs, [x(0)]);
                            store_avx512(&a, to(0));
                            store_avx512(&b, to(0).add(GROUP));
                        }
                        _ => {
                            let [[a]] = group_avx512::<1, 1>(wt, n_pad, g, inputs, [x(0)]);
                            store_avx512(&a, to(0));
                        }
                    }
                }
                f += left.min(4);
            }
            g += if twin { 2 } else { 1 };
        }
    }
}

/// [`group_avx2`] in 16-lane registers.
///
/// # Safety
/// AVX-512F; as [`group_avx2`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn group_avx512<const T: usize, const G: usize>(
    wt: &[f32],
    n_pad: usize,
    g: usize,
    inputs: &[u32],
    xs: [*const f32; T],
) -> [[[std::arch::x86_64::__m512; 2]; G]; T] {
    use std::arch::x86_64::*;
    let mut acc = [[[_mm512_setzero_ps(); 2]; G]; T];
    for &i in inputs {
        let i = i as usize;
        debug_assert!(i * n_pad + (g + G) * GROUP <= wt.len());
        // SAFETY: as the function's contract.
        unsafe {
            let row = wt.as_ptr().add(i * n_pad + g * GROUP);
            let w: [[__m512; 2]; G] = std::array::from_fn(|k| {
                std::array::from_fn(|r| _mm512_loadu_ps(row.add(k * GROUP + 16 * r)))
            });
            for (acc, x) in acc.iter_mut().zip(xs) {
                let x = _mm512_set1_ps(*x.add(i));
                for (acc, w) in acc.iter_mut().zip(&w) {
                    for (a, w) in acc.iter_mut().zip(w) {
                        *a = _mm512_fmadd_ps(*w, x, *a);
                    }
                }
            }
        }
    }
    acc
}

/// Stores two 16-lane registers at `to`.
///
/// # Safety
/// AVX-512F; `to` has room for 32 floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn store_avx512(a: &[std::arch::x86_64::__m512; 2], to: *mut f32) {
    for (r, a) in a.iter().enumerate() {
        // SAFETY: as the function's contract.
        unsafe { std::arch::x86_64::_mm512_storeu_ps(to.add(16 * r), *a) };
    }
}

/// The running sums of groups `g..g + G` (32 outputs each) for `T`
/// frames, over the inputs the groups share.
///
/// # Safety
/// AVX2 and FMA; each `xs[t]` points at a frame with every listed input;
/// `wt` holds `n_pad` weights per listed input, `n_pad >= (g + G) * GROUP`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn group_avx2<const T: usize, const G: usize>(
    wt: &[f32],
    n_pad: usize,
    g: usize,
    inputs: &[u32],
    xs: [*const f32; T],
) -> [[[std::arch::x86_64::__m256; 4]; G]; T] {
    use std::arch::x86_64::*;
    let mut acc = [[[_mm256_setzero_ps(); 4]; G]; T];
    for &i in inputs {
        let i = i as usize;
        debug_assert!(i * n_pad + (g + G) * GROUP <= wt.len());
        // SAFETY: as the function's contract.
        unsafe {
            let row = wt.as_ptr().add(i * n_pad + g * GROUP);
            let w: [[__m256; 4]; G] = std::array::from_fn(|k| {
                std::array::from_fn(|r| _mm256_loadu_ps(row.add(k * GROUP + 8 * r)))
            });
            for (acc, x) in acc.iter_mut().zip(xs) {
                let x = _mm256_set1_ps(*x.add(i));
                for (acc, w) in acc.iter_mut().zip(&w) {
                    for (a, w) in acc.iter_mut().zip(w) {
                        *a = _mm256_fmadd_ps(*w, x, *a);
                    }
                }
            }
        }
    }
    acc
}

/// Stores four registers at `to`.
///
/// # Safety
/// AVX2; `to` has room for 32 floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn store_avx2(a: &[std::arch::x86_64::__m256; 4], to: *mut f32) {
    for (r, a) in a.iter().enumerate() {
        // SAFETY: as the function's contract.
        unsafe { std::arch::x86_64::_mm256_storeu_ps(to.add(8 * r), *a) };
    }
}

/// The pad grid: 4 rows of 6 cells (cell `y * 6 + x`).
const ROWS: usize = 4;
const COLS: usize = 6;
/// A row of the zero-bordered input plane, and the plane's length: the
/// output is computed on 4 rows of [`PITCH`] (the last two columns
/// thrown away), so that each kernel element reads one run of 32
/// consecutive inputs (starting at `dy * PITCH + dx`, at most 18).
const PITCH: usize = 8;
const PLANE: usize = 56;

/// A 3 x 3 convolution on the pad grid, padded, stride 1, summed as the
/// layer matrix would be ([`Dense`]): per output, over input channels,
/// then kernel rows, then kernel columns, one fused multiply-add each.
/// The zero border adds `+0.0` to a sum where the matrix has no entry,
/// which leaves a finite sum as it was: the same bits as the matrix
/// (tested), at half the multiply-adds and for every output channel at
/// once.
#[derive(Clone, Debug)]
struct Conv3 {
    c_in: usize,
    c_out: usize,
    /// `w[(c * c_in + ic) * 9 + dy * 3 + dx]`.
    w: Vec<f32>,
    bias: Vec<f32>,
}

impl Conv3 {
    /// The convolution whose layer matrix is `d` (`c_out` channels of the
    /// pad grid), if it is one: every entry checked.
    fn from_dense(d: &Dense) -> Option<Conv3> {
        let cells = ROWS * COLS;
        if !d.n_in.is_multiple_of(cells) || !d.n_out().is_multiple_of(cells) {
            return None;
        }
        let (c_in, c_out) = (d.n_in / cells, d.n_out() / cells);
        let entry = |o: usize, i: usize| d.wt[i * d.n_pad + o];
        // The kernel as an inner cell (1, 1) sees it.
        let mut w = vec![0.0f32; c_out * c_in * 9];
        for c in 0..c_out {
            for ic in 0..c_in {
                for k in 0..9 {
                    let (dy, dx) = (k / 3, k % 3);
                    w[(c * c_in + ic) * 9 + k] =
                        entry(c * cells + COLS + 1, ic * cells + dy * COLS + dx);
                }
            }
        }
        let mut bias = Vec::with_capacity(c_out);
        for c in 0..c_out {
            let b = d.b[c * cells];
            if d.b[c * cells..(c + 1) * cells]
                .iter()
                .any(|v| v.to_bits() != b.to_bits())
            {
                return None;
            }
            bias.push(b);
        }
        for c in 0..c_out {
            for (y, x) in (0..ROWS).flat_map(|y| (0..COLS).map(move |x| (y, x))) {
                for ic in 0..c_in {
                    for (iy, ix) in (0..ROWS).flat_map(|y| (0..COLS).map(move |x| (y, x))) {
                        let (dy, dx) = (iy + 1)
                            .checked_sub(y)
                            .zip((ix + 1).checked_sub(x))
                            .unwrap_or((9, 9));
                        let want = if dy < 3 && dx < 3 {
                            w[(c * c_in + ic) * 9 + dy * 3 + dx]
                        } else {
                            0.0
                        };
                        if entry(c * cells + y * COLS + x, ic * cells + iy * COLS + ix).to_bits()
                            != want.to_bits()
                        {
                            return None;
                        }
                    }
                }
            }
        }
        Some(Conv3 {
            c_in,
            c_out,
            w,
            bias,
        })
    }

    /// The layer on frames of `c_in` images laid end to end.
    fn apply(&self, xs: &[f32], relu: bool) -> Vec<f32> {
        let cells = ROWS * COLS;
        let frames = xs.len() / (self.c_in * cells);
        // The planes' borders are written once and stay zero.
        let mut planes = vec![0.0f32; self.c_in * PLANE];
        let mut ys = vec![0.0f32; frames * self.c_out * cells];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                unsafe { self.apply_avx512(xs, relu, &mut planes, &mut ys) };
                return ys;
            }
        }
        self.apply_plain(xs, relu, &mut planes, &mut ys);
        ys
    }

    /// [`Conv3::apply`] one float at a time: the reference order.
    fn apply_plain(&self, xs: &[f32], relu: bool, planes: &mut [f32], ys: &mut [f32]) {
        const N: usize = ROWS * PITCH;
        let cells = ROWS * COLS;
        let mut sums = [0.0f32; N];
        for (x, y) in xs
            .chunks_exact(self.c_in * cells)
            .zip(ys.chunks_exact_mut(self.c_out * cells))
        {
            for (plane, image) in planes.chunks_exact_mut(PLANE).zip(x.chunks_exact(cells)) {
                for (r, row) in image.chunks_exact(COLS).enumerate() {
                    plane[(r + 1) * PITCH + 1..][..COLS].copy_from_slice(row);
                }
            }
            for (c, y) in y.chunks_exact_mut(cells).enumerate() {
                sums.fill(0.0);
                for ic in 0..self.c_in {
                    let plane = &planes[ic * PLANE..][..PLANE];
                    for k in 0..9 {
                        let w = self.w[(c * self.c_in + ic) * 9 + k];
                        let run = &plane[(k / 3) * PITCH + k % 3..][..N];
                        for (s, x) in sums.iter_mut().zip(run) {
                            *s = w.mul_add(*x, *s);
                        }
                    }
                }
                for (r, y) in y.chunks_exact_mut(COLS).enumerate() {
                    for (y, s) in y.iter_mut().zip(&sums[r * PITCH..]) {
                        let v = self.bias[c] + s;
                        *y = if relu { relu_of(v) } else { v };
                    }
                }
            }
        }
    }

    /// [`Conv3::apply_plain`] with 16 lanes per register: two image rows
    /// per masked load into the planes, up to six output channels at a
    /// time sharing each load of the input, and two rows of outputs per
    /// masked store.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn apply_avx512(&self, xs: &[f32], relu: bool, planes: &mut [f32], ys: &mut [f32]) {
        use std::arch::x86_64::*;
        const BLOCK: usize = 6;
        // Two rows of six in sixteen lanes: plane columns 1..=6 and 9..=14.
        const INNER: __mmask16 = 0b0111_1110_0111_1110;
        // Two rows of eight sums: their first six columns.
        const FIRST_SIX: __mmask16 = 0b0011_1111_0011_1111;
        let cells = ROWS * COLS;
        let frames = xs.len() / (self.c_in * cells);
        assert!(planes.len() >= self.c_in * PLANE && ys.len() >= frames * self.c_out * cells);
        let zero = _mm512_setzero_ps();
        for f in 0..frames {
            // SAFETY: frame f's c_in images are inside xs; a plane row
            // pair (r + 1) * 8 .. + 16 ends at 48 <= PLANE.
            unsafe {
                let x = xs.as_ptr().add(f * self.c_in * cells);
                for ic in 0..self.c_in {
                    for r in [0, 2] {
                        let v = _mm512_maskz_expandloadu_ps(INNER, x.add(ic * cells + r * COLS));
                        _mm512_storeu_ps(planes.as_mut_ptr().add(ic * PLANE + (r + 1) * PITCH), v);
                    }
                }
            }
            let mut c0 = 0;
            while c0 < self.c_out {
                let block = BLOCK.min(self.c_out - c0);
                let mut acc = [[zero; 2]; BLOCK];
                for ic in 0..self.c_in {
                    for k in 0..9 {
                        // SAFETY: the run starts at most 18 into a plane
                        // of 56 and is 32 long.
                        let x = unsafe {
                            let run = planes.as_ptr().add(ic * PLANE + (k / 3) * PITCH + k % 3);
                            [_mm512_loadu_ps(run), _mm512_loadu_ps(run.add(16))]
                        };
                        for (b, acc) in acc.iter_mut().enumerate().take(block) {
                            let w = _mm512_set1_ps(self.w[((c0 + b) * self.c_in + ic) * 9 + k]);
                            acc[0] = _mm512_fmadd_ps(w, x[0], acc[0]);
                            acc[1] = _mm512_fmadd_ps(w, x[1], acc[1]);
                        }
                    }
                }
                for (b, acc) in acc.iter().enumerate().take(block) {
                    let c = c0 + b;
                    let bias = _mm512_set1_ps(self.bias[c]);
                    for (half, a) in acc.iter().enumerate() {
                        let v = _mm512_add_ps(bias, *a);
                        // max(v, +0) is +0 for v <= 0 and NaN: relu_of.
                        let v = if relu { _mm512_max_ps(v, zero) } else { v };
                        // SAFETY: channel c's rows 2 * half and 2 * half + 1
                        // are 12 floats inside frame f's outputs.
                        unsafe {
                            let to = ys
                                .as_mut_ptr()
                                .add((f * self.c_out + c) * cells + half * 2 * COLS);
                            _mm512_mask_compressstoreu_ps(to.cast(), FIRST_SIX, v);
                        }
                    }
                }
                c0 += block;
            }
        }
    }
}

/// ReLU: `v` when above zero, else `+0.0` (NaN included), one definition
/// for every path (the vector one is `max(v, +0)`, which gives the same).
fn relu_of(v: f32) -> f32 {
    if v > 0.0 {
        v
    } else {
        0.0
    }
}

/// A convolution as [`Conv3`] when its matrix is one, else as the matrix.
#[derive(Clone, Debug)]
enum ConvLayer {
    Direct(Conv3),
    Matrix(Dense),
}

impl ConvLayer {
    fn new(d: Dense) -> ConvLayer {
        match Conv3::from_dense(&d) {
            Some(c) => ConvLayer::Direct(c),
            None => ConvLayer::Matrix(d),
        }
    }

    fn apply(&self, xs: &[f32], relu: bool) -> Vec<f32> {
        match self {
            ConvLayer::Direct(c) => c.apply(xs, relu),
            ConvLayer::Matrix(d) => d.apply(xs, relu),
        }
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

    /// The net on frames of its input size laid end to end.
    fn apply(&self, xs: &[f32]) -> Vec<f32> {
        let last = self.0.len() - 1;
        let mut h = self.0[0].apply(xs, last > 0);
        for (i, l) in self.0.iter().enumerate().skip(1) {
            h = l.apply(&h, i < last);
        }
        h
    }

    fn n_out(&self) -> usize {
        self.0.last().map_or(0, Dense::n_out)
    }
}

/// The encoding half of a pad autoencoder: conv 12, conv 6 (ReLU each),
/// 2x2 max-pool of the 4 x 6 grid, the 6-value code.
#[derive(Clone, Debug)]
struct Encoder {
    conv1: ConvLayer,
    conv2: ConvLayer,
    code: Dense,
}

impl Encoder {
    fn new(ae: &Autoencoder) -> candle_core::Result<Encoder> {
        let (c1, c2, code) = ae.encoder_layers();
        Ok(Encoder {
            conv1: ConvLayer::new(Dense::from_conv(c1)?),
            conv2: ConvLayer::new(Dense::from_conv(c2)?),
            code: Dense::from_linear(code)?,
        })
    }

    /// The 6-value codes of 24-cell images laid end to end.
    fn encode(&self, images: &[f32]) -> Vec<f32> {
        let h = self.conv1.apply(images, true);
        let h = self.conv2.apply(&h, true);
        // (6, 4, 6) -> (6, 2, 3), as candle's max_pool2d(2).
        let mut pooled = Vec::with_capacity(h.len() / 4);
        for h in h.chunks_exact(144) {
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
        }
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
        let n = hands.len();
        let mut raw = Vec::with_capacity(n * 106);
        for h in hands {
            raw.extend(self.raw_norm.apply(&raw_inputs(h)));
        }
        let naive = self.naive.apply(&raw);
        // Each pad's images end to end; F1 and F2 share one encoder.
        let mut images = [
            Vec::with_capacity(n * 24),
            Vec::with_capacity(n * 48),
            Vec::with_capacity(n * 24),
        ];
        let pads: Vec<[[f32; 24]; 4]> = hands
            .iter()
            .map(|h| crate::ensemble::pad_images(h, self.pad_scale))
            .collect();
        for p in &pads {
            images[0].extend_from_slice(&p[0]);
            images[2].extend_from_slice(&p[3]);
        }
        for k in [1, 2] {
            for p in &pads {
                images[1].extend_from_slice(&p[k]);
            }
        }
        let palm = self.palm.encode(&images[0]);
        let f12 = self.f12.encode(&images[1]);
        let f3 = self.f3.encode(&images[2]);
        let (f1, f2) = f12.split_at(n * 6);
        let mut coded = Vec::with_capacity(n * 34);
        for (i, h) in hands.iter().enumerate() {
            let mut v: Vec<f32> = h.joints.iter().map(|x| *x as f32).collect();
            for c in [&palm, f1, f2, &f3] {
                v.extend_from_slice(&c[i * 6..][..6]);
            }
            v.extend(h.strain.iter().map(|x| *x as f32));
            coded.extend(self.coded_norm.apply(&v));
        }
        let encoder = self.encoder.apply(&coded);
        let regression = self.regression.apply(&coded);
        let (kn, ke, kr) = (
            self.naive.n_out(),
            self.encoder.n_out(),
            self.regression.n_out(),
        );
        (0..n)
            .map(|i| PartOutputs {
                naive: softmax(&naive[i * kn..][..kn]),
                encoder: softmax(&encoder[i * ke..][..ke]),
                regression: regression[i * kr],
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
    fn the_direct_convolutions_give_the_layer_matrix_bits() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ball");
        let model = Model::open(&dir).unwrap();
        let e = &model.ensemble;
        let mut v = 0x1234_5678_u64;
        let mut next = move || {
            v ^= v << 13;
            v ^= v >> 7;
            v ^= v << 17;
            (v % 20_001) as f32 / 10_000.0 - 1.0
        };
        for ae in [&e.palm.model, &e.f3.model, &e.f12.model] {
            let (c1, c2, _) = ae.encoder_layers();
            for layer in [c1, c2] {
                let d = Dense::from_conv(layer).unwrap();
                let conv = Conv3::from_dense(&d).expect("the pad convolutions are 3 x 3 ones");
                // Images with empty cells, as tactile pads have.
                let xs: Vec<f32> = (0..d.n_in * 5)
                    .map(|_| {
                        let x = next();
                        if x < 0.0 {
                            0.0
                        } else {
                            x * 2.0
                        }
                    })
                    .collect();
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                for relu in [false, true] {
                    assert_eq!(bits(&conv.apply(&xs, relu)), bits(&d.apply(&xs, relu)));
                }
                // The plain path gives the same (the dispatch above took
                // the vector one where the CPU has it).
                for relu in [false, true] {
                    let mut planes = vec![0.0; conv.c_in * PLANE];
                    let mut plain = vec![0.0; 5 * conv.c_out * 24];
                    conv.apply_plain(&xs, relu, &mut planes, &mut plain);
                    assert_eq!(bits(&plain), bits(&conv.apply(&xs, relu)));
                }
            }
            // A matrix that is no convolution stays a matrix.
            let mut d = Dense::from_conv(c1).unwrap();
            d.wt[23 * d.n_pad] = 0.5;
            assert!(Conv3::from_dense(&d).is_none());
            assert!(matches!(ConvLayer::new(d), ConvLayer::Matrix(_)));
        }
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
        // The vector and the plain sums agree bit for bit (a live
        // estimator and a re-estimation on another CPU give the same),
        // for any number of frames, on a dense layer and a sparse one.
        let mut v = 0x2545_f491_u64;
        let mut next = move || {
            v ^= v << 13;
            v ^= v >> 7;
            v ^= v << 17;
            (v % 20_001) as f32 / 10_000.0 - 1.0
        };
        for (n_in, n_out, zeros) in [(106, 256, 0.0), (34, 5, 0.0), (288, 144, 0.6), (7, 33, 0.3)] {
            let w: Vec<f32> = (0..n_in * n_out)
                .map(|_| {
                    let x = next();
                    if (x + 1.0) / 2.0 < zeros {
                        0.0
                    } else {
                        x
                    }
                })
                .collect();
            let layer = Dense::new(&w, (0..n_out).map(|_| next()).collect(), n_in);
            let xs: Vec<f32> = (0..n_in * 7).map(|_| next() * 3.0).collect();
            let mut plain = vec![0.0; 7 * layer.n_pad];
            layer.sums_plain(&xs, &mut plain);
            // Every kernel this CPU can run, whatever the frame count.
            type Kernel = fn(&Dense, &[f32], &mut [f32]);
            let mut kernels: Vec<(&str, Kernel)> = vec![("dispatch", Dense::sums)];
            #[cfg(target_arch = "x86_64")]
            {
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has AVX2 and FMA.
                    kernels.push(("avx2", |l, x, s| unsafe { l.sums_avx2(x, s) }));
                }
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F.
                    kernels.push(("avx512", |l, x, s| unsafe { l.sums_avx512(x, s) }));
                }
            }
            for (name, kernel) in &kernels {
                for frames in 1..=7 {
                    let mut fast = vec![0.0; frames * layer.n_pad];
                    kernel(&layer, &xs[..frames * n_in], &mut fast);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(
                        bits(&fast),
                        bits(&plain[..frames * layer.n_pad]),
                        "{name}: {n_in}x{n_out}, {frames} frames"
                    );
                }
            }
            // And the sums are the layer's: W x, to float rounding.
            for o in 0..n_out {
                let exact: f64 = (0..n_in)
                    .map(|i| w[o * n_in + i] as f64 * xs[i] as f64)
                    .sum();
                assert!(
                    (plain[o] as f64 - exact).abs() < 1e-3,
                    "{n_in}x{n_out} output {o}"
                );
            }
        }
        // One at a time or all together: the same bits.
        for (h, o) in hs.iter().zip(&ours) {
            assert_eq!(model.infer.predict_one(h), *o);
        }
    }
}
