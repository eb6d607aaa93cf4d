//! With the `gymnasium` feature, fame-envs reaches Python through pyo3; with `embed` (default) it embeds
//! it. This script
//!
//! - gives (with `embed`) this package's own tests, examples and benchmarks an rpath to the directory of the libpython that
//!   pyo3 links against, so they load that library at run time and not another one of the same name
//!   (Debian, for one, has its own `libpython3.11.so.1.0` in the default search path);
//! - passes (with `embed`) that directory to the build scripts of dependants as `DEP_FAME_PYTHON_LIB_DIR` (the `links`
//!   key of Cargo.toml), because Cargo gives link arguments of a dependency's build script to no other
//!   package: a binary or test of another crate sets its own rpath from it (see README.md, "Linking");
//! - records the interpreter pyo3 was built against, for the bridge's error messages.
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    #[cfg(feature = "gymnasium")]
    bridge();
}

#[cfg(feature = "gymnasium")]
fn bridge() {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    println!("cargo:rerun-if-env-changed=PYO3_CONFIG_FILE");
    let config = pyo3_build_config::get();
    let executable = config.executable().unwrap_or("python3").to_string();
    let lib_dir = config.lib_dir().map(str::to_string).unwrap_or_default();
    // An extension module (the bridge without `embed`) links no libpython: the host process has it.
    let embedded = std::env::var_os("CARGO_FEATURE_EMBED").is_some();
    if embedded && lib_dir.is_empty() {
        println!(
            "cargo:warning=pyo3 reports no libpython directory for {executable}: the gymnasium bridge \
             relies on the default library search path at run time"
        );
    } else if embedded {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
        println!("cargo:lib_dir={lib_dir}");
    }
    println!("cargo:rustc-env=FAME_ENVS_BUILD_PYTHON={executable}");
    println!("cargo:rustc-env=FAME_ENVS_BUILD_PYTHON_LIB_DIR={lib_dir}");
    let version = config.version();
    println!("cargo:rustc-env=FAME_ENVS_BUILD_PYTHON_VERSION={version}");

    // The project's Python environment, which the bridge uses at run time by default, should be based on
    // the interpreter pyo3 links against; say so at build time when it is not.
    let manifest = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap());
    let venv_python = manifest.join("../.venv/bin/python");
    let probe = "import sys; print(sys.base_prefix)";
    let base_prefix = |python: &std::ffi::OsStr| {
        std::process::Command::new(python)
            .args(["-c", probe])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    if embedded && venv_python.exists() {
        let built = base_prefix(executable.as_ref());
        let project = base_prefix(venv_python.as_os_str());
        if built.is_some() && project.is_some() && built != project {
            println!(
                "cargo:warning=pyo3 builds against {executable} (base {}), but the project's Python \
                 environment {} is based on {}: set PYO3_PYTHON={} and rebuild, or the gymnasium bridge \
                 will refuse to start",
                built.unwrap_or_default(),
                venv_python.display(),
                project.unwrap_or_default(),
                venv_python.display()
            );
        }
    }
}
