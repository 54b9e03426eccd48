//! Training-time 3x3 convolutions (stride 1, padding 1) on the pads' small
//! images, as candle custom ops with their own backward passes.
//!
//! Why: on a 4 x 6 image candle's conv2d spends its time setting up
//! im2col, and a layer written as one gathered matrix product
//! ([`crate::autoencoder::GridConv`]'s inference form) does 2.7 times the
//! multiply-adds of the convolution (most of the matrix is zeros) and
//! scatters its weight gradient back through the gather. Here each image
//! is copied once into a zero-bordered plane, and every kernel tap is one
//! multiply-add of a whole shifted plane: a row of 32 lanes the compiler
//! vectorises.
//!
//! A transposed convolution with stride 1 and padding 1 is the convolution
//! with its kernel flipped and its channel roles swapped, so one forward
//! op serves both (its `transposed` flag picks how the stored weight is
//! read), and the input gradient of one kind is the forward of the other.
//! Every sum runs in a fixed order with fused multiply-adds, so a result
//! has the same bits whichever kernel the CPU runs (tested).

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

/// A 3x3 kernel's taps.
const TAPS: usize = 9;

/// The grid, and the zero-bordered plane each image is copied into.
#[derive(Clone, Copy, Debug)]
struct Grid {
    h: usize,
    w: usize,
}

impl Grid {
    fn new(h: usize, w: usize) -> Result<Grid> {
        let grid = Grid { h, w };
        if (h, w) != (4, 6) {
            candle_core::bail!("pad convolution: the 4 x 6 pad grid only, not {h} x {w}");
        }
        Ok(grid)
    }
    /// Row length of a plane: the image row and its two border cells.
    fn pitch(self) -> usize {
        self.w + 2
    }
    /// The plane with its border, and two cells more so that the last
    /// tap's shifted row stays inside.
    fn plane(self) -> usize {
        (self.h + 2) * self.pitch() + 2
    }
    fn cells(self) -> usize {
        self.h * self.w
    }
    /// Copies `n` images of `c` channels (contiguous `n x c x h x w`) into
    /// zero-bordered planes.
    fn planes(self, images: &[f32], n: usize, c: usize) -> Vec<f32> {
        let (pitch, plane, cells) = (self.pitch(), self.plane(), self.cells());
        let mut out = vec![0.0f32; n * c * plane];
        for (k, image) in images.chunks_exact(cells).take(n * c).enumerate() {
            let p = &mut out[k * plane..(k + 1) * plane];
            for (y, row) in image.chunks_exact(self.w).enumerate() {
                let at = (y + 1) * pitch + 1;
                p[at..at + self.w].copy_from_slice(row);
            }
        }
        out
    }
}

/// Kernel tap (`o`, `i`, `ky`, `kx`) of the convolution `out[o] += k *
/// in[i] shifted by (ky - 1, kx - 1)`, read from the stored weight.
#[derive(Clone, Copy, Debug)]
struct Kernel {
    transposed: bool,
    /// The stored weight's second dimension.
    dim1: usize,
}

impl Kernel {
    fn index(self, o: usize, i: usize, tap: usize) -> usize {
        if self.transposed {
            // conv_transpose2d stores (c_in, c_out, 3, 3), and output
            // (y, x) takes input (y - ky + 1, x - kx + 1): the flipped tap.
            (i * self.dim1 + o) * TAPS + (TAPS - 1 - tap)
        } else {
            (o * self.dim1 + i) * TAPS + tap
        }
    }
}

fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: pad convolutions are f32 only")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what}: pad convolutions need a contiguous tensor"),
    }
}

/// Lanes of a 4 x 6 grid's output row (4 rows of pitch 8): a fixed size,
/// so that an accumulator stays in registers.
const LANES: usize = 32;

/// The `LANES` cells from `at` of a plane.
#[inline(always)]
fn lanes_at(plane: &[f32], at: usize) -> &[f32; LANES] {
    plane[at..at + LANES].try_into().expect("LANES cells")
}

/// `acc[l] += k * row[l]` over every lane, in lane order.
#[inline(always)]
fn tap_into(acc: &mut [f32; LANES], row: &[f32; LANES], k: f32) {
    for (a, r) in acc.iter_mut().zip(row) {
        *a = k.mul_add(*r, *a);
    }
}

