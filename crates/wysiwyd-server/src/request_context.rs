//! What a request carries for correlation, the same on both transports:
//! `x-request-id` (HTTP header or gRPC metadata; taken when it is sane,
//! generated when absent or not, and always echoed back) and the W3C
//! `traceparent` of the caller's trace, if any. Both go into the frame's
//! tracing span (`request_id`, `trace_id`, `parent_span_id`), so a log line
//! can be found from the id a client or a load balancer logged.

/// Header / metadata key of the request id.
pub const REQUEST_ID: &str = "x-request-id";
/// Header / metadata key of the W3C trace context.
pub const TRACEPARENT: &str = "traceparent";

/// Longest request id taken from a caller; a longer or non-printable one
/// is replaced (an id is a log key, not a payload).
const MAX_REQUEST_ID: usize = 128;

/// The correlation data of one call (a unary request, one HTTP request or
/// one gRPC stream: every frame of a stream shares its call's id).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RequestContext {
    pub request_id: String,
    pub trace: Option<TraceParent>,
}

/// A parsed W3C `traceparent` (version 00): the caller's trace and span.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TraceParent {
    /// 32 lowercase hex digits, never all zero.
    pub trace_id: [u8; 16],
    /// 16 lowercase hex digits, never all zero: the caller's span, our parent.
    pub parent_id: [u8; 8],
    pub flags: u8,
}

impl RequestContext {
    /// From a header lookup (HTTP `HeaderMap` or gRPC `MetadataMap`).
    pub fn from_lookup<'a>(get: impl Fn(&str) -> Option<&'a str>) -> RequestContext {
        let request_id = get(REQUEST_ID).filter(|v| valid_request_id(v)).map_or_else(new_request_id, str::to_string);
        RequestContext { request_id, trace: get(TRACEPARENT).and_then(TraceParent::parse) }
    }

    pub fn from_headers(h: &axum::http::HeaderMap) -> RequestContext {
        Self::from_lookup(|k| h.get(k).and_then(|v| v.to_str().ok()))
    }

    pub fn from_metadata(m: &tonic::metadata::MetadataMap) -> RequestContext {
        Self::from_lookup(|k| m.get(k).and_then(|v| v.to_str().ok()))
    }

    /// The request id as a gRPC metadata value (always valid: checked or generated).
    pub fn metadata_value(&self) -> Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>> {
        self.request_id.parse().ok()
    }

    /// Adds `x-request-id` to a response's or a status's metadata.
    pub fn echo(&self, metadata: &mut tonic::metadata::MetadataMap) {
        if let Some(v) = self.metadata_value() {
            metadata.insert(REQUEST_ID, v);
        }
    }

    pub fn trace_id_hex(&self) -> Option<String> {
        self.trace.map(|t| hex(&t.trace_id))
    }

    pub fn parent_span_hex(&self) -> Option<String> {
        self.trace.map(|t| hex(&t.parent_id))
    }
}

fn valid_request_id(v: &str) -> bool {
    !v.is_empty() && v.len() <= MAX_REQUEST_ID && v.bytes().all(|b| b.is_ascii_graphic())
}

/// 128 random bits as 32 hex digits (the size of a trace id, so one id
/// format reads the same in logs and traces).
pub fn new_request_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex<const N: usize>(s: &str) -> Option<[u8; N]> {
    if s.len() != 2 * N || !s.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
        return None;
    }
    let mut out = [0u8; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

impl TraceParent {
    /// `version-traceid-parentid-flags`, e.g.
    /// `00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01`. Per the
    /// W3C spec: lowercase hex, all-zero ids and version `ff` are invalid;
    /// a future version may append fields after the flags. An invalid
    /// header is ignored (the frame starts a trace of its own).
    pub fn parse(v: &str) -> Option<TraceParent> {
        let v = v.trim();
        let mut parts = v.splitn(5, '-');
        let version = unhex::<1>(parts.next()?)?[0];
        let trace_id = unhex::<16>(parts.next()?)?;
        let parent_id = unhex::<8>(parts.next()?)?;
        let flags = unhex::<1>(parts.next()?)?[0];
        let rest = parts.next();
        let version_ok = match version {
            0 => rest.is_none(),
            0xff => false,
            _ => true,
        };
        let ids_ok = trace_id != [0; 16] && parent_id != [0; 8];
        (version_ok && ids_ok).then_some(TraceParent { trace_id, parent_id, flags })
    }

    pub fn sampled(&self) -> bool {
        self.flags & 1 == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01";

    #[test]
    fn parses_w3c_traceparent() {
        let t = TraceParent::parse(GOOD).unwrap();
        assert_eq!(hex(&t.trace_id), "4bf92f3577b34da6a3ce929d0e0e4736");
        assert_eq!(hex(&t.parent_id), "00f067aa0ba902b7");
        assert!(t.sampled());
        assert!(!TraceParent::parse("00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-00").unwrap().sampled());
        // A later version may carry more fields; version 00 may not.
        assert!(TraceParent::parse(&format!("01{}-extra", &GOOD[2..])).is_some());
        for bad in [
            "",
            "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7",
            "00-4BF92F3577B34DA6A3CE929D0E0E4736-00f067aa0ba902b7-01",
            "00-00000000000000000000000000000000-00f067aa0ba902b7-01",
            "00-4bf92f3577b34da6a3ce929d0e0e4736-0000000000000000-01",
            "ff-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01",
            "00-4bf92f3577b34da6a3ce929d0e0e473-00f067aa0ba902b7-01",
            "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01-extra",
            "0x-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01",
        ] {
            assert_eq!(TraceParent::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn request_ids_are_taken_when_sane_and_generated_otherwise() {
        let ctx = |id: Option<&'static str>| {
            RequestContext::from_lookup(move |k| if k == REQUEST_ID { id } else { Some(GOOD) })
        };
        let c = ctx(Some("abc-123"));
        assert_eq!(c.request_id, "abc-123");
        assert_eq!(c.trace_id_hex().as_deref(), Some("4bf92f3577b34da6a3ce929d0e0e4736"));
        assert_eq!(c.parent_span_hex().as_deref(), Some("00f067aa0ba902b7"));
        let long: &'static str = Box::leak("x".repeat(MAX_REQUEST_ID + 1).into_boxed_str());
        for replaced in [None, Some(""), Some("has space"), Some(long)] {
            let id = ctx(replaced).request_id;
            assert_eq!(id.len(), 32, "{replaced:?} -> {id}");
            assert!(id.bytes().all(|b| b.is_ascii_hexdigit()));
        }
        assert_ne!(ctx(None).request_id, ctx(None).request_id, "generated ids differ");
    }
}
