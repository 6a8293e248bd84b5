//! `wysiwyd synth`: write a synthetic dataset or the reference frame.

use std::path::PathBuf;
use wysiwyd_data::synth::Split;
use wysiwyd_data::synth::{write_dataset, write_reference, SynthConfig};

/// Generate synthetic KITTI-like frames with exact visible-part ground truth.
///
/// Writes velodyne/, calib/, label_2/ (KITTI), masks/ (COCO JSON with noisy
/// `segmentation` and exact `clean_segmentation`), depth_2/ (uint16 PNG,
/// metres x 256, 0 = none), instance_2/ (uint16 PNG of instance ids),
/// velodyne_instance/ (uint16 per point), optionally image_2/, and synth.json.
/// Same arguments, same bytes.
#[derive(clap::Args, Clone, Debug)]
pub struct SynthArgs {
    /// Output folder (created if missing).
    #[arg(long, env = "WYSIWYD_SYNTH_OUT")]
    pub out: PathBuf,
    /// Number of frames (ids 000000 up).
    #[arg(long, env = "WYSIWYD_SYNTH_FRAMES", default_value_t = 10)]
    pub frames: u32,
    /// Dataset seed; with the split and the frame index it fixes each frame.
    #[arg(long, env = "WYSIWYD_SYNTH_SEED", default_value_t = 0)]
    pub seed: u64,
    /// Seed stream: train, val and test frames can never coincide.
    #[arg(long, value_enum, env = "WYSIWYD_SYNTH_SPLIT", default_value_t = Split::Train)]
    pub split: Split,
    /// Write only the canonical reference frame (000000, with its image); ignores --frames, --seed, --split.
    #[arg(long, env = "WYSIWYD_SYNTH_REFERENCE")]
    pub reference: bool,
    /// Also render image_2/NNNNNN.png (a shaded rendering; roughly doubles the time per frame).
    #[arg(long, env = "WYSIWYD_SYNTH_IMAGES")]
    pub images: bool,
    /// Worker threads, 0 = one per core (the output does not depend on it).
    #[arg(long, env = "WYSIWYD_SYNTH_JOBS", default_value_t = 0)]
    pub jobs: usize,
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    if args.reference {
        write_reference(&args.out)?;
        println!("wrote the reference frame to {} in {:.2?}", args.out.display(), started.elapsed());
        return Ok(());
    }
    let cfg =
        SynthConfig { frames: args.frames, seed: args.seed, split: args.split, images: args.images, jobs: args.jobs };
    write_dataset(&args.out, &cfg)?;
    println!(
        "wrote {} {} frames (seed {}) to {} in {:.2?}",
        cfg.frames,
        cfg.split.name(),
        cfg.seed,
        args.out.display(),
        started.elapsed()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        synth: SynthArgs,
    }

    #[test]
    fn flags_parse_and_help_names_them() {
        let cli = Cli::try_parse_from([
            "x", "--out", "/tmp/o", "--frames", "3", "--seed", "9", "--split", "test", "--images",
        ])
        .unwrap_or_else(|e| panic!("{e}"));
        let a = cli.synth;
        assert_eq!((a.frames, a.seed, a.split, a.images, a.reference), (3, 9, Split::Test, true, false));
        assert!(Cli::try_parse_from(["x", "--out", "o", "--split", "holdout"]).is_err());
        let help = Cli::command().render_long_help().to_string();
        for flag in ["--out", "--frames", "--seed", "--split", "--reference", "--images", "WYSIWYD_SYNTH_SEED"] {
            assert!(help.contains(flag), "{flag} missing from help");
        }
    }
}
