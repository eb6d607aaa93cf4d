//! Running exported policies (`model.onnx`) through ONNX Runtime with the `ort` crate.
//!
//! `ort` is built with `load-dynamic`: the library is the `libonnxruntime.so.1.3x.y` of the PyPI `onnxruntime`
//! wheel, found at run time by [`locate_runtime`] in this order: `$ORT_DYLIB_PATH`; the wheel of the interpreter
//! `$FAME_PYTHON`; `<dir>/.venv/lib/python3*/site-packages/onnxruntime/capi/` for the current directory, its
//! ancestors and the workspace root. A library older than 1.31 (api 31) is refused with its path and version.
//! [`init_runtime`] loads it once per process; a failure is remembered and returned again on every later call,
//! so nothing falls back to `ort`'s own loader (which panics).
//!
//! [`OnnxPolicy`] wraps one session: one intra-op thread (evaluations of several checkpoints run in parallel
//! processes or threads), one tensor input of element type uint8 or float with only the first (batch) dimension
//! symbolic, outputs of element type float or int64 returned in the model's order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};

pub use crate::error::OnnxError;

/// The oldest ONNX Runtime (major, minor) that `ort` 2.0.0-rc.15 with `api-31` accepts.
pub const MIN_RUNTIME_VERSION: (u32, u32) = (1, 31);

/// Where [`locate_runtime`] looks. [`RuntimeSearch::from_env`] fills it from the process; tests build it directly.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RuntimeSearch {
    /// `$ORT_DYLIB_PATH`: when set, it is the only candidate (an error if it is missing or too old).
    pub dylib_path: Option<PathBuf>,
    /// `$FAME_PYTHON`: an interpreter whose `onnxruntime` wheel ships the library.
    pub python: Option<PathBuf>,
    /// Directories whose `.venv` is searched, in order.
    pub roots: Vec<PathBuf>,
}

impl RuntimeSearch {
    /// `$ORT_DYLIB_PATH`, `$FAME_PYTHON`, then the current directory and its ancestors, then the workspace root.
    pub fn from_env() -> Self {
        let nonempty = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
        let mut roots: Vec<PathBuf> = Vec::new();
        if let Ok(cwd) = std::env::current_dir() {
            roots.extend(cwd.ancestors().map(Path::to_path_buf));
        }
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        if !roots.iter().any(|r| same_dir(r, &workspace)) {
            roots.push(workspace);
        }
        RuntimeSearch {
            dylib_path: nonempty("ORT_DYLIB_PATH"),
            python: nonempty("FAME_PYTHON"),
            roots,
        }
    }
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// A library file that passed [`check_runtime_library`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RuntimeLibrary {
    pub path: PathBuf,
    /// (major, minor, patch) from the file name; `None` for an unversioned `libonnxruntime.so` (then `ort`
    /// checks the version the library reports when it is loaded).
    pub version: Option<(u32, u32, u32)>,
}

/// The version in a file name like `libonnxruntime.so.1.31.1` (missing parts are 0: `.so.1.31` is 1.31.0).
/// `None` when the name carries no version (`libonnxruntime.so`) or is not an ONNX Runtime library name.
pub fn parse_library_version(file_name: &str) -> Option<(u32, u32, u32)> {
    let rest = file_name.strip_prefix("libonnxruntime.so.")?;
    let mut parts = rest.split('.').map(|p| p.parse::<u32>().ok());
    let major = parts.next()??;
    let minor = parts.next().unwrap_or(Some(0))?;
    let patch = parts.next().unwrap_or(Some(0))?;
    Some((major, minor, patch))
}

fn is_library_name(name: &str) -> bool {
    name == "libonnxruntime.so" || parse_library_version(name).is_some()
}

fn version_string(v: (u32, u32, u32)) -> String {
    format!("{}.{}.{}", v.0, v.1, v.2)
}

/// Validates a candidate without loading it: the file exists, and the version in its name (if any) is at
/// least [`MIN_RUNTIME_VERSION`].
pub fn check_runtime_library(path: &Path) -> Result<RuntimeLibrary, OnnxError> {
    if !path.is_file() {
        return Err(OnnxError::RuntimeLoad {
            path: path.display().to_string(),
            reason: "no such file".to_string(),
        });
    }
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let version = parse_library_version(name);
    if let Some(v) = version {
        if (v.0, v.1) < MIN_RUNTIME_VERSION {
            return Err(OnnxError::RuntimeTooOld {
                path: path.display().to_string(),
                version: version_string(v),
            });
        }
    }
    Ok(RuntimeLibrary {
        path: path.to_path_buf(),
        version,
    })
}

type Version = (u32, u32, u32);

