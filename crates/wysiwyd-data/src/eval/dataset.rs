//! Frames to evaluate on: the synthetic layout read back from disk (with
//! dense truth), an in-memory [`SynthFrame`], or a real KITTI frame with
//! box-derived masks (no dense truth; leave-out only).

use crate::derived_masks::derived_masks;
use crate::synth::write::DEPTH_PNG_SCALE;
use crate::synth::SynthFrame;
use anyhow::{bail, Context};
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::{read_labels, read_velodyne, KittiCalib, KittiFrame, Label};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::sources::coco::{read_coco, CocoFile, CocoImage};
use wysiwyd_core::sources::from_boxes;

/// One object to densify and score.
#[derive(Clone, Debug)]
pub struct EvalInstance {
    pub id: u64,
    pub class_name: String,
    pub score: f32,
    /// The mask a client would send: segmenter-like (synthetic `segmentation`)
    /// or box-derived (KITTI).
    pub mask: Mask,
    /// The exact visible part (synthetic `clean_segmentation`), when known.
    pub clean: Option<Mask>,
    /// Its KITTI label: class, 3D box, occlusion, distance.
    pub label: Label,
}

/// Per-pixel and per-point truth of a synthetic frame.
#[derive(Clone, Debug)]
pub struct DenseTruth {
    /// Full image, row-major, metres; 0 = no truth.
    pub depth: Vec<f32>,
    /// Full image, the instance id whose clean mask holds the pixel; 0 = none.
    pub instance_map: Vec<u16>,
    /// Per lidar point, the instance it hit; 0 = background.
    pub point_instance: Vec<u16>,
}

#[derive(Clone, Debug)]
pub struct EvalFrame {
    pub id: String,
    pub points: Vec<Point>,
    pub calibration: Calibration,
    pub image_width: u32,
    pub image_height: u32,
    pub instances: Vec<EvalInstance>,
    pub truth: Option<DenseTruth>,
}

impl DenseTruth {
    /// Truth depth at image pixel `(x, y)` when that pixel is on instance `id`'s
    /// clean mask; `Err(other)` with the instance it shows instead (0 = none).
    pub fn depth_for(&self, width: u32, x: u32, y: u32, id: u64) -> Result<f32, u16> {
        let i = y as usize * width as usize + x as usize;
        let owner = self.instance_map.get(i).copied().unwrap_or(0);
        let d = self.depth.get(i).copied().unwrap_or(0.0);
        if u64::from(owner) == id && owner != 0 && d > 0.0 {
            Ok(d)
        } else {
            Err(owner)
        }
    }
}

/// Which mask of a synthetic instance the pipeline is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MaskChoice {
    /// The segmenter-like `segmentation` (or, on KITTI, the box-derived mask).
    Noisy,
    /// The exact visible part.
    Clean,
    /// What `--masks-from-boxes` gives real frames, made from the frame's
    /// labelled boxes by the same code ([`crate::derived_masks`]); a box
    /// with too few lidar points gets none and its instance is left out,
    /// as on real frames.
    Derived,
}

impl MaskChoice {
    pub fn name(self) -> &'static str {
        match self {
            MaskChoice::Noisy => "noisy",
            MaskChoice::Clean => "clean",
            MaskChoice::Derived => "derived",
        }
    }
}

impl EvalFrame {
    /// The frame as the pipeline is given it under `choice`: each
    /// instance's `mask` is the one `choice` names. An error names an
    /// instance without a clean mask.
    pub fn as_given(&self, choice: MaskChoice) -> anyhow::Result<Cow<'_, EvalFrame>> {
        match choice {
            MaskChoice::Noisy => Ok(Cow::Borrowed(self)),
            MaskChoice::Clean => {
                let mut f = self.clone();
                for i in &mut f.instances {
                    let clean = i.clean.clone();
                    i.mask = clean.with_context(|| format!("frame {} instance {} has no clean mask", self.id, i.id))?;
                }
                Ok(Cow::Owned(f))
            }
            MaskChoice::Derived => {
                let boxes = self.instances.iter().filter_map(|i| Some((u32::try_from(i.id).ok()?, &i.label)));
                let mut derived =
                    derived_masks(&self.points, &self.calibration, self.image_width, self.image_height, boxes)?;
                let mut f = self.clone();
                f.instances.retain_mut(|i| match u32::try_from(i.id).ok().and_then(|id| derived.remove(&id)) {
                    Some(m) => {
                        i.mask = m;
                        true
                    }
                    None => false,
                });
                Ok(Cow::Owned(f))
            }
        }
    }
}

/// Frame ids of a KITTI-layout folder: the stems of `velodyne/*.bin`, sorted.
pub fn frame_ids(root: &Path) -> anyhow::Result<Vec<String>> {
    let dir = root.join("velodyne");
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("listing {}", dir.display()))? {
        let path = entry.with_context(|| format!("listing {}", dir.display()))?.path();
        if path.extension().is_some_and(|e| e == "bin") {
            if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                ids.push(stem.to_string());
            }
        }
    }
    ids.sort();
    Ok(ids)
}

fn read_u16_png(path: &Path, w: u32, h: u32) -> anyhow::Result<Vec<u16>> {
    let img = image::open(path).with_context(|| format!("reading {}", path.display()))?.into_luma16();
    if img.dimensions() != (w, h) {
        bail!("{}: {}x{} image, the frame is {w}x{h}", path.display(), img.width(), img.height());
    }
    Ok(img.into_raw())
}

fn read_point_instance(path: &Path, n: usize) -> anyhow::Result<Vec<u16>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.len() != 2 * n {
        bail!("{}: {} bytes, expected 2 per point for {n} points", path.display(), bytes.len());
    }
    Ok(bytes.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect())
}

