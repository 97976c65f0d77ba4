fn main() {
    hrl_build::link_libtorch();
    // libtorch's fused Adam and tensor-list norms, which tch does not bind (src/fused.rs).
    hrl_build::compile_libtorch_shim("hrl_fused_ops", &["csrc/fused_ops.cpp"]);
}
