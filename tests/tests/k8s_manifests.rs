//! The Kubernetes manifests (`deploy/k8s/`, both overlays) render, pass a real schema validator
//! for a pinned Kubernetes version, and hold what the deployment relies on: the GPU request, the
//! run volume, the router's Service port, the certificate Secrets where the zenoh configs look
//! for them. The checks are `tests/python/k8s_check.py`'s; this runs them in the test suite.

use std::process::Command;

#[test]
fn both_overlays_render_validate_and_hold_what_the_deployment_needs() {
    let python =
        std::env::var_os("AERL_PYTHON").expect("AERL_PYTHON is not set: run the tests through scripts/test.sh");
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("python/k8s_check.py");
    let out = Command::new(python).arg(&script).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "k8s_check.py failed:\n{text}");
    // Both overlays were checked, each object against the schemas, and the validator proved real.
    for want in
        ["[cpu]", "[gpu]", "nvidia.com/gpu", "strict schema", "/runs", "7447", "non-root user", "read-only root"]
    {
        assert!(text.contains(want), "k8s_check.py did not check {want:?}:\n{text}");
    }
    assert!(!text.contains("FAIL"), "{text}");
}
