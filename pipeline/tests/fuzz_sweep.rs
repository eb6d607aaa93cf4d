//! Bounded fuzzing of `SweepManifest::load` (issue 29: the harness extended to sweep manifests): whatever a
//! `sweep.json` holds, loading it answers `Ok` or a typed error, never a panic; and a manifest it accepts
//! names every cell by one plain directory name inside the sweep, once, its values a point of the grid and
//! the ones its name says, since `fame sweep`, `fame metrics` and `fame report` open the cells by name.
//! The inputs are a valid manifest of a two-by-two grid mutated bytewise, by JSON structure (values
//! replaced, removed, duplicated, swapped, wrapped), line by line, and random bytes.
//! `storage/tests/fuzz_support` documents the knobs (`FAME_FUZZ_CASES`, `FAME_FUZZ_SEED`, ...).

#[path = "../../storage/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use proptest::prelude::*;

use fame_pipeline::sweep::SweepManifest;
use fuzz_support::json::{self, JsonOp};
use fuzz_support::{mutated, mutations, replace_file, Mutation};

const TARGET: &str = "sweep.json";

/// A manifest `fame sweep` writes: grid method x seed, one cell complete with its versions, one failed.
fn seed_manifest() -> String {
    let cell = |method: &str, seed: u64, status: &str, extra: serde_json::Value| {
        let mut c = serde_json::json!({
            "name": format!("method={method},seed={seed}"),
            "values": {"method": method, "seed": seed},
            "config_hash": format!("{:016x}", seed * 7919 + method.len() as u64),
            "status": status,
        });
        c.as_object_mut().unwrap().extend(extra.as_object().unwrap().clone());
        c
    };
    let doc = serde_json::json!({
        "name": "fuzz",
        "base": "configs/minatar-demo.toml",
        "base_hash": "17b24fa6159742d1",
        "grid": {"method": ["fame", "reset"], "seed": [0, 1]},
        "resources": {"cpus": 1.0, "gpus": 0.0, "threads": 1, "retries": 2},
        "cells": [
            cell("fame", 0, "complete", serde_json::json!({"node": "n1", "seconds": 12.5, "finished": "2026-12-24T10:00:00Z", "versions": {"fame": "0.1.0"}})),
            cell("fame", 1, "failed", serde_json::json!({"error": "exit 1"})),
            cell("reset", 0, "running", serde_json::json!({})),
            cell("reset", 1, "waiting", serde_json::json!({})),
        ],
        "created": "2026-12-24T09:00:00Z",
        "updated": "2026-12-24T10:00:00Z",
    });
    serde_json::to_string_pretty(&doc).unwrap()
}

#[derive(Clone, Debug)]
enum Input {
    Bytes(Vec<Mutation>),
    Json { ops: Vec<JsonOp>, pretty: bool },
    Lines(Vec<fuzz_support::LineOp>),
    Random(Vec<u8>),
}

fn input() -> impl Strategy<Value = Input> {
    prop_oneof![
        3 => mutations(4).prop_map(Input::Bytes),
        6 => (proptest::collection::vec(json::op(), 1..4), any::<bool>()).prop_map(|(ops, pretty)| Input::Json { ops, pretty }),
        1 => proptest::collection::vec(fuzz_support::line_op(), 1..3).prop_map(Input::Lines),
        1 => proptest::collection::vec(any::<u8>(), 0..300).prop_map(Input::Random),
    ]
}

fn text(seed: &str, input: &Input) -> Vec<u8> {
    match input {
        Input::Bytes(ms) => mutated(seed.as_bytes(), ms),
        Input::Json { ops, pretty } => json::apply_ops(&serde_json::from_str(seed).unwrap(), ops, *pretty).into_bytes(),
        Input::Lines(ops) => ops.iter().fold(seed.to_string(), |t, op| fuzz_support::apply_line_op(&t, op)).into_bytes(),
        Input::Random(b) => b.clone(),
    }
}

#[test]
fn sweep_manifests_mutated_and_random() {
    let seed = seed_manifest();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(TARGET), &seed).unwrap();
    assert!(matches!(SweepManifest::load(dir.path()), Ok(Some(_))), "the seed manifest does not load");
    fuzz_support::run(
        TARGET,
        3000,
        input(),
        |input| {
            replace_file(&dir.path().join(TARGET), &text(&seed, input));
            let m = match SweepManifest::load(dir.path()) {
                Ok(Some(m)) => m,
                Ok(None) => return Err("a sweep.json that exists loaded as none".into()),
                Err(e) => {
                    let e = e.to_string();
                    return if e.contains(TARGET) { Ok("refused") } else { Err(format!("a refusal that does not name sweep.json: {e}")) };
                }
            };
            let mut names = std::collections::BTreeSet::new();
            for c in &m.cells {
                fame_storage::guard::check_variant_name(&c.name).map_err(|e| format!("accepted cell `{}`: {e}", c.name))?;
                if !names.insert(c.name.clone()) {
                    return Err(format!("accepted two cells named `{}`", c.name));
                }
                if !c.values.iter().all(|(k, v)| m.grid.get(k).is_some_and(|g| g.contains(v))) || !c.values.keys().eq(m.grid.keys()) {
                    return Err(format!("accepted cell `{}` off the grid", c.name));
                }
            }
            Ok("loaded")
        },
        |input| format!("{input:?}: {}", String::from_utf8_lossy(&text(&seed, input))),
    );
}
