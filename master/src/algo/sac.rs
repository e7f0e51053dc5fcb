//! SAC v2 on tch (Haarnoja et al. 2018): a tanh-squashed Gaussian actor, twin critics with
//! target copies (clipped double Q, Polyak `tau`), automatic entropy tuning with target `-|A|`,
//! and the policy-direction term of AESAC (Eq. 7-12). CUDA when present, CPU otherwise.
//!
//! Each network lives in one flat parameter tensor, and layers are views into it:
//! - the actor's flat tensor *is* proto's layout (`fc1, fc2, mean, log_std`, `nn.Linear` order),
//!   so an individual is `actor[..individual_len]` with no copying tricks;
//! - the twin critics are one batched network (`[2, in, out]` weights, `baddbmm`), and the
//!   Polyak update is one `lerp_` over the flat vector;
//! - gradients are taken per weight and bias ([`Params`]) and concatenated into one flat gradient
//!   for one Adam step over the flat vector.

use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN, PolicyLayout};
use aerl_proto::noise::NoiseRng;
use tch::{Device, Kind, Reduction, Tensor};

/// Which norm the policy direction uses (Eq. 7 or Eq. 8), or none.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    None,
    L1,
    L2,
}

/// SAC hyperparameters.
#[derive(Clone, Copy, Debug)]
pub struct SacParams {
    /// `beta_RL`, the learning rate of actor, critics and alpha.
    pub lr: f64,
    /// Discount `gamma`.
    pub gamma: f64,
    /// Polyak coefficient `tau`.
    pub tau: f64,
    /// Policy direction norm and coefficient `kappa`.
    pub direction: Direction,
    pub kappa: f64,
}

/// One minibatch: `s, a, r, s', terminated` as `[B, ...]` f32 tensors on the learner's device.
pub struct Batch {
    pub obs: Tensor,
    pub act: Tensor,
    pub reward: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
}

/// Losses and temperature of one update, for the metrics.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha_loss: f64,
    pub alpha: f64,
    /// `D(phi_RL, phi_best)` of Eq. 7/8 (0 when the direction term is off).
    pub direction: f64,
}

/// Shapes of the fused twin critic: per layer `(inputs, outputs)`.
fn critic_layers(layout: &PolicyLayout) -> [(usize, usize); 3] {
    let i = layout.obs_dim + layout.act_dim;
    [(i, layout.hidden[0]), (layout.hidden[0], layout.hidden[1]), (layout.hidden[1], 1)]
}

/// Flat length of the fused twin critic (both critics, weights and biases).
fn critic_len(layout: &PolicyLayout) -> usize {
    critic_layers(layout).iter().map(|&(i, o)| 2 * (i * o + o)).sum()
}

/// PyTorch's default `nn.Linear` init, `U(-1/sqrt(in), 1/sqrt(in))` for weights and biases, drawn
/// from `rng` in flat order so that the same seed gives the same network on every machine.
fn uniform_init(rng: &mut NoiseRng, fan_in: usize, out: &mut [f32]) {
    let bound = 1.0 / (fan_in as f64).sqrt();
    out.iter_mut().for_each(|v| *v = rng.uniform_in(-bound, bound) as f32);
}

/// One network's parameters: a flat tensor (no gradient) and, aliasing its storage, one tensor per
/// weight and bias in flat order, covering it exactly, both as gradient leaves and as constants.
/// Differentiating through `narrow` views of the flat tensor would instead build a zero-filled
/// flat-size gradient per view and add them all up (0.5 ms of a 13 ms update on CPU).
struct Params {
    flat: Tensor,
    /// Leaves that require a gradient, for the loss that trains this network.
    leaves: Vec<Tensor>,
    /// The same views without gradient, for losses that use this network as a constant.
    consts: Vec<Tensor>,
}

impl Params {
    /// Parameters holding `values`, split into tensors of `shapes` (in flat order).
    fn new(values: &[f32], shapes: &[Vec<i64>], device: Device) -> Self {
        let n: i64 = shapes.iter().map(|s| s.iter().product::<i64>()).sum();
        assert_eq!(n as usize, values.len(), "parameter shapes must cover the flat vector");
        let flat = Tensor::from_slice(values).to_device(device);
        let mut off = 0;
        let consts: Vec<Tensor> = shapes
            .iter()
            .map(|shape| {
                let len: i64 = shape.iter().product();
                let v = flat.narrow(0, off, len).view(shape.as_slice());
                off += len;
                v
            })
            .collect();
        let leaves = consts.iter().map(|c| c.detach().set_requires_grad(true)).collect();
        Params { flat, leaves, consts }
    }

