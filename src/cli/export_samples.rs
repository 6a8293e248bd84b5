//! `wysiwyd export-samples`: training samples cut with the service's own
//! preprocessing (see `wysiwyd_data::samples`).

use super::core_args::{CapsArgs, Density};
use std::path::PathBuf;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_data::samples::{export, ExportConfig, Source};
use wysiwyd_data::synth::Split;

/// Write IFST and MDCNet training samples (contract tensors + labels and
/// depth targets) for every instance of every frame, cut on the noisy masks
/// exactly as the service would.
#[derive(clap::Args, Clone, Debug)]
pub struct ExportSamplesArgs {
    /// A folder `wysiwyd synth` wrote (velodyne/, velodyne_instance/, calib/, masks/, depth_2/).
    #[arg(long, conflicts_with_all = ["synth_frames", "reference"])]
    pub data: Option<PathBuf>,
    /// Generate this many synthetic frames in memory instead of reading a folder.
    #[arg(long, conflicts_with = "reference")]
    pub synth_frames: Option<u32>,
    /// Dataset seed of the generated frames.
    #[arg(long, default_value_t = 0)]
    pub synth_seed: u64,
    /// Seed stream of the generated frames: train or val (test is refused: it is for evaluation).
    #[arg(long, value_enum, default_value_t = Split::Train)]
    pub split: Split,
    /// Only the canonical reference frame (prints its per-instance sizes).
    #[arg(long)]
    pub reference: bool,
    /// Output folder (index.json + one .bin per array).
    #[arg(long)]
    pub out: PathBuf,
    /// Build the MDCNet items from this IFST model's kept points instead of the truth foreground.
    #[arg(long)]
    pub ifst: Option<PathBuf>,
    /// Worker threads, 0 = one per core (the output does not depend on it).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,
    /// Share of instances (0-1) also cut a second time on their derived mask: the dilated hull of
    /// the object's lidar points, as `--masks-from-boxes` gives real frames (more background in the
    /// frustum than a segmenter's mask). 0 = segmenter-like masks only.
    #[arg(long, default_value_t = 0.0)]
    pub derived_share: f64,
    /// With --ifst: a point IFST kept for one instance within this many metres of a point kept, at
    /// least as surely, by an instance that kept more is left to that one, as the service does
    /// (`serve --claim-radius-m`); 0 = off.
    #[arg(long, default_value_t = CoreConfig::default().claim_radius_m)]
    pub claim_radius_m: f32,
    /// The caps the items are cut at (`train/run.sh` passes the ones the shipped weights were
    /// trained at: --ifst-max-points 1024 --mdc-max-vertices 256).
    #[command(flatten)]
    pub caps: CapsArgs,
    /// Print one line of sizes per instance.
    #[arg(long)]
    pub table: bool,
}

pub fn run(args: ExportSamplesArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let source = match (&args.data, args.synth_frames, args.reference) {
        (Some(dir), _, _) => Source::Folder(dir.clone()),
        (None, Some(frames), _) => Source::Synth { frames, seed: args.synth_seed, split: args.split },
        (None, None, true) => Source::Reference,
        (None, None, false) => anyhow::bail!("give --data <dir>, --synth-frames N or --reference"),
    };
    if !(0.0..=1.0).contains(&args.derived_share) {
        anyhow::bail!("--derived-share {}: give a share between 0 and 1", args.derived_share);
    }
    let cfg = ExportConfig {
        source,
        out: args.out.clone(),
        ifst: args.ifst.clone(),
        jobs: args.jobs,
        derived_share: args.derived_share,
        claim_radius_m: args.claim_radius_m,
        caps: args.caps.caps(Density::Trained),
    };
    let report = export(&cfg)?;
    if args.table || args.reference {
        print!("{}", report.table());
    }
    println!("{}", serde_json::to_string_pretty(&report.summary)?);
    if let Some(m) = report.ifst_miou() {
        println!("IFST kept vs truth over all frustum points: {:?} (tp, fp, fn), mIoU {:.4}", report.ifst_confusion, m);
    }
    println!(
        "wrote {} ({} frames, {} instances) in {:.1?}",
        report.index.display(),
        report.frames,
        report.sizes.len(),
        started.elapsed()
    );
    Ok(())
}
