//! Frames in, one sample folder out: workers cut frames in parallel, the
//! writer appends them in frame order, so the bytes do not depend on the
//! thread count.

use super::frames::{SampleFrame, SynthFolder};
use super::item::{frame_samples, InstanceSample, Keeper, Kept, TruthKeeper, BOUNDARY_BAND_PX, MIN_KEPT_POINTS};
use super::stats::{summarise, table, Sizes};
use super::writer::SampleWriter;
use crate::synth::{generate_frame, reference_frame, Split};
use anyhow::Context;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use wysiwyd_core::contract::{self, Caps};
use wysiwyd_core::infer::{BatchModel, IfstModel};
use wysiwyd_core::pipeline::frustum::Frustum;
use wysiwyd_core::pipeline::ifst_input::{self, IfstItem};

/// Where the frames come from.
#[derive(Clone, Debug)]
pub enum Source {
    /// Frames `0..frames` of `(split, seed)`, generated in memory.
    Synth { frames: u32, seed: u64, split: Split },
    /// A folder `wysiwyd synth` wrote.
    Folder(PathBuf),
    /// The canonical reference frame only.
    Reference,
}

#[derive(Clone, Debug)]
pub struct ExportConfig {
    pub source: Source,
    pub out: PathBuf,
    /// IFST model whose kept points build the MDCNet items; None = the truth foreground.
    pub ifst: Option<PathBuf>,
    /// Worker threads, 0 = one per core.
    pub jobs: usize,
    /// Share of instances also cut on their derived mask
    /// ([`SampleFrame::add_derived_copies`]); 0 = none.
    pub derived_share: f64,
    /// With `ifst`: the radius of the claim rule between a frame's
    /// instances (`pipeline::claims`); 0 = off. The service's default is
    /// `CoreConfig::default().claim_radius_m`.
    pub claim_radius_m: f32,
    /// IFST points and MDCNet vertices per item at most: cut at the caps a
    /// server runs with, the items are what it feeds the models
    /// (`Caps::DEFAULT` is also what the shipped weights learned on).
    pub caps: Caps,
}

/// What an export wrote.
#[derive(Clone, Debug)]
pub struct ExportReport {
    pub index: PathBuf,
    pub frames: usize,
    pub sizes: Vec<Sizes>,
    pub summary: Value,
    /// With `ifst`: kept vs truth over every frustum point, `(tp, fp, fn)`.
    pub ifst_confusion: Option<[usize; 3]>,
}

impl ExportReport {
    /// Eq. 12 with `c = 2` (foreground and background) over all frustum
    /// points, from the confusion and the total point count.
    pub fn ifst_miou(&self) -> Option<f64> {
        let [tp, fp, fneg] = self.ifst_confusion?;
        let total: usize = self.sizes.iter().map(|s| s.frustum).sum();
        Some(miou(tp, fp, fneg, total))
    }

    pub fn table(&self) -> String {
        table(&self.sizes)
    }
}

/// Mean of the foreground and background IoU (eq. 12, c = 2).
pub fn miou(tp: usize, fp: usize, fneg: usize, total: usize) -> f64 {
    let tn = total.saturating_sub(tp + fp + fneg);
    let iou = |a: usize, b: usize, c: usize| if a + b + c == 0 { 1.0 } else { a as f64 / (a + b + c) as f64 };
    0.5 * (iou(tp, fp, fneg) + iou(tn, fneg, fp))
}

/// Runs an IFST model one instance at a time (its smallest bucket) and
/// keeps points as the service does (`ifst_input::keep_mask`).
struct IfstKeeper {
    model: IfstModel,
}

impl Keeper for IfstKeeper {
    fn keep(&mut self, item: &IfstItem, frustum: &Frustum) -> anyhow::Result<Option<Kept>> {
        let bucket = contract::IFST_BUCKETS.iter().copied().find(|&b| b >= item.n).unwrap_or(item.n);
        let out = self.model.run(&[Arc::new(item.clone())], bucket).map_err(|e| anyhow::anyhow!("ifst: {e}"))?;
        let logits = out.first().map(Vec::as_slice).unwrap_or_default();
        let prob = ifst_input::point_probabilities(item, frustum.len(), logits);
        Ok(Some((ifst_input::keep_mask(item, frustum, logits), prob)))
    }
}

enum Frames {
    Synth { seed: u64, split: Split },
    Folder(SynthFolder),
    Reference,
}

impl Frames {
    fn load(&self, i: usize) -> anyhow::Result<SampleFrame> {
        match self {
            Frames::Synth { seed, split } => SampleFrame::from_synth(generate_frame(*seed, i as u32, *split)),
            Frames::Folder(f) => f.load(f.ids.get(i).context("frame index past the folder's frames")?),
            Frames::Reference => SampleFrame::from_synth(reference_frame()),
        }
    }
}

const TEST_REFUSED: &str = "the test split is reserved for evaluation; samples come from train or val only";

