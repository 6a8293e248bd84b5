//! A spinning 64-beam lidar after the Velodyne HDL-64E on the KITTI car:
//! two blocks of 32 lasers (upper +2.0 to -8.33 degrees at about 1/3 degree
//! spacing, lower -8.83 to -24.9 at about 1/2 degree), one full 360 degree
//! sweep per frame (as KITTI's .bin files hold), range noise, dropouts that
//! grow with grazing incidence, dark surfaces and range, no return past
//! 120 m, and an intensity from the surface's reflectivity, mildly dimmed at
//! grazing incidence.

use super::scene::{Owner, Scene, SENSOR_HEIGHT_M};
use parry3d::math::{Point as P3, Real, Vector};
use parry3d::query::Ray;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use wysiwyd_core::frame::Point;

/// Sensor parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarModel {
    /// Beam elevations in degrees, top beam first.
    pub elevations_deg: Vec<Real>,
    /// Horizontal angle between successive firings of one laser.
    pub azimuth_step_deg: Real,
    pub min_range_m: Real,
    pub max_range_m: Real,
    /// Gaussian range noise (1 sigma), metres.
    pub range_sigma_m: Real,
    /// Returns lost at random, whatever the surface.
    pub base_dropout: Real,
    /// Returns weaker than this (reflectivity x cos(incidence) x (30 m / range)^2) are lost.
    pub min_signal: Real,
    /// Relative Gaussian noise on intensity.
    pub intensity_sigma: Real,
}

impl LidarModel {
    /// The HDL-64E as mounted on KITTI's car, at 10 Hz (0.17 degrees per firing, 2118 firings per laser and sweep).
    pub fn hdl64e() -> LidarModel {
        let mut elevations_deg = Vec::with_capacity(64);
        for k in 0..32 {
            elevations_deg.push(2.0 - k as Real * (2.0 + 8.33) / 31.0);
        }
        for k in 0..32 {
            elevations_deg.push(-8.83 - k as Real * (24.9 - 8.83) / 31.0);
        }
        LidarModel {
            elevations_deg,
            azimuth_step_deg: 0.17,
            min_range_m: 0.9,
            max_range_m: 120.0,
            range_sigma_m: 0.02,
            base_dropout: 0.02,
            min_signal: 0.004,
            intensity_sigma: 0.15,
        }
    }

    /// The same geometry without noise, dropouts or a signal floor (for tests).
    pub fn ideal() -> LidarModel {
        LidarModel { range_sigma_m: 0.0, base_dropout: 0.0, min_signal: 0.0, intensity_sigma: 0.0, ..Self::hdl64e() }
    }

    pub fn columns(&self) -> usize {
        (360.0 / self.azimuth_step_deg.max(0.01)).round() as usize
    }

    /// Unit direction of beam `ring` at azimuth index `col` (the sweep starts behind the car).
    pub fn direction(&self, ring: usize, col: usize) -> Vector<Real> {
        let el = self.elevations_deg.get(ring).copied().unwrap_or(0.0).to_radians();
        let az = (180.0 - col as Real * self.azimuth_step_deg).to_radians();
        Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    }
}

/// One sweep: points in the lidar frame with, for each, what it hit.
#[derive(Clone, Debug, Default)]
pub struct Scan {
    pub points: Vec<Point>,
    pub owners: Vec<Owner>,
    /// Beam index (0 = top) per point.
    pub rings: Vec<u8>,
}

/// Sweeps the scene; the order is ring-major (all of beam 0, then beam 1...),
/// as in KITTI's files, where the ring index can be recovered from the azimuth wrap.
pub fn scan(scene: &Scene, model: &LidarModel, rng: &mut impl Rng) -> Scan {
    let origin = P3::new(0.0, 0.0, SENSOR_HEIGHT_M);
    let cols = model.columns();
    let mut out = Scan::default();
    let noise = Normal::new(0.0f32, model.range_sigma_m.max(0.0)).ok();
    let rings = model.elevations_deg.len();
    let rays: Vec<Ray> =
        (0..rings * cols).map(|k| Ray::new(origin, model.direction(k / cols.max(1), k % cols.max(1)))).collect();
    // Cast in parallel, then draw the noise in ray order: the same points for any thread count.
    let hits = scene.cast_many(&rays, model.max_range_m);
    for (k, (ray, hit)) in rays.iter().zip(hits).enumerate() {
        let ring = k / cols.max(1);
        let dir = ray.dir;
        let Some(hit) = hit else { continue };
        if hit.toi < model.min_range_m {
            continue;
        }
        let cos = hit.normal.dot(&dir).abs().min(1.0);
        let refl = hit.material.reflectivity;
        let signal = refl * cos * (30.0 / hit.toi.max(1.0)).powi(2);
        let grazing = if cos < 0.1 { 0.3 * (1.0 - cos / 0.1) } else { 0.0 };
        let p_drop = model.base_dropout + hit.material.dropout + grazing;
        // Draw every random number whether or not the point survives, so a
        // change in one surface does not shift the noise of all later points.
        let u: f64 = rng.random();
        let dr = noise.map_or(0.0, |n| n.sample(rng));
        let di: f32 = rng.random::<f32>() * 2.0 - 1.0;
        if signal < model.min_signal || u < f64::from(p_drop) {
            continue;
        }
        let r = (hit.toi + dr).max(model.min_range_m);
        let p = dir * r;
        // KITTI's intensities are mostly reflectivity; incidence dims them only mildly.
        let intensity = (refl * (0.7 + 0.3 * cos) * (1.0 + model.intensity_sigma * 1.7 * di)).clamp(0.0, 1.0);
        out.points.push([p.x, p.y, p.z, intensity]);
        out.owners.push(hit.owner);
        out.rings.push(ring as u8);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{Ground, Material};
    use rand::SeedableRng;

    #[test]
    fn beam_table_is_hdl64e() {
        let m = LidarModel::hdl64e();
        assert_eq!(m.elevations_deg.len(), 64);
        assert!((m.elevations_deg[0] - 2.0).abs() < 1e-5);
        assert!((m.elevations_deg[63] + 24.9).abs() < 1e-4);
        // Upper block denser than the lower one.
        let up = m.elevations_deg[0] - m.elevations_deg[1];
        let low = m.elevations_deg[62] - m.elevations_deg[63];
        assert!(up < low && (up - 0.333).abs() < 0.01 && (low - 0.518).abs() < 0.01);
        assert!(m.elevations_deg.windows(2).all(|w| w[0] > w[1]));
    }

    #[test]
    fn lowest_ring_on_flat_ground_has_the_expected_radius() {
        let scene = Scene::new(Ground::new(130.0, 1.0, Material::ASPHALT, |_, _| 0.0), vec![], vec![]);
        let model = LidarModel::ideal();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let s = scan(&scene, &model, &mut rng);
        let expected = SENSOR_HEIGHT_M / 24.9f32.to_radians().tan();
        let lowest: Vec<_> = s.points.iter().zip(&s.rings).filter(|(_, r)| **r == 63).map(|(p, _)| p).collect();
        assert_eq!(lowest.len(), model.columns());
        for p in lowest {
            let radius = (p[0] * p[0] + p[1] * p[1]).sqrt();
            assert!((radius - expected).abs() < 0.01, "{radius} vs {expected}");
            assert!((p[2] + SENSOR_HEIGHT_M).abs() < 1e-3);
        }
        // Beams at or above the horizon never reach flat ground within 120 m.
        assert!(s.rings.iter().all(|r| model.elevations_deg[*r as usize] < -0.8));
    }
}
