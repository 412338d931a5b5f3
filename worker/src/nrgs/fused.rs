//! The training step of the residual MLP written out by hand for its fixed architecture: the
//! forward pass, the backward pass and AdamW over flat `f32` buffers that are allocated once
//! and reused across steps, with the `gemm` crate's kernels (the ones candle's CPU matmul
//! calls) for the products and one fused pass for each bias + ReLU and its mask.
//!
//! Composed from candle's tensor ops, a step spent more than half its time outside the
//! matmuls (element-wise passes, bias broadcasts, gradient buffers zeroed and allocated per
//! step); see `cargo bench -p nrgs-worker --bench regularize`. Candle stays the model (its
//! variables hold the weights before and after training, and write the safetensors file), and
//! candle's autograd stays the reference this path is tested against (`tests` below, and
//! [`super::train::Engine::Autograd`]).
//!
//! **Chunks.** A batch is cut into chunks of [`CHUNK_ROWS`] rows. Each chunk's forward and
//! backward pass runs on one thread with single-threaded products, and the chunks' gradients
//! are summed in chunk order. So the weights a seed gives do not depend on the number of
//! threads, and two threads share even the default batch of 1024 without synchronising inside
//! a product.

use super::loss::{sample_term, sample_term_gradient};
use super::model::ResidualMlp;
use super::train::{Sample, TrainingSet};
use candle_core::{Device, Tensor};
use rayon::prelude::*;

/// Rows per chunk of a batch (see the module documentation).
pub const CHUNK_ROWS: usize = 512;

/// Parameters per slice of the AdamW update (one rayon task each).
const UPDATE_SLICE: usize = 8192;

/// candle-nn's AdamW defaults, which the autograd path uses: β₁, β₂, ε.
const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPSILON: f64 = 1e-8;

/// A dense row-major or transposed view for [`matmul`]: element (i, j) is at
/// `i * row_stride + j * col_stride`.
#[derive(Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> View<'a> {
    /// `rows` × `cols` stored row by row.
    fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose of a `rows` × `cols` matrix stored row by row (so `cols` × `rows`).
    fn transposed(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows: cols,
            cols: rows,
            row_stride: 1,
            col_stride: cols,
        }
    }

    /// Whether every element lies inside `data`.
    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// `dst` (row-major, `a.rows` × `b.cols`) = a · b, or dst + a · b when `accumulate`; one
