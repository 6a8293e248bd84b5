// Compiles the repository's proto/wysiwyd/v1/densify.proto (shared with the
// Python client) with a vendored protoc (none is installed on the build
// machines), plus a descriptor set for server reflection.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    std::env::set_var("PROTOC", protoc);
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let root = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("wysiwyd_descriptor.bin"))
        .compile_protos(&[root.join("wysiwyd/v1/densify.proto")], std::slice::from_ref(&root))?;
    println!("cargo:rerun-if-changed={}", root.display());
    Ok(())
}
