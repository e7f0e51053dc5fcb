//! The learner's door: which clients its own router lets in. By default only those presenting
//! a worker credential ([`aerl_node::credentials`]): one made per run for each local worker
//! (handed to it on its standard input, never on disk), and those of `--credentials`, the
//! dictionary of the remote workers. Zenoh reads the dictionary from a file when the session
//! opens; it lies in a private directory (0700) that is removed right after.

use std::path::{Path, PathBuf};

use aerl_node::credentials::{self, Credential};
use anyhow::Context;

/// The credentials a learner's router accepts.
pub struct Door {
    /// Private directory (0700) holding the dictionary until the session has read it.
    dir: PathBuf,
    /// The dictionary Zenoh reads when the session opens (removed once it has: see [`Door::opened`]).
    dictionary: PathBuf,
    /// Every user it lets in.
    users: Vec<String>,
    /// The local workers' credentials, one each.
    pub local: Vec<Credential>,
}

impl Door {
    /// A door for `local` local workers and the remote workers of `remote` (a dictionary file).
    pub fn new(local: usize, remote: Option<&Path>) -> anyhow::Result<Self> {
        let mut creds: Vec<Credential> = match remote {
            Some(path) => credentials::read_dictionary(path)?,
            None => Vec::new(),
        };
        if let Some(c) = creds.iter().find(|c| c.user.starts_with("local")) {
            anyhow::bail!(
                "{}: user {} is reserved for the learner's local workers; make remote credentials with `aerl credentials`",
                remote.unwrap().display(),
                c.user
            );
        }
        let dir = private_dir()?;
        let mut door = Door { dictionary: dir.join("learner.dict"), dir, users: Vec::new(), local: Vec::new() };
        door.local = (0..local).map(|k| Credential::generate(&format!("local{k}"))).collect::<anyhow::Result<_>>()?;
        creds.extend(door.local.iter().cloned());
        let dict: String = creds.iter().map(|c| c.line() + "\n").collect();
        credentials::write_private(&door.dictionary, &dict)?;
        door.users = creds.into_iter().map(|c| c.user).collect();
        Ok(door)
    }

    /// Makes the learner's router `config` let in this door's users only, each under its own ids.
    pub fn guard(&self, config: &mut zenoh::Config) -> anyhow::Result<()> {
        credentials::guard(config, &self.dictionary, &self.users)
    }

    /// The session has read the dictionary: it need not stay on disk.
    pub fn opened(&self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Drop for Door {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A new directory only this user can enter, under the system's temporary directory.
fn private_dir() -> anyhow::Result<PathBuf> {
    use std::os::unix::fs::DirBuilderExt;
    let base = std::env::temp_dir();
    let dir = base.join(format!("aerl-door-{}", aerl_node::session::fresh_id('d')));
    std::fs::DirBuilder::new().mode(0o700).create(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// Whether a Zenoh endpoint (`tcp/HOST:PORT`, ...) listens on loopback only.
pub fn is_loopback(endpoint: &str) -> bool {
    let address = endpoint.split(['#', '?']).next().unwrap_or_default();
    let Some((_, host_port)) = address.split_once('/') else { return false };
    let Some((host, _)) = host_port.rsplit_once(':') else { return false };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_endpoints_are_told_from_open_ones() {
        for e in ["tcp/127.0.0.1:7447", "tcp/127.3.2.1:0", "tcp/localhost:7447", "tcp/[::1]:7447", "tls/127.0.0.1:1#x"]
        {
            assert!(is_loopback(e), "{e}");
        }
        for e in ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.0.0.5:7447", "tcp/learner:7447", "tcp/127.0.0.1", "x"] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn a_door_holds_private_files_and_refuses_reserved_names() {
        let door = Door::new(2, None).unwrap();
        assert_eq!(door.users, ["local0", "local1"]);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&door.dir).unwrap().permissions().mode() & 0o777, 0o700);
        assert_eq!(door.local[1].user, "local1");
        assert_eq!(credentials::read_dictionary(&door.dictionary).unwrap()[..], door.local[..]);
        door.opened();
        assert!(!door.dir.exists(), "the dictionary outlived the session's opening");
        let unopened = Door::new(1, None).unwrap();
        let dir = unopened.dir.clone();
        drop(unopened);
        assert!(!dir.exists(), "the door's directory outlived it");

        let remote = std::env::temp_dir().join(format!("aerl-door-test-{}.dict", std::process::id()));
        let _ = std::fs::remove_file(&remote);
        credentials::write_private(&remote, &Credential::generate("local7").unwrap().line()).unwrap();
        let e = Door::new(1, Some(&remote)).err().unwrap().to_string();
        assert!(e.contains("reserved"), "{e}");
        std::fs::remove_file(&remote).unwrap();
    }
}
