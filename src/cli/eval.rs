//! `wysiwyd eval`: the quality report on synthetic frames (dense truth) or,
//! with `--leave-out`, on frames without it (KITTI with box-derived masks).

use super::core_args::{CoreArgs, Density};
use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use wysiwyd_core::frame::Method;
use wysiwyd_core::Core;
use wysiwyd_data::eval::breakdown::{KEPT_BACKGROUND_PRECISION, LOST_FOREGROUND_RECALL};
use wysiwyd_data::eval::confidence;
use wysiwyd_data::eval::dataset::frame_ids;
use wysiwyd_data::eval::leave_out::{LeaveOutMetrics, MATCH_PX};
use wysiwyd_data::eval::metrics::LEAK_M;
use wysiwyd_data::eval::score::{DenseMetrics, DenseTally, BOX_MARGIN_M};
use wysiwyd_data::eval::worst::{worst, worst_table, InstanceScore, WORST_MIN_POINTS};
use wysiwyd_data::eval::{
    band, groups, load_kitti_frame, load_synth_frame, EvalFrame, MaskChoice, Record, Report, Run,
};
use wysiwyd_data::plot::bars::{plot_by_distance, Series};

/// Quality is quoted at fixed caps (the trained ones unless the flags say):
/// a density budget would make it depend on how busy the machine was.
const DENSITY: Density = Density::Trained;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MasksArg {
    Noisy,
    Clean,
    Both,
    /// What `--masks-from-boxes` gives real frames: the dilated hull of each object's lidar points
    Derived,
}