/// The `libonnxruntime.so*` files in `dir`, highest version first (an unversioned name last).
fn libraries_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<(Option<Version>, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_str()?.to_string();
            is_library_name(&name).then(|| (parse_library_version(&name), e.path()))
        })
        .collect();
    found.sort_by_key(|(v, _)| std::cmp::Reverse(*v));
    found.into_iter().map(|(_, p)| p).collect()
}

/// `<venv>/lib/python3*/site-packages/onnxruntime/capi` directories under a virtual environment.
fn capi_dirs_of_venv(venv: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(venv.join("lib")) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_str().is_some_and(|n| n.starts_with("python3")))
        .map(|e| e.path().join("site-packages/onnxruntime/capi"))
        .filter(|d| d.is_dir())
        .collect();
    dirs.sort();
    dirs
}

/// Asks the interpreter where its `onnxruntime` package is, without importing it.
fn capi_dir_from_python(python: &Path) -> Option<PathBuf> {
    let out = Command::new(python)
        .args([
            "-c",
            "import importlib.util as u; s = u.find_spec('onnxruntime'); \
             print(list(s.submodule_search_locations)[0] if s and s.submodule_search_locations else '')",
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let dir = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (!dir.is_empty()).then(|| PathBuf::from(dir).join("capi"))
}

/// Finds the library (see the module documentation for the order) and validates it with
/// [`check_runtime_library`]. Nothing is loaded. The first library found decides: an old one is an error even
/// when a later place would have a newer one, so the user sees which file would have been used.
pub fn locate_runtime(search: &RuntimeSearch) -> Result<RuntimeLibrary, OnnxError> {
    if let Some(path) = &search.dylib_path {
        return check_runtime_library(path).map_err(|e| match e {
            OnnxError::RuntimeLoad { path, .. } => OnnxError::RuntimeLoad {
                path,
                reason: "ORT_DYLIB_PATH names this file, which does not exist".to_string(),
            },
            other => other,
        });
    }
    let mut searched: Vec<String> = vec!["ORT_DYLIB_PATH (not set)".to_string()];
    match &search.python {
        None => searched.push("FAME_PYTHON (not set)".to_string()),
        Some(python) => {
            // The interpreter's own environment first (cheap), then the interpreter itself.
            let mut dirs = python
                .parent()
                .and_then(Path::parent)
                .map(capi_dirs_of_venv)
                .unwrap_or_default();
            if dirs.is_empty() {
                dirs.extend(capi_dir_from_python(python));
            }
            for dir in &dirs {
                if let Some(lib) = libraries_in(dir).into_iter().next() {
                    return check_runtime_library(&lib);
                }
            }
            let where_ = if dirs.is_empty() {
                "no onnxruntime package found".to_string()
            } else {
                dirs.iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            searched.push(format!(
                "the onnxruntime wheel of FAME_PYTHON={} ({where_})",
                python.display()
            ));
        }
    }
    for root in &search.roots {
        let venv = root.join(".venv");
        let dirs = capi_dirs_of_venv(&venv);
        for dir in &dirs {
            if let Some(lib) = libraries_in(dir).into_iter().next() {
                return check_runtime_library(&lib);
            }
        }
        searched.push(format!(
            "{}/lib/python3*/site-packages/onnxruntime/capi/",
            venv.display()
        ));
    }
    Err(OnnxError::RuntimeNotFound { searched })
}

/// The loaded library and the process-wide `ort` environment.
#[derive(Debug)]
pub struct Runtime {
    pub library: RuntimeLibrary,
    environment: Environment,
}

static RUNTIME: OnceLock<Result<Runtime, OnnxError>> = OnceLock::new();

/// Locates ([`RuntimeSearch::from_env`]) and loads ONNX Runtime once per process; later calls return the same
/// runtime, or the same error.
pub fn init_runtime() -> Result<&'static Runtime, OnnxError> {
    RUNTIME
        .get_or_init(|| load_runtime(&RuntimeSearch::from_env()))
        .as_ref()
        .map_err(Clone::clone)
}

fn load_runtime(search: &RuntimeSearch) -> Result<Runtime, OnnxError> {
    let library = locate_runtime(search)?;
    let shown = library.path.display().to_string();
    let builder = ort::init_from(&library.path).map_err(|e| match e {
        ort::LoadDynamicError::BadVersion { version_str, path } => OnnxError::RuntimeTooOld {
            path: path.display().to_string(),
            version: version_str,
        },
        other => OnnxError::RuntimeLoad {
            path: shown.clone(),
            reason: other.to_string(),
        },
    })?;
    let environment = builder
        .with_name("fame")
        .with_telemetry(false)
        .build()
        .map_err(|e| OnnxError::RuntimeLoad {
            path: shown,
            reason: e.to_string(),
        })?;
    Ok(Runtime { library, environment })
}

/// Element type of a policy's observation input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    U8,
    F32,
}

impl InputKind {
    fn name(self) -> &'static str {
        match self {
            InputKind::U8 => "uint8",
            InputKind::F32 => "float",
        }
    }
}

