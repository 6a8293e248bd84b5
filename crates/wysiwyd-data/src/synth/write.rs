//! Writing frames in the KITTI layout plus the ground-truth extras (see the
//! module docs of [`crate::synth`] for the layout).

use super::frame::{generate_frame_with, FrameOptions, SynthFrame};
use super::reference::reference_frame_with;
use super::scene::ObjectClass;
use super::seeds::{frame_seed, Split};
use anyhow::Context;
use serde::Serialize;
use std::path::Path;
use wysiwyd_core::geometry::kitti::{write_labels, write_velodyne};
use wysiwyd_core::sources::coco::{write_coco, CocoAnnotation, CocoCategory, CocoFile, CocoImage, Segmentation};

/// What `write_dataset` generates.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SynthConfig {
    pub frames: u32,
    pub seed: u64,
    pub split: Split,
    /// Also write `image_2/NNNNNN.png` (a shaded rendering).
    pub images: bool,
    /// Worker threads (0 = one per core). Frames are independent, so the
    /// bytes written do not depend on it.
    pub jobs: usize,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig { frames: 1, seed: 0, split: Split::Train, images: false, jobs: 0 }
    }
}

/// Depth PNG scale, as in the KITTI depth-completion benchmark: value = metres * 256, 0 = no truth.
pub const DEPTH_PNG_SCALE: f32 = 256.0;

const SUBDIRS: [&str; 8] =
    ["velodyne", "velodyne_instance", "calib", "label_2", "masks", "depth_2", "instance_2", "image_2"];

#[derive(Serialize)]
struct Manifest<'a> {
    generator: &'a str,
    split: &'a str,
    seed: u64,
    frames: u32,
    reference: bool,
    /// Frame seeds by index (the frame's RNG streams all derive from it).
    frame_seeds: Vec<String>,
}

/// Version of the generator recorded in `synth.json`; bump when output changes.
pub const GENERATOR: &str = "wysiwyd-synth/1";

fn make_dirs(out: &Path, images: bool) -> anyhow::Result<()> {
    for d in SUBDIRS.iter().filter(|d| images || **d != "image_2") {
        let p = out.join(d);
        std::fs::create_dir_all(&p).with_context(|| format!("creating {}", p.display()))?;
    }
    Ok(())
}

fn write_manifest(out: &Path, m: &Manifest<'_>) -> anyhow::Result<()> {
    let p = out.join("synth.json");
    let text = serde_json::to_string_pretty(m).context("encoding synth.json")?;
    std::fs::write(&p, text + "\n").with_context(|| format!("writing {}", p.display()))
}

