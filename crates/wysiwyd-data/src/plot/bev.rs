//! The bird's-eye panel of a frame picture (x forward up, y left to the
//! left): real points grey, virtual points in depth colour, the labelled 3D
//! boxes as rotated rectangles with a tick from the centre to the front, and
//! the legend of both panels.

use super::camera::{BLANK, OUTLINE, REAL_ALPHA, RING};
use super::canvas::Canvas;
use super::colormap::{blend, depth_color};
use super::scene::{rgb, text, Area, DrawResult, Layout, Scene, BEV_HALF_Y_M, BEV_X_M, FOCUS, LEGEND_MARK_X};
use plotters::prelude::*;
use wysiwyd_core::geometry::kitti::Label;
use wysiwyd_core::geometry::Calibration;

/// The area's background, its 10 m grid, the real points, the boxes.
pub const GROUND: [u8; 3] = [12, 12, 16];
pub const GRID: [u8; 3] = [48, 48, 56];
pub const REAL: [u8; 3] = [120, 120, 128];
pub const BOX: [u8; 3] = [255, 214, 0];
const GRID_M: f64 = 10.0;

/// A label's bottom face corners and its front-face midpoint, lidar frame (x, y).
pub fn footprint(calib: &Calibration, label: &Label) -> ([[f64; 2]; 4], [f64; 2]) {
    let c = label.corners_camera();
    let ground = |i: usize| {
        let l = calib.camera_to_lidar(c[i]);
        [l[0], l[1]]
    };
    let corners = [ground(0), ground(1), ground(2), ground(3)];
    // Corners 0 and 1 are the +l/2 face: the front along the heading.
    let front = [(corners[0][0] + corners[1][0]) / 2.0, (corners[0][1] + corners[1][1]) / 2.0];
    (corners, front)
}

/// Background, grid, points and boxes.
pub fn draw_pixels(canvas: &mut Canvas, layout: &Layout, scene: &Scene<'_>) {
    let (x0, y0) = (i64::from(layout.bev_origin.0), i64::from(layout.bev_origin.1));
    let (w, h) = (i64::from(layout.bev_size.0), i64::from(layout.bev_size.1));
    canvas.rect((x0, y0), (x0 + w, y0 + h), GROUND);
    let mut m = BEV_X_M.0 + GRID_M;
    while m < BEV_X_M.1 {
        let (_, row) = layout.bev_point(m, 0.0);
        canvas.rect((x0, i64::from(row)), (x0 + w, i64::from(row) + 1), GRID);
        m += GRID_M;
    }
    let mut y = -BEV_HALF_Y_M + GRID_M;
    while y < BEV_HALF_Y_M {
        let (col, _) = layout.bev_point(BEV_X_M.0, y);
        canvas.rect((i64::from(col), y0), (i64::from(col) + 1, y0 + h), GRID);
        y += GRID_M;
    }
    for p in scene.real {
        if let Some((x, y)) = layout.bev_pixel(f64::from(p[0]), f64::from(p[1])) {
            canvas.put(x, y, REAL);
        }
    }
    // Boxes under the virtual points: those lie on the boxes' visible faces.
    let inside = |x: i64, y: i64| layout.bev_pixel_inside(x, y);
    for label in scene.labels.iter().filter(|l| !l.is_dont_care()) {
        let (corners, front) = footprint(scene.calib, label);
        let px = |p: [f64; 2]| {
            let (x, y) = layout.bev_point(p[0], p[1]);
            (f64::from(x), f64::from(y))
        };
        for (k, c) in corners.iter().enumerate() {
            canvas.line(px(*c), px(corners[(k + 1) % 4]), 2, BOX, inside);
        }
        let centre = [(corners[0][0] + corners[2][0]) / 2.0, (corners[0][1] + corners[2][1]) / 2.0];
        canvas.line(px(centre), px(front), 2, BOX, inside);
    }
    // The focused instance's virtual points get a ring under their colour.
    for p in scene.focus.iter().flat_map(|f| f.virtual_points) {
        if let Some((x, y)) = layout.bev_pixel(f64::from(p[0]), f64::from(p[1])) {
            for (dx, dy) in (-2..=3).flat_map(|dy| (-2..=3).map(move |dx| (dx, dy))) {
                if layout.bev_pixel_inside(x + dx, y + dy) {
                    canvas.put(x + dx, y + dy, FOCUS);
                }
            }
        }
    }
    for p in scene.virtual_points {
        let z = scene.calib.lidar_to_camera([p[0], p[1], p[2]])[2];
        if let Some((x, y)) = layout.bev_pixel(f64::from(p[0]), f64::from(p[1])) {
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                if layout.bev_pixel_inside(x + dx, y + dy) {
                    canvas.put(x + dx, y + dy, depth_color(z));
                }
            }
        }
    }
}

