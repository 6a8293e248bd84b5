//! Where things stand: a ground height function, a road with lanes, curbs
//! and sidewalks, facades, street furniture, and the objects, placed without
//! overlapping footprints. A [`Layout`] is plain data; [`Layout::build`]
//! turns it into a ray-castable [`Scene`].

use super::clutter;
use super::parts::Model;
use super::people::{cyclist, pedestrian, CyclistSpec, PedSpec};
use super::scene::{Ground, Material, ObjectBox, ObjectClass, Owner, Part, Scene, SceneObject};
use super::vehicles::{car, truck, van, CarSpec};
use parry3d::math::{Isometry, Point, Real, Translation, Vector};
use parry3d::na::UnitQuaternion;
use rand::Rng;

/// Half the side of the square of ground that is modelled (the lidar reaches 120 m).
pub const GROUND_HALF_EXTENT_M: Real = 130.0;
pub const GROUND_CELL_M: Real = 1.0;

/// A Gaussian bump (or dip) of the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bump {
    pub x: Real,
    pub y: Real,
    pub amplitude: Real,
    pub sigma: Real,
}

/// The ground height function: a plane, bumps and a gentle ripple, shifted
/// so that the ground under the sensor is at z = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundSpec {
    pub slope_x: Real,
    pub slope_y: Real,
    pub bumps: Vec<Bump>,
    /// (amplitude, wavelength along x, wavelength along y, phase)
    pub ripple: (Real, Real, Real, Real),
}

impl GroundSpec {
    pub fn flat() -> GroundSpec {
        GroundSpec { slope_x: 0.0, slope_y: 0.0, bumps: vec![], ripple: (0.0, 1.0, 1.0, 0.0) }
    }

    fn raw(&self, x: Real, y: Real) -> Real {
        let mut h = self.slope_x * x + self.slope_y * y;
        for b in &self.bumps {
            let d2 = (x - b.x).powi(2) + (y - b.y).powi(2);
            h += b.amplitude * (-d2 / (2.0 * b.sigma * b.sigma)).exp();
        }
        let (a, lx, ly, ph) = self.ripple;
        h + a * (std::f32::consts::TAU * x / lx.max(1.0) + ph).sin() * (std::f32::consts::TAU * y / ly.max(1.0)).cos()
    }

