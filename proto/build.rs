fn main() -> Result<(), Box<dyn std::error::Error>> {
    // protoc comes from the protoc-bin-vendored crate so that no system install is needed.
    std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?);
    tonic_prost_build::configure().compile_protos(
        &[
            "proto/hrl/v1/task.proto",
            "proto/hrl/v1/health.proto",
            "proto/hrl/v1/replay.proto",
            "proto/hrl/v1/params.proto",
            "proto/hrl/v1/jobs.proto",
        ],
        &["proto"],
    )?;
    Ok(())
}
