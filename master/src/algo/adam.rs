//! Adam (Kingma & Ba), as PyTorch's `torch.optim.Adam` computes it (betas 0.9 and 0.999, eps
//! 1e-8, no weight decay): one step's constants ([`AdamStep`]), its elementwise arithmetic
//! (`adam_values`, for the baseline vector unit and AVX2, the same bits), and [`Adam`], the
//! optimizer of a vector on the host: the ES mean's (ascent) and SAC's temperature. SAC's
//! networks step their flat tensors with the same arithmetic (`sac::flat_adam::FlatAdam`).

/// `beta_1`, the first moment's decay.
pub const BETA1: f64 = 0.9;
/// `beta_2`, the second moment's decay.
pub const BETA2: f64 = 0.999;
/// `eps`, added to the bias-corrected root of the second moment.
pub const EPS: f64 = 1e-8;

/// The constants of Adam's step `t` (from 1) at learning rate `lr`: `step = lr / (1 - b1^t)` and
/// `sqrt_bc2 = sqrt(1 - b2^t)`, to apply to the values whole or in parts.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    pub step: f64,
    pub sqrt_bc2: f64,
}

impl AdamStep {
    /// Step `t` (from 1) at learning rate `lr`.
    pub fn nth(lr: f64, t: u64) -> Self {
        let bc1 = 1.0 - BETA1.powi(t as i32);
        let bc2 = 1.0 - BETA2.powi(t as i32);
        AdamStep { step: lr / bc1, sqrt_bc2: bc2.sqrt() }
    }

    /// The constants of `adam_values` for this step, in f32: `[1 - b1, 1 - b2, step, 1 /
    /// sqrt_bc2, eps]`.
    pub fn values(self) -> [f32; 5] {
        let (b1, b2) = ((1.0 - BETA1) as f32, (1.0 - BETA2) as f32);
        [b1, b2, self.step as f32, (1.0 / self.sqrt_bc2) as f32, EPS as f32]
    }

    /// The step on slices of one length (parameters, moments, gradient): by AVX2 where the CPU
    /// has it, else by the baseline's vector unit, the same bits.
    pub fn apply(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        let n = p.len();
        assert!(m.len() == n && v.len() == n && g.len() == n, "Adam: moments and gradient of the parameters' length");
        let c = self.values();
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: this CPU has AVX2.
            return unsafe { adam_values_avx2(c, p, m, v, g) };
        }
        adam_values(c, p, m, v, g)
    }
}

/// Adam's arithmetic, elementwise in f32 (`c` = [`AdamStep::values`]): `m = b1 m + (1 - b1) g`
/// and `v = b2 v + (1 - b2) g^2` (as lerps towards `g` and `g^2`, as PyTorch writes them), then
/// `p -= step m / (sqrt(v) / sqrt_bc2 + eps)`. Any split of
/// the values gives the same bits. Written once, compiled for the baseline vector unit and for
/// AVX2 ([`adam_values_avx2`]): the same operations in the same order (no fused multiply-add).
#[inline(always)]
fn adam_values(c: [f32; 5], p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
    let [b1, b2, step, inv_sqrt_bc2, eps] = c;
    for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
        *m += b1 * (g - *m);
        *v += b2 * (g * g - *v);
        *p -= step * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
    }
}

/// [`adam_values`] in AVX2's 8-wide vectors: about twice as fast as the baseline's 4-wide.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_values_avx2(c: [f32; 5], p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
    adam_values(c, p, m, v, g)
}

/// Moments and step count of an Adam.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamState {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
}

/// Adam over a vector on the host, its state in the open so that checkpoints hold it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adam {
    /// Learning rate (`beta_ES` for the ES mean, `beta_RL` for the temperature).
    pub lr: f64,
    /// First and second moments.
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

impl Adam {
    /// Adam at learning rate `lr` for `dim` values, moments at 0.
    pub fn new(dim: usize, lr: f64) -> Self {
        Adam { lr, m: vec![0.0; dim], v: vec![0.0; dim], t: 0 }
    }

    /// One step of gradient descent on `theta` with gradient `grad`.
    pub fn descend(&mut self, theta: &mut [f32], grad: &[f32]) {
        assert!(theta.len() == self.m.len() && grad.len() == self.m.len(), "Adam: dimension mismatch");
        self.t += 1;
        AdamStep::nth(self.lr, self.t).apply(theta, &mut self.m, &mut self.v, grad);
    }

    /// One step of gradient ascent along `grad`: descent on `-grad` (IEEE negation is exact, so
    /// this is PyTorch's Adam with `maximize=True` to the bit).
    pub fn ascend(&mut self, theta: &mut [f32], grad: &[f32]) {
        let negated: Vec<f32> = grad.iter().map(|g| -g).collect();
        self.descend(theta, &negated);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Adam's first step moves every value by `lr` against its gradient's sign (the moments'
    /// bias corrections make `m / sqrt(v) = sign(g)`), and ascent mirrors descent.
    #[test]
    fn the_first_step_is_lr_times_the_gradients_sign() {
        let mut adam = Adam::new(3, 0.01);
        let mut theta = vec![0.0f32; 3];
        adam.ascend(&mut theta, &[2.0, -0.5, 1e-3]);
        for (t, want) in theta.iter().zip([0.01f32, -0.01, 0.01]) {
            assert!((t - want).abs() < 1e-5, "{t} vs {want}");
        }
        let mut down = Adam::new(3, 0.01);
        let mut phi = vec![0.0f32; 3];
        down.descend(&mut phi, &[-2.0, 0.5, -1e-3]);
        assert_eq!(phi, theta, "ascent along g is descent along -g, bit for bit");
        assert_eq!(down.m, adam.m, "both took the moments of the same descent gradient");
        assert_eq!((down.v, down.t), (adam.v, adam.t));
    }

    /// The AVX2 build gives the baseline's bits.
    #[test]
    fn the_vector_paths_give_the_same_bits() {
        let mut rng = aerl_proto::noise::NoiseRng::new(5);
        let mut draw = |n: usize| (0..n).map(|_| rng.standard_normal() as f32).collect::<Vec<f32>>();
        let (p, m, g) = (draw(1003), draw(1003), draw(1003));
        let v: Vec<f32> = draw(1003).iter().map(|x| x * x).collect();
        let c = AdamStep::nth(3e-4, 7).values();
        let (mut p1, mut m1, mut v1) = (p.clone(), m.clone(), v.clone());
        adam_values(c, &mut p1, &mut m1, &mut v1, &g);
        let (mut p2, mut m2, mut v2) = (p, m, v);
        AdamStep::nth(3e-4, 7).apply(&mut p2, &mut m2, &mut v2, &g);
        assert_eq!((p1, m1, v1), (p2, m2, v2));
    }
}
