//! The ray-castable world: a height-field ground plus convex parts in one BVH.
//!
//! World frame: x forward, y left, z up, z = 0 at the ground under the
//! sensor; the lidar sits at `(0, 0, SENSOR_HEIGHT_M)` with its axes parallel
//! to the world's, so a lidar-frame point is the world point minus that offset.
//! The ground enters the BVH as square height-field tiles: one field over the
//! whole scene would be entered by every ray and walked cell by cell to the
//! horizon, while a tile's box is only a few decimetres tall, so rays above
//! the ground skip it.

use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::{Isometry, Point, Real, Vector};
use parry3d::na::DMatrix;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{HeightField, SharedShape};

/// Lidar mount height above the ground, as on the KITTI car.
pub const SENSOR_HEIGHT_M: f32 = 1.73;

/// Surface kinds: lidar reflectivity and how often a return is lost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse reflectivity in `[0, 1]` (KITTI intensity scale).
    pub reflectivity: f32,
    /// Extra dropout probability of a return from this surface.
    pub dropout: f32,
}

impl Material {
    // Calibrated so that a street scene's intensity distribution is near
    // KITTI's (median about 0.3 on frame 000000, dark tyres and glass low,
    // plates and signs near 1).
    pub const ASPHALT: Material = Material { reflectivity: 0.33, dropout: 0.0 };
    pub const CONCRETE: Material = Material { reflectivity: 0.42, dropout: 0.0 };
    pub const BRICK: Material = Material { reflectivity: 0.36, dropout: 0.0 };
    pub const METAL: Material = Material { reflectivity: 0.5, dropout: 0.02 };
    pub const GLASS: Material = Material { reflectivity: 0.08, dropout: 0.25 };
    pub const RUBBER: Material = Material { reflectivity: 0.06, dropout: 0.05 };
    pub const FOLIAGE: Material = Material { reflectivity: 0.38, dropout: 0.20 };
    pub const BARK: Material = Material { reflectivity: 0.3, dropout: 0.0 };
    pub const SKIN: Material = Material { reflectivity: 0.36, dropout: 0.0 };
    /// Licence plates and signs: retro-reflective, the brightest returns in KITTI.
    pub const RETRO: Material = Material { reflectivity: 0.95, dropout: 0.0 };

    pub fn paint(reflectivity: f32) -> Material {
        Material { reflectivity, dropout: 0.01 }
    }
}

/// What a surface belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Owner {
    Ground,
    /// Clutter: buildings, poles, trees, unlabelled traffic (index into the layout's list).
    Background(u32),
    /// A labelled-class object (index into [`Scene::objects`]).
    Object(u32),
}

/// One convex piece placed in the world.
#[derive(Clone)]
pub struct Part {
    pub pose: Isometry<Real>,
    pub shape: SharedShape,
    pub owner: Owner,
    pub material: Material,
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter; the distance when the direction is a unit vector.
    pub toi: Real,
    pub point: Point<Real>,
    /// Unit outward normal at the hit.
    pub normal: Vector<Real>,
    pub owner: Owner,
    pub material: Material,
}

/// Ground height `h(x, y)` sampled on a square grid, cast as parry height fields.
pub struct Ground {
    field: HeightField,
    pose: Isometry<Real>,
    pub material: Material,
    half_extent: Real,
    cell: Real,
    heights: DMatrix<Real>,
}

/// Cells per side of one ground tile.
const TILE_CELLS: usize = 8;

impl Ground {
    /// Samples `height(x, y)` every `cell` metres over `[-half_extent, half_extent]^2`.
    pub fn new(half_extent: Real, cell: Real, material: Material, height: impl Fn(Real, Real) -> Real) -> Ground {
        let n = ((2.0 * half_extent / cell).round() as usize).max(1);
        // parry's height field lies in its local x-z plane with heights along local y;
        // rotating +90 degrees about x maps local y to world z and local z to world -y.
        // Row i sits at local z = -half + i * cell, i.e. world y = half - i * cell;
        // column j at x = -half + j * cell.
        let heights = DMatrix::from_fn(n + 1, n + 1, |i, j| {
            let x = -half_extent + j as Real * cell;
            let y = half_extent - i as Real * cell;
            height(x, y)
        });
        let scale = Vector::new(2.0 * half_extent, 1.0, 2.0 * half_extent);
        let field = HeightField::new(heights.clone(), scale);
        let pose = Isometry::rotation(Vector::x() * std::f32::consts::FRAC_PI_2);
        Ground { field, pose, material, half_extent, cell, heights }
    }

