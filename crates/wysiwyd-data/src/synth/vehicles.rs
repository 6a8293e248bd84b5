//! Car, van and truck models: a chamfered lower body, a tapered glass cabin
//! with a painted roof, wheels, and retro-reflective plates, all convex
//! pieces, so masks have the silhouettes (wheel arches, cabin taper, the gap
//! under the sills) that a segmenter and the lidar actually see.

use super::parts::{chamfered_ring, Model};
use super::scene::Material;
use parry3d::math::{Point, Real, Vector};
use rand::Rng;

/// Body styles of the car class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CarStyle {
    Sedan,
    Hatchback,
    Wagon,
    Suv,
}

/// Dimensions and proportions of one car; drawn at random or fixed (reference frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarSpec {
    pub style: CarStyle,
    pub length: Real,
    pub width: Real,
    pub height: Real,
    pub paint: Real,
}

impl CarSpec {
    pub fn random(rng: &mut impl Rng) -> CarSpec {
        let style = match rng.random_range(0..10) {
            0..=3 => CarStyle::Sedan,
            4..=6 => CarStyle::Hatchback,
            7 => CarStyle::Wagon,
            _ => CarStyle::Suv,
        };
        let (l, w, h) = match style {
            CarStyle::Sedan => {
                (rng.random_range(4.2..4.95), rng.random_range(1.70..1.86), rng.random_range(1.38..1.50))
            }
            CarStyle::Hatchback => {
                (rng.random_range(3.5..4.35), rng.random_range(1.62..1.80), rng.random_range(1.42..1.56))
            }
            CarStyle::Wagon => {
                (rng.random_range(4.4..4.95), rng.random_range(1.74..1.86), rng.random_range(1.44..1.56))
            }
            CarStyle::Suv => (rng.random_range(4.3..4.9), rng.random_range(1.80..1.95), rng.random_range(1.62..1.82)),
        };
        CarSpec { style, length: l, width: w, height: h, paint: paint(rng) }
    }
}

/// Paint reflectivity: dark cars return little, white ones a lot.
pub fn paint(rng: &mut impl Rng) -> Real {
    rng.random_range(0.1..0.75)
}

pub fn car(spec: &CarSpec) -> Model {
    let CarSpec { style, length: l, width: w, height: h, paint } = *spec;
    let body = Material::paint(paint);
    let (hl, hw) = (l / 2.0, w / 2.0);
    let wheel_r = if style == CarStyle::Suv { 0.37 } else { 0.31 + 0.02 * (l - 3.5) };
    let clearance = if style == CarStyle::Suv { 0.24 } else { 0.16 };
    let belt = match style {
        CarStyle::Suv => 0.58 * h,
        _ => 0.62 * h,
    };
    let mut m = Model::new();
    // Lower body: nose and tail rounded by stepping the rings in.
    let mut pts = Vec::new();
    pts.extend(chamfered_ring(-hl + 0.12, hl - 0.18, hw - 0.06, clearance, 0.25));
    pts.extend(chamfered_ring(-hl, hl, hw, clearance + 0.18, 0.35));
    pts.extend(chamfered_ring(-hl, hl, hw, belt - 0.16, 0.35));
    let hood_drop = if style == CarStyle::Suv { 0.04 } else { 0.10 };
    pts.extend(chamfered_ring(-hl + 0.1, hl - 0.25, hw - 0.04, belt, 0.3));
    pts.push(Point::new(hl - 0.05, 0.0, belt - hood_drop));
    m.hull(&pts, body);
    // Cabin: where it starts and ends at the belt line and at the roof.
    let (cb0, cb1, ct0, ct1) = match style {
        CarStyle::Sedan => (-0.30 * l, 0.20 * l, -0.20 * l, 0.04 * l),
        CarStyle::Hatchback => (-hl + 0.10, 0.18 * l, -hl + 0.25, 0.02 * l),
        CarStyle::Wagon => (-hl + 0.08, 0.20 * l, -hl + 0.16, 0.05 * l),
        CarStyle::Suv => (-hl + 0.06, 0.22 * l, -hl + 0.12, 0.10 * l),
    };
    let roof_w = hw * if style == CarStyle::Suv { 0.88 } else { 0.80 };
    let mut cabin = Vec::new();
    cabin.extend(chamfered_ring(cb0, cb1, hw - 0.06, belt - 0.02, 0.15));
    cabin.extend(chamfered_ring(ct0, ct1, roof_w, h - 0.04, 0.12));
    m.hull(&cabin, Material::GLASS);
    let mut roof = Vec::new();
    roof.extend(chamfered_ring(ct0 + 0.02, ct1 - 0.02, roof_w - 0.02, h - 0.06, 0.12));
    roof.extend(chamfered_ring(ct0 + 0.08, ct1 - 0.08, roof_w - 0.08, h, 0.12));
    m.hull(&roof, body);
    // Wheels, flush with the body side.
    let axle = hl - (0.75 + 0.05 * (l - 3.5));
    for (x, y) in [(axle, 1.0), (axle, -1.0), (-axle + 0.05, 1.0), (-axle + 0.05, -1.0)] {
        m.wheel(Point::new(x, y * (hw - 0.12), wheel_r), wheel_r, 0.105, Material::RUBBER);
    }
    // Plates front and rear, and side mirrors (outside the label box, as in KITTI).
    let plate_z = clearance + 0.3;
    m.cuboid(Point::new(hl - 0.004, 0.0, plate_z), Vector::new(0.01, 0.26, 0.06), Material::RETRO);
    m.cuboid(Point::new(-hl + 0.004, 0.0, plate_z + 0.1), Vector::new(0.01, 0.26, 0.06), Material::RETRO);
    for y in [1.0, -1.0] {
        m.cuboid(Point::new(cb1 - 0.05, y * (hw + 0.05), belt + 0.08), Vector::new(0.06, 0.07, 0.06), body);
    }
    m.length = l;
    m.width = w;
    m.height = h;
    m
}

