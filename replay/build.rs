//! hrl-agent links libtorch (for `hrl_agent::Batch`'s crate); this crate's test and bench
//! executables need the rpath to find it at run time (DESIGN.md section 3).
fn main() {
    hrl_build::link_libtorch();
}
