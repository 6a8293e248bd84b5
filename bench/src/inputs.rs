//! The frames a run sends: `--synthetic N --seed S` (made in-process by the
//! generator behind `wysiwyd synth`), `--reference`, or one KITTI frame
//! through the client's own loader (`--kitti --frame` with `--masks` or
//! `--masks-from-boxes`).

use crate::args::BenchArgs;
use wysiwyd::client::{from_synth, SourceFrame};
use wysiwyd_core::frame::Method;
use wysiwyd_proto as proto;
use wysiwyd_server::proto_map::method_to_proto;

pub fn load(args: &BenchArgs) -> anyhow::Result<Vec<SourceFrame>> {
    match args.synthetic {
        Some(0) => anyhow::bail!("--synthetic 0: give at least one frame"),
        Some(n) => {
            Ok((0..n).map(|i| from_synth(wysiwyd_data::synth::generate_frame(args.seed, i, args.split))).collect())
        }
        None => Ok(vec![args.source.load()?]),
    }
}

/// `reference (127091 points, 13 instances)`, `3 synthetic train frames, seed 0 (...)`, ...
pub fn describe(args: &BenchArgs, frames: &[SourceFrame]) -> String {
    let points: usize = frames.iter().map(|f| f.points.len()).sum();
    let instances: usize = frames.iter().map(|f| f.instances.len()).sum();
    let n = frames.len().max(1);
    let per = format!("{} points, {} instances", points / n, instances / n);
    match args.synthetic {
        Some(k) => format!("{k} synthetic {} frames, seed {} ({per} per frame)", args.split.name(), args.seed),
        None if args.source.reference => format!("the reference frame ({per})"),
        None => format!("KITTI frame {} ({per})", frames.first().map_or("?", |f| f.id.as_str())),
    }
}

/// One wire request per frame, as `wysiwyd send` builds them.
pub fn requests(frames: &[SourceFrame], method: Method, args: &BenchArgs) -> Vec<proto::DensifyRequest> {
    let options = proto::Options {
        method: method_to_proto(method) as i32,
        deadline_ms: args.deadline_ms,
        pixel_stride: args.stride.pixel_stride,
        ..proto::Options::default()
    };
    frames.iter().map(|f| f.to_request(options)).collect()
}

/// Starts a core on `config` (its own runtime) and returns what each stage
/// was given for `frame`: the criterion benches time the stages and the
/// models on exactly the service's inputs.
pub fn stage_inputs(
    frame: &SourceFrame,
    config: wysiwyd_core::config::CoreConfig,
) -> anyhow::Result<crate::capture::StageInputs> {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let core = wysiwyd_core::Core::start(config).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let f = frame.to_frame(wysiwyd_core::frame::Options::default()).map_err(|e| anyhow::anyhow!("{e}"))?;
        let inputs = crate::capture::capture(&core, &f).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        core.shutdown().await;
        Ok(inputs)
    })
}
