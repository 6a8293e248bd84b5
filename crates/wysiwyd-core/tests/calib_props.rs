//! Projection and unprojection are inverse (proptest): a lidar point in
//! front of the camera, projected to its pixel and unprojected at its depth,
//! comes back within a tolerance relative to that depth, for the real KITTI
//! calibration and random pinhole cameras in random poses.

use proptest::prelude::*;
use wysiwyd_core::geometry::{Calibration, KITTI_P2, KITTI_R0_RECT, KITTI_TR_VELO_TO_CAM, MIN_DEPTH_M};

/// Rotation from yaw, pitch, roll (radians), row-major.
fn rotation(yaw: f64, pitch: f64, roll: f64) -> [[f64; 3]; 3] {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sr, cr) = roll.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// A pinhole camera (focal lengths, principal point) looking down lidar +x
/// after a random small rotation and offset, as a car's camera would.
fn generic() -> impl Strategy<Value = Calibration> {
    (
        50.0f64..2000.0,
        50.0f64..2000.0,
        0.0f64..2000.0,
        0.0f64..1000.0,
        [-0.3f64..0.3, -0.3f64..0.3, -0.3f64..0.3],
        [-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0],
    )
        .prop_map(|(fx, fy, cx, cy, [yaw, pitch, roll], t)| {
            let k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0];
            // Lidar axes (x forward, y left, z up) to camera axes (x right, y down, z forward), then the pose.
            let axes = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]];
            let r = rotation(yaw, pitch, roll);
            let row = |i: usize| -> [f64; 4] {
                let x = |j: usize| r[i].iter().zip(&axes).map(|(a, axis)| a * axis[j]).sum();
                [x(0), x(1), x(2), t[i]]
            };
            let m: Vec<f64> = [row(0), row(1), row(2), [0.0, 0.0, 0.0, 1.0]].concat();
            Calibration::generic(&k, &m).unwrap()
        })
}

fn calibration() -> impl Strategy<Value = Calibration> {
    prop_oneof![Just(Calibration::kitti(&KITTI_P2, &KITTI_R0_RECT, &KITTI_TR_VELO_TO_CAM).unwrap()), generic()]
}

proptest! {
    // No failure files in the source tree: a failing case is printed.
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn pixel_to_lidar_undoes_camera_to_pixel(
        calib in calibration(),
        p in [0.0f32..80.0, -40.0f32..40.0, -3.0f32..3.0],
    ) {
        let cam = calib.lidar_to_camera(p);
        prop_assume!(cam[2] >= MIN_DEPTH_M);
        let (u, v) = calib.camera_to_pixel(cam).unwrap();
        let back = calib.pixel_to_lidar(u, v, cam[2]);
        // f64 all the way: the error grows with depth (and the focal length's
        // conditioning), never near a centimetre.
        let tolerance = 1e-9 * (1.0 + cam[2]);
        for k in 0..3 {
            prop_assert!((back[k] - f64::from(p[k])).abs() <= tolerance, "{:?} -> ({}, {}) -> {:?}", p, u, v, back);
        }
        // And the camera frame's depth is what unprojection was given.
        let again = calib.lidar_to_camera([back[0] as f32, back[1] as f32, back[2] as f32]);
        prop_assert!((again[2] - cam[2]).abs() <= 1e-4 * (1.0 + cam[2]));
    }
}
