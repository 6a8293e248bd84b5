// Compiles proto/wysiwyd/v1/densify.proto with a vendored protoc (none is
// installed on the build machines), plus a descriptor set for reflection.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    std::env::set_var("PROTOC", protoc);
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("wysiwyd_descriptor.bin"))
        .compile_protos(&["proto/wysiwyd/v1/densify.proto"], &["proto"])?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
