//! Pedestrians and cyclists from capsules, balls and hulls, with a body
//! height, a gait phase and arm swing, so that masks have legs apart, arms
//! out and heads, and the lidar sees thin limbs at range.

use super::parts::Model;
use super::scene::Material;
use parry3d::math::{Point, Real, Vector};
use rand::Rng;

/// A pedestrian's pose and build.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PedSpec {
    /// Standing height in metres.
    pub height: Real,
    /// Gait phase in radians (0 = legs together); amplitude 0 stands still.
    pub phase: Real,
    pub stride: Real,
    /// Torso build factor (1 = average).
    pub build: Real,
    pub backpack: bool,
    pub top: Real,
    pub trousers: Real,
}

impl PedSpec {
    pub fn random(rng: &mut impl Rng) -> PedSpec {
        let child = rng.random_bool(0.06);
        let height = if child { rng.random_range(1.1..1.45) } else { rng.random_range(1.52..1.95) };
        let walking = rng.random_bool(0.7);
        PedSpec {
            height,
            phase: rng.random_range(0.0..std::f32::consts::TAU),
            stride: if walking { rng.random_range(0.2..0.45) } else { rng.random_range(0.0..0.06) },
            build: rng.random_range(0.85..1.2),
            backpack: rng.random_bool(0.2),
            top: rng.random_range(0.05..0.6),
            trousers: rng.random_range(0.05..0.45),
        }
    }
}

fn cloth(r: Real) -> Material {
    Material { reflectivity: r, dropout: 0.01 }
}

/// A two-segment limb from `root` swinging by `angle` (radians, positive
/// forward) with the lower segment bent a further `bend`.
fn limb(
    m: &mut Model,
    root: Point<Real>,
    len: (Real, Real),
    angle: Real,
    bend: Real,
    radius: Real,
    mat: Material,
) -> Point<Real> {
    let knee = root + Vector::new(angle.sin(), 0.0, -angle.cos()) * len.0;
    let a2 = angle + bend;
    let end = knee + Vector::new(a2.sin(), 0.0, -a2.cos()) * len.1;
    m.capsule(root, knee, radius, mat);
    m.capsule(knee, end, radius * 0.85, mat);
    end
}

pub fn pedestrian(spec: &PedSpec) -> Model {
    let PedSpec { height: h, phase, stride, build, backpack, top, trousers } = *spec;
    let s = h / 1.75;
    let mut m = Model::new();
    let (top, legs, skin) = (cloth(top), cloth(trousers), Material::SKIN);
    let hip_z = 0.53 * h;
    let swing = stride * phase.sin();
    // Legs: the back leg bends at the knee as in a walking gait.
    let leg = (0.25 * h, 0.24 * h);
    let leg_r = 0.065 * s * build.sqrt();
    for (side, sgn) in [(1.0, 1.0), (-1.0, -1.0)] {
        let a = sgn * swing;
        let bend = if a < 0.0 { (-a) * 0.9 } else { 0.0 };
        let root = Point::new(0.0, side * 0.09 * s * build, hip_z);
        let foot = limb(&mut m, root, (leg.0, leg.1 - leg_r), a, -bend, leg_r, legs);
        m.cuboid(foot + Vector::new(0.05 * s, 0.0, -leg_r * 0.4), Vector::new(0.12 * s, 0.05 * s, 0.04 * s), legs);
    }
    // Torso: elliptical rings at hip, waist, chest, shoulders.
    let lean = 0.05 + 0.15 * stride;
    let mut torso = Vec::new();
    for (z, hw, hd) in
        [(hip_z - 0.02, 0.17, 0.11), (0.64 * h, 0.15, 0.10), (0.74 * h, 0.19, 0.12), (0.82 * h, 0.20, 0.10)]
    {
        let dx = (z - hip_z) * lean;
        for k in 0..10 {
            let t = k as Real * std::f32::consts::TAU / 10.0;
            torso.push(Point::new(dx + hd * s * build * t.cos(), hw * s * build * t.sin(), z));
        }
    }
    m.hull(&torso, top);
    // Head and neck.
    let neck = Point::new((0.86 * h - hip_z) * lean, 0.0, 0.86 * h);
    m.capsule(Point::new(neck.x, 0.0, 0.82 * h), neck, 0.05 * s, skin);
    m.ball(Point::new(neck.x + 0.01, 0.0, h - 0.11 * s), 0.105 * s, skin);
    // Arms swing against the legs.
    let arm = (0.17 * h, 0.16 * h);
    for (side, sgn) in [(1.0, -1.0), (-1.0, 1.0)] {
        let root = Point::new(neck.x - 0.02, side * 0.21 * s * build, 0.81 * h);
        let a = sgn * swing * 0.8;
        let hand = limb(&mut m, root, arm, a, 0.15 + 0.3 * stride, 0.045 * s, top);
        m.ball(hand, 0.045 * s, skin);
    }
    if backpack {
        m.cuboid(
            Point::new(-0.11 * s * build - 0.09, 0.0, 0.70 * h),
            Vector::new(0.09, 0.15 * s, 0.2 * s),
            cloth(top.reflectivity * 0.7 + 0.05),
        );
    }
    m.fit_box();
    m
}

