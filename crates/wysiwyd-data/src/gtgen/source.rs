//! Which mask belongs to which labelled object: COCO files (one per frame
//! in a folder, or one file for every frame) or masks derived from the
//! boxes, each matched to a `label_2` line.

use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use wysiwyd_core::geometry::kitti::{KittiFrame, Label};
use wysiwyd_core::masks::Mask;
use wysiwyd_core::sources::coco::{instances_for_frame, read_coco, CocoFile};
use wysiwyd_core::sources::from_boxes;

/// Where the masks come from.
#[derive(Clone, Debug)]
pub enum MaskSource {
    /// COCO instances JSON: `<dir>/<id>.json` when a folder, else one file for all frames.
    /// With `clean`, each annotation's `clean_segmentation` (the synthetic data's exact
    /// visible part) is the mask the truth is cast for; `segmentation` is still passed on.
    Coco { path: PathBuf, clean: bool },
    /// Derived from the labelled 3D boxes, as `--masks-from-boxes` everywhere.
    Boxes,
}

/// One object to generate truth for.
#[derive(Clone, Debug)]
pub struct GtInstance {
    /// Its line in `label_2` (the output instance id is this + 1).
    pub label_index: usize,
    pub class_name: String,
    pub score: f32,
    /// The mask whose pixels get a depth.
    pub mask: Mask,
    /// The mask a client would send (COCO `segmentation`), written on as `segmentation`.
    pub given: Mask,
}

/// Smallest IoU between a mask's box and a label's 2D box for a match by position.
pub const MIN_MATCH_BOX_IOU: f64 = 0.3;

fn box_iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// The label line of an annotation: line `id - 1` when it has the same class
/// (the synthetic data's numbering, and what `gtgen` writes), else the
/// unclaimed same-class label whose 2D box overlaps the mask's box most
/// (IoU at least [`MIN_MATCH_BOX_IOU`]).
fn match_label(labels: &[Label], taken: &[bool], id: u64, class: &str, mask: &Mask) -> Option<usize> {
    let by_id = id.checked_sub(1).and_then(|i| usize::try_from(i).ok());
    if let Some(i) = by_id.filter(|&i| labels.get(i).is_some_and(|l| l.kind == class) && !taken[i]) {
        return Some(i);
    }
    let b = mask.bbox()?;
    let mb = [f64::from(b.x_min), f64::from(b.y_min), f64::from(b.x_max), f64::from(b.y_max)];
    labels
        .iter()
        .enumerate()
        .filter(|(i, l)| l.kind == class && !taken[*i])
        .map(|(i, l)| (box_iou(mb, l.bbox), i))
        .filter(|(iou, _)| *iou >= MIN_MATCH_BOX_IOU)
        .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)))
        .map(|(_, i)| i)
}

impl MaskSource {
    fn coco_path(path: &Path, id: &str) -> PathBuf {
        if path.is_dir() {
            path.join(format!("{id}.json"))
        } else {
            path.to_path_buf()
        }
    }

    /// The frame's instances, label order, and the number of masks that matched no label.
    pub fn instances(&self, frame: &KittiFrame) -> anyhow::Result<(Vec<GtInstance>, usize)> {
        let mut out = Vec::new();
        let mut unmatched = 0;
        match self {
            MaskSource::Boxes => {
                let derived = from_boxes::masks_from_boxes(frame, from_boxes::DEFAULT_DILATE_PX)
                    .map_err(|e| anyhow::anyhow!("frame {}: {e}", frame.id))?;
                for i in derived {
                    out.push(GtInstance {
                        label_index: i.id as usize,
                        class_name: i.class_name,
                        score: i.score,
                        mask: i.mask.clone(),
                        given: i.mask,
                    });
                }
            }
            MaskSource::Coco { path, clean } => {
                let file_path = Self::coco_path(path, &frame.id);
                let coco = read_coco(&file_path)?;
                let given = instances_for_frame(&coco, &frame.id, frame.image_width, frame.image_height)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", file_path.display()))?;
                let mut taken = vec![false; frame.labels.len()];
                for inst in given {
                    let mask = if *clean { clean_mask(&coco, frame, inst.id, &file_path)? } else { inst.mask.clone() };
                    match match_label(&frame.labels, &taken, inst.id, &inst.class_name, &inst.mask) {
                        Some(li) => {
                            if let Some(t) = taken.get_mut(li) {
                                *t = true;
                            }
                            out.push(GtInstance {
                                label_index: li,
                                class_name: inst.class_name,
                                score: inst.score,
                                mask,
                                given: inst.mask,
                            });
                        }
                        None => unmatched += 1,
                    }
                }
            }
        }
        out.sort_by_key(|i| i.label_index);
        Ok((out, unmatched))
    }
}

/// The decoded `clean_segmentation` of annotation `id` of frame `frame`'s image.
fn clean_mask(coco: &CocoFile, frame: &KittiFrame, id: u64, path: &Path) -> anyhow::Result<Mask> {
    let image = coco
        .images
        .iter()
        .find(|im| Path::new(&im.file_name).file_stem().is_some_and(|s| s == frame.id.as_str()))
        .with_context(|| format!("{}: no image for frame {}", path.display(), frame.id))?;
    let ann = coco
        .annotations
        .iter()
        .find(|a| a.image_id == image.id && a.id == id)
        .with_context(|| format!("{}: annotation {id} vanished", path.display()))?;
    let Some(seg) = &ann.clean_segmentation else {
        bail!("{}: annotation {id} has no clean_segmentation (drop --clean-masks for real masks)", path.display());
    };
    seg.decode(image.width, image.height)
        .map_err(|e| anyhow::anyhow!("{}: annotation {id} clean_segmentation: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn label(kind: &str, bbox: [f64; 4]) -> Label {
        Label { bbox, ..Label::upright(kind, [0.0, 1.6, 10.0], [1.5, 1.6, 4.0], 0.0) }
    }

    #[test]
    fn masks_match_by_id_then_by_box() {
        let labels = vec![
            label("Car", [0.0, 0.0, 10.0, 10.0]),
            label("Car", [100.0, 0.0, 120.0, 20.0]),
            label("Pedestrian", [0.0; 4]),
        ];
        let mask = Mask { x0: 101, y0: 1, width: 18, height: 18, bits: vec![true; 18 * 18] };
        let none = [false; 3];
        // id 1 -> line 0 (same class), whatever the mask.
        assert_eq!(match_label(&labels, &none, 1, "Car", &mask), Some(0));
        // id 3 is a pedestrian line: fall back to the box, which is line 1's.
        assert_eq!(match_label(&labels, &none, 3, "Car", &mask), Some(1));
        // Line 1 taken: nothing else overlaps.
        assert_eq!(match_label(&labels, &[false, true, false], 77, "Car", &mask), None);
        assert_eq!(match_label(&labels, &none, 77, "Cyclist", &mask), None);
    }
}