/// Score the pipeline against truth: segmentation (mIoU, precision,
/// recall), depth (MAE, RMSE, boundary band, leaks, bleeding, 3D-box share),
/// by class, distance and occlusion.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Folder in the synthetic layout (`wysiwyd synth --out`), with dense truth.
    #[arg(long, env = "WYSIWYD_EVAL_DATA", conflicts_with = "kitti", required_unless_present = "kitti")]
    pub data: Option<PathBuf>,

    /// KITTI folder with velodyne/, calib/, label_2/ (e.g. ../shared/data/kitti/training): no dense
    /// truth, so only the leave-out test; needs --masks-from-boxes and --leave-out.
    #[arg(long, requires = "masks_from_boxes", requires = "leave_out")]
    pub kitti: Option<PathBuf>,

    /// KITTI frame ids, repeated or comma-separated (default: every frame in velodyne/).
    #[arg(long = "frame", value_delimiter = ',', requires = "kitti")]
    pub frame_ids: Vec<String>,

    /// Derive the KITTI masks from the labelled 3D boxes (the only mask source for --kitti).
    #[arg(long, requires = "kitti")]
    pub masks_from_boxes: bool,

    /// wysiwyd, nearest, ipbasic, a comma-separated list of them, or all.
    #[arg(long, env = "WYSIWYD_EVAL_METHOD", default_value = "all")]
    pub method: String,

    /// Which synthetic masks the pipeline gets: the segmenter-like `segmentation`, the exact
    /// `clean_segmentation`, both (two runs), or `derived`: the dilated hull of each object's own
    /// lidar points, as `--masks-from-boxes` derives real frames' masks (objects with fewer than 5
    /// points get none and are left out, as on real frames). Default noisy.
    #[arg(long, value_enum, conflicts_with = "kitti")]
    pub masks: Option<MasksArg>,

    /// Write the report as JSON: one record per (method, masks), overall and per group.
    #[arg(long, env = "WYSIWYD_EVAL_JSON")]
    pub json: Option<PathBuf>,

    /// Draw depth MAE by distance bin, one bar per (method, masks), as PNG.
    #[arg(long, env = "WYSIWYD_EVAL_PLOT")]
    pub plot: Option<PathBuf>,

    /// List the N instances with the largest depth MAE (at least 10 virtual points with truth) per
    /// record, with their error bucket, precision, recall and kept points (also in --json).
    #[arg(long, conflicts_with = "leave_out")]
    pub worst: Option<usize>,

    /// Groups whose worst instances --worst lists, as the table's rows name them: all, a class,
    /// 0-20m, 20-40m, 40m+, "occl 2"; repeated or comma-separated (default all).
    #[arg(long = "worst-in", value_delimiter = ',', requires = "worst")]
    pub worst_in: Vec<String>,

    /// Also report what each min_confidence level would give (instances abstained, share of the
    /// object surface still served, MAE, leaks, in-box share, far/occluded/small MAE), from one pass
    /// with abstaining off: the main tables are then those of min_confidence 0.
    #[arg(long, conflicts_with = "leave_out")]
    pub confidence_sweep: bool,

    /// The levels of --confidence-sweep, comma-separated (default 0, 0.05, ... 0.6).
    #[arg(long, value_delimiter = ',', requires = "confidence_sweep", value_parser = super::core_args::unit_interval)]
    pub confidence_levels: Vec<f32>,

    /// Write every scored instance (the --worst fields, with confidence) as JSON lines.
    #[arg(long, conflicts_with = "leave_out")]
    pub instances: Option<PathBuf>,

    /// Use only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,

    /// Leave-out test: hide this share (0 < s < 1) of each object's lidar points (those in its
    /// 3D box and its mask), densify from the rest, score depth at the hidden points' pixels.
    #[arg(long)]
    pub leave_out: Option<f64>,

    /// Seed of the leave-out draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,

    /// Also measure the degradation rules (which instances keep the learned path under a per-frame
    /// model-time budget, the rest served by `nearest`): write the budget-vs-MAE curve as CSV (one
    /// row per rule and budget) and print it as a table. Runs wysiwyd and nearest on every frame.
    #[arg(long, conflicts_with_all = ["leave_out", "kitti"])]
    pub degrade_curve: Option<PathBuf>,

    /// Draw the degradation curve as PNG.
    #[arg(long, requires = "degrade_curve")]
    pub degrade_plot: Option<PathBuf>,

    /// A synthetic folder of the train or val split (never test) to fit a per-vertex gain table on
    /// (by frustum depth and vertex bucket); it is then compared as the rule `fitted`.
    #[arg(long, requires = "degrade_curve")]
    pub degrade_fit: Option<PathBuf>,

    /// Write the curve's instances (sizes, cost, both methods' errors) as CSV.
    #[arg(long, requires = "degrade_curve")]
    pub degrade_instances: Option<PathBuf>,

    /// Use only the first N frames of --degrade-fit.
    #[arg(long, requires = "degrade_fit")]
    pub degrade_fit_frames: Option<usize>,

    /// Per-frame model-time budgets, ms, comma-separated (default: 0 to the costliest frame's full
    /// learned cost, every 2 ms). The random rule's draws use --seed.
    #[arg(long, value_delimiter = ',', requires = "degrade_curve")]
    pub degrade_budgets_ms: Vec<f64>,

    #[command(flatten)]
    pub stride: super::output_args::PixelStride,

    #[command(flatten)]
    pub core: CoreArgs,
}

/// `all` or a comma-separated list, in the order given (duplicates dropped).
pub fn parse_methods(s: &str) -> anyhow::Result<Vec<Method>> {
    if s == "all" {
        return Ok(Method::ALL.to_vec());
    }
    let mut out = Vec::new();
    for name in s.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        let m = Method::parse(name).with_context(|| {
            format!("unknown method {name:?}: use wysiwyd, nearest, ipbasic (comma-separated) or all")
        })?;
        if !out.contains(&m) {
            out.push(m);
        }
    }
    if out.is_empty() {
        bail!("--method names no method");
    }
    Ok(out)
}

fn mask_choices(arg: Option<MasksArg>) -> Vec<MaskChoice> {
    match arg.unwrap_or(MasksArg::Noisy) {
        MasksArg::Noisy => vec![MaskChoice::Noisy],
        MasksArg::Clean => vec![MaskChoice::Clean],
        MasksArg::Both => vec![MaskChoice::Noisy, MaskChoice::Clean],
        MasksArg::Derived => vec![MaskChoice::Derived],
    }
}