/// The values of one output tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum OutputData {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

/// One named output of a run, row-major with its concrete shape.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyOutput {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: OutputData,
}

/// The outputs of one run, in the model's output order.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyOutputs(pub Vec<PolicyOutput>);

impl PolicyOutputs {
    pub fn get(&self, name: &str) -> Option<&PolicyOutput> {
        self.0.iter().find(|o| o.name == name)
    }
    /// The values of a float output, `None` when there is no such output or it is int64.
    pub fn f32(&self, name: &str) -> Option<&[f32]> {
        match &self.get(name)?.data {
            OutputData::F32(v) => Some(v),
            OutputData::I64(_) => None,
        }
    }
    /// The values of an int64 output, `None` when there is no such output or it is float.
    pub fn i64(&self, name: &str) -> Option<&[i64]> {
        match &self.get(name)?.data {
            OutputData::I64(v) => Some(v),
            OutputData::F32(_) => None,
        }
    }
}

/// An exported policy loaded into an ONNX Runtime session.
#[derive(Debug)]
pub struct OnnxPolicy {
    path: PathBuf,
    session: Session,
    input_name: String,
    input_kind: InputKind,
    /// The input shape as the model declares it; `-1` for the (symbolic) batch dimension.
    input_shape: Vec<i64>,
    output_names: Vec<String>,
    metadata: BTreeMap<String, String>,
}

