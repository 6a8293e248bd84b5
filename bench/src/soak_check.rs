//! What the soak compares and counts: an answer against the single-frame
//! reference of the same input, an error by its code, reason and field,
//! and the server process's RSS and open file descriptors.

use serde::Serialize;
use std::collections::BTreeMap;
use tonic_types::StatusExt as _;
use wysiwyd_proto as proto;

/// Largest difference allowed between a coordinate of a virtual point and
/// the reference's (metres): batching pads an instance into a bucket of
/// another size, which may change the last bits of a float.
pub const TOLERANCE_M: f32 = 1e-3;

/// An error as the client saw it.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Refusal {
    pub code: String,
    pub reason: String,
    pub field: String,
}

impl Refusal {
    pub fn key(&self) -> String {
        format!("{}/{}", self.code, self.reason)
    }

    pub fn of_status(s: &tonic::Status) -> Refusal {
        Refusal {
            code: crate::conn::status_name(s),
            reason: s.get_details_error_info().map(|i| i.reason).unwrap_or_default(),
            field: s
                .get_details_bad_request()
                .and_then(|b| b.field_violations.first().map(|v| v.field.clone()))
                .unwrap_or_default(),
        }
    }

    /// A stream's in-band error (its `status_details` are the unary trailer's bytes).
    pub fn of_frame_error(e: &proto::FrameError) -> Refusal {
        let s = tonic::Status::with_details(tonic::Code::Unknown, "", bytes::Bytes::from(e.status_details.clone()));
        Refusal { code: e.code.clone(), reason: Refusal::of_status(&s).reason, field: e.field.clone() }
    }

    /// Google's JSON error body.
    pub fn of_json(v: &serde_json::Value) -> Refusal {
        let details = v["error"]["details"].as_array().cloned().unwrap_or_default();
        let detail = |ty: &str| details.iter().find(|d| d["@type"] == ty).cloned().unwrap_or_default();
        Refusal {
            code: v["error"]["status"].as_str().unwrap_or("").to_string(),
            reason: detail("type.googleapis.com/google.rpc.ErrorInfo")["reason"].as_str().unwrap_or("").to_string(),
            field: detail("type.googleapis.com/google.rpc.BadRequest")["fieldViolations"][0]["field"]
                .as_str()
                .unwrap_or("")
                .to_string(),
        }
    }
}

fn floats(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// `Ok(largest coordinate difference)` when `got` answers like `want`:
/// the same frame id and instances (id, method, virtual point count), and
/// every virtual point within [`TOLERANCE_M`]; else what differs.
pub fn compare(got: &proto::DensifyResponse, want: &proto::DensifyResponse) -> Result<f32, String> {
    if got.frame_id != want.frame_id {
        return Err(format!("frame id {:?}, expected {:?}", got.frame_id, want.frame_id));
    }
    if got.instances.len() != want.instances.len() {
        return Err(format!("{} instances, expected {}", got.instances.len(), want.instances.len()));
    }
    let mut worst = 0f32;
    for (g, w) in got.instances.iter().zip(&want.instances) {
        if (g.id, g.method, g.virtual_count) != (w.id, w.method, w.virtual_count) {
            return Err(format!(
                "instance {}: (id, method, virtual points) {:?}, expected {:?}",
                w.id,
                (g.id, g.method, g.virtual_count),
                (w.id, w.method, w.virtual_count)
            ));
        }
        let (gp, wp) = (floats(&g.virtual_points), floats(&w.virtual_points));
        if gp.len() != wp.len() {
            return Err(format!("instance {}: {} floats, expected {}", w.id, gp.len(), wp.len()));
        }
        for (a, b) in gp.iter().zip(&wp) {
            worst = worst.max((a - b).abs());
        }
    }
    if worst > TOLERANCE_M {
        return Err(format!("a virtual point is {worst} m from the reference's"));
    }
    Ok(worst)
}

/// What happened to the frames of one transport.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Counts {
    /// Good frames sent, and how they ended.
    pub sent: usize,
    pub answered: usize,
    /// Answered, but not like the reference.
    pub wrong: usize,
    /// Good frames refused, by `CODE/REASON`.
    pub refused: BTreeMap<String, usize>,
    /// No answer at all (a broken connection, a stream ended early).
    pub lost: usize,
    /// Bad frames sent, and those answered with anything but their error.
    pub bad_sent: usize,
    pub bad_wrong: usize,
    /// Requests the client gave up on mid-flight on purpose.
    pub disconnects: usize,
}

impl Counts {
    pub fn add(&mut self, o: &Counts) {
        self.sent += o.sent;
        self.answered += o.answered;
        self.wrong += o.wrong;
        self.lost += o.lost;
        self.bad_sent += o.bad_sent;
        self.bad_wrong += o.bad_wrong;
        self.disconnects += o.disconnects;
        for (k, v) in &o.refused {
            *self.refused.entry(k.clone()).or_default() += v;
        }
    }

    pub fn refused_total(&self) -> usize {
        self.refused.values().sum()
    }
}

/// One sample of the server process.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ProcSample {
    /// Seconds since the soak started.
    pub t_s: f64,
    pub rss_mib: f64,
    pub fds: usize,
}

/// RSS (`VmRSS`) and open file descriptors of `pid`, from /proc.
pub fn sample_proc(pid: u32, t_s: f64) -> Option<ProcSample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 =
        status.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some(ProcSample { t_s, rss_mib: kb / 1024.0, fds })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resp(points: &[f32]) -> proto::DensifyResponse {
        let bytes: Vec<u8> = points.iter().flat_map(|f| f.to_le_bytes()).collect();
        proto::DensifyResponse {
            frame_id: "f".into(),
            instances: vec![proto::InstanceResult {
                id: 3,
                virtual_count: (points.len() / 4) as u32,
                virtual_points: bytes,
                ..Default::default()
            }],
            ..Default::default()
        }
    }

    #[test]
    fn answers_compare_within_the_tolerance() {
        let want = resp(&[1.0, 2.0, 3.0, 0.0]);
        assert_eq!(compare(&resp(&[1.0, 2.0, 3.0, 0.0]), &want), Ok(0.0));
        assert!(compare(&resp(&[1.0, 2.0, 3.0005, 0.0]), &want).is_ok());
        assert!(compare(&resp(&[1.0, 2.0, 3.1, 0.0]), &want).unwrap_err().contains("from the reference"));
        assert!(compare(&resp(&[1.0, 2.0, 3.0, 0.0, 1.0, 1.0, 1.0, 0.0]), &want).is_err());
    }

    #[test]
    fn reads_the_json_error_body() {
        let v = serde_json::json!({"error": {"status": "INVALID_ARGUMENT", "details": [
            {"@type": "type.googleapis.com/google.rpc.BadRequest", "fieldViolations": [{"field": "points"}]},
            {"@type": "type.googleapis.com/google.rpc.ErrorInfo", "reason": "INVALID_ARGUMENT"}]}});
        let r = Refusal::of_json(&v);
        assert_eq!(
            (r.code.as_str(), r.reason.as_str(), r.field.as_str()),
            ("INVALID_ARGUMENT", "INVALID_ARGUMENT", "points")
        );
    }

    #[test]
    fn samples_this_process() {
        let s = sample_proc(std::process::id(), 0.0).unwrap();
        assert!(s.rss_mib > 0.0 && s.fds > 0, "{s:?}");
    }
}
