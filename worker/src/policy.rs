//! The policy forward pass in plain Rust over proto's flat layout: `tanh(mean)` for an
//! individual, `tanh(mean + std * eps)` for the SAC actor. Actions come out normalised to
//! (-1, 1); [`aerl_proto::layout::scale_action`] maps them to a task's bounds.
//!
//! The weights are stored transposed (`[in, out]`) so that each layer is a sequence of
//! `y = fma(x_j, W[:, j], y)` over contiguous rows: it vectorises at any SIMD width and sums in
//! one fixed order, each term one fused multiply-add (rounded once, as IEEE 754 defines it), so
//! every CPU gives the same bits.

use aerl_proto::detmath;
use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN, Linear, PolicyLayout};

/// Why parameters could not be loaded into a [`Policy`].
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("parameter blob has {got} values; this layout takes {individual} (individual) or {actor} (SAC actor)")]
    BlobLength { got: usize, individual: usize, actor: usize },
    #[error("parameter {index} of the blob is {value}, not finite")]
    NonFinite { index: usize, value: f32 },
}

/// One dense layer in forward layout: the outputs in blocks of `width` (128 with AVX-512 and 64
/// otherwise for wide layers, 8 for the heads), each block stored input-major,
/// `w[(block * inputs + j) * width + l] = W[block * width + l][j]`, zero-padded past the last
/// output. A block's outputs are summed in independent registers, so the wider the block, the
/// more additions are in flight at once (a block of 64 on AVX-512 is 4 registers, each waiting
/// on its own previous addition).
#[derive(Clone, Debug, Default)]
struct Dense {
    inputs: usize,
    outputs: usize,
    width: usize,
    w: Vec<f32>,
    /// Bias, zero-padded to whole blocks.
    bias: Vec<f32>,
}

impl Dense {
    fn load(&mut self, l: Linear, params: &[f32], simd: Simd) {
        self.inputs = l.inputs;
        self.outputs = l.outputs;
        self.width = match l.outputs {
            o if o >= 128 && simd == Simd::Avx512 => 128,
            o if o >= 64 => 64,
            _ => 8,
        };
        let blocks = l.outputs.div_ceil(self.width);
        self.w.clear();
        self.w.resize(blocks * l.inputs * self.width, 0.0);
        for o in 0..l.outputs {
            let (b, lane) = (o / self.width, o % self.width);
            for (j, &w) in l.weight_row(params, o).iter().enumerate() {
                self.w[(b * l.inputs + j) * self.width + lane] = w;
            }
        }
        self.bias.clear();
        self.bias.extend_from_slice(l.bias(params));
        self.bias.resize(blocks * self.width, 0.0);
    }

