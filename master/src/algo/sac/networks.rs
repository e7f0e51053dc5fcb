//! SAC's networks as flat parameter tensors with one view per weight and bias: the actor in
//! proto's layout (`fc1, fc2, mean, log_std`, `nn.Linear` order, so an individual is its first
//! `individual_len` values), the twin critics in blocks (critic 0's layers, then critic 1's, so
//! that each critic's Adam step and Polyak update is one range; checkpoints keep the fused order,
//! see [`reorder_critic`]), the layers' forward and backward, and the init. Their optimizer:
//! [`super::flat_adam`].

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use tch::{Device, Kind, Tensor};

use super::kernels::{self, Fresh, on_cpu};

/// Shapes of each critic of the twin pair: per layer `(inputs, outputs)`.
pub fn critic_layers(layout: &PolicyLayout) -> [(usize, usize); 3] {
    let i = layout.obs_dim + layout.act_dim;
    [(i, layout.hidden[0]), (layout.hidden[0], layout.hidden[1]), (layout.hidden[1], 1)]
}

/// Flat length of one critic (weights and biases).
pub fn one_critic_len(layout: &PolicyLayout) -> usize {
    critic_layers(layout).iter().map(|&(i, o)| i * o + o).sum()
}

/// Flat length of the twin critic (both critics).
pub fn critic_len(layout: &PolicyLayout) -> usize {
    2 * one_critic_len(layout)
}

/// The twin critic's values in two orders: the fused order of checkpoints and of the initial
/// draws (per layer both critics' weights `[2, in, out]`, then both biases `[2, 1, out]`), and
/// the learner's blocks (critic 0's weights and biases layer by layer, then critic 1's). As
/// segments `(fused offset, block offset, length)`.
fn critic_segments(layout: &PolicyLayout) -> Vec<(usize, usize, usize)> {
    let per_critic = one_critic_len(layout);
    let (mut fused, mut block, mut segments) = (0, 0, Vec::new());
    for (i, o) in critic_layers(layout) {
        for len in [i * o, o] {
            segments.extend((0..2).map(|j| (fused + j * len, j * per_critic + block, len)));
            fused += 2 * len;
            block += len;
        }
    }
    segments
}

/// `values` of the twin critic reordered, fused to blocks (`to_blocks`) or blocks to fused.
pub fn reorder_critic(layout: &PolicyLayout, values: &[f32], to_blocks: bool) -> Vec<f32> {
    let mut out = vec![0f32; values.len()];
    for (fused, block, len) in critic_segments(layout) {
        let (from, to) = if to_blocks { (fused, block) } else { (block, fused) };
        out[to..to + len].copy_from_slice(&values[from..from + len]);
    }
    out
}

/// PyTorch's default `nn.Linear` init, `U(-1/sqrt(in), 1/sqrt(in))` for weights and biases, drawn
/// from `rng` in flat order so that the same seed gives the same network on every machine.
pub fn uniform_init(rng: &mut NoiseRng, fan_in: usize, out: &mut [f32]) {
    let bound = 1.0 / (fan_in as f64).sqrt();
    out.iter_mut().for_each(|v| *v = rng.uniform_in(-bound, bound) as f32);
}

/// The actor's and the twin critic's initial values from `rng`: the actor layer by layer in
/// proto's order, then per critic layer both critics' weights `[2, in, out]` and biases (the
/// fused order), each critic its own draws. The critic comes back in the learner's blocks.
pub fn initial_values(layout: &PolicyLayout, rng: &mut NoiseRng) -> (Vec<f32>, Vec<f32>) {
    let mut actor = vec![0f32; layout.actor_len()];
    for l in [layout.fc1(), layout.fc2(), layout.mean(), layout.log_std()] {
        uniform_init(rng, l.inputs, &mut actor[l.offset..l.end()]);
    }
    let mut critic = vec![0f32; critic_len(layout)];
    let mut off = 0;
    for (i, o) in critic_layers(layout) {
        let n = 2 * (i * o + o);
        uniform_init(rng, i, &mut critic[off..off + n]);
        off += n;
    }
    (actor, reorder_critic(layout, &critic, true))
}

/// One network's parameters and the gradient of its loss: two flat tensors and, aliasing each,
/// one view per weight and bias in flat order, covering it exactly. The backward passes write
/// every gradient view on every update, so no gradient is ever stale or zero-filled.
pub struct Params {
    pub flat: Tensor,
    /// Views of `flat`: the network's weights and biases.
    pub views: Vec<Tensor>,
    /// `d loss / d flat`.
    pub grad: Tensor,
    /// Views of `grad`, one per entry of `views`.
    pub grads: Vec<Tensor>,
}

