//! Background models: facades, walls, fences, poles, street lights, signs,
//! trees, bins, bollards, bushes. They give frustums real background points
//! behind and around the objects, which is what IFST learns to reject.

use super::parts::Model;
use super::scene::Material;
use parry3d::math::{Point, Real, Vector};
use rand::Rng;

/// A building block: `length` along local x (the facade), `depth` along -y
/// (away from the road when placed facing it), with pilasters, a recessed
/// ground floor and balconies at random so the facade is not one plane.
pub fn building(rng: &mut impl Rng, length: Real, depth: Real, height: Real) -> Model {
    let mut m = Model::new();
    let mat = if rng.random_bool(0.5) { Material::BRICK } else { Material::CONCRETE };
    let recess = if rng.random_bool(0.3) { rng.random_range(0.3..1.5) } else { 0.0 };
    let ground_floor = rng.random_range(3.0f32..4.5).min(height);
    // Ground floor, possibly recessed (shop fronts), and the upper block.
    m.cuboid(
        Point::new(0.0, -depth / 2.0 - recess / 2.0, ground_floor / 2.0),
        Vector::new(length / 2.0, (depth - recess) / 2.0, ground_floor / 2.0),
        if recess > 0.0 { Material::GLASS } else { mat },
    );
    if height > ground_floor {
        m.cuboid(
            Point::new(0.0, -depth / 2.0, (ground_floor + height) / 2.0),
            Vector::new(length / 2.0, depth / 2.0, (height - ground_floor) / 2.0),
            mat,
        );
    }
    let bays = ((length / rng.random_range(3.5..7.0)).floor() as usize).max(1);
    let bay = length / bays as Real;
    if rng.random_bool(0.5) {
        for k in 0..=bays {
            let x = -length / 2.0 + k as Real * bay;
            m.cuboid(Point::new(x, 0.12, height / 2.0), Vector::new(0.2, 0.12, height / 2.0), mat);
        }
    }
    if height > 7.0 && rng.random_bool(0.4) {
        let floors = ((height - ground_floor) / 3.0).floor() as usize;
        for f in 1..floors {
            for k in 0..bays {
                if rng.random_bool(0.5) {
                    let x = -length / 2.0 + (k as Real + 0.5) * bay;
                    let z = ground_floor + f as Real * 3.0;
                    m.cuboid(Point::new(x, 0.6, z), Vector::new(bay * 0.3, 0.6, 0.08), Material::CONCRETE);
                }
            }
        }
    }
    m.length = length;
    m.width = depth;
    m.height = height;
    m
}

/// A straight wall or a fence of posts and rails along local x.
pub fn wall(rng: &mut impl Rng, length: Real) -> Model {
    let mut m = Model::new();
    let h = rng.random_range(0.8..2.4);
    if rng.random_bool(0.5) {
        let t = rng.random_range(0.15..0.4);
        m.cuboid(Point::new(0.0, 0.0, h / 2.0), Vector::new(length / 2.0, t / 2.0, h / 2.0), Material::CONCRETE);
    } else {
        let n = (length / 2.0).ceil() as usize;
        for k in 0..=n {
            let x = -length / 2.0 + k as Real * length / n as Real;
            m.post(Point::new(x, 0.0, 0.0), h, 0.04, Material::METAL);
        }
        for z in [0.3 * h, 0.9 * h] {
            m.cuboid(Point::new(0.0, 0.0, z), Vector::new(length / 2.0, 0.02, 0.03), Material::METAL);
        }
    }
    m
}

pub fn pole(rng: &mut impl Rng) -> Model {
    let mut m = Model::new();
    let h = rng.random_range(3.0..9.0);
    let r = rng.random_range(0.05..0.16);
    m.post(Point::origin(), h, r, Material::METAL);
    if h > 6.0 && rng.random_bool(0.6) {
        // Street light arm over the road (local +y).
        let arm = rng.random_range(1.0..2.5);
        m.capsule(Point::new(0.0, 0.0, h - 0.2), Point::new(0.0, arm, h), 0.05, Material::METAL);
        m.cuboid(Point::new(0.0, arm, h - 0.08), Vector::new(0.25, 0.15, 0.08), Material::METAL);
    }
    m
}

