//! The crates link only what their job needs: `cargo tree` (all edge kinds) of `aerl-worker`
//! lists no `tch` and no `torch-sys`, while the MuJoCo binding it does need is there; that of
//! `aerl-node` (the session, credentials, CPU counting and stopping both processes share) lists
//! neither libtorch nor MuJoCo, while Zenoh is there.

use std::process::Command;

/// The crates in `package`'s dependency tree.
fn tree(package: &str) -> Vec<String> {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--offline", "-p", package, "-e", "all", "--prefix", "none", "--manifest-path", manifest])
        .output()
        .expect("cannot run cargo tree");
    assert!(out.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8(out.stdout).unwrap();
    tree.lines().filter_map(|l| l.split_whitespace().next()).map(String::from).collect()
}

/// `package`'s tree holds `needed` and none of `banned`.
fn check(package: &str, needed: &str, banned: &[&str]) {
    let crates = tree(package);
    assert!(crates.iter().any(|c| c == needed), "{package}'s tree should hold {needed}:\n{crates:?}");
    for b in banned {
        assert!(!crates.iter().any(|c| c == b), "{package} depends on {b}:\n{crates:?}");
    }
}

#[test]
fn worker_dependency_tree_has_no_libtorch() {
    check("aerl-worker", "mujoco-rs", &["tch", "torch-sys"]);
}

#[test]
fn node_dependency_tree_has_neither_libtorch_nor_mujoco() {
    check("aerl-node", "zenoh", &["tch", "torch-sys", "mujoco-rs"]);
}