    pub fn height(&self, x: Real, y: Real) -> Real {
        self.raw(x, y) - self.raw(0.0, 0.0)
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Kind {
    Object(ObjectClass),
    Clutter,
}

/// One model standing on the ground at `(x, y)`, turned by `yaw`, raised by
/// `lift` (a curb), optionally tilted to the local ground slope (slabs).
#[derive(Clone)]
pub struct Placement {
    pub model: Model,
    pub x: Real,
    pub y: Real,
    pub yaw: Real,
    pub lift: Real,
    pub tilt: bool,
    pub kind: Kind,
}

#[derive(Clone)]
pub struct Layout {
    pub ground: GroundSpec,
    pub placements: Vec<Placement>,
}

impl Layout {
    pub fn build(&self) -> Scene {
        let spec = &self.ground;
        let ground = Ground::new(GROUND_HALF_EXTENT_M, GROUND_CELL_M, Material::ASPHALT, |x, y| spec.height(x, y));
        let mut parts = Vec::new();
        let mut objects = Vec::new();
        let mut clutter_index = 0u32;
        for pl in &self.placements {
            let (s, c) = pl.yaw.sin_cos();
            let m = &pl.model;
            // Objects stand on the mean ground height under their footprint;
            // clutter (long facades on a slope) sinks to the lowest so it never floats.
            let centre = ground.height_at(pl.x, pl.y);
            let (hl, hw) = (m.length / 2.0, m.width / 2.0);
            let (mut sum, mut low) = (centre, centre);
            for (dx, dy) in [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)] {
                let h = ground.height_at(pl.x + c * dx - s * dy, pl.y + s * dx + c * dy);
                sum += h;
                low = low.min(h);
            }
            let base = pl.lift
                + match (&pl.kind, pl.tilt) {
                    (_, true) => centre,
                    (Kind::Object(_), false) => sum / 5.0,
                    (Kind::Clutter, false) => low,
                };
            let yaw = UnitQuaternion::from_axis_angle(&Vector::z_axis(), pl.yaw);
            let rotation = if pl.tilt {
                let e = 0.5;
                let gx = (ground.height_at(pl.x + e, pl.y) - ground.height_at(pl.x - e, pl.y)) / (2.0 * e);
                let gy = (ground.height_at(pl.x, pl.y + e) - ground.height_at(pl.x, pl.y - e)) / (2.0 * e);
                let n = Vector::new(-gx, -gy, 1.0).normalize();
                UnitQuaternion::rotation_between(&Vector::z(), &n).unwrap_or_else(UnitQuaternion::identity) * yaw
            } else {
                yaw
            };
            let pose = Isometry::from_parts(Translation::new(pl.x, pl.y, base), rotation);
            let owner = match &pl.kind {
                Kind::Object(_) => Owner::Object(objects.len() as u32),
                Kind::Clutter => {
                    clutter_index += 1;
                    Owner::Background(clutter_index - 1)
                }
            };
            let start = parts.len();
            for p in &m.parts {
                parts.push(Part { pose: pose * p.pose, shape: p.shape.clone(), owner, material: p.material });
            }
            if let Kind::Object(class) = &pl.kind {
                let bbox = ObjectBox {
                    bottom: Point::new(pl.x, pl.y, base),
                    yaw: pl.yaw,
                    length: m.length,
                    width: m.width,
                    height: m.height,
                };
                objects.push(SceneObject { class: class.clone(), bbox, parts: start..parts.len(), labelled: true });
            }
        }
        Scene::new(ground, parts, objects)
    }
}

/// A piece of sidewalk whose top is `curb` above the road; it reaches 0.4 m
/// below the road so slopes never open a gap under it.
pub fn sidewalk_slab(length: Real, width: Real, curb: Real) -> Model {
    let mut m = Model::new();
    let depth = 0.4;
    m.cuboid(
        Point::new(0.0, 0.0, (curb - depth) / 2.0),
        Vector::new(length / 2.0 + 0.02, width / 2.0, (curb + depth) / 2.0),
        Material::CONCRETE,
    );
    m.length = length;
    m.width = width;
    m
}

/// A 2D oriented footprint for overlap tests.
#[derive(Clone, Copy, Debug)]
struct Footprint {
    x: Real,
    y: Real,
    yaw: Real,
    hl: Real,
    hw: Real,
}

impl Footprint {
    fn axes(&self) -> [(Real, Real); 2] {
        let (s, c) = self.yaw.sin_cos();
        [(c, s), (-s, c)]
    }
    fn radius_on(&self, a: (Real, Real)) -> Real {
        let [u, v] = self.axes();
        self.hl * (u.0 * a.0 + u.1 * a.1).abs() + self.hw * (v.0 * a.0 + v.1 * a.1).abs()
    }
    /// Separating-axis test between two rectangles.
    fn overlaps(&self, o: &Footprint) -> bool {
        let d = (o.x - self.x, o.y - self.y);
        self.axes().into_iter().chain(o.axes()).all(|a| {
            let dist = (d.0 * a.0 + d.1 * a.1).abs();
            dist <= self.radius_on(a) + o.radius_on(a)
        })
    }
}

/// The road: a gently curving centre line `y = offset + curvature * x^2 / 2`.
#[derive(Clone, Copy, Debug)]
struct Road {
    offset: Real,
    curvature: Real,
    /// Half width of the driving lanes plus parking strips.
    half_width: Real,
    lanes: usize,
    lane_width: Real,
    parking: Real,
    sidewalk: Real,
    curb: Real,
}

impl Road {
    fn center(&self, s: Real) -> Real {
        self.offset + 0.5 * self.curvature * s * s
    }
    fn heading(&self, s: Real) -> Real {
        (self.curvature * s).atan()
    }
    /// World point at arc position `s` and signed lateral offset `d` (left positive).
    fn at(&self, s: Real, d: Real) -> (Real, Real, Real) {
        let th = self.heading(s);
        (s - d * th.sin(), self.center(s) + d * th.cos(), th)
    }
    /// Lateral offset of lane `k`'s centre (lane 0 is the rightmost).
    fn lane(&self, k: usize) -> Real {
        -self.half_width + self.parking + (k as Real + 0.5) * self.lane_width
    }
}

struct Builder<'a, R: Rng> {
    rng: &'a mut R,
    placements: Vec<Placement>,
    taken: Vec<Footprint>,
}