    /// The height of the triangulated surface at `(x, y)` (what rays see), by
    /// casting straight down; the sample grid's bilinear value off the grid.
    pub fn height_at(&self, x: Real, y: Real) -> Real {
        let ray = Ray::new(Point::new(x, y, 1.0e3), -Vector::z());
        match self.field.cast_ray(&self.pose, &ray, 2.0e3, true) {
            Some(t) => 1.0e3 - t,
            None => self.sampled(x, y),
        }
    }

    fn sampled(&self, x: Real, y: Real) -> Real {
        let n = self.heights.ncols() - 1;
        let fj = ((x + self.half_extent) / self.cell).clamp(0.0, n as Real);
        let fi = ((self.half_extent - y) / self.cell).clamp(0.0, n as Real);
        let (j, i) = ((fj as usize).min(n.saturating_sub(1)), (fi as usize).min(n.saturating_sub(1)));
        let (a, b) = (fj - j as Real, fi - i as Real);
        let h = |ii: usize, jj: usize| self.heights.get((ii, jj)).copied().unwrap_or(0.0);
        (1.0 - b) * ((1.0 - a) * h(i, j) + a * h(i, j + 1)) + b * ((1.0 - a) * h(i + 1, j) + a * h(i + 1, j + 1))
    }

    /// The ground as tiles of `TILE_CELLS`^2 cells, each overlapping its
    /// next neighbours by one cell. The overlap is exact (the same samples),
    /// and it matters: parry misses a ray lying in a field's boundary plane,
    /// so every seam must be inside some tile.
    fn tiles(&self) -> Vec<Part> {
        let n = self.heights.ncols() - 1;
        let rotation = self.pose.rotation;
        let mut out = Vec::new();
        let mut i0 = 0;
        while i0 < n {
            let rows = (TILE_CELLS + 1).min(n - i0);
            let mut j0 = 0;
            while j0 < n {
                let cols = (TILE_CELLS + 1).min(n - j0);
                let sub = self.heights.view((i0, j0), (rows + 1, cols + 1)).into_owned();
                let (w, d) = (cols as Real * self.cell, rows as Real * self.cell);
                let cx = -self.half_extent + j0 as Real * self.cell + w / 2.0;
                let cy = self.half_extent - i0 as Real * self.cell - d / 2.0;
                let field = HeightField::new(sub, Vector::new(w, 1.0, d));
                out.push(Part {
                    pose: Isometry::from_parts(parry3d::math::Translation::new(cx, cy, 0.0), rotation),
                    shape: SharedShape::new(field),
                    owner: Owner::Ground,
                    material: self.material,
                });
                j0 += TILE_CELLS;
            }
            i0 += TILE_CELLS;
        }
        out
    }
}

/// An object's part range and its 3D box (for labels).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectBox {
    /// Bottom centre in the world frame.
    pub bottom: Point<Real>,
    /// Heading: the angle of the object's forward (+x) axis from world x, counter-clockwise.
    pub yaw: Real,
    pub length: Real,
    pub width: Real,
    pub height: Real,
}

impl ObjectBox {
    /// The 8 corners in the world frame (bottom four first).
    pub fn corners(&self) -> [Point<Real>; 8] {
        let (s, c) = self.yaw.sin_cos();
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        let mut out = [Point::origin(); 8];
        let offsets = [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)];
        for (k, (dx, dy)) in offsets.iter().enumerate() {
            let (x, y) = (self.bottom.x + c * dx - s * dy, self.bottom.y + s * dx + c * dy);
            out[k] = Point::new(x, y, self.bottom.z);
            out[k + 4] = Point::new(x, y, self.bottom.z + self.height);
        }
        out
    }
}

#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ObjectClass {
    Car,
    Van,
    Truck,
    Pedestrian,
    Cyclist,
}

impl ObjectClass {
    /// KITTI label_2 type name.
    pub fn name(&self) -> &'static str {
        match self {
            ObjectClass::Car => "Car",
            ObjectClass::Van => "Van",
            ObjectClass::Truck => "Truck",
            ObjectClass::Pedestrian => "Pedestrian",
            ObjectClass::Cyclist => "Cyclist",
        }
    }
    /// COCO category id written in `masks/*.json`.
    pub fn category_id(&self) -> u32 {
        match self {
            ObjectClass::Car => 1,
            ObjectClass::Pedestrian => 2,
            ObjectClass::Cyclist => 3,
            ObjectClass::Van => 4,
            ObjectClass::Truck => 5,
        }
    }
    pub const ALL: [ObjectClass; 5] =
        [ObjectClass::Car, ObjectClass::Pedestrian, ObjectClass::Cyclist, ObjectClass::Van, ObjectClass::Truck];
}