    /// `d loss / d params` per tensor, in flat order (undefined where `loss` does not depend
    /// on a tensor: a zero gradient).
    fn gradients(&self, loss: &Tensor) -> Vec<Tensor> {
        Tensor::run_backward(&[loss], &self.leaves, false, false)
    }

    /// `d loss / d params` as one flat tensor (zero where `loss` does not depend on a tensor).
    fn gradient(&self, loss: &Tensor) -> Tensor {
        let flat: Vec<Tensor> = self
            .gradients(loss)
            .iter()
            .zip(&self.leaves)
            .map(|(g, leaf)| if g.defined() { g.reshape([-1]) } else { leaf.detach().zeros_like().view([-1]) })
            .collect();
        Tensor::cat(&flat, 0)
    }

    /// One Adam step of `opt` on `d loss / d params`.
    fn descend(&self, opt: &mut FlatAdam, loss: &Tensor) {
        if self.flat.device() == Device::Cpu {
            opt.step_cpu(&self.flat, &self.leaves, &self.gradients(loss));
        } else {
            opt.step(&self.flat, &self.gradient(loss));
        }
    }
}

/// The SAC learner.
pub struct Sac {
    pub layout: PolicyLayout,
    pub device: Device,
    params: SacParams,
    /// Actor parameters, proto layout.
    actor: Params,
    /// Fused twin critic parameters.
    critic: Params,
    /// Target critic (used as a constant only).
    target: Params,
    log_alpha: Params,
    actor_opt: FlatAdam,
    critic_opt: FlatAdam,
    alpha_opt: FlatAdam,
    /// `-|A|`.
    target_entropy: f64,
    /// Source of the actor's sampling noise `eps` (ours, not torch's global generator, so that
    /// two learners in one process, or another torch build, never change a run).
    rng: NoiseRng,
    /// Updates done.
    pub updates: u64,
}

impl Sac {
    /// A new learner with networks initialised from `seed`.
    pub fn new(layout: PolicyLayout, params: SacParams, device: Device, seed: u64) -> anyhow::Result<Self> {
        keep_freed_heap();
        let mut rng = NoiseRng::new(seed);
        let mut actor0 = vec![0f32; layout.actor_len()];
        for l in [layout.fc1(), layout.fc2(), layout.mean(), layout.log_std()] {
            uniform_init(&mut rng, l.inputs, &mut actor0[l.offset..l.end()]);
        }
        let mut critic0 = vec![0f32; critic_len(&layout)];
        let mut off = 0;
        for (i, o) in critic_layers(&layout) {
            // Weights [2, i, o] then biases [2, 1, o]; each critic its own draws.
            let n = 2 * (i * o + o);
            uniform_init(&mut rng, i, &mut critic0[off..off + n]);
            off += n;
        }
        let actor_shapes: Vec<Vec<i64>> =
            layout.tensors(true).into_iter().map(|(_, shape, _)| shape.iter().map(|&d| d as i64).collect()).collect();
        let critic_shapes: Vec<Vec<i64>> = critic_layers(&layout)
            .iter()
            .flat_map(|&(i, o)| [vec![2, i as i64, o as i64], vec![2, 1, o as i64]])
            .collect();
        let actor = Params::new(&actor0, &actor_shapes, device);
        let critic = Params::new(&critic0, &critic_shapes, device);
        let target = Params::new(&critic0, &critic_shapes, device);
        let log_alpha = Params::new(&[0.0], &[vec![1]], device);
        let actor_opt = FlatAdam::new(&actor.flat, params.lr);
        let critic_opt = FlatAdam::new(&critic.flat, params.lr);
        let alpha_opt = FlatAdam::new(&log_alpha.flat, params.lr);
        Ok(Sac {
            layout,
            device,
            params,
            actor,
            critic,
            target,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            target_entropy: -(layout.act_dim as f64),
            rng: NoiseRng::new(aerl_proto::noise::derive_seed(seed, 1)),
            updates: 0,
        })
    }

