fn main() {
    // fame-envs embeds Python: load the libpython it was built against (envs/README.md, "Linking").
    if let Ok(dir) = std::env::var("DEP_FAME_PYTHON_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
