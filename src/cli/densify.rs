//! `wysiwyd densify`: the service's pipeline offline on one KITTI frame.

use super::core_args::CoreArgs;
use super::output_args::OutputArgs;
use super::report::{print_instances, print_timings};
use crate::client::SourceArgs;
use clap::Args;
use std::path::PathBuf;
use wysiwyd_core::{Core, RequestTiming};

#[derive(Args, Debug)]
pub struct DensifyArgs {
    #[command(flatten)]
    pub source: SourceArgs,

    /// Output KITTI-style .bin: the original points followed by the virtual points.
    #[arg(long, env = "WYSIWYD_OUT")]
    pub out: PathBuf,

    #[command(flatten)]
    pub output: OutputArgs,

    /// Run the frame this many times and print median stage timings (the first
    /// result is written).
    #[arg(long, env = "WYSIWYD_REPEAT", default_value_t = 1)]
    pub repeat: usize,

    #[command(flatten)]
    pub core: CoreArgs,
}

pub async fn run(args: DensifyArgs) -> anyhow::Result<()> {
    let method = args.output.method()?;
    let source = args.source.load()?;
    let core = Core::start(args.core.to_config()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = args.output.options(method);
    let frame = source.to_frame(options).map_err(|e| anyhow::anyhow!("{e}"))?;
    println!(
        "frame {}: {} points, {} instances, method {}",
        frame.frame_id,
        frame.points.len(),
        frame.instances.len(),
        method.name()
    );
    let mut runs = Vec::new();
    let mut first = None;
    for _ in 0..args.repeat.max(1) {
        let result = core.densify(frame.clone(), RequestTiming::now()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        runs.push(result.timings);
        first.get_or_insert(result);
    }
    let result = first.ok_or_else(|| anyhow::anyhow!("no run"))?;
    print_instances(&result.instances);
    print_timings(&runs);
    let merged = result.merged.unwrap_or_default();
    std::fs::write(&args.out, args.output.cloud_bytes(&merged))?;
    let virtual_count = merged.len().saturating_sub(frame.points.len());
    println!(
        "wrote {} ({} real + {} virtual points{})",
        args.out.display(),
        frame.points.len(),
        virtual_count,
        if args.output.flag_channel { ", 5 channels" } else { "" }
    );
    core.shutdown().await;
    Ok(())
}
