//! The frames samples are cut from, with the truth the training targets
//! need: per-point instance ids, and per instance the noisy mask (what the
//! service is given), the clean mask and the exact depth of its pixels.
//! Two sources give the same frame: the generator in memory, or a folder
//! that `wysiwyd synth` wrote (whose depth PNG is quantised to 1/256 m).

use crate::derived_masks::derived_masks;
use crate::synth::seeds::mix64;
use crate::synth::{write::DEPTH_PNG_SCALE, SynthFrame};
use anyhow::Context;
use std::path::{Path, PathBuf};
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::{read_labels, read_velodyne, KittiCalib, Label};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;
use wysiwyd_core::sources::coco::read_coco;

/// One labelled object of a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthInstance {
    /// The value in `point_instance`.
    pub id: u32,
    /// COCO category id (Car 1, Pedestrian 2, Cyclist 3, Van 4, Truck 5).
    pub class_id: u32,
    /// The segmenter-like mask the service is given.
    pub noisy: Mask,
    /// The exact visible part.
    pub clean: Mask,
    /// Camera-frame depth per pixel of `clean`'s crop, row-major; 0 off the mask.
    pub depth: Vec<f32>,
    /// Its KITTI label (the 3D box a derived mask is made from).
    pub label: Label,
}

impl TruthInstance {
    /// Exact depth at image pixel `(x, y)` when it is in the clean mask.
    pub fn depth_at(&self, x: u32, y: u32) -> Option<f32> {
        if !self.clean.contains(i64::from(x), i64::from(y)) {
            return None;
        }
        let i = (y - self.clean.y0) as usize * self.clean.width as usize + (x - self.clean.x0) as usize;
        self.depth.get(i).copied().filter(|d| *d > 0.0)
    }
}

/// A frame as the service sees it, plus its truth.
#[derive(Clone, Debug)]
pub struct SampleFrame {
    pub index: u32,
    pub points: Vec<Point>,
    /// Per point: the instance id it hit, 0 for background.
    pub point_instance: Vec<u16>,
    /// From the KITTI calibration, as the service builds it from a request.
    pub calib: Calibration,
    pub image_w: u32,
    pub image_h: u32,
    pub instances: Vec<TruthInstance>,
}

impl SampleFrame {
    pub fn from_synth(f: SynthFrame) -> anyhow::Result<SampleFrame> {
        let calib = f.calib.to_calibration().map_err(|e| anyhow::anyhow!("frame {}: calibration: {e}", f.id))?;
        let instances = f
            .instances
            .into_iter()
            .map(|i| TruthInstance {
                id: i.id,
                class_id: i.class.category_id(),
                noisy: i.noisy,
                clean: i.clean,
                depth: i.depth,
                label: i.label,
            })
            .collect();
        Ok(SampleFrame {
            index: f.index,
            points: f.points,
            point_instance: f.point_instance,
            calib,
            image_w: f.image_w,
            image_h: f.image_h,
            instances,
        })
    }

    /// Adds, for about `share` of the instances (chosen by a hash of frame
    /// index and instance id, so the same ones in every run), a second copy
    /// cut on its derived mask ([`crate::derived_masks`]): the box-like
    /// masks of the real-frame figures, with far more background in the
    /// frustum than a segmenter's. The copy keeps the id, clean mask and
    /// depth, so its labels and targets are the same object's.
    pub fn add_derived_copies(&mut self, share: f64) -> anyhow::Result<()> {
        if share <= 0.0 {
            return Ok(());
        }
        let is_picked = |id: u32| {
            let h = mix64((u64::from(self.index) << 32) ^ u64::from(id) ^ DERIVED_SALT);
            ((h >> 11) as f64) / ((1u64 << 53) as f64) < share
        };
        // Masks only for the picked instances: the others get no copy.
        let picked: Vec<&TruthInstance> = self.instances.iter().filter(|i| is_picked(i.id)).collect();
        let boxes = picked.iter().map(|i| (i.id, &i.label));
        let derived = derived_masks(&self.points, &self.calib, self.image_w, self.image_h, boxes)?;
        let copies: Vec<TruthInstance> = picked
            .into_iter()
            .filter_map(|i| derived.get(&i.id).map(|m| TruthInstance { noisy: m.clone(), ..i.clone() }))
            .collect();
        self.instances.extend(copies);
        Ok(())
    }
}

