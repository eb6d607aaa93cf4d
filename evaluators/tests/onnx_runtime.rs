//! ONNX Runtime policy runner: real onnxruntime (the venv's wheel), models written by the `onnx` package
//! (tests/make_onnx_policies.py) with outputs computed by numpy.
//!
//! The library error paths go through `locate_runtime` / `check_runtime_library`, which validate without
//! initialising, so the process-wide runtime of the other tests is never touched by them
//! (tests/onnx_runtime_init_error.rs covers a failing `init_runtime` in its own process).

use std::path::PathBuf;
use std::process::Command;

use fame_evaluators::{
    check_runtime_library, locate_runtime, parse_library_version, InputKind, OnnxError, OnnxPolicy, OutputData,
    RuntimeSearch,
};
use serde_json::Value;

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FAME_PYTHON") {
        if !p.is_empty() {
            return PathBuf::from(p);
        }
    }
    let venv = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("../.venv/bin/python");
    assert!(
        venv.exists(),
        "the project's Python environment is missing ({}): run `scripts/setup.sh` first, or set FAME_PYTHON",
        venv.display()
    );
    venv
}

fn workspace() -> PathBuf {
    std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("..")
}

/// The models and expected outputs, in a fresh temporary directory.
fn models() -> (tempfile::TempDir, Value) {
    let dir = tempfile::tempdir().unwrap();
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("tests/make_onnx_policies.py");
    let out = Command::new(python()).arg(&script).arg(dir.path()).output().unwrap();
    assert!(
        out.status.success(),
        "{} failed:\n{}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let expected: Value = serde_json::from_slice(&std::fs::read(dir.path().join("expected.json")).unwrap()).unwrap();
    (dir, expected)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn assert_close(what: &str, got: &[f32], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((*g as f64 - w).abs() <= 1e-5, "{what}[{i}]: ort {g}, numpy {w}");
    }
}

/// The `libonnxruntime.so.*` of the venv's wheel.
fn wheel_library() -> PathBuf {
    let lib = workspace().join(".venv/lib");
    for py in std::fs::read_dir(&lib).unwrap() {
        let capi = py.unwrap().path().join("site-packages/onnxruntime/capi");
        if let Ok(entries) = std::fs::read_dir(&capi) {
            for e in entries {
                let p = e.unwrap().path();
                if p.file_name()
                    .unwrap()
                    .to_str()
                    .unwrap()
                    .starts_with("libonnxruntime.so.")
                {
                    return p;
                }
            }
        }
    }
    panic!("no libonnxruntime.so.* under {}", lib.display());
}

#[test]
fn mlp_matches_numpy_for_batch_1_and_7_and_reads_metadata() {
    let (dir, expected) = models();
    let mut policy = OnnxPolicy::load(dir.path().join("mlp.onnx")).unwrap();
    assert_eq!(policy.input_name(), "obs");
    assert_eq!(policy.input_kind(), InputKind::F32);
    assert_eq!(policy.input_shape(), &[-1, 5]);
    assert_eq!(policy.observation_shape(), vec![5]);
    assert_eq!(policy.output_names(), &["q".to_string()]);

    let meta = expected["mlp"]["metadata"].as_object().unwrap();
    assert_eq!(policy.metadata().len(), meta.len(), "{:?}", policy.metadata());
    for (k, v) in meta {
        assert_eq!(policy.metadata().get(k).map(String::as_str), v.as_str(), "metadata {k}");
    }

    for case in expected["mlp"]["cases"].as_array().unwrap() {
        let batch = case["batch"].as_u64().unwrap() as usize;
        let obs: Vec<f32> = floats(&case["obs"]).into_iter().map(|x| x as f32).collect();
        // Twice: the outputs of the first run must not hold the session.
        for _ in 0..2 {
            let out = policy.run_f32(&obs, batch).unwrap();
            assert_eq!(out.0.len(), 1);
            assert_eq!(out.get("q").unwrap().shape, vec![batch, 3]);
            assert_close(&format!("q batch {batch}"), out.f32("q").unwrap(), &floats(&case["q"]));
        }
    }
}

#[test]
fn uint8_cnn_matches_numpy_logits_and_argmax() {
    let (dir, expected) = models();
    let mut policy = OnnxPolicy::load(dir.path().join("cnn.onnx")).unwrap();
    assert_eq!(policy.input_kind(), InputKind::U8);
    assert_eq!(policy.input_shape(), &[-1, 10, 10, 4]);
    assert_eq!(policy.output_names(), &["logits".to_string(), "action".to_string()]);
    assert_eq!(
        policy.metadata().get("fame.task").map(String::as_str),
        Some("minatar/freeway")
    );

    let cases = expected["cnn"]["cases"].as_array().unwrap();
    let mut batches = Vec::new();
    for case in cases {
        let batch = case["batch"].as_u64().unwrap() as usize;
        batches.push(batch);
        let obs: Vec<u8> = case["obs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as u8)
            .collect();
        let out = policy.run_u8(&obs, batch).unwrap();
        let logits = out.get("logits").unwrap();
        assert_eq!(logits.shape, vec![batch, 6]);
        assert_close(
            &format!("logits batch {batch}"),
            out.f32("logits").unwrap(),
            &floats(&case["logits"]),
        );
        let action = out.get("action").unwrap();
        assert_eq!(action.shape, vec![batch]);
        let want: Vec<i64> = case["action"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap())
            .collect();
        assert_eq!(action.data, OutputData::I64(want.clone()));
        assert_eq!(out.i64("action").unwrap(), &want[..]);
        assert!(out.f32("action").is_none() && out.i64("logits").is_none());
    }
    assert_eq!(batches, vec![1, 7]);
}

#[test]
fn policies_run_in_parallel_threads() {
    let (dir, expected) = models();
    let case = &expected["cnn"]["cases"][1];
    let obs: Vec<u8> = case["obs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as u8)
        .collect();
    let want = floats(&case["logits"]);
    std::thread::scope(|s| {
        for _ in 0..3 {
            s.spawn(|| {
                let mut policy = OnnxPolicy::load(dir.path().join("cnn.onnx")).unwrap();
                for _ in 0..5 {
                    let out = policy.run_u8(&obs, 7).unwrap();
                    assert_close("logits", out.f32("logits").unwrap(), &want);
                }
            });
        }
    });
}

#[test]
fn wrong_observation_length_and_type_are_reported() {
    let (dir, _) = models();
    let path = dir.path().join("cnn.onnx");
    let mut policy = OnnxPolicy::load(&path).unwrap();
    let err = policy.run_u8(&vec![0u8; 399], 1).unwrap_err();
    assert!(
        matches!(
            err,
            OnnxError::ObservationLength {
                batch: 1,
                expected: 400,
                found: 399,
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&path.display().to_string()) && msg.contains("[-1, 10, 10, 4]"),
        "{msg}"
    );
    assert!(msg.contains("400") && msg.contains("399"), "{msg}");

    let err = policy.run_u8(&vec![0u8; 400 * 7], 6).unwrap_err();
    assert!(
        matches!(
            err,
            OnnxError::ObservationLength {
                batch: 6,
                expected: 2400,
                found: 2800,
                ..
            }
        ),
        "{err:?}"
    );

    let err = policy.run_u8(&[], 0).unwrap_err();
    assert!(matches!(err, OnnxError::Unsupported { .. }), "{err:?}");

    let err = policy.run_f32(&vec![0.0; 400], 1).unwrap_err();
    assert!(matches!(err, OnnxError::InputType { .. }), "{err:?}");
    assert!(err.to_string().contains("uint8"), "{err}");

    let mut mlp = OnnxPolicy::load(dir.path().join("mlp.onnx")).unwrap();
    let err = mlp.run_f32(&[0.0; 4], 1).unwrap_err();
    assert!(
        matches!(
            err,
            OnnxError::ObservationLength {
                expected: 5,
                found: 4,
                ..
            }
        ),
        "{err:?}"
    );
    let err = mlp.run_u8(&[0; 5], 1).unwrap_err();
    assert!(err.to_string().contains("float"), "{err}");
    // A failed call leaves the policy usable.
    assert_eq!(mlp.run_f32(&[0.0; 5], 1).unwrap().f32("q").unwrap().len(), 3);
}

#[test]
fn missing_model_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no_such_model.onnx");
    let err = OnnxPolicy::load(&path).unwrap_err();
    assert_eq!(
        err,
        OnnxError::ModelMissing {
            path: path.display().to_string()
        }
    );
    assert!(err.to_string().contains("no_such_model.onnx"), "{err}");
}

#[test]
fn garbage_model_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("garbage.onnx");
    std::fs::write(&path, b"this is not a protobuf \x00\x01\x02\xff\xfe").unwrap();
    let err = OnnxPolicy::load(&path).unwrap_err();
    eprintln!("{err}");
    assert!(matches!(err, OnnxError::ModelLoad { .. }), "{err:?}");
    assert!(err.to_string().contains(&path.display().to_string()), "{err}");
}

#[test]
fn library_version_is_parsed_from_the_file_name() {
    assert_eq!(parse_library_version("libonnxruntime.so.1.31.1"), Some((1, 31, 1)));
    assert_eq!(parse_library_version("libonnxruntime.so.1.32"), Some((1, 32, 0)));
    assert_eq!(parse_library_version("libonnxruntime.so.1"), Some((1, 0, 0)));
    assert_eq!(parse_library_version("libonnxruntime.so"), None);
    assert_eq!(parse_library_version("libonnxruntime.so.1.x"), None);
    assert_eq!(parse_library_version("libonnxruntime_providers_shared.so"), None);
}

#[test]
fn ort_dylib_path_wins_and_is_checked() {
    let lib = wheel_library();
    let found = locate_runtime(&RuntimeSearch {
        dylib_path: Some(lib.clone()),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(found.path, lib);
    assert!(found.version.unwrap() >= (1, 31, 0));

    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("libonnxruntime.so.1.31.1");
    let err = locate_runtime(&RuntimeSearch {
        dylib_path: Some(missing.clone()),
        python: Some(python()),
        roots: vec![workspace()],
    })
    .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, OnnxError::RuntimeLoad { .. }), "{err:?}");
    assert!(
        msg.contains(&missing.display().to_string()) && msg.contains("ORT_DYLIB_PATH"),
        "{msg}"
    );
    assert!(
        msg.contains("scripts/setup.sh") && msg.contains("onnxruntime==1.31.1"),
        "{msg}"
    );
}

#[test]
fn old_library_is_refused_with_path_version_and_fix() {
    let dir = tempfile::tempdir().unwrap();
    // A symlink to the real library and a copy of a few bytes: refused by name, nothing is loaded.
    let link = dir.path().join("libonnxruntime.so.1.22.0");
    std::os::unix::fs::symlink(wheel_library(), &link).unwrap();
    let copy = dir.path().join("libonnxruntime.so.1.30.9");
    std::fs::write(&copy, b"not really a library").unwrap();
    for old in [&link, &copy] {
        let err = locate_runtime(&RuntimeSearch {
            dylib_path: Some(old.clone()),
            ..Default::default()
        })
        .unwrap_err();
        eprintln!("{err}");
        assert!(matches!(err, OnnxError::RuntimeTooOld { .. }), "{err:?}");
        let msg = err.to_string();
        let version = parse_library_version(old.file_name().unwrap().to_str().unwrap()).unwrap();
        assert!(msg.contains(&old.display().to_string()), "{msg}");
        assert!(
            msg.contains(&format!("{}.{}.{}", version.0, version.1, version.2)),
            "{msg}"
        );
        assert!(msg.contains("api 31") && msg.contains(">= 1.31"), "{msg}");
        assert!(
            msg.contains("bash scripts/setup.sh") && msg.contains("pip install onnxruntime==1.31.1"),
            "{msg}"
        );
        assert!(msg.contains("ORT_DYLIB_PATH"), "{msg}");
        assert_eq!(check_runtime_library(old).unwrap_err(), err);
    }
    // The first library found decides, also in a venv.
    let capi = dir
        .path()
        .join("proj/.venv/lib/python3.11/site-packages/onnxruntime/capi");
    std::fs::create_dir_all(&capi).unwrap();
    std::fs::write(capi.join("libonnxruntime.so.1.22.0"), b"old").unwrap();
    let err = locate_runtime(&RuntimeSearch {
        roots: vec![dir.path().join("proj")],
        ..Default::default()
    })
    .unwrap_err();
    assert!(
        matches!(err, OnnxError::RuntimeTooOld { ref version, .. } if version == "1.22.0"),
        "{err:?}"
    );
    // A newer one next to it is preferred.
    std::fs::write(capi.join("libonnxruntime.so.1.32.0"), b"new").unwrap();
    let found = locate_runtime(&RuntimeSearch {
        roots: vec![dir.path().join("proj")],
        ..Default::default()
    })
    .unwrap();
    assert_eq!(found.path, capi.join("libonnxruntime.so.1.32.0"));
}

#[test]
fn wheel_of_fame_python_and_venv_of_a_root_are_found() {
    let lib = wheel_library().canonicalize().unwrap();
    let found = locate_runtime(&RuntimeSearch {
        python: Some(python()),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(found.path.canonicalize().unwrap(), lib);
    let found = locate_runtime(&RuntimeSearch {
        roots: vec![workspace()],
        ..Default::default()
    })
    .unwrap();
    assert_eq!(found.path.canonicalize().unwrap(), lib);
    // An interpreter outside any venv is asked where its onnxruntime is.
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("elsewhere/bin");
    std::fs::create_dir_all(&bin).unwrap();
    let script = bin.join("python");
    std::fs::write(&script, format!("#!/bin/sh\nexec {} \"$@\"\n", python().display())).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let found = locate_runtime(&RuntimeSearch {
        python: Some(script),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(found.path.canonicalize().unwrap(), lib);
}

#[test]
fn no_library_lists_the_places_searched_and_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let fake_python = dir.path().join("nowhere/bin/python");
    let err = locate_runtime(&RuntimeSearch {
        dylib_path: None,
        python: Some(fake_python.clone()),
        roots: vec![dir.path().join("a"), dir.path().join("b")],
    })
    .unwrap_err();
    eprintln!("{err}");
    let OnnxError::RuntimeNotFound { searched } = &err else {
        panic!("{err:?}")
    };
    assert_eq!(searched.len(), 4, "{searched:?}");
    let msg = err.to_string();
    assert!(msg.contains("ORT_DYLIB_PATH (not set)"), "{msg}");
    assert!(msg.contains(&fake_python.display().to_string()), "{msg}");
    for root in ["a", "b"] {
        let venv = dir.path().join(root).join(".venv");
        assert!(
            msg.contains(&format!(
                "{}/lib/python3*/site-packages/onnxruntime/capi/",
                venv.display()
            )),
            "{msg}"
        );
    }
    assert!(
        msg.contains("bash scripts/setup.sh") && msg.contains("pip install onnxruntime==1.31.1"),
        "{msg}"
    );
}