/// The instances of a synthetic COCO file, each with its clean mask and the
/// label line it belongs to (instance `id` is label line `id - 1`; the class
/// must agree).
fn synth_instances(coco: &CocoFile, id: &str, labels: &[Label], path: &Path) -> anyhow::Result<Vec<EvalInstance>> {
    let image = frame_image(coco, id, path)?;
    let (w, h) = (image.width, image.height);
    let noisy = wysiwyd_core::sources::coco::instances_for_image(coco, id)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let mut out = Vec::with_capacity(noisy.len());
    for inst in noisy {
        let ann = coco
            .annotations
            .iter()
            .find(|a| a.image_id == image.id && a.id == inst.id)
            .with_context(|| format!("{}: annotation {} vanished", path.display(), inst.id))?;
        let clean =
            match &ann.clean_segmentation {
                Some(s) => Some(s.decode(w, h).map_err(|e| {
                    anyhow::anyhow!("{}: annotation {} clean_segmentation: {e}", path.display(), inst.id)
                })?),
                None => None,
            };
        let label = inst
            .id
            .checked_sub(1)
            .and_then(|i| labels.get(i as usize))
            .with_context(|| format!("{}: instance {} has no label line {}", path.display(), inst.id, inst.id))?;
        if label.kind != inst.class_name {
            bail!(
                "{}: instance {} is a {} but label line {} is a {}",
                path.display(),
                inst.id,
                inst.class_name,
                inst.id,
                label.kind
            );
        }
        out.push(EvalInstance {
            id: inst.id,
            class_name: inst.class_name,
            score: inst.score,
            mask: inst.mask,
            clean,
            label: label.clone(),
        });
    }
    Ok(out)
}

/// The COCO image of frame `id` (file name stem = id).
fn frame_image<'a>(coco: &'a CocoFile, id: &str, path: &Path) -> anyhow::Result<&'a CocoImage> {
    coco.images
        .iter()
        .find(|im| Path::new(&im.file_name).file_stem().is_some_and(|s| s == id))
        .with_context(|| format!("{}: no image for frame {id}", path.display()))
}

/// One frame of a folder in the synthetic layout (see [`crate::synth`]).
pub fn load_synth_frame(root: &Path, id: &str) -> anyhow::Result<EvalFrame> {
    let file = |dir: &str, ext: &str| -> PathBuf { root.join(dir).join(format!("{id}.{ext}")) };
    let points = read_velodyne(file("velodyne", "bin")).with_context(|| format!("frame {id}"))?;
    let point_instance = read_point_instance(&file("velodyne_instance", "bin"), points.len())?;
    let calib = KittiCalib::read(file("calib", "txt"))?;
    let calibration = calib.to_calibration().map_err(|e| anyhow::anyhow!("frame {id} calibration: {e}"))?;
    let labels = read_labels(file("label_2", "txt"))?;
    let masks_path = file("masks", "json");
    let coco = read_coco(&masks_path)?;
    let (w, h) = frame_image(&coco, id, &masks_path).map(|im| (im.width, im.height))?;
    let instances = synth_instances(&coco, id, &labels, &masks_path)?;
    let depth =
        read_u16_png(&file("depth_2", "png"), w, h)?.into_iter().map(|v| f32::from(v) / DEPTH_PNG_SCALE).collect();
    let instance_map = read_u16_png(&file("instance_2", "png"), w, h)?;
    Ok(EvalFrame {
        id: id.to_string(),
        points,
        calibration,
        image_width: w,
        image_height: h,
        instances,
        truth: Some(DenseTruth { depth, instance_map, point_instance }),
    })
}

/// An in-memory synthetic frame, exactly as `load_synth_frame` would read it
/// back (depth quantised to the PNG's 1/256 m).
pub fn from_synth(f: &SynthFrame) -> EvalFrame {
    let instances = f
        .instances
        .iter()
        .map(|i| EvalInstance {
            id: u64::from(i.id),
            class_name: i.label.kind.clone(),
            score: i.score,
            mask: i.noisy.clone(),
            clean: Some(i.clean.clone()),
            label: i.label.clone(),
        })
        .collect();
    let depth =
        crate::synth::write::depth_png_values(&f.depth).into_iter().map(|v| f32::from(v) / DEPTH_PNG_SCALE).collect();
    EvalFrame {
        id: f.id.clone(),
        points: f.points.clone(),
        calibration: f.calibration.clone(),
        image_width: f.image_w,
        image_height: f.image_h,
        instances,
        truth: Some(DenseTruth {
            depth,
            instance_map: f.instance_map.clone(),
            point_instance: f.point_instance.clone(),
        }),
    }
}

/// A KITTI frame with masks derived from its labelled boxes (what
/// `--kitti --masks-from-boxes` gives `densify` and `send`). Instance id =
/// label line.
pub fn load_kitti_frame(root: &Path, id: &str) -> anyhow::Result<EvalFrame> {
    let kf = KittiFrame::load(root, id)?;
    let calibration = kf.calib.to_calibration().map_err(|e| anyhow::anyhow!("frame {id} calibration: {e}"))?;
    let derived =
        from_boxes::masks_from_boxes(&kf, from_boxes::DEFAULT_DILATE_PX).map_err(|e| anyhow::anyhow!("{e}"))?;
    let instances = derived
        .into_iter()
        .filter_map(|i| {
            let label = kf.labels.get(i.id as usize)?.clone();
            Some(EvalInstance { id: i.id, class_name: i.class_name, score: i.score, mask: i.mask, clean: None, label })
        })
        .collect();
    Ok(EvalFrame {
        id: kf.id,
        points: kf.points,
        calibration,
        image_width: kf.image_width,
        image_height: kf.image_height,
        instances,
        truth: None,
    })
}
