//! What produced a run, recorded in its manifest's `versions`: fame's version and the commit it was built
//! at, the versions Cargo.lock pins for the crates that compute (read at build time by `build.rs`, never
//! written by hand), and, for runs whose tasks go through the gymnasium bridge, the Python packages behind
//! the environments and evaluation. Numbers from different Meta-World or ALE versions do not compare; the
//! manifest says which produced which.

use std::collections::BTreeMap;

/// The Python packages a bridged run depends on.
pub const PYTHON_PACKAGES: &[&str] = &["gymnasium", "metaworld", "mujoco", "ale-py", "numpy", "onnxruntime"];

/// fame, its commit and the locked crates, as `name -> version`.
pub fn built() -> BTreeMap<String, String> {
    let mut v = BTreeMap::from([("fame".to_string(), env!("CARGO_PKG_VERSION").to_string())]);
    let commit = env!("FAME_GIT_COMMIT");
    if !commit.is_empty() {
        v.insert("fame_git_commit".into(), commit.into());
    }
    for pair in env!("FAME_LOCKED_VERSIONS").split(',').filter(|p| !p.is_empty()) {
        if let Some((name, version)) = pair.split_once('=') {
            v.entry(name.to_string()).and_modify(|e: &mut String| *e = format!("{e}, {version}")).or_insert_with(|| version.to_string());
        }
    }
    v
}

/// [`built`], and the Python packages when a task of `ids` runs through the gymnasium bridge (a run of
/// native environments only does not start Python for this).
pub fn of_run(ids: &[String]) -> crate::Result<BTreeMap<String, String>> {
    let mut v = built();
    if ids.iter().any(|id| !id.starts_with("minatar/")) {
        for (name, version) in fame_envs::gym::python::package_versions(PYTHON_PACKAGES)? {
            v.insert(format!("python:{name}"), version);
        }
    }
    Ok(v)
}