    /// The actor blob in proto's layout (individual + log-std head).
    pub fn actor_blob(&self) -> Vec<f32> {
        to_vec(&self.actor.flat)
    }

    /// Overwrites the actor's trunk + mean head (the individual part) with `individual`.
    pub fn set_actor_individual(&mut self, individual: &[f32]) {
        assert_eq!(individual.len(), self.layout.individual_len());
        tch::no_grad(|| {
            self.actor
                .flat
                .narrow(0, 0, individual.len() as i64)
                .copy_(&Tensor::from_slice(individual).to_device(self.device));
        });
    }

    /// Current temperature `alpha = exp(log_alpha)`.
    pub fn alpha(&self) -> f64 {
        self.log_alpha.flat.exp().double_value(&[0])
    }

    /// Actor forward: `(mean, log_std)` for observations `[B, O]`.
    pub fn actor_forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        // Leaves in flat order: fc1 (w, b), fc2, mean, log_std.
        let p = &self.actor.leaves;
        let lin = |x: &Tensor, k: usize| x.linear(&p[2 * k], Some(&p[2 * k + 1]));
        let h = lin(&lin(obs, 0).relu(), 1).relu();
        (lin(&h, 2), lin(&h, 3))
    }

    /// A reparameterised tanh-Gaussian sample and its log-probability: `(a, log pi(a|s))`,
    /// `a = tanh(mean + std * eps)`, with the change of variables
    /// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`.
    pub fn sample(&mut self, obs: &Tensor) -> (Tensor, Tensor) {
        let (mean, log_std) = self.actor_forward(obs);
        let log_std = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
        let shape = mean.size();
        let eps: Vec<f32> = (0..shape.iter().product::<i64>()).map(|_| self.rng.standard_normal() as f32).collect();
        let eps = Tensor::from_slice(&eps).view(shape.as_slice()).to_device(self.device);
        let u = &mean + log_std.exp() * &eps;
        let gauss = (eps.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float);
        // log|det d tanh(u)/du| = sum log(1 - tanh(u)^2).
        let log_det = ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2).sum_dim_intlist(-1, false, Kind::Float) * -2.0;
        (u.tanh(), gauss - log_det)
    }

    /// Twin critic forward with parameters `p` (weights `[2, in, out]` and biases `[2, 1, out]`
    /// per layer): `[2, B]` Q-values for `(s, a)`.
    fn q(p: &[Tensor], obs: &Tensor, act: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        let b = x.size()[0];
        let mut h = x.unsqueeze(0).expand([2, b, x.size()[1]], false);
        let layers = p.len() / 2;
        for k in 0..layers {
            h = p[2 * k + 1].baddbmm(&h, &p[2 * k], 1.0, 1.0);
            if k + 1 < layers {
                h = h.relu();
            }
        }
        h.squeeze_dim(-1)
    }

    /// One SAC update on `batch`. With `best = Some(phi_best)` the actor loss gets the policy
    /// direction `D(phi_RL, phi_best)` (Eq. 9) over the individual part of the actor.
    pub fn update(&mut self, batch: &Batch, best: Option<&Tensor>) -> UpdateStats {
        let (gamma, tau) = (self.params.gamma, self.params.tau);
        let alpha = self.log_alpha.flat.exp();
        // Critic: y = r + gamma (1 - terminated) (min_j Q'_j(s', a') - alpha log pi(a'|s')).
        let y = tch::no_grad(|| {
            let (a2, logp2) = self.sample(&batch.next_obs);
            let q2 = Self::q(&self.target.consts, &batch.next_obs, &a2).min_dim(0, false).0;
            &batch.reward + (1.0 - &batch.terminated) * gamma * (q2 - &alpha * logp2)
        });
        let q = Self::q(&self.critic.leaves, &batch.obs, &batch.act);
        let critic_loss: Tensor = (q.get(0).mse_loss(&y, Reduction::Mean) + q.get(1).mse_loss(&y, Reduction::Mean)) * 0.5;
        self.critic.descend(&mut self.critic_opt, &critic_loss);

        // Actor: E[alpha log pi(a|s) - min_j Q_j(s, a)] + D(phi_RL, phi_best).
        let (a, logp) = self.sample(&batch.obs);
        // The critic's weights are constants here: the actor loss needs dQ/da only, so no weight
        // gradients of the critics are computed for it.
        let qpi = Self::q(&self.critic.consts, &batch.obs, &a).min_dim(0, false).0;
        let mut actor_loss = (&alpha * &logp - qpi).mean(Kind::Float);
        let mut direction = 0.0;
        if let Some(best) = best {
            let d = self.direction_term(best);
            direction = d.double_value(&[]);
            actor_loss = actor_loss + d;
        }
        self.actor.descend(&mut self.actor_opt, &actor_loss);

        // Temperature: minimise -log_alpha (log pi + target entropy).
        let alpha_loss = -(&self.log_alpha.leaves[0] * (logp.detach() + self.target_entropy)).mean(Kind::Float);
        self.log_alpha.descend(&mut self.alpha_opt, &alpha_loss);

        tch::no_grad(|| {
            let _ = self.target.flat.lerp_(&self.critic.flat, tau);
        });
        self.updates += 1;
        UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            alpha_loss: alpha_loss.double_value(&[]),
            alpha: self.alpha(),
            direction,
        }
    }

    /// Eq. 7 (`kappa ||phi_RL - phi_best||_1`) or Eq. 8 (`kappa ||phi_RL - phi_best||_2`) over the
    /// actor's individual part; `phi_best` is a constant. Its gradient is Eq. 11 / Eq. 12.
    pub fn direction_term(&self, best: &Tensor) -> Tensor {
        // The individual part: the leading leaves, a weight and a bias per layer of an individual.
        let n = 2 * self.layout.individual_layers().len();
        let individual: Vec<Tensor> = self.actor.leaves[..n].iter().map(|t| t.view([-1])).collect();
        let diff = Tensor::cat(&individual, 0) - best;
        let kappa = self.params.kappa;
        match self.params.direction {
            Direction::L1 => diff.abs().sum(Kind::Float) * kappa,
            Direction::L2 => diff.norm() * kappa,
            Direction::None => Tensor::zeros([], (Kind::Float, self.device)),
        }
    }

    /// Everything needed to continue exactly: parameters, target, optimizer moments, the
    /// sampling stream and the update count.
    pub fn state(&self) -> SacState {
        SacState {
            actor: to_vec(&self.actor.flat),
            critic: to_vec(&self.critic.flat),
            target: to_vec(&self.target.flat),
            log_alpha: to_vec(&self.log_alpha.flat)[0],
            actor_opt: self.actor_opt.state(),
            critic_opt: self.critic_opt.state(),
            alpha_opt: self.alpha_opt.state(),
            rng: self.rng.clone(),
            updates: self.updates,
        }
    }

    /// Restores a [`Sac::state`] into a learner of the same layout.
    pub fn restore(&mut self, s: &SacState) -> anyhow::Result<()> {
        let check = |what: &str, got: usize, want: usize| {
            anyhow::ensure!(got == want, "checkpoint's {what} has {got} values, this network {want}");
            Ok(())
        };
        check("actor", s.actor.len(), self.layout.actor_len())?;
        check("critic", s.critic.len(), critic_len(&self.layout))?;
        check("target critic", s.target.len(), critic_len(&self.layout))?;
        let dev = self.device;
        tch::no_grad(|| {
            self.actor.flat.copy_(&Tensor::from_slice(&s.actor).to_device(dev));
            self.critic.flat.copy_(&Tensor::from_slice(&s.critic).to_device(dev));
            self.target.flat.copy_(&Tensor::from_slice(&s.target).to_device(dev));
            self.log_alpha.flat.copy_(&Tensor::from_slice(&[s.log_alpha]).to_device(dev));
        });
        self.actor_opt.restore(&s.actor_opt, dev)?;
        self.critic_opt.restore(&s.critic_opt, dev)?;
        self.alpha_opt.restore(&s.alpha_opt, dev)?;
        self.rng = s.rng.clone();
        self.updates = s.updates;
        Ok(())
    }

    /// The gradient of the direction term with respect to the whole actor (for tests).
    pub fn direction_gradient(&mut self, best: &Tensor) -> Vec<f32> {
        if self.params.direction == Direction::None {
            return vec![0.0; self.layout.actor_len()];
        }
        to_vec(&self.actor.gradient(&self.direction_term(best)))
    }

    /// A constant tensor of an individual (`phi_best`), on the learner's device.
    pub fn constant(&self, individual: &[f32]) -> Tensor {
        Tensor::from_slice(individual).to_device(self.device)
    }
}

