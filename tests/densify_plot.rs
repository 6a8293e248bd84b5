//! `wysiwyd densify --plot` as a user runs it: the real binary draws a
//! synthetic frame (with its rendered image, and on a blank canvas) and a
//! real KITTI frame; the PNG must decode at the layout's size and show each
//! virtual point in its depth colour where it projects, in the camera panel
//! and in the bird's-eye view, with the labelled boxes drawn.

use std::path::Path;
use std::process::Command;
use wysiwyd_core::geometry::kitti::KittiCalib;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_data::plot::bev::{BOX, GRID, GROUND, REAL};
use wysiwyd_data::plot::camera::{project, BLANK};
use wysiwyd_data::plot::colormap::depth_color;
use wysiwyd_data::plot::scene::FOCUS;
use wysiwyd_data::plot::Layout;
mod common;
use common::{kitti_dir, unpack};

fn wysiwyd(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd")).args(args).env("RUST_LOG", "warn").output();
    let out = out.unwrap_or_else(|e| panic!("cannot run wysiwyd: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "wysiwyd {args:?} failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

/// Whether `px` is the depth colour of some depth within 1 m of `z` (a
/// neighbouring virtual point drawn later may have a slightly other depth).
fn near_depth_color(px: [u8; 3], z: f64) -> bool {
    (-20..=20).any(|k| depth_color(z + f64::from(k) * 0.05) == px)
}

struct Expect<'a> {
    /// `--focus <id>`: that instance's outline must show in the focus colour.
    focus: Option<&'a str>,
    calib: &'a Calibration,
    image_size: (u32, u32),
    /// The camera image the panel starts from; `None` = the blank canvas.
    image: Option<&'a Path>,
}

/// Runs `densify` with `source` args, then checks the picture against the written cloud.
fn check_plot(source: &[&str], e: &Expect<'_>, dir: &Path, name: &str) {
    let (bin, png) = (dir.join(format!("{name}.bin")), dir.join(format!("{name}.png")));
    let mut args = vec!["densify"];
    args.extend_from_slice(source);
    args.extend([
        "--flag-channel",
        "--out",
        bin.to_str().unwrap_or_default(),
        "--plot",
        png.to_str().unwrap_or_default(),
    ]);
    if let Some(id) = e.focus {
        args.extend(["--focus", id]);
    }
    let stdout = wysiwyd(&args);
    assert!(stdout.contains("wrote") && stdout.contains(".png"), "{stdout}");

    let img = image::open(&png).unwrap_or_else(|err| panic!("{}: {err}", png.display())).into_rgb8();
    let layout = Layout::new(e.image_size.0, e.image_size.1);
    assert_eq!(img.dimensions(), layout.size, "{name}");
    let photo = e.image.map(|p| image::open(p).unwrap_or_else(|err| panic!("{err}")).into_rgb8());
    let at = |(x, y): (i64, i64)| img.get_pixel(x as u32, y as u32).0;

    let cloud = unpack::<5>(&std::fs::read(&bin).unwrap_or_else(|err| panic!("{err}")));
    let virt: Vec<[f32; 5]> = cloud.into_iter().filter(|p| p[4] == 1.0).collect();
    assert!(virt.len() > 50, "{name}: only {} virtual points", virt.len());
    let (mut seen, mut coloured, mut not_background) = (0usize, 0usize, 0usize);
    let (mut bev_seen, mut bev_coloured) = (0usize, 0usize);
    for p in &virt {
        let q = [p[0], p[1], p[2], p[3]];
        let Some((u, v, z)) = project(e.calib, &q) else { continue };
        if let Some(pos) = layout.camera_pixel(u, v) {
            seen += 1;
            let px = at(pos);
            let background = photo.as_ref().map_or(BLANK, |ph| ph.get_pixel(u as u32, v as u32).0);
            not_background += usize::from(px != background);
            coloured += usize::from(near_depth_color(px, z));
        }
        if let Some(pos) = layout.bev_pixel(f64::from(p[0]), f64::from(p[1])) {
            bev_seen += 1;
            let px = at(pos);
            bev_coloured += usize::from(near_depth_color(px, z) && ![GROUND, GRID, REAL].contains(&px));
        }
    }
    println!(
        "{name}: {} virtual; camera {coloured}/{seen} in depth colour; bird's-eye {bev_coloured}/{bev_seen}",
        virt.len()
    );
    assert!(seen > 50 && bev_seen > 50, "{name}: {seen} / {bev_seen} virtual points on the panels");
    assert!(not_background * 10 >= seen * 9, "{name}: {not_background} of {seen} virtual pixels changed");
    assert!(coloured * 10 >= seen * 7, "{name}: {coloured} of {seen} virtual pixels in their depth colour");
    assert!(bev_coloured * 10 >= bev_seen * 5, "{name}: {bev_coloured} of {bev_seen} bird's-eye pixels coloured");
    // The labelled boxes are drawn in the bird's-eye area.
    let (bx, by) = layout.bev_origin;
    let (bw, bh) = layout.bev_size;
    let box_px =
        (by..by + bh).flat_map(|y| (bx..bx + bw).map(move |x| (x, y))).filter(|&(x, y)| img.get_pixel(x, y).0 == BOX);
    let n = box_px.count();
    assert!(n > 100, "{name}: {n} box pixels");
    let (cx, cy) = layout.camera_origin;
    let (cw, ch) = layout.camera_size;
    let focus =
        (cy..cy + ch).flat_map(|y| (cx..cx + cw).map(move |x| (x, y))).filter(|&(x, y)| img.get_pixel(x, y).0 == FOCUS);
    let n = focus.count();
    if e.focus.is_some() {
        assert!(n > 20, "{name}: the focused mask's outline has {n} pixels");
    } else {
        assert_eq!(n, 0, "{name}: focus colour without --focus");
    }
}

#[test]
fn densify_plots_a_synthetic_frame_with_and_without_its_image() {
    let tmp = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let data = tmp.path().join("ref");
    let d = data.to_str().unwrap_or_default();
    wysiwyd(&["synth", "--reference", "--out", d]);
    let calib = KittiCalib::read(data.join("calib/000000.txt")).and_then(|c| Ok(c.to_calibration()?));
    let calib = calib.unwrap_or_else(|e| panic!("{e}"));
    let image = data.join("image_2/000000.png");
    let size = image::image_dimensions(&image).unwrap_or_else(|e| panic!("{e}"));
    let masks = data.join("masks/000000.json");
    let source = ["--kitti", d, "--frame", "000000", "--masks", masks.to_str().unwrap_or_default()];
    check_plot(
        &source,
        &Expect { focus: Some("1"), calib: &calib, image_size: size, image: Some(&image) },
        tmp.path(),
        "image",
    );
    // The same frame from memory has no image file: a blank canvas of the frame's size.
    check_plot(
        &["--reference"],
        &Expect { focus: None, calib: &calib, image_size: size, image: None },
        tmp.path(),
        "blank",
    );
}

#[test]
fn densify_plots_a_real_kitti_frame() {
    let Some(kitti) = kitti_dir() else { return };
    let tmp = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let k = kitti.to_str().unwrap_or_default();
    let calib = KittiCalib::read(kitti.join("calib/000001.txt")).and_then(|c| Ok(c.to_calibration()?));
    let calib = calib.unwrap_or_else(|e| panic!("{e}"));
    let image = kitti.join("image_2/000001.png");
    if !image.is_file() {
        println!("SKIP: {} not found", image.display());
        return;
    }
    let size = image::image_dimensions(&image).unwrap_or_else(|e| panic!("{e}"));
    let source = ["--kitti", k, "--frame", "000001", "--masks-from-boxes"];
    check_plot(
        &source,
        &Expect { focus: None, calib: &calib, image_size: size, image: Some(&image) },
        tmp.path(),
        "kitti",
    );
}