impl Params {
    /// Parameters holding `values`, split into tensors of `shapes` (in flat order).
    pub fn new(values: &[f32], shapes: &[Vec<i64>], device: Device) -> Self {
        let n: i64 = shapes.iter().map(|s| s.iter().product::<i64>()).sum();
        assert_eq!(n as usize, values.len(), "parameter shapes must cover the flat vector");
        let flat = Tensor::from_slice(values).to_device(device);
        let grad = flat.zeros_like();
        let (views, grads) = (split(&flat, shapes), split(&grad, shapes));
        Params { flat, views, grad, grads }
    }

    /// The actor of `layout` holding `values`: views `fc1.weight [H1, O]`, `fc1.bias`, ..., in
    /// proto's order.
    pub fn actor(layout: &PolicyLayout, values: &[f32], device: Device) -> Self {
        let shapes: Vec<Vec<i64>> =
            layout.tensors(true).into_iter().map(|(_, shape, _)| shape.iter().map(|&d| d as i64).collect()).collect();
        Params::new(values, &shapes, device)
    }

    /// The twin critic of `layout` holding `values` (blocks): per critic, per layer, its weight
    /// `[in, out]` and bias `[1, out]`.
    pub fn twin_critic(layout: &PolicyLayout, values: &[f32], device: Device) -> Self {
        let shapes: Vec<Vec<i64>> = [0, 1]
            .iter()
            .flat_map(|_| critic_layers(layout))
            .flat_map(|(i, o)| [vec![i as i64, o as i64], vec![1, o as i64]])
            .collect();
        Params::new(values, &shapes, device)
    }
}

/// Views of `flat` of `shapes`, back to back.
pub fn split(flat: &Tensor, shapes: &[Vec<i64>]) -> Vec<Tensor> {
    let mut off = 0;
    shapes
        .iter()
        .map(|shape| {
            let len: i64 = shape.iter().product();
            let v = flat.narrow(0, off, len).view(shape.as_slice());
            off += len;
            v
        })
        .collect()
}

/// New handles on `tensors` (the same storage), for another thread.
pub fn handles(tensors: &[Tensor]) -> Vec<Tensor> {
    tensors.iter().map(Tensor::shallow_clone).collect()
}

/// The actor's forward on a batch, kept for its backward.
pub struct ActorPass {
    /// The post-ReLU trunk activations `h1 = relu(fc1 s)`, `h2 = relu(fc2 h1)`.
    pub h1: Tensor,
    pub h2: Tensor,
    /// The heads: `mean` and the unclamped `log_std`.
    pub mean: Tensor,
    pub log_std: Tensor,
}

/// The actor's layers on `obs` (`nn.Linear`: `y = x W^T + b`), from its views in flat order:
/// fc1 (w, b), fc2, mean, log_std.
pub fn actor_pass(p: &[Tensor], obs: &Tensor) -> ActorPass {
    let h1 = linear_relu(obs, &p[0].tr(), &p[1]);
    let h2 = linear_relu(&h1, &p[2].tr(), &p[3]);
    // The heads as `W h2^T` (`[|A|, B]`, then transposed): torch's product with |A| rows is
    // faster than with |A| columns.
    let head = |w: &Tensor, b: &Tensor| b.unsqueeze(-1).addmm(w, &h2.tr()).tr().contiguous();
    let (mean, log_std) = (head(&p[4], &p[5]), head(&p[6], &p[7]));
    ActorPass { h1, h2, mean, log_std }
}

/// `relu(x w + b)` for a bias `b` of as many values as the output's columns: on the CPU, torch's
/// product alone and then the bias and the ReLU in one pass over its output ([`kernels::bias_relu`];
/// torch's `addmm` first copies the bias into the output, and its ReLU is a pass of its own);
/// else by torch.
pub fn linear_relu(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    if !on_cpu(&[x, w, b]) {
        let mut h = b.addmm(x, w);
        let _ = h.relu_();
        return h;
    }
    let mut h = x.mm(w);
    // SAFETY: kernels' rules 1 and 2: `h` is the product just made, no other handle has it;
    // `b` is a parameter, which no thread writes during a forward.
    kernels::bias_relu(unsafe { kernels::values_mut(&mut h) }, unsafe { kernels::values(b) });
    h
}

