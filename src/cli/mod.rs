//! The `wysiwyd` command line: one binary, one subcommand per job.

pub mod core_args;
pub mod densify;
pub mod densify_dataset;
pub mod eval;
pub mod export_samples;
pub mod gtgen;
pub mod output_args;
pub mod report;
pub mod send;
pub mod serve;
pub mod synth;

use clap::{Parser, Subcommand};

/// Densify lidar point clouds on foreground objects (WYSIWYD: IFST + MDCNet).
#[derive(Parser, Debug)]
#[command(name = "wysiwyd", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the gRPC + HTTP service.
    Serve(serve::ServeArgs),
    /// Densify one KITTI frame offline and write a KITTI-style .bin.
    Densify(densify::DensifyArgs),
    /// Densify a whole KITTI folder for detector training (resumable, one .bin per frame).
    DensifyDataset(densify_dataset::DensifyDatasetArgs),
    /// Send a frame to a running service over gRPC and print the result.
    Send(send::SendArgs),
    /// Write synthetic KITTI-like frames with exact visible-part ground truth.
    Synth(synth::SynthArgs),
    /// Score the pipeline against synthetic truth, or by leaving out lidar points on real frames.
    Eval(eval::EvalArgs),
    /// Write IFST/MDCNet training samples cut with the service's own preprocessing.
    ExportSamples(export_samples::ExportSamplesArgs),
    /// Generate dense visible-part depth truth for real frames from 3D boxes, masks and lidar.
    Gtgen(gtgen::GtgenArgs),
}

pub fn init_tracing() {
    init_tracing_with("info");
}

/// Logs to stderr at `default` unless RUST_LOG says otherwise (the bench
/// keeps the in-process service quiet with "warn").
pub fn init_tracing_with(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}

pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_tracing();
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    match cli.command {
        Command::Serve(a) => runtime.block_on(serve::run(a)),
        Command::Densify(a) => runtime.block_on(densify::run(a)),
        Command::DensifyDataset(a) => runtime.block_on(densify_dataset::run(a)),
        Command::Send(a) => runtime.block_on(send::run(a)),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => runtime.block_on(eval::run(a)),
        Command::ExportSamples(a) => export_samples::run(a),
        Command::Gtgen(a) => gtgen::run(a),
    }
}