/// thread. The crate's one `unsafe` product call, behind the bounds checks it needs.
#[allow(unsafe_code)]
fn matmul(dst: &mut [f32], a: View<'_>, b: View<'_>, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul: inner dimensions differ");
    assert!(a.fits() && b.fits(), "matmul: a view runs past its buffer");
    assert!(dst.len() >= m * n, "matmul: the destination is too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: the asserts above keep every element gemm reads or writes inside its slice
    // (a, b: `fits`; dst: m × n row-major within `dst.len()`); `dst` is borrowed mutably, so
    // it aliases neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// pre += bias (per column), act = max(pre, 0); `rows` × bias.len().
fn bias_relu(pre: &mut [f32], bias: &[f32], act: &mut [f32]) {
    for (pre_row, act_row) in pre
        .chunks_exact_mut(bias.len())
        .zip(act.chunks_exact_mut(bias.len()))
    {
        for ((p, a), &b) in pre_row.iter_mut().zip(act_row.iter_mut()).zip(bias) {
            *p += b;
            *a = p.max(0.0);
        }
    }
}

/// The residual join of a block: pre = skip + (pre + bias), act = max(pre, 0) (candle's
/// order: the bias joins the product before the skip does).
fn residual_bias_relu(pre: &mut [f32], bias: &[f32], skip: &[f32], act: &mut [f32]) {
    let width = bias.len();
    for ((pre_row, act_row), skip_row) in pre
        .chunks_exact_mut(width)
        .zip(act.chunks_exact_mut(width))
        .zip(skip.chunks_exact(width))
    {
        for (((p, a), &b), &s) in pre_row
            .iter_mut()
            .zip(act_row.iter_mut())
            .zip(bias)
            .zip(skip_row)
        {
            *p = s + (*p + b);
            *a = p.max(0.0);
        }
    }
}

/// grad *= [pre ≥ 0] (candle's ReLU derivative: 1 at 0).
fn relu_mask(grad: &mut [f32], pre: &[f32]) {
    for (g, &p) in grad.iter_mut().zip(pre) {
        if p < 0.0 {
            *g = 0.0;
        }
    }
}

/// out = the column sums of `rows` × out.len() values, summed row by row.
fn column_sums(values: &[f32], out: &mut [f32]) {
    out.fill(0.0);
    for row in values.chunks_exact(out.len()) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// `layer`'s weight gradient upstreamᵀ · inputs and bias gradient (the column sums of
/// `upstream`) over a chunk's rows into the flat gradient `grad`.
fn layer_gradient(
    layout: &Layout,
    grad: &mut [f32],
    layer: usize,
    upstream: &[f32],
    inputs: &[f32],
) {
    let (input_dim, outputs) = layout.layers[layer];
    let rows = upstream.len() / outputs.max(1);
    let (weight, bias) = layout.weight_and_bias_mut(grad, layer);
    matmul(
        weight,
        View::transposed(upstream, rows, outputs),
        View::rows(&inputs[..rows * input_dim], rows, input_dim),
        false,
    );
    column_sums(upstream, bias);
}

/// The layer sizes (inputs, outputs) in the order the input flows through them, and where
/// each layer's weight (outputs × inputs, row-major) and bias start in the flat parameters.
#[derive(Debug, Clone)]
struct Layout {
    layers: Vec<(usize, usize)>,
    offsets: Vec<(usize, usize)>,
    len: usize,
}

impl Layout {
    fn new(layers: Vec<(usize, usize)>) -> Self {
        let mut offsets = Vec::with_capacity(layers.len());
        let mut len = 0;
        for &(inputs, outputs) in &layers {
            offsets.push((len, len + inputs * outputs));
            len += inputs * outputs + outputs;
        }
        Self {
            layers,
            offsets,
            len,
        }
    }

    fn weight<'a>(&self, values: &'a [f32], layer: usize) -> &'a [f32] {
        let (inputs, outputs) = self.layers[layer];
        let start = self.offsets[layer].0;
        &values[start..start + inputs * outputs]
    }

    fn bias<'a>(&self, values: &'a [f32], layer: usize) -> &'a [f32] {
        let start = self.offsets[layer].1;
        &values[start..start + self.layers[layer].1]
    }

    /// The weight and bias slices of `layer` in a mutable flat buffer.
    fn weight_and_bias_mut<'a>(
        &self,
        values: &'a mut [f32],
        layer: usize,
    ) -> (&'a mut [f32], &'a mut [f32]) {
        let (inputs, outputs) = self.layers[layer];
        let start = self.offsets[layer].0;
        let (weight, rest) =
            values[start..start + inputs * outputs + outputs].split_at_mut(inputs * outputs);
        (weight, rest)
    }
}

/// The buffers of one chunk's forward and backward pass: its inputs and targets, every layer's
/// pre-activation and activation, the backward buffers. One per thread at a time (a pool), so
/// a large batch does not hold every chunk's activations at once; the values do not depend on
/// which workspace a chunk gets.
struct Workspace {
    rows: usize,
    inputs: Vec<f32>,
    targets: Vec<f32>,
    /// ∂L/∂ℓ_i = p_i / B of each row.
    upstream: Vec<f32>,
    /// Per hidden layer (all but the output one): before and after the ReLU.
    pre: Vec<Vec<f32>>,
    act: Vec<Vec<f32>>,
    output: Vec<f32>,
    grad_output: Vec<f32>,
    grad_hidden: Vec<f32>,
    grad_inner: Vec<f32>,
}

/// What a chunk contributes to a step: its share of the gradient and of the mean loss.
struct ChunkResult {
    grad: Vec<f32>,
    /// Σ (p_i / B) ℓ_i over the chunk's rows.
    loss_share: f64,
}

impl Workspace {
    fn new(layout: &Layout) -> Self {
        let input = layout.layers[0].0;
        let width = layout.layers[0].1;
        let dim = layout.layers.last().expect("an output layer").1;
        let hidden = layout.layers.len() - 1;
        Self {
            rows: 0,
            inputs: vec![0.0; CHUNK_ROWS * input],
            targets: vec![0.0; CHUNK_ROWS * dim],
            upstream: vec![0.0; CHUNK_ROWS],
            pre: vec![vec![0.0; CHUNK_ROWS * width]; hidden],
            act: vec![vec![0.0; CHUNK_ROWS * width]; hidden],
            output: vec![0.0; CHUNK_ROWS * dim],
            grad_output: vec![0.0; CHUNK_ROWS * dim],
            grad_hidden: vec![0.0; CHUNK_ROWS * width],
            grad_inner: vec![0.0; CHUNK_ROWS * width],
        }
    }

