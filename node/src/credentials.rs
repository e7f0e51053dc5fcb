//! Worker credentials: who may join a learner's router, and as whom.
//!
//! A credential is a user name and a password, on disk one line `user:password` (mode 0600):
//! a worker holds its own, the learner a dictionary of them (Zenoh's own user/password format).
//! The learner's router refuses every client that does not present one of its dictionary's
//! credentials (Zenoh's user/password authentication, a challenge on a fresh nonce), and its
//! access control lets each user put results, declare a liveliness token and subscribe to tasks
//! only under worker ids of its own: `USER-` and 12 hex digits ([`worker_id`]). So a worker's
//! identity comes from its credential, not from a name it chooses: holding one credential lets
//! a client answer the tasks sent to that credential's workers, never another's. Workers that
//! share one credential (replicas of one image) share one identity: each can answer the others'
//! tasks.

use std::io::Write;
use std::path::Path;

use anyhow::Context;

/// Longest user name (letters and digits only, so that `USER-` never starts another user's ids).
const MAX_USER: usize = 32;

/// Whether `user` may name a credential: 1 to 32 of `[a-z0-9]`.
pub fn valid_user(user: &str) -> bool {
    (1..=MAX_USER).contains(&user.len()) && user.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit())
}

/// A worker's credential.
#[derive(Clone, PartialEq, Eq)]
pub struct Credential {
    /// The user name: the identity a worker's ids are made from.
    pub user: String,
    password: String,
}

impl std::fmt::Debug for Credential {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credential").field("user", &self.user).finish_non_exhaustive()
    }
}

impl Credential {
    /// A new credential for `user`, with a password of 32 random bytes.
    pub fn generate(user: &str) -> anyhow::Result<Self> {
        anyhow::ensure!(valid_user(user), "user name {user:?} is not 1 to {MAX_USER} lowercase letters and digits");
        let mut bytes = [0u8; 32];
        getrandom::getrandom(&mut bytes).map_err(|e| anyhow::anyhow!("no randomness for a password: {e}"))?;
        let password = bytes.iter().map(|b| format!("{b:02x}")).collect();
        Ok(Credential { user: user.to_string(), password })
    }

    /// Reads one `user:password` line; `what` names it in errors.
    fn parse(line: &str, what: &str) -> anyhow::Result<Self> {
        let (user, password) = line
            .split_once(':')
            .with_context(|| format!("{what} is not `user:password` (make credentials with `aerl credentials`)"))?;
        anyhow::ensure!(
            valid_user(user),
            "{what}: user name {user:?} is not 1 to {MAX_USER} lowercase letters and digits"
        );
        anyhow::ensure!(
            password.len() >= 16 && password.bytes().all(|b| b.is_ascii_graphic() && b != b':'),
            "{what}: the password must be at least 16 printable characters without ':'"
        );
        Ok(Credential { user: user.to_string(), password: password.to_string() })
    }

    /// Reads a worker's credential file (one line; `-` reads it from standard input, as a
    /// learner hands its local workers theirs, never on disk).
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let lines = read_lines(path)?;
        match &lines[..] {
            [(n, line)] => Credential::parse(line, &format!("{} line {n}", path.display())),
            _ => anyhow::bail!(
                "{} holds {} credentials; a worker's file holds one (the learner's dictionary holds many)",
                path.display(),
                lines.len()
            ),
        }
    }

    /// The credential's line, as files hold it.
    pub fn line(&self) -> String {
        format!("{}:{}", self.user, self.password)
    }

    /// Makes a client session present this credential to its router.
    pub fn present(&self, c: &mut zenoh::Config) -> anyhow::Result<()> {
        // User and password go in together: Zenoh refuses a config holding one without the other.
        let usrpwd = serde_json::json!({ "user": self.user, "password": self.password });
        c.insert_json5("transport/auth/usrpwd", &usrpwd.to_string())
            .map_err(|e| anyhow::anyhow!("Zenoh config: transport/auth/usrpwd: {e}"))
    }
}

/// The non-empty, non-comment lines of `path` (`-`: standard input), with their numbers.
fn read_lines(path: &Path) -> anyhow::Result<Vec<(usize, String)>> {
    let text = if path == Path::new("-") {
        let mut text = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut text).context("cannot read a credential on stdin")?;
        text
    } else {
        std::fs::read_to_string(path).with_context(|| format!("cannot read credentials {}", path.display()))?
    };
    Ok(text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
        .collect())
}

/// Reads a learner's dictionary: one `user:password` line per credential, each user once.
pub fn read_dictionary(path: &Path) -> anyhow::Result<Vec<Credential>> {
    let mut out: Vec<Credential> = Vec::new();
    for (n, line) in read_lines(path)? {
        let c = Credential::parse(&line, &format!("{} line {n}", path.display()))?;
        anyhow::ensure!(
            out.iter().all(|o| o.user != c.user),
            "{} line {n}: user {} is there twice",
            path.display(),
            c.user
        );
        out.push(c);
    }
    anyhow::ensure!(!out.is_empty(), "{} holds no credentials", path.display());
    Ok(out)
}

