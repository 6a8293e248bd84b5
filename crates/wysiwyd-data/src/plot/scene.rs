//! `wysiwyd densify --plot`: one densified frame as two panels, so a person
//! can look before trusting a number. Top: the camera image 1:1 (or a blank
//! canvas of its size) with the real lidar points (dim, 2 px) and the
//! virtual points (full colour, 3 px, dark ring) projected onto it, coloured
//! by camera depth, and the masks' outlines. Below: the bird's-eye view
//! (x forward 0-70 m, y left +-40 m) with the same points and the labelled 3D
//! boxes with a heading tick, and the depth colour bar in metres.
//!
//! [`Layout`] says where everything lands, so a test can find a point's pixel.

use super::canvas::Canvas;
use super::colormap::DEPTH_RANGE_M;
use super::{bev, camera, register_font, save_png, FONT};
use plotters::prelude::*;
use std::path::Path;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::Label;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;

/// What one frame picture shows.
pub struct Scene<'a> {
    /// The line above the camera panel (frame id, method, counts).
    pub title: String,
    pub calib: &'a Calibration,
    pub image_width: u32,
    pub image_height: u32,
    /// The camera image (PNG of exactly that size); `None` = a blank canvas.
    pub image: Option<&'a Path>,
    /// Lidar frame.
    pub real: &'a [Point],
    /// Lidar frame.
    pub virtual_points: &'a [Point],
    /// The masks the pipeline was given, with the instance id written next to each.
    pub masks: Vec<(u64, &'a Mask)>,
    /// Boxes to draw in the bird's-eye view (`DontCare` is skipped).
    pub labels: &'a [Label],
    /// One instance to point at (`densify --focus`): its mask outlined in
    /// [`FOCUS`], its virtual points ringed in [`FOCUS`] in the bird's-eye view.
    pub focus: Option<Focus<'a>>,
}

/// The instance a picture points at.
pub struct Focus<'a> {
    pub id: u64,
    /// Its virtual points (lidar frame).
    pub virtual_points: &'a [Point],
}

/// The focused instance's colour.
pub const FOCUS: [u8; 3] = [255, 0, 255];

/// The page's background and the text colour on it.
pub const PAGE: [u8; 3] = [22, 22, 26];
pub const INK: [u8; 3] = [235, 235, 235];

const TITLE_H: u32 = 28;
/// Between the panels: room for the bird's-eye caption.
const GAP_H: u32 = 30;
/// Left of the bird's-eye area: room for the x tick labels.
const BEV_LEFT: u32 = 56;
/// Below it: the y tick labels and the axis name.
const BEV_BOTTOM: u32 = 40;
/// The bird's-eye range: x forward, |y| (left positive).
pub const BEV_X_M: (f64, f64) = (0.0, 70.0);
pub const BEV_HALF_Y_M: f64 = 40.0;
pub const BEV_PX_PER_M: f64 = 8.0;
/// The colour bar: its gap from the bird's-eye area and its width.
const BAR_GAP: u32 = 34;
const BAR_W: u32 = 18;
/// Right of the colour bar: its labels, then the legend.
const LEGEND_W: u32 = 360;
/// The legend's markers and their text, right of the colour bar's left edge.
pub const LEGEND_MARK_X: i32 = 90;
const LEGEND_TEXT_X: i32 = 106;

/// Where each part of the picture lands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    pub size: (u32, u32),
    /// Top-left of the camera panel; image pixel (u, v) is drawn at origin + (u, v).
    pub camera_origin: (u32, u32),
    pub camera_size: (u32, u32),
    /// Top-left of the bird's-eye area (x = 70 m, y = +40 m).
    pub bev_origin: (u32, u32),
    pub bev_size: (u32, u32),
    /// Top-left of the colour bar (the far end is at the top).
    pub bar_origin: (u32, u32),
}

impl Layout {
    pub fn new(image_width: u32, image_height: u32) -> Layout {
        let bev_size = ((2.0 * BEV_HALF_Y_M * BEV_PX_PER_M) as u32, ((BEV_X_M.1 - BEV_X_M.0) * BEV_PX_PER_M) as u32);
        let bev_origin = (BEV_LEFT, TITLE_H + image_height + GAP_H);
        let bar_origin = (bev_origin.0 + bev_size.0 + BAR_GAP, bev_origin.1);
        let width = image_width.max(bar_origin.0 + BAR_W + LEGEND_W);
        Layout {
            size: (width, bev_origin.1 + bev_size.1 + BEV_BOTTOM),
            camera_origin: (0, TITLE_H),
            camera_size: (image_width, image_height),
            bev_origin,
            bev_size,
            bar_origin,
        }
    }

    /// The canvas pixel of image position `(u, v)`; `None` off the image.
    pub fn camera_pixel(&self, u: f64, v: f64) -> Option<(i64, i64)> {
        let (w, h) = self.camera_size;
        let inside = u >= 0.0 && v >= 0.0 && u < f64::from(w) && v < f64::from(h);
        inside.then(|| (i64::from(self.camera_origin.0) + u as i64, i64::from(self.camera_origin.1) + v as i64))
    }

    /// The canvas pixel of lidar-frame ground position `(x, y)`; `None` outside the range.
    pub fn bev_pixel(&self, x: f64, y: f64) -> Option<(i64, i64)> {
        let (col, row) = self.bev_offset(x, y);
        let (w, h) = self.bev_size;
        let inside = col >= 0.0 && row >= 0.0 && col < f64::from(w) && row < f64::from(h);
        inside.then(|| (i64::from(self.bev_origin.0) + col as i64, i64::from(self.bev_origin.1) + row as i64))
    }