/// `acc[l] += a[l] * b[l]` over every lane.
#[inline(always)]
fn product_into(acc: &mut [f32; LANES], a: &[f32; LANES], b: &[f32; LANES]) {
    for ((s, x), y) in acc.iter_mut().zip(a).zip(b) {
        *s = x.mul_add(*y, *s);
    }
}

/// The forward pass: `n` images of `c_in` planes into `n x c_out x h x w`.
fn forward_body(
    grid: Grid,
    kernel: Kernel,
    weight: &[f32],
    planes: &[f32],
    (n, c_in, c_out): (usize, usize, usize),
) -> Vec<f32> {
    let (pitch, plane, cells) = (grid.pitch(), grid.plane(), grid.cells());
    let mut out = vec![0.0f32; n * c_out * cells];
    for b in 0..n {
        for o in 0..c_out {
            let mut acc = [0.0f32; LANES];
            for i in 0..c_in {
                let p = &planes[(b * c_in + i) * plane..(b * c_in + i + 1) * plane];
                for tap in 0..TAPS {
                    let shift = (tap / 3) * pitch + tap % 3;
                    tap_into(
                        &mut acc,
                        lanes_at(p, shift),
                        weight[kernel.index(o, i, tap)],
                    );
                }
            }
            let dst = &mut out[(b * c_out + o) * cells..(b * c_out + o + 1) * cells];
            for (y, row) in dst.chunks_exact_mut(grid.w).enumerate() {
                row.copy_from_slice(&acc[y * pitch..y * pitch + grid.w]);
            }
        }
    }
    out
}

/// The output gradients (`n x c x h x w`) in lane layout, zero in the
/// unused lanes.
fn grad_lanes(grid: Grid, grads: &[f32], n: usize, c: usize) -> Vec<f32> {
    let (pitch, cells) = (grid.pitch(), grid.cells());
    let mut g = vec![0.0f32; n * c * LANES];
    for (k, src) in grads.chunks_exact(cells).take(n * c).enumerate() {
        for (y, row) in src.chunks_exact(grid.w).enumerate() {
            let at = k * LANES + y * pitch;
            g[at..at + grid.w].copy_from_slice(row);
        }
    }
    g
}

/// The weight gradient: the sum over images and cells of each output
/// gradient cell (`g`, lane layout) times the input cell its tap reads,
/// stored as the weight.
fn weight_grad_body(
    grid: Grid,
    kernel: Kernel,
    planes: &[f32],
    g: &[f32],
    (n, c_in, c_out): (usize, usize, usize),
) -> Vec<f32> {
    let (pitch, plane) = (grid.pitch(), grid.plane());
    let mut out = vec![0.0f32; c_out * c_in * TAPS];
    for o in 0..c_out {
        for i in 0..c_in {
            // Per tap a row of lane sums over the images, added up last.
            let mut acc = [[0.0f32; LANES]; TAPS];
            for b in 0..n {
                let gb = lanes_at(g, (b * c_out + o) * LANES);
                let p = &planes[(b * c_in + i) * plane..(b * c_in + i + 1) * plane];
                for (tap, a) in acc.iter_mut().enumerate() {
                    product_into(a, gb, lanes_at(p, (tap / 3) * pitch + tap % 3));
                }
            }
            for (tap, a) in acc.iter().enumerate() {
                out[kernel.index(o, i, tap)] = a.iter().sum();
            }
        }
    }
    out
}

