//! Generates the Open Inference Protocol's gRPC messages and service (`server::oip::proto`)
//! from `proto/grpc_service.proto`: protox parses it (no `protoc` to install) and
//! tonic-prost-build writes the Rust into OUT_DIR.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/grpc_service.proto");
    let descriptors = protox::compile(["grpc_service.proto"], ["proto"])?;
    tonic_prost_build::configure().compile_fds(descriptors)?;
    Ok(())
}
