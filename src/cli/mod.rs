//! The `wysiwyd` command line: one binary, one subcommand per job.

pub mod core_args;
pub mod degrade_curve;
pub mod densify;
pub mod densify_dataset;
pub mod eval;
pub mod export_samples;
pub mod gtgen;
pub mod health;
pub mod logging;
pub mod output_args;
pub mod report;
pub mod send;
pub mod serve;
pub mod synth;

use clap::{Parser, Subcommand};
pub use logging::{init_tracing, init_tracing_with, LogFormat};
use std::process::ExitCode;
use std::time::Duration;

/// Densify lidar point clouds on foreground objects (WYSIWYD: IFST + MDCNet).
#[derive(Parser, Debug)]
#[command(name = "wysiwyd", version, about, long_about = None)]
pub struct Cli {
    #[command(flatten)]
    pub log: logging::LogArgs,

    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the gRPC + HTTP service.
    Serve(serve::ServeArgs),
    /// Check a running service's gRPC health (exit 0 when SERVING; for probes and HEALTHCHECK).
    Health(health::HealthArgs),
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

/// Blocking work still running when a command returns (a model load cut
/// short by SIGTERM) gets this long before the process exits anyway.
const RUNTIME_SHUTDOWN: Duration = Duration::from_secs(1);

pub fn main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    // Inside the runtime: the OTLP exporter's gRPC channel needs one.
    let tracing_guard = {
        let _enter = runtime.enter();
        logging::init(&cli.log, "info")?
    };
    let ok = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let result = match cli.command {
        Command::Serve(a) => ok(runtime.block_on(serve::run(a))),
        Command::Health(a) => runtime.block_on(health::run(a)),
        Command::Densify(a) => ok(runtime.block_on(densify::run(a))),
        Command::DensifyDataset(a) => ok(runtime.block_on(densify_dataset::run(a))),
        Command::Send(a) => ok(runtime.block_on(send::run(a))),
        Command::Synth(a) => ok(synth::run(a)),
        Command::Eval(a) => ok(runtime.block_on(eval::run(a))),
        Command::ExportSamples(a) => ok(export_samples::run(a)),
        Command::Gtgen(a) => ok(gtgen::run(a)),
    };
    {
        let _enter = runtime.enter();
        drop(tracing_guard);
    }
    runtime.shutdown_timeout(RUNTIME_SHUTDOWN);
    result
}
