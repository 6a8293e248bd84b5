//! Stage "unproject": virtual pixels with depth back to lidar points, and the
//! merged cloud with MVP's real/virtual flag channel.

use crate::frame::Point;
use crate::geometry::Calibration;

/// Lidar-frame points from `(u, v, z)`: sub-pixel position and camera depth
/// in metres. Entries with a non-finite or non-positive depth (or a
/// non-finite result) are dropped; `intensity` fills the 4th channel.
pub fn unproject(calib: &Calibration, pixels_depth: &[(f32, f32, f32)], intensity: f32) -> Vec<Point> {
    pixels_depth
        .iter()
        .filter(|(u, v, z)| u.is_finite() && v.is_finite() && z.is_finite() && *z > 0.0)
        .filter_map(|&(u, v, z)| {
            let p = calib.pixel_to_lidar(u as f64, v as f64, z as f64);
            let p = [p[0] as f32, p[1] as f32, p[2] as f32];
            p.iter().all(|c| c.is_finite()).then_some([p[0], p[1], p[2], intensity])
        })
        .collect()
}

/// The original points (flag 0) followed by the virtual ones (flag 1):
/// `x, y, z, intensity, flag`, as MVP's virtual-point clouds.
pub fn merge(original: &[Point], virtual_points: &[Point]) -> Vec<[f32; 5]> {
    let flagged = |p: &Point, flag: f32| [p[0], p[1], p[2], p[3], flag];
    let mut out = Vec::with_capacity(original.len() + virtual_points.len());
    out.extend(original.iter().map(|p| flagged(p, 0.0)));
    out.extend(virtual_points.iter().map(|p| flagged(p, 1.0)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40).
    fn calib() -> Calibration {
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        Calibration::generic(&k, &t).unwrap()
    }

    #[test]
    fn unprojects_by_hand_and_drops_bad_depths() {
        // (55, 38) at 10 m: cam (0.5, -0.2, 10) -> lidar (10, -0.5, 0.2).
        let pts =
            unproject(&calib(), &[(55.0, 38.0, 10.0), (1.0, 1.0, 0.0), (1.0, 1.0, -3.0), (1.0, 1.0, f32::NAN)], 0.7);
        assert_eq!(pts.len(), 1);
        let want = [10.0, -0.5, 0.2, 0.7];
        for (a, b) in pts[0].iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{:?}", pts[0]);
        }
        assert!(unproject(&calib(), &[(f32::INFINITY, 1.0, 5.0)], 0.0).is_empty());
    }

    #[test]
    fn merge_flags_real_then_virtual() {
        let m = merge(&[[1.0, 2.0, 3.0, 0.5]], &[[4.0, 5.0, 6.0, 1.0], [7.0, 8.0, 9.0, 1.0]]);
        assert_eq!(m, vec![[1.0, 2.0, 3.0, 0.5, 0.0], [4.0, 5.0, 6.0, 1.0, 1.0], [7.0, 8.0, 9.0, 1.0, 1.0]]);
    }
}