impl<R: Rng> Builder<'_, R> {
    /// Places the model unless its footprint (plus `margin`) hits one already taken.
    fn place(&mut self, model: Model, (x, y, yaw): (Real, Real, Real), lift: Real, kind: Kind, margin: Real) -> bool {
        let fp = Footprint { x, y, yaw, hl: model.length / 2.0 + margin, hw: model.width / 2.0 + margin };
        if self.taken.iter().any(|t| t.overlaps(&fp)) {
            return false;
        }
        self.taken.push(Footprint { hl: model.length / 2.0, hw: model.width / 2.0, ..fp });
        self.placements.push(Placement { model, x, y, yaw, lift, tilt: false, kind });
        true
    }

    /// Places without claiming ground (sidewalk slabs), tilted to the slope.
    fn slab(&mut self, model: Model, x: Real, y: Real, yaw: Real) {
        self.placements.push(Placement { model, x, y, yaw, lift: 0.0, tilt: true, kind: Kind::Clutter });
    }
}

/// Model for a vehicle of a random class.
fn random_vehicle(rng: &mut impl Rng) -> (Model, ObjectClass) {
    match rng.random_range(0..100) {
        0..=79 => (car(&CarSpec::random(rng)), ObjectClass::Car),
        80..=91 => (van(rng), ObjectClass::Van),
        _ => (truck(rng), ObjectClass::Truck),
    }
}

/// A random street scene in front of (and around) the sensor.
pub fn random_layout(rng: &mut impl Rng) -> Layout {
    let mut bumps = Vec::new();
    for _ in 0..rng.random_range(3..9) {
        bumps.push(Bump {
            x: rng.random_range(-100.0..120.0),
            y: rng.random_range(-80.0..80.0),
            amplitude: rng.random_range(-0.5..0.5),
            sigma: rng.random_range(4.0..18.0),
        });
    }
    let ground = GroundSpec {
        slope_x: rng.random_range(-0.03..0.03),
        slope_y: rng.random_range(-0.015..0.015),
        bumps,
        ripple: (
            rng.random_range(0.0..0.04),
            rng.random_range(6.0..20.0),
            rng.random_range(6.0..20.0),
            rng.random_range(0.0..6.0),
        ),
    };
    let lanes = rng.random_range(2..5usize);
    let lane_width = rng.random_range(3.0..3.7);
    let parking = if rng.random_bool(0.6) { rng.random_range(2.0..2.6) } else { 0.0 };
    let half_width = lanes as Real * lane_width / 2.0 + parking;
    let ego_lane = rng.random_range(0..lanes.div_ceil(2));
    let mut road = Road {
        offset: 0.0,
        curvature: rng.random_range(-0.0025..0.0025),
        half_width,
        lanes,
        lane_width,
        parking,
        sidewalk: rng.random_range(2.0..4.5),
        curb: rng.random_range(0.1..0.16),
    };
    road.offset = -road.lane(ego_lane);
    let mut b = Builder { rng, placements: Vec::new(), taken: Vec::new() };
    // The ego car's own footprint stays free.
    b.taken.push(Footprint { x: 0.0, y: 0.0, yaw: 0.0, hl: 3.5, hw: 1.3 });
    add_street(&mut b, &road);
    add_traffic(&mut b, &road);
    Layout { ground, placements: b.placements }
}