/// Gives torch every core of this machine, whatever the number of local workers: the learner
/// spends its time in the SAC phase, while the workers only run the next generation's ES
/// individuals; and a thread count that followed the workers would make the run depend on them
/// (some of the update's matrix products, e.g. the gradient of 6-row action heads, split their
/// sums by thread).
pub fn use_every_core() {
    tch::set_num_threads(std::thread::available_parallelism().map_or(1, |n| n.get()) as i32);
}

/// The learner's torch device for `device` = `"auto"` (CUDA if torch sees a device, else the
/// CPU), `"cpu"` or `"cuda"`, logged with what this libtorch carries; `"cuda"` without a CUDA
/// device is an error that says why.
pub fn select_device(device: &str) -> anyhow::Result<Device> {
    let loaded = if device == "cpu" { Err("not loaded (device = cpu)".to_string()) } else { load_torch_cuda() };
    // torch's hasCUDA is "the CUDA backend is loaded and finds a device".
    let libtorch = match loaded {
        Ok(()) if tch::utils::has_cuda() => format!(
            "torch's CUDA library is loaded (CUDA runtime {}, cuDNN {}), {} device(s) visible",
            cuda_version(tch::utils::version_cudart()),
            tch::utils::version_cudnn(),
            tch::Cuda::device_count()
        ),
        Ok(()) => "torch's CUDA library is loaded, but CUDA finds no device: no NVIDIA driver, or no GPU passed in".to_string(),
        Err(why) => format!("torch's CUDA library libtorch_cuda.so is {why}: a CPU-only libtorch or image (the learner-cuda image has it)"),
    };
    let chosen = match device {
        "cpu" => Device::Cpu,
        "cuda" | "auto" if tch::Cuda::is_available() => Device::Cuda(0),
        "cuda" => anyhow::bail!(
            "device = \"cuda\", but torch sees no CUDA device ({libtorch}): check the NVIDIA driver (nvidia-smi) and, in a \
             container, that the GPU is passed in (docker: deploy/compose/gpu.yml or --gpus all; Kubernetes: nvidia.com/gpu); \
             or train on the CPU with --device cpu (or auto)"
        ),
        "auto" => Device::Cpu,
        other => anyhow::bail!("device = {other:?}; expected \"auto\", \"cpu\" or \"cuda\""),
    };
    tracing::info!("learner device: {} ({device} requested; {libtorch})", if chosen == Device::Cpu { "cpu".to_string() } else { "cuda:0".to_string() });
    Ok(chosen)
}

