//! Compiles the protos with `protox` (pure Rust: no `protoc` on the machine) and generates
//! the tonic code with `tonic-prost-build`; the encoded descriptor set goes to
//! `$OUT_DIR/cutpose_descriptor.bin` for gRPC reflection.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let files = [root.join("cutpose/v1/cutpose.proto"), root.join("kserve/grpc_service.proto")];
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    let fds = protox::compile(&files, [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("cutpose_descriptor.bin"), fds.encode_to_vec())?;
    // Our codec: a request that does not parse is INVALID_ARGUMENT, not INTERNAL.
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .codec_path("crate::grpc::codec::Codec")
        .compile_fds(fds)?;
    Ok(())
}
