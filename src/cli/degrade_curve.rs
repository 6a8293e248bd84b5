//! `wysiwyd eval --degrade-curve`: the budget-vs-MAE curve of the
//! degradation rules (see `wysiwyd_data::eval::degrade`) on the eval's
//! frames, with an optional gain table fitted on another split.

use super::eval::EvalArgs;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use wysiwyd_core::Core;
use wysiwyd_data::eval::dataset::frame_ids;
use wysiwyd_data::eval::degrade::collect::collect_frame;
use wysiwyd_data::eval::degrade::cost::measure;
use wysiwyd_data::eval::degrade::select::{csv, default_budgets};
use wysiwyd_data::eval::degrade::{
    curve, Column, CostTable, CurveInstance, CurvePoint, Fitted, GainTable, Rule, INSTANCE_CSV_HEADER,
};
use wysiwyd_data::eval::{load_synth_frame, MaskChoice};
use wysiwyd_data::plot::curve::{plot_curve, Line};

/// Timed batches per bucket (the median is taken).
const COST_REPEATS: usize = 7;

/// The split `synth.json` names (None when there is none).
fn split_of(root: &Path) -> Option<String> {
    let text = std::fs::read_to_string(root.join("synth.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("split")?.as_str().map(str::to_string)
}

struct Measured {
    frames: Vec<Vec<CurveInstance>>,
    ifst: Vec<std::sync::Arc<wysiwyd_core::contract::items::IfstItem>>,
    mdcnet: Vec<std::sync::Arc<wysiwyd_core::contract::items::MeshItem>>,
}

async fn measure_frames(core: &Core, root: &Path, n: Option<usize>, choice: MaskChoice) -> anyhow::Result<Measured> {
    let mut ids = frame_ids(root)?;
    if let Some(n) = n {
        ids.truncate(n);
    }
    if ids.is_empty() {
        bail!("no frames in {}", root.join("velodyne").display());
    }
    let mut m = Measured { frames: Vec::new(), ifst: Vec::new(), mdcnet: Vec::new() };
    for (i, id) in ids.iter().enumerate() {
        eprintln!("  degrade curve: frame {id} ({}/{}) of {}", i + 1, ids.len(), root.display());
        let frame = load_synth_frame(root, id)?;
        let c = collect_frame(core, &frame, choice).await?;
        m.frames.push(c.instances);
        m.ifst.extend(c.ifst);
        m.mdcnet.extend(c.mdcnet);
    }
    Ok(m)
}

fn set_costs(frames: &mut [Vec<CurveInstance>], table: &CostTable) {
    for c in frames.iter_mut().flatten() {
        c.cost_ms = table.ms(c.ifst_points, c.mdc_vertices);
    }
}

/// Rows: budgets; columns: rules.
fn table(points: &[CurvePoint]) -> String {
    let mut rules: Vec<&str> = Vec::new();
    let mut budgets: Vec<f64> = Vec::new();
    for p in points {
        if !rules.contains(&p.rule) {
            rules.push(p.rule);
        }
        if !budgets.contains(&p.budget_ms) {
            budgets.push(p.budget_ms);
        }
    }
    let mut s = format!("| budget ms | {} |\n|---|{}\n", rules.join(" | "), "---|".repeat(rules.len()));
    for b in budgets {
        let cells: Vec<String> = rules
            .iter()
            .map(|r| {
                let p = points.iter().find(|p| p.rule == *r && p.budget_ms == b);
                p.and_then(|p| p.mae_m).map_or("-".to_string(), |m| format!("{m:.3}"))
            })
            .collect();
        s.push_str(&format!("| {b} | {} |\n", cells.join(" | ")));
    }
    s
}

/// Refuses a fit on the frames being scored, before anything runs.
pub fn check_args(args: &EvalArgs) -> anyhow::Result<()> {
    if let (Some(dir), Some(data)) = (&args.degrade_fit, &args.data) {
        if split_of(dir).as_deref() == Some("test") || dir == data {
            bail!("--degrade-fit {}: fit on a train or val split, never on the test frames", dir.display());
        }
    }
    Ok(())
}

pub async fn run(core: &Core, args: &EvalArgs, out: &Path) -> anyhow::Result<()> {
    let data = args.data.as_ref().context("--degrade-curve needs --data <synthetic folder> (dense truth)")?;
    let choice = match args.masks {
        Some(super::eval::MasksArg::Clean) => MaskChoice::Clean,
        Some(super::eval::MasksArg::Derived) => MaskChoice::Derived,
        _ => MaskChoice::Noisy,
    };
    check_args(args)?;
    let mut test = measure_frames(core, data, args.frames, choice).await?;
    let fit: Option<(PathBuf, Measured)> = match &args.degrade_fit {
        Some(dir) => Some((dir.clone(), measure_frames(core, dir, args.degrade_fit_frames, choice).await?)),
        None => None,
    };
    let mut ifst = test.ifst.clone();
    let mut mdcnet = test.mdcnet.clone();
    if let Some((_, m)) = &fit {
        ifst.extend(m.ifst.iter().cloned());
        mdcnet.extend(m.mdcnet.iter().cloned());
    }
    let times = measure(core, &ifst, &mdcnet, COST_REPEATS).await?;
    println!("== model time per instance, full batches through the core's batchers (median of {COST_REPEATS})");
    println!("| model | bucket | batch | distinct items | ms per instance |\n|---|---|---|---|---|");
    for t in &times {
        let batch = if t.batch_size == 0 { "(scaled)".to_string() } else { t.batch_size.to_string() };
        println!("| {} | {} | {batch} | {} | {:.3} |", t.model, t.bucket, t.distinct_items, t.per_instance_ms);
    }
    let costs = CostTable::from_times(&times);
    set_costs(&mut test.frames, &costs);
    let tables = fit.map(|(dir, mut m)| {
        set_costs(&mut m.frames, &costs);
        let all: Vec<CurveInstance> = m.frames.into_iter().flatten().collect();
        let tables = [Column::Vertices, Column::OffShare].map(|by| GainTable::fit(&all, by));
        for t in &tables {
            println!("== gain table fitted on {} ({} instances)", dir.display(), all.len());
            print!("{}", t.text());
            println!("as Rust: {}", t.as_rust());
        }
        tables
    });
    let fitted = Fitted { by_vertices: tables.as_ref().map(|t| &t[0]), by_off_share: tables.as_ref().map(|t| &t[1]) };
    let budgets = if args.degrade_budgets_ms.is_empty() {
        default_budgets(&test.frames, 2.0)
    } else {
        args.degrade_budgets_ms.clone()
    };
    let instances: usize = test.frames.iter().map(Vec::len).sum();
    let full: Vec<f64> = test.frames.iter().map(|f| f.iter().map(|c| c.cost_ms).sum()).collect();
    println!(
        "== degrade curve: {} frames, {instances} instances with frustum points, full learned cost per frame \
         {:.1} ms mean, {:.1} ms max",
        test.frames.len(),
        full.iter().sum::<f64>() / full.len().max(1) as f64,
        full.iter().copied().fold(0.0, f64::max)
    );
    if let Some(path) = &args.degrade_instances {
        let rows: Vec<String> = test.frames.iter().flatten().map(CurveInstance::csv_row).collect();
        let text = format!("{INSTANCE_CSV_HEADER}\n{}\n", rows.join("\n"));
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    let points = curve(&test.frames, &budgets, &Rule::ALL, fitted, args.seed);
    print!("{}", table(&points));
    std::fs::write(out, csv(&points)).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    if let Some(png) = &args.degrade_plot {
        let mut lines: Vec<Line> = Vec::new();
        for p in &points {
            let Some(mae) = p.mae_m else { continue };
            match lines.iter_mut().find(|l| l.name == p.rule) {
                Some(l) => l.points.push((p.budget_ms, mae)),
                None => lines.push(Line { name: p.rule.to_string(), points: vec![(p.budget_ms, mae)] }),
            }
        }
        let title = format!("Depth MAE vs model-time budget ({} frames, {})", test.frames.len(), choice.name());
        plot_curve(png, &title, &lines)?;
        println!("wrote {}", png.display());
    }
    Ok(())
}
