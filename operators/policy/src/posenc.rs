//! Sinusoidal encodings (Vaswani et al. 2017): of token positions for the image tokens and of
//! c_noise for the noise token.

use tch::{Kind, Tensor};

/// `[N, dim]` encodings of the `N` (float) values in `x`: the first half sin, the second cos,
/// with frequencies 10000^(-2i/dim). `dim` must be even (an odd last column stays zero).
pub fn sinusoidal(x: &Tensor, dim: i64) -> Tensor {
    let half = dim / 2;
    let device = x.device();
    let freqs = (Tensor::arange(half, (Kind::Float, device))
        * (-(10000f64.ln()) / half.max(1) as f64))
        .exp();
    let args = x.to_kind(Kind::Float).unsqueeze(-1) * freqs.unsqueeze(0);
    let enc = Tensor::cat(&[args.sin(), args.cos()], -1);
    if dim % 2 == 1 {
        enc.pad([0, 1], "constant", Some(0.0))
    } else {
        enc
    }
}