    /// `y = W x + b`, then ReLU if `relu`. Every `y[o]` is summed in one fixed order,
    /// `((b[o] + x[0] W[o][0]) + x[1] W[o][1]) + ...`, on every path (AVX-512, AVX2 or
    /// portable), so all CPUs give the same bits; a block of outputs stays in registers for the
    /// whole pass.
    fn forward(&self, x: &[f32], y: &mut [f32], relu: bool, simd: Simd) {
        let (n, b) = (self.inputs, self.width);
        let mut acc = [0f32; 128];
        for (k, (wb, bias)) in self.w.chunks_exact(n * b).zip(self.bias.chunks_exact(b)).enumerate() {
            let acc = &mut acc[..b];
            acc.copy_from_slice(bias);
            // SAFETY: each kernel runs only where its instructions were detected at run time
            // (`Simd::available`); the slices have the lengths the kernels read.
            #[cfg(target_arch = "x86_64")]
            match (simd, b) {
                // SAFETY: AVX-512F was detected (the match's `simd`).
                (Simd::Avx512, 128) => unsafe { kernel_avx512::<8>(x, wb, acc) },
                // SAFETY: as above.
                (Simd::Avx512, 64) => unsafe { kernel_avx512::<4>(x, wb, acc) },
                // SAFETY: AVX2 and FMA were detected.
                (Simd::Avx2, 64) => unsafe { kernel_avx2::<8>(x, wb, acc) },
                // SAFETY: AVX2 and FMA were detected (`Simd::Avx512` only with both).
                (Simd::Avx512 | Simd::Avx2, _) => unsafe { kernel_avx2::<1>(x, wb, acc) },
                (Simd::Portable, _) => kernel_portable(x, wb, acc),
            }
            #[cfg(not(target_arch = "x86_64"))]
            kernel_portable(x, wb, acc);
            if relu {
                acc.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            let out = &mut y[k * b..((k + 1) * b).min(self.outputs)];
            out.copy_from_slice(&acc[..out.len()]);
        }
    }
}

/// `acc[l] = fma(x[j], w[j * B + l], acc[l])` for every input `j` in order, lane by lane (in
/// software where the CPU has no FMA unit: slow, but the same bits).
fn kernel_portable(x: &[f32], w: &[f32], acc: &mut [f32]) {
    let b = acc.len();
    for (&xj, wj) in x.iter().zip(w.chunks_exact(b)) {
        for (a, &wv) in acc.iter_mut().zip(wj) {
            *a = xj.mul_add(wv, *a);
        }
    }
}

/// The same sums as [`kernel_portable`] with `K` AVX2 registers of 8 lanes (`acc.len() == 8 K`),
/// one fused multiply-add per term, so the bits are the portable path's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel_avx2<const K: usize>(x: &[f32], w: &[f32], acc: &mut [f32]) {
    use std::arch::x86_64::*;
    assert!(acc.len() == 8 * K && w.len() >= x.len() * 8 * K);
    // SAFETY: every load and store below stays within `acc` and the first `x.len() * 8K` of `w`.
    unsafe {
        let mut r: [__m256; K] = std::array::from_fn(|k| _mm256_loadu_ps(acc.as_ptr().add(8 * k)));
        for (j, &xj) in x.iter().enumerate() {
            let xv = _mm256_set1_ps(xj);
            let row = w.as_ptr().add(j * 8 * K);
            for (k, rk) in r.iter_mut().enumerate() {
                *rk = _mm256_fmadd_ps(xv, _mm256_loadu_ps(row.add(8 * k)), *rk);
            }
        }
        for (k, rk) in r.iter().enumerate() {
            _mm256_storeu_ps(acc.as_mut_ptr().add(8 * k), *rk);
        }
    }
}

/// The same sums as [`kernel_portable`] with `K` AVX-512 registers of 16 lanes (`acc.len() ==
/// 16 K`): each lane still takes `fma(x[j], w, acc)` in input order, so the bits are the other
/// paths'.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_avx512<const K: usize>(x: &[f32], w: &[f32], acc: &mut [f32]) {
    use std::arch::x86_64::*;
    assert!(acc.len() == 16 * K && w.len() >= x.len() * 16 * K);
    // SAFETY: every load and store below stays within `acc` and the first `x.len() * 16K` of `w`.
    unsafe {
        let mut r: [__m512; K] = std::array::from_fn(|k| _mm512_loadu_ps(acc.as_ptr().add(16 * k)));
        for (j, &xj) in x.iter().enumerate() {
            let xv = _mm512_set1_ps(xj);
            let row = w.as_ptr().add(j * 16 * K);
            for (k, rk) in r.iter_mut().enumerate() {
                *rk = _mm512_fmadd_ps(xv, _mm512_loadu_ps(row.add(16 * k)), *rk);
            }
        }
        for (k, rk) in r.iter().enumerate() {
            _mm512_storeu_ps(acc.as_mut_ptr().add(16 * k), *rk);
        }
    }
}

/// A vector unit the forward pass can run on (all give the same bits).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    Portable,
    Avx2,
    Avx512,
}

impl Simd {
    /// The one rollouts use on this CPU: AVX2 where present, even beside AVX-512. Measured with
    /// `scripts/bench.sh rollout` on a 2-core AVX-512 Xeon, the AVX-512 path made every task's
    /// rollout 3-5% slower: the forward is bound by loading its weights (a quarter of a megabyte
    /// for the paper's network), not by arithmetic, and 512-bit instructions lower the clock
    /// the physics then runs at. Only a path whose every feature this CPU reports is chosen
    /// (AVX-512 alone, where a CPU or a VM reports it without AVX2 and FMA).
    pub fn detect() -> Simd {
        let all = Simd::available();
        if all.contains(&Simd::Avx2) { Simd::Avx2 } else { all[0] }
    }

