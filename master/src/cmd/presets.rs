//! `aerl presets`: every preset, one line each: its name and what it runs.

/// Prints the presets, one per line.
pub fn run() -> anyhow::Result<()> {
    let names: Vec<&str> = crate::config::Config::presets().collect();
    let width = names.iter().map(|n| n.len()).max().unwrap_or(0);
    for name in names {
        let what = crate::config::Config::describe_preset(name).unwrap_or("");
        println!("{name:width$}  {what}");
    }
    Ok(())
}
