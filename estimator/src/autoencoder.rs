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
use candle_nn::{
    conv2d, conv_transpose2d, linear, Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig,
    Linear, Module, Optimizer, VarBuilder, VarMap,
};

use handful_core::msg::CELLS_PER_PAD;

use crate::mlp::{adam, seed_vars, DropoutMasks};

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

pub struct Autoencoder {
    conv1: Conv2d,
    conv2: Conv2d,
    code: Linear,
    expand: Linear,
    up1: ConvTranspose2d,
    up2: ConvTranspose2d,
    up3: ConvTranspose2d,
    pub dropout: f32,
}

impl Autoencoder {
    pub fn new(vb: VarBuilder, dropout: f32) -> candle_core::Result<Self> {
        let c = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let t = ConvTranspose2dConfig {
            padding: 1,
            ..Default::default()
        };
        Ok(Autoencoder {
            conv1: conv2d(1, 12, 3, c, vb.pp("conv1"))?,
            conv2: conv2d(12, 6, 3, c, vb.pp("conv2"))?,
            code: linear(36, CODE, vb.pp("code"))?,
            expand: linear(CODE, 36, vb.pp("expand"))?,
            up1: conv_transpose2d(6, 6, 3, t, vb.pp("up1"))?,
            up2: conv_transpose2d(6, 12, 3, t, vb.pp("up2"))?,
            up3: conv_transpose2d(12, 1, 3, t, vb.pp("up3"))?,
            dropout,
        })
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
}

/// Trains on pad images (each 24 values, normalised) with MSE.
pub fn train_autoencoder(
    images: &[[f32; CELLS_PER_PAD]],
    epochs: usize,
    batch: usize,
    seed: u64,
) -> candle_core::Result<TrainedAutoencoder> {
    if images.is_empty() {
        candle_core::bail!("no pad images to train on");
    }
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let model = Autoencoder::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), 0.5)?;
    seed_vars(&varmap, seed)?;
    let mut opt = adam(&varmap, 1e-3)?;
    let mut masks = DropoutMasks::new(seed);
    let mut losses = Vec::with_capacity(epochs);
    for _ in 0..epochs {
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
    }
    Ok(TrainedAutoencoder {
        varmap,
        model,
        losses,
    })
}
