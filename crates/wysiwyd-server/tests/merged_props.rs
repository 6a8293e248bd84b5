//! The merged cloud a response carries is the request's points, bit for
//! bit, followed by the virtual points (proptest): decode the request's
//! packed bytes, merge, encode as the response does, and compare bytes.

use proptest::prelude::*;
use wysiwyd_core::config::Limits;
use wysiwyd_core::frame::Point;
use wysiwyd_core::geometry::kitti::points_to_bytes;
use wysiwyd_core::pipeline::unproject::merge;
use wysiwyd_server::decode::{decode_points, POINT_BYTES};
use wysiwyd_server::encode::pack_f32;

/// Any finite float32, by its bits: subnormals, -0.0 and the extremes included.
fn finite() -> impl Strategy<Value = f32> {
    any::<u32>().prop_map(f32::from_bits).prop_filter("finite", |v| v.is_finite())
}

fn points(max: usize) -> impl Strategy<Value = Vec<Point>> {
    proptest::collection::vec([finite(), finite(), finite(), finite()], 0..max)
}

proptest! {
    // No failure files in the source tree: a failing case is printed.
    #![proptest_config(ProptestConfig { cases: 128, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn merged_cloud_is_the_originals_then_the_virtual_points(
        original in points(60).prop_filter("a request has points", |p| !p.is_empty()),
        virtual_points in points(60),
    ) {
        let request = points_to_bytes(&original);
        prop_assert_eq!(&pack_f32(&original), &request);
        let decoded = decode_points(&request, &Limits::default()).unwrap();
        let merged = pack_f32(&merge(&decoded, &virtual_points));
        const RECORD: usize = POINT_BYTES + 4;
        prop_assert_eq!(merged.len(), (original.len() + virtual_points.len()) * RECORD);
        let (real, virt) = merged.split_at(original.len() * RECORD);
        for (i, rec) in real.chunks_exact(RECORD).enumerate() {
            prop_assert_eq!(&rec[..POINT_BYTES], &request[i * POINT_BYTES..(i + 1) * POINT_BYTES], "point {}", i);
            prop_assert_eq!(&rec[POINT_BYTES..], &0.0f32.to_le_bytes());
        }
        let virtual_bytes = points_to_bytes(&virtual_points);
        for (j, rec) in virt.chunks_exact(RECORD).enumerate() {
            prop_assert_eq!(&rec[..POINT_BYTES], &virtual_bytes[j * POINT_BYTES..(j + 1) * POINT_BYTES], "virtual {}", j);
            prop_assert_eq!(&rec[POINT_BYTES..], &1.0f32.to_le_bytes());
        }
    }
}