pub fn van(rng: &mut impl Rng) -> Model {
    let l = rng.random_range(4.6..5.6);
    let w = rng.random_range(1.9..2.05);
    let h = rng.random_range(1.9..2.5);
    let body = Material::paint(paint(rng));
    let (hl, hw) = (l / 2.0, w / 2.0);
    let clearance = 0.2;
    let belt = 0.45 * h;
    let hood = rng.random_range(0.5..0.9);
    let mut m = Model::new();
    let mut lower = Vec::new();
    lower.extend(chamfered_ring(-hl + 0.08, hl - 0.15, hw - 0.05, clearance, 0.2));
    lower.extend(chamfered_ring(-hl, hl, hw, belt, 0.3));
    m.hull(&lower, body);
    let mut upper = Vec::new();
    upper.extend(chamfered_ring(-hl, hl - hood, hw, belt - 0.02, 0.2));
    upper.extend(chamfered_ring(-hl + 0.02, hl - hood - 0.5, hw - 0.06, h, 0.15));
    m.hull(&upper, body);
    // Windscreen: a glass slab on the sloped front of the upper body.
    let ws = [
        Point::new(hl - hood + 0.01, hw - 0.12, belt + 0.05),
        Point::new(hl - hood + 0.01, -hw + 0.12, belt + 0.05),
        Point::new(hl - hood - 0.45, hw - 0.16, h - 0.1),
        Point::new(hl - hood - 0.45, -hw + 0.16, h - 0.1),
        Point::new(hl - hood - 0.2, hw - 0.12, belt + 0.05),
        Point::new(hl - hood - 0.6, -hw + 0.16, h - 0.1),
    ];
    m.hull(&ws, Material::GLASS);
    let r = 0.34;
    let axle = hl - 0.85;
    for (x, y) in [(axle, 1.0), (axle, -1.0), (-axle + 0.1, 1.0), (-axle + 0.1, -1.0)] {
        m.wheel(Point::new(x, y * (hw - 0.13), r), r, 0.11, Material::RUBBER);
    }
    m.cuboid(Point::new(hl - 0.004, 0.0, 0.5), Vector::new(0.01, 0.26, 0.06), Material::RETRO);
    m.cuboid(Point::new(-hl + 0.004, 0.0, 0.6), Vector::new(0.01, 0.26, 0.06), Material::RETRO);
    m.length = l;
    m.width = w;
    m.height = h;
    m
}