/// `dL/dz = dL/dh [h > 0]` through `h = relu(z)`: on the CPU in place over `dh`, else by torch.
///
/// # Safety
/// On the CPU (kernels, rules 1 and 2): `dh` is the only handle on its storage (a tensor an
/// operation just made), which `h` does not share, and no thread writes `h` while it runs.
pub unsafe fn relu_backward(mut dh: Tensor, h: &Tensor) -> Tensor {
    if !on_cpu(&[&dh, h]) || !dh.is_contiguous() || dh.size() != h.size() {
        return h.threshold_backward(&dh, 0.0);
    }
    // SAFETY: the caller's promise: `dh` is distinct, unshared storage, and `h` is not written.
    kernels::relu_mask(unsafe { kernels::values_mut(&mut dh) }, unsafe { kernels::values(h) });
    dh
}

/// One critic of the twin pair: its weights `[in, out]` and biases `[1, out]` per layer (views of
/// critic `j`'s block of the twin parameters) and, for the trained pair, the views of their
/// gradients. Owned handles, so that a thread of its own can run it.
pub struct Critic {
    pub p: Vec<Tensor>,
    pub g: Vec<Tensor>,
}

/// A critic's forward on a batch, kept for its backward: the post-ReLU hidden activations.
pub struct CriticPass {
    pub h1: Tensor,
    pub h2: Tensor,
}

impl Critic {
    /// Critic `j` of the twin views `p` and gradient views `g` (empty for the target).
    pub fn new(p: &[Tensor], g: &[Tensor], j: usize) -> Self {
        let views = |t: &[Tensor]| if t.is_empty() { Vec::new() } else { handles(&t[6 * j..6 * j + 6]) };
        Critic { p: views(p), g: views(g) }
    }

    /// Another handle on the same tensors, for another thread.
    pub fn handle(&self) -> Self {
        Critic { p: handles(&self.p), g: handles(&self.g) }
    }

    /// `Q(s, a)` `[B]` for inputs `x = [s, a]` `[B, in]`, and the activations for the backward.
    pub fn forward(&self, x: &Tensor) -> (Tensor, CriticPass) {
        let p = &self.p;
        let h1 = linear_relu(x, &p[0], &p[1]);
        let h2 = linear_relu(&h1, &p[2], &p[3]);
        (p[5].addmm(&h2, &p[4]).squeeze_dim(-1), CriticPass { h1, h2 })
    }

    /// The fit's loss `sum_b (Q_b - y_b)^2 / 2B`, `dL/dQ = (Q - y) / B` (`[B, 1]`) and `dL/dz2 =
    /// dL/dQ w3^T [h2 > 0]`: on the CPU in one pass over the batch ([`kernels::fit_output`], the
    /// loss summed in f64), else by torch operations (in f32).
    pub fn output_grads(&self, q: &Tensor, y: &Tensor, pass: &CriticPass) -> (f64, Tensor, Tensor) {
        let rows = q.size()[0];
        if !on_cpu(&[q, y, &pass.h2, &self.p[4]]) {
            let err: Tensor = q - y;
            let loss = err.square().sum(Kind::Float).double_value(&[]) / (2.0 * rows as f64);
            let dq = err / rows as f64;
            // SAFETY: the product is a new tensor; the pass is this update's, written by nobody.
            let dz2 = unsafe { relu_backward(dq.unsqueeze(-1) * self.p[4].tr(), &pass.h2) };
            return (loss, dq.unsqueeze(-1), dz2);
        }
        let (mut dq, mut dz2) = (Fresh::new(&[rows, 1]), Fresh::new(&pass.h2.size()));
        // SAFETY: kernels' rule 1: this update's values, and this critic's weights, which only
        // this thread writes, after this pass.
        let (q, y, h2, w3) =
            unsafe { (kernels::values(q), kernels::values(y), kernels::values(&pass.h2), kernels::values(&self.p[4])) };
        let sum = kernels::fit_output(q, y, h2, w3, dq.values_mut(), dz2.values_mut());
        (sum / (2.0 * rows as f64), dq.into_tensor(), dz2.into_tensor())
    }

