//! The one canonical reference frame the project quotes timings on. Its
//! layout is the table below, fixed forever (change it and every quoted
//! number changes meaning); the few details not in the table (facade
//! pilasters, tree crowns, the van's dimensions) come from ChaCha8 seeded
//! with [`REFERENCE_DETAIL_SEED`], and the lidar and mask noise from the
//! frame seed [`REFERENCE_FRAME_SEED`].
//!
//! Scene (world frame: x forward, y left, metres; the sensor at the origin, 1.73 m up):
//! - ground: 1 % uphill along x, a 0.2 m bump at (35, -12) (sigma 8 m), a 2 cm ripple;
//! - a straight road: ego lane y in [-1.75, 1.75], two oncoming lanes up to
//!   y = 8.75, parking strips y in [-4, -1.75] and [8.75, 11], 0.13 m curbs,
//!   sidewalks y in [-7, -4] and [11, 14]; facades at y = -7.05 and y = 14.05
//!   with gaps, trees, poles, a sign and bins;
//! - 13 objects (the frame's instances are those with >= 25 visible pixels):
//!
//! | # | class | x, y (m) | heading | notes |
//! |---|---|---|---|---|
//! | 1 | Car (sedan 4.6 x 1.8 x 1.45) | 14.0, 0.2 | ahead | leads the ego lane |
//! | 2 | Car (hatchback 4.0 x 1.75 x 1.5) | 32.0, -0.3 | ahead | behind car 1 |
//! | 3 | Car (SUV 4.7 x 1.9 x 1.7) | 22.0, 3.6 | oncoming | |
//! | 4 | Van | 45.0, 3.4 | oncoming | |
//! | 5 | Car (sedan 4.5 x 1.8 x 1.44) | 9.0, -2.9 | parked | near, right |
//! | 6 | Car (wagon 4.7 x 1.8 x 1.5) | 15.2, -2.9 | parked | behind car 5 |
//! | 7 | Car (hatchback 3.9 x 1.7 x 1.5) | 21.5, -3.0 | parked, reversed | |
//! | 8 | Car (sedan 4.8 x 1.82 x 1.46) | 27.0, 9.9 | parked, left | |
//! | 9 | Car (SUV 4.6 x 1.88 x 1.75) | 58.0, 0.5 | ahead | far |
//! | 10 | Pedestrian 1.78 m, walking | 12.0, -5.0 | along the road | behind the parked cars |
//! | 11 | Pedestrian 1.66 m, standing | 19.0, 12.0 | facing back | left sidewalk |
//! | 12 | Pedestrian 1.83 m, walking | 26.0, 6.0 | crossing right to left | |
//! | 13 | Cyclist 1.75 m | 18.5, -1.3 | ahead | between lane and parking |
//!
//! plus two cars behind the sensor (not in the camera, so never instances).
//!
//! Resulting frame (generator `wysiwyd-synth/1`): 127,091 lidar points and
//! 13 instances, nearest first: car 5 (8.7 m), pedestrian 10 (11.7 m,
//! occlusion 2), car 1, car 6 (occlusion 1), the cyclist, pedestrian 11,
//! car 7 (occlusion 2), car 3, pedestrian 12 (occlusion 1), car 8, car 2
//! (occlusion 2), the van (occlusion 1) and car 9 (57.7 m, occlusion 2); three
//! noisy masks bleed and one misses a part. `tests/synth.rs` checks these
//! counts stay in range.

use super::clutter;
use super::frame::{assemble, FrameOptions, SynthFrame};
use super::layout::{sidewalk_slab, Bump, GroundSpec, Kind, Layout, Placement};
use super::parts::Model;
use super::people::{cyclist, pedestrian, CyclistSpec, PedSpec};
use super::scene::ObjectClass;
use super::seeds::Split;
use super::vehicles::{car, van, CarSpec, CarStyle};
use parry3d::math::Real;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f32::consts::{FRAC_PI_2, PI};

pub const REFERENCE_FRAME_SEED: u64 = 0x5EED_0000_0000_0001;
pub const REFERENCE_DETAIL_SEED: u64 = 0x5EED_0000_0000_0002;

/// The reference frame (id `000000`, split `val`).
pub fn reference_frame() -> SynthFrame {
    reference_frame_with(&FrameOptions::default())
}

pub fn reference_frame_with(opts: &FrameOptions) -> SynthFrame {
    assemble(&reference_layout(), REFERENCE_FRAME_SEED, 0, Split::Val, opts)
}

fn put(model: Model, x: Real, y: Real, yaw: Real, lift: Real, kind: Kind) -> Placement {
    Placement { model, x, y, yaw, lift, tilt: false, kind }
}

fn sedan(style: CarStyle, length: Real, width: Real, height: Real, paint: Real) -> Model {
    car(&CarSpec { style, length, width, height, paint })
}