/// Salt of the derived-copy choice, so it is not correlated with the
/// generator's own per-instance draws.
const DERIVED_SALT: u64 = 0x6465_7269_7665_6400;

/// A folder in the `wysiwyd synth` layout.
#[derive(Clone, Debug)]
pub struct SynthFolder {
    pub root: PathBuf,
    /// Frame ids (`NNNNNN`), sorted.
    pub ids: Vec<String>,
    /// `split` from `synth.json`, when the folder has one.
    pub split: Option<String>,
}

impl SynthFolder {
    /// The frames are the `masks/*.json` files.
    pub fn open(root: &Path) -> anyhow::Result<SynthFolder> {
        let masks = root.join("masks");
        let mut ids: Vec<String> = std::fs::read_dir(&masks)
            .with_context(|| format!("listing {}", masks.display()))?
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                name.strip_suffix(".json").map(str::to_string)
            })
            .collect();
        ids.sort();
        let manifest = root.join("synth.json");
        let split = if manifest.is_file() {
            let text = std::fs::read_to_string(&manifest).with_context(|| format!("reading {}", manifest.display()))?;
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("parsing {}", manifest.display()))?;
            v.get("split").and_then(|s| s.as_str()).map(str::to_string)
        } else {
            None
        };
        Ok(SynthFolder { root: root.to_path_buf(), ids, split })
    }

    /// Frame `id`: points, per-point ids, calibration, and per annotation the
    /// noisy `segmentation`, the `clean_segmentation` and the depth PNG at its pixels.
    pub fn load(&self, id: &str) -> anyhow::Result<SampleFrame> {
        let at = |dir: &str, ext: &str| self.root.join(dir).join(format!("{id}.{ext}"));
        let points = read_velodyne(at("velodyne", "bin")).with_context(|| format!("frame {id}: velodyne"))?;
        let raw =
            std::fs::read(at("velodyne_instance", "bin")).with_context(|| format!("frame {id}: velodyne_instance"))?;
        let point_instance: Vec<u16> = raw.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        anyhow::ensure!(
            point_instance.len() == points.len(),
            "frame {id}: velodyne_instance has {} ids for {} points",
            point_instance.len(),
            points.len()
        );
        let calib = KittiCalib::read(at("calib", "txt"))?
            .to_calibration()
            .map_err(|e| anyhow::anyhow!("frame {id}: calibration: {e}"))?;
        let labels = read_labels(at("label_2", "txt"))?;
        let coco = read_coco(at("masks", "json"))?;
        let image = coco.images.first().with_context(|| format!("frame {id}: masks JSON has no image"))?;
        let (w, h) = (image.width, image.height);
        let depth_path = at("depth_2", "png");
        let depth_png =
            image::open(&depth_path).with_context(|| format!("reading {}", depth_path.display()))?.into_luma16();
        anyhow::ensure!(depth_png.dimensions() == (w, h), "frame {id}: depth_2 is not {w}x{h}");
        let mut instances = Vec::with_capacity(coco.annotations.len());
        for (k, a) in coco.annotations.iter().enumerate() {
            let noisy =
                a.segmentation.decode(w, h).map_err(|e| anyhow::anyhow!("frame {id}: annotations[{k}]: {e}"))?;
            let clean = a
                .clean_segmentation
                .as_ref()
                .with_context(|| format!("frame {id}: annotations[{k}] has no clean_segmentation"))?
                .decode(w, h)
                .map_err(|e| anyhow::anyhow!("frame {id}: annotations[{k}].clean_segmentation: {e}"))?;
            let mut depth = vec![0.0f32; clean.bits.len()];
            for (x, y) in clean.pixels() {
                let i = (y - clean.y0) as usize * clean.width as usize + (x - clean.x0) as usize;
                if let (Some(d), Some(px)) = (depth.get_mut(i), depth_png.get_pixel_checked(x, y)) {
                    *d = f32::from(px.0[0]) / DEPTH_PNG_SCALE;
                }
            }
            let instance = u32::try_from(a.id).with_context(|| format!("frame {id}: annotation id {}", a.id))?;
            // Instance id = label line + 1, as `wysiwyd synth` writes them.
            let label = instance
                .checked_sub(1)
                .and_then(|line| labels.get(line as usize))
                .with_context(|| format!("frame {id}: instance {instance} has no label line"))?
                .clone();
            instances.push(TruthInstance {
                id: instance,
                class_id: u32::try_from(a.category_id).unwrap_or(0),
                noisy,
                clean,
                depth,
                label,
            });
        }
        let index = id.parse().unwrap_or(0);
        Ok(SampleFrame { index, points, point_instance, calib, image_w: w, image_h: h, instances })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::item::{frame_samples, TruthKeeper};
    use crate::synth::{generate_frame, write::write_frame, Split};

    #[test]
    fn derived_copies_are_the_same_objects_on_box_masks() {
        let base = SampleFrame::from_synth(generate_frame(1, 3, Split::Train)).unwrap();
        let n = base.instances.len();
        let mut none = base.clone();
        none.add_derived_copies(0.0).unwrap();
        assert_eq!(none.instances, base.instances);

        let mut all = base.clone();
        all.add_derived_copies(1.0).unwrap();
        let copies = &all.instances[n..];
        assert!(copies.len() >= n / 2, "{} copies of {n} instances", copies.len());
        for c in copies {
            let orig = base.instances.iter().find(|i| i.id == c.id).unwrap();
            // Same object, labels and targets; only the mask the service is given differs.
            assert_eq!(
                (&c.clean, &c.depth, &c.label, c.class_id),
                (&orig.clean, &orig.depth, &orig.label, orig.class_id)
            );
            assert_ne!(c.noisy, orig.noisy);
        }

        // About half at share 0.5, and the same half every time.
        let (mut a, mut b) = (base.clone(), base.clone());
        a.add_derived_copies(0.5).unwrap();
        b.add_derived_copies(0.5).unwrap();
        assert_eq!(a.instances, b.instances);
        assert!(a.instances.len() > n && a.instances.len() < all.instances.len());
        let samples = frame_samples(&a, &mut TruthKeeper, 0.0, wysiwyd_core::contract::Caps::DEFAULT).unwrap();
        assert_eq!(samples.len(), a.instances.len());
    }

    /// A frame written by `wysiwyd synth` and read back gives the same
    /// samples as the frame in memory, up to the depth PNG's 1/256 m steps.
    #[test]
    fn folder_and_memory_give_the_same_samples() {
        let synth = generate_frame(5, 0, Split::Train);
        let dir = tempfile::tempdir().unwrap();
        for d in ["velodyne", "velodyne_instance", "calib", "label_2", "masks", "depth_2", "instance_2"] {
            std::fs::create_dir_all(dir.path().join(d)).unwrap();
        }
        write_frame(dir.path(), &synth).unwrap();
        let mem = SampleFrame::from_synth(synth).unwrap();
        let folder = SynthFolder::open(dir.path()).unwrap();
        assert_eq!(folder.ids, vec!["000000".to_string()]);
        let disk = folder.load("000000").unwrap();
        assert_eq!(disk.points, mem.points);
        assert_eq!(disk.point_instance, mem.point_instance);
        assert_eq!(disk.instances.len(), mem.instances.len());
        let a = frame_samples(&mem, &mut TruthKeeper, 0.0, wysiwyd_core::contract::Caps::DEFAULT).unwrap();
        let b = frame_samples(&disk, &mut TruthKeeper, 0.0, wysiwyd_core::contract::Caps::DEFAULT).unwrap();
        assert!(a.iter().any(|s| s.mesh.is_some()), "the frame should have meshes");
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.instance, x.class_id, x.mask_pixels), (y.instance, y.class_id, y.mask_pixels));
            assert_eq!(x.ifst.as_ref().map(|i| (&i.item, &i.label)), y.ifst.as_ref().map(|i| (&i.item, &i.label)));
            match (&x.mesh, &y.mesh) {
                (Some(m), Some(n)) => {
                    assert_eq!(m.item, n.item);
                    assert_eq!(m.target_valid, n.target_valid);
                    for k in 0..3 {
                        for (p, q) in m.target[k].iter().zip(&n.target[k]) {
                            // normalised by MDC_DEPTH_SCALE_M = 2: 1/512 m rounding -> 1/1024
                            assert!((p - q).abs() <= 1.0 / 1024.0 + 1e-6, "{p} {q}");
                        }
                    }
                }
                (None, None) => {}
                _ => panic!("instance {}: mesh on one side only", x.instance),
            }
        }
    }
}
