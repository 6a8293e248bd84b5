//! One labelled object's lidar points in its own box frame: extraction
//! from the frame, the box-normalised coordinates donors are compared in,
//! and the mirror about the box's symmetry plane.
//!
//! Box frame (metric, origin at the box centre): `x` along the length
//! (the heading), `y` down (camera y), `z` across the width. KITTI's
//! `rotation_y` turns the box about camera y, so camera = centre +
//! `R_y(ry) * local`, the same rotation as [`Label::corners_camera`].
//! Normalised coordinates divide by `(l, h, w)`, so a point on the box
//! surface has one coordinate at +-0.5.

use wysiwyd_core::geometry::kitti::Label;

/// A rigid box frame taken from a KITTI label.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxFrame {
    /// Box centre in the camera frame (the label's `location` is the bottom centre).
    pub centre: [f64; 3],
    /// `(sin, cos)` of `rotation_y`.
    pub sin_cos: (f64, f64),
    /// Length, height, width: the extents along local x, y, z.
    pub lhw: [f64; 3],
}

impl BoxFrame {
    pub fn of(label: &Label) -> BoxFrame {
        let [h, w, l] = label.dims_hwl;
        let [x, y, z] = label.location;
        BoxFrame { centre: [x, y - h / 2.0, z], sin_cos: label.rotation_y.sin_cos(), lhw: [l, h, w] }
    }

    /// Camera-frame direction to box-local (rotation only).
    pub fn rotate_to_local(&self, d: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.sin_cos;
        [c * d[0] - s * d[2], d[1], s * d[0] + c * d[2]]
    }

    /// Camera-frame point to box-local metric coordinates.
    pub fn to_local(&self, p: [f64; 3]) -> [f64; 3] {
        self.rotate_to_local([p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]])
    }

    /// Box-local metric point back to the camera frame.
    pub fn to_camera(&self, q: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.sin_cos;
        [self.centre[0] + c * q[0] + s * q[2], self.centre[1] + q[1], self.centre[2] - s * q[0] + c * q[2]]
    }

    /// Box-local metric to normalised (each extent maps to 1).
    pub fn normalise(&self, q: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| q[k] / self.lhw[k].max(1e-6))
    }

    /// Normalised to box-local metric: how a donor's shape is fitted onto this box.
    pub fn denormalise(&self, n: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| n[k] * self.lhw[k])
    }
}

/// Lidar returns this close above a box's bottom face are taken for the ground
/// the object stands on, not for the object. A KITTI box sits on the road,
/// so its footprint holds road returns: on the synthetic frames (which know
/// every point's owner) 96 % of the in-box points that are not the object's
/// lie within 0.10 m of the bottom, against 1 % of the object's own; on the
/// shared real frames the in-box points pile up at 0-0.05 m (the road) with
/// a gap to the body above. Measured: `models/README.md`, *The real-frame
/// figures*.
pub const GROUND_CLEARANCE_M: f64 = 0.10;

/// Whether camera-frame point `c` is on `label`'s object: inside its box
/// (no margin) and more than [`GROUND_CLEARANCE_M`] above the bottom face.
pub fn on_object(label: &Label, c: [f64; 3]) -> bool {
    // Camera y points down and `location` is the bottom centre.
    label.contains_camera_point(c, 0.0) && label.location[1] - c[1] > GROUND_CLEARANCE_M
}

/// The points on `label`'s object ([`on_object`]), as normalised box coordinates.
pub fn points_in_box(camera_points: &[[f64; 3]], label: &Label) -> Vec<[f64; 3]> {
    let frame = BoxFrame::of(label);
    camera_points.iter().filter(|p| on_object(label, **p)).map(|p| frame.normalise(frame.to_local(*p))).collect()
}

/// The points and their mirror images about the box's vertical symmetry
/// plane (the plane through the centre along the heading: local z -> -z,
/// i.e. left and right sides swap), as the paper does to recover the
/// unseen side. Works on metric or normalised coordinates alike.
pub fn mirrored(points: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(points.len() * 2);
    out.extend_from_slice(points);
    out.extend(points.iter().map(|p| [p[0], p[1], -p[2]]));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn label(loc: [f64; 3], hwl: [f64; 3], ry: f64) -> Label {
        Label::upright("Car", loc, hwl, ry)
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn road_returns_in_the_footprint_are_not_the_object() {
        // A car on the road at y = 1.7 (camera y down): 5 cm above its bottom
        // face is road, 20 cm above is the car; outside the box is neither.
        let l = label([2.0, 1.7, 15.0], [1.5, 1.8, 4.0], 0.0);
        assert!(!on_object(&l, [2.0, 1.65, 15.0]));
        assert!(on_object(&l, [2.0, 1.5, 15.0]));
        assert!(!on_object(&l, [2.0, 1.5, 18.0]));
        assert_eq!(points_in_box(&[[2.0, 1.65, 15.0], [2.0, 1.5, 15.0]], &l).len(), 1);
    }

    #[test]
    fn corners_are_at_half_extents_and_round_trip() {
        let l = label([2.0, 1.7, 15.0], [1.5, 1.8, 4.0], 0.6);
        let f = BoxFrame::of(&l);
        for c in l.corners_camera() {
            let n = f.normalise(f.to_local(c));
            assert!(n.iter().all(|v| (v.abs() - 0.5).abs() < 1e-9), "{n:?}");
            assert!(close(f.to_camera(f.denormalise(n)), c));
        }
        // Corner 0 is the front (+l/2), +w/2 side, bottom (+y is down): local (2, 0.75, 0.9).
        assert!(close(f.to_local(l.corners_camera()[0]), [2.0, 0.75, 0.9]));
    }

    #[test]
    fn mirror_swaps_the_sides_of_a_rotated_box() {
        // ry = pi/2: local x (the heading) maps to camera -z, local z (lateral) to camera +x.
        let l = label([0.0, 1.0, 10.0], [1.0, 2.0, 4.0], std::f64::consts::FRAC_PI_2);
        let f = BoxFrame::of(&l);
        let right = [0.8, 0.1, 10.5]; // 0.8 m right of the centre (at y 0.5), 0.4 m above it, 0.5 m further
        let local = f.to_local(right);
        assert!(close(local, [-0.5, -0.4, 0.8]));
        let m = mirrored(&[local]);
        assert_eq!(m.len(), 2);
        // The mirror image is 0.8 m to the left, same height and same place along the heading.
        assert!(close(f.to_camera(m[1]), [-0.8, 0.1, 10.5]));
        let inside = points_in_box(&[right, [5.0, 0.0, 10.0]], &l);
        assert_eq!(inside.len(), 1);
        assert!(close(inside[0], [-0.5 / 4.0, -0.4 / 1.0, 0.8 / 2.0]));
    }
}
