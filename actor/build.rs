fn main() {
    hrl_build::link_libpython();
    hrl_build::link_libtorch();
    // The default venv (src/python.rs reads it with option_env!).
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}
