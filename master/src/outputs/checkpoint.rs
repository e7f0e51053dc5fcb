//! Checkpoints: the learner's whole state in one file per checkpoint, written atomically (a
//! temporary file, fsync, rename, fsync of the directory; the newest two kept), and read back
//! only if intact and of this run's configuration.
//!
//! File layout: `AERLCKPT` magic, format version (u32), config hash (u64), payload length (u64),
//! payload checksum (u64, FNV-1a), then the payload (bincode 2 of [`crate::trainer::TrainerState`]).

use std::path::{Path, PathBuf};

use serde::{Serialize, de::DeserializeOwned};

const MAGIC: &[u8; 8] = b"AERLCKPT";
/// Version of the checkpoint format.
pub const FORMAT_VERSION: u32 = 4;
const HEADER: usize = 8 + 4 + 8 + 8 + 8;
/// How many checkpoints are kept.
const KEEP: usize = 2;

/// Why a checkpoint cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: cannot read it: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not an AERL checkpoint (bad magic)")]
    NotACheckpoint { path: PathBuf },
    #[error("{path}: truncated: {got} bytes, the header announces {want}")]
    Truncated { path: PathBuf, got: usize, want: usize },
    #[error("{path}: checkpoint format {got}, this build reads {FORMAT_VERSION}")]
    Version { path: PathBuf, got: u32 },
    #[error(
        "{path}: written for another configuration (config hash {got:016x}, this run's config.toml hashes to {want:016x})"
    )]
    ConfigMismatch { path: PathBuf, got: u64, want: u64 },
    #[error("{path}: corrupt: the payload's checksum does not match")]
    Corrupt { path: PathBuf },
    #[error("{path}: corrupt: {reason}")]
    Decode { path: PathBuf, reason: String },
}

/// FNV-1a 64 over bytes (checksums and the config hash; not for security).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `checkpoint-GGGGGGGG.ckpt` for the state after `generation` generations.
pub fn file_name(generation: u64) -> String {
    format!("checkpoint-{generation:08}.ckpt")
}

/// The checkpoints in `dir`, newest (highest generation) first.
pub fn list(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let g = name.strip_prefix("checkpoint-")?.strip_suffix(".ckpt")?.parse().ok()?;
            Some((g, e.path()))
        })
        .collect();
    found.sort_by_key(|&(g, _)| std::cmp::Reverse(g));
    found.into_iter().map(|(_, p)| p).collect()
}

/// Writes `state` as the checkpoint of `generation` in `dir`, atomically, then removes all but
/// the newest two.
pub fn write<T: Serialize>(dir: &Path, generation: u64, config_hash: u64, state: &T) -> anyhow::Result<PathBuf> {
    let payload = aerl_proto::codec::encode_file(state)?;
    let mut bytes = Vec::with_capacity(HEADER + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&config_hash.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&fnv1a(&payload).to_le_bytes());
    bytes.extend_from_slice(&payload);
    let path = dir.join(file_name(generation));
    super::write_atomic(&path, &bytes)?;
    for old in list(dir).into_iter().skip(KEEP) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}

/// Reads a checkpoint, refusing one that is truncated, corrupt, of another format or of
/// another configuration.
pub fn read<T: DeserializeOwned>(path: &Path, config_hash: u64) -> Result<T, CheckpointError> {
    let p = || path.to_path_buf();
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io { path: p(), source })?;
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err(if bytes.len() < HEADER && bytes.starts_with(&MAGIC[..bytes.len().min(8)]) {
            CheckpointError::Truncated { path: p(), got: bytes.len(), want: HEADER }
        } else {
            CheckpointError::NotACheckpoint { path: p() }
        });
    }
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap());
    let version = u32_at(8);
    if version != FORMAT_VERSION {
        return Err(CheckpointError::Version { path: p(), got: version });
    }
    let (hash, len, sum) = (u64_at(12), u64_at(20) as usize, u64_at(28));
    if bytes.len() != HEADER + len {
        return Err(CheckpointError::Truncated { path: p(), got: bytes.len(), want: HEADER + len });
    }
    if hash != config_hash {
        return Err(CheckpointError::ConfigMismatch { path: p(), got: hash, want: config_hash });
    }
    let payload = &bytes[HEADER..];
    if fnv1a(payload) != sum {
        return Err(CheckpointError::Corrupt { path: p() });
    }
    aerl_proto::codec::decode_file(payload).map_err(|e| CheckpointError::Decode { path: p(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_atomically_keeps_two_and_refuses_damage() {
        let dir = std::env::temp_dir().join(format!("aerl-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for g in 1..=4u64 {
            write(&dir, g, 7, &vec![g; 1000]).unwrap();
        }
        let kept = list(&dir);
        assert_eq!(
            kept.iter().map(|p| p.file_name().unwrap().to_str().unwrap().to_string()).collect::<Vec<_>>(),
            vec![file_name(4), file_name(3)]
        );
        assert_eq!(read::<Vec<u64>>(&kept[0], 7).unwrap(), vec![4; 1000]);
        assert!(matches!(read::<Vec<u64>>(&kept[0], 8), Err(CheckpointError::ConfigMismatch { .. })));
        let mut bytes = std::fs::read(&kept[0]).unwrap();
        bytes[HEADER + 10] ^= 0x40;
        std::fs::write(&kept[0], &bytes).unwrap();
        let e = read::<Vec<u64>>(&kept[0], 7).unwrap_err();
        assert!(
            matches!(e, CheckpointError::Corrupt { .. }) && e.to_string().contains("checkpoint-00000004.ckpt"),
            "{e}"
        );
        std::fs::write(&kept[0], &bytes[..bytes.len() / 2]).unwrap();
        assert!(matches!(read::<Vec<u64>>(&kept[0], 7), Err(CheckpointError::Truncated { .. })));
        std::fs::write(&kept[0], b"AERL").unwrap();
        assert!(matches!(read::<Vec<u64>>(&kept[0], 7), Err(CheckpointError::Truncated { .. })));
        std::fs::write(&kept[0], b"hello, world, this is not a checkpoint at all").unwrap();
        assert!(matches!(read::<Vec<u64>>(&kept[0], 7), Err(CheckpointError::NotACheckpoint { .. })));
        assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e.unwrap().file_name().to_str().unwrap().ends_with(".tmp")));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
