//! One frame on its way through the stages: the per-instance state, and one
//! method per stage. The core (`Core::densify`) calls them in order, times them and
//! runs the model batches in between; the bench calls the same methods to
//! capture each stage's inputs. Nothing here waits or knows about batching.

use super::baselines::{ipbasic, nearest};
use super::frustum::{self, Frustum};
use super::grid::{grid_vertices, Grid};
use super::ifst_input::{self, IfstItem};
use super::mesh::{self, MeshItem};
use super::{fill, split, unproject};
use crate::contract::{IFST_BINS, IFST_MAX_POINTS, KDE_BANDWIDTH_M, MDC_MAX_VERTICES};
use crate::error::Result;
use crate::frame::{Deadline, Frame, InstanceResult, Method};
use crate::masks::Mask;
use std::sync::Arc;

/// What `mesh::build` is given for one instance besides its mask: the
/// IFST-kept points' pixels, depths and KDE, aligned.
#[derive(Clone, Debug, Default)]
pub struct MeshArgs {
    /// Index of the instance in the frame.
    pub instance: usize,
    pub kept_pixel: Vec<[f32; 2]>,
    pub kept_depth: Vec<f32>,
    pub kept_kde: Vec<f32>,
}

/// What admission weighs for one instance before its learned path runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InstanceSize {
    /// Index of the instance in the frame.
    pub instance: usize,
    /// IFST's input points (the frustum, subsampled to the contract's cap).
    pub ifst_points: usize,
    /// MDCNet's vertices at most (the lattice is capped, and never has more than the mask's pixels).
    pub mdc_vertices: usize,
    /// Median camera depth of the frustum, metres.
    pub depth_m: f32,
}

/// A model input and the instance (index in the frame) it belongs to.
pub type Indexed<T> = (usize, Arc<T>);

/// Per-instance state while a frame moves through the stages.
struct InstanceWork {
    frustum: Frustum,
    result: InstanceResult,
    /// The mask's vertex lattice (`V2`), built once, on first use.
    grid: Option<Grid>,
    kde: Vec<f32>,
    keep: Vec<bool>,
    /// (u, v, z) of the virtual points, whatever method made them.
    pixels_depth: Vec<(f32, f32, f32)>,
}

impl InstanceWork {
    fn grid(&mut self, mask: &Mask) -> &Grid {
        self.grid.get_or_insert_with(|| grid_vertices(mask, MDC_MAX_VERTICES))
    }

    /// Densifies with a geometric method; `reason` marks a fallback from the
    /// learned path.
    fn geometric(&mut self, mask: &Mask, method: Method, reason: Option<String>) {
        self.result.method = method;
        self.result.fallback_reason = reason;
        if self.frustum.is_empty() {
            let why = "no lidar points in the mask's frustum";
            self.result.fallback_reason =
                Some(self.result.fallback_reason.take().map_or_else(|| why.to_string(), |r| format!("{r}; {why}")));
            return;
        }
        let grid = self.grid.get_or_insert_with(|| grid_vertices(mask, MDC_MAX_VERTICES));
        self.pixels_depth = match method {
            Method::IpBasic => ipbasic::ipbasic(mask, grid, &self.frustum),
            _ => nearest::nearest(grid, &self.frustum),
        };
    }
}

/// A frame in flight: its instances' state between stages.
pub struct FrameWork<'f> {
    frame: &'f Frame,
    instances: Vec<InstanceWork>,
}

impl<'f> FrameWork<'f> {
    /// Stage "frustum": every mask's lidar points.
    pub fn gather(frame: &'f Frame) -> Self {
        let masks: Vec<_> = frame.instances.iter().map(|i| &i.mask).collect();
        let frustums = frustum::gather(&frame.points, &frame.calib, frame.image_width, frame.image_height, &masks);
        let instances = frame
            .instances
            .iter()
            .zip(frustums)
            .map(|(inst, f)| InstanceWork {
                result: InstanceResult {
                    id: inst.id,
                    class_name: inst.class_name.clone(),
                    method: frame.options.method,
                    frustum_count: f.len(),
                    ..InstanceResult::default()
                },
                frustum: f,
                grid: None,
                kde: Vec::new(),
                keep: Vec::new(),
                pixels_depth: Vec::new(),
            })
            .collect();
        FrameWork { frame, instances }
    }

