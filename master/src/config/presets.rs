//! The presets as data: one TOML file each under `config/presets/`, checked in and built into
//! the binary. The paper's algorithm (`aesac.toml`, Table 1 and spec section 3 defaults) holds
//! every key; every other preset names the preset it is `based_on` and the keys it changes. A
//! file's first line, a comment, says in one line what the preset runs (`aerl presets`).

use anyhow::{Context, bail};

use super::Config;

/// Each preset's name and its file.
const FILES: [(&str, &str); 10] = [
    ("aesac", include_str!("presets/aesac.toml")),
    ("aesac-l1", include_str!("presets/aesac-l1.toml")),
    ("esac", include_str!("presets/esac.toml")),
    ("esac-adaptive", include_str!("presets/esac-adaptive.toml")),
    ("esac-l1", include_str!("presets/esac-l1.toml")),
    ("esac-l2", include_str!("presets/esac-l2.toml")),
    ("sac", include_str!("presets/sac.toml")),
    ("es", include_str!("presets/es.toml")),
    ("sac-more-data", include_str!("presets/sac-more-data.toml")),
    ("sac-perturbed", include_str!("presets/sac-perturbed.toml")),
];

/// The presets' names: the paper's algorithm, its comparisons and ablations, the controls.
pub fn names() -> impl Iterator<Item = &'static str> {
    FILES.iter().map(|(name, _)| *name)
}

/// What preset `name` runs, in one line (its file's first comment).
pub fn describe(name: &str) -> Option<&'static str> {
    let (_, text) = FILES.iter().find(|(n, _)| *n == name)?;
    text.lines().next().and_then(|l| l.strip_prefix("# "))
}

/// The configuration of preset `name`.
pub fn preset(name: &str) -> anyhow::Result<Config> {
    let Some((_, text)) = FILES.iter().find(|(n, _)| *n == name) else {
        bail!("unknown preset {name:?}; expected one of: {}", names().collect::<Vec<_>>().join(", "));
    };
    let file = format!("config/presets/{name}.toml");
    let mut table: toml::Table = toml::from_str(text).with_context(|| format!("{file} is not valid TOML"))?;
    let Some(base) = table.remove("based_on") else {
        return toml::Value::Table(table).try_into().with_context(|| format!("{file} is not a whole config"));
    };
    let base = base.as_str().with_context(|| format!("{file}: based_on must name a preset"))?;
    anyhow::ensure!(base != name, "{file} is based on itself");
    let mut cfg = preset(base)?;
    for (key, value) in table {
        cfg.set_value(&key, value).with_context(|| format!("in {file}"))?;
    }
    anyhow::ensure!(cfg.preset == name, "{file} names itself preset = {:?}", cfg.preset);
    Ok(cfg)
}
