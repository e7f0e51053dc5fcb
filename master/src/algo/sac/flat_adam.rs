//! Adam over flat parameter tensors (PyTorch's arithmetic, [`crate::algo::adam`]), in ranges
//! that the update's threads step apart ([`AdamViews`], [`CriticBlock`]), and the Polyak step
//! of the target critics ([`polyak`]).

use tch::{Device, Tensor};

use super::kernels;
use super::networks::to_vec;
use super::threads::{Helper, join};
use crate::algo::adam::{AdamState, AdamStep};

/// What one Adam step of a range of a flat parameter tensor reads and writes: views of one
/// length of the parameters, the two moments and the gradient.
pub struct AdamViews {
    pub param: Tensor,
    pub m: Tensor,
    pub v: Tensor,
    pub grad: Tensor,
}

impl AdamViews {
    /// The views of `[start, start + len)` of `param`, `opt`'s moments and `grad`.
    pub fn range(param: &Tensor, opt: &FlatAdam, grad: &Tensor, start: i64, len: i64) -> Self {
        let view = |t: &Tensor| t.narrow(0, start, len);
        AdamViews { param: view(param), m: view(&opt.m), v: view(&opt.v), grad: view(grad) }
    }

    /// Another handle on the same tensors, for another thread.
    pub fn handle(&self) -> Self {
        let h = Tensor::shallow_clone;
        AdamViews { param: h(&self.param), m: h(&self.m), v: h(&self.v), grad: h(&self.grad) }
    }
}

/// One critic's block of the twin critic: what its Adam step writes, and the same block of the
/// target, which its Polyak step writes.
pub struct CriticBlock {
    pub adam: AdamViews,
    pub target: Tensor,
}

impl CriticBlock {
    /// Another handle on the same tensors, for another thread.
    pub fn handle(&self) -> Self {
        CriticBlock { adam: self.adam.handle(), target: self.target.shallow_clone() }
    }
}

/// The Polyak step `target <- (1 - tau) target + tau source`, written `target += tau (source -
/// target)` (torch's `lerp_`, to the bit): on the CPU in one pass, elsewhere by torch.
///
/// # Safety
/// On the CPU (kernels, rule 2): `target` and `source` are distinct storage, and no other thread
/// reads or writes these values of `target`, or writes those of `source`, while it runs.
pub unsafe fn polyak(mut target: Tensor, source: &Tensor, tau: f64) {
    if target.device() != Device::Cpu {
        let _ = target.lerp_(source, tau);
        return;
    }
    // SAFETY: the caller's promise.
    let (t, s) = unsafe { (kernels::values_mut(&mut target), kernels::values(source)) };
    assert_eq!(t.len(), s.len(), "Polyak: a target of the source's length");
    let tau = tau as f32;
    t.iter_mut().zip(s).for_each(|(t, &s)| *t += tau * (s - *t));
}

/// PyTorch's Adam ([`crate::algo::adam`]) over one flat parameter tensor, with its state in the
/// open so that checkpoints hold it.
pub struct FlatAdam {
    pub lr: f64,
    pub m: Tensor,
    pub v: Tensor,
    pub t: u64,
}

impl FlatAdam {
    pub fn new(param: &Tensor, lr: f64) -> Self {
        FlatAdam { lr, m: param.detach().zeros_like(), v: param.detach().zeros_like(), t: 0 }
    }

    /// Counts a step and returns it: its bias corrections.
    pub fn next_step(&mut self) -> AdamStep {
        self.t += 1;
        AdamStep::nth(self.lr, self.t)
    }

    /// One Adam step of the whole of `param` with the flat gradient `g`; on the CPU with a
    /// `helper`, its two halves on two threads.
    ///
    /// # Safety
    /// On the CPU (kernels, rule 2): `param`, `g` and this optimizer's moments are distinct
    /// storage, and no other thread reads or writes `param` or writes `g` while it runs.
    pub unsafe fn step(&mut self, param: &Tensor, g: &Tensor, helper: Option<&Helper>) {
        let step = self.next_step();
        let n = param.numel() as i64;
        let Some(helper) = helper else {
            // SAFETY: distinct storage that nothing else touches while this thread steps it
            // (the caller's promise).
            return unsafe { FlatAdam::apply(step, AdamViews::range(param, self, g, 0, n)) };
        };
        let (first, second) =
            (AdamViews::range(param, self, g, 0, n / 2), AdamViews::range(param, self, g, n / 2, n - n / 2));
        // SAFETY: each side steps its own half of the values (distinct storage, the caller's
        // promise), and nothing else touches them until the join.
        join(
            Some(helper),
            || unsafe { FlatAdam::apply(step, first) },
            move || unsafe { FlatAdam::apply(step, second) },
        );
    }

    /// `step` on the views `x`: on the CPU in one pass ([`AdamStep::apply`]), elsewhere in torch
    /// operations ([`FlatAdam::apply_torch`]).
    ///
    /// # Safety
    /// On the CPU (kernels, rule 2): the parameters, the moments and the gradient are distinct
    /// storage, and no other thread reads or writes these values of the parameters or the
    /// moments, or writes those of the gradient, while it runs.
    pub unsafe fn apply(step: AdamStep, x: AdamViews) {
        if x.param.device() != Device::Cpu {
            return FlatAdam::apply_torch(step, x);
        }
        let AdamViews { mut param, mut m, mut v, grad } = x;
        // SAFETY: distinct storage each, that no other thread touches meanwhile (the caller's
        // promise); the gradient is only read.
        let (pv, mv, vv, gv) = unsafe {
            (
                kernels::values_mut(&mut param),
                kernels::values_mut(&mut m),
                kernels::values_mut(&mut v),
                kernels::values(&grad),
            )
        };
        step.apply(pv, mv, vv, gv)
    }

    /// [`FlatAdam::apply`] in torch operations (any device).
    pub fn apply_torch(step: AdamStep, x: AdamViews) {
        use crate::algo::adam::{BETA1, BETA2, EPS};
        let AdamViews { param, m, v, grad } = x;
        // In place, two temporaries: m, v as lerps towards g, g^2; then
        // p += m / d with d = -(sqrt(v) / sqrt(bc2) + eps) / step.
        let _ = m.shallow_clone().lerp_(&grad, 1.0 - BETA1);
        let _ = v.shallow_clone().lerp_(&grad.square(), 1.0 - BETA2);
        let mut d = v.sqrt();
        let _ = d.g_div_scalar_(step.sqrt_bc2).g_add_scalar_(EPS).g_mul_scalar_(-1.0 / step.step);
        let _ = param.shallow_clone().addcdiv_(&m, &d);
    }

    /// Its moments and step count, for a checkpoint.
    pub fn state(&self) -> AdamState {
        AdamState { m: to_vec(&self.m), v: to_vec(&self.v), t: self.t }
    }

    /// Moments and step count from a checkpoint, or an error if they are not this tensor's size.
    pub fn restore(&mut self, s: &AdamState, device: Device) -> anyhow::Result<()> {
        let n = self.m.numel();
        anyhow::ensure!(
            s.m.len() == n && s.v.len() == n,
            "checkpoint's optimizer state has {} values, the network {n}",
            s.m.len()
        );
        self.m.copy_(&Tensor::from_slice(&s.m).to_device(device));
        self.v.copy_(&Tensor::from_slice(&s.v).to_device(device));
        self.t = s.t;
        Ok(())
    }
}
