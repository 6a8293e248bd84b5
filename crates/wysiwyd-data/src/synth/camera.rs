//! The left colour camera (KITTI's P2) and the per-pixel ground truth: each
//! pixel's ray, cast through the pixel centre against the scene, gives the
//! owner of the first surface (the visible part) and its camera-frame depth.

use super::scene::{Owner, Scene, SENSOR_HEIGHT_M};
use parry3d::math::{Point, Real, Vector};
use parry3d::na::{Matrix3, Vector3};
use parry3d::query::Ray;
use wysiwyd_core::geometry::Calibration;
use wysiwyd_core::masks::PixelBox;

pub const IMAGE_WIDTH: u32 = 1242;
pub const IMAGE_HEIGHT: u32 = 375;
/// Rays stop here; nothing in a scene is farther than the lidar's reach plus margin.
pub const MAX_CAMERA_RANGE_M: Real = 200.0;

/// KITTI's raw matrices (drive 2011_09_26, as in the devkit's frame 000001).
pub use wysiwyd_core::geometry::{KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM};

/// The camera: calibration and image size, and rays in the world frame.
#[derive(Clone, Debug)]
pub struct Camera {
    pub calib: Calibration,
    pub width: u32,
    pub height: u32,
    /// Camera centre in the world frame.
    centre: Point<Real>,
    /// `cam_to_lidar` rotation times `M^-1`: pixel (u, v, 1) to a world direction.
    pixel_to_dir: Matrix3<f64>,
}

impl Camera {
    pub fn kitti() -> wysiwyd_core::error::Result<Camera> {
        let calib = Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM)?;
        Ok(Camera::new(calib, IMAGE_WIDTH, IMAGE_HEIGHT))
    }

    pub fn new(calib: Calibration, width: u32, height: u32) -> Camera {
        let p = calib.projection();
        let m = p.fixed_view::<3, 3>(0, 0).into_owned();
        let m_inv = m.try_inverse().unwrap_or_else(Matrix3::identity);
        // The optical centre: the point that P maps to (0, 0, 0), C = -M^-1 p4.
        let c_cam = -(m_inv * Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)]));
        let c = calib.camera_to_lidar([c_cam.x, c_cam.y, c_cam.z]);
        let l2c = calib.lidar_to_cam().fixed_view::<3, 3>(0, 0).into_owned();
        let c2l_rot = l2c.try_inverse().unwrap_or_else(Matrix3::identity);
        Camera {
            calib,
            width,
            height,
            centre: Point::new(c[0] as Real, c[1] as Real, c[2] as Real + SENSOR_HEIGHT_M),
            pixel_to_dir: c2l_rot * m_inv,
        }
    }

    /// The world-frame ray through image position `(u, v)`, unit direction.
    pub fn ray(&self, u: f64, v: f64) -> Ray {
        let d = self.pixel_to_dir * Vector3::new(u, v, 1.0);
        let d = d / d.norm().max(1e-12);
        Ray::new(self.centre, Vector::new(d.x as Real, d.y as Real, d.z as Real))
    }

    /// Camera-frame coordinates of a world point.
    pub fn world_to_camera(&self, p: &Point<Real>) -> [f64; 3] {
        self.calib.lidar_to_camera([p.x, p.y, p.z - SENSOR_HEIGHT_M])
    }

    /// Pixel of a world point; `None` behind the camera.
    pub fn project(&self, p: &Point<Real>) -> Option<(f64, f64)> {
        self.calib.camera_to_pixel(self.world_to_camera(p))
    }

    /// Pixel box (clipped to the image) covering the world points, `None`
    /// when none is in front. A point behind the camera makes the projection
    /// unbounded, so the box then spans the image.
    pub fn project_box(&self, corners: &[Point<Real>]) -> Option<PixelBox> {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let mut behind = 0;
        for c in corners {
            match self.project(c) {
                Some((u, v)) => {
                    x0 = x0.min(u);
                    y0 = y0.min(v);
                    x1 = x1.max(u);
                    y1 = y1.max(v);
                }
                None => behind += 1,
            }
        }
        if behind == corners.len() {
            return None;
        }
        if behind > 0 {
            (x0, y0, x1, y1) = (0.0, 0.0, self.width as f64, self.height as f64);
        }
        let cx0 = x0.floor().clamp(0.0, self.width as f64) as u32;
        let cy0 = y0.floor().clamp(0.0, self.height as f64) as u32;
        let cx1 = (x1.ceil() + 1.0).clamp(0.0, self.width as f64) as u32;
        let cy1 = (y1.ceil() + 1.0).clamp(0.0, self.height as f64) as u32;
        (cx1 > cx0 && cy1 > cy0).then_some(PixelBox { x_min: cx0, y_min: cy0, x_max: cx1, y_max: cy1 })
    }
}