/// Writes `text` to a new file at `path` that only its owner can read (0600).
pub fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).with_context(|| format!("cannot write {}", path.display()))
}

/// A fresh id for a worker holding `user`'s credential: `USER-` and 12 hex digits.
pub fn worker_id(user: &str) -> String {
    format!("{user}-{}", &crate::session::fresh_id('w')[1..])
}

/// Guards a learner's router config: only clients presenting a credential of `dictionary`
/// (a file of `users`' lines, read when the session opens) get in, and each may put results,
/// declare tokens and subscribe to tasks only under its own worker ids.
pub fn guard(c: &mut zenoh::Config, dictionary: &Path, users: &[String]) -> anyhow::Result<()> {
    let err = |what: &str, e: zenoh::Error| anyhow::anyhow!("Zenoh config: {what}: {e}");
    let path = dictionary.to_str().with_context(|| format!("{} is not UTF-8", dictionary.display()))?;
    c.insert_json5("transport/auth/usrpwd/dictionary_file", &serde_json::to_string(path).expect("strings serialize"))
        .map_err(|e| err("transport/auth/usrpwd/dictionary_file", e))?;
    let rule = |id: String, flow: &str, messages: &[&str], key: String| serde_json::json!({ "id": id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": [key] });
    // What every worker may do: fetch blobs; what the learner may send every worker: blob
    // replies and its own declarations.
    let mut rules = vec![
        rule("blobs-in".into(), "ingress", &["query"], "aerl/*/blob/*".into()),
        rule("blobs-out".into(), "egress", &["reply", "declare_queryable"], "aerl/*/blob/*".into()),
        rule(
            "interests-out".into(),
            "egress",
            &["declare_subscriber", "declare_liveliness_subscriber"],
            "aerl/**".into(),
        ),
    ];
    let (mut subjects, mut policies) = (Vec::new(), Vec::new());
    for (k, user) in users.iter().enumerate() {
        anyhow::ensure!(valid_user(user), "user name {user:?} is not 1 to {MAX_USER} lowercase letters and digits");
        let ids = format!("{user}-$*");
        let own = [
            rule(format!("u{k}-results"), "ingress", &["put"], format!("aerl/*/result/{ids}")),
            rule(format!("u{k}-token"), "ingress", &["liveliness_token"], format!("aerl/workers/{ids}/**")),
            rule(format!("u{k}-tasks"), "ingress", &["declare_subscriber"], format!("aerl/*/task/{ids}")),
            rule(format!("u{k}-tasks-out"), "egress", &["put"], format!("aerl/*/task/{ids}")),
        ];
        let mut names: Vec<String> = own.iter().map(|r| r["id"].as_str().unwrap().to_string()).collect();
        names.extend(["blobs-in", "blobs-out", "interests-out"].map(String::from));
        rules.extend(own);
        subjects.push(serde_json::json!({ "id": format!("u{k}"), "usernames": [user] }));
        policies.push(serde_json::json!({ "id": format!("u{k}"), "subjects": [format!("u{k}")], "rules": names }));
    }
    let acl = serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    });
    c.insert_json5("access_control", &acl.to_string()).map_err(|e| err("access_control", e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_read_back_and_bad_ones_are_refused_by_line() {
        let dir = std::env::temp_dir().join(format!("aerl-cred-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (Credential::generate("worker0").unwrap(), Credential::generate("worker1").unwrap());
        assert_ne!(a.password, b.password);
        let dict = dir.join("learner.dict");
        write_private(&dict, &format!("# made by a test\n{}\n{}\n", a.line(), b.line())).unwrap();
        assert_eq!(read_dictionary(&dict).unwrap(), [a.clone(), b.clone()]);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&dict).unwrap().permissions().mode() & 0o777, 0o600);
        assert!(write_private(&dict, "x").is_err(), "an existing credential file was overwritten");
        let one = dir.join("w.cred");
        write_private(&one, &a.line()).unwrap();
        assert_eq!(Credential::read(&one).unwrap(), a);
        let e = Credential::read(&dict).unwrap_err().to_string();
        assert!(e.contains("holds 2 credentials"), "{e}");
        for (bad, says) in [
            ("nocolon", "is not `user:password`"),
            ("Worker:0123456789abcdef0123", "user name"),
            ("a-b:0123456789abcdef0123", "user name"),
            ("w:short", "at least 16"),
        ] {
            let p = dir.join(format!("bad-{}.cred", bad.len()));
            let _ = std::fs::remove_file(&p);
            write_private(&p, &format!("\n{bad}\n")).unwrap();
            let e = format!("{:#}", Credential::read(&p).unwrap_err());
            assert!(e.contains(says) && e.contains("line 2"), "{bad}: {e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn worker_ids_are_keys_under_their_user_and_unique() {
        let id = worker_id("worker1");
        assert!(aerl_proto::keys::valid_id(&id), "{id}");
        let (user, rest) = id.split_once('-').unwrap();
        assert_eq!(user, "worker1");
        assert!(rest.len() == 12 && rest.bytes().all(|b| b.is_ascii_hexdigit()), "{id}");
        assert_ne!(worker_id("worker1"), id, "two workers of one credential got one id");
    }
}