/// The legend's markers, right of the colour bar; returns each entry's
/// centre row and text for [`super::scene`] to write.
pub fn legend_pixels(canvas: &mut Canvas, layout: &Layout, focus: bool) -> Vec<(i32, &'static str)> {
    let x = i64::from(layout.bar_origin.0) + i64::from(LEGEND_MARK_X);
    let mut y = i64::from(layout.bar_origin.1) + 30;
    let mut rows = Vec::new();
    let sample = depth_color(25.0);
    let mut row = |canvas: &mut Canvas, y: &mut i64, line: &'static str, draw: &dyn Fn(&mut Canvas, i64, i64)| {
        draw(canvas, x, *y);
        rows.push((*y as i32, line));
        *y += 26;
    };
    row(canvas, &mut y, "real lidar point (camera: dimmed, 2 px)", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), BLANK);
        let dim = blend(sample, BLANK, REAL_ALPHA);
        c.rect((x, y), (x + 2, y + 2), dim);
    });
    row(canvas, &mut y, "virtual point (camera: 3 px, dark ring)", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), BLANK);
        c.square(x, y, 2, RING);
        c.square(x, y, 1, sample);
    });
    row(canvas, &mut y, "mask outline (camera), instance id", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), BLANK);
        c.rect((x - 5, y - 4), (x + 5, y - 3), OUTLINE);
        c.rect((x - 5, y + 3), (x + 5, y + 4), OUTLINE);
    });
    row(canvas, &mut y, "real lidar point (bird's-eye)", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), GROUND);
        c.put(x, y, REAL);
    });
    row(canvas, &mut y, "virtual point (bird's-eye, 2 px)", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), GROUND);
        c.rect((x, y), (x + 2, y + 2), sample);
    });
    row(canvas, &mut y, "labelled 3D box, tick = heading", &|c, x, y| {
        c.rect((x - 6, y - 6), (x + 6, y + 6), GROUND);
        c.rect((x - 5, y - 3), (x + 5, y - 2), BOX);
        c.rect((x - 5, y + 2), (x + 5, y + 3), BOX);
    });
    if focus {
        row(canvas, &mut y, "the instance in focus (--focus)", &|c, x, y| {
            c.rect((x - 6, y - 6), (x + 6, y + 6), GROUND);
            c.rect((x - 3, y - 3), (x + 3, y + 3), FOCUS);
            c.rect((x - 1, y - 1), (x + 1, y + 1), sample);
        });
    }
    rows
}

impl Layout {
    fn bev_pixel_inside(&self, x: i64, y: i64) -> bool {
        let (x0, y0) = (i64::from(self.bev_origin.0), i64::from(self.bev_origin.1));
        x >= x0 && y >= y0 && x < x0 + i64::from(self.bev_size.0) && y < y0 + i64::from(self.bev_size.1)
    }
}

/// The area's border, tick labels, caption.
pub fn annotate(root: &Area<'_>, layout: &Layout, scene: &Scene<'_>) -> DrawResult {
    let (x0, y0) = (layout.bev_origin.0 as i32, layout.bev_origin.1 as i32);
    let (w, h) = (layout.bev_size.0 as i32, layout.bev_size.1 as i32);
    let area = root.clone().shrink((x0, y0), (w as u32, h as u32));
    area.draw(&Rectangle::new([(0, 0), (w - 1, h - 1)], ShapeStyle::from(rgb(GRID))))?;
    let mut m = BEV_X_M.0;
    while m <= BEV_X_M.1 {
        let (_, row) = layout.bev_point(m, 0.0);
        text(root, &format!("{m:.0}"), (x0 - 26, row - 7), 12)?;
        m += GRID_M;
    }
    let mut y = -BEV_HALF_Y_M;
    while y <= BEV_HALF_Y_M {
        let (col, _) = layout.bev_point(BEV_X_M.0, y);
        text(root, &format!("{y:.0}"), (col - 8, y0 + h + 4), 12)?;
        y += 2.0 * GRID_M;
    }
    text(root, "y left (m)", (x0 + w / 2 - 30, y0 + h + 20), 13)?;
    text(root, "x forward (m)", (4, y0 - 18), 13)?;
    let n = scene.labels.iter().filter(|l| !l.is_dont_care()).count();
    text(root, &format!("bird's-eye view, {n} labelled boxes"), (x0 + 110, y0 - 22), 15)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprint_follows_the_heading() {
        // Camera looking down lidar +x: cam = (-y, -z, x).
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let calib = Calibration::generic(&k, &t).unwrap();
        // A 4 m long, 2 m wide box 20 m ahead; rotation_y = -pi/2 points its front along camera +z (lidar +x).
        let l = Label::upright("Car", [0.0, 1.0, 20.0], [1.5, 2.0, 4.0], -std::f64::consts::FRAC_PI_2);
        let (corners, front) = footprint(&calib, &l);
        assert!((front[0] - 22.0).abs() < 1e-9 && front[1].abs() < 1e-9, "{front:?}");
        let xs: Vec<f64> = corners.iter().map(|c| c[0]).collect();
        let ys: Vec<f64> = corners.iter().map(|c| c[1]).collect();
        let span = |v: &[f64]| v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min);
        assert!((span(&xs) - 4.0).abs() < 1e-9 && (span(&ys) - 2.0).abs() < 1e-9);
    }
}
