//! The embedded interpreter: which Python environment it uses, how it starts, and how Python errors become
//! [`EnvError`]s.
//!
//! The bridge uses the Python environment of the interpreter `$FAME_PYTHON`, or else
//! `<workspace>/.venv/bin/python` (made by `scripts/setup.sh`). On first use it runs that interpreter once
//! to learn its version and its `sys.path`, checks that the libpython this process loaded is the same
//! Python (else the program lacks its rpath; see README.md, "Linking"), starts the embedded interpreter
//! without signal handlers (Ctrl-C stays the program's), and gives it exactly that `sys.path`, `sys.prefix`
//! and `sys.executable`: the packages of the environment, and no others. `PYTHONHOME` is not used.

use std::ffi::CStr;
use std::path::{Path, PathBuf};

use std::sync::OnceLock;

use pyo3::exceptions::PyImportError;
use pyo3::prelude::*;
use pyo3::types::PyList;

use crate::EnvError;

/// The interpreter pyo3 was built against, as pyo3's build configuration reports it.
pub const BUILD_PYTHON: &str = env!("FAME_ENVS_BUILD_PYTHON");
/// The directory of the libpython this crate links against (the rpath of its tests and examples).
pub const BUILD_PYTHON_LIB_DIR: &str = env!("FAME_ENVS_BUILD_PYTHON_LIB_DIR");
const BUILD_PYTHON_VERSION: &str = env!("FAME_ENVS_BUILD_PYTHON_VERSION");

/// The interpreter whose environment (packages) the bridge uses: `$FAME_PYTHON` if set; else the `python`
/// beside the running program, when there is one (the program installed into a virtual environment by the
/// Python package's wheel: that environment's packages); else `<workspace>/.venv/bin/python`, the
/// environment `scripts/setup.sh` makes.
pub fn python_path() -> PathBuf {
    match std::env::var_os("FAME_PYTHON") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(|dir| dir.join("python")))
            .filter(|beside| beside.is_file())
            .unwrap_or_else(|| {
                Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("envs/ sits in the workspace").join(".venv/bin/python")
            }),
    }
}

const SETUP_HINT: &str = "run scripts/setup.sh (it makes <workspace>/.venv with the packages of \
                          scripts/requirements.txt), or set FAME_PYTHON to a python that has them";

/// What the interpreter reported about itself.
#[derive(serde::Deserialize)]
struct Probe {
    version: String,
    path: Vec<String>,
    prefix: String,
    exec_prefix: String,
    executable: String,
}

static STARTED: OnceLock<Result<(), String>> = OnceLock::new();

/// Starts the embedded interpreter once, in the project's Python environment; later calls return the
/// first outcome.
pub(crate) fn ensure_started() -> Result<(), EnvError> {
    STARTED
        .get_or_init(start)
        .clone()
        .map_err(|reason| EnvError::PythonUnavailable {
            python: python_path().display().to_string(),
            reason,
        })
}

fn start() -> Result<(), String> {
    // Inside a Python process (an extension module), the host's interpreter and environment are used.
    // SAFETY: Py_IsInitialized may be called at any time.
    if unsafe { pyo3::ffi::Py_IsInitialized() } != 0 {
        return Ok(());
    }
    let python = python_path();
    if !python.exists() {
        return Err(format!("{} does not exist; {SETUP_HINT}", python.display()));
    }
    let script = "import json, sys; print(json.dumps({'version': sys.version, 'path': sys.path, \
                  'prefix': sys.prefix, 'exec_prefix': sys.exec_prefix, 'executable': sys.executable}))";
    let output = crate::child_command(&python)
        .args(["-I", "-c", script])
        .env_remove("PYTHONHOME")
        .output()
        .map_err(|e| format!("cannot run {}: {e}; {SETUP_HINT}", python.display()))?;
    if !output.status.success() {
        return Err(format!(
            "{} failed ({}): {}; {SETUP_HINT}",
            python.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        ));
    }
    let probe: Probe = serde_json::from_slice(&output.stdout).map_err(|e| {
        format!(
            "{} printed no description of itself ({e}): {}",
            python.display(),
            String::from_utf8_lossy(&output.stdout)
        )
    })?;
    // SAFETY: Py_GetVersion returns a static string and may be called before initialisation.
    let loaded = unsafe { CStr::from_ptr(pyo3::ffi::Py_GetVersion()) }
        .to_string_lossy()
        .into_owned();
    if loaded != probe.version {
        return Err(format!(
            "this program loaded the libpython of Python {loaded}, but {} is Python {}. fame-envs was \
             built against {BUILD_PYTHON} (Python {BUILD_PYTHON_VERSION}, library in \
             {BUILD_PYTHON_LIB_DIR}): the program needs an rpath to that directory (its build.rs must \
             print `cargo:rustc-link-arg=-Wl,-rpath,$DEP_FAME_PYTHON_LIB_DIR`, see envs/README.md, \
             \"Linking\"), or LD_LIBRARY_PATH={BUILD_PYTHON_LIB_DIR}; and FAME_PYTHON must be a python \
             of that installation (PYO3_PYTHON at build time chooses it)",
            python.display(),
            probe.version
        ));
    }
    Python::initialize();
    attach(|py| -> PyResult<()> {
        let sys = py.import("sys")?;
        sys.setattr("path", PyList::new(py, &probe.path)?)?;
        sys.setattr("prefix", &probe.prefix)?;
        sys.setattr("exec_prefix", &probe.exec_prefix)?;
        sys.setattr("executable", &probe.executable)?;
        // Modules imported while starting came from the same installation; drop cached path finders
        // so that the new sys.path takes effect.
        py.import("importlib")?.call_method0("invalidate_caches")?;
        Ok(())
    })
    .map_err(|e| format!("could not set up the embedded interpreter: {e}"))
}