/// Cuts every instance of every frame and writes the sample folder.
pub fn export(cfg: &ExportConfig) -> anyhow::Result<ExportReport> {
    let (frames, n, source) = match &cfg.source {
        Source::Synth { frames, seed, split } => {
            anyhow::ensure!(*split != Split::Test, TEST_REFUSED);
            let src = json!({"kind": "synth", "split": split.name(), "seed": seed, "frames": frames});
            (Frames::Synth { seed: *seed, split: *split }, *frames as usize, src)
        }
        Source::Folder(root) => {
            let f = SynthFolder::open(root)?;
            anyhow::ensure!(f.split.as_deref() != Some("test"), "{}: {TEST_REFUSED}", root.display());
            let src =
                json!({"kind": "folder", "path": root.display().to_string(), "split": f.split, "frames": f.ids.len()});
            let n = f.ids.len();
            (Frames::Folder(f), n, src)
        }
        Source::Reference => (Frames::Reference, 1, json!({"kind": "reference", "split": "val", "frames": 1})),
    };
    if cfg.ifst.is_some() {
        wysiwyd_core::infer::init_runtime(None).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let jobs = match cfg.jobs {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        j => j,
    }
    .clamp(1, n.max(1));
    let mut writer = SampleWriter::create(&cfg.out)?;
    let mut sizes = Vec::new();
    let mut confusion: Option<[usize; 3]> = None;
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::sync_channel::<(usize, anyhow::Result<Vec<InstanceSample>>)>(jobs * 2);
    std::thread::scope(|s| -> anyhow::Result<()> {
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, frames, ifst) = (&next, &frames, cfg.ifst.as_deref());
            let cut = Cutting { derived_share: cfg.derived_share, claim_radius_m: cfg.claim_radius_m, caps: cfg.caps };
            s.spawn(move || worker(next, n, frames, ifst, cut, &tx));
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut want = 0usize;
        for (i, r) in rx {
            pending.insert(i, r);
            while let Some(r) = pending.remove(&want) {
                for smp in r.with_context(|| format!("frame {want}"))? {
                    writer.write(&smp)?;
                    sizes.push(Sizes::of(&smp));
                    if let Some(c) = smp.ifst_confusion {
                        let t = confusion.get_or_insert([0; 3]);
                        (0..3).for_each(|k| t[k] += c[k]);
                    }
                }
                want += 1;
            }
        }
        anyhow::ensure!(want == n, "only {want} of {n} frames were cut (a worker stopped)");
        Ok(())
    })?;
    let summary = summarise(&sizes);
    let mut report =
        ExportReport { index: PathBuf::new(), frames: n, sizes, summary: summary.clone(), ifst_confusion: confusion };
    let extra = json!({
        "source": source,
        "kept_from": if cfg.ifst.is_some() { "ifst" } else { "truth" },
        "derived_share": cfg.derived_share,
        "claim_radius_m": cfg.ifst.is_some().then_some(cfg.claim_radius_m),
        "ifst_model": cfg.ifst.as_ref().map(|p| p.display().to_string()),
        "ifst_confusion": confusion,
        "ifst_miou": report.ifst_miou(),
        "constants": constants(cfg.caps),
        "stats": summary,
    });
    report.index = writer.finish(extra)?;
    Ok(report)
}

/// How each frame is cut, besides the keeper.
#[derive(Clone, Copy)]
struct Cutting {
    derived_share: f64,
    claim_radius_m: f32,
    caps: Caps,
}

fn worker(
    next: &AtomicUsize,
    n: usize,
    frames: &Frames,
    ifst: Option<&Path>,
    cut: Cutting,
    tx: &mpsc::SyncSender<(usize, anyhow::Result<Vec<InstanceSample>>)>,
) {
    let mut keeper: Box<dyn Keeper> = match ifst {
        None => Box::new(TruthKeeper),
        Some(p) => match IfstModel::load(p, 1) {
            Ok(model) => Box::new(IfstKeeper { model }),
            Err(e) => {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let _ = tx.send((i, Err(anyhow::anyhow!("loading {}: {e}", p.display()))));
                return;
            }
        },
    };
    loop {
        let i = next.fetch_add(1, Ordering::SeqCst);
        if i >= n {
            return;
        }
        let r = frames.load(i).and_then(|mut f| {
            f.add_derived_copies(cut.derived_share)?;
            frame_samples(&f, keeper.as_mut(), cut.claim_radius_m, cut.caps)
        });
        let failed = r.is_err();
        if tx.send((i, r)).is_err() || failed {
            return;
        }
    }
}

/// The contract numbers the samples were cut with.
fn constants(caps: Caps) -> Value {
    json!({
        "KDE_BANDWIDTH_M": contract::KDE_BANDWIDTH_M,
        "IFST_MAX_POINTS": caps.ifst_points,
        "IFST_BINS": contract::IFST_BINS,
        "IFST_NEIGHBOURS": contract::IFST_NEIGHBOURS,
        "IFST_XYZ_SCALE_M": contract::IFST_XYZ_SCALE_M,
        "MDC_MAX_LIDAR": contract::MDC_MAX_LIDAR,
        "MDC_MAX_VERTICES": caps.mdc_vertices,
        "MDC_DEPTH_SCALE_M": contract::MDC_DEPTH_SCALE_M,
        "MDC_KNN": contract::MDC_KNN,
        "MIN_KEPT_POINTS": MIN_KEPT_POINTS,
        "BOUNDARY_BAND_PX": BOUNDARY_BAND_PX,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn miou_by_hand() {
        // 10 points: tp 4, fp 1, fn 1, tn 4 -> fg IoU 4/6, bg IoU 4/6.
        assert!((miou(4, 1, 1, 10) - 4.0 / 6.0).abs() < 1e-12);
        assert!((miou(0, 0, 0, 5) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn refuses_the_test_split() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = ExportConfig {
            source: Source::Synth { frames: 1, seed: 0, split: Split::Test },
            out: dir.path().join("s"),
            ifst: None,
            jobs: 1,
            derived_share: 0.0,
            claim_radius_m: 0.0,
            caps: Caps::DEFAULT,
        };
        let e = export(&cfg).unwrap_err().to_string();
        assert!(e.contains("reserved for evaluation"), "{e}");
    }
}
