//! The paper's convolutional autoencoder for one 24-cell tactile pad.
//!
//! A pad's 24 values are laid out as a 4 x 6 image: the only 2-D shape that
//! fits the paper's FC(36) code path, since a padded 3x3 convolution keeps
//! the size and the 2x2 max-pool halves it: (4/2) x (6/2) x 6 filters = 36.
//! Palm: the 24 cells in HandState order (rows 5-7-7-5, F3 side first)
//! fill the image row-major, so neighbouring cells stay mostly neighbours.
//! Finger: the 8 x 3 pad becomes 4 x 6 by putting row pairs side by side
//! (rows 2k and 2k+1 form image row k), which keeps each cell beside its
//! neighbours along and across the link.
//!
//! Layers: Conv(12) -> Conv(6) -> 2x2 max-pool -> FC(6) code -> FC(36) ->
//! 2x2 upsample -> ConvTranspose(6) -> ConvTranspose(12) ->
//! ConvTranspose(1); 3x3 kernels, stride 1, padded; ReLU between; dropout
//! 0.5 on the code path while training.

use candle_core::{DType, Device, Tensor};
use candle_nn::{linear, Init, Linear, Module, Optimizer, VarBuilder, VarMap};

use handful_core::msg::CELLS_PER_PAD;

use crate::mlp::{adam, copy_vars, seed_vars, BestWeights, DropoutMasks};

/// Which layout a pad's cells come in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PadKind {
    Palm,
    Finger,
}

/// The 4 x 6 image of a pad (row-major), see the module docs.
pub fn pad_image(kind: PadKind, cells: &[f64; CELLS_PER_PAD]) -> [f32; CELLS_PER_PAD] {
    let mut out = [0.0f32; CELLS_PER_PAD];
    match kind {
        PadKind::Palm => {
            for (o, c) in out.iter_mut().zip(cells) {
                *o = *c as f32;
            }
        }
        PadKind::Finger => {
            // Finger cell (row r, col c) = index 3r + c; image row r / 2,
            // column 3 (r % 2) + c.
            for r in 0..8 {
                for c in 0..3 {
                    out[(r / 2) * 6 + 3 * (r % 2) + c] = cells[3 * r + c] as f32;
                }
            }
        }
    }
    out
}

pub const CODE: usize = 6;

/// A 3x3, stride 1, padding 1 convolution (or transposed convolution) on
/// a fixed `h` x `w` grid. Trained as a direct convolution
/// ([`crate::padconv`]); for inference the whole layer is one
/// (c_in h w) x (c_out h w) matrix gathered from the kernel
/// ([`GridConv::freeze`], [`GridConv::dense`]). Weights are stored as
/// candle's conv2d (c_out, c_in, 3, 3) and conv_transpose2d (c_in, c_out,
/// 3, 3) store them, with the same names, and both forms equal theirs
/// (tested).
pub struct GridConv {
    weight: Tensor,
    bias: Tensor,
    /// For each entry of the layer matrix, the kernel element it takes
    /// (or the appended zero).
    gather: Tensor,
    c_in: usize,
    c_out: usize,
    cells: usize,
    transposed: bool,
    /// The layer matrix, once the weights are final ([`GridConv::freeze`]):
    /// inference then skips the gather.
    frozen: std::sync::OnceLock<Tensor>,
}

impl GridConv {
    /// A convolution (`transposed` false) or transposed convolution.
    pub fn new(
        vb: VarBuilder,
        c_in: usize,
        c_out: usize,
        (h, w): (usize, usize),
        transposed: bool,
    ) -> candle_core::Result<Self> {
        let shape = if transposed {
            (c_in, c_out, 3, 3)
        } else {
            (c_out, c_in, 3, 3)
        };
        let weight = vb.get_with_hints(shape, "weight", Init::Const(0.0))?;
        let bias = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
        let cells = h * w;
        let zero = (c_in * c_out * 9) as u32;
        let mut gather = Vec::with_capacity(c_in * cells * c_out * cells);
        for ci in 0..c_in {
            for i in 0..cells {
                let (iy, ix) = ((i / w) as isize, (i % w) as isize);
                for co in 0..c_out {
                    for o in 0..cells {
                        let (oy, ox) = ((o / w) as isize, (o % w) as isize);
                        // conv2d: input (oy + ky - 1); transposed: output (iy + ky - 1).
                        let (ky, kx) = if transposed {
                            (oy - iy + 1, ox - ix + 1)
                        } else {
                            (iy - oy + 1, ix - ox + 1)
                        };
                        gather.push(if (0..3).contains(&ky) && (0..3).contains(&kx) {
                            let (a, b) = if transposed { (ci, co) } else { (co, ci) };
                            (((a * if transposed { c_out } else { c_in } + b) * 3 + ky as usize)
                                * 3
                                + kx as usize) as u32
                        } else {
                            zero
                        });
                    }
                }
            }
        }
        let n = gather.len();
        Ok(GridConv {
            weight,
            bias,
            gather: Tensor::from_vec(gather, n, vb.device())?,
            c_in,
            c_out,
            cells,
            transposed,
            frozen: std::sync::OnceLock::new(),
        })
    }