fn add_street<R: Rng>(b: &mut Builder<'_, R>, road: &Road) {
    let piece = 4.0;
    for side in [1.0, -1.0] {
        let d_curb = side * road.half_width;
        // Sidewalk slabs, raised by the curb height.
        let mut s = -110.0;
        while s < 125.0 {
            let (x, y, th) = road.at(s + piece / 2.0, d_curb + side * road.sidewalk / 2.0);
            b.slab(sidewalk_slab(piece, road.sidewalk, road.curb), x, y, th);
            s += piece;
        }
        // Facades behind the sidewalk, with gaps (alleys, yards).
        let mut s = -110.0;
        while s < 125.0 {
            let len = b.rng.random_range(8.0..35.0);
            if b.rng.random_bool(0.8) {
                let setback = if b.rng.random_bool(0.5) { 0.0 } else { b.rng.random_range(0.5..6.0) };
                let depth = b.rng.random_range(8.0..15.0);
                let height = b.rng.random_range(4.0..25.0);
                let d = d_curb + side * (road.sidewalk + setback + 0.05);
                let (x, y, th) = road.at(s + len / 2.0, d);
                let model = clutter::building(b.rng, len, depth, height);
                // The facade faces the road: local +y towards it.
                let yaw = if side > 0.0 { th + std::f32::consts::PI } else { th };
                let (cx, cy) = (x - yaw.sin() * -depth / 2.0, y + yaw.cos() * -depth / 2.0);
                let fp = Footprint { x: cx, y: cy, yaw, hl: len / 2.0, hw: depth / 2.0 };
                b.taken.push(fp);
                b.placements.push(Placement { model, x, y, yaw, lift: 0.0, tilt: false, kind: Kind::Clutter });
                if setback > 1.5 && b.rng.random_bool(0.5) {
                    let (wx, wy, _) = road.at(s + len / 2.0, d_curb + side * (road.sidewalk + 0.3));
                    let w = clutter::wall(b.rng, len);
                    b.place(w, (wx, wy, th), 0.0, Kind::Clutter, 0.0);
                }
            }
            s += len + b.rng.random_range(0.0..12.0);
        }
        // Poles, signs and trees along the curb; furniture on the sidewalk.
        let mut s = b.rng.random_range(-110.0..-90.0);
        while s < 125.0 {
            let (x, y, th) = road.at(s, d_curb + side * 0.45);
            let model = match b.rng.random_range(0..10) {
                0..=4 => clutter::pole(b.rng),
                5..=6 => clutter::sign(b.rng),
                _ => clutter::tree(b.rng),
            };
            let yaw = if side > 0.0 { th + std::f32::consts::PI } else { th };
            // Only the trunk claims ground.
            let mut fp_model = Model::new();
            fp_model.length = 0.4;
            fp_model.width = 0.4;
            if b.place(fp_model, (x, y, yaw), road.curb, Kind::Clutter, 0.1) {
                if let Some(last) = b.placements.last_mut() {
                    last.model = model;
                }
            }
            s += b.rng.random_range(8.0..30.0);
        }
        for _ in 0..b.rng.random_range(3..12) {
            let s = b.rng.random_range(-100.0..120.0);
            let d = d_curb + side * b.rng.random_range(0.8..road.sidewalk.max(1.0));
            let (x, y, th) = road.at(s, d);
            let m = clutter::street_furniture(b.rng);
            b.place(m, (x, y, th), road.curb, Kind::Clutter, 0.1);
        }
    }
}

