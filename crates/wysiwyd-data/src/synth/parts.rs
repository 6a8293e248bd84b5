//! Building blocks for object models: convex hulls as triangle meshes,
//! capsules, cylinders, boxes, each in the object's local frame
//! (x forward, y left, z up, origin at the bottom centre).

use super::scene::Material;
use parry3d::math::{Isometry, Point, Real, Vector};
use parry3d::shape::SharedShape;
use parry3d::transformation::try_convex_hull;

/// A part in its object's local frame.
#[derive(Clone)]
pub struct LocalPart {
    pub pose: Isometry<Real>,
    pub shape: SharedShape,
    pub material: Material,
}

/// An object model: its parts and its label box (length along x, width
/// along y, height along z; the box's bottom centre is the local origin).
#[derive(Clone)]
pub struct Model {
    pub parts: Vec<LocalPart>,
    pub length: Real,
    pub width: Real,
    pub height: Real,
}

impl Model {
    pub fn new() -> Model {
        Model { parts: Vec::new(), length: 0.0, width: 0.0, height: 0.0 }
    }

    pub fn add(&mut self, pose: Isometry<Real>, shape: SharedShape, material: Material) {
        self.parts.push(LocalPart { pose, shape, material });
    }

    /// Convex hull of `points` (local frame), as an exact triangle mesh; a
    /// degenerate set is skipped rather than failing the whole frame.
    pub fn hull(&mut self, points: &[Point<Real>], material: Material) {
        if let Some(shape) = hull_shape(points) {
            self.add(Isometry::identity(), shape, material);
        }
    }

    /// A capsule between two local points.
    pub fn capsule(&mut self, a: Point<Real>, b: Point<Real>, radius: Real, material: Material) {
        self.add(Isometry::identity(), SharedShape::capsule(a, b, radius), material);
    }

    /// An axis-aligned box centred at `c` with half extents `h`.
    pub fn cuboid(&mut self, c: Point<Real>, h: Vector<Real>, material: Material) {
        self.add(Isometry::translation(c.x, c.y, c.z), SharedShape::cuboid(h.x, h.y, h.z), material);
    }

    pub fn ball(&mut self, c: Point<Real>, radius: Real, material: Material) {
        self.add(Isometry::translation(c.x, c.y, c.z), SharedShape::ball(radius), material);
    }

    /// A wheel: a 16-sided prism whose axis is local y. Prisms are hulls,
    /// ray-cast exactly by triangle tests; parry's round cylinder goes
    /// through GJK, several times slower, and wheels are in every car box.
    pub fn wheel(&mut self, c: Point<Real>, radius: Real, half_width: Real, material: Material) {
        let pts: Vec<Point<Real>> = prism_ring(radius)
            .flat_map(|(a, b)| {
                [Point::new(c.x + a, c.y - half_width, c.z + b), Point::new(c.x + a, c.y + half_width, c.z + b)]
            })
            .collect();
        self.hull(&pts, material);
    }

    /// A vertical post (16-sided prism, axis local z) standing on `base`.
    pub fn post(&mut self, base: Point<Real>, height: Real, radius: Real, material: Material) {
        let pts: Vec<Point<Real>> = prism_ring(radius)
            .flat_map(|(a, b)| {
                [Point::new(base.x + a, base.y + b, base.z), Point::new(base.x + a, base.y + b, base.z + height)]
            })
            .collect();
        self.hull(&pts, material);
    }

    /// Sets the label box to the tight box of the parts around the origin's
    /// vertical axis (used for people, whose limbs set their extent).
    pub fn fit_box(&mut self) {
        let mut lo = Vector::repeat(Real::MAX);
        let mut hi = Vector::repeat(Real::MIN);
        for p in &self.parts {
            let a = p.shape.compute_aabb(&p.pose);
            lo = lo.inf(&a.mins.coords);
            hi = hi.sup(&a.maxs.coords);
        }
        if lo.x > hi.x {
            return;
        }
        self.length = 2.0 * hi.x.max(-lo.x);
        self.width = 2.0 * hi.y.max(-lo.y);
        self.height = hi.z.max(0.0);
    }
}

impl Default for Model {
    fn default() -> Self {
        Self::new()
    }
}

/// Corners of a regular 16-gon of circumradius `r`.
fn prism_ring(r: Real) -> impl Iterator<Item = (Real, Real)> {
    (0..16).map(move |k| {
        let t = k as Real * std::f32::consts::TAU / 16.0;
        (r * t.cos(), r * t.sin())
    })
}

pub fn hull_shape(points: &[Point<Real>]) -> Option<SharedShape> {
    let (vertices, indices) = try_convex_hull(points).ok()?;
    if indices.len() < 4 {
        return None;
    }
    SharedShape::trimesh(vertices, indices).ok()
}

/// Points of a box-like slab with chamfered vertical edges: the cross-section
/// at height `z` spans `x0..x1` by `+-half_w`, corners cut by `chamfer`.
pub fn chamfered_ring(x0: Real, x1: Real, half_w: Real, z: Real, chamfer: Real) -> [Point<Real>; 8] {
    let c = chamfer.min((x1 - x0) / 2.0).min(half_w).max(0.0);
    [
        Point::new(x1, half_w - c, z),
        Point::new(x1 - c, half_w, z),
        Point::new(x0 + c, half_w, z),
        Point::new(x0, half_w - c, z),
        Point::new(x0, -half_w + c, z),
        Point::new(x0 + c, -half_w, z),
        Point::new(x1 - c, -half_w, z),
        Point::new(x1, -half_w + c, z),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::query::Ray;

    #[test]
    fn hull_is_exact_and_box_fits() {
        let ring_lo = chamfered_ring(-1.0, 1.0, 0.5, 0.0, 0.1);
        let ring_hi = chamfered_ring(-1.0, 1.0, 0.5, 1.0, 0.1);
        let pts: Vec<_> = ring_lo.iter().chain(ring_hi.iter()).copied().collect();
        let shape = hull_shape(&pts).unwrap();
        let ray = Ray::new(Point::new(10.0, 0.0, 0.5), -Vector::x());
        let t = shape.cast_ray(&Isometry::identity(), &ray, 100.0, true).unwrap();
        assert!((t - 9.0).abs() < 1e-5, "{t}");
        let mut m = Model::new();
        m.hull(&pts, Material::METAL);
        m.hull(&[Point::origin(); 4], Material::METAL); // degenerate: skipped
        m.fit_box();
        assert_eq!(m.parts.len(), 1);
        assert!((m.length - 2.0).abs() < 1e-5 && (m.width - 1.0).abs() < 1e-5 && (m.height - 1.0).abs() < 1e-5);
    }

    #[test]
    fn posts_stand_upright() {
        let mut m = Model::new();
        m.post(Point::new(0.0, 0.0, 0.0), 4.0, 0.1, Material::METAL);
        m.fit_box();
        assert!((m.height - 4.0).abs() < 1e-4 && (m.width - 0.2).abs() < 1e-4);
    }
}