    /// Like [`Self::bev_pixel`] but unclipped, for lines that may leave the area.
    pub fn bev_point(&self, x: f64, y: f64) -> (i32, i32) {
        let (col, row) = self.bev_offset(x, y);
        ((f64::from(self.bev_origin.0) + col).round() as i32, (f64::from(self.bev_origin.1) + row).round() as i32)
    }

    fn bev_offset(&self, x: f64, y: f64) -> (f64, f64) {
        ((BEV_HALF_Y_M - y) * BEV_PX_PER_M, (BEV_X_M.1 - x) * BEV_PX_PER_M)
    }
}

/// Draws `scene` into `path` (PNG).
pub fn plot_scene(path: &Path, scene: &Scene<'_>) -> anyhow::Result<()> {
    register_font()?;
    let layout = Layout::new(scene.image_width, scene.image_height);
    let mut canvas = Canvas::new(layout.size.0, layout.size.1, PAGE);
    camera::draw_pixels(&mut canvas, &layout, scene)?;
    bev::draw_pixels(&mut canvas, &layout, scene);
    draw_bar_pixels(&mut canvas, &layout);
    let legend = bev::legend_pixels(&mut canvas, &layout, scene.focus.is_some());
    let (w, h) = layout.size;
    {
        let root = BitMapBackend::with_buffer(&mut canvas.rgb, (w, h)).into_drawing_area();
        annotate(&root, &layout, scene, &legend).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))?;
    }
    save_png(path, w, h, canvas.rgb)
}

pub type Area<'b> = DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>;
pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Text in the page's ink at `pos` (the top-left of the text).
pub fn text(root: &Area<'_>, s: &str, pos: (i32, i32), size: u32) -> DrawResult {
    let style = (FONT, size).into_font().color(&rgb(INK));
    root.draw(&Text::new(s.to_string(), pos, style))?;
    Ok(())
}

pub fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

fn annotate(root: &Area<'_>, layout: &Layout, scene: &Scene<'_>, legend: &[(i32, &str)]) -> DrawResult {
    text(root, &scene.title, (8, 6), 16)?;
    camera::annotate(root, layout, scene)?;
    bev::annotate(root, layout, scene)?;
    // Colour bar labels every 10 m, far at the top.
    let (bx, by) = (layout.bar_origin.0 as i32, layout.bar_origin.1 as i32);
    let (lo, hi) = DEPTH_RANGE_M;
    let bar_h = layout.bev_size.1 as i32;
    let mut d = lo;
    while d <= hi + 1e-9 {
        let y = by + ((hi - d) / (hi - lo) * f64::from(bar_h)).round() as i32;
        root.draw(&PathElement::new(vec![(bx + BAR_W as i32, y), (bx + BAR_W as i32 + 5, y)], rgb(INK)))?;
        text(root, &format!("{d:.0}"), (bx + BAR_W as i32 + 8, y - 7), 13)?;
        d += 10.0;
    }
    text(root, "depth (m)", (bx - 8, by - 22), 14)?;
    for (y, line) in legend {
        text(root, line, (bx + LEGEND_TEXT_X, *y - 8), 14)?;
    }
    root.present()?;
    Ok(())
}

/// The colour bar's gradient (labels come with the text).
fn draw_bar_pixels(canvas: &mut Canvas, layout: &Layout) {
    let (x0, y0) = (i64::from(layout.bar_origin.0), i64::from(layout.bar_origin.1));
    let h = i64::from(layout.bev_size.1);
    let (lo, hi) = DEPTH_RANGE_M;
    for r in 0..h {
        let d = hi - (r as f64 + 0.5) / h as f64 * (hi - lo);
        canvas.rect((x0, y0 + r), (x0 + i64::from(BAR_W), y0 + r + 1), super::colormap::depth_color(d));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_places_the_panels() {
        let l = Layout::new(1242, 375);
        assert_eq!(l.camera_origin, (0, TITLE_H));
        assert_eq!(l.bev_size, (640, 560));
        assert_eq!(l.size.0, 1242);
        assert_eq!(l.camera_pixel(0.0, 0.0), Some((0, 28)));
        assert_eq!(l.camera_pixel(1241.9, 374.5), Some((1241, 402)));
        assert_eq!(l.camera_pixel(1242.0, 10.0), None);
        // The sensor sits at the bottom centre of the bird's-eye area; +y (left) is to the left.
        let (ox, oy) = (i64::from(l.bev_origin.0), i64::from(l.bev_origin.1));
        // x = 0 is the area's lower edge, just outside it.
        assert_eq!(l.bev_pixel(0.0, 0.0), None);
        assert_eq!(l.bev_pixel(0.01, 0.0), Some((ox + 320, oy + 559)));
        assert_eq!(l.bev_pixel(69.99, 39.99), Some((ox, oy)));
        assert_eq!(l.bev_pixel(10.0, 50.0), None);
        assert_eq!(l.bev_pixel(-1.0, 0.0), None);
        let (a, b) = (l.bev_pixel(20.0, 5.0).unwrap(), l.bev_pixel(20.0, -5.0).unwrap());
        assert!(a.0 < b.0 && a.1 == b.1);
        // A small image still leaves room for the legend.
        assert!(Layout::new(300, 200).size.0 >= l.bar_origin.0 + BAR_W + LEGEND_W);
    }
}
