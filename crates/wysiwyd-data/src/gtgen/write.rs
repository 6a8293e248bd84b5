//! Writing gtgen's truth in the layout `wysiwyd synth` writes, so that
//! `wysiwyd eval --data <out>` scores any method against it.

use super::generate::{FrameTruth, Outcome};
use crate::synth::write::{depth_png_values, save_png16};
use anyhow::Context;
use std::path::Path;
use wysiwyd_core::geometry::kitti::{write_labels, write_velodyne};
use wysiwyd_core::sources::coco::{write_coco, CocoAnnotation, CocoCategory, CocoFile, CocoImage, Segmentation};

pub const SUBDIRS: [&str; 7] = ["velodyne", "velodyne_instance", "calib", "label_2", "masks", "depth_2", "instance_2"];

/// COCO category ids: the synthetic data's five, then the other KITTI classes.
pub const CATEGORIES: [(&str, u64); 8] = [
    ("Car", 1),
    ("Pedestrian", 2),
    ("Cyclist", 3),
    ("Van", 4),
    ("Truck", 5),
    ("Person_sitting", 6),
    ("Tram", 7),
    ("Misc", 8),
];

pub fn make_dirs(out: &Path) -> anyhow::Result<()> {
    for d in SUBDIRS {
        let p = out.join(d);
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
    }
    Ok(())
}

fn category_id(name: &str) -> Option<u64> {
    CATEGORIES.iter().find(|(n, _)| *n == name).map(|(_, id)| *id)
}

/// The frame's COCO file: one annotation per object with truth (id = label
/// line + 1); `segmentation` is the mask a client would send, `clean_segmentation`
/// the pixels that got a depth. Objects of a class outside [`CATEGORIES`] are left out.
pub fn coco_for(t: &FrameTruth) -> CocoFile {
    let (w, h) = (t.frame.image_width, t.frame.image_height);
    let image_id = t.index as u64;
    let annotations = t
        .objects
        .iter()
        .filter(|o| o.outcome == Outcome::Truth)
        .filter_map(|o| {
            let category_id = category_id(&o.instance.class_name)?;
            let given = &o.instance.given;
            let bbox = given
                .bbox()
                .map(|b| [f64::from(b.x_min), f64::from(b.y_min), f64::from(b.width()), f64::from(b.height())]);
            Some(CocoAnnotation {
                id: o.instance.label_index as u64 + 1,
                image_id,
                category_id,
                segmentation: Segmentation::from_mask(given, w, h),
                score: Some(f64::from(o.instance.score)),
                bbox,
                area: Some(given.pixel_count() as f64),
                iscrowd: Some(0),
                clean_segmentation: Some(Segmentation::from_mask(&FrameTruth::covered_mask(o), w, h)),
            })
        })
        .collect();
    CocoFile {
        images: vec![CocoImage { id: image_id, file_name: format!("{}.png", t.frame.id), width: w, height: h }],
        annotations,
        categories: CATEGORIES.iter().map(|(n, id)| CocoCategory { id: *id, name: n.to_string() }).collect(),
    }
}

/// Writes one frame under `out` (folders made by [`make_dirs`]).
pub fn write_frame(out: &Path, t: &FrameTruth) -> anyhow::Result<()> {
    let id = &t.frame.id;
    let p = out.join("velodyne").join(format!("{id}.bin"));
    write_velodyne(&p, &t.frame.points).with_context(|| format!("writing {}", p.display()))?;
    let p = out.join("velodyne_instance").join(format!("{id}.bin"));
    let bytes: Vec<u8> = t.point_instances().iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    t.frame.calib.write(out.join("calib").join(format!("{id}.txt")))?;
    write_labels(out.join("label_2").join(format!("{id}.txt")), &t.frame.labels)?;
    write_coco(out.join("masks").join(format!("{id}.json")), &coco_for(t))?;
    let (w, h) = (t.frame.image_width, t.frame.image_height);
    let (depth, owner) = t.images();
    save_png16(&out.join("depth_2").join(format!("{id}.png")), w, h, depth_png_values(&depth))?;
    save_png16(&out.join("instance_2").join(format!("{id}.png")), w, h, owner)
}
