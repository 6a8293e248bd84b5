//! Work budgets: what a request will cost, estimated from its sizes before
//! the stages allocate anything in proportion to it, so a hostile request
//! (400,000 identical points under 64 full-width masks, or every pixel of
//! 64 masks with the merged cloud) is refused with the field to change and
//! the estimate, instead of being computed and refused afterwards.
//!
//! Two checks: [`check_request`] at decode (frustum work, the virtual
//! points and merged cloud the options ask for), and [`check_kept`] once
//! the frustums are known (the kept points are a subset of them), before
//! any later stage runs.

use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::masks::Mask;

/// Wire bytes per point: float32 x, y, z, intensity.
const POINT_BYTES: u64 = 16;
/// Wire bytes per merged point: x, y, z, intensity, real/virtual flag.
const MERGED_BYTES: u64 = 20;

/// Frustum-stage work of a frame of `points` points and `instances` masks:
/// every point is tested against every mask, and each frustum may hold
/// every point (identical points all inside every mask).
pub fn frustum_work(points: usize, instances: usize) -> u64 {
    (points as u64).saturating_mul(instances as u64)
}

/// Refuses a frame whose frustum work is above `max_work`, before its points
/// are decoded (`points` and `instances` are counts read off the request).
pub fn check_work(points: usize, instances: usize, max_work: u64) -> Result<()> {
    let work = frustum_work(points, instances);
    if work > max_work {
        return Err(Error::invalid(
            "instances",
            format!(
                "{points} points x {instances} instances = {work} point tests of frustum work is above the limit \
                 of {max_work} (limits.max_work); send fewer points or fewer instances per request"
            ),
        )
        .with_reason("WORK_OVER_BUDGET"));
    }
    Ok(())
}

/// Most virtual points one instance can get: one per vertex of its lattice
/// of at most `lattice_cap` vertices (stride 0; the server's
/// `Caps::mdc_vertices`), or one per mask pixel on the stride-k lattice of
/// its box.
pub fn max_virtual_points(mask: &Mask, pixel_stride: u32, lattice_cap: usize) -> u64 {
    let pixels = mask.pixel_count() as u64;
    if pixel_stride == 0 {
        return pixels.min(lattice_cap as u64);
    }
    let k = pixel_stride;
    pixels.min(u64::from(mask.width.div_ceil(k)) * u64::from(mask.height.div_ceil(k)))
}

/// The response a frame asks for, in bytes, before the kept points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResponseEstimate {
    pub virtual_points: u64,
    pub virtual_bytes: u64,
    pub merged_bytes: u64,
}

impl ResponseEstimate {
    /// For a server whose lattices hold at most `lattice_cap` vertices.
    pub fn of(frame: &Frame, lattice_cap: usize) -> Self {
        let o = &frame.options;
        let virtual_points: u64 =
            frame.instances.iter().map(|i| max_virtual_points(&i.mask, o.pixel_stride, lattice_cap)).sum();
        let merged_points = (frame.points.len() as u64).saturating_add(virtual_points);
        ResponseEstimate {
            virtual_points,
            virtual_bytes: virtual_points.saturating_mul(POINT_BYTES),
            merged_bytes: if o.return_merged { merged_points.saturating_mul(MERGED_BYTES) } else { 0 },
        }
    }

    pub fn bytes(&self) -> u64 {
        self.virtual_bytes.saturating_add(self.merged_bytes)
    }
}

fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / f64::from(1 << 20))
}

/// Refuses a decoded frame whose virtual points (from `pixel_stride`) and
/// merged cloud would be above `max_response_bytes`, naming the option
/// that weighs most. `lattice_cap` as in [`ResponseEstimate::of`].
pub fn check_request(frame: &Frame, max_response_bytes: u64, lattice_cap: usize) -> Result<ResponseEstimate> {
    let e = ResponseEstimate::of(frame, lattice_cap);
    if e.bytes() <= max_response_bytes {
        return Ok(e);
    }
    let stride = frame.options.pixel_stride;
    let (field, fix) = if e.merged_bytes > e.virtual_bytes {
        ("options.return_merged", "drop return_merged (the client has the original points) or raise pixel_stride")
    } else {
        ("options.pixel_stride", "raise pixel_stride (0 = one point per lattice vertex) or send fewer masks")
    };
    Err(Error::invalid(
        field,
        format!(
            "the response would be about {} ({} virtual points at pixel_stride {stride}{}), above the limit of {} \
             (limits.max_response_bytes); {fix}",
            mib(e.bytes()),
            e.virtual_points,
            if e.merged_bytes > 0 { ", with the merged cloud" } else { "" },
            mib(max_response_bytes),
        ),
    )
    .with_reason("RESPONSE_OVER_BUDGET"))
}

/// With `return_kept`, refuses a frame whose kept points (at most its
/// frustum points, known after the frustum stage) would take the response
/// above `max_response_bytes`. `before_kept` is [`check_request`]'s estimate.
pub fn check_kept(frustum_points: u64, before_kept: u64, max_response_bytes: u64) -> Result<()> {
    let kept_bytes = frustum_points.saturating_mul(POINT_BYTES);
    let total = before_kept.saturating_add(kept_bytes);
    if total <= max_response_bytes {
        return Ok(());
    }
    Err(Error::invalid(
        "options.return_kept",
        format!(
            "the masks' frustums hold {frustum_points} lidar points: returning the kept ones could make the \
             response {}, above the limit of {} (limits.max_response_bytes); drop return_kept or send fewer \
             or smaller masks",
            mib(total),
            mib(max_response_bytes),
        ),
    )
    .with_reason("RESPONSE_OVER_BUDGET"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(w: u32, h: u32) -> Mask {
        Mask { x0: 3, y0: 4, width: w, height: h, bits: vec![true; (w * h) as usize] }
    }

    #[test]
    fn virtual_points_follow_the_stride() {
        let m = rect(100, 50);
        assert_eq!(max_virtual_points(&m, 0, 256), 256);
        assert_eq!(max_virtual_points(&m, 0, 512), 512, "a server with a larger lattice cap");
        assert_eq!(max_virtual_points(&m, 1, 256), 5000);
        assert_eq!(max_virtual_points(&m, 3, 256), 34 * 17);
        // A small mask has fewer vertices than the lattice's cap.
        assert_eq!(max_virtual_points(&rect(4, 4), 0, 256), 16);
    }

    #[test]
    fn work_names_the_counts_and_the_limit() {
        check_work(127_091, 64, 16_000_000).unwrap();
        let e = check_work(400_000, 64, 16_000_000).unwrap_err();
        assert_eq!((e.field.as_str(), e.reason()), ("instances", "WORK_OVER_BUDGET"));
        assert!(e.message.contains("25600000") && e.message.contains("limits.max_work"), "{e}");
    }

    #[test]
    fn kept_points_are_bounded_by_the_frustums() {
        check_kept(1_000, 0, 16_000).unwrap();
        let e = check_kept(1_001, 0, 16_000).unwrap_err();
        assert_eq!(e.field, "options.return_kept");
        assert!(check_kept(900, 2_000, 16_000).is_err());
    }
}