    /// Gathers the inputs, targets and weights of `samples` (at most [`CHUNK_ROWS`]).
    fn gather(&mut self, set: &TrainingSet, samples: &[Sample], upstream_scale: f32) {
        use half::slice::HalfFloatSliceExt;
        let (input, dim) = (set.encoding.input_dim(), set.dim);
        self.rows = samples.len();
        let mut row_inputs = Vec::with_capacity(input);
        for (row, &(gaussian, level)) in samples.iter().enumerate() {
            let (g, l) = (gaussian as usize, usize::from(level - 1));
            row_inputs.clear();
            set.encoding
                .push_sample(&set.encoded, g, level, &mut row_inputs);
            self.inputs[row * input..(row + 1) * input].copy_from_slice(&row_inputs);
            set.targets[l][g * dim..(g + 1) * dim]
                .convert_to_f32_slice(&mut self.targets[row * dim..(row + 1) * dim]);
            // candle's order: the mean's 1/B (as f32) times the weight.
            self.upstream[row] = set.weights[l][g] * upstream_scale;
        }
    }

    /// The forward pass over the chunk's rows.
    fn forward(&mut self, layout: &Layout, params: &[f32]) {
        let rows = self.rows;
        let (input, width) = layout.layers[0];
        let blocks = (layout.layers.len() - 2) / 2;
        let dim = layout.layers[layout.layers.len() - 1].1;
        let n = rows * width;
        matmul(
            &mut self.pre[0],
            View::rows(&self.inputs[..rows * input], rows, input),
            View::transposed(layout.weight(params, 0), width, input),
            false,
        );
        bias_relu(
            &mut self.pre[0][..n],
            layout.bias(params, 0),
            &mut self.act[0][..n],
        );
        for block in 0..blocks {
            let (a, b) = (1 + 2 * block, 2 + 2 * block);
            let (before, after) = self.act.split_at_mut(a);
            let skip = &before[a - 1][..n];
            let (inner, rest) = after.split_at_mut(1);
            let (inner, out) = (&mut inner[0], &mut rest[0]);
            matmul(
                &mut self.pre[a],
                View::rows(skip, rows, width),
                View::transposed(layout.weight(params, a), width, width),
                false,
            );
            bias_relu(
                &mut self.pre[a][..n],
                layout.bias(params, a),
                &mut inner[..n],
            );
            matmul(
                &mut self.pre[b],
                View::rows(&inner[..n], rows, width),
                View::transposed(layout.weight(params, b), width, width),
                false,
            );
            residual_bias_relu(
                &mut self.pre[b][..n],
                layout.bias(params, b),
                skip,
                &mut out[..n],
            );
        }
        let last = layout.layers.len() - 1;
        matmul(
            &mut self.output,
            View::rows(&self.act[last - 1][..n], rows, width),
            View::transposed(layout.weight(params, last), dim, width),
            false,
        );
        let bias = layout.bias(params, last);
        for row in self.output[..rows * dim].chunks_exact_mut(dim) {
            for (o, &b) in row.iter_mut().zip(bias) {
                *o += b;
            }
        }
    }

    /// ∂L/∂f̂ of the chunk's rows, after [`Workspace::forward`]; returns their share of the
    /// batch's mean loss.
    fn loss_gradient(&mut self, dim: usize, lambda_cos: f32) -> f64 {
        let rows = self.rows;
        let mut weighted = 0f64;
        for (((predicted, target), grad), &upstream) in self.output[..rows * dim]
            .chunks_exact(dim)
            .zip(self.targets[..rows * dim].chunks_exact(dim))
            .zip(self.grad_output[..rows * dim].chunks_exact_mut(dim))
            .zip(&self.upstream[..rows])
        {
            weighted += f64::from(upstream) * f64::from(sample_term(predicted, target, lambda_cos));
            sample_term_gradient(predicted, target, upstream, lambda_cos, grad);
        }
        weighted
    }

