//! `aerl credentials`: makes the credentials of a cluster's workers: one file per worker
//! identity (`workerK.cred`, for `aerl-worker --credentials`) and the learner's dictionary of all
//! of them (`learner.dict`, for `aerl train --credentials`), each readable by its owner only.

use std::path::PathBuf;

use aerl_node::credentials::{Credential, write_private};
use anyhow::Context;

#[derive(clap::Args)]
pub struct CredentialsArgs {
    /// A new (or empty) directory for the files.
    dir: PathBuf,
    /// Worker identities to make: worker0 .. worker(N-1). Workers that share one file share one
    /// identity: each can answer the tasks of the others.
    #[arg(long, default_value_t = 1, value_name = "N")]
    workers: usize,
}

pub fn run(args: CredentialsArgs) -> anyhow::Result<()> {
    anyhow::ensure!((1..=4096).contains(&args.workers), "--workers must be in 1..=4096, got {}", args.workers);
    let dir = &args.dir;
    if dir.exists() {
        let empty = std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?.next().is_none();
        anyhow::ensure!(
            empty,
            "{} is not empty: give a new directory (credentials are never overwritten)",
            dir.display()
        );
    }
    {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let creds: Vec<Credential> =
        (0..args.workers).map(|k| Credential::generate(&format!("worker{k}"))).collect::<anyhow::Result<_>>()?;
    let dict: String = creds.iter().map(|c| c.line() + "\n").collect();
    write_private(
        &dir.join("learner.dict"),
        &format!("# aerl train --credentials {}\n{dict}", dir.join("learner.dict").display()),
    )?;
    for c in &creds {
        write_private(&dir.join(format!("{}.cred", c.user)), &(c.line() + "\n"))?;
    }
    eprintln!(
        "aerl: {} worker credential(s) in {d}: the learner takes `--credentials {d}/learner.dict`, each worker host \
         one of `--credentials {d}/workerK.cred` (copy it there, readable by the worker's user only)",
        args.workers,
        d = dir.display()
    );
    Ok(())
}
