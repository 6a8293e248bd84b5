//! The camera panel of a frame picture: the image (or a blank canvas), the
//! real lidar points dimmed, the mask outlines, the virtual points on top.

use super::canvas::Canvas;
use super::colormap::{blend, depth_color};
use super::scene::{text, Area, DrawResult, Layout, Scene, FOCUS};
use anyhow::Context;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;

/// The camera panel's background when the frame has no image.
pub const BLANK: [u8; 3] = [58, 58, 64];
/// Opacity of a real point's colour over the image: dim, so the virtual points stand out.
pub const REAL_ALPHA: f64 = 0.5;
/// Mask outlines.
pub const OUTLINE: [u8; 3] = [255, 255, 255];
/// The frame around the focused mask, this many pixels outside its box.
const FOCUS_MARGIN: i64 = 8;
/// The ring around each virtual point.
pub const RING: [u8; 3] = [0, 0, 0];

/// `p`'s image position and camera depth, when it is in front of the camera.
pub fn project(calib: &Calibration, p: &Point) -> Option<(f64, f64, f64)> {
    let cam = calib.lidar_to_camera([p[0], p[1], p[2]]);
    calib.camera_to_pixel(cam).map(|(u, v)| (u, v, cam[2]))
}

/// The pixels a mask outline covers: mask pixels with a 4-neighbour outside the mask.
pub fn outline(mask: &Mask) -> Vec<(u32, u32)> {
    let inside = |x: i64, y: i64| mask.contains(x, y);
    mask.pixels()
        .filter(|&(x, y)| {
            let (x, y) = (i64::from(x), i64::from(y));
            !(inside(x - 1, y) && inside(x + 1, y) && inside(x, y - 1) && inside(x, y + 1))
        })
        .collect()
}

fn blit_image(canvas: &mut Canvas, layout: &Layout, path: &std::path::Path) -> anyhow::Result<()> {
    let img = image::open(path).with_context(|| format!("reading {}", path.display()))?.into_rgb8();
    if img.dimensions() != layout.camera_size {
        anyhow::bail!(
            "{} is {}x{}, the frame says {}x{}",
            path.display(),
            img.width(),
            img.height(),
            layout.camera_size.0,
            layout.camera_size.1
        );
    }
    let (ox, oy) = (i64::from(layout.camera_origin.0), i64::from(layout.camera_origin.1));
    for (x, y, px) in img.enumerate_pixels() {
        canvas.put(ox + i64::from(x), oy + i64::from(y), px.0);
    }
    Ok(())
}

/// Everything of the camera panel that is pixels (the ids come with the text).
pub fn draw_pixels(canvas: &mut Canvas, layout: &Layout, scene: &Scene<'_>) -> anyhow::Result<()> {
    let (w, h) = layout.camera_size;
    let (ox, oy) = (i64::from(layout.camera_origin.0), i64::from(layout.camera_origin.1));
    match scene.image {
        Some(path) => blit_image(canvas, layout, path)?,
        None => canvas.rect((ox, oy), (ox + i64::from(w), oy + i64::from(h)), BLANK),
    }
    let in_panel = |x: i64, y: i64| x >= ox && y >= oy && x < ox + i64::from(w) && y < oy + i64::from(h);
    for p in scene.real {
        let Some((u, v, z)) = project(scene.calib, p) else { continue };
        let Some((x, y)) = layout.camera_pixel(u, v) else { continue };
        for (px, py) in [(x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1)] {
            // A 2 px dot may reach past the image's edge: keep it on the panel.
            if let Some(bg) = canvas.get(px, py).filter(|_| in_panel(px, py)) {
                canvas.put(px, py, blend(depth_color(z), bg, REAL_ALPHA));
            }
        }
    }
    for (_, mask) in &scene.masks {
        for (x, y) in outline(mask) {
            if let Some((px, py)) = layout.camera_pixel(f64::from(x), f64::from(y)) {
                canvas.put(px, py, OUTLINE);
            }
        }
    }
    // Rings first, then the centres, so a dense lattice keeps every point's colour.
    let virt: Vec<((i64, i64), f64)> = scene
        .virtual_points
        .iter()
        .filter_map(|p| project(scene.calib, p))
        .filter_map(|(u, v, z)| Some((layout.camera_pixel(u, v)?, z)))
        .collect();
    for ((x, y), _) in &virt {
        for dy in -2..=2i64 {
            for dx in -2..=2i64 {
                if (dx.abs() == 2 || dy.abs() == 2) && in_panel(x + dx, y + dy) {
                    canvas.put(x + dx, y + dy, RING);
                }
            }
        }
    }
    for ((x, y), z) in &virt {
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                if in_panel(x + dx, y + dy) {
                    canvas.put(x + dx, y + dy, depth_color(*z));
                }
            }
        }
    }
    // The focused mask on top of everything, and a frame around it: far objects are small.
    let focused = scene.focus.as_ref().and_then(|f| scene.masks.iter().find(|(id, _)| *id == f.id));
    if let Some((_, mask)) = focused {
        for (x, y) in outline(mask) {
            if let Some((px, py)) = layout.camera_pixel(f64::from(x), f64::from(y)) {
                canvas.put(px, py, FOCUS);
            }
        }
        if let Some(b) = mask.bbox() {
            let m = FOCUS_MARGIN;
            let (x0, y0) = (ox + i64::from(b.x_min) - m, oy + i64::from(b.y_min) - m);
            let (x1, y1) = (ox + i64::from(b.x_max) + m, oy + i64::from(b.y_max) + m);
            for (a, c) in [((x0, y0), (x1, y0)), ((x0, y1), (x1, y1)), ((x0, y0), (x0, y1)), ((x1, y0), (x1, y1))] {
                let (a, c) = ((a.0 as f64, a.1 as f64), (c.0 as f64, c.1 as f64));
                canvas.line(a, c, 2, FOCUS, in_panel);
            }
        }
    }
    Ok(())
}

/// The instance ids above their masks.
pub fn annotate(root: &Area<'_>, layout: &Layout, scene: &Scene<'_>) -> DrawResult {
    for (id, mask) in &scene.masks {
        let Some(b) = mask.bbox() else { continue };
        let (x, y) = (layout.camera_origin.0 + b.x_min, layout.camera_origin.1 + b.y_min);
        text(root, &id.to_string(), (x as i32, (y as i32 - 14).max(layout.camera_origin.1 as i32)), 12)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outline_is_the_mask_boundary() {
        // A filled 4x3 rectangle: everything but its 2x1 interior.
        let m = Mask { x0: 5, y0: 7, width: 4, height: 3, bits: vec![true; 12] };
        let o = outline(&m);
        assert_eq!(o.len(), 10);
        assert!(!o.contains(&(6, 8)) && !o.contains(&(7, 8)));
        assert!(o.contains(&(5, 7)) && o.contains(&(8, 9)));
        // A one-pixel-wide mask is all outline.
        let line = Mask { x0: 0, y0: 0, width: 5, height: 1, bits: vec![true; 5] };
        assert_eq!(outline(&line).len(), 5);
    }
}