/// A cyclist's build and pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CyclistSpec {
    pub height: Real,
    /// Crank angle in radians.
    pub crank: Real,
    /// Torso angle from vertical, radians.
    pub lean: Real,
    pub frame: Real,
    pub top: Real,
    pub trousers: Real,
    pub wheel_radius: Real,
    /// Wheelbase relative to a 1.75 m rider's.
    pub wheelbase: Real,
}

impl CyclistSpec {
    pub fn random(rng: &mut impl Rng) -> CyclistSpec {
        CyclistSpec {
            height: rng.random_range(1.6..1.92),
            crank: rng.random_range(0.0..std::f32::consts::TAU),
            lean: rng.random_range(0.45..0.9),
            frame: rng.random_range(0.1..0.6),
            top: rng.random_range(0.05..0.6),
            trousers: rng.random_range(0.05..0.4),
            wheel_radius: rng.random_range(0.32..0.35),
            wheelbase: rng.random_range(0.98..1.1),
        }
    }
}

/// A cyclist on a bicycle: the label covers rider and bike, as in KITTI.
pub fn cyclist(spec: &CyclistSpec) -> Model {
    let CyclistSpec { height: h, crank, lean, frame, top, trousers, wheel_radius: wr, wheelbase } = *spec;
    let s = h / 1.75;
    let frame = Material::paint(frame);
    let (top, legs, skin) = (cloth(top), cloth(trousers), Material::SKIN);
    let mut m = Model::new();
    let base = wheelbase * s;
    let (rear, front) = (Point::new(-base / 2.0, 0.0, wr), Point::new(base / 2.0, 0.0, wr));
    for c in [rear, front] {
        m.wheel(c, wr, 0.02, Material::RUBBER);
    }
    let bb = Point::new(-0.02, 0.0, 0.30);
    let seat = Point::new(-0.2 * s, 0.0, 0.82 * s + 0.05);
    let head_tube = Point::new(base / 2.0 - 0.12, 0.0, 0.8 * s);
    let bar = Point::new(base / 2.0 - 0.16, 0.0, 0.98 * s);
    for (a, b) in [(bb, seat), (seat, head_tube), (bb, head_tube), (head_tube, front), (bb, rear), (rear, seat)] {
        m.capsule(a, b, 0.02, frame);
    }
    m.capsule(head_tube, bar, 0.02, frame);
    m.capsule(bar + Vector::new(0.0, 0.26, 0.0), bar - Vector::new(0.0, 0.26, 0.0), 0.018, Material::METAL);
    // Rider: pelvis on the seat, torso leaning to the bar.
    let pelvis = seat + Vector::new(0.0, 0.0, 0.06);
    let torso_len = 0.30 * h;
    let shoulder = pelvis + Vector::new(lean.sin(), 0.0, lean.cos()) * torso_len;
    let mut torso = Vec::new();
    for (p, hw, hd) in [(pelvis, 0.16, 0.10), (shoulder, 0.19, 0.09)] {
        for k in 0..10 {
            let t = k as Real * std::f32::consts::TAU / 10.0;
            torso.push(Point::new(p.x + hd * s * t.cos(), hw * s * t.sin(), p.z + 0.04 * t.cos()));
        }
    }
    m.hull(&torso, top);
    let head = shoulder + Vector::new(0.08, 0.0, 0.18) * s;
    m.ball(head, 0.105 * s, skin);
    m.capsule(shoulder, head - Vector::new(0.0, 0.0, 0.08 * s), 0.05 * s, skin);
    for side in [1.0, -1.0] {
        let sh = shoulder + Vector::new(0.0, side * 0.19 * s, 0.0);
        let grip = bar + Vector::new(0.0, side * 0.22, 0.0);
        let elbow = Point::from((sh.coords + grip.coords) / 2.0 + Vector::new(-0.03, side * 0.04, 0.05));
        m.capsule(sh, elbow, 0.045 * s, top);
        m.capsule(elbow, grip, 0.04 * s, top);
        m.ball(grip, 0.04 * s, skin);
        // Legs: hip to pedal through a knee solved for fixed thigh and shin lengths.
        let a = crank + if side > 0.0 { 0.0 } else { std::f32::consts::PI };
        let pedal = bb + Vector::new(0.17 * a.cos(), side * 0.12, 0.17 * a.sin());
        let hip = pelvis + Vector::new(0.0, side * 0.09 * s, 0.0);
        let knee = solve_knee(hip, pedal, 0.44 * s, 0.44 * s);
        m.capsule(hip, knee, 0.065 * s, legs);
        m.capsule(knee, pedal, 0.055 * s, legs);
    }
    m.fit_box();
    m
}