fn add_traffic<R: Rng>(b: &mut Builder<'_, R>, road: &Road) {
    // Moving vehicles: lanes on the left half drive the other way.
    for k in 0..road.lanes {
        let oncoming = k >= road.lanes.div_ceil(2);
        let mut s = b.rng.random_range(-70.0..-20.0);
        while s < 110.0 {
            let (model, class) = random_vehicle(b.rng);
            let len = model.length;
            s += len / 2.0;
            let d = road.lane(k) + b.rng.random_range(-0.35..0.35);
            let (x, y, th) = road.at(s, d);
            let yaw = th + b.rng.random_range(-0.05..0.05) + if oncoming { std::f32::consts::PI } else { 0.0 };
            if b.rng.random_bool(0.7) {
                b.place(model, (x, y, yaw), 0.0, Kind::Object(class), 0.4);
            }
            s += len / 2.0 + b.rng.random_range(4.0..35.0);
        }
    }
    // Parked cars along the curbs.
    if road.parking > 0.0 {
        for side in [1.0, -1.0] {
            let mut s = b.rng.random_range(-50.0..-30.0);
            while s < 100.0 {
                let (model, class) = match b.rng.random_range(0..10) {
                    0 => (van(b.rng), ObjectClass::Van),
                    _ => (car(&CarSpec::random(b.rng)), ObjectClass::Car),
                };
                let len = model.length;
                s += len / 2.0;
                let d = side * (road.half_width - road.parking / 2.0 + b.rng.random_range(-0.2..0.15));
                let (x, y, th) = road.at(s, d);
                let reverse = b.rng.random_bool(0.2);
                let yaw = th + b.rng.random_range(-0.08..0.08) + if reverse { std::f32::consts::PI } else { 0.0 };
                if b.rng.random_bool(0.75) {
                    b.place(model, (x, y, yaw), 0.0, Kind::Object(class), 0.25);
                }
                s += len / 2.0 + b.rng.random_range(0.6..6.0);
            }
        }
    }
    // Pedestrians: mostly on sidewalks (in twos now and then), some crossing.
    for _ in 0..b.rng.random_range(2..12) {
        let side = if b.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let s = b.rng.random_range(4.0..62.0);
        let d = side * (road.half_width + b.rng.random_range(0.5..road.sidewalk.max(0.8)));
        let (x, y, th) = road.at(s, d);
        let walk_dir = if b.rng.random_bool(0.5) { 0.0 } else { std::f32::consts::PI };
        let yaw = th + walk_dir + b.rng.random_range(-0.4..0.4);
        let group = b.rng.random_bool(0.3);
        let m = pedestrian(&PedSpec::random(b.rng));
        if b.place(m, (x, y, yaw), road.curb, Kind::Object(ObjectClass::Pedestrian), 0.1) && group {
            let (gx, gy) = (x + b.rng.random_range(-1.2..1.2), y + b.rng.random_range(-0.9..0.9));
            let m = pedestrian(&PedSpec::random(b.rng));
            let gyaw = yaw + b.rng.random_range(-0.3..0.3);
            b.place(m, (gx, gy, gyaw), road.curb, Kind::Object(ObjectClass::Pedestrian), 0.05);
        }
    }
    for _ in 0..b.rng.random_range(0..3) {
        let s = b.rng.random_range(6.0..45.0);
        let d = b.rng.random_range(-road.half_width..road.half_width);
        let (x, y, th) = road.at(s, d);
        let yaw = th + std::f32::consts::FRAC_PI_2 * if b.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let m = pedestrian(&PedSpec::random(b.rng));
        let yaw = yaw + b.rng.random_range(-0.3..0.3);
        b.place(m, (x, y, yaw), 0.0, Kind::Object(ObjectClass::Pedestrian), 0.1);
    }
    // Cyclists near the right edge of the road, either way.
    for _ in 0..b.rng.random_range(0..4) {
        let s = b.rng.random_range(5.0..60.0);
        let side = if b.rng.random_bool(0.7) { -1.0 } else { 1.0 };
        let d = side * (road.half_width - road.parking - 0.8);
        let (x, y, th) = road.at(s, d);
        let yaw = th + b.rng.random_range(-0.15..0.15) + if side > 0.0 { std::f32::consts::PI } else { 0.0 };
        let m = cyclist(&CyclistSpec::random(b.rng));
        b.place(m, (x, y, yaw), 0.0, Kind::Object(ObjectClass::Cyclist), 0.2);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn footprints_overlap_only_when_they_touch() {
        let a = Footprint { x: 0.0, y: 0.0, yaw: 0.0, hl: 2.0, hw: 1.0 };
        assert!(a.overlaps(&Footprint { x: 3.9, y: 0.0, yaw: 0.0, hl: 2.0, hw: 1.0 }));
        assert!(!a.overlaps(&Footprint { x: 4.1, y: 0.0, yaw: 0.0, hl: 2.0, hw: 1.0 }));
        // Rotated 45 degrees: the corner reaches 2.83 * 0.5 * sqrt(2)... SAT catches the diagonal gap.
        assert!(!a.overlaps(&Footprint { x: 3.0, y: 2.2, yaw: 0.785, hl: 1.0, hw: 0.2 }));
    }

    #[test]
    fn ground_is_zero_under_the_sensor() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let l = random_layout(&mut rng);
        assert!(l.ground.height(0.0, 0.0).abs() < 1e-6);
        let objects = l.placements.iter().filter(|p| matches!(p.kind, Kind::Object(_))).count();
        assert!(objects >= 5, "{objects}");
    }
}