    /// The backward pass: every parameter's gradient over the chunk's rows into `grad`.
    fn backward(&mut self, layout: &Layout, params: &[f32], grad: &mut [f32]) {
        let rows = self.rows;
        let (input, width) = layout.layers[0];
        let blocks = (layout.layers.len() - 2) / 2;
        let last = layout.layers.len() - 1;
        let dim = layout.layers[last].1;
        let n = rows * width;
        let grad_output = &self.grad_output[..rows * dim];
        layer_gradient(layout, grad, last, grad_output, &self.act[last - 1][..n]);
        matmul(
            &mut self.grad_hidden,
            View::rows(grad_output, rows, dim),
            View::rows(layout.weight(params, last), dim, width),
            false,
        );
        for block in (0..blocks).rev() {
            let (a, b) = (1 + 2 * block, 2 + 2 * block);
            let skip = &self.act[a - 1][..n];
            let inner = &self.act[a][..n];
            // Through the residual ReLU: the same gradient reaches the skip and the block.
            relu_mask(&mut self.grad_hidden[..n], &self.pre[b][..n]);
            let through = &self.grad_hidden[..n];
            layer_gradient(layout, grad, b, through, inner);
            matmul(
                &mut self.grad_inner,
                View::rows(through, rows, width),
                View::rows(layout.weight(params, b), width, width),
                false,
            );
            relu_mask(&mut self.grad_inner[..n], &self.pre[a][..n]);
            let inner_grad = &self.grad_inner[..n];
            layer_gradient(layout, grad, a, inner_grad, skip);
            // The skip's gradient plus the block's: grad_hidden += grad_inner · W_a.
            matmul(
                &mut self.grad_hidden,
                View::rows(inner_grad, rows, width),
                View::rows(layout.weight(params, a), width, width),
                true,
            );
        }
        relu_mask(&mut self.grad_hidden[..n], &self.pre[0][..n]);
        layer_gradient(
            layout,
            grad,
            0,
            &self.grad_hidden[..n],
            &self.inputs[..rows * input],
        );
    }
}

/// AdamW's settings of one step, as f32 constants in candle-nn's order of operations.
#[derive(Debug, Clone, Copy)]
struct AdamStep {
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    scale_m: f32,
    scale_v: f32,
    decay: f32,
    learning_rate: f32,
    epsilon: f32,
}

impl AdamStep {
    /// Step `t` (from 1) at learning rate `learning_rate`.
    fn new(t: usize, learning_rate: f64, weight_decay: f64) -> Self {
        Self {
            beta1: BETA1 as f32,
            one_minus_beta1: (1.0 - BETA1) as f32,
            beta2: BETA2 as f32,
            one_minus_beta2: (1.0 - BETA2) as f32,
            scale_m: (1.0 / (1.0 - BETA1.powi(t as i32))) as f32,
            scale_v: (1.0 / (1.0 - BETA2.powi(t as i32))) as f32,
            decay: (1.0 - learning_rate * weight_decay) as f32,
            learning_rate: learning_rate as f32,
            epsilon: ADAM_EPSILON as f32,
        }
    }

    /// One parameter's update from its gradient g.
    #[inline]
    fn apply(&self, theta: &mut f32, m: &mut f32, v: &mut f32, g: f32) {
        *m = *m * self.beta1 + g * self.one_minus_beta1;
        *v = *v * self.beta2 + (g * g) * self.one_minus_beta2;
        let m_hat = *m * self.scale_m;
        let v_hat = *v * self.scale_v;
        let adjusted = m_hat / (v_hat.sqrt() + self.epsilon);
        *theta = *theta * self.decay - adjusted * self.learning_rate;
    }
}

/// The residual MLP's weights as flat buffers, with AdamW's moments and the per-chunk
/// workspaces; [`FusedTrainer::step`] is one minibatch step.
pub struct FusedTrainer {
    layout: Layout,
    params: Vec<f32>,
    first_moment: Vec<f32>,
    second_moment: Vec<f32>,
    /// Per chunk of the largest batch so far.
    chunks: Vec<ChunkResult>,
    /// Workspaces not in use (at most one per thread that ran a chunk).
    workspaces: std::sync::Mutex<Vec<Workspace>>,
    /// The summed gradient of the current step, which AdamW then applies.
    grad: Vec<f32>,
    steps: usize,
    lambda_cos: f32,
    weight_decay: f64,
}

