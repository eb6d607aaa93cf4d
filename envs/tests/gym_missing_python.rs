//! Without the project's Python environment the bridge says which interpreter is missing and how to
//! make it. (Its own test binary: the interpreter starts once per process, and this one must start
//! with a bad `FAME_PYTHON`.)
#![cfg(feature = "embed")]

#[test]
fn a_missing_python_environment_says_how_to_make_it() {
    std::env::set_var("FAME_PYTHON", "/nonexistent/fame-venv/bin/python");
    for id in ["gym/CartPole-v1", "metaworld/reach", "ale/Freeway"] {
        let err = fame_envs::make(id)
            .err()
            .expect("no Python, no environment");
        let text = err.to_string();
        assert!(
            matches!(err, fame_envs::EnvError::PythonUnavailable { .. })
                && text.contains("/nonexistent/fame-venv/bin/python")
                && text.contains("scripts/setup.sh"),
            "{id}: {text}"
        );
    }
    // Native environments do not need Python.
    assert!(fame_envs::make("minatar/breakout").is_ok());
}
