//! The closed hull of a completed object, its volume expansion `alpha`, and
//! the per-pixel ray cast that gives each mask pixel its depth.
//!
//! The paper reconstructs a triangle mesh surface from `p_A + p_B`; we take
//! their 3D convex hull (parry3d `ConvexPolyhedron::from_convex_hull`).
//! Vehicles are close to convex and the hull is watertight by construction,
//! so every ray has a well-defined first hit; concave parts (a pickup's bed,
//! the gap between a cyclist's arms and body) are filled in, which is what
//! the later `alpha` expansion does at the boundary anyway.

use super::object::BoxFrame;
use parry3d::math::{Point, Vector};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{ConvexPolyhedron, Shape};
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::Mask;

/// Masks with fewer pixels than this are expanded by [`ALPHA_SMALL`], others by [`ALPHA_LARGE`].
pub const SMALL_MASK_PIXELS: usize = 2000;
pub const ALPHA_SMALL: f64 = 1.2;
pub const ALPHA_LARGE: f64 = 1.05;
/// Rays end here (metres of camera depth); nothing labelled is farther.
pub const MAX_DEPTH_M: f64 = 300.0;
/// Hulls smaller than this (a cube of about 2 cm) count as degenerate.
pub const MIN_VOLUME_M3: f32 = 1e-5;

/// The expansion for a mask of `pixels` pixels: 1.2 below 2000 pixels, else
/// 1.05 (the paper's values), with the growth `alpha - 1` multiplied by
/// `scale` (0 = no expansion, 1 = the paper's).
pub fn alpha_for(pixels: usize, scale: f64) -> f64 {
    let base = if pixels < SMALL_MASK_PIXELS { ALPHA_SMALL } else { ALPHA_LARGE };
    1.0 + scale.max(0.0) * (base - 1.0)
}

/// A convex hull in a box's metric frame.
pub struct Hull {
    pub frame: BoxFrame,
    pub shape: ConvexPolyhedron,
}

/// The hull of `points` (box-local metric) scaled by `alpha` about the mean
/// of its vertices; `None` when they span no volume (fewer than 4 points
/// off one plane).
pub fn expanded_hull(frame: BoxFrame, points: &[[f64; 3]], alpha: f64) -> Option<Hull> {
    let pts: Vec<Point<f32>> = points.iter().map(|p| Point::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();
    let hull = ConvexPolyhedron::from_convex_hull(&pts)?;
    let verts = hull.points();
    let n = verts.len().max(1) as f32;
    let c = verts.iter().fold(Vector::zeros(), |acc, v| acc + v.coords) / n;
    let a = alpha as f32;
    let scaled: Vec<Point<f32>> = verts.iter().map(|v| Point::from(c + (v.coords - c) * a)).collect();
    let shape = ConvexPolyhedron::from_convex_hull(&scaled)?;
    // A flat input gives a flat "hull" (two facing triangles): no volume, no surface to hit.
    (shape.mass_properties(1.0).mass() > MIN_VOLUME_M3).then_some(Hull { frame, shape })
}

/// Camera depth of the first hit of pixel `(x, y)`'s ray (through its
/// centre) on the hull; `None` when the ray misses.
pub fn pixel_depth(hull: &Hull, calib: &Calibration, x: u32, y: u32) -> Option<f32> {
    let (u, v) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
    // Two points on the pixel's ray, at camera depths 0 and 1: the ray is
    // linear in depth, so the time of impact along `d` is a depth offset.
    let o = calib.pixel_to_camera(u, v, 0.0);
    let p1 = calib.pixel_to_camera(u, v, 1.0);
    let d = [p1[0] - o[0], p1[1] - o[1], p1[2] - o[2]];
    let ol = hull.frame.to_local(o);
    let dl = hull.frame.rotate_to_local(d);
    let ray = Ray::new(
        Point::new(ol[0] as f32, ol[1] as f32, ol[2] as f32),
        Vector::new(dl[0] as f32, dl[1] as f32, dl[2] as f32),
    );
    let max_toi = (MAX_DEPTH_M / d[2].abs().max(1e-9)) as f32;
    let toi = hull.shape.cast_local_ray(&ray, max_toi, true)?;
    let z = o[2] + f64::from(toi) * d[2];
    (z.is_finite() && z > 0.0).then_some(z as f32)
}

/// Every mask pixel's depth on the hull, `(x, y, depth)` for the pixels hit, mask order.
pub fn cast_mask(hull: &Hull, calib: &Calibration, mask: &Mask) -> Vec<(u32, u32, f32)> {
    mask.pixels().filter_map(|(x, y)| pixel_depth(hull, calib, x, y).map(|z| (x, y, z))).collect()
}

/// [`cast_mask`] on `primary`, and on `fallback` for the pixels whose ray
/// misses `primary`.
pub fn cast_mask_with_fallback(
    primary: &Hull,
    fallback: &Hull,
    calib: &Calibration,
    mask: &Mask,
) -> Vec<(u32, u32, f32)> {
    mask.pixels()
        .filter_map(|(x, y)| {
            pixel_depth(primary, calib, x, y).or_else(|| pixel_depth(fallback, calib, x, y)).map(|z| (x, y, z))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_by_mask_size() {
        assert_eq!(alpha_for(1999, 1.0), 1.2);
        assert_eq!(alpha_for(2000, 1.0), 1.05);
        assert_eq!(alpha_for(10, 0.0), 1.0);
        assert!((alpha_for(10, 0.5) - 1.1).abs() < 1e-12);
    }

    #[test]
    fn expansion_scales_about_the_centre() {
        let f = BoxFrame { centre: [0.0, 0.0, 10.0], sin_cos: (0.0, 1.0), lhw: [2.0, 2.0, 2.0] };
        let corners: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { -1.0 } else { 1.0 },
                    if i & 2 == 0 { -1.0 } else { 1.0 },
                    if i & 4 == 0 { -1.0 } else { 1.0 },
                ]
            })
            .collect();
        let h = expanded_hull(f, &corners, 1.5).unwrap();
        let max = h.shape.points().iter().map(|p| p.x.abs().max(p.y.abs()).max(p.z.abs())).fold(0.0f32, f32::max);
        assert!((max - 1.5).abs() < 1e-6, "{max}");
        // Four coplanar points span no volume.
        assert!(expanded_hull(f, &corners[..4].iter().map(|p| [p[0], p[1], 0.0]).collect::<Vec<_>>(), 1.0).is_none());
    }
}
