//! One frame on its way through the stages: the per-instance state, and one
//! method per stage. The core (`Core::densify`) calls them in order, times them and
//! runs the model batches in between; the bench calls the same methods to
//! capture each stage's inputs. Nothing here waits or knows about batching.
//!
//! Instances are independent, so each stage runs them in parallel on the
//! current rayon pool (the core's CPU pool; rayon's global one elsewhere).
//! Results keep instance order, so the output does not depend on the
//! number of threads. The frame is owned (shared), so the core can move a
//! `FrameWork` onto its CPU pool and back between the model stages.

use super::baselines::{ipbasic, nearest};
use super::frustum::{self, Frustum};
use super::grid::{grid_vertices, Grid};
use super::ifst_input::{self, IfstItem};
use super::mesh::{self, MeshItem};
use super::{claims, fill, split, unproject};
use crate::contract::{Caps, IFST_BINS, KDE_BANDWIDTH_M};
use crate::error::Result;
use crate::frame::{Confidence, Deadline, Frame, InstanceResult, Method};
use crate::masks::{erode, Mask};
use rayon::prelude::*;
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
    /// Share of the frustum's points more than [`OFF_MEDIAN_M`] from that
    /// median: background or occluders inside the mask, which `nearest`
    /// copies onto the object and IFST removes (the best predictor of the
    /// learned path's gain, `admission::expected_gain_of`).
    pub off_share: f32,
}

/// How far from the frustum's median depth a point counts as off the
/// object for [`InstanceSize::off_share`], metres.
pub const OFF_MEDIAN_M: f32 = 2.0;

/// When IFST's answer on an instance is not used for the mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeepRule {
    /// Fewer kept points than this: `nearest` serves the instance.
    pub min_kept: usize,
    /// A confidence score below this abstains, unless the request sets its own.
    pub min_confidence: f32,
    /// A kept point this close (metres) to a point kept by an instance that
    /// kept more is left to that instance (`claims`); 0 = off.
    pub claim_radius_m: f32,
}

/// A model input and the instance (index in the frame) it belongs to.
pub type Indexed<T> = (usize, Arc<T>);

/// Per-instance state while a frame moves through the stages.
struct InstanceWork {
    frustum: Frustum,
    result: InstanceResult,
    /// The mask's vertex lattice (`V2`), built once, on first use.
    grid: Option<Grid>,
    /// The most vertices that lattice may have (`Caps::mdc_vertices`).
    lattice_cap: usize,
    kde: Vec<f32>,
    keep: Vec<bool>,
    /// (u, v, z) of the virtual points, whatever method made them.
    pixels_depth: Vec<(f32, f32, f32)>,
}

impl InstanceWork {
    fn grid(&mut self, mask: &Mask) -> &Grid {
        self.grid.get_or_insert_with(|| grid_vertices(mask, self.lattice_cap))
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
        let grid = self.grid.get_or_insert_with(|| grid_vertices(mask, self.lattice_cap));
        self.pixels_depth = match method {
            Method::IpBasic => ipbasic::ipbasic(mask, grid, &self.frustum),
            _ => nearest::nearest(grid, &self.frustum),
        };
    }
}

/// A frame in flight: its instances' state between stages.
pub struct FrameWork {
    frame: Arc<Frame>,
    caps: Caps,
    instances: Vec<InstanceWork>,
}

/// One instance's state and mask, handed to a stage's per-instance job.
type Slot<'a> = (usize, &'a mut InstanceWork, &'a Mask);