/// The same sums with AVX2 and FMA: a 32-lane row is four registers, and
/// each lane's fused multiply-adds run in the plain kernel's order.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Grid, Kernel, LANES, TAPS};
    use std::arch::x86_64::*;

    /// [`super::forward_body`].
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn forward(
        grid: Grid,
        kernel: Kernel,
        weight: &[f32],
        planes: &[f32],
        (n, c_in, c_out): (usize, usize, usize),
    ) -> Vec<f32> {
        let (pitch, plane, cells) = (grid.pitch(), grid.plane(), grid.cells());
        assert!(planes.len() >= n * c_in * plane);
        let mut out = vec![0.0f32; n * c_out * cells];
        let mut row = [0.0f32; LANES];
        for b in 0..n {
            for o in 0..c_out {
                let mut acc = [_mm256_setzero_ps(); 4];
                for i in 0..c_in {
                    // SAFETY: the plane is inside `planes` (asserted), and
                    // every tap's 32 lanes end inside the plane.
                    let p = planes.as_ptr().add((b * c_in + i) * plane);
                    for tap in 0..TAPS {
                        let k = _mm256_set1_ps(weight[kernel.index(o, i, tap)]);
                        let s = p.add((tap / 3) * pitch + tap % 3);
                        for (c, a) in acc.iter_mut().enumerate() {
                            *a = _mm256_fmadd_ps(k, _mm256_loadu_ps(s.add(8 * c)), *a);
                        }
                    }
                }
                for (c, a) in acc.iter().enumerate() {
                    _mm256_storeu_ps(row.as_mut_ptr().add(8 * c), *a);
                }
                let dst = &mut out[(b * c_out + o) * cells..(b * c_out + o + 1) * cells];
                for (y, r) in dst.chunks_exact_mut(grid.w).enumerate() {
                    r.copy_from_slice(&row[y * pitch..y * pitch + grid.w]);
                }
            }
        }
        out
    }

    /// [`super::weight_grad_body`], on the gradients already in lane
    /// layout (`g`, `n x c_out x LANES`).
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn weight_grad(
        grid: Grid,
        kernel: Kernel,
        planes: &[f32],
        g: &[f32],
        (n, c_in, c_out): (usize, usize, usize),
    ) -> Vec<f32> {
        let (pitch, plane) = (grid.pitch(), grid.plane());
        assert!(planes.len() >= n * c_in * plane && g.len() >= n * c_out * LANES);
        let mut out = vec![0.0f32; c_out * c_in * TAPS];
        let mut sums = [0.0f32; LANES];
        for o in 0..c_out {
            for i in 0..c_in {
                // One kernel row at a time: 3 taps x 4 registers of sums.
                for ky in 0..3 {
                    let mut acc = [[_mm256_setzero_ps(); 4]; 3];
                    for b in 0..n {
                        // SAFETY: inside `g` and `planes` (asserted); the
                        // taps' lanes end inside the plane.
                        let gp = g.as_ptr().add((b * c_out + o) * LANES);
                        let gv = [0, 1, 2, 3].map(|c| _mm256_loadu_ps(gp.add(8 * c)));
                        let p = planes.as_ptr().add((b * c_in + i) * plane + ky * pitch);
                        for (kx, a) in acc.iter_mut().enumerate() {
                            for c in 0..4 {
                                let x = _mm256_loadu_ps(p.add(kx + 8 * c));
                                a[c] = _mm256_fmadd_ps(gv[c], x, a[c]);
                            }
                        }
                    }
                    for (kx, a) in acc.iter().enumerate() {
                        for (c, v) in a.iter().enumerate() {
                            _mm256_storeu_ps(sums.as_mut_ptr().add(8 * c), *v);
                        }
                        out[kernel.index(o, i, ky * 3 + kx)] = sums.iter().sum();
                    }
                }
            }
        }
        out
    }
}

fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

fn forward(
    grid: Grid,
    kernel: Kernel,
    weight: &[f32],
    planes: &[f32],
    dims: (usize, usize, usize),
    fast: bool,
) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    if fast && has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { avx2::forward(grid, kernel, weight, planes, dims) };
    }
    let _ = fast;
    forward_body(grid, kernel, weight, planes, dims)
}

fn weight_grad(
    grid: Grid,
    kernel: Kernel,
    planes: &[f32],
    g: &[f32],
    dims: (usize, usize, usize),
    fast: bool,
) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    if fast && has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { avx2::weight_grad(grid, kernel, planes, g, dims) };
    }
    let _ = fast;
    weight_grad_body(grid, kernel, planes, g, dims)
}

/// `x` (n, c_in, h, w) convolved with `weight` into (n, c_out, h, w).
struct PadConv {
    transposed: bool,
    /// False: the plain kernel even where AVX2 is there (for the tests).
    fast: bool,
}

impl PadConv {
    /// (c_in, c_out) of `weight`'s shape for this kind.
    fn channels(&self, weight: &Layout) -> Result<(usize, usize)> {
        let (a, b, kh, kw) = weight.shape().dims4()?;
        if (kh, kw) != (3, 3) {
            candle_core::bail!("pad convolution: a 3x3 kernel, not {kh}x{kw}");
        }
        Ok(if self.transposed { (a, b) } else { (b, a) })
    }
}

