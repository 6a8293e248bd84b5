//! What one frame fed each stage after frustum, captured by driving the
//! core's own stage methods (`pipeline::work::FrameWork`) and batchers in
//! the order `Core::densify` does, so the model-only mode and the criterion
//! benches time a stage (or a model's batches) alone on exactly the inputs
//! the service builds.

use std::sync::Arc;
use wysiwyd_core::contract::items::{IfstItem, MeshItem};
use wysiwyd_core::error::Result;
use wysiwyd_core::frame::{Deadline, Frame};
use wysiwyd_core::pipeline::work::{FrameWork, MeshArgs};
use wysiwyd_core::Core;

#[derive(Clone, Debug, Default)]
pub struct StageInputs {
    /// IFST items, one per instance on the learned path, in instance order.
    pub ifst: Vec<Arc<IfstItem>>,
    /// `mesh::build` arguments of each instance IFST kept enough points of.
    pub mesh_args: Vec<MeshArgs>,
    /// MDCNet items, one per instance with a mesh, in instance order.
    pub mdcnet: Vec<Arc<MeshItem>>,
    /// `unproject` input of every instance: (u, v, z) of its virtual points.
    pub pixels_depth: Vec<Vec<(f32, f32, f32)>>,
}

/// Runs `frame` on the learned path through `core`'s batchers and returns
/// every stage's input.
pub async fn capture(core: &Core, frame: &Frame) -> Result<StageInputs> {
    let mut work = FrameWork::gather(Arc::new(frame.clone()), core.config().caps);
    let items = work.ifst_inputs(Deadline::NONE)?;
    let ifst_done = core.ifst_batcher().submit_group(items.iter().map(|(_, i)| i.clone()).collect(), None).await?;
    let logits: Vec<&[f32]> = ifst_done.iter().map(|d| d.output.as_slice()).collect();
    let mesh_args = work.keep(&items, &logits, core.keep_rule());
    let meshes = work.meshes(&mesh_args, Deadline::NONE)?;
    let mdc_done = core.mdcnet_batcher().submit_group(meshes.iter().map(|(_, m)| m.clone()).collect(), None).await?;
    let depth2: Vec<&[f32]> = mdc_done.iter().map(|d| d.output.depth2.as_slice()).collect();
    work.depths(&meshes, &depth2);
    work.fill(Deadline::NONE)?;
    Ok(StageInputs {
        ifst: items.into_iter().map(|(_, i)| i).collect(),
        mesh_args,
        mdcnet: meshes.into_iter().map(|(_, m)| m).collect(),
        pixels_depth: work.pixels_depth().into_iter().map(<[_]>::to_vec).collect(),
    })
}
