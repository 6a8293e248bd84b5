//! Core [`FrameResult`] -> `proto::DensifyResponse`, timing itself.
//!
//! Point arrays go out as packed little-endian float32 (N x 4, merged
//! N x 5), the same layout requests use, so clients can hand the bytes
//! straight to numpy or write them as a KITTI `.bin`.

use crate::proto;
use crate::proto_map::{method_to_proto, timings_to_proto};
use std::time::Instant;
use wysiwyd_core::frame::{FrameResult, InstanceResult, StageTimings};

/// Packed little-endian float32, row after row.
pub fn pack_f32<const N: usize>(rows: &[[f32; N]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(rows.len() * N * 4);
    for row in rows {
        for v in row {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

fn count(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

fn instance_to_proto(r: InstanceResult) -> proto::InstanceResult {
    proto::InstanceResult {
        id: r.id,
        class_name: r.class_name,
        method: method_to_proto(r.method) as i32,
        fallback_reason: r.fallback_reason.unwrap_or_default(),
        virtual_count: count(r.virtual_points.len()),
        virtual_points: pack_f32(&r.virtual_points),
        kept_points: pack_f32(&r.kept_points),
        kept_count: count(r.kept_count),
        frustum_count: count(r.frustum_count),
        confidence: r.confidence.map(|c| c.score),
        abstained: r.abstained,
        edge_trimmed_count: count(r.edge_trimmed),
        released_count: count(r.released),
    }
}

fn micros(from: Instant, to: Instant) -> u64 {
    u64::try_from(to.saturating_duration_since(from).as_micros()).unwrap_or(u64::MAX)
}

/// Encodes `result`; sets `encode_us` (this function's own time) and
/// `total_us` (from `received` to the end of encoding). Returns the
/// response and the final timings, for metrics and the frame's span.
///
/// The transport's last serialisation (protobuf or JSON bytes on the wire)
/// happens after this and is not in `encode_us`: the timings travel inside
/// that very message.
pub fn encode_response(
    result: FrameResult,
    contract: &str,
    received: Instant,
) -> (proto::DensifyResponse, StageTimings) {
    let start = Instant::now();
    let FrameResult { frame_id, instances, merged, mut timings } = result;
    let mut resp = proto::DensifyResponse {
        frame_id,
        instances: instances.into_iter().map(instance_to_proto).collect(),
        merged_points: merged.as_deref().map(pack_f32).unwrap_or_default(),
        timings: None,
        contract: contract.to_string(),
    };
    timings.encode_us = micros(start, Instant::now());
    timings.close(received);
    resp.timings = Some(timings_to_proto(&timings));
    (resp, timings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wysiwyd_core::frame::Method;

    #[test]
    fn packs_little_endian_rows() {
        let b = pack_f32(&[[1.0f32, -2.0], [0.5, 3.0]]);
        assert_eq!(b.len(), 16);
        assert_eq!(&b[0..4], &1.0f32.to_le_bytes());
        assert_eq!(&b[4..8], &(-2.0f32).to_le_bytes());
        assert_eq!(&b[12..16], &3.0f32.to_le_bytes());
    }

    #[test]
    fn encodes_instances_merged_and_timings() {
        let received = Instant::now();
        let result = FrameResult {
            frame_id: "000008".into(),
            instances: vec![InstanceResult {
                id: 7,
                class_name: "Car".into(),
                method: Method::Nearest,
                fallback_reason: Some("too few kept points".into()),
                virtual_points: vec![[1.0, 2.0, 3.0, 0.0]; 3],
                kept_points: vec![],
                kept_count: 5,
                frustum_count: 9,
                confidence: Some(wysiwyd_core::frame::Confidence::of([2.0; 5], 5)),
                abstained: false,
                edge_trimmed: 4,
                released: 2,
            }],
            merged: Some(vec![[0.0, 0.0, 0.0, 0.0, 1.0]; 2]),
            timings: StageTimings { decode_us: 11, frustum_us: 22, ..Default::default() },
        };
        let (resp, t) = encode_response(result, "wysiwyd-v1 (ifst, mdcnet)", received);
        assert_eq!(resp.frame_id, "000008");
        assert_eq!(resp.contract, "wysiwyd-v1 (ifst, mdcnet)");
        let i = &resp.instances[0];
        assert_eq!((i.id, i.virtual_count, i.kept_count, i.frustum_count, i.edge_trimmed_count), (7, 3, 5, 9, 4));
        assert!(i.confidence.is_some_and(|c| c > 0.70 && c < 0.73) && !i.abstained, "{:?}", i.confidence);
        assert_eq!(i.released_count, 2);
        assert_eq!(i.virtual_points.len(), 3 * 16);
        assert_eq!(i.method, proto::Method::Nearest as i32);
        assert_eq!(i.fallback_reason, "too few kept points");
        assert_eq!(resp.merged_points.len(), 2 * 20);
        let pt = resp.timings.unwrap_or_default();
        assert_eq!((pt.decode_us, pt.frustum_us), (11, 22));
        assert_eq!(pt.total_us, t.total_us);
        assert!(t.total_us >= t.encode_us);
    }
}