/// Where frames come from and how to read one.
struct Source {
    root: PathBuf,
    ids: Vec<String>,
    kitti: bool,
}

impl Source {
    fn from_args(args: &EvalArgs) -> anyhow::Result<Source> {
        let (root, kitti) = match (&args.data, &args.kitti) {
            (Some(d), None) => (d.clone(), false),
            (None, Some(k)) => (k.clone(), true),
            _ => bail!("give --data <synthetic folder> or --kitti <folder> --masks-from-boxes --leave-out <share>"),
        };
        let mut ids = if kitti && !args.frame_ids.is_empty() { args.frame_ids.clone() } else { frame_ids(&root)? };
        if let Some(n) = args.frames {
            ids.truncate(n);
        }
        if ids.is_empty() {
            bail!("no frames in {}", root.join("velodyne").display());
        }
        Ok(Source { root, ids, kitti })
    }

    fn load(&self, id: &str) -> anyhow::Result<EvalFrame> {
        if self.kitti {
            load_kitti_frame(&self.root, id)
        } else {
            load_synth_frame(&self.root, id)
        }
    }
}

pub async fn run(args: EvalArgs) -> anyhow::Result<()> {
    let methods = parse_methods(&args.method)?;
    let choices = mask_choices(args.masks);
    if let Some(s) = args.leave_out {
        if !(s > 0.0 && s < 1.0) {
            bail!("--leave-out {s}: give a share between 0 and 1 (exclusive)");
        }
    }
    super::degrade_curve::check_args(&args)?;
    let source = Source::from_args(&args)?;
    let core = Core::start(args.core.to_config(DENSITY)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let served_by = core.served_by();
    println!("eval: {} frames from {}; core {served_by}", source.ids.len(), source.root.display());
    if served_by.contains("untrained") {
        println!(
            "note: the bundled models are an untrained random init; wysiwyd figures measure plumbing, not the method"
        );
    }
    let outcome = match args.leave_out {
        Some(share) => leave_out_eval(&core, &source, &methods, &choices, share, &args, &served_by).await,
        None => dense_eval(&core, &source, &methods, &choices, &args, &served_by).await,
    };
    let outcome = match (outcome, &args.degrade_curve) {
        (Ok(()), Some(out)) => super::degrade_curve::run(&core, &args, out).await,
        (outcome, _) => outcome,
    };
    core.shutdown().await;
    outcome
}

fn progress(i: usize, n: usize, id: &str) {
    eprintln!("  frame {id} ({}/{n})", i + 1);
}

async fn dense_eval(
    core: &Core,
    source: &Source,
    methods: &[Method],
    choices: &[MaskChoice],
    args: &EvalArgs,
    served_by: &str,
) -> anyhow::Result<()> {
    if source.kitti {
        bail!("KITTI frames have no dense truth: add --leave-out <share>");
    }
    let mut runs: Vec<(MaskChoice, Run<_>)> = choices
        .iter()
        .flat_map(|&c| {
            methods.iter().map(move |&m| {
                let run = Run::new(m, c.name()).with_pixel_stride(args.stride.pixel_stride);
                (c, run.with_min_confidence(args.confidence_sweep.then_some(0.0)))
            })
        })
        .collect();
    let mut scores: Vec<Vec<InstanceScore>> = vec![Vec::new(); runs.len()];
    for (i, id) in source.ids.iter().enumerate() {
        progress(i, source.ids.len(), id);
        let frame = source.load(id)?;
        for &choice in choices {
            let given = frame.as_given(choice)?;
            for ((_, run), s) in runs.iter_mut().zip(&mut scores).filter(|((c, _), _)| *c == choice) {
                s.extend(wysiwyd_data::eval::dense_frame(core, &given, run).await?);
            }
        }
    }
    let records: Vec<Record<DenseMetrics>> = runs.iter().map(|(_, r)| r.dense_record(served_by)).collect();
    print!("{}", wysiwyd_data::eval::report::dense_tables(&records));
    let sweep = args.confidence_sweep.then(|| confidence_sweep(&runs, &args.confidence_levels));
    if let Some(path) = &args.instances {
        write_instances(path, &records, &scores)?;
    }
    let worst = args.worst.map(|n| worst_lists(&records, &scores, &args.worst_in, n));
    let settings = json!({
        "frames": source.ids.len(),
        "leak_threshold_m": LEAK_M,
        "boundary_band_px": band::BAND_PX,
        "box_margin_m": BOX_MARGIN_M,
        "distance_bins": groups::DISTANCE_BINS,
        "distance_by": "label camera depth (z of the 3D box's bottom centre)",
        "max_vertices_per_instance": core.config().caps.mdc_vertices,
        "pixel_stride": args.stride.pixel_stride,
        "kept_background_below_precision": KEPT_BACKGROUND_PRECISION,
        "lost_foreground_below_recall": LOST_FOREGROUND_RECALL,
        "worst_min_points": WORST_MIN_POINTS,
    });
    write_outputs(args, "dense", &source.root, settings, &records, (worst, sweep), |m: &DenseMetrics| {
        m.depth.with_truth.mae_m
    })
}

/// `--confidence-sweep`: prints a table per learned-path run and returns
/// them for the JSON report, `{"wysiwyd/noisy": [levels]}`.
fn confidence_sweep(runs: &[(MaskChoice, Run<DenseTally>)], levels: &[f32]) -> serde_json::Value {
    let levels = if levels.is_empty() { confidence::DEFAULT_LEVELS.to_vec() } else { levels.to_vec() };
    let mut out = serde_json::Map::new();
    for (choice, run) in runs.iter().filter(|(_, r)| r.method == Method::Wysiwyd) {
        let baselines: Vec<(String, confidence::Sweep)> = runs
            .iter()
            .filter(|(c, r)| c == choice && r.method != Method::Wysiwyd)
            .filter_map(|(_, r)| Some((r.method.name().to_string(), r.sweep.with_confidences_of(&run.sweep)?)))
            .collect();
        let name = format!("{}/{}", run.method.name(), run.masks);
        let rows = run.sweep.levels(&levels, &baselines);
        println!(
            "== confidence sweep: {name} (instances below a level abstain; one pass, abstaining off; \
             baselines on the same served instances)"
        );
        print!("{}", confidence::levels_table(&rows));
        out.insert(name, json!(rows));
    }
    serde_json::Value::Object(out)
}

/// `--instances`: one JSON object per scored instance and line, with its run.
fn write_instances(path: &Path, records: &[Record<DenseMetrics>], scores: &[Vec<InstanceScore>]) -> anyhow::Result<()> {
    let mut out = String::new();
    for (r, s) in records.iter().zip(scores) {
        for i in s {
            let mut v = json!(i);
            if let Some(o) = v.as_object_mut() {
                o.insert("method".into(), json!(r.method));
                o.insert("masks".into(), json!(r.masks));
            }
            out += &v.to_string();
            out.push('\n');
        }
    }
    std::fs::write(path, out).with_context(|| format!("writing {}", path.display()))
}

/// `--worst`: prints the lists and returns them for the JSON report,
/// `{"wysiwyd/noisy": {"40m+": [...]}}`.
fn worst_lists(
    records: &[Record<DenseMetrics>],
    scores: &[Vec<InstanceScore>],
    groups: &[String],
    n: usize,
) -> serde_json::Value {
    let groups: Vec<String> = if groups.is_empty() { vec!["all".to_string()] } else { groups.to_vec() };
    let mut out = serde_json::Map::new();
    for (r, s) in records.iter().zip(scores) {
        let name = format!("{}/{}", r.method, r.masks);
        let mut by_group = serde_json::Map::new();
        for g in &groups {
            let rows = worst(s, g, n);
            println!("== worst {n} by MAE: {name}, group {g}");
            print!("{}", worst_table(&rows));
            by_group.insert(g.clone(), json!(rows));
        }
        out.insert(name, serde_json::Value::Object(by_group));
    }
    serde_json::Value::Object(out)
}

async fn leave_out_eval(
    core: &Core,
    source: &Source,
    methods: &[Method],
    choices: &[MaskChoice],
    share: f64,
    args: &EvalArgs,
    served_by: &str,
) -> anyhow::Result<()> {
    let choices = if source.kitti { vec![MaskChoice::Noisy] } else { choices.to_vec() };
    let label = |c: MaskChoice| if source.kitti { "boxes" } else { c.name() };
    let mut runs: Vec<(MaskChoice, Run<_>)> = choices
        .iter()
        .flat_map(|&c| {
            methods.iter().map(move |&m| (c, Run::new(m, label(c)).with_pixel_stride(args.stride.pixel_stride)))
        })
        .collect();
    for (i, id) in source.ids.iter().enumerate() {
        progress(i, source.ids.len(), id);
        let frame = source.load(id)?;
        for &choice in &choices {
            let given = frame.as_given(choice)?;
            for (_, run) in runs.iter_mut().filter(|(c, _)| *c == choice) {
                wysiwyd_data::eval::leave_out_frame(core, &given, share, args.seed, run).await?;
            }
        }
    }
    let records: Vec<Record<LeaveOutMetrics>> = runs.iter().map(|(_, r)| r.leave_out_record(served_by)).collect();
    print!("{}", wysiwyd_data::eval::report::leave_out_tables(&records));
    let settings = json!({
        "frames": source.ids,
        "leave_out": share,
        "seed": args.seed,
        "match_px": MATCH_PX,
        "leak_threshold_m": LEAK_M,
        "hidden_from": format!(
            "points on the label's object (inside its 3D box, no margin, more than {} m above its bottom face) whose pixel is in the mask",
            wysiwyd_data::gtgen::object::GROUND_CLEARANCE_M
        ),
        "distance_bins": groups::DISTANCE_BINS,
        // The vertex grid gets coarser as masks grow past this; coverage depends on it.
        "max_vertices_per_instance": core.config().caps.mdc_vertices,
        "pixel_stride": args.stride.pixel_stride,
    });
    write_outputs(args, "leave_out", &source.root, settings, &records, (None, None), |m: &LeaveOutMetrics| m.mae_m)
}

fn write_outputs<M: Serialize + Clone>(
    args: &EvalArgs,
    kind: &'static str,
    root: &Path,
    settings: serde_json::Value,
    records: &[Record<M>],
    (worst, confidence_sweep): (Option<serde_json::Value>, Option<serde_json::Value>),
    mae: impl Fn(&M) -> Option<f64>,
) -> anyhow::Result<()> {
    if let Some(path) = &args.json {
        let source = root.display().to_string();
        let report = Report { kind, source, settings, records: records.to_vec(), worst, confidence_sweep };
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.plot {
        let series: Vec<Series> = records
            .iter()
            .map(|r| Series {
                name: format!("{}/{}", r.method, r.masks),
                values: groups::DISTANCE_BINS.map(|b| r.groups.by_distance.get(b).and_then(&mae)),
            })
            .collect();
        let title = if kind == "dense" { "Depth MAE by distance" } else { "Leave-out depth MAE by distance" };
        plot_by_distance(path, title, "MAE (m)", &series)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_parse() {
        assert_eq!(parse_methods("all").unwrap(), Method::ALL.to_vec());
        assert_eq!(parse_methods("ipbasic, nearest,ipbasic").unwrap(), vec![Method::IpBasic, Method::Nearest]);
        assert!(parse_methods("magic").is_err());
        assert!(parse_methods(",").is_err());
        assert_eq!(mask_choices(Some(MasksArg::Both)), vec![MaskChoice::Noisy, MaskChoice::Clean]);
        assert_eq!(mask_choices(None), vec![MaskChoice::Noisy]);
    }
}
