fn main() {
    hrl_build::link_libtorch();
}
