//! `wysiwyd densify`: the service's pipeline offline on one KITTI frame.

use super::core_args::{CoreArgs, Density};
use super::output_args::OutputArgs;
use super::report::{print_instances, print_timings};
use crate::client::{SourceArgs, SourceFrame};
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use wysiwyd_core::frame::{Frame, InstanceResult, Method};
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

    /// Also draw the frame as PNG: the camera image (image_2/, or a blank canvas) with the real and
    /// virtual points coloured by depth and the masks outlined, and a bird's-eye view with the
    /// labelled 3D boxes.
    #[arg(long, env = "WYSIWYD_PLOT")]
    pub plot: Option<PathBuf>,

    /// With --plot: point at this instance (its mask outlined in magenta, its virtual points ringed
    /// in the bird's-eye view), e.g. one that `wysiwyd eval --worst` names.
    #[arg(long, requires = "plot")]
    pub focus: Option<u64>,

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
    let core = Core::start(args.core.to_config(Density::Trained)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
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
    if let Some(path) = &args.plot {
        plot(path, &source, &frame, &result.instances, method, args.focus)?;
    }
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

/// `--plot`: the frame as it went in, with what came out.
fn plot(
    path: &std::path::Path,
    source: &SourceFrame,
    frame: &Frame,
    results: &[InstanceResult],
    method: Method,
    focus: Option<u64>,
) -> anyhow::Result<()> {
    let focused = match focus {
        Some(id) => {
            Some(results.iter().find(|r| r.id == id).with_context(|| format!("--focus {id}: no such instance"))?)
        }
        None => None,
    };
    let virtual_points: Vec<_> = results.iter().flat_map(|r| r.virtual_points.iter().copied()).collect();
    let fallbacks = results.iter().filter(|r| r.method != method).count();
    let abstained = results.iter().filter(|r| r.abstained).count();
    let mut title = format!(
        "frame {}  |  {}: {} real, {} virtual points, {} masks ({} fell back, {} abstained)",
        frame.frame_id,
        method.name(),
        frame.points.len(),
        virtual_points.len(),
        frame.instances.len(),
        fallbacks,
        abstained
    );
    if let Some(r) = focused {
        let mut z: Vec<f64> =
            r.virtual_points.iter().map(|p| frame.calib.lidar_to_camera([p[0], p[1], p[2]])[2]).collect();
        z.sort_by(f64::total_cmp);
        let median = z.get(z.len() / 2).map_or_else(|| "-".to_string(), |d| format!("{d:.1} m"));
        let confidence = match (r.confidence, r.abstained) {
            (Some(c), true) => format!(", confidence {:.2}: abstained", c.score),
            (Some(c), false) => format!(", confidence {:.2}", c.score),
            (None, _) => String::new(),
        };
        title += &format!(
            "  |  focus: {} {} ({}, kept {} of {}{confidence}, virtual depth median {median})",
            r.class_name,
            r.id,
            r.method.name(),
            r.kept_count,
            r.frustum_count
        );
    }
    let scene = wysiwyd_data::plot::Scene {
        title,
        calib: &frame.calib,
        image_width: frame.image_width,
        image_height: frame.image_height,
        image: source.image.as_deref(),
        real: &frame.points,
        virtual_points: &virtual_points,
        masks: frame.instances.iter().map(|i| (i.id, &i.mask)).collect(),
        labels: &source.labels,
        focus: focused.map(|r| wysiwyd_data::plot::Focus { id: r.id, virtual_points: &r.virtual_points }),
    };
    wysiwyd_data::plot::plot_scene(path, &scene)?;
    println!("wrote {}", path.display());
    Ok(())
}