#[cfg(feature = "embed")]
thread_local! {
    /// Whether this thread has a Python thread state of its own that lives as long as the thread.
    static PINNED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// `Python::attach`, with one Python thread state per OS thread for the thread's whole life.
///
/// `Python::attach` on a thread Python did not start creates a thread state and deletes it again when
/// it detaches. pybind11-based packages (MuJoCo, ALE) remember thread states across calls and then
/// deadlock or crash when the thread state of a later call is another one, as happens when
/// environments are made and stepped from several threads (cargo's test threads). So the first call on
/// a thread takes a thread state with `PyGILState_Ensure` and keeps it (it is released, not deleted).
/// The interpreter must have been started ([`ensure_started`]). In an extension module (no `embed`) the
/// callers are Python's own threads, whose thread states Python keeps, so nothing is pinned (nor could be:
/// `PyGILState_Check` is not in the stable ABI the extension is built for).
pub(crate) fn attach<F, R>(f: F) -> R
where
    F: for<'py> FnOnce(Python<'py>) -> R,
{
    #[cfg(feature = "embed")]
    PINNED.with(|pinned| {
        // SAFETY: the interpreter is initialised (ensure_started ran); PyGILState_Check tells whether
        // this thread holds the GIL; if not, Ensure takes it with this thread's (new or existing)
        // thread state and SaveThread releases the GIL while keeping that state alive.
        if !pinned.get() && unsafe { pyo3::ffi::PyGILState_Check() } == 0 {
            unsafe {
                pyo3::ffi::PyGILState_Ensure();
                pyo3::ffi::PyEval_SaveThread();
            }
            pinned.set(true);
        }
    });
    Python::attach(f)
}

/// Imports a module, turning a missing module into [`EnvError::MissingPackage`].
pub(crate) fn import<'py>(
    py: Python<'py>,
    id: &str,
    module: &str,
) -> Result<Bound<'py, PyModule>, EnvError> {
    py.import(module).map_err(|e| python_error(py, id, e))
}

/// Turns a Python exception into an [`EnvError`]: a module that cannot be imported names the package and
/// how to install it; anything else keeps the Python type and message.
pub(crate) fn python_error(py: Python<'_>, id: &str, err: PyErr) -> EnvError {
    // The missing module may be the exception itself or its cause (gymnasium wraps import failures).
    let mut current = Some(err.clone_ref(py));
    while let Some(e) = current {
        if e.is_instance_of::<PyImportError>(py) {
            let name = e
                .value(py)
                .getattr("name")
                .ok()
                .and_then(|n| n.extract::<String>().ok());
            if let Some(name) = name {
                let package = name.split('.').next().unwrap_or(&name).to_string();
                return EnvError::MissingPackage {
                    id: id.into(),
                    package,
                    python: python_path().display().to_string(),
                    message: describe(py, &err),
                };
            }
        }
        current = e.cause(py);
    }
    EnvError::Python {
        id: id.into(),
        message: describe(py, &err),
    }
}

/// `Type: message`, with the exception it was raised from, if any.
fn describe(py: Python<'_>, err: &PyErr) -> String {
    let one = |e: &PyErr| {
        let name = e
            .get_type(py)
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "Exception".into());
        let text = e.value(py).str().map(|s| s.to_string()).unwrap_or_default();
        if text.is_empty() {
            name
        } else {
            format!("{name}: {text}")
        }
    };
    let mut message = one(err);
    if let Some(cause) = err.cause(py) {
        message.push_str(&format!(" (raised from {})", one(&cause)));
    }
    message
}

/// The installed version of each Python package (`importlib.metadata`), `not installed` for one that is
/// not, in the project's Python environment.
pub fn package_versions(names: &[&str]) -> Result<Vec<(String, String)>, EnvError> {
    ensure_started()?;
    attach(|py| {
        let metadata = import(py, "importlib.metadata", "importlib.metadata")?;
        let mut out = Vec::new();
        for &name in names {
            let version = match metadata.call_method1("version", (name,)) {
                Ok(v) => v.extract::<String>().unwrap_or_else(|_| "?".into()),
                Err(_) => "not installed".into(),
            };
            out.push((name.to_string(), version));
        }
        Ok(out)
    })
}