/// Loads torch's CUDA library, which registers its CUDA backend. The binary links only
/// `libtorch_cpu` (nothing of the CUDA library is called by name, so the linker drops it), which
/// keeps one binary for CPU and CUDA images: CUDA is loaded here, when a device may use it.
fn load_torch_cuda() -> Result<(), String> {
    use std::ffi::{CStr, c_char, c_int, c_void};
    unsafe extern "C" {
        fn dlopen(filename: *const c_char, flags: c_int) -> *mut c_void;
        fn dlerror() -> *const c_char;
    }
    const RTLD_NOW: c_int = 2;
    const RTLD_GLOBAL: c_int = 0x100;
    // SAFETY: dlopen with a NUL-terminated name; the handle is kept for the process's lifetime
    // (torch's backend stays registered); dlerror's message is copied at once.
    unsafe {
        if !dlopen(c"libtorch_cuda.so".as_ptr(), RTLD_NOW | RTLD_GLOBAL).is_null() {
            return Ok(());
        }
        let e = dlerror();
        Err(if e.is_null() { "missing".to_string() } else { format!("missing ({})", CStr::from_ptr(e).to_string_lossy()) })
    }
}

/// `12080` -> `12.8`: CUDA's version numbers as people write them.
fn cuda_version(v: i64) -> String {
    format!("{}.{}", v / 1000, (v % 1000) / 10)
}

