fn main() {
    // fame-envs embeds Python: load the libpython it was built against (envs/README.md, "Linking").
    if let Ok(dir) = std::env::var("DEP_FAME_PYTHON_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    // What a run records of the code that computed it (`crate::versions`): the versions Cargo.lock pins for
    // the crates that compute, and the commit the program was built at.
    // Cargo's variable when the script runs, not `env!` when it was compiled: a build script compiled in
    // another checkout that shares the target directory (CI's) is reused here, and must read this one.
    let manifest_dir = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR for build scripts");
    let root = std::path::Path::new(&manifest_dir).parent().expect("pipeline/ sits in the workspace").to_path_buf();
    let lock = root.join("Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    let text = std::fs::read_to_string(&lock).unwrap_or_default();
    let mut found: Vec<(String, String)> = Vec::new();
    let mut name: Option<String> = None;
    for line in text.lines() {
        if line == "[[package]]" {
            name = None;
        } else if let Some(n) = line.strip_prefix("name = ") {
            name = Some(n.trim_matches('"').to_string());
        } else if let (Some(v), Some(n)) = (line.strip_prefix("version = "), name.as_ref()) {
            if COMPUTE_CRATES.contains(&n.as_str()) {
                found.push((n.clone(), v.trim_matches('"').to_string()));
            }
        }
    }
    found.sort();
    let listed: Vec<String> = found.iter().map(|(n, v)| format!("{n}={v}")).collect();
    println!("cargo:rustc-env=FAME_LOCKED_VERSIONS={}", listed.join(","));
    // What the binary is built from: a change there, committed or not, makes the commit `-dirty`. Only
    // paths that exist are watched (cargo reruns a build script every time for a missing one).
    let sources = [
        "Cargo.toml", "Cargo.lock", "src", "pipeline", "trainers", "envs", "storage", "evaluators", "onnx", "plot",
    ];
    for p in [".git/HEAD", ".git/refs/heads", ".git/packed-refs"].iter().chain(&sources) {
        if root.join(p).exists() {
            println!("cargo:rerun-if-changed={}", root.join(p).display());
        }
    }
    let git = |args: &[&str]| std::process::Command::new("git").args(args).current_dir(&root).output().ok();
    let commit = git(&["rev-parse", "HEAD"])
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    // Modified, staged or new (untracked, not ignored) files among the sources.
    let status = git(&[&["status", "--porcelain", "--"][..], &sources].concat());
    let dirty = !commit.is_empty() && status.is_some_and(|o| o.status.success() && !o.stdout.is_empty());
    println!("cargo:rustc-env=FAME_GIT_COMMIT={commit}{}", if dirty { "-dirty" } else { "" });
}

/// The crates whose arithmetic or formats a run's results depend on.
const COMPUTE_CRATES: &[&str] =
    &["candle-core", "candle-nn", "gemm", "arrow-array", "parquet", "polars", "mcap", "safetensors", "ort", "pyo3"];