#[derive(Clone, Debug)]
pub struct SceneObject {
    pub class: ObjectClass,
    pub bbox: ObjectBox,
    /// Index range of its parts in [`Scene::parts`].
    pub parts: std::ops::Range<usize>,
    /// Whether it may be labelled (unlabelled traffic stays background).
    pub labelled: bool,
}

pub struct Scene {
    pub ground: Ground,
    /// Ground tiles first, then the layout's parts.
    pub parts: Vec<Part>,
    pub objects: Vec<SceneObject>,
    /// Over the ground tiles (`parts[..ground_parts]`).
    ground_bvh: Bvh,
    /// World boxes of the ground tiles.
    tile_boxes: Vec<Aabb>,
    /// Over everything else; leaf `k` is `parts[ground_parts + k]`.
    bvh: Bvh,
    ground_parts: usize,
    /// Threads for [`Scene::cast_many`] (results do not depend on it).
    threads: usize,
}

impl Scene {
    /// `objects[k].parts` index into `parts` as given; the ground tiles are
    /// put in front and the ranges shifted to match.
    pub fn new(ground: Ground, parts: Vec<Part>, mut objects: Vec<SceneObject>) -> Scene {
        let mut all = ground.tiles();
        let shift = all.len();
        all.extend(parts);
        for o in &mut objects {
            o.parts = o.parts.start + shift..o.parts.end + shift;
        }
        // Two trees: thin ground tiles mixed with tall facades make boxes
        // that every ray enters; apart, each tree stays tight.
        let aabbs: Vec<Aabb> = all.iter().map(|p| p.shape.compute_aabb(&p.pose)).collect();
        let ground_bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, aabbs.get(..shift).unwrap_or_default());
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, aabbs.get(shift..).unwrap_or_default());
        let tile_boxes = aabbs.get(..shift).unwrap_or_default().to_vec();
        Scene { ground, parts: all, objects, ground_bvh, tile_boxes, bvh, ground_parts: shift, threads: 1 }
    }

    /// Threads for batch casts; 0 = [`super::par::default_threads`].
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = if threads == 0 { super::par::default_threads() } else { threads };
    }

    /// [`Scene::cast`] for each ray, in order, on the scene's threads.
    pub fn cast_many(&self, rays: &[Ray], max_toi: Real) -> Vec<Option<Hit>> {
        super::par::par_map(rays.len(), self.threads, |i| rays.get(i).and_then(|r| self.cast(r, max_toi)))
    }

    /// The nearest surface along `ray` within `max_toi`.
    pub fn cast(&self, ray: &Ray, max_toi: Real) -> Option<Hit> {
        let parts = &self.parts;
        let off = self.ground_parts;
        let leaf_cast = |index: usize, best: Real| {
            let p = parts.get(index)?;
            p.shape.cast_ray(&p.pose, ray, best, true)
        };
        let above = self.bvh.cast_ray(ray, max_toi, |leaf, best| leaf_cast(leaf as usize + off, best));
        let limit = above.map_or(max_toi, |(_, t)| t);
        let ground = self.ground_bvh.cast_ray(ray, limit, |leaf, best| self.cast_tile(leaf as usize, ray, best));
        let (index, t) = match (above, ground) {
            (_, Some((g, tg))) if above.is_none_or(|(_, ta)| tg < ta) => (g as usize, tg),
            (Some((a, ta)), _) => (a as usize + off, ta),
            _ => return None,
        };
        let p = parts.get(index)?;
        let (local, start) = match p.owner {
            Owner::Ground => self.tile_ray(index, ray, max_toi).unwrap_or((*ray, 0.0)),
            _ => (*ray, 0.0),
        };
        let mut normal = p
            .shape
            .cast_ray_and_get_normal(&p.pose, &local, (t - start) * 1.0001 + 1e-4, true)
            .map(|h| h.normal)
            .filter(|n| n.norm() > 0.5)
            .unwrap_or(-ray.dir.normalize());
        // Height fields and meshes are one-sided: face the normal to the ray.
        if normal.dot(&ray.dir) > 0.0 {
            normal = -normal;
        }
        Some(Hit { toi: t, point: ray.point_at(t), normal, owner: p.owner, material: p.material })
    }

    /// A ray against one ground tile. parry 0.25's height-field cast finds
    /// its first cell from the box entry point, and when rounding puts a
    /// side-face entry a hair outside the field it falls back to a corner
    /// row, walks the wrong cells and misses (such rays fell through the
    /// road). So a ray entering through a side is restarted 1 mm inside the
    /// box; that first millimetre lies in the one-cell overlap with the
    /// neighbouring tile, which sees it. Entries through the inside of the
    /// top face (where a flat tile's surface is) are cast as they are.
    fn cast_tile(&self, index: usize, ray: &Ray, max_toi: Real) -> Option<Real> {
        let p = self.parts.get(index)?;
        let (inner, start) = self.tile_ray(index, ray, max_toi)?;
        p.shape.cast_ray(&p.pose, &inner, max_toi - start, true).map(|t| t + start)
    }

    /// The ray to give tile `index` and how far along the original it starts.
    fn tile_ray(&self, index: usize, ray: &Ray, max_toi: Real) -> Option<(Ray, Real)> {
        const NUDGE_M: Real = 1e-3;
        let aabb = self.tile_boxes.get(index)?;
        let entry = aabb.cast_local_ray(ray, max_toi, true)?;
        let e = ray.point_at(entry);
        let near = |a: Real, b: Real| (a - b).abs() < 1e-4;
        let through_side = entry > 0.0
            && (near(e.x, aabb.mins.x) || near(e.x, aabb.maxs.x) || near(e.y, aabb.mins.y) || near(e.y, aabb.maxs.y));
        if !through_side {
            return Some((*ray, 0.0));
        }
        let start = entry + NUDGE_M;
        Some((Ray::new(ray.point_at(start), ray.dir), start))
    }

    /// The nearest hit on object `index` alone, as if nothing else existed.
    pub fn cast_object(&self, index: usize, ray: &Ray, max_toi: Real) -> Option<Real> {
        let obj = self.objects.get(index)?;
        let mut best: Option<Real> = None;
        for p in self.parts.get(obj.parts.clone())? {
            let limit = best.unwrap_or(max_toi);
            if let Some(t) = p.shape.cast_ray(&p.pose, ray, limit, true) {
                best = Some(t);
            }
        }
        best
    }

    /// World-frame AABB of object `index`'s parts.
    pub fn object_aabb(&self, index: usize) -> Option<Aabb> {
        let obj = self.objects.get(index)?;
        let mut parts = self.parts.get(obj.parts.clone())?.iter();
        let first = parts.next()?;
        let mut aabb = first.shape.compute_aabb(&first.pose);
        for p in parts {
            aabb.merge(&p.shape.compute_aabb(&p.pose));
        }
        Some(aabb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> Ground {
        Ground::new(50.0, 1.0, Material::ASPHALT, |_, _| 0.0)
    }

    #[test]
    fn box_at_known_distance() {
        // A 2 m cube whose near face is at x = 10.
        let part = Part {
            pose: Isometry::translation(11.0, 0.0, 1.0),
            shape: SharedShape::cuboid(1.0, 1.0, 1.0),
            owner: Owner::Background(0),
            material: Material::CONCRETE,
        };
        let scene = Scene::new(flat(), vec![part], vec![]);
        let ray = Ray::new(Point::new(0.0, 0.0, 1.0), Vector::x());
        let hit = scene.cast(&ray, 100.0).unwrap();
        assert!((hit.toi - 10.0).abs() < 1e-4, "{}", hit.toi);
        assert_eq!(hit.owner, Owner::Background(0));
        assert!((hit.normal - (-Vector::x())).norm() < 1e-4);
        // Missing the box, a level ray sees nothing.
        let ray = Ray::new(Point::new(0.0, 5.0, 1.0), Vector::x());
        assert!(scene.cast(&ray, 100.0).is_none());
    }

    #[test]
    fn ground_plane_depth_and_slope() {
        let scene = Scene::new(flat(), vec![], vec![]);
        // From 1.73 m, 45 degrees down hits the plane at 1.73 m forward.
        let d = Vector::new(1.0, 0.0, -1.0).normalize();
        let hit = scene.cast(&Ray::new(Point::new(0.0, 0.0, SENSOR_HEIGHT_M), d), 100.0).unwrap();
        assert!((hit.point.x - SENSOR_HEIGHT_M).abs() < 1e-4 && hit.point.z.abs() < 1e-4, "{:?}", hit.point);
        assert_eq!(hit.owner, Owner::Ground);
        assert!((hit.normal.z - 1.0).abs() < 1e-5);
        // A 5 % slope along +y: height 0.5 at y = 10 (the grid row order must match the world).
        let sloped = Ground::new(50.0, 1.0, Material::ASPHALT, |_, y| 0.05 * y);
        assert!((sloped.height_at(3.3, 10.0) - 0.5).abs() < 1e-4);
        assert!((sloped.height_at(-7.0, -20.0) + 1.0).abs() < 1e-4);
        let bumpy = Ground::new(50.0, 1.0, Material::ASPHALT, |x, _| 0.1 * x);
        assert!((bumpy.height_at(12.0, 3.0) - 1.2).abs() < 1e-4);
        // No cracks on tile seams (every 16 m from -50): straight down onto
        // seam lines, near a tile corner, and inside. (Exactly through a grid
        // vertex parry's cell walk can miss by rounding; real rays never are.)
        let scene = Scene::new(sloped, vec![], vec![]);
        for (x, y) in [(-40.5, 2.5), (-34.0, 2.5), (-33.7, 34.0), (-2.0001, -14.0001), (30.2, 49.9), (13.0, -33.6)] {
            let hit = scene.cast(&Ray::new(Point::new(x, y, 10.0), -Vector::z()), 100.0);
            let hit = hit.unwrap_or_else(|| panic!("missed at {x} {y}"));
            assert!((hit.point.z - 0.05 * y).abs() < 1e-4, "{x} {y}: {:?}", hit.point);
            assert!(hit.normal.z > 0.99);
        }
        // Oblique rays sweeping across many seams all land on the plane.
        for k in 0..2000 {
            let a = k as f32 * 0.0031;
            let d = Vector::new(a.cos(), a.sin(), -0.08).normalize();
            let o = Point::new(0.0, 0.0, 1.73);
            // Where the ray meets z = 0.05 y; skip those that leave the field first.
            let s = 1.73 / (0.05 * d.y - d.z);
            let p = o + d * s;
            if p.x.abs() > 49.0 || p.y.abs() > 49.0 {
                continue;
            }
            let hit = scene.cast(&Ray::new(o, d), 100.0).unwrap_or_else(|| panic!("ray {k} fell through"));
            assert!((hit.point.z - 0.05 * hit.point.y).abs() < 1e-3);
        }
    }

    #[test]
    fn rays_entering_tiles_through_their_sides_do_not_fall_through() {
        // Wavy ground: tile boxes are tall, so low rays cross tile sides below their tops.
        let g = Ground::new(60.0, 1.0, Material::ASPHALT, |x, y| 0.3 * (x / 3.0).sin() * (y / 4.0).cos());
        let scene = Scene::new(g, vec![], vec![]);
        let mut checked = 0;
        for k in 0..3000 {
            let az = k as f32 * 0.00211;
            let el = -0.02 - 0.25 * ((k * 7919) % 1000) as f32 / 1000.0;
            let d = Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let ray = Ray::new(Point::new(0.0, 0.0, 1.0), d);
            // Walk the ray to find where it first goes below the surface (inside the field).
            let mut t = 0.0;
            while t < 80.0 {
                let p = ray.point_at(t);
                if p.x.abs() > 58.0 || p.y.abs() > 58.0 {
                    break;
                }
                if p.z < scene.ground.height_at(p.x, p.y) {
                    let hit = scene.cast(&ray, 200.0).unwrap_or_else(|| panic!("ray {k} fell through near {p:?}"));
                    assert!(hit.toi <= t + 1e-3, "ray {k}: hit at {} but below ground at {t}", hit.toi);
                    // The normal is the surface's, not a fallback.
                    assert!(hit.normal.z > 0.98, "ray {k}: normal {:?}", hit.normal);
                    checked += 1;
                    break;
                }
                t += 0.05;
            }
        }
        assert!(checked > 2000, "{checked}");
    }

    #[test]
    fn nearer_object_wins_and_object_alone_sees_through() {
        let make = |x: f32, owner| Part {
            pose: Isometry::translation(x, 0.0, 1.0),
            shape: SharedShape::cuboid(0.5, 0.5, 0.5),
            owner,
            material: Material::METAL,
        };
        let bbox = ObjectBox { bottom: Point::new(20.0, 0.0, 0.5), yaw: 0.0, length: 1.0, width: 1.0, height: 1.0 };
        let objects = vec![SceneObject { class: ObjectClass::Car, bbox, parts: 1..2, labelled: true }];
        let scene = Scene::new(flat(), vec![make(10.0, Owner::Background(0)), make(20.0, Owner::Object(0))], objects);
        assert_eq!(scene.parts[scene.objects[0].parts.start].owner, Owner::Object(0));
        let ray = Ray::new(Point::new(0.0, 0.0, 1.0), Vector::x());
        assert_eq!(scene.cast(&ray, 100.0).unwrap().owner, Owner::Background(0));
        assert!((scene.cast_object(0, &ray, 100.0).unwrap() - 19.5).abs() < 1e-4);
    }
}
