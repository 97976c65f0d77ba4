//! Link flags for binaries (and test/bench executables) that load libtorch or libpython.
//!
//! Why this exists (DESIGN.md section 3): the linker's as-needed default drops
//! `libtorch_cuda.so`, so CUDA is silently unavailable on a GPU machine unless it is linked
//! with `--no-as-needed`; binaries find libtorch at run time only through an rpath (or
//! `LD_LIBRARY_PATH`); and without pyo3's rpath args a binary loads Debian's libpython
//! instead of the venv's. These flags must never go into global RUSTFLAGS (rustc itself
//! crashed loading a proc-macro linked that way), so each crate's `build.rs` calls these,
//! which emit `cargo:rustc-link-arg` for that crate's own executables only.

use std::path::PathBuf;
use std::process::Command;

/// The Python interpreter of the project venv, as set by `make setup` in `.cargo/config.toml`.
fn python() -> String {
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    std::env::var("PYO3_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// The directory holding `libtorch*.so` of the venv's `torch` wheel.
pub fn torch_lib_dir() -> PathBuf {
    let out = Command::new(python())
        .args([
            "-c",
            "import os, torch; print(os.path.realpath(os.path.join(os.path.dirname(torch.__file__), 'lib')))",
        ])
        .output()
        .expect("hrl-build: could not run the venv python; run `make setup` first");
    assert!(
        out.status.success(),
        "hrl-build: `import torch` failed in the venv python ({}); run `make setup` first",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// Rpath to the venv's libtorch, and libtorch_cuda kept even though no symbol of it is used
/// directly, so that a binary built here finds CUDA on a GPU machine.
pub fn link_libtorch() {
    let dir = torch_lib_dir();
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    if dir.join("libtorch_cuda.so").exists() {
        println!(
            "cargo:rustc-link-arg=-Wl,-L{},--no-as-needed,-ltorch_cuda,--as-needed",
            dir.display()
        );
    }
}

/// Rpath to the venv's libpython, so that the venv interpreter is the one embedded.
pub fn link_libpython() {
    pyo3_build_config::add_libpython_rpath_link_args();
}

/// Compiles the C++ sources `files` (paths relative to the calling crate) into a static
/// library `name` linked into that crate, against the headers of the venv's libtorch (the
/// same libtorch that torch-sys links), with its C++ ABI. For the few libtorch operations tch
/// does not bind (ops over tensor lists, such as the fused Adam kernel).
pub fn compile_libtorch_shim(name: &str, files: &[&str]) {
    let lib = torch_lib_dir();
    let root = lib
        .parent()
        .expect("hrl-build: torch's lib dir has a parent")
        .to_path_buf();
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_string());
    let mut build = cc::Build::new();
    build
        .cpp(true)
        .std("c++17")
        .opt_level(2)
        .include(root.join("include"))
        .define("_GLIBCXX_USE_CXX11_ABI", abi.as_str())
        .define("GLOG_USE_GLOG_EXPORT", None)
        .flag_if_supported("-Wno-unused-parameter")
        .warnings(false);
    for file in files {
        println!("cargo:rerun-if-changed={file}");
        build.file(file);
    }
    build.compile(name);
}