/// Makes glibc keep freed blocks for reuse instead of giving them back to the kernel. An update
/// allocates and frees dozens of 0.5 MB tensors; by default glibc maps each one fresh (or trims
/// the heap after it is freed), so every update paid page faults on zero-filled pages: about a
/// tenth of its time on CPU. The cost is that the learner keeps up to `TRIM` of freed heap.
fn keep_freed_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // glibc's <malloc.h>.
            const M_TRIM_THRESHOLD: i32 = -1;
            const M_MMAP_THRESHOLD: i32 = -3;
            /// Blocks up to this size come from the heap (glibc's largest allowed value).
            const MMAP: i32 = 32 << 20;
            /// Freed memory at the top of the heap kept before trimming.
            const TRIM: i32 = 512 << 20;
            unsafe extern "C" {
                fn mallopt(param: i32, value: i32) -> i32;
            }
            // SAFETY: mallopt only sets allocator parameters; a refused value (0) changes nothing.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, MMAP);
                mallopt(M_TRIM_THRESHOLD, TRIM);
            }
        });
    }
}

/// The values of a contiguous f32 CPU tensor as a mutable slice.
///
/// # Safety
/// The caller holds no other reference to the tensor's storage while the slice lives.
unsafe fn cpu_f32<'a>(t: &'a Tensor) -> &'a mut [f32] {
    assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(), "a contiguous f32 CPU tensor");
    let n = t.numel();
    // SAFETY: `data_ptr` points at `n` f32 values (checked above) that live as long as `t`.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.detach().to_device(Device::Cpu).view([-1])).expect("f32 tensor")
}

/// The SAC learner's state (see [`Sac::state`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacState {
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
    pub target: Vec<f32>,
    pub log_alpha: f32,
    pub actor_opt: AdamState,
    pub critic_opt: AdamState,
    pub alpha_opt: AdamState,
    pub rng: NoiseRng,
    pub updates: u64,
}

/// Moments and step count of a [`FlatAdam`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamState {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
}

/// PyTorch's Adam (betas 0.9, 0.999, eps 1e-8, no weight decay) over one flat parameter tensor,
/// with its state in the open so that checkpoints hold it.
struct FlatAdam {
    lr: f64,
    m: Tensor,
    v: Tensor,
    t: u64,
}