    fn matrix(&self) -> candle_core::Result<Tensor> {
        let k = Tensor::cat(
            &[
                self.weight.flatten_all()?,
                Tensor::zeros(1, self.weight.dtype(), self.weight.device())?,
            ],
            0,
        )?;
        k.index_select(&self.gather, 0)?
            .reshape((self.c_in * self.cells, self.c_out * self.cells))
    }

    /// The layer as a plain matrix: (weights `out x in`, row-major, and
    /// bias per output), outputs channel-major (`c_out` x cells).
    pub fn dense(&self) -> candle_core::Result<(Vec<f32>, Vec<f32>, usize, usize)> {
        let m = match self.frozen.get() {
            Some(m) => m.clone(),
            None => self.matrix()?,
        };
        let m = m.to_vec2::<f32>()?;
        let (n_in, n_out) = (self.c_in * self.cells, self.c_out * self.cells);
        let mut w = vec![0.0f32; n_in * n_out];
        for (i, row) in m.iter().enumerate() {
            for (o, v) in row.iter().enumerate() {
                w[o * n_in + i] = *v;
            }
        }
        let bias = self.bias.to_vec1::<f32>()?;
        let b = (0..n_out).map(|o| bias[o / self.cells]).collect();
        Ok((w, b, n_in, n_out))
    }

    /// Computes the layer matrix once from the current weights and uses it
    /// from now on (for a trained or loaded model: later weight changes
    /// are not seen, and gradients no longer reach the weights).
    pub fn freeze(&self) -> candle_core::Result<()> {
        let m = self.matrix()?.detach();
        let _ = self.frozen.set(m);
        Ok(())
    }

    /// (batch, c_in, h, w) -> (batch, c_out, h, w): while training the
    /// direct convolution ([`crate::padconv`]), once frozen the layer
    /// matrix (one product, no gradients wanted).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        debug_assert_eq!((c, h * w), (self.c_in, self.cells));
        match self.frozen.get() {
            Some(m) => x
                .reshape((b, self.c_in * self.cells))?
                .matmul(m)?
                .reshape((b, self.c_out, h, w))?
                .broadcast_add(&self.bias.reshape((1, self.c_out, 1, 1))?),
            None => crate::padconv::pad_conv(x, &self.weight, &self.bias, self.transposed),
        }
    }
}

pub struct Autoencoder {
    conv1: GridConv,
    conv2: GridConv,
    code: Linear,
    expand: Linear,
    up1: GridConv,
    up2: GridConv,
    up3: GridConv,
    pub dropout: f32,
}

impl Autoencoder {
    pub fn new(vb: VarBuilder, dropout: f32) -> candle_core::Result<Self> {
        let g = (4, 6);
        Ok(Autoencoder {
            conv1: GridConv::new(vb.pp("conv1"), 1, 12, g, false)?,
            conv2: GridConv::new(vb.pp("conv2"), 12, 6, g, false)?,
            code: linear(36, CODE, vb.pp("code"))?,
            expand: linear(CODE, 36, vb.pp("expand"))?,
            up1: GridConv::new(vb.pp("up1"), 6, 6, g, true)?,
            up2: GridConv::new(vb.pp("up2"), 6, 12, g, true)?,
            up3: GridConv::new(vb.pp("up3"), 12, 1, g, true)?,
            dropout,
        })
    }

    /// The encoding half: the two convolutions and the code layer.
    pub fn encoder_layers(&self) -> (&GridConv, &GridConv, &Linear) {
        (&self.conv1, &self.conv2, &self.code)
    }

    /// Freezes every convolution (inference only from now on).
    pub fn freeze(&self) -> candle_core::Result<()> {
        for c in [&self.conv1, &self.conv2, &self.up1, &self.up2, &self.up3] {
            c.freeze()?;
        }
        Ok(())
    }