impl PadConv {
    /// The convolution of `x` with `weight`, plus `bias` per output channel.
    fn run(
        &self,
        (xs, xl): (&CpuStorage, &Layout),
        (ws, wl): (&CpuStorage, &Layout),
        bias: Option<&[f32]>,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = xl.shape().dims4()?;
        let (c_in, c_out) = self.channels(wl)?;
        if c != c_in {
            candle_core::bail!("pad convolution: {c} input channels, the kernel takes {c_in}");
        }
        let grid = Grid::new(h, w)?;
        let x = contiguous(xs, xl, "pad convolution input")?;
        let weight = contiguous(ws, wl, "pad convolution weight")?;
        let kernel = Kernel {
            transposed: self.transposed,
            dim1: wl.shape().dims()[1],
        };
        let planes = grid.planes(x, n, c_in);
        let mut y = forward(grid, kernel, weight, &planes, (n, c_in, c_out), self.fast);
        if let Some(bias) = bias {
            if bias.len() != c_out {
                candle_core::bail!("pad convolution: {} biases for {c_out} outputs", bias.len());
            }
            for (k, image) in y.chunks_exact_mut(grid.cells()).enumerate() {
                let b = bias[k % c_out];
                image.iter_mut().for_each(|v| *v += b);
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((n, c_out, h, w))))
    }
}

/// Without a bias: the input gradient of the other kind.
impl CustomOp2 for PadConv {
    fn name(&self) -> &'static str {
        "pad-conv3x3"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.run((xs, xl), (ws, wl), None)
    }
}

/// The layer: (input, weight, bias), with its gradients.
impl CustomOp3 for PadConv {
    fn name(&self) -> &'static str {
        "pad-conv3x3-bias"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let bias = contiguous(bs, bl, "pad convolution bias")?;
        self.run((xs, xl), (ws, wl), Some(bias))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _y: &Tensor,
        grad_y: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad_y = grad_y.contiguous()?;
        let grad_x = grad_y.apply_op2_no_bwd(
            weight,
            &PadConv {
                transposed: !self.transposed,
                fast: self.fast,
            },
        )?;
        let grad_w = x.apply_op2_no_bwd(
            &grad_y,
            &PadConvWeightGrad {
                transposed: self.transposed,
                weight_shape: weight.shape().clone(),
                fast: self.fast,
            },
        )?;
        let grad_b = grad_y.apply_op1_no_bwd(&ChannelSums)?;
        Ok((Some(grad_x), Some(grad_w), Some(grad_b)))
    }
}

/// (n, c, h, w) -> (c): each channel's sum over images and cells, in
/// order (candle's own sum over dimensions 0, 2 and 3 walks the tensor
/// with strides and took as long as the convolutions).
struct ChannelSums;

impl CustomOp1 for ChannelSums {
    fn name(&self) -> &'static str {
        "channel-sums"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = l.shape().dims4()?;
        let v = contiguous(s, l, "channel sums")?;
        let mut sums = vec![0.0f32; c];
        for (k, image) in v.chunks_exact(h * w).take(n * c).enumerate() {
            sums[k % c] += image.iter().sum::<f32>();
        }
        Ok((CpuStorage::F32(sums), Shape::from(c)))
    }
}

/// The weight gradient of a [`PadConv`]: (input `x`, output gradient).
struct PadConvWeightGrad {
    transposed: bool,
    weight_shape: Shape,
    fast: bool,
}

impl CustomOp2 for PadConvWeightGrad {
    fn name(&self) -> &'static str {
        "pad-conv3x3-weight-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, c_in, h, w) = xl.shape().dims4()?;
        let (_, c_out, _, _) = gl.shape().dims4()?;
        let grid = Grid::new(h, w)?;
        let x = contiguous(xs, xl, "pad convolution input")?;
        let g = contiguous(gs, gl, "pad convolution gradient")?;
        let kernel = Kernel {
            transposed: self.transposed,
            dim1: self.weight_shape.dims()[1],
        };
        let planes = grid.planes(x, n, c_in);
        let g = grad_lanes(grid, g, n, c_out);
        let dw = weight_grad(grid, kernel, &planes, &g, (n, c_in, c_out), self.fast);
        Ok((CpuStorage::F32(dw), self.weight_shape.clone()))
    }
}

/// A 3x3, stride 1, padding 1 convolution of `x` (n, c_in, h, w) plus a
/// bias per output channel: `weight` as candle's conv2d stores it (c_out,
/// c_in, 3, 3), or with `transposed` as conv_transpose2d does (c_in, c_out,
/// 3, 3).
pub fn pad_conv(x: &Tensor, weight: &Tensor, bias: &Tensor, transposed: bool) -> Result<Tensor> {
    pad_conv_with(x, weight, bias, transposed, true)
}

