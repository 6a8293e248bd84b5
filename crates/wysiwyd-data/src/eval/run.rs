//! Running the real pipeline (the service's `Core::densify`, in process) on
//! evaluation frames and adding up the scores per (method, masks).

use super::confidence::Sweep;
use super::dataset::EvalFrame;
use super::groups::Grouped;
use super::leave_out::{leave_out, score_hidden, LeaveOutMetrics, LeaveOutTally, Target};
use super::score::{score_instance, DenseMetrics, DenseTally, FrameInput, InstanceInput};
use super::worst::InstanceScore;
use anyhow::Context;
use serde::Serialize;
use wysiwyd_core::frame::{Frame, FrameResult, Instance, Method, Options, Point};
use wysiwyd_core::masks::Mask;
use wysiwyd_core::pipeline::frustum;
use wysiwyd_core::{Core, RequestTiming};

/// What one (method, masks) run adds up to.
#[derive(Clone, Debug)]
pub struct Run<T> {
    pub method: Method,
    /// `noisy`, `clean`, or `boxes` (KITTI box-derived masks).
    pub masks: String,
    /// `Options::pixel_stride` of every frame (0 = the vertex lattice).
    pub pixel_stride: u32,
    pub frames: u64,
    pub total_ms: f64,
    pub tally: Grouped<T>,
    /// `Options::min_confidence` of every frame (None = the core's default).
    pub min_confidence: Option<f32>,
    /// Dense runs: every instance's confidence and tally, for `--confidence-sweep`.
    pub sweep: Sweep,
}

impl<T: super::groups::Tally> Run<T> {
    pub fn new(method: Method, masks: &str) -> Self {
        Run {
            method,
            masks: masks.to_string(),
            pixel_stride: 0,
            frames: 0,
            total_ms: 0.0,
            tally: Grouped::default(),
            min_confidence: None,
            sweep: Sweep::default(),
        }
    }

    /// Every frame asks for `min` as its `min_confidence` (0 serves every instance).
    pub fn with_min_confidence(self, min: Option<f32>) -> Self {
        Run { min_confidence: min, ..self }
    }

    pub fn with_pixel_stride(self, pixel_stride: u32) -> Self {
        Run { pixel_stride, ..self }
    }

    fn record<M>(&self, served_by: &str, f: impl Fn(&T) -> M) -> Record<M> {
        Record {
            method: self.method.name().to_string(),
            masks: self.masks.clone(),
            pixel_stride: self.pixel_stride,
            frames: self.frames,
            served_by: served_by.to_string(),
            mean_frame_ms: (self.frames > 0).then(|| self.total_ms / self.frames as f64),
            groups: self.tally.map(f),
        }
    }
}

/// One record of the JSON report.
#[derive(Clone, Debug, Serialize)]
pub struct Record<M> {
    pub method: String,
    pub masks: String,
    pub pixel_stride: u32,
    pub frames: u64,
    /// Contract and model weights (`untrained` / `trained`) of the core that ran it.
    pub served_by: String,
    /// Mean of the core's own `total` stage time per frame.
    pub mean_frame_ms: Option<f64>,
    #[serde(flatten)]
    pub groups: Grouped<M>,
}

impl Run<DenseTally> {
    pub fn dense_record(&self, served_by: &str) -> Record<DenseMetrics> {
        self.record(served_by, DenseTally::metrics)
    }
}

impl Run<LeaveOutTally> {
    pub fn leave_out_record(&self, served_by: &str) -> Record<LeaveOutMetrics> {
        self.record(served_by, LeaveOutTally::metrics)
    }
}

/// The pipeline's frame for `points` and one mask per instance.
pub(crate) fn pipeline_frame(
    f: &EvalFrame,
    points: Vec<Point>,
    masks: &[&Mask],
    method: Method,
    pixel_stride: u32,
    min_confidence: Option<f32>,
) -> Frame {
    let instances = f
        .instances
        .iter()
        .zip(masks)
        .map(|(i, m)| Instance { id: i.id, class_name: i.class_name.clone(), score: i.score, mask: (*m).clone() })
        .collect();
    Frame {
        frame_id: f.id.clone(),
        points,
        calib: f.calibration.clone(),
        image_width: f.image_width,
        image_height: f.image_height,
        instances,
        options: Options {
            method,
            deadline: None,
            return_merged: false,
            return_kept: true,
            pixel_stride,
            allow_degrade: false,
            min_confidence,
            edge_trim_px: None,
        },
    }
}