    /// Every instance densified by a geometric method (`nearest`, `ipbasic`);
    /// stops at the first instance that finds the deadline passed.
    pub fn geometric(&mut self, method: Method, deadline: Deadline) -> Result<()> {
        let masks = self.frame.instances.iter().map(|i| &i.mask);
        for (k, (w, mask)) in self.instances.iter_mut().zip(masks).enumerate() {
            deadline.check(&format!("in the {} stage (instance {k})", method.name()))?;
            w.geometric(mask, method, None);
        }
        Ok(())
    }

    /// Frustum points of all instances (what `return_kept` can return at most).
    pub fn frustum_points(&self) -> u64 {
        self.instances.iter().map(|w| w.frustum.len() as u64).sum()
    }

    /// The instances with frustum points, as admission weighs them.
    pub fn sizes(&self) -> Vec<InstanceSize> {
        let masks = self.frame.instances.iter().map(|i| &i.mask);
        let mut out = Vec::new();
        for (instance, (w, mask)) in self.instances.iter().zip(masks).enumerate() {
            if w.frustum.is_empty() {
                continue;
            }
            let mut depths = w.frustum.depths();
            let mid = depths.len() / 2;
            let depth_m = depths.select_nth_unstable_by(mid, f32::total_cmp).1.to_owned();
            out.push(InstanceSize {
                instance,
                ifst_points: w.frustum.len().min(IFST_MAX_POINTS),
                mdc_vertices: mask.pixel_count().min(MDC_MAX_VERTICES),
                depth_m,
            });
        }
        out
    }

    /// Serves instance `index` with `nearest` instead of the learned path
    /// (degradation under load); `reason` goes in its `fallback_reason`.
    pub fn degrade(&mut self, index: usize, reason: String) {
        if let Some((w, mask)) = self.instance(index) {
            w.geometric(mask, Method::Nearest, Some(reason));
        }
    }

    /// Stage "split" (Algorithm 1) and the IFST input of every instance with
    /// frustum points that is still on the learned path; the others are
    /// marked as having none. Checks the deadline before each instance.
    pub fn ifst_inputs(&mut self, deadline: Deadline) -> Result<Vec<Indexed<IfstItem>>> {
        let (w_img, h_img) = (self.frame.image_width, self.frame.image_height);
        let mut items = Vec::new();
        let masks = self.frame.instances.iter().map(|i| &i.mask);
        for (index, (w, mask)) in self.instances.iter_mut().zip(masks).enumerate() {
            deadline.check(&format!("in the split stage (instance {index})"))?;
            if w.result.method != Method::Wysiwyd {
                continue;
            }
            if w.frustum.is_empty() {
                w.result.fallback_reason = Some("no lidar points in the mask's frustum".into());
                continue;
            }
            let s = split::split(&w.frustum.depths(), KDE_BANDWIDTH_M, IFST_BINS);
            let item = ifst_input::build(&w.frustum, &s, mask, w_img, h_img);
            w.kde = s.kde;
            items.push((index, Arc::new(item)));
        }
        Ok(items)
    }

