//! How many CPUs this process may use: the CPUs of its affinity mask, capped by the CPU quota of
//! its cgroup (a container's `--cpus`, a Kubernetes `limits.cpu`), cgroup v2 or v1. A worker's
//! default `--slots` is this number, not the host's core count, so that a container limited to 2
//! CPUs on a 64-core node runs 2 episodes at once, not 64 at a thirty-second of a core each.

use std::path::{Path, PathBuf};

/// CPUs this process may use (at least 1): the affinity mask's count, capped by the cgroup quota
/// rounded down.
pub fn usable() -> usize {
    let affinity = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cgroup = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
    match quota(Path::new("/sys/fs/cgroup"), &cgroup) {
        Some(q) => affinity.min(q.floor() as usize).max(1),
        None => affinity,
    }
}

/// The tightest CPU quota, in CPUs, of the cgroup described by `proc_self_cgroup` (the text of
/// `/proc/self/cgroup`) and its ancestors, under the cgroup file systems mounted at `root`; `None`
/// without a quota. Inside a container the process's own cgroup is usually mounted at the root of
/// the hierarchy, so the mount's root is read too.
pub fn quota(root: &Path, proc_self_cgroup: &str) -> Option<f64> {
    let mut found: Vec<f64> = Vec::new();
    for line in proc_self_cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) = (parts.next(), parts.next(), parts.next()) else { continue };
        let v2 = controllers.is_empty();
        if !v2 && !controllers.split(',').any(|c| c == "cpu") {
            continue;
        }
        // v2: one unified hierarchy (at the root, or at root/unified in hybrid set-ups); v1: the
        // cpu controller's own mount, alone or shared with cpuacct.
        let mounts: Vec<PathBuf> = if v2 {
            vec![root.to_path_buf(), root.join("unified")]
        } else {
            vec![root.join("cpu"), root.join("cpu,cpuacct"), root.join("cpuacct,cpu")]
        };
        for mount in mounts.iter().filter(|m| m.is_dir()) {
            for dir in ancestors(mount, path) {
                let q = if v2 { read_v2(&dir) } else { read_v1(&dir) };
                found.extend(q);
            }
        }
    }
    found.into_iter().filter(|q| q.is_finite() && *q > 0.0).min_by(f64::total_cmp)
}

/// `mount/path`, its parents up to `mount`, and `mount` itself.
fn ancestors(mount: &Path, path: &str) -> Vec<PathBuf> {
    let mut out = vec![mount.to_path_buf()];
    let mut dir = mount.to_path_buf();
    for part in path.split('/').filter(|p| !p.is_empty()) {
        dir.push(part);
        out.push(dir.clone());
    }
    out
}

/// cgroup v2's `cpu.max`: `QUOTA PERIOD` in microseconds, or `max PERIOD` for none.
fn read_v2(dir: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(dir.join("cpu.max")).ok()?;
    let mut it = text.split_whitespace();
    let (quota, period) = (it.next()?, it.next()?);
    Some(quota.parse::<f64>().ok()? / period.parse::<f64>().ok()?)
}

/// cgroup v1's `cpu.cfs_quota_us` (-1 for none) over `cpu.cfs_period_us`.
fn read_v1(dir: &Path) -> Option<f64> {
    let quota: f64 = std::fs::read_to_string(dir.join("cpu.cfs_quota_us")).ok()?.trim().parse().ok()?;
    let period: f64 = std::fs::read_to_string(dir.join("cpu.cfs_period_us")).ok()?.trim().parse().ok()?;
    (quota > 0.0 && period > 0.0).then(|| quota / period)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(name: &str, files: &[(&str, &str)]) -> PathBuf {
        let root = std::env::temp_dir().join(format!("aerl-cgroup-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for (path, text) in files {
            let p = root.join(path);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        root
    }

    #[test]
    fn v2_quota_of_the_own_cgroup_or_the_mount_root() {
        // A container with its own cgroup namespace: the process's cgroup is the mount's root.
        let root = tree("v2ns", &[("cpu.max", "150000 100000\n")]);
        assert_eq!(quota(&root, "0::/\n"), Some(1.5));
        // On a host: the process's cgroup below the root, and a tighter parent.
        let root = tree(
            "v2host",
            &[
                ("cpu.max", "max 100000\n"),
                ("kube/pod1/cpu.max", "400000 100000\n"),
                ("kube/pod1/c1/cpu.max", "max 100000\n"),
            ],
        );
        assert_eq!(quota(&root, "0::/kube/pod1/c1\n"), Some(4.0));
        // No quota anywhere.
        let root = tree("v2none", &[("cpu.max", "max 100000\n")]);
        assert_eq!(quota(&root, "0::/\n"), None);
    }

    #[test]
    fn v1_quota_from_the_cpu_controller_only() {
        let root = tree(
            "v1",
            &[
                ("cpu,cpuacct/cpu.cfs_quota_us", "-1\n"),
                ("cpu,cpuacct/cpu.cfs_period_us", "100000\n"),
                ("cpu,cpuacct/docker/abc/cpu.cfs_quota_us", "200000\n"),
                ("cpu,cpuacct/docker/abc/cpu.cfs_period_us", "100000\n"),
                ("memory/docker/abc/cpu.cfs_quota_us", "50000\n"),
            ],
        );
        let cgroup = "12:memory:/docker/abc\n4:cpu,cpuacct:/docker/abc\n1:name=systemd:/docker/abc\n";
        assert_eq!(quota(&root, cgroup), Some(2.0));
        // The same hierarchy seen from inside the container (its cgroup mounted at the root).
        let root = tree("v1ns", &[("cpu/cpu.cfs_quota_us", "250000\n"), ("cpu/cpu.cfs_period_us", "100000\n")]);
        assert_eq!(quota(&root, "3:cpu:/docker/abc\n"), Some(2.5));
        let root = tree("v1none", &[("cpu/cpu.cfs_quota_us", "-1\n"), ("cpu/cpu.cfs_period_us", "100000\n")]);
        assert_eq!(quota(&root, "3:cpu:/\n"), None);
    }

    #[test]
    fn this_process_has_at_least_one() {
        assert!(usable() >= 1);
        assert!(usable() <= std::thread::available_parallelism().unwrap().get());
    }
}
