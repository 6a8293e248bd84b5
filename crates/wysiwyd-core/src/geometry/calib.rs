//! Camera calibration: lidar -> camera -> pixels, and back.
//!
//! Both KITTI (P2, R0_rect, Tr_velo_to_cam) and generic (K + 4x4) calibrations
//! reduce to one form: a rigid-ish `lidar_to_cam` 4x4 and a 3x4 projection
//! `P = [M | p4]`. Depth is the camera-frame z of a point. Unprojection is
//! the exact inverse of projection: with `s = z + p4.z`,
//! `X = M^-1 (s * (u, v, 1) - p4)`, so KITTI's P2 baseline offset is honoured.

use crate::error::{Error, Result};
use parry3d::na::{Matrix3, Matrix3x4, Matrix4, Vector3, Vector4};

/// Points closer than this to the camera plane are never projected.
pub const MIN_DEPTH_M: f64 = 0.1;

/// A real KITTI calibration (drive 2011_09_26, the devkit's frame 000001):
/// the synthetic camera uses it, and tests build their frames on it.
pub const KITTI_P2: [f64; 12] =
    [721.5377, 0.0, 609.5593, 44.85728, 0.0, 721.5377, 172.854, 0.2163791, 0.0, 0.0, 1.0, 0.002745884];
pub const KITTI_R0_RECT: [f64; 9] =
    [0.9999239, 0.00983776, -0.007445048, -0.009869795, 0.9999421, -0.004278459, 0.007402527, 0.004351614, 0.9999631];
pub const KITTI_TR_VELO_TO_CAM: [f64; 12] = [
    0.007533745,
    -0.9999714,
    -0.000616602,
    -0.004069766,
    0.01480249,
    0.0007280733,
    -0.9998902,
    -0.07631618,
    0.9998621,
    0.00752379,
    0.01480755,
    -0.2717806,
];

#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    projection: Matrix3x4<f64>,
    lidar_to_cam: Matrix4<f64>,
    m_inv: Matrix3<f64>,
    cam_to_lidar: Matrix4<f64>,
}

fn finite(values: &[f64], field: &str) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Error::invalid(format!("{field}[{i}]"), "value is not finite")),
        None => Ok(()),
    }
}

fn expect_len(values: &[f64], n: usize, field: &str) -> Result<()> {
    if values.len() != n {
        return Err(Error::invalid(field, format!("expected {n} values (row-major), got {}", values.len())));
    }
    finite(values, field)
}