pub fn truck(rng: &mut impl Rng) -> Model {
    let l = rng.random_range(7.0..12.0);
    let w = rng.random_range(2.4..2.6);
    let h = rng.random_range(3.0..3.8);
    let cab_l = rng.random_range(1.9..2.4);
    let cab_h = rng.random_range(2.7f32..3.1).min(h);
    let (hl, hw) = (l / 2.0, w / 2.0);
    let cab = Material::paint(paint(rng));
    let cargo = Material::paint(rng.random_range(0.2..0.7));
    let mut m = Model::new();
    // Cab, with a glass band for the windscreen.
    let x0 = hl - cab_l;
    let mut c = Vec::new();
    c.extend(chamfered_ring(x0, hl, hw - 0.05, 0.45, 0.15));
    c.extend(chamfered_ring(x0, hl - 0.12, hw - 0.08, cab_h, 0.2));
    m.hull(&c, cab);
    m.cuboid(Point::new(hl - 0.02, 0.0, cab_h * 0.72), Vector::new(0.05, hw - 0.2, cab_h * 0.14), Material::GLASS);
    // Cargo box on a chassis beam.
    let gap = 0.15;
    m.cuboid(
        Point::new((-hl + x0 - gap) / 2.0, 0.0, (1.05 + h) / 2.0),
        Vector::new((x0 - gap + hl) / 2.0, hw, (h - 1.05) / 2.0),
        cargo,
    );
    m.cuboid(Point::new(0.0, 0.0, 0.8), Vector::new(hl - 0.3, 0.45, 0.15), Material::METAL);
    let r = 0.5;
    for x in [hl - 1.2, -hl + 2.2, -hl + 1.0] {
        for y in [1.0, -1.0] {
            m.wheel(Point::new(x, y * (hw - 0.2), r), r, 0.18, Material::RUBBER);
        }
    }
    m.cuboid(Point::new(-hl - 0.004, 0.0, 0.7), Vector::new(0.01, 0.26, 0.06), Material::RETRO);
    m.length = l;
    m.width = w;
    m.height = h;
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::math::Isometry;
    use parry3d::query::Ray;

    fn first_hit(m: &Model, ray: &Ray) -> Option<Real> {
        m.parts.iter().filter_map(|p| p.shape.cast_ray(&p.pose, ray, 100.0, true)).reduce(Real::min)
    }

    #[test]
    fn car_has_cabin_taper_and_sill_gap() {
        let spec = CarSpec { style: CarStyle::Sedan, length: 4.5, width: 1.8, height: 1.45, paint: 0.3 };
        let m = car(&spec);
        assert!(m.parts.len() >= 8);
        // From the side at mid-body height: hits the body side at y = 0.9.
        let side = Ray::new(Point::new(0.0, 10.0, 0.6), -Vector::y());
        assert!((first_hit(&m, &side).unwrap() - 9.1).abs() < 0.02);
        // Just below the roof the cabin is narrower than the body.
        let high = Ray::new(Point::new(-0.3, 10.0, 1.38), -Vector::y());
        let t = first_hit(&m, &high).unwrap();
        assert!(t > 9.15 && t < 9.5, "{t}");
        // Between the wheels, under the sill, a ray passes under the car.
        let under = Ray::new(Point::new(0.0, 10.0, 0.08), -Vector::y());
        assert!(first_hit(&m, &under).is_none());
        // Above the roof: nothing.
        let above = Ray::new(Point::new(0.0, 10.0, 1.5), -Vector::y());
        assert!(first_hit(&m, &above).is_none());
        let _ = Isometry::<Real>::identity();
    }

    #[test]
    fn every_style_builds() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let spec = CarSpec::random(&mut rng);
            assert!(car(&spec).parts.len() >= 8);
        }
        assert!(van(&mut rng).parts.len() >= 6);
        assert!(truck(&mut rng).parts.len() >= 8);
    }
}
