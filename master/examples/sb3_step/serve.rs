//! Our SAC learner inside Stable-Baselines3's training loop: `sb3_step --serve` holds a [`Sac`]
//! (our initial networks, our Gaussian draws, our update) and answers SB3's `train()` over a
//! pipe, so that everything else of a run is SB3's: the environment, the actions sampled to
//! collect, the replay buffer, its minibatches and the order of steps and updates.
//! `master/benches/sb3_learning.py --ours BIN` is the other end. Against SB3's own runs it says
//! whether a gap in return lies in the update (ours falls short inside SB3's loop) or in what
//! our trainer collects (ours matches SB3 there).
//!
//! The protocol, little-endian, on stdin and stdout:
//! - at start, ours writes one JSON line, `{"actor": [[NAME, OFFSET, [SHAPE...]], ...]}`: where
//!   each tensor of SB3's actor (`latent_pi.0.weight`, ...) lies in the actor blob, then the
//!   initial blob (`f32` each);
//! - each call, SB3 writes `n` (`u32`; 0 ends the run) and `n` minibatches, each `f32` rows of
//!   `obs`, `act`, `reward`, `next_obs`, `terminated` (`batch` rows each, in that order);
//! - ours makes one [`Sac::update`] per minibatch and writes the means over them of the critic,
//!   actor and temperature losses and of alpha before each update (SB3's `train/` values), alpha
//!   after the last update (`f64` each), then the actor blob.

use std::io::{BufRead, Read, Write};

use aerl_master::algo::sac::{Minibatch, Sac, SacParams};
use aerl_master::learner::LearnerDevice;
use aerl_proto::layout::PolicyLayout;
use anyhow::Context;
use tch::Tensor;

use super::harness::actor_places;

/// What one call of the protocol sends back besides the actor.
const STATS: usize = 5;

/// Reads `len` little-endian `f32`s.
fn read_f32s(input: &mut impl Read, len: usize) -> anyhow::Result<Vec<f32>> {
    let mut bytes = vec![0u8; 4 * len];
    input.read_exact(&mut bytes).context("SB3's side closed the pipe inside a minibatch")?;
    Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

fn write_f32s(output: &mut impl Write, values: &[f32]) -> std::io::Result<()> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    output.write_all(&bytes)
}

/// One minibatch of `batch` rows from the pipe, on the learner's device.
fn read_minibatch(input: &mut impl Read, layout: &PolicyLayout, batch: usize, sac: &Sac) -> anyhow::Result<Minibatch> {
    let (o, a, b) = (layout.obs_dim as i64, layout.act_dim as i64, batch as i64);
    let mut tensor = |width: i64| -> anyhow::Result<Tensor> {
        let values = read_f32s(input, batch * width as usize)?;
        Ok(Tensor::from_slice(&values).view([b, width]).to_device(sac.device))
    };
    let (obs, act, reward, next_obs, terminated) = (tensor(o)?, tensor(a)?, tensor(1)?, tensor(o)?, tensor(1)?);
    Ok(Minibatch { obs, act, reward: reward.view([-1]), next_obs, terminated: terminated.view([-1]) })
}

/// Serves SB3's `train()` calls (`input` and `output` are the pipe's ends: stdin and stdout)
/// with a fresh `Sac::new(layout, params, device, seed)` until SB3 sends 0 or closes the pipe.
pub fn serve(
    layout: PolicyLayout,
    params: SacParams,
    device: LearnerDevice,
    seed: u64,
    batch: usize,
    mut input: impl BufRead,
    mut output: impl Write,
) -> anyhow::Result<()> {
    let mut sac = Sac::new(layout, params, device, seed)?;
    // SB3 trains on one torch thread beside its collection; ours gets the same one core.
    sac.set_threads(1);
    let places = actor_places(&layout);
    let header = serde_json::json!({ "actor": places });
    writeln!(output, "{header}")?;
    write_f32s(&mut output, &sac.actor_blob())?;
    output.flush()?;
    loop {
        if input.fill_buf()?.is_empty() {
            return Ok(()); // SB3's side closed the pipe between calls: the run is over.
        }
        let mut count = [0u8; 4];
        input.read_exact(&mut count).context("SB3's side closed the pipe inside a call's count")?;
        let n = u32::from_le_bytes(count) as usize;
        if n == 0 {
            return Ok(());
        }
        let mut sums = [0f64; 4];
        for _ in 0..n {
            let minibatch = read_minibatch(&mut input, &layout, batch, &sac)?;
            let alpha = sac.alpha();
            let stats = sac.update(&minibatch, None);
            for (s, v) in sums.iter_mut().zip([stats.critic_loss, stats.actor_loss, stats.alpha_loss, alpha]) {
                *s += v;
            }
        }
        let mut reply: Vec<u8> = Vec::with_capacity(8 * STATS);
        for v in sums.map(|s| s / n as f64).into_iter().chain([sac.alpha()]) {
            reply.extend(v.to_le_bytes());
        }
        output.write_all(&reply)?;
        write_f32s(&mut output, &sac.actor_blob())?;
        output.flush()?;
    }
}