fn pad_conv_with(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    transposed: bool,
    fast: bool,
) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        PadConv { transposed, fast },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|k| {
                let v = (k as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8;
                (v % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    fn close(a: &Tensor, b: &Tensor) -> f32 {
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The forward pass and every gradient against candle's own conv2d
    /// and conv_transpose2d with a broadcast bias, on the autoencoder's
    /// layer shapes.
    #[test]
    fn pad_convolutions_and_their_gradients_match_candles() {
        let dev = Device::Cpu;
        for (c_in, c_out, transposed) in [
            (1, 12, false),
            (12, 6, false),
            (6, 6, true),
            (6, 12, true),
            (12, 1, true),
        ] {
            let n = 7;
            let x = Var::from_vec(values(n * c_in * 24, 1), (n, c_in, 4, 6), &dev).unwrap();
            let shape = if transposed {
                (c_in, c_out, 3, 3)
            } else {
                (c_out, c_in, 3, 3)
            };
            let w = Var::from_vec(values(c_in * c_out * 9, 2), shape, &dev).unwrap();
            let b = Var::from_vec(values(c_out, 6), c_out, &dev).unwrap();
            // A loss that weighs every output cell differently.
            let weights =
                Tensor::from_vec(values(n * c_out * 24, 3), (n, c_out, 4, 6), &dev).unwrap();
            let ours = pad_conv(&x, &w, &b, transposed).unwrap();
            let theirs = if transposed {
                x.conv_transpose2d(&w, 1, 0, 1, 1).unwrap()
            } else {
                x.conv2d(&w, 1, 1, 1, 1).unwrap()
            }
            .broadcast_add(&b.reshape((1, c_out, 1, 1)).unwrap())
            .unwrap();
            assert!(close(&ours, &theirs) < 1e-5, "{c_in}->{c_out} {transposed}");
            let g_ours = (ours * &weights)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let g_theirs = (theirs * &weights)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for v in [&x, &w, &b] {
                let (a, b) = (g_ours.get(v).unwrap(), g_theirs.get(v).unwrap());
                assert!(close(a, b) < 1e-4, "gradient {c_in}->{c_out} {transposed}");
            }
        }
    }

    /// The vectorised kernels give the plain one's bits.
    #[test]
    fn every_kernel_gives_the_same_bits() {
        let dev = Device::Cpu;
        for transposed in [false, true] {
            let x = Var::from_vec(values(5 * 12 * 24, 4), (5, 12, 4, 6), &dev).unwrap();
            let shape = if transposed {
                (12, 6, 3, 3)
            } else {
                (6, 12, 3, 3)
            };
            let w = Var::from_vec(values(12 * 6 * 9, 5), shape, &dev).unwrap();
            let b = Var::from_vec(values(6, 7), 6, &dev).unwrap();
            let run = |fast: bool| {
                let y = pad_conv_with(&x, &w, &b, transposed, fast).unwrap();
                let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                let bits = |t: &Tensor| -> Vec<u32> {
                    t.flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                        .iter()
                        .map(|v| v.to_bits())
                        .collect()
                };
                (bits(&y), bits(g.get(&x).unwrap()), bits(g.get(&w).unwrap()))
            };
            assert_eq!(run(true), run(false), "transposed {transposed}");
        }
    }

    #[test]
    fn a_kernel_not_3x3_a_channel_mismatch_or_another_grid_is_refused() {
        let dev = Device::Cpu;
        let z = |s: &[usize]| Tensor::zeros(s, candle_core::DType::F32, &dev).unwrap();
        let (x, b) = (z(&[2, 3, 4, 6]), z(&[4]));
        let e = pad_conv(&x, &z(&[4, 3, 5, 5]), &b, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("3x3"), "{e}");
        let e = pad_conv(&x, &z(&[4, 2, 3, 3]), &b, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("3 input channels"), "{e}");
        let e = pad_conv(&z(&[2, 3, 5, 5]), &z(&[4, 3, 3, 3]), &b, false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 x 6 pad grid only, not 5 x 5"), "{e}");
        let e = pad_conv(&x, &z(&[4, 3, 3, 3]), &z(&[5]), false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("5 biases for 4 outputs"), "{e}");
    }
}
