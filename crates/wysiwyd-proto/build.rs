// Compiles the repository's proto/wysiwyd/v1/densify.proto (shared with the
// Python client) with a vendored protoc (none is installed on the build
// machines), plus a descriptor set for server reflection, from which
// pbjson-build then generates the canonical proto3 JSON mapping (serde
// Serialize/Deserialize for every message and enum).
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    std::env::set_var("PROTOC", protoc);
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let root = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let descriptors = out.join("wysiwyd_descriptor.bin");
    tonic_prost_build::configure()
        .file_descriptor_set_path(&descriptors)
        .compile_protos(&[root.join("wysiwyd/v1/densify.proto")], std::slice::from_ref(&root))?;
    // Canonical JSON: lowerCamelCase names written, both spellings read,
    // unknown fields refused (a typo is never silently ignored), defaults
    // omitted, enums by full name (METHOD_NEAREST) written and read.
    pbjson_build::Builder::new().register_descriptors(&std::fs::read(&descriptors)?)?.build(&[".wysiwyd.v1"])?;
    println!("cargo:rerun-if-changed={}", root.display());
    Ok(())
}