/// Generates frames `0..cfg.frames` of `(cfg.split, cfg.seed)` into `out`.
pub fn write_dataset(out: &Path, cfg: &SynthConfig) -> anyhow::Result<()> {
    make_dirs(out, cfg.images)?;
    let jobs = match cfg.jobs {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .clamp(1, cfg.frames.max(1) as usize);
    // Parallel across frames; within a frame only when frames are fewer than threads.
    let opts = FrameOptions { image: cfg.images, threads: if jobs > 1 { 1 } else { cfg.jobs } };
    let next = std::sync::atomic::AtomicU32::new(0);
    let results: Vec<anyhow::Result<()>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..jobs)
            .map(|_| {
                s.spawn(|| -> anyhow::Result<()> {
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= cfg.frames {
                            return Ok(());
                        }
                        let frame = generate_frame_with(cfg.seed, i, cfg.split, &opts);
                        write_frame(out, &frame).with_context(|| format!("frame {i}"))?;
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a worker thread panicked"))))
            .collect()
    });
    for r in results {
        r?;
    }
    write_manifest(
        out,
        &Manifest {
            generator: GENERATOR,
            split: cfg.split.name(),
            seed: cfg.seed,
            frames: cfg.frames,
            reference: false,
            frame_seeds: (0..cfg.frames).map(|i| format!("{:#018x}", frame_seed(cfg.split, cfg.seed, i))).collect(),
        },
    )
}

/// Writes the reference frame as `000000` into `out`, with its image.
pub fn write_reference(out: &Path) -> anyhow::Result<()> {
    make_dirs(out, true)?;
    let frame = reference_frame_with(&FrameOptions { image: true, threads: 0 });
    write_frame(out, &frame)?;
    write_manifest(
        out,
        &Manifest {
            generator: GENERATOR,
            split: frame.split.name(),
            seed: frame.seed,
            frames: 1,
            reference: true,
            frame_seeds: vec![format!("{:#018x}", frame.seed)],
        },
    )
}

/// The COCO file of one frame: the noisy masks as `segmentation`, the clean
/// ones as `clean_segmentation`; `bbox` and `area` are the noisy mask's.
pub fn coco_for(frame: &SynthFrame) -> CocoFile {
    let (w, h) = (frame.image_w, frame.image_h);
    let image_id = u64::from(frame.index);
    let annotations = frame
        .instances
        .iter()
        .map(|inst| {
            let bbox = inst
                .noisy
                .bbox()
                .map(|b| [f64::from(b.x_min), f64::from(b.y_min), f64::from(b.width()), f64::from(b.height())]);
            CocoAnnotation {
                id: u64::from(inst.id),
                image_id,
                category_id: u64::from(inst.class.category_id()),
                segmentation: Segmentation::from_mask(&inst.noisy, w, h),
                score: Some(f64::from(inst.score)),
                bbox,
                area: Some(inst.noisy.pixel_count() as f64),
                iscrowd: Some(0),
                clean_segmentation: Some(Segmentation::from_mask(&inst.clean, w, h)),
            }
        })
        .collect();
    CocoFile {
        images: vec![CocoImage { id: image_id, file_name: format!("{}.png", frame.id), width: w, height: h }],
        annotations,
        categories: ObjectClass::ALL
            .iter()
            .map(|c| CocoCategory { id: u64::from(c.category_id()), name: c.name().to_string() })
            .collect(),
    }
}

pub fn save_png16(path: &Path, w: u32, h: u32, data: Vec<u16>) -> anyhow::Result<()> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, data)
        .ok_or_else(|| anyhow::anyhow!("{}: buffer does not match {w}x{h}", path.display()))?;
    img.save_with_format(path, image::ImageFormat::Png).with_context(|| format!("writing {}", path.display()))
}

/// Depth image as KITTI depth-completion PNG values.
pub fn depth_png_values(depth: &[f32]) -> Vec<u16> {
    depth.iter().map(|d| if *d > 0.0 { (d * DEPTH_PNG_SCALE).round().clamp(1.0, 65535.0) as u16 } else { 0 }).collect()
}

pub fn write_frame(out: &Path, frame: &SynthFrame) -> anyhow::Result<()> {
    let id = &frame.id;
    let p = out.join("velodyne").join(format!("{id}.bin"));
    write_velodyne(&p, &frame.points).with_context(|| format!("writing {}", p.display()))?;
    let p = out.join("velodyne_instance").join(format!("{id}.bin"));
    let bytes: Vec<u8> = frame.point_instance.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
    frame.calib.write(out.join("calib").join(format!("{id}.txt")))?;
    write_labels(out.join("label_2").join(format!("{id}.txt")), &frame.labels)?;
    write_coco(out.join("masks").join(format!("{id}.json")), &coco_for(frame))?;
    let (w, h) = (frame.image_w, frame.image_h);
    save_png16(&out.join("depth_2").join(format!("{id}.png")), w, h, depth_png_values(&frame.depth))?;
    save_png16(&out.join("instance_2").join(format!("{id}.png")), w, h, frame.instance_map.clone())?;
    if let Some(rgb) = &frame.image {
        let p = out.join("image_2").join(format!("{id}.png"));
        let img = image::RgbImage::from_raw(w, h, rgb.clone())
            .ok_or_else(|| anyhow::anyhow!("{}: buffer does not match {w}x{h}", p.display()))?;
        img.save_with_format(&p, image::ImageFormat::Png).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