/// The knee between `hip` and `foot` for segment lengths `a`, `b`, bent forward (+x).
fn solve_knee(hip: Point<Real>, foot: Point<Real>, a: Real, b: Real) -> Point<Real> {
    let d = foot - hip;
    let dist = d.norm().clamp(1e-3, a + b - 1e-3);
    let dir = d / d.norm().max(1e-6);
    // Distance along hip->foot to the foot of the knee's perpendicular.
    let along = (a * a - b * b + dist * dist) / (2.0 * dist);
    let up = (a * a - along * along).max(0.0).sqrt();
    // Perpendicular in the sagittal (x-z) plane, pointing forward.
    let mut perp = Vector::new(-dir.z, 0.0, dir.x);
    if perp.x < 0.0 {
        perp = -perp;
    }
    let perp = perp / perp.norm().max(1e-6);
    hip + dir * along + perp * up
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn pedestrian_box_matches_height() {
        let spec =
            PedSpec { height: 1.8, phase: 1.0, stride: 0.4, build: 1.0, backpack: true, top: 0.3, trousers: 0.2 };
        let m = pedestrian(&spec);
        assert!((m.height - 1.8).abs() < 0.05, "{}", m.height);
        assert!(m.width > 0.35 && m.width < 0.9, "{}", m.width);
        assert!(m.length > 0.3 && m.length < 1.3, "{}", m.length);
    }

    #[test]
    fn cyclist_box_is_bike_sized() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..10 {
            let m = cyclist(&CyclistSpec::random(&mut rng));
            assert!(m.height > 1.4 && m.height < 2.1, "{}", m.height);
            assert!(m.length > 1.5 && m.length < 2.2, "{}", m.length);
        }
    }

    #[test]
    fn knee_keeps_segment_lengths() {
        let hip = Point::new(0.0, 0.0, 1.0);
        let foot = Point::new(0.2, 0.0, 0.3);
        let k = solve_knee(hip, foot, 0.44, 0.44);
        assert!(((k - hip).norm() - 0.44).abs() < 1e-4 && ((foot - k).norm() - 0.44).abs() < 1e-4);
        assert!(k.x > 0.1);
    }
}