impl FusedTrainer {
    /// Takes the model's current weights; AdamW's moments start at zero.
    pub fn new(
        model: &ResidualMlp,
        lambda_cos: f64,
        weight_decay: f64,
    ) -> candle_core::Result<Self> {
        let vars = model.layer_vars();
        let mut layers = Vec::with_capacity(vars.len());
        let mut params = Vec::new();
        for (weight, bias) in &vars {
            let (outputs, inputs) = weight.as_tensor().dims2()?;
            if bias.as_tensor().dims1()? != outputs {
                return Err(candle_core::Error::Msg(format!(
                    "fused MLP: a bias of {} for a layer of {outputs} outputs",
                    bias.as_tensor().dims1()?
                )));
            }
            layers.push((inputs, outputs));
            params.extend(weight.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            params.extend(bias.as_tensor().to_vec1::<f32>()?);
        }
        let valid = layers.len() >= 2
            && layers.len() % 2 == 0
            && layers.windows(2).all(|pair| pair[0].1 == pair[1].0)
            && layers[1..layers.len() - 1]
                .iter()
                .all(|&(i, o)| i == layers[0].1 && o == layers[0].1);
        if !valid {
            return Err(candle_core::Error::Msg(format!(
                "fused MLP: layers {layers:?} are not input → width × (2 per block) → output"
            )));
        }
        let layout = Layout::new(layers);
        let len = layout.len;
        Ok(Self {
            layout,
            params,
            first_moment: vec![0.0; len],
            second_moment: vec![0.0; len],
            chunks: Vec::new(),
            workspaces: std::sync::Mutex::new(Vec::new()),
            grad: vec![0.0; len],
            steps: 0,
            lambda_cos: lambda_cos as f32,
            weight_decay,
        })
    }

    /// The forward and backward pass over `samples`, leaving the summed gradient of the mean
    /// weighted loss in `self.grad`; returns that loss.
    fn gradient(&mut self, set: &TrainingSet, samples: &[Sample]) -> f64 {
        let needed = samples.len().div_ceil(CHUNK_ROWS);
        while self.chunks.len() < needed {
            self.chunks.push(ChunkResult {
                grad: vec![0.0; self.layout.len],
                loss_share: 0.0,
            });
        }
        let upstream_scale = (1.0 / samples.len().max(1) as f64) as f32;
        let (layout, params) = (&self.layout, &self.params);
        let (dim, lambda_cos) = (set.dim, self.lambda_cos);
        let workspaces = &self.workspaces;
        self.chunks[..needed]
            .par_iter_mut()
            .zip(samples.par_chunks(CHUNK_ROWS))
            .for_each(|(result, rows)| {
                let taken = workspaces.lock().map(|mut pool| pool.pop());
                let mut work = taken
                    .ok()
                    .flatten()
                    .unwrap_or_else(|| Workspace::new(layout));
                work.gather(set, rows, upstream_scale);
                work.forward(layout, params);
                result.loss_share = work.loss_gradient(dim, lambda_cos);
                work.backward(layout, params, &mut result.grad);
                if let Ok(mut pool) = workspaces.lock() {
                    pool.push(work);
                }
            });
        let chunks = &self.chunks[..needed];
        self.grad
            .par_chunks_mut(UPDATE_SLICE)
            .enumerate()
            .for_each(|(slice, out)| {
                let range = slice * UPDATE_SLICE..slice * UPDATE_SLICE + out.len();
                out.copy_from_slice(&chunks[0].grad[range.clone()]);
                for chunk in &chunks[1..] {
                    for (o, &g) in out.iter_mut().zip(&chunk.grad[range.clone()]) {
                        *o += g;
                    }
                }
            });
        chunks.iter().map(|c| c.loss_share).sum::<f64>()
    }

    /// One minibatch step of AdamW at `learning_rate`; returns the batch's mean weighted loss
    /// (before the update).
    pub fn step(&mut self, set: &TrainingSet, samples: &[Sample], learning_rate: f64) -> f64 {
        if samples.is_empty() {
            return 0.0;
        }
        let loss = self.gradient(set, samples);
        self.steps += 1;
        let adam = AdamStep::new(self.steps, learning_rate, self.weight_decay);
        self.params
            .par_chunks_mut(UPDATE_SLICE)
            .zip(self.first_moment.par_chunks_mut(UPDATE_SLICE))
            .zip(self.second_moment.par_chunks_mut(UPDATE_SLICE))
            .zip(self.grad.par_chunks(UPDATE_SLICE))
            .for_each(|(((theta, m), v), g)| {
                for (((theta, m), v), &g) in theta.iter_mut().zip(m).zip(v).zip(g) {
                    adam.apply(theta, m, v, g);
                }
            });
        loss
    }

    /// Writes the trained weights into the model's variables.
    pub fn store_into(&self, model: &ResidualMlp) -> candle_core::Result<()> {
        for (layer, (weight, bias)) in model.layer_vars().into_iter().enumerate() {
            let (inputs, outputs) = self.layout.layers[layer];
            weight.set(&Tensor::from_vec(
                self.layout.weight(&self.params, layer).to_vec(),
                (outputs, inputs),
                &Device::Cpu,
            )?)?;
            bias.set(&Tensor::from_vec(
                self.layout.bias(&self.params, layer).to_vec(),
                outputs,
                &Device::Cpu,
            )?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