impl FrameWork {
    /// Stage "frustum": every mask's lidar points; the instances will be
    /// served at `caps`.
    pub fn gather(frame: Arc<Frame>, caps: Caps) -> Self {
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
                lattice_cap: caps.mdc_vertices,
                kde: Vec::new(),
                keep: Vec::new(),
                pixels_depth: Vec::new(),
            })
            .collect();
        FrameWork { frame, caps, instances }
    }

    /// Builds every lattice not built yet at `cap` vertices at most. An
    /// instance already served (degraded, or fallen back) keeps the lattice
    /// its virtual points were made on, which `fill` reads again.
    pub fn set_lattice_cap(&mut self, cap: usize) {
        for w in self.instances.iter_mut().filter(|w| w.grid.is_none()) {
            w.lattice_cap = cap;
        }
    }

    /// The frame being worked on.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }

    /// Runs `f` on the instances named by `jobs` (instance index, payload),
    /// in parallel; the results come back in `jobs` order. An index that is
    /// out of range or named twice runs once at most.
    fn par_jobs<T: Send, R: Send>(&mut self, jobs: Vec<(usize, T)>, f: impl Fn(Slot<'_>, T) -> R + Sync) -> Vec<R> {
        let mut slots: Vec<Option<Slot<'_>>> = self
            .instances
            .iter_mut()
            .zip(&self.frame.instances)
            .enumerate()
            .map(|(k, (w, inst))| Some((k, w, &inst.mask)))
            .collect();
        let tasks: Vec<(Slot<'_>, T)> =
            jobs.into_iter().filter_map(|(k, t)| slots.get_mut(k)?.take().map(|slot| (slot, t))).collect();
        tasks.into_par_iter().map(|(slot, t)| f(slot, t)).collect()
    }

    /// [`Self::par_jobs`] over every instance.
    fn par_all<R: Send>(&mut self, f: impl Fn(Slot<'_>) -> R + Sync) -> Vec<R> {
        let jobs = (0..self.instances.len()).map(|k| (k, ())).collect();
        self.par_jobs(jobs, |slot, ()| f(slot))
    }

    /// Every instance densified by a geometric method (`nearest`, `ipbasic`);
    /// an instance that finds the deadline passed fails the frame.
    pub fn geometric(&mut self, method: Method, deadline: Deadline) -> Result<()> {
        self.par_all(|(k, w, mask)| {
            deadline.check(&format!("in the {} stage (instance {k})", method.name()))?;
            w.geometric(mask, method, None);
            Ok(())
        })
        .into_iter()
        .collect()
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
            let off = depths.iter().filter(|d| (**d - depth_m).abs() > OFF_MEDIAN_M).count();
            out.push(InstanceSize {
                instance,
                ifst_points: w.frustum.len().min(self.caps.ifst_points),
                mdc_vertices: mask.pixel_count().min(self.caps.mdc_vertices),
                depth_m,
                off_share: off as f32 / depths.len().max(1) as f32,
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

    /// [`Self::degrade`] on a lattice of at most `cap` vertices, unless its
    /// lattice is built already (under a density budget an instance shed for
    /// lack of time gets the budget's floor, not the server's raised cap).
    pub fn degrade_on(&mut self, index: usize, reason: String, cap: usize) {
        if let Some(w) = self.instances.get_mut(index).filter(|w| w.grid.is_none()) {
            w.lattice_cap = cap;
        }
        self.degrade(index, reason);
    }

    /// Serves instance `index` by `nearest` over its IFST-kept points only
    /// (MDCNet's own starting point, so the background IFST removed stays
    /// out) when MDCNet could not run in time; `reason` goes in its
    /// `fallback_reason`. Without kept points it is [`Self::degrade`].
    pub fn degrade_kept(&mut self, index: usize, reason: String) {
        let Some((w, mask)) = self.instance(index) else { return };
        if !w.keep.iter().any(|k| *k) {
            return w.geometric(mask, Method::Nearest, Some(reason));
        }
        let kept = w.frustum.subset(&w.keep);
        w.result.method = Method::Nearest;
        w.result.fallback_reason = Some(reason);
        w.pixels_depth = nearest::nearest(w.grid(mask), &kept);
    }

    /// Stage "split" (Algorithm 1) and the IFST input of every instance with
    /// frustum points that is still on the learned path; the others are
    /// marked as having none. Checks the deadline before each instance.
    pub fn ifst_inputs(&mut self, deadline: Deadline) -> Result<Vec<Indexed<IfstItem>>> {
        let (w_img, h_img) = (self.frame.image_width, self.frame.image_height);
        let max_points = self.caps.ifst_points;
        let items = self.par_all(|(index, w, mask)| {
            deadline.check(&format!("in the split stage (instance {index})"))?;
            if w.result.method != Method::Wysiwyd {
                return Ok(None);
            }
            if w.frustum.is_empty() {
                w.result.fallback_reason = Some("no lidar points in the mask's frustum".into());
                return Ok(None);
            }
            let s = split::split(&w.frustum.depths(), KDE_BANDWIDTH_M, IFST_BINS);
            let item = ifst_input::build(&w.frustum, &s, mask, max_points, (w_img, h_img));
            w.kde = s.kde;
            Ok(Some((index, Arc::new(item))))
        });
        flatten(items)
    }

    /// IFST's logits back onto each frustum (aligned with `items`), and each
    /// instance's [`Confidence`]. Kept points that another instance's
    /// surface claims are released first (`claims`, with `rule`'s radius).
    /// An instance scored below `rule`'s minimum confidence abstains (no
    /// virtual points); one with fewer than its minimum of kept points falls
    /// back to `nearest`; the others' kept points are returned for the mesh
    /// stage.
    pub fn keep(&mut self, items: &[Indexed<IfstItem>], logits: &[&[f32]], rule: KeepRule) -> Vec<MeshArgs> {
        let min_confidence = self.frame.options.min_confidence.unwrap_or(rule.min_confidence);
        let jobs: Vec<_> = items.iter().zip(logits).map(|((index, item), logits)| (*index, (item, *logits))).collect();
        let scored = self.par_jobs(jobs.clone(), |(index, w, _), (item, logits)| {
            w.keep = ifst_input::keep_mask(item, &w.frustum, logits);
            (index, ifst_input::point_probabilities(item, w.frustum.len(), logits))
        });
        let mut probs = vec![Vec::new(); self.instances.len()];
        for (index, p) in scored {
            if let Some(slot) = probs.get_mut(index) {
                *slot = p;
            }
        }
        let claims = self.release_claimed(rule.claim_radius_m, probs);
        let ids: Vec<u64> = self.instances.iter().map(|w| w.result.id).collect();
        let args = self.par_jobs(jobs, |(index, w, mask), (item, logits)| {
            let kept: Vec<usize> = w.keep.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| i).collect();
            w.result.kept_count = kept.len();
            w.result.released = claims.get(index).copied().flatten().map_or(0, |c| c.released);
            let confidence = Confidence::of(ifst_input::kept_logits(item, &w.keep, logits), kept.len());
            w.result.confidence = Some(confidence);
            let claimed = claims.get(index).copied().flatten().map(|c| {
                let by = ids.get(c.by).copied().unwrap_or_default();
                format!(
                    "; {} more lay on the surface of instance {by}, which kept more, and were left to it",
                    c.released
                )
            });
            if confidence.score < min_confidence {
                w.result.abstained = true;
                w.result.fallback_reason =
                    Some(confidence.abstain_reason(min_confidence) + claimed.as_deref().unwrap_or(""));
                return None;
            }
            if kept.len() < rule.min_kept {
                let reason = format!(
                    "IFST kept {} of {} frustum points (fewer than {}){}",
                    kept.len(),
                    w.frustum.len(),
                    rule.min_kept,
                    claimed.as_deref().unwrap_or("")
                );
                w.geometric(mask, Method::Nearest, Some(reason));
                return None;
            }
            Some(MeshArgs {
                instance: index,
                kept_pixel: kept.iter().filter_map(|&i| w.frustum.pixel.get(i).copied()).collect(),
                kept_depth: kept.iter().filter_map(|&i| w.frustum.cam.get(i).map(|c| c[2])).collect(),
                kept_kde: kept.iter().filter_map(|&i| w.kde.get(i).copied()).collect(),
            })
        });
        args.into_iter().flatten().collect()
    }

    /// [`claims::release_in_frame`] over the instances' kept points;
    /// `probs` are IFST's per-point probabilities by instance index.
    fn release_claimed(&mut self, radius_m: f32, probs: Vec<Vec<f32>>) -> Vec<Option<claims::Claim>> {
        let mut keep: Vec<Vec<bool>> = self.instances.iter_mut().map(|w| std::mem::take(&mut w.keep)).collect();
        let frustums: Vec<&Frustum> = self.instances.iter().map(|w| &w.frustum).collect();
        let masks: Vec<&Mask> = self.frame.instances.iter().map(|i| &i.mask).collect();
        let image = (self.frame.image_width, self.frame.image_height);
        let claims = claims::release_in_frame(&frustums, &masks, &mut keep, probs, radius_m, image);
        for (w, k) in self.instances.iter_mut().zip(keep) {
            w.keep = k;
        }
        claims
    }

    /// Stage "mesh": MDCNet's input per instance; a mask too thin for the
    /// coarse lattices (e.g. a two-pixel diagonal) falls back to `nearest`.
    pub fn meshes(&mut self, args: &[MeshArgs], deadline: Deadline) -> Result<Vec<Indexed<MeshItem>>> {
        let jobs = args.iter().map(|a| (a.instance, a)).collect();
        let items = self.par_jobs(jobs, |(index, w, mask), a| {
            deadline.check(&format!("in the mesh stage (instance {index})"))?;
            let built = mesh::build(mask, w.grid(mask), &a.kept_pixel, &a.kept_depth, &a.kept_kde);
            Ok(match built {
                Some(m) => Some((index, Arc::new(m))),
                None => {
                    w.geometric(mask, Method::Nearest, Some("the mask is too small for the mesh".into()));
                    None
                }
            })
        });
        flatten(items)
    }

    /// MDCNet's vertex depths (aligned with `items`) as virtual pixels.
    pub fn depths(&mut self, items: &[Indexed<MeshItem>], depth2: &[&[f32]]) {
        let jobs = items.iter().zip(depth2).map(|((index, item), d)| (*index, (item, *d))).collect();
        self.par_jobs(jobs, |(_, w, _), (item, d)| w.pixels_depth = mesh::depths(item, d));
    }

    /// With `options.pixel_stride > 0`, every k-th mask pixel gets a depth
    /// blended from the lattice (`fill`).
    pub fn fill(&mut self, deadline: Deadline) -> Result<()> {
        let stride = self.frame.options.pixel_stride;
        if stride == 0 {
            return Ok(());
        }
        self.par_all(|(k, w, mask)| {
            deadline.check(&format!("in the fill stage (instance {k})"))?;
            if !w.pixels_depth.is_empty() {
                let lattice = w.grid(mask).stride;
                w.pixels_depth = fill::fill(mask, lattice, &w.pixels_depth, stride);
            }
            Ok(())
        })
        .into_iter()
        .collect()
    }

    /// Drops the virtual points within `options.edge_trim_px` (else
    /// `default_px`) pixels of the instance mask's edge, where they are most
    /// often off their object (`masks::erode`). After `fill`, so the trim is
    /// in pixels whatever the stride; the methods' inputs are untouched.
    pub fn trim_edges(&mut self, default_px: u32) {
        let r = self.frame.options.edge_trim_px.unwrap_or(default_px);
        if r == 0 {
            return;
        }
        let (image_w, image_h) = (self.frame.image_width, self.frame.image_height);
        self.par_all(|(_, w, mask)| {
            if w.pixels_depth.is_empty() {
                return;
            }
            let before = w.pixels_depth.len();
            let pixel = |u: f32, v: f32| ((u - 0.5).round() as i64, (v - 0.5).round() as i64);
            // Per point: (2r+1)^2 bounds-checked lookups; the whole erosion:
            // a few slice operations per crop pixel (measured ~4x cheaper per
            // lookup). So per point only for a sparse lattice in a large mask.
            let side = 2 * r as usize + 1;
            let sparse = w.pixels_depth.len() * side * side * 4 < mask.bits.len();
            let interior = (!sparse).then(|| erode::interior(mask, r, image_w, image_h));
            w.pixels_depth.retain(|&(u, v, _)| {
                let (x, y) = pixel(u, v);
                match &interior {
                    Some(inner) => inner.contains(x, y),
                    None => erode::is_interior(mask, x, y, r, image_w, image_h),
                }
            });
            w.result.edge_trimmed = before - w.pixels_depth.len();
        });
    }

    /// The `unproject` input of every instance: (u, v, z) of its virtual points.
    pub fn pixels_depth(&self) -> Vec<&[(f32, f32, f32)]> {
        self.instances.iter().map(|w| w.pixels_depth.as_slice()).collect()
    }

    /// Stage "unproject": virtual points into the lidar frame, the kept
    /// points and the merged cloud when asked for.
    pub fn finish(self, intensity: f32) -> (Vec<InstanceResult>, Option<Vec<[f32; 5]>>) {
        let frame = &*self.frame;
        let options = &frame.options;
        let results: Vec<InstanceResult> = self
            .instances
            .into_par_iter()
            .map(|mut w| {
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
                w.result
            })
            .collect();
        let merged = options.return_merged.then(|| {
            let virtual_points: Vec<_> = results.iter().flat_map(|r| r.virtual_points.iter().copied()).collect();
            unproject::merge(&frame.points, &virtual_points)
        });
        (results, merged)
    }

    fn instance(&mut self, index: usize) -> Option<(&mut InstanceWork, &Mask)> {
        let mask = &self.frame.instances.get(index)?.mask;
        self.instances.get_mut(index).map(|w| (w, mask))
    }
}

/// The per-instance results of a stage that checks the deadline: the first
/// error (in instance order) fails the frame; instances without an item drop out.
fn flatten<T>(results: Vec<Result<Option<T>>>) -> Result<Vec<T>> {
    results.into_iter().filter_map(Result::transpose).collect()
}

#[cfg(test)]
#[path = "work_claims_tests.rs"]
mod claims_tests;