    /// Every one this CPU has, widest first (for tests and benchmarks that compare the paths).
    pub fn available() -> Vec<Simd> {
        let mut all = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            // The AVX-512 path runs the AVX2 kernel at the widths its own does not cover.
            let avx2 = std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
            if avx2 && std::arch::is_x86_feature_detected!("avx512f") {
                all.push(Simd::Avx512);
            }
            if avx2 {
                all.push(Simd::Avx2);
            }
        }
        all.push(Simd::Portable);
        all
    }
}

/// A policy network loaded from a flat blob, with its scratch buffers.
#[derive(Clone, Debug)]
pub struct Policy {
    layout: PolicyLayout,
    fc1: Dense,
    fc2: Dense,
    mean: Dense,
    log_std: Option<Dense>,
    x: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    mu: Vec<f32>,
    ls: Vec<f32>,
    simd: Simd,
}

impl Policy {
    /// A policy of this layout with parameters `params` (individual or actor length), on the
    /// vector unit [`Simd::detect`] picks.
    pub fn new(layout: PolicyLayout, params: &[f32]) -> Result<Self, PolicyError> {
        Policy::with_simd(layout, params, Simd::detect())
    }

    /// [`Policy::new`] on `simd` (one of [`Simd::available`]): every one gives the same bits;
    /// benchmarks and tests compare them.
    pub fn with_simd(layout: PolicyLayout, params: &[f32], simd: Simd) -> Result<Self, PolicyError> {
        assert!(Simd::available().contains(&simd), "{simd:?} is not available on this CPU");
        let mut p = Policy {
            layout,
            fc1: Dense::default(),
            fc2: Dense::default(),
            mean: Dense::default(),
            log_std: None,
            x: vec![0.0; layout.obs_dim],
            h1: vec![0.0; layout.hidden[0]],
            h2: vec![0.0; layout.hidden[1]],
            mu: vec![0.0; layout.act_dim],
            ls: vec![0.0; layout.act_dim],
            simd,
        };
        p.load(params)?;
        Ok(p)
    }