impl FlatAdam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(param: &Tensor, lr: f64) -> Self {
        FlatAdam { lr, m: param.detach().zeros_like(), v: param.detach().zeros_like(), t: 0 }
    }

    /// Bias corrections of step `t` (after counting it): `(lr / (1 - b1^t), sqrt(1 - b2^t))`.
    fn next_step(&mut self) -> (f64, f64) {
        self.t += 1;
        let bc1 = 1.0 - Self::BETA1.powi(self.t as i32);
        let bc2 = 1.0 - Self::BETA2.powi(self.t as i32);
        (self.lr / bc1, bc2.sqrt())
    }

    /// With gradient `g`: `m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
    /// p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`, in torch operations (any device).
    fn step(&mut self, param: &Tensor, g: &Tensor) {
        let (step, sqrt_bc2) = self.next_step();
        tch::no_grad(|| {
            // In place, two temporaries: m, v as lerps towards g, g^2; then
            // p += m / d with d = -(sqrt(v) / sqrt(bc2) + eps) / step.
            let _ = self.m.lerp_(g, 1.0 - Self::BETA1);
            let _ = self.v.lerp_(&g.square(), 1.0 - Self::BETA2);
            let mut d = self.v.sqrt();
            let _ = d.g_div_scalar_(sqrt_bc2).g_add_scalar_(Self::EPS).g_mul_scalar_(-1.0 / step);
            let _ = param.shallow_clone().addcdiv_(&self.m, &d);
        });
    }

    /// [`FlatAdam::step`] on the CPU in one pass over parameters, moments and the gradients
    /// `grads` of the tensors `leaves` (flat order; an undefined gradient is zero), instead of
    /// eight passes and a concatenation of torch operations: the same formula in f32.
    fn step_cpu(&mut self, param: &Tensor, leaves: &[Tensor], grads: &[Tensor]) {
        let (step, sqrt_bc2) = self.next_step();
        let (b1, b2) = ((1.0 - Self::BETA1) as f32, (1.0 - Self::BETA2) as f32);
        let (step, inv_sqrt_bc2, eps) = (step as f32, (1.0 / sqrt_bc2) as f32, Self::EPS as f32);
        // SAFETY: parameters and moments are distinct contiguous f32 CPU tensors of their own
        // storage (checked in `cpu_f32`), and no other reference to them lives during the loop.
        let (p, m, v) = unsafe { (cpu_f32(param), cpu_f32(&self.m), cpu_f32(&self.v)) };
        let mut off = 0;
        for (leaf, g) in leaves.iter().zip(grads) {
            let len = leaf.numel();
            let g = g.defined().then(|| g.contiguous());
            // SAFETY: a contiguous f32 CPU gradient of `len` values, read only.
            let g: Option<&[f32]> = g.as_ref().map(|g| unsafe { &*cpu_f32(g) });
            let (p, m, v) = (&mut p[off..off + len], &mut m[off..off + len], &mut v[off..off + len]);
            let adam = |p: &mut f32, m: &mut f32, v: &mut f32, g: f32| {
                *m += b1 * (g - *m);
                *v += b2 * (g * g - *v);
                *p -= step * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
            };
            let pmv = p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut());
            match g {
                Some(g) => {
                    assert_eq!(g.len(), len, "a gradient of its tensor's size");
                    pmv.zip(g).for_each(|(((p, m), v), &g)| adam(p, m, v, g));
                }
                None => pmv.for_each(|((p, m), v)| adam(p, m, v, 0.0)),
            }
            off += len;
        }
        assert_eq!(off, p.len(), "the tensors must cover the parameters");
    }

    fn state(&self) -> AdamState {
        AdamState { m: to_vec(&self.m), v: to_vec(&self.v), t: self.t }
    }

    fn restore(&mut self, s: &AdamState, device: Device) -> anyhow::Result<()> {
        let n = self.m.numel();
        anyhow::ensure!(s.m.len() == n && s.v.len() == n, "checkpoint's optimizer state has {} values, the network {n}", s.m.len());
        tch::no_grad(|| {
            self.m.copy_(&Tensor::from_slice(&s.m).to_device(device));
            self.v.copy_(&Tensor::from_slice(&s.v).to_device(device));
        });
        self.t = s.t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pass CPU Adam is torch's Adam: the same moments and parameters as the
    /// torch-operation step over several steps (to f32 rounding, which torch's fused
    /// multiply-adds do their own way), an undefined gradient counting as zero.
    #[test]
    fn the_one_pass_cpu_adam_is_the_torch_operation_adam() {
        let mut rng = NoiseRng::new(3);
        let values: Vec<f32> = (0..700).map(|_| rng.standard_normal() as f32).collect();
        let (a, b) = (Tensor::from_slice(&values), Tensor::from_slice(&values));
        let leaves = [a.narrow(0, 0, 500), a.narrow(0, 500, 200)];
        let (mut fused, mut reference) = (FlatAdam::new(&a, 3e-4), FlatAdam::new(&b, 3e-4));
        for t in 0..6 {
            let g: Vec<f32> = (0..700).map(|_| rng.standard_normal() as f32).collect();
            let g = Tensor::from_slice(&g);
            // Every other step the second tensor has no gradient.
            let second = if t % 2 == 0 { g.narrow(0, 500, 200) } else { Tensor::new() };
            let flat = if t % 2 == 0 { g.shallow_clone() } else { Tensor::cat(&[g.narrow(0, 0, 500), Tensor::zeros([200], (Kind::Float, Device::Cpu))], 0) };
            fused.step_cpu(&a, &leaves, &[g.narrow(0, 0, 500), second]);
            reference.step(&b, &flat);
        }
        for (what, x, y) in [("parameters", &a, &b), ("m", &fused.m, &reference.m), ("v", &fused.v, &reference.v)] {
            let (x, y) = (to_vec(x), to_vec(y));
            for (i, (p, q)) in x.iter().zip(&y).enumerate() {
                assert!((p - q).abs() <= 1e-5 * q.abs().max(1e-3), "{what}[{i}]: {p} vs {q}");
            }
        }
        assert!(to_vec(&a) != values, "the parameters moved");
    }
}