    /// This critic's half of the critic loss, `sum_b (Q(x_b) - y_b)^2 / 2B`, and its gradient in
    /// the critic's parameters, written into the gradient views: `dL/dQ = (Q - y) / B`, then per
    /// layer `dW = input^T dz` and `db` the batch sum of `dz`.
    pub fn fit(&self, x: &Tensor, y: &Tensor) -> f64 {
        let (q, pass) = self.forward(x);
        let (loss, dq, dz2) = self.output_grads(&q, y, &pass);
        // SAFETY: the product is a new tensor; the pass is this update's, written by nobody.
        let dz1 = unsafe { relu_backward(dz2.mm(&self.p[2].tr()), &pass.h1) };
        for (k, (input, dz)) in [(x, &dz1), (&pass.h1, &dz2), (&pass.h2, &dq)].into_iter().enumerate() {
            let _ = input.tr().mm_out(&self.g[2 * k], dz);
            let _ = dz.sum_intlist_out(&self.g[2 * k + 1], 0, true, Kind::Float);
        }
        loss
    }

    /// `dL/da` `[n, |A|]` through this critic (a constant) at the batch rows `rows` (`n` indices
    /// into the pass), where `dL/dQ = c`: the gradient into its first layer's action rows (the
    /// inputs after the `obs_dim` state values). Only the rows whose gradient runs through this
    /// critic enter its products. On the CPU the steps around the product are one-pass loops
    /// ([`Critic::action_gradient_cpu`]), else torch operations.
    pub fn action_gradient(&self, pass: &CriticPass, rows: &[i64], c: f64, obs_dim: usize) -> Tensor {
        if on_cpu(&[&pass.h1, &self.p[0]]) {
            return self.action_gradient_cpu(pass, rows, c as f32, obs_dim);
        }
        self.action_gradient_torch(pass, rows, c, obs_dim)
    }

    /// [`Critic::action_gradient`] in torch operations (any device).
    pub fn action_gradient_torch(&self, pass: &CriticPass, rows: &[i64], c: f64, obs_dim: usize) -> Tensor {
        let rows = Tensor::from_slice(rows).to_device(pass.h1.device());
        let (h1, h2) = (pass.h1.index_select(0, &rows), pass.h2.index_select(0, &rows));
        // dL/dh2 = c w3^T on every row.
        // SAFETY: new tensors (an expanded view is not contiguous, so torch's path takes it) and
        // the gathered rows of this update's pass, written by nobody.
        let dz2 = unsafe { relu_backward((self.p[4].tr() * c).expand_as(&h2), &h2) };
        // SAFETY: as above.
        let dz1 = unsafe { relu_backward(dz2.mm(&self.p[2].tr()), &h1) };
        let w1 = &self.p[0];
        dz1.mm(&w1.narrow(0, obs_dim as i64, w1.size()[0] - obs_dim as i64).tr())
    }

    /// [`Critic::action_gradient`] with its small steps in loops, which at these sizes cost less
    /// than torch's row gathers, ReLU masks and its product with an `|A|`-wide output: `dz2 = c
    /// w3^T [h2 > 0]` gathered at the rows in one pass; `dz2 W2^T` by torch; then per row the
    /// mask `[h1 > 0]` and the `|A|` dot products with `W1`'s action rows ([`kernels::action_rows`]).
    pub fn action_gradient_cpu(&self, pass: &CriticPass, rows: &[i64], c: f32, obs_dim: usize) -> Tensor {
        let (w1, w2, n) = (pass.h1.size()[1] as usize, pass.h2.size()[1] as usize, rows.len());
        let acts = self.p[0].size()[0] as usize - obs_dim;
        let mut dz2 = Fresh::new(&[n as i64, w2 as i64]);
        // SAFETY: kernels' rule 1: the pass and this critic's weights, which nobody writes during
        // the actor's backward (the other thread reads the same pass, never writes it).
        let (h1, h2, w3, w_1) = unsafe {
            (
                kernels::values(&pass.h1),
                kernels::values(&pass.h2),
                kernels::values(&self.p[4]),
                kernels::values(&self.p[0]),
            )
        };
        for (o, &b) in dz2.values_mut().chunks_exact_mut(w2).zip(rows) {
            kernels::masked_scale(o, &h2[b as usize * w2..][..w2], w3, c);
        }
        let mut dz1 = dz2.into_tensor().mm(&self.p[2].tr());
        let mut da = Fresh::new(&[n as i64, acts as i64]);
        // SAFETY: kernels' rule 2: `dz1` is the product just made, no other handle has it.
        let dz1_values = unsafe { kernels::values_mut(&mut dz1) };
        kernels::action_rows(rows, w1, h1, dz1_values, &w_1[obs_dim * w1..(obs_dim + acts) * w1], da.values_mut());
        da.into_tensor()
    }
}

/// A tensor's values on the host, flat.
pub fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.detach().to_device(Device::Cpu).view([-1])).expect("f32 tensor")
}
