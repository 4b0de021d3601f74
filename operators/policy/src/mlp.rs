//! A plain MLP (Linear -> GELU -> ... -> Linear), used by the VAE, the router, the noise
//! embedding and the action projection.

use tch::{Tensor, nn, nn::Module};

/// `hidden_layers` hidden Linear+GELU layers of width `hidden`, then a linear output layer.
/// Sub-paths: `p / "l0"`, `p / "l1"`, ..., the output layer last.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
}

impl Mlp {
    /// Builds the MLP under `p`.
    pub fn new(p: &nn::Path, input: i64, hidden: i64, output: i64, hidden_layers: i64) -> Self {
        let mut layers = Vec::new();
        let mut d = input;
        for i in 0..hidden_layers {
            layers.push(nn::linear(
                p / format!("l{i}"),
                d,
                hidden,
                Default::default(),
            ));
            d = hidden;
        }
        layers.push(nn::linear(
            p / format!("l{hidden_layers}"),
            d,
            output,
            Default::default(),
        ));
        Mlp { layers }
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = xs.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h);
            if i < last {
                h = h.gelu("none");
            }
        }
        h
    }
}
