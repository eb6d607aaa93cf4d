//! A failing process-wide initialisation, in its own test binary (process) because it poisons the runtime
//! for the rest of the process on purpose: one test, so setting ORT_DYLIB_PATH races with nothing.

use fame_evaluators::{init_runtime, OnnxError, OnnxPolicy};

#[test]
fn old_ort_dylib_path_fails_init_and_every_later_call_gets_the_same_error() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("libonnxruntime.so.1.22.0");
    std::fs::write(&old, b"an old library").unwrap();
    std::env::set_var("ORT_DYLIB_PATH", &old);

    let first = init_runtime().unwrap_err();
    assert_eq!(
        first,
        OnnxError::RuntimeTooOld {
            path: old.display().to_string(),
            version: "1.22.0".to_string()
        }
    );
    let msg = first.to_string();
    assert!(msg.contains("bash scripts/setup.sh") && msg.contains("api 31"), "{msg}");

    // Fixing the environment afterwards changes nothing in this process: the error is remembered.
    std::env::remove_var("ORT_DYLIB_PATH");
    assert_eq!(init_runtime().unwrap_err(), first);

    // Loading a policy reports the runtime error (no panic from ort's own loader).
    let model = dir.path().join("model.onnx");
    std::fs::write(&model, b"whatever").unwrap();
    assert_eq!(OnnxPolicy::load(&model).unwrap_err(), first);
}
