fn main() {
    hrl_build::link_libpython();
    // The default venv (src/python.rs reads it with option_env!).
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
}
