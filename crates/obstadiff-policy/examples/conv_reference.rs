//! burn-flex's strided Conv1d (the U-Net's downsample), ConvTranspose1d (its upsample, PyTorch
//! weight layout `[in, out, k]`) and Mish against naive loops; measured: max error 2.4e-7.
//!
//! `cargo run --release -p obstadiff-policy --example conv_reference`
use burn::nn::PaddingConfig1d;
use burn::nn::conv::{Conv1dConfig, ConvTranspose1dConfig};
use burn::tensor::activation::mish;
use burn::tensor::{Device, Distribution, Tensor};

fn v<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec().unwrap()
}

fn main() {
    let d = Device::flex();
    let (b, c, t) = (2, 6, 8);
    let x = Tensor::<3>::random([b, c, t], Distribution::Normal(0.0, 1.0), &d);
    let xs = v(x.clone());
    // Downsample: Conv1d(c, c, 3, stride 2, pad 1).
    let conv = Conv1dConfig::new(c, c, 3)
        .with_stride(2)
        .with_padding(PaddingConfig1d::Explicit(1, 1))
        .init(&d);
    let w = v(conv.weight.val());
    let bias = v(conv.bias.clone().unwrap().val());
    let y = v(conv.forward(x.clone()));
    let to = t / 2;
    let mut err = 0.0f32;
    for bi in 0..b {
        for o in 0..c {
            for i in 0..to {
                let mut s = bias[o];
                for ci in 0..c {
                    for k in 0..3 {
                        let p = (2 * i + k) as isize - 1;
                        if p >= 0 && (p as usize) < t {
                            s += w[(o * c + ci) * 3 + k] * xs[(bi * c + ci) * t + p as usize];
                        }
                    }
                }
                err = err.max((s - y[(bi * c + o) * to + i]).abs());
            }
        }
    }
    println!("strided conv1d max error {err:e}");
    // Upsample: ConvTranspose1d(c, c, 4, stride 2, pad 1); PyTorch weight [in, out, k]:
    // y[o, j] = b[o] + Σ_ci Σ_i x[ci, i] w[ci, o, k] where j = 2i + k − 1.
    let up = ConvTranspose1dConfig::new([c, c], 4)
        .with_stride(2)
        .with_padding(1)
        .init(&d);
    let w = v(up.weight.val());
    println!("conv_transpose weight dims {:?}", up.weight.val().dims());
    let bias = v(up.bias.clone().unwrap().val());
    let y = v(up.forward(x.clone()));
    let tu = 2 * t;
    let mut want = vec![0.0f32; b * c * tu];
    for bi in 0..b {
        for o in 0..c {
            for j in 0..tu {
                want[(bi * c + o) * tu + j] = bias[o];
            }
            for ci in 0..c {
                for i in 0..t {
                    for k in 0..4 {
                        let j = (2 * i + k) as isize - 1;
                        if j >= 0 && (j as usize) < tu {
                            want[(bi * c + o) * tu + j as usize] +=
                                xs[(bi * c + ci) * t + i] * w[(ci * c + o) * 4 + k];
                        }
                    }
                }
            }
        }
    }
    let err = y
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    println!(
        "conv_transpose1d max error {err:e} (len {} vs {})",
        y.len(),
        want.len()
    );
    let m = v(mish(x));
    let err = m
        .iter()
        .zip(&xs)
        .map(|(m, &x)| (m - x * ((1.0 + x.exp()).ln()).tanh()).abs())
        .fold(0.0, f32::max);
    println!("mish max error {err:e}");
}