pub fn reference_layout() -> Layout {
    let mut rng = ChaCha8Rng::seed_from_u64(REFERENCE_DETAIL_SEED);
    let ground = GroundSpec {
        slope_x: 0.01,
        slope_y: 0.0,
        bumps: vec![Bump { x: 35.0, y: -12.0, amplitude: 0.2, sigma: 8.0 }],
        ripple: (0.02, 12.0, 15.0, 0.5),
    };
    let curb = 0.13;
    let mut p = Vec::new();
    // Sidewalks.
    let mut s = -110.0;
    while s < 125.0 {
        let mut slab = put(sidewalk_slab(4.0, 3.0, curb), s + 2.0, -5.5, 0.0, 0.0, Kind::Clutter);
        slab.tilt = true;
        p.push(slab.clone());
        slab.y = 12.5;
        p.push(slab);
        s += 4.0;
    }
    // Facades: (x from, x to, height). Right side faces +y (yaw 0), left side faces -y (yaw pi).
    let right: [(Real, Real, Real); 6] = [
        (-60.0, -30.0, 9.0),
        (-26.0, -5.0, 14.0),
        (-2.0, 20.0, 11.0),
        (24.0, 50.0, 18.0),
        (53.0, 80.0, 7.0),
        (85.0, 120.0, 12.0),
    ];
    for (x0, x1, h) in right {
        let m = clutter::building(&mut rng, x1 - x0, 12.0, h);
        p.push(put(m, (x0 + x1) / 2.0, -7.05, 0.0, 0.0, Kind::Clutter));
    }
    let left: [(Real, Real, Real); 5] =
        [(-60.0, -20.0, 10.0), (-15.0, 10.0, 16.0), (14.0, 40.0, 8.0), (46.0, 70.0, 21.0), (75.0, 110.0, 13.0)];
    for (x0, x1, h) in left {
        let m = clutter::building(&mut rng, x1 - x0, 12.0, h);
        p.push(put(m, (x0 + x1) / 2.0, 14.05, PI, 0.0, Kind::Clutter));
    }
    // Street furniture.
    for x in [5.0, 20.0, 35.0, 50.0] {
        p.push(put(clutter::tree(&mut rng), x, 11.6, 0.0, curb, Kind::Clutter));
    }
    for x in [6.0, 30.0, 55.0] {
        p.push(put(clutter::pole(&mut rng), x, -4.4, 0.0, curb, Kind::Clutter));
    }
    p.push(put(clutter::sign(&mut rng), 40.0, -4.4, 0.0, curb, Kind::Clutter));
    for (x, y) in [(11.0, -6.3), (33.0, 12.6)] {
        p.push(put(clutter::street_furniture(&mut rng), x, y, 0.0, curb, Kind::Clutter));
    }
    // The objects of the table above, in its order.
    let carc = Kind::Object(ObjectClass::Car);
    p.push(put(sedan(CarStyle::Sedan, 4.6, 1.8, 1.45, 0.35), 14.0, 0.2, 0.0, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Hatchback, 4.0, 1.75, 1.5, 0.15), 32.0, -0.3, 0.02, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Suv, 4.7, 1.9, 1.7, 0.5), 22.0, 3.6, PI, 0.0, carc.clone()));
    p.push(put(van(&mut rng), 45.0, 3.4, PI + 0.03, 0.0, Kind::Object(ObjectClass::Van)));
    p.push(put(sedan(CarStyle::Sedan, 4.5, 1.8, 1.44, 0.1), 9.0, -2.9, 0.03, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Wagon, 4.7, 1.8, 1.5, 0.45), 15.2, -2.9, -0.02, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Hatchback, 3.9, 1.7, 1.5, 0.25), 21.5, -3.0, PI, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Sedan, 4.8, 1.82, 1.46, 0.55), 27.0, 9.9, 0.0, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Suv, 4.6, 1.88, 1.75, 0.3), 58.0, 0.5, 0.0, 0.0, carc.clone()));
    let ped = Kind::Object(ObjectClass::Pedestrian);
    let walker =
        PedSpec { height: 1.78, phase: 1.2, stride: 0.38, build: 1.0, backpack: true, top: 0.3, trousers: 0.15 };
    p.push(put(pedestrian(&walker), 12.0, -5.0, 0.1, curb, ped.clone()));
    let stander =
        PedSpec { height: 1.66, phase: 0.0, stride: 0.02, build: 0.9, backpack: false, top: 0.5, trousers: 0.2 };
    p.push(put(pedestrian(&stander), 19.0, 12.0, PI, curb, ped.clone()));
    let crosser =
        PedSpec { height: 1.83, phase: 4.0, stride: 0.42, build: 1.1, backpack: false, top: 0.12, trousers: 0.1 };
    p.push(put(pedestrian(&crosser), 26.0, 6.0, FRAC_PI_2, 0.0, ped));
    let rider = CyclistSpec {
        height: 1.75,
        crank: 0.7,
        lean: 0.6,
        frame: 0.4,
        top: 0.45,
        trousers: 0.1,
        wheel_radius: 0.34,
        wheelbase: 1.04,
    };
    p.push(put(cyclist(&rider), 18.5, -1.3, 0.05, 0.0, Kind::Object(ObjectClass::Cyclist)));
    // Behind the sensor.
    p.push(put(sedan(CarStyle::Sedan, 4.5, 1.8, 1.45, 0.3), -12.0, 0.3, 0.0, 0.0, carc.clone()));
    p.push(put(sedan(CarStyle::Suv, 4.6, 1.9, 1.7, 0.2), -25.0, 3.5, PI, 0.0, carc));
    Layout { ground, placements: p }
}
