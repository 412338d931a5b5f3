//! The residual MLP (docs/protocol.md §5): Linear → ReLU, then blocks of Linear → ReLU → Linear
//! with a skip and a ReLU, then a Linear to the 512-d feature. Weights are drawn from a seeded
//! ChaCha generator (PyTorch's default uniform ±1/√fan_in), so a seed fixes the model exactly.

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::Linear;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;

/// One layer's variables: weight (out × in) and bias (out).
struct Layer {
    weight: Var,
    bias: Var,
}

impl Layer {
    fn new(
        rng: &mut rand_chacha::ChaCha8Rng,
        inputs: usize,
        outputs: usize,
        scale: f32,
        device: &Device,
    ) -> candle_core::Result<Layer> {
        let bound = scale / (inputs as f32).sqrt();
        let weight: Vec<f32> = (0..inputs * outputs)
            .map(|_| rng.random_range(-bound..=bound))
            .collect();
        let bias: Vec<f32> = (0..outputs)
            .map(|_| rng.random_range(-bound..=bound))
            .collect();
        Ok(Layer {
            weight: Var::from_tensor(&Tensor::from_vec(weight, (outputs, inputs), device)?)?,
            bias: Var::from_tensor(&Tensor::from_vec(bias, outputs, device)?)?,
        })
    }

    fn linear(&self) -> Linear {
        Linear::new(
            self.weight.as_tensor().clone(),
            Some(self.bias.as_tensor().clone()),
        )
    }
}

/// The residual MLP.
pub struct ResidualMlp {
    input: Layer,
    blocks: Vec<(Layer, Layer)>,
    output: Layer,
}

impl ResidualMlp {
    /// A fresh model; `seed` fixes every weight.
    pub fn new(
        input_dim: usize,
        hidden: usize,
        num_blocks: usize,
        output_dim: usize,
        seed: u64,
    ) -> candle_core::Result<ResidualMlp> {
        let device = Device::Cpu;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let input = Layer::new(&mut rng, input_dim, hidden, 1.0, &device)?;
        let blocks = (0..num_blocks)
            .map(|_| {
                // The second layer of a block starts small so every block starts near identity.
                Ok((
                    Layer::new(&mut rng, hidden, hidden, 1.0, &device)?,
                    Layer::new(&mut rng, hidden, hidden, 0.1, &device)?,
                ))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let output = Layer::new(&mut rng, hidden, output_dim, 1.0, &device)?;
        Ok(ResidualMlp {
            input,
            blocks,
            output,
        })
    }

    /// Every trainable variable, for the optimizer.
    pub fn vars(&self) -> Vec<Var> {
        let mut vars = vec![self.input.weight.clone(), self.input.bias.clone()];
        for (a, b) in &self.blocks {
            vars.extend([
                a.weight.clone(),
                a.bias.clone(),
                b.weight.clone(),
                b.bias.clone(),
            ]);
        }
        vars.extend([self.output.weight.clone(), self.output.bias.clone()]);
        vars
    }

    /// Each layer's (weight, bias) in the order the input flows through them: the input layer,
    /// each block's two layers, the output layer.
    pub(crate) fn layer_vars(&self) -> Vec<(&Var, &Var)> {
        let mut layers = vec![(&self.input.weight, &self.input.bias)];
        for (a, b) in &self.blocks {
            layers.push((&a.weight, &a.bias));
            layers.push((&b.weight, &b.bias));
        }
        layers.push((&self.output.weight, &self.output.bias));
        layers
    }

    /// The variables by name (`input.weight`, `block0.a.bias`, …), for safetensors.
    pub fn named_tensors(&self, prefix: &str) -> BTreeMap<String, Tensor> {
        let mut named = BTreeMap::new();
        let mut put = |name: String, layer: &Layer| {
            named.insert(
                format!("{prefix}{name}.weight"),
                layer.weight.as_tensor().clone(),
            );
            named.insert(
                format!("{prefix}{name}.bias"),
                layer.bias.as_tensor().clone(),
            );
        };
        put("input".into(), &self.input);
        for (index, (a, b)) in self.blocks.iter().enumerate() {
            put(format!("block{index}.a"), a);
            put(format!("block{index}.b"), b);
        }
        put("output".into(), &self.output);
        named
    }

    /// f̂ = MLP(x) for a batch x (B × input_dim).
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = self.input.linear().forward(x)?.relu()?;
        for (a, b) in &self.blocks {
            let inner = b.linear().forward(&a.linear().forward(&h)?.relu()?)?;
            h = (h + inner)?.relu()?;
        }
        self.output.linear().forward(&h)
    }
}

/// Serializes named f32 tensors as safetensors bytes.
pub fn to_safetensors(named: &BTreeMap<String, Tensor>) -> candle_core::Result<Vec<u8>> {
    let mut buffers = Vec::with_capacity(named.len());
    for (name, tensor) in named {
        let values: Vec<f32> = tensor.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        buffers.push((name.clone(), tensor.dims().to_vec(), bytes));
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = buffers
        .iter()
        .map(|(name, shape, bytes)| {
            let view =
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                    .expect("shape and bytes agree");
            (name.clone(), view)
        })
        .collect();
    safetensors::tensor::serialize(views, None).map_err(|e| candle_core::Error::Msg(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seed_fixes_the_model_and_shapes_are_right() {
        let a = ResidualMlp::new(5, 8, 2, 4, 7).unwrap();
        let b = ResidualMlp::new(5, 8, 2, 4, 7).unwrap();
        let c = ResidualMlp::new(5, 8, 2, 4, 8).unwrap();
        let x = Tensor::from_vec(
            (0..15).map(|i| i as f32 / 10.0).collect::<Vec<_>>(),
            (3, 5),
            &Device::Cpu,
        )
        .unwrap();
        let ya: Vec<Vec<f32>> = a.forward(&x).unwrap().to_vec2().unwrap();
        let yb: Vec<Vec<f32>> = b.forward(&x).unwrap().to_vec2().unwrap();
        let yc: Vec<Vec<f32>> = c.forward(&x).unwrap().to_vec2().unwrap();
        assert_eq!(ya.len(), 3);
        assert_eq!(ya[0].len(), 4);
        assert_eq!(ya, yb);
        assert_ne!(ya, yc);
        assert_eq!(a.vars().len(), 2 + 2 * 4 + 2);
        let bytes = to_safetensors(&a.named_tensors("shared.")).unwrap();
        let loaded = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(
            loaded.tensor("shared.input.weight").unwrap().shape(),
            &[8, 5]
        );
    }
}
