//! `wysiwyd gtgen`: dense visible-part depth truth for a KITTI folder (see
//! [`wysiwyd_data::gtgen`]), optionally scored against exact synthetic truth.

use anyhow::{bail, Context};
use clap::Args;
use serde::Serialize;
use serde_json::json;
use std::path::PathBuf;
use wysiwyd_data::eval::dataset::{frame_ids, load_synth_frame};
use wysiwyd_data::eval::groups::{Grouped, DISTANCE_BINS};
use wysiwyd_data::eval::report::{num, pct, table};
use wysiwyd_data::gtgen::score::{score_frame, GtMetrics, GtTally, HIST_BIN_M};
use wysiwyd_data::gtgen::write::{make_dirs, write_frame};
use wysiwyd_data::gtgen::{build_pool, frame_truth, AlphaMode, GtgenConfig, MaskSource, Outcome};
use wysiwyd_data::synth::par::par_map_blocks;

/// Generate dense visible-part depth truth from 3D boxes, masks and lidar (paper III-B).
///
/// Writes the layout `wysiwyd synth` writes, so `wysiwyd eval --data <out>` scores any
/// method against it.
#[derive(Args, Debug)]
pub struct GtgenArgs {
    /// KITTI folder with velodyne/, calib/, label_2/ (image_2/ for the image size).
    #[arg(long, env = "WYSIWYD_KITTI")]
    pub kitti: PathBuf,

    /// COCO instances JSON: a folder of <id>.json (as `wysiwyd synth` writes) or one file for all frames.
    #[arg(long, conflicts_with = "masks_from_boxes", required_unless_present = "masks_from_boxes")]
    pub masks: Option<PathBuf>,

    /// Cast the truth for each annotation's `clean_segmentation` (synthetic data) instead of `segmentation`.
    #[arg(long, requires = "masks")]
    pub clean_masks: bool,

    /// Derive masks from the labelled 3D boxes (projected in-box points, convex hull, dilated 2 px).
    #[arg(long)]
    pub masks_from_boxes: bool,

    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,

    /// Frame ids, repeated or comma-separated (default: every frame in velodyne/).
    #[arg(long = "frame", value_delimiter = ',')]
    pub frame_ids: Vec<String>,

    /// Use only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,

    /// Ablation: no donor completion, the hull of the mirrored points alone.
    #[arg(long)]
    pub no_donor: bool,

    /// Multiplies the hull growth alpha - 1 (1 = the paper's 1.2 / 1.05, 0 = no expansion).
    #[arg(long, default_value_t = 1.0)]
    pub alpha_scale: f64,

    /// fallback: a pixel takes the unexpanded hull's depth and the alpha-expanded hull only where its
    /// ray misses (same coverage, about half the error on synthetic truth); paper: the expanded
    /// hull for every pixel, as eq. 5 writes it.
    #[arg(long, value_enum, default_value = "fallback")]
    pub alpha_mode: AlphaMode,

    /// Worker threads over frames, 0 = one per core (the output does not depend on it).
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,

    /// Score the generated depth against this folder's exact truth (`wysiwyd synth --out`, same frames).
    #[arg(long)]
    pub score_against: Option<PathBuf>,

    /// With --score-against: write the figures as JSON here.
    #[arg(long, requires = "score_against")]
    pub json: Option<PathBuf>,
}

/// What a run did, added over frames.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Counts {
    pub frames: usize,
    pub objects: usize,
    pub with_truth: usize,
    pub no_points: usize,
    pub degenerate_hull: usize,
    pub no_hit: usize,
    pub donor_used: usize,
    pub unmatched_masks: usize,
    pub pixels: usize,
}

impl Counts {
    fn merge(&mut self, o: &Counts) {
        self.frames += o.frames;
        self.objects += o.objects;
        self.with_truth += o.with_truth;
        self.no_points += o.no_points;
        self.degenerate_hull += o.degenerate_hull;
        self.no_hit += o.no_hit;
        self.donor_used += o.donor_used;
        self.unmatched_masks += o.unmatched_masks;
        self.pixels += o.pixels;
    }
}

const HEADER: [&str; 12] = [
    "group",
    "inst",
    "no truth",
    "on-obj px",
    "cover %",
    "MAE m",
    "bias m",
    "RMSE m",
    "median m",
    ">1m %",
    "off-obj %",
    "mask px",
];

fn row(name: &str, m: &GtMetrics) -> Vec<String> {
    vec![
        name.to_string(),
        m.instances.to_string(),
        m.without_truth.to_string(),
        m.on_object_pixels.to_string(),
        pct(m.coverage),
        num(m.mae_m, 3),
        num(m.bias_m, 3),
        num(m.rmse_m, 3),
        num(m.median_abs_m, 3),
        pct(m.over_1m),
        pct(m.off_object_given),
        m.mask_pixels.to_string(),
    ]
}