/// What each pixel sees, for the pixels that were cast.
pub struct PixelHits {
    pub width: u32,
    pub height: u32,
    /// Per pixel: `None` not cast or no hit.
    pub owner: Vec<Option<Owner>>,
    /// Camera-frame depth of the first hit (0 where none).
    pub depth: Vec<f32>,
    /// Whether the pixel was cast.
    pub cast: Vec<bool>,
    /// Shading term |n . d| of the first hit, for the optional image.
    pub shade: Vec<f32>,
}

impl PixelHits {
    pub fn new(width: u32, height: u32) -> PixelHits {
        let n = width as usize * height as usize;
        PixelHits {
            width,
            height,
            owner: vec![None; n],
            depth: vec![0.0; n],
            cast: vec![false; n],
            shade: vec![0.0; n],
        }
    }

    /// Casts every pixel of `b` not cast yet.
    pub fn cast_box(&mut self, scene: &Scene, camera: &Camera, b: &PixelBox) {
        let mut todo = Vec::new();
        let mut rays = Vec::new();
        for y in b.y_min..b.y_max.min(self.height) {
            for x in b.x_min..b.x_max.min(self.width) {
                let i = y as usize * self.width as usize + x as usize;
                if !self.cast.get(i).copied().unwrap_or(true) {
                    todo.push(i);
                    rays.push(camera.ray(x as f64 + 0.5, y as f64 + 0.5));
                }
            }
        }
        let hits = scene.cast_many(&rays, MAX_CAMERA_RANGE_M);
        for ((i, ray), hit) in todo.into_iter().zip(&rays).zip(hits) {
            if let (Some(c), Some(o), Some(d), Some(s)) =
                (self.cast.get_mut(i), self.owner.get_mut(i), self.depth.get_mut(i), self.shade.get_mut(i))
            {
                *c = true;
                if let Some(h) = hit {
                    *o = Some(h.owner);
                    *d = camera.world_to_camera(&h.point)[2] as f32;
                    *s = h.normal.dot(&ray.dir).abs();
                }
            }
        }
    }

    pub fn at(&self, x: u32, y: u32) -> Option<(Owner, f32)> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = y as usize * self.width as usize + x as usize;
        Some((*self.owner.get(i)?.as_ref()?, *self.depth.get(i)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{Ground, Material, Part};
    use parry3d::math::Isometry;
    use parry3d::shape::SharedShape;

    #[test]
    fn ray_through_projection_hits_the_point() {
        let cam = Camera::kitti().unwrap();
        let target = Point::new(20.0, 3.0, 0.8);
        let (u, v) = cam.project(&target).unwrap();
        let ray = cam.ray(u, v);
        // The target lies on the ray.
        let t = (target - ray.origin).dot(&ray.dir);
        assert!((ray.point_at(t) - target).norm() < 1e-4);
        // The principal point looks nearly straight ahead.
        let ahead = cam.ray(609.5593, 172.854);
        assert!(ahead.dir.x > 0.999, "{:?}", ahead.dir);
    }

    #[test]
    fn wall_depth_is_its_camera_distance() {
        // A wall facing the camera at x = 15 m (camera z is nearly x - 0.27).
        let wall = Part {
            pose: Isometry::translation(15.5, 0.0, 2.0),
            shape: SharedShape::cuboid(0.5, 20.0, 5.0),
            owner: Owner::Background(0),
            material: Material::CONCRETE,
        };
        let scene = Scene::new(Ground::new(50.0, 1.0, Material::ASPHALT, |_, _| 0.0), vec![wall], vec![]);
        let cam = Camera::kitti().unwrap();
        let mut hits = PixelHits::new(cam.width, cam.height);
        hits.cast_box(&scene, &cam, &PixelBox { x_min: 600, y_min: 100, x_max: 620, y_max: 120 });
        let (owner, d) = hits.at(610, 110).unwrap();
        assert_eq!(owner, Owner::Background(0));
        let expected = cam.world_to_camera(&Point::new(15.0, 0.0, 1.65))[2];
        assert!((d as f64 - expected).abs() < 0.05, "{d} vs {expected}");
        assert!(hits.at(0, 0).is_none());
    }
}