impl OnnxPolicy {
    /// Loads `path` (initialising the runtime first, see [`init_runtime`]) into a session with one intra-op
    /// and one inter-op thread.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, OnnxError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        if !path.is_file() {
            return Err(OnnxError::ModelMissing { path: shown });
        }
        let runtime = init_runtime()?;
        let load_err = |reason: String| OnnxError::ModelLoad {
            path: shown.clone(),
            reason,
        };
        let session = Session::builder(&runtime.environment)
            .map_err(|e| load_err(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| load_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| load_err(e.to_string()))?
            .commit_from_file(path)
            .map_err(|e| load_err(e.to_string()))?;

        let unsupported = |reason: String| OnnxError::Unsupported {
            path: shown.clone(),
            reason,
        };
        let inputs = session.inputs();
        if inputs.len() != 1 {
            return Err(unsupported(format!(
                "it has {} inputs, a policy has exactly one",
                inputs.len()
            )));
        }
        let input = &inputs[0];
        let input_name = input.name().to_string();
        let (input_kind, input_shape) = match input.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                let kind = match ty {
                    TensorElementType::Uint8 => InputKind::U8,
                    TensorElementType::Float32 => InputKind::F32,
                    other => {
                        return Err(unsupported(format!(
                            "input {input_name} has element type {other}, expected uint8 or float"
                        )))
                    }
                };
                (kind, shape.to_vec())
            }
            other => return Err(unsupported(format!("input {input_name} is {other}, not a tensor"))),
        };
        if input_shape.is_empty() {
            return Err(unsupported(format!(
                "input {input_name} is a scalar, expected [batch, ...]"
            )));
        }
        if let Some(d) = input_shape[1..].iter().find(|d| **d <= 0) {
            return Err(unsupported(format!(
                "input {input_name} has shape {input_shape:?}: only the first (batch) dimension may be symbolic ({d})"
            )));
        }
        let mut output_names = Vec::new();
        for output in session.outputs() {
            match output.dtype().tensor_type() {
                Some(TensorElementType::Float32 | TensorElementType::Int64) => {
                    output_names.push(output.name().to_string())
                }
                _ => {
                    return Err(unsupported(format!(
                        "output {} is {}, expected a float or int64 tensor",
                        output.name(),
                        output.dtype()
                    )))
                }
            }
        }
        let mut metadata = BTreeMap::new();
        {
            let meta = session
                .metadata()
                .map_err(|e| load_err(format!("reading metadata: {e}")))?;
            for key in meta
                .custom_keys()
                .map_err(|e| load_err(format!("reading metadata keys: {e}")))?
            {
                let value = meta.custom(&key).unwrap_or_default();
                metadata.insert(key, value);
            }
        }
        Ok(OnnxPolicy {
            path: path.to_path_buf(),
            session,
            input_name,
            input_kind,
            input_shape,
            output_names,
            metadata,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn input_name(&self) -> &str {
        &self.input_name
    }
    pub fn input_kind(&self) -> InputKind {
        self.input_kind
    }
    /// The declared input shape, `-1` for a symbolic batch dimension.
    pub fn input_shape(&self) -> &[i64] {
        &self.input_shape
    }
    /// The shape of one observation (the input shape without the batch dimension).
    pub fn observation_shape(&self) -> Vec<usize> {
        self.input_shape[1..].iter().map(|d| *d as usize).collect()
    }
    pub fn output_names(&self) -> &[String] {
        &self.output_names
    }
    /// The model's custom metadata (`metadata_props`).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Runs a batch of `batch` uint8 observations, row-major.
    pub fn run_u8(&mut self, obs: &[u8], batch: usize) -> Result<PolicyOutputs, OnnxError> {
        self.check_kind(InputKind::U8)?;
        let shape = self.batch_shape(obs.len(), batch)?;
        let tensor = TensorRef::from_array_view((shape, obs)).map_err(|e| self.run_err(e.to_string()))?;
        self.run_tensor(ort::inputs![tensor])
    }

    /// Runs a batch of `batch` float observations, row-major.
    pub fn run_f32(&mut self, obs: &[f32], batch: usize) -> Result<PolicyOutputs, OnnxError> {
        self.check_kind(InputKind::F32)?;
        let shape = self.batch_shape(obs.len(), batch)?;
        let tensor = TensorRef::from_array_view((shape, obs)).map_err(|e| self.run_err(e.to_string()))?;
        self.run_tensor(ort::inputs![tensor])
    }

    fn run_err(&self, reason: String) -> OnnxError {
        OnnxError::Run {
            path: self.path.display().to_string(),
            reason,
        }
    }

    fn check_kind(&self, found: InputKind) -> Result<(), OnnxError> {
        if found == self.input_kind {
            Ok(())
        } else {
            Err(OnnxError::InputType {
                path: self.path.display().to_string(),
                input: self.input_name.clone(),
                expected: self.input_kind.name().to_string(),
                found: found.name().to_string(),
            })
        }
    }

    /// The concrete input shape for `batch` observations, after checking `len` against it.
    fn batch_shape(&self, len: usize, batch: usize) -> Result<Vec<i64>, OnnxError> {
        let per_obs: usize = self.input_shape[1..].iter().map(|d| *d as usize).product();
        let fixed_batch = self.input_shape[0];
        let expected = per_obs * batch;
        let length_err = || OnnxError::ObservationLength {
            path: self.path.display().to_string(),
            input: self.input_name.clone(),
            shape: format!("{:?}", self.input_shape),
            batch,
            expected,
            found: len,
        };
        if batch == 0 || (fixed_batch > 0 && batch as i64 != fixed_batch) {
            return Err(OnnxError::Unsupported {
                path: self.path.display().to_string(),
                reason: format!(
                    "batch {batch} does not fit input {} of shape {:?}",
                    self.input_name, self.input_shape
                ),
            });
        }
        if len != expected {
            return Err(length_err());
        }
        let mut shape = self.input_shape.clone();
        shape[0] = batch as i64;
        Ok(shape)
    }

    fn run_tensor(&mut self, inputs: [ort::session::SessionInputValue<'_>; 1]) -> Result<PolicyOutputs, OnnxError> {
        let path = self.path.display().to_string();
        let run_err = |reason: String| OnnxError::Run {
            path: path.clone(),
            reason,
        };
        // `SessionOutputs` borrows the session mutably: copy everything out before it is dropped.
        let outputs = self.session.run(inputs).map_err(|e| run_err(e.to_string()))?;
        let mut result = Vec::with_capacity(self.output_names.len());
        for name in &self.output_names {
            let value = outputs
                .get(name)
                .ok_or_else(|| run_err(format!("output {name} is missing from the results")))?;
            let (shape, data) = match value.dtype().tensor_type() {
                Some(TensorElementType::Float32) => {
                    let (shape, v) = value
                        .try_extract_tensor::<f32>()
                        .map_err(|e| run_err(format!("output {name}: {e}")))?;
                    (shape.to_vec(), OutputData::F32(v.to_vec()))
                }
                Some(TensorElementType::Int64) => {
                    let (shape, v) = value
                        .try_extract_tensor::<i64>()
                        .map_err(|e| run_err(format!("output {name}: {e}")))?;
                    (shape.to_vec(), OutputData::I64(v.to_vec()))
                }
                _ => {
                    return Err(run_err(format!(
                        "output {name} is {}, not a float or int64 tensor",
                        value.dtype()
                    )))
                }
            };
            result.push(PolicyOutput {
                name: name.clone(),
                shape: shape.into_iter().map(|d| d.max(0) as usize).collect(),
                data,
            });
        }
        Ok(PolicyOutputs(result))
    }
}
