//! The SAC update on CUDA against the CPU path: two learners of one seed, one on the CPU (its
//! one-pass kernels, two threads) and one on the device (torch operations), run the same
//! minibatches at the paper's sizes (HalfCheetah-v5, 256 wide, batch 256, the L2 direction on).
//!
//! - After the first update, each network's gradient (Adam's first moment `m = (1 - beta_1) g`,
//!   read from the learners' states) agrees within `1e-4` of its largest value, the tolerance the
//!   hand-written gradients meet against autograd.
//! - Over 20 updates, every update's critic, actor and temperature losses agree within `1e-3`
//!   relative (the devices sum in their own orders, and the difference grows update by update).
//!
//! Run: `scripts/check-cuda.sh` (`--device cpu` runs both on the CPU, a dry run of the check).
//! Exit status: 0 the paths agree, 1 they do not, 2 no such device.

use std::process::ExitCode;

use aerl_master::algo::sac::{Direction, Minibatch, Sac, SacParams, SacState};
use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use tch::{Device, Tensor};

const UPDATES: usize = 20;
const GRADIENT_TOLERANCE: f64 = 1e-4;
const LOSS_TOLERANCE: f64 = 1e-3;

/// A minibatch of `rows` random transitions on `device`, the same for a seed on every device.
fn minibatch(layout: &PolicyLayout, rows: i64, rng: &mut NoiseRng, device: Device) -> Minibatch {
    let mut normal = |shape: &[i64]| {
        let n: i64 = shape.iter().product();
        Tensor::from_slice(&(0..n).map(|_| rng.standard_normal() as f32).collect::<Vec<_>>()).view(shape)
    };
    let (o, a) = (layout.obs_dim as i64, layout.act_dim as i64);
    let terminated = Tensor::from_slice(&(0..rows).map(|i| (i % 9 == 4) as i32 as f32).collect::<Vec<_>>());
    let b = Minibatch {
        obs: normal(&[rows, o]),
        act: normal(&[rows, a]).tanh(),
        reward: normal(&[rows]),
        next_obs: normal(&[rows, o]),
        terminated,
    };
    Minibatch {
        obs: b.obs.to_device(device),
        act: b.act.to_device(device),
        reward: b.reward.to_device(device),
        next_obs: b.next_obs.to_device(device),
        terminated: b.terminated.to_device(device),
    }
}

/// The largest difference between `a` and `b` over the largest magnitude of `b`.
fn relative(a: &[f32], b: &[f32]) -> f64 {
    let scale = b.iter().fold(0f64, |m, &x| m.max(x.abs() as f64));
    a.iter().zip(b).fold(0f64, |m, (&x, &y)| m.max((x - y).abs() as f64)) / scale.max(f64::MIN_POSITIVE)
}

fn main() -> ExitCode {
    let device_name = std::env::args().skip_while(|a| a != "--device").nth(1).unwrap_or_else(|| "cuda".into());
    aerl_node::session::init_logs(false);
    let (cpu, other) = match (aerl_master::learner::prepare("cpu"), aerl_master::learner::prepare(&device_name)) {
        (Ok(cpu), Ok(other)) => (cpu, other),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("check_cuda: {e:#}");
            return ExitCode::from(2);
        }
    };
    let layout = PolicyLayout::paper(17, 6);
    let params =
        SacParams { lr: 3e-4, gamma: 0.99, tau: 0.005, direction: Direction::L2, kappa: 0.01, squash_epsilon: 0.0 };
    let (mut here, mut there) = match (Sac::new(layout, params, cpu, 3), Sac::new(layout, params, other, 3)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("check_cuda: {e:#}");
            return ExitCode::from(2);
        }
    };
    let best: Vec<f32> = here.actor_blob()[..layout.individual_len()].iter().map(|v| v + 0.01).collect();
    let (best_here, best_there) = (here.constant(&best), there.constant(&best));
    let (mut rng_here, mut rng_there) = (NoiseRng::new(17), NoiseRng::new(17));
    let mut ok = true;
    let mut worst_loss = 0f64;
    for u in 0..UPDATES {
        let (a, b) = (
            minibatch(&layout, 256, &mut rng_here, Device::Cpu),
            minibatch(&layout, 256, &mut rng_there, other.device()),
        );
        let (s, t) = (here.update(&a, Some(&best_here)), there.update(&b, Some(&best_there)));
        if u == 0 {
            let (x, y): (SacState, SacState) = (here.state(), there.state());
            for (what, p, q) in
                [("actor's", &x.actor_opt.m, &y.actor_opt.m), ("critics'", &x.critic_opt.m, &y.critic_opt.m)]
            {
                let d = relative(q, p);
                println!(
                    "first update, the {what} gradient: {device_name} differs from cpu by {d:.2e} of its largest value (tolerance {GRADIENT_TOLERANCE:.0e})"
                );
                ok &= d <= GRADIENT_TOLERANCE;
            }
        }
        for (what, p, q) in [
            ("critic loss", s.critic_loss, t.critic_loss),
            ("actor loss", s.actor_loss, t.actor_loss),
            ("alpha loss", s.alpha_loss, t.alpha_loss),
        ] {
            let d = (p - q).abs() / p.abs().max(1e-6);
            worst_loss = worst_loss.max(d);
            if d > LOSS_TOLERANCE {
                println!(
                    "update {u}: {what} {q} on {device_name}, {p} on cpu (relative {d:.2e}, tolerance {LOSS_TOLERANCE:.0e})"
                );
                ok = false;
            }
        }
    }
    println!("over {UPDATES} updates the losses on {device_name} differ from cpu by at most {worst_loss:.2e} relative");
    println!("check_cuda: {}", if ok { "the paths agree" } else { "the paths DISAGREE" });
    if ok { ExitCode::SUCCESS } else { ExitCode::from(1) }
}
