fn main() {
    // hrl-agent (preset and checkpoint validation) links libtorch.
    hrl_build::link_libtorch();
}
