//! Policies on disk: safetensors holding the individual (trunk + mean head) under proto's
//! tensor names, with metadata (`env`, dimensions, layout version, action scaling), loadable
//! from PyTorch with `safetensors.torch.load_file` into a module declaring `fc1, fc2, mean`.

use std::collections::HashMap;
use std::path::Path;

use aerl_proto::layout::PolicyLayout;
use aerl_worker::EnvId;
use anyhow::Context;
use safetensors::tensor::{Dtype, SafeTensors, TensorView, serialize};

/// Version of the on-disk layout (the tensor names and their order).
pub const POLICY_FILE_VERSION: &str = "1";

/// Writes `individual` for the environment `env` to `path`.
pub fn write(path: &Path, layout: PolicyLayout, individual: &[f32], env: EnvId) -> anyhow::Result<()> {
    anyhow::ensure!(
        individual.len() == layout.individual_len(),
        "policy of {} values, layout takes {}",
        individual.len(),
        layout.individual_len()
    );
    let bytes: Vec<u8> = individual.iter().flat_map(|v| v.to_le_bytes()).collect();
    let tensors: Vec<(String, TensorView<'_>)> = layout
        .tensors(false)
        .into_iter()
        .map(|(name, shape, offset)| {
            let n: usize = shape.iter().product();
            let view =
                TensorView::new(Dtype::F32, shape, &bytes[4 * offset..4 * (offset + n)]).expect("shape matches data");
            (name.to_string(), view)
        })
        .collect();
    let metadata: HashMap<String, String> = [
        ("env", env.id().to_string()),
        ("obs_dim", layout.obs_dim.to_string()),
        ("act_dim", layout.act_dim.to_string()),
        ("hidden", format!("{},{}", layout.hidden[0], layout.hidden[1])),
        ("layout_version", POLICY_FILE_VERSION.to_string()),
        ("action", "low + (tanh(mean) + 1) / 2 * (high - low), per Gymnasium's actuator_ctrlrange".to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let bytes = serialize(tensors, &Some(metadata))
        .map_err(|e| anyhow::anyhow!("cannot encode policy {}: {e:?}", path.display()))?;
    super::write_atomic(path, &bytes)
}

/// A policy read back: its environment, layout and individual.
#[derive(Clone, Debug)]
pub struct PolicyFile {
    pub env: EnvId,
    pub layout: PolicyLayout,
    pub individual: Vec<f32>,
}

/// Reads a policy written by [`write`](fn@write), checking every tensor's name, dtype and shape.
pub fn read(path: &Path) -> anyhow::Result<PolicyFile> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read policy {}", path.display()))?;
    let bad = |what: String| anyhow::anyhow!("{} is not an AERL policy: {what}", path.display());
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(format!("not a safetensors file ({e:?})")))?;
    let info = meta.metadata().clone().ok_or_else(|| bad("no metadata".into()))?;
    let get = |k: &str| info.get(k).cloned().ok_or_else(|| bad(format!("metadata has no {k:?}")));
    let version = get("layout_version")?;
    if version != POLICY_FILE_VERSION {
        return Err(bad(format!("layout version {version}, this build reads {POLICY_FILE_VERSION}")));
    }
    // Files written before the key was `env` name it `task`.
    let env: EnvId = get("env").or_else(|_| get("task"))?.parse().map_err(|e| bad(format!("{e}")))?;
    let hidden: Vec<usize> = get("hidden")?
        .split(',')
        .map(|h| h.trim().parse())
        .collect::<Result<_, _>>()
        .map_err(|e| bad(format!("hidden: {e}")))?;
    if hidden.len() != 2 {
        return Err(bad(format!("hidden must hold two widths, got {hidden:?}")));
    }
    let layout = PolicyLayout { obs_dim: env.obs_dim(), act_dim: env.act_dim(), hidden: [hidden[0], hidden[1]] };
    let tensors = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("{e:?}")))?;
    let mut individual = vec![0f32; layout.individual_len()];
    for (name, shape, offset) in layout.tensors(false) {
        let t = tensors.tensor(name).map_err(|_| bad(format!("no tensor {name:?}")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
            return Err(bad(format!("{name} is {:?} {:?}, expected F32 {shape:?}", t.dtype(), t.shape())));
        }
        for (k, chunk) in t.data().chunks_exact(4).enumerate() {
            individual[offset + k] = f32::from_le_bytes(chunk.try_into().unwrap());
        }
    }
    Ok(PolicyFile { env, layout, individual })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let layout = PolicyLayout { obs_dim: 11, act_dim: 3, hidden: [8, 5] };
        let ind: Vec<f32> = (0..layout.individual_len()).map(|i| i as f32 * 0.5).collect();
        let path = std::env::temp_dir().join(format!("aerl-policy-{}.safetensors", std::process::id()));
        write(&path, layout, &ind, EnvId::Hopper).unwrap();
        let back = read(&path).unwrap();
        assert_eq!((back.env, back.layout, &back.individual), (EnvId::Hopper, layout, &ind));
        assert!(write(&path, layout, &ind[1..], EnvId::Hopper).is_err());
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 10);
        std::fs::write(&path, &bytes).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("is not an AERL policy"), "{e}");
        std::fs::write(&path, b"hello").unwrap();
        assert!(read(&path).unwrap_err().to_string().contains("not a safetensors file"));
        std::fs::remove_file(&path).unwrap();
    }
}