async fn densify(core: &Core, frame: Frame) -> anyhow::Result<FrameResult> {
    let id = frame.frame_id.clone();
    core.densify(frame, RequestTiming::now()).await.map_err(|e| anyhow::anyhow!("frame {id}: densify failed: {e}"))
}

/// The masks the pipeline is given, one per instance of `f` (a frame from [`EvalFrame::as_given`]).
pub(crate) fn masks_of(f: &EvalFrame) -> Vec<&Mask> {
    f.instances.iter().map(|i| &i.mask).collect()
}

/// Densifies `f` (a frame as given under the run's masks,
/// [`EvalFrame::as_given`]) with `run.method` and scores every instance
/// against the frame's dense truth; returns each instance's score.
pub async fn dense_frame(core: &Core, f: &EvalFrame, run: &mut Run<DenseTally>) -> anyhow::Result<Vec<InstanceScore>> {
    let truth = f.truth.as_ref().with_context(|| format!("frame {} has no dense truth", f.id))?;
    let masks = masks_of(f);
    let frame = pipeline_frame(f, f.points.clone(), &masks, run.method, run.pixel_stride, run.min_confidence);
    let result = densify(core, frame).await?;
    // The same frustums the core gathered: same points, calibration and masks.
    let frustums = frustum::gather(&f.points, &f.calibration, f.image_width, f.image_height, &masks);
    let frame = FrameInput {
        points: &f.points,
        calib: &f.calibration,
        image_width: f.image_width,
        image_height: f.image_height,
        truth,
    };
    let mut scores = Vec::with_capacity(f.instances.len());
    for (((inst, mask), fr), res) in f.instances.iter().zip(&masks).zip(&frustums).zip(&result.instances) {
        let input = InstanceInput { id: inst.id, label: &inst.label, mask, frustum: fr };
        let t = score_instance(&frame, &input, res, run.method).with_context(|| format!("frame {}", f.id))?;
        run.tally.add(&inst.label, &t);
        run.sweep.add(&inst.label, res.confidence.map(|c| c.score), &t);
        scores.push(InstanceScore::new(&f.id, inst.id, &inst.label, &t).with_confidence(res));
    }
    run.frames += 1;
    run.total_ms += result.timings.total_us as f64 / 1000.0;
    Ok(scores)
}

/// The leave-out test on `f` (as given, [`EvalFrame::as_given`]): hide
/// `share` of each object's points (seeded), densify from the rest with
/// `run.method`, score at the hidden pixels.
pub async fn leave_out_frame(
    core: &Core,
    f: &EvalFrame,
    share: f64,
    seed: u64,
    run: &mut Run<LeaveOutTally>,
) -> anyhow::Result<()> {
    let masks = masks_of(f);
    let targets: Vec<Target<'_>> =
        f.instances.iter().zip(&masks).map(|(i, m)| Target { id: i.id, mask: m, label: &i.label }).collect();
    let lo = leave_out(&f.points, &f.calibration, &targets, share, seed, &f.id);
    let frame = pipeline_frame(f, lo.points, &masks, run.method, run.pixel_stride, run.min_confidence);
    let result = densify(core, frame).await?;
    for (((inst, hidden), candidates), res) in
        f.instances.iter().zip(&lo.hidden).zip(&lo.candidates).zip(&result.instances)
    {
        let mut t = score_hidden(hidden, &res.virtual_points, &f.calibration);
        t.candidates = *candidates as u64;
        run.tally.add(&inst.label, &t);
    }
    run.frames += 1;
    run.total_ms += result.timings.total_us as f64 / 1000.0;
    Ok(())
}
