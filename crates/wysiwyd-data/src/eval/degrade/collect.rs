//! One evaluation frame measured for the curve: every instance scored
//! under `wysiwyd` and under `nearest` (the eval's own runs), its size as
//! admission sees it, and the model items its learned path builds (for
//! timing the buckets).

use super::{CurveInstance, Errors};
use crate::eval::dataset::{EvalFrame, MaskChoice};
use crate::eval::run::{dense_frame, masks_of, pipeline_frame, Run};
use crate::eval::worst::InstanceScore;
use std::sync::Arc;
use wysiwyd_core::contract::items::{IfstItem, MeshItem};
use wysiwyd_core::frame::{Deadline, Method};
use wysiwyd_core::pipeline::work::FrameWork;
use wysiwyd_core::Core;

/// A frame's curve instances (costs not yet set) and its model items.
#[derive(Clone, Debug, Default)]
pub struct FrameCapture {
    pub instances: Vec<CurveInstance>,
    pub ifst: Vec<Arc<IfstItem>>,
    pub mdcnet: Vec<Arc<MeshItem>>,
}

fn errors(s: Option<&InstanceScore>) -> Errors {
    s.map_or(Errors::default(), |s| Errors { sum_abs: s.mae_m.unwrap_or(0.0) * s.points as f64, count: s.points })
}

/// Abstaining is off here (every frame's `min_confidence` is 0): the curve
/// compares every instance's learned and `nearest` errors, and admission
/// weighs instances before IFST has said anything about them.
const NO_ABSTAINING: Option<f32> = Some(0.0);

async fn scores(core: &Core, f: &EvalFrame, choice: MaskChoice, method: Method) -> anyhow::Result<Vec<InstanceScore>> {
    let mut run = Run::new(method, choice.name()).with_min_confidence(NO_ABSTAINING);
    dense_frame(core, f, &mut run).await
}

/// Measures `f` on its `choice` masks. Instances without frustum points
/// are left out: admission never weighs them and neither method gives
/// them a virtual point.
pub async fn collect_frame(core: &Core, f: &EvalFrame, choice: MaskChoice) -> anyhow::Result<FrameCapture> {
    let given = f.as_given(choice)?;
    let f = given.as_ref();
    let learned = scores(core, f, choice, Method::Wysiwyd).await?;
    let nearest = scores(core, f, choice, Method::Nearest).await?;
    let masks = masks_of(f);
    let frame = pipeline_frame(f, f.points.clone(), &masks, Method::Wysiwyd, 0, NO_ABSTAINING);
    let mut work = FrameWork::gather(Arc::new(frame), core.config().caps);
    let sizes = work.sizes();
    let err = |e: wysiwyd_core::error::Error| anyhow::anyhow!("frame {}: {e}", f.id);
    // The learned path's model items, built as `Core::densify` builds them.
    let items = work.ifst_inputs(Deadline::NONE).map_err(err)?;
    let done = core.ifst_batcher().submit_group(items.iter().map(|(_, i)| i.clone()).collect(), None).await;
    let done = done.map_err(err)?;
    let logits: Vec<&[f32]> = done.iter().map(|d| d.output.as_slice()).collect();
    let mesh_args = work.keep(&items, &logits, core.keep_rule());
    let meshes = work.meshes(&mesh_args, Deadline::NONE).map_err(err)?;
    let instances = sizes
        .iter()
        .filter_map(|s| {
            let inst = f.instances.get(s.instance)?;
            Some(CurveInstance {
                frame: f.id.clone(),
                instance: inst.id,
                class: inst.class_name.clone(),
                depth_m: s.depth_m,
                ifst_points: s.ifst_points,
                mdc_vertices: s.mdc_vertices,
                off_share: s.off_share,
                cost_ms: 0.0,
                learned: errors(learned.get(s.instance)),
                nearest: errors(nearest.get(s.instance)),
            })
        })
        .collect();
    Ok(FrameCapture {
        instances,
        ifst: items.into_iter().map(|(_, i)| i).collect(),
        mdcnet: meshes.into_iter().map(|(_, m)| m).collect(),
    })
}