    /// Replaces the parameters, reusing the buffers.
    pub fn load(&mut self, params: &[f32]) -> Result<(), PolicyError> {
        let l = self.layout;
        if params.len() != l.individual_len() && params.len() != l.actor_len() {
            return Err(PolicyError::BlobLength {
                got: params.len(),
                individual: l.individual_len(),
                actor: l.actor_len(),
            });
        }
        if let Some((index, &value)) = params.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PolicyError::NonFinite { index, value });
        }
        let simd = self.simd;
        self.fc1.load(l.fc1(), params, simd);
        self.fc2.load(l.fc2(), params, simd);
        self.mean.load(l.mean(), params, simd);
        self.log_std = (params.len() == l.actor_len()).then(|| {
            let mut d = Dense::default();
            d.load(l.log_std(), params, simd);
            d
        });
        Ok(())
    }

    /// The layout.
    pub fn layout(&self) -> PolicyLayout {
        self.layout
    }

    /// Whether the SAC actor's log-std head is loaded.
    pub fn has_log_std(&self) -> bool {
        self.log_std.is_some()
    }

    /// Runs the network on `obs` (cast to f32) into `self.mu` (and `self.ls`).
    fn run(&mut self, obs: &[f64]) {
        assert_eq!(obs.len(), self.layout.obs_dim, "observation length does not match the policy layout");
        for (x, &o) in self.x.iter_mut().zip(obs) {
            *x = o as f32;
        }
        let simd = self.simd;
        self.fc1.forward(&self.x, &mut self.h1, true, simd);
        self.fc2.forward(&self.h1, &mut self.h2, true, simd);
        self.mean.forward(&self.h2, &mut self.mu, false, simd);
        if let Some(ls) = &self.log_std {
            ls.forward(&self.h2, &mut self.ls, false, simd);
        }
    }

    /// The mean head's output for `obs` (pre-tanh).
    pub fn mean(&mut self, obs: &[f64]) -> &[f32] {
        self.run(obs);
        &self.mu
    }

    /// The individual's action `tanh(mean(obs))`, in (-1, 1), into `out`.
    pub fn act_deterministic(&mut self, obs: &[f64], out: &mut [f32]) {
        self.run(obs);
        for (a, &m) in out.iter_mut().zip(&self.mu) {
            *a = detmath::tanh(m as f64) as f32;
        }
    }

    /// The SAC actor's sampled action `tanh(mean + exp(clamp(log_std)) * eps)` for the N(0, 1)
    /// draw `eps`, into `out`. Panics if the log-std head is not loaded.
    pub fn act_stochastic(&mut self, obs: &[f64], eps: &[f32], out: &mut [f32]) {
        assert!(self.log_std.is_some(), "act_stochastic needs the SAC actor blob (with the log-std head)");
        self.run(obs);
        for i in 0..out.len() {
            let std = detmath::exp(self.ls[i].clamp(LOG_STD_MIN, LOG_STD_MAX) as f64) as f32;
            out[i] = detmath::tanh((self.mu[i] + std * eps[i]) as f64) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A naive row-major forward written straight from the layout, to check the transposed one.
    fn naive_mean(l: &PolicyLayout, p: &[f32], obs: &[f32]) -> Vec<f32> {
        let lin = |lay: Linear, x: &[f32], relu: bool| -> Vec<f32> {
            (0..lay.outputs)
                .map(|o| {
                    let s = lay.bias(p)[o] + lay.weight_row(p, o).iter().zip(x).map(|(w, x)| w * x).sum::<f32>();
                    if relu { s.max(0.0) } else { s }
                })
                .collect()
        };
        let h1 = lin(l.fc1(), obs, true);
        let h2 = lin(l.fc2(), &h1, true);
        lin(l.mean(), &h2, false)
    }

    #[test]
    fn transposed_forward_equals_naive_forward() {
        let l = PolicyLayout { obs_dim: 5, act_dim: 3, hidden: [16, 8] };
        let mut p = vec![0f32; l.actor_len()];
        aerl_proto::noise::fill_standard_normal(5, &mut p);
        let obs = [0.3, -1.2, 0.5, 2.0, -0.1];
        let mut pol = Policy::new(l, &p).unwrap();
        let got = pol.mean(&obs).to_vec();
        let want = naive_mean(&l, &p, &obs.map(|v| v as f32));
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
        for simd in Simd::available() {
            let mut other = Policy::with_simd(l, &p, simd).unwrap();
            assert_eq!(other.mean(&obs), &got[..], "{simd:?} and {:?} must agree bit for bit", Simd::detect());
        }
    }

    /// The paper's network (128-wide blocks with AVX-512, 64 otherwise, 8 for the heads), many
    /// random inputs:
    /// the AVX-512, AVX2 and portable paths give the same bits.
    #[test]
    fn every_vector_unit_gives_the_same_bits_on_the_paper_network() {
        let l = PolicyLayout::paper(17, 6);
        let mut p = vec![0f32; l.actor_len()];
        aerl_proto::noise::fill_standard_normal(9, &mut p);
        p.iter_mut().for_each(|v| *v *= 0.1);
        let paths: Vec<Policy> = Simd::available().into_iter().map(|s| Policy::with_simd(l, &p, s).unwrap()).collect();
        let mut rng = aerl_proto::noise::NoiseRng::new(3);
        for _ in 0..200 {
            let obs: Vec<f64> = (0..17).map(|_| rng.standard_normal() * 3.0).collect();
            let want = paths[0].clone().mean(&obs).to_vec();
            for p in &paths[1..] {
                assert_eq!(p.clone().mean(&obs), &want[..], "{:?} differs from {:?}", p.simd, paths[0].simd);
            }
        }
    }

    #[test]
    fn refuses_bad_blobs() {
        let l = PolicyLayout { obs_dim: 2, act_dim: 1, hidden: [4, 4] };
        assert!(matches!(Policy::new(l, &[0.0; 3]), Err(PolicyError::BlobLength { .. })));
        let mut p = vec![0.0; l.individual_len()];
        p[7] = f32::NAN;
        assert!(matches!(Policy::new(l, &p), Err(PolicyError::NonFinite { index: 7, .. })));
    }
}
