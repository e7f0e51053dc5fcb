//! Parameter-diversity snapshots (paper Fig. 7, 8): every `diversity_every` generations, the
//! first-layer weights of every individual of the population, with its kind, as
//! `diversity/gen-GGGGGGGG.safetensors` (tensor `fc1` of shape `[individuals, H1 * obs]`,
//! metadata `kinds` = comma-separated `rl`/`cx`/`es`, `generation`). `aerl plot
//! --diversity` embeds them with t-SNE.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use safetensors::tensor::{Dtype, SafeTensors, TensorView, serialize_to_file};

/// One individual's snapshot.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    pub generation: u64,
    pub kind: String,
    pub fc1: Vec<f32>,
}

/// Writes one generation's snapshot into `run_dir/diversity/`: row `i` of `fc1` is an
/// individual of kind `kinds[i]` (its label: `rl`, `cx` or `es`).
pub fn write(run_dir: &Path, generation: u64, kinds: &[&str], fc1: &[Vec<f32>]) -> anyhow::Result<PathBuf> {
    let dir = run_dir.join("diversity");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let width = fc1.first().map_or(0, Vec::len);
    anyhow::ensure!(
        kinds.len() == fc1.len() && fc1.iter().all(|r| r.len() == width),
        "diversity snapshot rows of unequal shapes"
    );
    let bytes: Vec<u8> = fc1.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    let view = TensorView::new(Dtype::F32, vec![fc1.len(), width], &bytes).expect("shape matches data");
    let meta: HashMap<String, String> =
        [("kinds".to_string(), kinds.join(",")), ("generation".to_string(), generation.to_string())].into();
    let path = dir.join(format!("gen-{generation:08}.safetensors"));
    serialize_to_file([("fc1".to_string(), view)], &Some(meta), &path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Every snapshot of a run, in generation order.
pub fn read(run_dir: &Path) -> anyhow::Result<Vec<Snapshot>> {
    let dir = run_dir.join("diversity");
    let mut files: Vec<PathBuf> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect(),
        Err(_) => Vec::new(),
    };
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let bytes = std::fs::read(&f).with_context(|| format!("cannot read {}", f.display()))?;
        let bad = |what: &str| anyhow::anyhow!("{} is not a diversity snapshot: {what}", f.display());
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|_| bad("not safetensors"))?;
        let info = meta.metadata().clone().ok_or_else(|| bad("no metadata"))?;
        let generation: u64 =
            info.get("generation").and_then(|g| g.parse().ok()).ok_or_else(|| bad("no generation"))?;
        // Snapshots written before the kinds had their short labels say `crossover`.
        let kinds: Vec<String> = info
            .get("kinds")
            .ok_or_else(|| bad("no kinds"))?
            .split(',')
            .map(|k| if k == "crossover" { "cx" } else { k }.to_string())
            .collect();
        let st = SafeTensors::deserialize(&bytes).map_err(|_| bad("unreadable tensors"))?;
        let t = st.tensor("fc1").map_err(|_| bad("no fc1 tensor"))?;
        let shape = t.shape().to_vec();
        if t.dtype() != Dtype::F32 || shape.len() != 2 || shape[0] != kinds.len() {
            return Err(bad("fc1 is not f32 [individuals, weights]"));
        }
        let values: Vec<f32> = t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        for (row, kind) in values.chunks_exact(shape[1]).zip(kinds) {
            out.push(Snapshot { generation, kind, fc1: row.to_vec() });
        }
    }
    Ok(out)
}