    /// IFST's logits back onto each frustum (aligned with `items`). An
    /// instance with fewer than `min_kept` kept points falls back to
    /// `nearest`; the others' kept points are returned for the mesh stage.
    pub fn keep(&mut self, items: &[Indexed<IfstItem>], logits: &[&[f32]], min_kept: usize) -> Vec<MeshArgs> {
        let mut args = Vec::new();
        for ((index, item), logits) in items.iter().zip(logits) {
            let Some((w, mask)) = self.instance(*index) else { continue };
            w.keep = ifst_input::keep_mask(item, &w.frustum, logits);
            let kept: Vec<usize> = w.keep.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| i).collect();
            w.result.kept_count = kept.len();
            if kept.len() < min_kept {
                let reason =
                    format!("IFST kept {} of {} frustum points (fewer than {min_kept})", kept.len(), w.frustum.len());
                w.geometric(mask, Method::Nearest, Some(reason));
                continue;
            }
            args.push(MeshArgs {
                instance: *index,
                kept_pixel: kept.iter().filter_map(|&i| w.frustum.pixel.get(i).copied()).collect(),
                kept_depth: kept.iter().filter_map(|&i| w.frustum.cam.get(i).map(|c| c[2])).collect(),
                kept_kde: kept.iter().filter_map(|&i| w.kde.get(i).copied()).collect(),
            });
        }
        args
    }

    /// Stage "mesh": MDCNet's input per instance; a mask too thin for the
    /// coarse lattices (e.g. a two-pixel diagonal) falls back to `nearest`.
    pub fn meshes(&mut self, args: &[MeshArgs], deadline: Deadline) -> Result<Vec<Indexed<MeshItem>>> {
        let mut items = Vec::new();
        for a in args {
            deadline.check(&format!("in the mesh stage (instance {})", a.instance))?;
            let Some((w, mask)) = self.instance(a.instance) else { continue };
            let built = mesh::build(mask, w.grid(mask), &a.kept_pixel, &a.kept_depth, &a.kept_kde);
            match built {
                Some(m) => items.push((a.instance, Arc::new(m))),
                None => w.geometric(mask, Method::Nearest, Some("the mask is too small for the mesh".into())),
            }
        }
        Ok(items)
    }

    /// MDCNet's vertex depths (aligned with `items`) as virtual pixels.
    pub fn depths(&mut self, items: &[Indexed<MeshItem>], depth2: &[&[f32]]) {
        for ((index, item), d) in items.iter().zip(depth2) {
            if let Some(w) = self.instances.get_mut(*index) {
                w.pixels_depth = mesh::depths(item, d);
            }
        }
    }

    /// With `options.pixel_stride > 0`, every k-th mask pixel gets a depth
    /// blended from the lattice (`fill`).
    pub fn fill(&mut self, deadline: Deadline) -> Result<()> {
        let stride = self.frame.options.pixel_stride;
        if stride == 0 {
            return Ok(());
        }
        let masks = self.frame.instances.iter().map(|i| &i.mask);
        for (k, (w, mask)) in self.instances.iter_mut().zip(masks).enumerate() {
            deadline.check(&format!("in the fill stage (instance {k})"))?;
            if !w.pixels_depth.is_empty() {
                let lattice = w.grid(mask).stride;
                w.pixels_depth = fill::fill(mask, lattice, &w.pixels_depth, stride);
            }
        }
        Ok(())
    }

    /// The `unproject` input of every instance: (u, v, z) of its virtual points.
    pub fn pixels_depth(&self) -> Vec<&[(f32, f32, f32)]> {
        self.instances.iter().map(|w| w.pixels_depth.as_slice()).collect()
    }

    /// Stage "unproject": virtual points into the lidar frame, the kept
    /// points and the merged cloud when asked for.
    pub fn finish(self, intensity: f32) -> (Vec<InstanceResult>, Option<Vec<[f32; 5]>>) {
        let frame = self.frame;
        let options = &frame.options;
        let mut merged_virtual = Vec::new();
        let mut results = Vec::with_capacity(self.instances.len());
        for mut w in self.instances {
            w.result.virtual_points = unproject::unproject(&frame.calib, &w.pixels_depth, intensity);
            if options.return_kept && !w.keep.is_empty() {
                w.result.kept_points = w
                    .frustum
                    .point_index
                    .iter()
                    .zip(&w.keep)
                    .filter(|(_, k)| **k)
                    .filter_map(|(&i, _)| frame.points.get(i as usize).copied())
                    .collect();
            }
            if options.return_merged {
                merged_virtual.extend_from_slice(&w.result.virtual_points);
            }
            results.push(w.result);
        }
        let merged = options.return_merged.then(|| unproject::merge(&frame.points, &merged_virtual));
        (results, merged)
    }

    fn instance(&mut self, index: usize) -> Option<(&mut InstanceWork, &'f Mask)> {
        let mask = &self.frame.instances.get(index)?.mask;
        self.instances.get_mut(index).map(|w| (w, mask))
    }
}