impl Calibration {
    /// From a projection `P` (3x4) and a lidar-to-camera transform (4x4).
    pub fn new(projection: Matrix3x4<f64>, lidar_to_cam: Matrix4<f64>) -> Result<Self> {
        let m = projection.fixed_view::<3, 3>(0, 0).into_owned();
        let m_inv = m
            .try_inverse()
            .filter(|inv| inv.iter().all(|v| v.is_finite()))
            .ok_or_else(|| Error::invalid("calibration", "the projection's 3x3 part is not invertible"))?;
        let cam_to_lidar = lidar_to_cam
            .try_inverse()
            .filter(|inv| inv.iter().all(|v| v.is_finite()))
            .ok_or_else(|| Error::invalid("calibration", "the lidar-to-camera transform is not invertible"))?;
        if lidar_to_cam.row(3).iter().zip([0.0, 0.0, 0.0, 1.0]).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(Error::invalid("calibration", "the lidar-to-camera transform's last row must be 0 0 0 1"));
        }
        Ok(Calibration { projection, lidar_to_cam, m_inv, cam_to_lidar })
    }

    /// KITTI: `P2` 3x4, `R0_rect` 3x3, `Tr_velo_to_cam` 3x4, all row-major.
    pub fn kitti(p2: &[f64], r0_rect: &[f64], tr_velo_to_cam: &[f64]) -> Result<Self> {
        expect_len(p2, 12, "calibration.kitti.p2")?;
        expect_len(r0_rect, 9, "calibration.kitti.r0_rect")?;
        expect_len(tr_velo_to_cam, 12, "calibration.kitti.tr_velo_to_cam")?;
        let p = Matrix3x4::from_row_slice(p2);
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::from_row_slice(r0_rect));
        let mut tr = Matrix4::identity();
        tr.fixed_view_mut::<3, 4>(0, 0).copy_from(&Matrix3x4::from_row_slice(tr_velo_to_cam));
        Self::new(p, r0 * tr).map_err(|e| e.with_field_if_empty("calibration.kitti"))
    }

    /// Generic pinhole: `K` 3x3 and `lidar_to_camera` 4x4, row-major.
    pub fn generic(k: &[f64], lidar_to_camera: &[f64]) -> Result<Self> {
        expect_len(k, 9, "calibration.generic.k")?;
        expect_len(lidar_to_camera, 16, "calibration.generic.lidar_to_camera")?;
        let mut p = Matrix3x4::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::from_row_slice(k));
        Self::new(p, Matrix4::from_row_slice(lidar_to_camera)).map_err(|e| e.with_field_if_empty("calibration.generic"))
    }

    pub fn projection(&self) -> &Matrix3x4<f64> {
        &self.projection
    }
    pub fn lidar_to_cam(&self) -> &Matrix4<f64> {
        &self.lidar_to_cam
    }

    /// Lidar-frame point to camera frame.
    pub fn lidar_to_camera(&self, p: [f32; 3]) -> [f64; 3] {
        let v = self.lidar_to_cam * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
        [v.x, v.y, v.z]
    }

    /// Every lidar point (`x, y, z, intensity`) in the camera frame.
    pub fn points_to_camera(&self, points: &[super::Point]) -> Vec<[f64; 3]> {
        points.iter().map(|p| self.lidar_to_camera([p[0], p[1], p[2]])).collect()
    }

    /// Camera-frame point to lidar frame.
    pub fn camera_to_lidar(&self, c: [f64; 3]) -> [f64; 3] {
        let v = self.cam_to_lidar * Vector4::new(c[0], c[1], c[2], 1.0);
        [v.x, v.y, v.z]
    }

    /// Camera-frame point to pixel `(u, v)`; `None` behind or too near the camera.
    pub fn camera_to_pixel(&self, c: [f64; 3]) -> Option<(f64, f64)> {
        if c[2] < MIN_DEPTH_M {
            return None;
        }
        let h = self.projection * Vector4::new(c[0], c[1], c[2], 1.0);
        if h.z <= 0.0 {
            return None;
        }
        Some((h.x / h.z, h.y / h.z))
    }

    /// Pixel `(u, v)` at camera-frame depth `z` back to the camera frame.
    pub fn pixel_to_camera(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        let p4 = self.projection.column(3);
        let s = z + p4.z;
        let x = self.m_inv * (Vector3::new(u * s, v * s, s) - p4);
        [x.x, x.y, x.z]
    }

    /// Pixel at depth `z` to the lidar frame.
    pub fn pixel_to_lidar(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        self.camera_to_lidar(self.pixel_to_camera(u, v, z))
    }
}

impl Error {
    fn with_field_if_empty(mut self, field: &str) -> Self {
        if self.field.is_empty() || self.field == "calibration" {
            self.field = field.to_string();
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti() -> Calibration {
        match Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn projection_round_trips() {
        let c = kitti();
        for p in [[10.0f32, 1.0, -1.0], [35.0, -4.0, 0.5], [6.0, 2.0, -1.5]] {
            let cam = c.lidar_to_camera(p);
            let (u, v) = c.camera_to_pixel(cam).unwrap_or((f64::NAN, f64::NAN));
            let back = c.pixel_to_lidar(u, v, cam[2]);
            for k in 0..3 {
                assert!((back[k] - p[k] as f64).abs() < 1e-6, "{back:?} vs {p:?}");
            }
        }
    }

    #[test]
    fn forward_point_lands_near_principal_point() {
        let c = kitti();
        let cam = c.lidar_to_camera([20.0, 0.0, -0.08]);
        assert!(cam[2] > 19.0);
        let (u, v) = c.camera_to_pixel(cam).unwrap_or_default();
        assert!((u - 610.0).abs() < 15.0 && (v - 173.0).abs() < 15.0, "{u} {v}");
    }

    #[test]
    fn behind_camera_does_not_project() {
        let c = kitti();
        assert!(c.camera_to_pixel(c.lidar_to_camera([-5.0, 0.0, 0.0])).is_none());
    }

    #[test]
    fn rejects_bad_matrices() {
        let e = Calibration::generic(&[0.0; 9], &[1.0, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.]);
        assert!(e.is_err());
        let e = Calibration::generic(&[1.0; 8], &[0.0; 16]).unwrap_err();
        assert_eq!(e.field, "calibration.generic.k");
        let mut k = [700.0, 0.0, 600.0, 0.0, 700.0, 180.0, 0.0, 0.0, 1.0];
        k[4] = f64::NAN;
        let e = Calibration::generic(&k, &[0.0; 16]).unwrap_err();
        assert_eq!(e.field, "calibration.generic.k[4]");
    }
}
