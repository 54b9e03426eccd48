//! The pad autoencoder: the 4 x 6 layout, the shapes, and that it learns.

use candle_core::{Device, Tensor};
use handful_estimator::autoencoder::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn finger_pads_fold_row_pairs_side_by_side() {
    let cells: [f64; 24] = std::array::from_fn(|i| i as f64);
    let img = pad_image(PadKind::Finger, &cells);
    // Image row 0: finger rows 0 and 1; row 3: finger rows 6 and 7.
    assert_eq!(&img[0..6], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(&img[18..24], &[18.0, 19.0, 20.0, 21.0, 22.0, 23.0]);
    let palm = pad_image(PadKind::Palm, &cells);
    assert_eq!(palm[7], 7.0);
    // Every cell appears once.
    let mut seen = img.to_vec();
    seen.sort_by(f32::total_cmp);
    assert_eq!(seen, (0..24).map(|i| i as f32).collect::<Vec<_>>());
}

/// Pads pressed by one or two round contacts.
fn blobs(n: usize, seed: u64) -> Vec<[f32; 24]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut img = [0.0f32; 24];
            for _ in 0..rng.random_range(1..=2) {
                let (r, c) = (rng.random_range(0..4) as f32, rng.random_range(0..6) as f32);
                let a: f32 = rng.random_range(0.5..1.5);
                for (i, v) in img.iter_mut().enumerate() {
                    let (y, x) = ((i / 6) as f32, (i % 6) as f32);
                    *v += a * (-((y - r).powi(2) + (x - c).powi(2))).exp();
                }
            }
            img
        })
        .collect()
}

#[test]
fn it_encodes_to_six_and_learns_to_reconstruct() {
    let train = blobs(300, 1);
    let a = train_autoencoder(&train, 30, 50, 3).unwrap();
    assert!(a.losses.last().unwrap() < &a.losses[0], "{:?}", a.losses);
    // Held out, dropout off: better than predicting the mean pad.
    let held = blobs(200, 4);
    let flat: Vec<f32> = held.iter().flat_map(|i| i.iter().copied()).collect();
    let hx = Tensor::from_vec(flat, (200, 24), &Device::Cpu).unwrap();
    let rec = a.model.decode(&a.model.encode(&hx, None).unwrap()).unwrap();
    let mse = candle_nn::loss::mse(&rec, &hx)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let mean: Vec<f32> = (0..24)
        .map(|k| train.iter().map(|i| i[k]).sum::<f32>() / train.len() as f32)
        .collect();
    let base = held
        .iter()
        .map(|i| {
            i.iter()
                .zip(&mean)
                .map(|(v, m)| (v - m).powi(2))
                .sum::<f32>()
                / 24.0
        })
        .sum::<f32>()
        / held.len() as f32;
    assert!(mse < 0.7 * base, "reconstruction {mse} vs mean-pad {base}");
    let test = blobs(8, 2);
    let flat: Vec<f32> = test.iter().flat_map(|i| i.iter().copied()).collect();
    let x = Tensor::from_vec(flat, (8, 24), &Device::Cpu).unwrap();
    let code = a.model.encode(&x, None).unwrap();
    assert_eq!(code.dims(), &[8, CODE]);
    assert_eq!(a.model.decode(&code).unwrap().dims(), &[8, 24]);
    let (c, d) = (
        train_autoencoder(&train[..100], 2, 50, 9).unwrap(),
        train_autoencoder(&train[..100], 2, 50, 9).unwrap(),
    );
    assert_eq!(c.losses, d.losses, "same seed, same training");
    assert!(train_autoencoder(&[], 1, 10, 1).is_err());
}

#[test]
fn grid_convolutions_equal_candles_convolutions() {
    use candle_nn::{Conv2dConfig, ConvTranspose2dConfig, VarBuilder, VarMap};
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (c_in, c_out) in [(1, 12), (12, 6), (6, 6), (6, 12), (12, 1)] {
        for transposed in [false, true] {
            let varmap = VarMap::new();
            let vb = VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &dev);
            let g = GridConv::new(vb, c_in, c_out, (4, 6), transposed).unwrap();
            let mut rand =
                |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
            // Random weights into the grid layer, the same into candle's.
            let data = varmap.data().lock().unwrap();
            let (w, b) = (&data["weight"], &data["bias"]);
            w.set(&Tensor::from_vec(rand(w.elem_count()), w.dims(), &dev).unwrap())
                .unwrap();
            b.set(&Tensor::from_vec(rand(c_out), c_out, &dev).unwrap())
                .unwrap();
            let x = Tensor::from_vec(rand(3 * c_in * 24), (3, c_in, 4, 6), &dev).unwrap();
            let ours = g.forward(&x).unwrap();
            let theirs = if transposed {
                let c = candle_nn::ConvTranspose2d::new(
                    w.as_tensor().clone(),
                    Some(b.as_tensor().clone()),
                    ConvTranspose2dConfig {
                        padding: 1,
                        ..Default::default()
                    },
                );
                candle_nn::Module::forward(&c, &x).unwrap()
            } else {
                let c = candle_nn::Conv2d::new(
                    w.as_tensor().clone(),
                    Some(b.as_tensor().clone()),
                    Conv2dConfig {
                        padding: 1,
                        ..Default::default()
                    },
                );
                candle_nn::Module::forward(&c, &x).unwrap()
            };
            assert_eq!(ours.dims(), theirs.dims());
            let diff = (ours - theirs)
                .unwrap()
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(
                diff < 1e-5,
                "{c_in}->{c_out} transposed {transposed}: {diff}"
            );
        }
    }
}