pub fn run(args: GtgenArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    if !(args.alpha_scale.is_finite() && args.alpha_scale >= 0.0) {
        bail!("--alpha-scale {}: give a finite value >= 0", args.alpha_scale);
    }
    let masks = match (&args.masks, args.masks_from_boxes) {
        (Some(p), false) => MaskSource::Coco { path: p.clone(), clean: args.clean_masks },
        (None, true) => MaskSource::Boxes,
        _ => bail!("give --masks <folder or coco.json> or --masks-from-boxes"),
    };
    let mut ids = if args.frame_ids.is_empty() { frame_ids(&args.kitti)? } else { args.frame_ids.clone() };
    if let Some(n) = args.frames {
        ids.truncate(n);
    }
    if ids.is_empty() {
        bail!("no frames in {}", args.kitti.join("velodyne").display());
    }
    let cfg = GtgenConfig {
        donor: !args.no_donor,
        alpha_scale: args.alpha_scale,
        alpha_mode: args.alpha_mode,
        jobs: args.jobs,
    };
    let pool = if cfg.donor { build_pool(&args.kitti, &ids, &cfg)? } else { Vec::new() };
    make_dirs(&args.out)?;
    let per_frame = par_map_blocks(ids.len(), cfg.threads(), 1, |i| -> anyhow::Result<(Counts, Grouped<GtTally>)> {
        let id = ids.get(i).context("frame index")?;
        let t = frame_truth(&args.kitti, i, id, &masks, &pool, &cfg)?;
        write_frame(&args.out, &t).with_context(|| format!("frame {id}"))?;
        let mut c = Counts { frames: 1, unmatched_masks: t.unmatched_masks, ..Counts::default() };
        for o in &t.objects {
            c.objects += 1;
            c.pixels += o.pixels.len();
            c.donor_used += usize::from(o.donor.is_some());
            match o.outcome {
                Outcome::Truth => c.with_truth += 1,
                Outcome::NoPoints => c.no_points += 1,
                Outcome::DegenerateHull => c.degenerate_hull += 1,
                Outcome::NoHit => c.no_hit += 1,
            }
        }
        let mut g = Grouped::default();
        if let Some(dir) = &args.score_against {
            let truth_frame = load_synth_frame(dir, id)?;
            let truth = truth_frame.truth.with_context(|| format!("frame {id} in {} has no truth", dir.display()))?;
            score_frame(&t, &truth, &mut g);
        }
        Ok((c, g))
    });
    let mut counts = Counts::default();
    let mut grouped = Grouped::<GtTally>::default();
    for r in per_frame {
        let (c, g) = r?;
        counts.merge(&c);
        grouped.merge(&g);
    }
    let settings = json!({
        "kitti": args.kitti.display().to_string(),
        "masks": match &masks { MaskSource::Coco { path, clean } => json!({"coco": path.display().to_string(), "clean": clean}), MaskSource::Boxes => json!("from_boxes") },
        "donor": cfg.donor,
        "alpha_scale": cfg.alpha_scale,
        "alpha_mode": cfg.alpha_mode,
        "alpha": {"small_mask_pixels": wysiwyd_data::gtgen::hull::SMALL_MASK_PIXELS, "small": wysiwyd_data::gtgen::hull::ALPHA_SMALL, "large": wysiwyd_data::gtgen::hull::ALPHA_LARGE},
        "pool_objects": pool.len(),
        "heuristic": {"size_weight": wysiwyd_data::gtgen::donor::SIZE_WEIGHT, "coverage_weight": wysiwyd_data::gtgen::donor::COVERAGE_WEIGHT, "candidates": wysiwyd_data::gtgen::donor::CANDIDATES, "eps_max_points": wysiwyd_data::gtgen::donor::EPS_MAX_POINTS},
    });
    let manifest = json!({ "generator": "wysiwyd-gtgen/1", "frames": ids, "settings": settings, "counts": counts });
    let p = args.out.join("gtgen.json");
    std::fs::write(&p, serde_json::to_string_pretty(&manifest).context("encoding gtgen.json")? + "\n")
        .with_context(|| format!("writing {}", p.display()))?;
    println!(
        "gtgen: {} frames, {} objects: {} with truth, {} without lidar points in the box, {} with a flat hull, {} missed by every ray; {} completed from a donor (pool of {}); {} masks matched no label; {} pixels; {:.2?}",
        counts.frames, counts.objects, counts.with_truth, counts.no_points, counts.degenerate_hull, counts.no_hit,
        counts.donor_used, pool.len(), counts.unmatched_masks, counts.pixels, started.elapsed()
    );
    println!("wrote {}", args.out.display());
    if let Some(dir) = &args.score_against {
        let report = grouped.map(GtTally::metrics);
        println!(
            "== gtgen depth vs exact truth in {} (donor {}, alpha scale {}, alpha mode {:?}; median to {} m)",
            dir.display(),
            if cfg.donor { "on" } else { "off" },
            cfg.alpha_scale,
            cfg.alpha_mode,
            HIST_BIN_M / 2.0
        );
        let rows: Vec<Vec<String>> = report.rows().into_iter().map(|(n, m)| row(&n, m)).collect();
        print!("{}", table(&HEADER, &rows));
        if let Some(path) = &args.json {
            let doc = json!({ "kind": "gtgen_score", "truth": dir.display().to_string(), "settings": settings, "counts": counts, "distance_bins": DISTANCE_BINS, "groups": report });
            std::fs::write(path, serde_json::to_string_pretty(&doc).context("encoding the report")? + "\n")
                .with_context(|| format!("writing {}", path.display()))?;
            println!("wrote {}", path.display());
        }
    }
    Ok(())
}