    /// Codes (batch, 6) of images (batch, 24).
    pub fn encode(
        &self,
        x: &Tensor,
        masks: Option<&mut DropoutMasks>,
    ) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let h = x.reshape((b, 1, 4, 6))?;
        let h = self.conv1.forward(&h)?.relu()?;
        let h = self.conv2.forward(&h)?.relu()?;
        let h = h.max_pool2d(2)?.reshape((b, 36))?;
        let h = match masks {
            Some(m) => m.apply(&h, self.dropout)?,
            None => h,
        };
        self.code.forward(&h)
    }

    /// Images (batch, 24) back from codes.
    pub fn decode(&self, code: &Tensor) -> candle_core::Result<Tensor> {
        let b = code.dim(0)?;
        let h = self.expand.forward(code)?.relu()?.reshape((b, 6, 2, 3))?;
        let h = h.upsample_nearest2d(4, 6)?;
        let h = self.up1.forward(&h)?.relu()?;
        let h = self.up2.forward(&h)?.relu()?;
        self.up3.forward(&h)?.reshape((b, CELLS_PER_PAD))
    }
}

/// A trained autoencoder and its reconstruction loss per epoch.
pub struct TrainedAutoencoder {
    pub varmap: VarMap,
    pub model: Autoencoder,
    pub losses: Vec<f32>,
    /// The validation images' loss after each epoch (empty without them).
    pub validation: Vec<f32>,
    /// The epoch with the lowest validation loss (None without images);
    /// its weights are the ones kept with `keep_best`.
    pub best_epoch: Option<usize>,
}

/// Trains on pad images (each 24 values, normalised) with MSE.
pub fn train_autoencoder(
    images: &[[f32; CELLS_PER_PAD]],
    epochs: usize,
    batch: usize,
    seed: u64,
) -> candle_core::Result<TrainedAutoencoder> {
    train_autoencoder_from(
        images,
        epochs,
        batch,
        seed,
        None,
        &[],
        false,
        &mut |_, _| {},
    )
}

/// [`train_autoencoder`] starting from `init`'s weights when given, scoring
/// each epoch by its reconstruction loss on `val` when it holds images
/// (the best epoch's weights kept when `keep_best`:
/// [`crate::mlp::BestWeights`]), calling `on_epoch(epoch, mean loss)`
/// after each epoch.
#[allow(clippy::too_many_arguments)]
pub fn train_autoencoder_from(
    images: &[[f32; CELLS_PER_PAD]],
    epochs: usize,
    batch: usize,
    seed: u64,
    init: Option<&VarMap>,
    val: &[[f32; CELLS_PER_PAD]],
    keep_best: bool,
    on_epoch: &mut dyn FnMut(usize, f32),
) -> candle_core::Result<TrainedAutoencoder> {
    if images.is_empty() {
        candle_core::bail!("no pad images to train on");
    }
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let model = Autoencoder::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), 0.5)?;
    seed_vars(&varmap, seed)?;
    if let Some(init) = init {
        copy_vars(init, &varmap)?;
    }
    let mut opt = adam(&varmap, 1e-3)?;
    let mut masks = DropoutMasks::new(seed);
    let val = if val.is_empty() {
        None
    } else {
        let flat: Vec<f32> = val.iter().flat_map(|i| i.iter().copied()).collect();
        Some(Tensor::from_vec(flat, (val.len(), CELLS_PER_PAD), &dev)?)
    };
    let mut best = BestWeights::new(keep_best);
    let mut losses = Vec::with_capacity(epochs);
    for epoch in 0..epochs {
        let (mut sum, mut n) = (0.0, 0);
        for chunk in images.chunks(batch.max(1)) {
            let flat: Vec<f32> = chunk.iter().flat_map(|i| i.iter().copied()).collect();
            let x = Tensor::from_vec(flat, (chunk.len(), CELLS_PER_PAD), &dev)?;
            let y = model.decode(&model.encode(&x, Some(&mut masks))?)?;
            let loss = candle_nn::loss::mse(&y, &x)?;
            opt.backward_step(&loss)?;
            sum += loss.to_scalar::<f32>()?;
            n += 1;
        }
        losses.push(sum / n as f32);
        if let Some(v) = &val {
            let loss = candle_nn::loss::mse(&model.decode(&model.encode(v, None)?)?, v)?;
            best.offer(epoch, loss.to_scalar::<f32>()?, &varmap)?;
        }
        on_epoch(epoch, sum / n as f32);
    }
    let (validation, best_epoch) = best.restore(&varmap)?;
    Ok(TrainedAutoencoder {
        varmap,
        model,
        losses,
        validation,
        best_epoch,
    })
}
