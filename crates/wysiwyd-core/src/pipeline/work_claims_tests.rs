//! `FrameWork::keep` with the claim rule, on a frame built by hand: an
//! occluder at 10 m and a far object at 40 m whose mask bleeds 2 px over
//! the occluder, with IFST logits chosen per instance. And the lattice an
//! instance degraded to `nearest` gets, on the same frame.

use super::*;
use crate::frame::{Instance, Point};
use crate::geometry::Calibration;

/// Camera looking down lidar +x: cam = (-y, -z, x); f = 100, c = (50, 40), 100 x 80 image.
fn calib() -> Calibration {
    let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
    let t = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    Calibration::generic(&k, &t).unwrap_or_else(|e| panic!("{e}"))
}

/// Lidar points seen at pixels u in [u0, u1) (every 0.5 px) and v in
/// [30, 50) (every pixel) on a fronto-parallel wall at depth `z`.
fn wall(u0: f32, u1: f32, z: f32) -> Vec<Point> {
    let mut out = Vec::new();
    let mut u = u0;
    while u < u1 {
        for v in 30..50 {
            let (x, y) = ((u + 0.25 - 50.0) * z / 100.0, (v as f32 + 0.5 - 40.0) * z / 100.0);
            out.push([z, -x, -y, 0.0]);
        }
        u += 0.5;
    }
    out
}

fn rect(x0: u32, x1: u32) -> Mask {
    Mask { x0, y0: 25, width: x1 - x0, height: 30, bits: vec![true; ((x1 - x0) * 30) as usize] }
}

/// The occluder's mask covers u 20..60, the far object's 58..75; the
/// occluder's wall ends at u 60, the far object's wall starts at 62.
fn frame() -> Arc<Frame> {
    let mut points = wall(20.0, 60.0, 10.0);
    points.extend(wall(62.0, 75.0, 40.0));
    let inst = |id: u64, mask: Mask| Instance { id, class_name: "Car".into(), score: 1.0, mask };
    Arc::new(Frame {
        frame_id: "claims".into(),
        points,
        calib: calib(),
        image_width: 100,
        image_height: 80,
        instances: vec![inst(1, rect(20, 60)), inst(2, rect(58, 75))],
        options: Default::default(),
    })
}

/// IFST's answer: every scored row kept, at logit `occluder` / `far`.
fn keep(radius: f32, occluder: f32, far: f32) -> FrameWork {
    let mut work = FrameWork::gather(frame(), Caps::DEFAULT);
    let items = work.ifst_inputs(Deadline::NONE).unwrap_or_else(|e| panic!("{e}"));
    let logits: Vec<Vec<f32>> =
        items.iter().map(|(k, item)| vec![if *k == 0 { occluder } else { far }; item.n]).collect();
    let refs: Vec<&[f32]> = logits.iter().map(Vec::as_slice).collect();
    let rule = KeepRule { min_kept: 3, min_confidence: 0.5, claim_radius_m: radius };
    work.keep(&items, &refs, rule);
    work
}

#[test]
fn the_far_instance_leaves_the_occluders_returns_to_it() {
    let off = keep(0.0, 3.0, 1.0);
    let [occ, far] = [&off.instances[0].result, &off.instances[1].result];
    // The far frustum holds 4 occluder columns (u 58-59.5) x 20 rows and its own 26 x 20.
    assert_eq!((occ.kept_count, far.kept_count, far.released), (1600, 600, 0));

    let on = keep(0.3, 3.0, 1.0);
    let [occ, far] = [&on.instances[0].result, &on.instances[1].result];
    assert_eq!((occ.kept_count, occ.released), (1600, 0));
    assert_eq!((far.kept_count, far.released), (520, 80));
    let depths: Vec<f32> =
        on.instances[1].frustum.cam.iter().zip(&on.instances[1].keep).filter(|(_, k)| **k).map(|(c, _)| c[2]).collect();
    assert!(depths.iter().all(|z| (z - 40.0).abs() < 1e-3), "only the far wall is left");
}

#[test]
fn an_instance_surer_of_the_shared_points_keeps_them() {
    // The occluder is less sure of its points than the far instance: nothing moves.
    let w = keep(0.3, 0.5, 1.0);
    assert_eq!((w.instances[1].result.kept_count, w.instances[1].result.released), (600, 0));
}

#[test]
fn an_instance_left_with_nothing_abstains_and_says_where_its_points_went() {
    // Only the bleed: the far object has no returns of its own.
    let mut f = (*frame()).clone();
    f.points.truncate(1600);
    let mut work = FrameWork::gather(Arc::new(f), Caps::DEFAULT);
    let items = work.ifst_inputs(Deadline::NONE).unwrap_or_else(|e| panic!("{e}"));
    let logits: Vec<Vec<f32>> = items.iter().map(|(_, item)| vec![3.0; item.n]).collect();
    let refs: Vec<&[f32]> = logits.iter().map(Vec::as_slice).collect();
    let args = work.keep(&items, &refs, KeepRule { min_kept: 3, min_confidence: 0.5, claim_radius_m: 0.3 });
    assert_eq!(args.len(), 1, "only the occluder goes on to the mesh");
    let far = &work.instances[1].result;
    assert!(far.abstained && far.kept_count == 0 && far.released == 80, "{far:?}");
    let reason = far.fallback_reason.as_deref().unwrap_or_default();
    assert!(reason.contains("80 more lay on the surface of instance 1"), "{reason}");
}

#[test]
fn an_instance_degraded_on_the_floor_gets_the_smaller_lattice() {
    // The occluder's mask has 1,200 pixels: more than either cap.
    let raised = Caps { mdc_vertices: 1024, ..Caps::DEFAULT };
    let mut work = FrameWork::gather(frame(), raised);
    work.degrade(0, "shed".into());
    work.degrade_on(1, "shed".into(), Caps::DEFAULT.mdc_vertices);
    let [at_cap, at_floor] = [&work.instances[0], &work.instances[1]];
    assert!(at_cap.pixels_depth.len() > Caps::DEFAULT.mdc_vertices, "{}", at_cap.pixels_depth.len());
    let n = at_floor.pixels_depth.len();
    assert!(n <= Caps::DEFAULT.mdc_vertices && n > Caps::DEFAULT.mdc_vertices / 4, "{n}");
    assert_eq!(at_floor.result.method, Method::Nearest);
    // A lattice built already is kept: a second degrade does not rebuild it.
    work.degrade_on(0, "again".into(), 64);
    assert!(work.instances[0].pixels_depth.len() > Caps::DEFAULT.mdc_vertices);
}
