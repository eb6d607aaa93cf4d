//! Every run records what produced it: fame's version and commit, the crate versions Cargo.lock pins (not
//! written by hand), and for runs through the gymnasium bridge the Python packages' versions.

mod common;

use common::{fame, text};
use fame_storage::{Manifest, RunDir};

/// The version Cargo.lock pins for `name`.
fn locked(name: &str) -> String {
    let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.lock")).unwrap();
    let at = lock.find(&format!("name = \"{name}\"\n")).unwrap_or_else(|| panic!("{name} in Cargo.lock"));
    let rest = &lock[at..];
    let v = rest.lines().nth(1).unwrap().strip_prefix("version = ").unwrap();
    v.trim_matches('"').to_string()
}

#[test]
fn a_manifest_names_the_versions_that_produced_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let native = dir.path().join("native");
    let r = fame(&["train", "--env", "minatar/breakout", "--preset", "minatar", "--steps", "300", "--eval-episodes", "1", "--out", native.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let v = Manifest::load(&RunDir::new(&native)).unwrap().versions;
    assert_eq!(v["fame"], env!("CARGO_PKG_VERSION"));
    for c in ["candle-core", "gemm", "parquet", "polars", "safetensors"] {
        assert_eq!(v[c], locked(c), "{c}");
    }
    assert!(!v.contains_key("candle"), "no hand-written version");
    assert!(v.get("fame_git_commit").is_none_or(|c| c.len() == 40 || (c.len() == 46 && c.ends_with("-dirty"))), "{v:?}");
    assert!(!v.keys().any(|k| k.starts_with("python:")), "a native run does not start Python: {v:?}");

    let bridged = dir.path().join("bridged");
    let r = fame(&["train", "--env", "gym/CartPole-v1", "--algo", "ppo", "--preset", "cartpole", "--steps", "512", "--eval-episodes", "1", "--out", bridged.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let v = Manifest::load(&RunDir::new(&bridged)).unwrap().versions;
    for p in ["gymnasium", "numpy", "onnxruntime", "metaworld", "ale-py", "mujoco"] {
        let got = &v[&format!("python:{p}")];
        assert!(got.chars().next().is_some_and(|c| c.is_ascii_digit()), "python:{p} = {got}");
    }
}