pub fn sign(rng: &mut impl Rng) -> Model {
    let mut m = Model::new();
    let h = rng.random_range(2.0..3.0);
    m.post(Point::origin(), h, 0.035, Material::METAL);
    let half = rng.random_range(0.3..0.45);
    m.cuboid(Point::new(0.0, 0.0, h - half), Vector::new(0.02, half, half), Material::RETRO);
    m
}

pub fn tree(rng: &mut impl Rng) -> Model {
    let mut m = Model::new();
    let trunk_h = rng.random_range(1.8..3.5);
    let trunk_r = rng.random_range(0.08..0.3);
    m.post(Point::origin(), trunk_h + 0.5, trunk_r, Material::BARK);
    let crown = rng.random_range(1.2..3.2);
    m.ball(Point::new(0.0, 0.0, trunk_h + crown * 0.8), crown, Material::FOLIAGE);
    if rng.random_bool(0.5) {
        let r2 = crown * rng.random_range(0.5..0.8);
        let off = Vector::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(0.0..1.0))
            * crown
            * 0.6;
        m.ball(Point::new(0.0, 0.0, trunk_h + crown * 0.8) + off, r2, Material::FOLIAGE);
    }
    m
}

/// Small street furniture: bins, bollards, bushes, hydrants, benches, boxes.
pub fn street_furniture(rng: &mut impl Rng) -> Model {
    let mut m = Model::new();
    match rng.random_range(0..6) {
        0 => {
            let (w, h) = (rng.random_range(0.5..0.8), rng.random_range(0.9..1.3));
            m.cuboid(Point::new(0.0, 0.0, h / 2.0), Vector::new(w / 2.0, w / 2.0, h / 2.0), Material::paint(0.3));
        }
        1 => m.post(Point::origin(), rng.random_range(0.6..1.1), rng.random_range(0.06..0.12), Material::METAL),
        2 => {
            let r = rng.random_range(0.4..1.2);
            m.ball(Point::new(0.0, 0.0, r * 0.7), r, Material::FOLIAGE);
        }
        3 => {
            m.post(Point::origin(), 0.7, 0.12, Material::paint(0.4));
            m.ball(Point::new(0.0, 0.0, 0.7), 0.13, Material::paint(0.4));
        }
        4 => {
            let l = rng.random_range(1.5..2.2);
            m.cuboid(Point::new(0.0, 0.0, 0.45), Vector::new(l / 2.0, 0.25, 0.04), Material::BARK);
            m.cuboid(Point::new(0.0, -0.22, 0.75), Vector::new(l / 2.0, 0.03, 0.25), Material::BARK);
            for x in [-l / 2.0 + 0.1, l / 2.0 - 0.1] {
                m.cuboid(Point::new(x, 0.0, 0.22), Vector::new(0.04, 0.22, 0.22), Material::METAL);
            }
        }
        _ => {
            let (l, w, h) = (rng.random_range(0.8..2.5), rng.random_range(0.6..1.5), rng.random_range(0.8..2.0));
            m.cuboid(Point::new(0.0, 0.0, h / 2.0), Vector::new(l / 2.0, w / 2.0, h / 2.0), Material::paint(0.35));
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn all_clutter_builds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for _ in 0..30 {
            assert!(!building(&mut rng, 20.0, 10.0, 12.0).parts.is_empty());
            assert!(!wall(&mut rng, 8.0).parts.is_empty());
            assert!(!pole(&mut rng).parts.is_empty());
            assert!(!sign(&mut rng).parts.is_empty());
            assert!(!tree(&mut rng).parts.is_empty());
            assert!(!street_furniture(&mut rng).parts.is_empty());
        }
    }
}
