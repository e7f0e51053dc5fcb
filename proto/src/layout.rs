//! The flat parameter layout of the policy network (paper Fig. 2).
//!
//! `obs -> fc1 (H1) -> ReLU -> fc2 (H2) -> ReLU -> mean (A)`, plus, for the SAC actor only, a
//! `log_std (A)` head on the same trunk. Every linear layer is stored as PyTorch's `nn.Linear`
//! stores it: `weight` of shape `[out, in]` row-major, then `bias` of shape `[out]`. Tensors follow
//! one another in the order of [`TENSOR_NAMES`], so the flat vector is what
//! `torch.cat([p.flatten() for p in module.parameters()])` gives for a module that declares
//! `fc1, fc2, mean, log_std` in that order.
//!
//! An *individual* (what the ES population, elites and crossover act on) is trunk + mean head:
//! the first [`PolicyLayout::individual_len`] numbers. The SAC actor's blob is the individual
//! followed by the log-std head, so the actor's individual is a prefix of the actor blob.

/// Hidden width of both trunk layers in the paper (Fig. 2).
pub const PAPER_HIDDEN: usize = 256;

/// `log_std` is clamped to `[LOG_STD_MIN, LOG_STD_MAX]` before `exp` (as in SAC v2 and SB3).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of `log_std`.
pub const LOG_STD_MAX: f32 = 2.0;

/// Names of the tensors in flat order (PyTorch `state_dict` keys of the actor module).
pub const TENSOR_NAMES: [&str; 8] =
    ["fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias", "mean.weight", "mean.bias", "log_std.weight", "log_std.bias"];

/// Shape of one `nn.Linear` and where it starts in the flat vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Linear {
    /// Input features.
    pub inputs: usize,
    /// Output features (rows of the weight matrix).
    pub outputs: usize,
    /// Offset of `weight[0][0]`; the bias follows the `outputs * inputs` weights.
    pub offset: usize,
}

impl Linear {
    /// Number of parameters, weights and bias.
    pub const fn param_count(&self) -> usize {
        self.outputs * (self.inputs + 1)
    }
    /// Offset of `bias[0]`.
    pub const fn bias_offset(&self) -> usize {
        self.offset + self.outputs * self.inputs
    }
    /// Offset one past the last parameter.
    pub const fn end(&self) -> usize {
        self.offset + self.param_count()
    }
    /// Row `o` of the weight matrix within `params`.
    pub fn weight_row<'a>(&self, params: &'a [f32], o: usize) -> &'a [f32] {
        let start = self.offset + o * self.inputs;
        &params[start..start + self.inputs]
    }
    /// The bias within `params`.
    pub fn bias<'a>(&self, params: &'a [f32]) -> &'a [f32] {
        &params[self.bias_offset()..self.end()]
    }
}

/// Shapes of the policy network for one task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct PolicyLayout {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Widths of the two hidden layers.
    pub hidden: [usize; 2],
}

impl PolicyLayout {
    /// The paper's network (256, 256) for a task of these dimensions.
    pub const fn paper(obs_dim: usize, act_dim: usize) -> Self {
        PolicyLayout { obs_dim, act_dim, hidden: [PAPER_HIDDEN, PAPER_HIDDEN] }
    }

    /// `fc1`: obs -> H1.
    pub const fn fc1(&self) -> Linear {
        Linear { inputs: self.obs_dim, outputs: self.hidden[0], offset: 0 }
    }
    /// `fc2`: H1 -> H2.
    pub const fn fc2(&self) -> Linear {
        Linear { inputs: self.hidden[0], outputs: self.hidden[1], offset: self.fc1().end() }
    }
    /// `mean`: H2 -> A, the last layer of an individual.
    pub const fn mean(&self) -> Linear {
        Linear { inputs: self.hidden[1], outputs: self.act_dim, offset: self.fc2().end() }
    }
    /// `log_std`: H2 -> A, the SAC actor's extra head.
    pub const fn log_std(&self) -> Linear {
        Linear { inputs: self.hidden[1], outputs: self.act_dim, offset: self.mean().end() }
    }
    /// The layers of an individual, in order: `[fc1, fc2, mean]`.
    pub const fn individual_layers(&self) -> [Linear; 3] {
        [self.fc1(), self.fc2(), self.mean()]
    }
    /// Length of an individual (trunk + mean head).
    pub const fn individual_len(&self) -> usize {
        self.mean().end()
    }
    /// Length of the SAC actor blob (individual + log-std head).
    pub const fn actor_len(&self) -> usize {
        self.log_std().end()
    }
    /// Every tensor in flat order as `(name, shape, offset)`; with `actor` the log-std head too.
    /// Shapes are PyTorch's: `[out, in]` for weights, `[out]` for biases.
    pub fn tensors(&self, actor: bool) -> Vec<(&'static str, Vec<usize>, usize)> {
        let layers = [self.fc1(), self.fc2(), self.mean(), self.log_std()];
        let n = if actor { 4 } else { 3 };
        layers[..n]
            .iter()
            .enumerate()
            .flat_map(|(i, l)| {
                [
                    (TENSOR_NAMES[2 * i], vec![l.outputs, l.inputs], l.offset),
                    (TENSOR_NAMES[2 * i + 1], vec![l.outputs], l.bias_offset()),
                ]
            })
            .collect()
    }
}

/// Maps `tanh(u)` in (-1, 1) to the action range `[low, high]`: `low + (t + 1) / 2 * (high - low)`.
#[inline]
pub fn scale_action(t: f32, low: f32, high: f32) -> f32 {
    low + 0.5 * (t + 1.0) * (high - low)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halfcheetah_sizes_are_pytorch_sizes() {
        let l = PolicyLayout::paper(17, 6);
        assert_eq!(l.fc1().param_count(), 17 * 256 + 256);
        assert_eq!(l.fc2().param_count(), 256 * 256 + 256);
        assert_eq!(l.individual_len(), 17 * 256 + 256 + 256 * 256 + 256 + 256 * 6 + 6);
        assert_eq!(l.actor_len(), l.individual_len() + 256 * 6 + 6);
    }

    #[test]
    fn tensors_tile_the_blob_without_gaps() {
        let l = PolicyLayout { obs_dim: 5, act_dim: 2, hidden: [7, 3] };
        let mut next = 0;
        for (_, shape, offset) in l.tensors(true) {
            assert_eq!(offset, next);
            next += shape.iter().product::<usize>();
        }
        assert_eq!(next, l.actor_len());
        assert_eq!(l.tensors(false).len(), 6);
    }

    #[test]
    fn scale_action_maps_the_ends() {
        assert_eq!(scale_action(-1.0, -3.0, 3.0), -3.0);
        assert_eq!(scale_action(1.0, -3.0, 3.0), 3.0);
        assert_eq!(scale_action(0.0, -1.0, 1.0), 0.0);
    }
}
