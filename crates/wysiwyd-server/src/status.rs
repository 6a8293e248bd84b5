//! The one mapping from the service's [`Error`] to what the wire carries:
//! gRPC status codes with google.rpc details, HTTP statuses with Google's
//! JSON error body, and a stream's in-band `FrameError`.
//!
//! HTTP rule: every INVALID_ARGUMENT is **400**, whether the body could not
//! be parsed or parsed into values that break a rule. One status keeps
//! clients simple and matches the gRPC-HTTP mapping Google APIs use; the
//! body's details say what was wrong. The only other client-error statuses
//! are transport-level: 408 for a body that did not arrive within the body
//! read timeout, 413 for a body above the size limit and 415 for a content
//! type other than JSON or protobuf.
//!
//! | kind               | gRPC               | HTTP | RetryInfo (default) |
//! |--------------------|--------------------|------|---------------------|
//! | InvalidArgument    | INVALID_ARGUMENT   | 400  |                     |
//! | ResourceExhausted  | RESOURCE_EXHAUSTED | 429  | 100 ms              |
//! | DeadlineExceeded   | DEADLINE_EXCEEDED  | 504  |                     |
//! | Cancelled          | CANCELLED          | 499  |                     |
//! | Unimplemented      | UNIMPLEMENTED      | 501  |                     |
//! | Unavailable        | UNAVAILABLE        | 503  | 1 s                 |
//! | Internal           | INTERNAL           | 500  |                     |
//! | Unauthenticated    | UNAUTHENTICATED    | 401  |                     |
//!
//! A 401 also carries `WWW-Authenticate: Bearer realm="wysiwyd"` (RFC 6750;
//! with `error="invalid_token"` when a token was sent but is not known).
//!
//! Every error carries, on every transport:
//! - `google.rpc.BadRequest` with one `FieldViolation {field, description}`
//!   when the error names a field (the dotted path, in the spelling the
//!   client sent for JSON bodies; the description is the message alone);
//! - `google.rpc.ErrorInfo {reason, domain: "wysiwyd"}`, reason from
//!   [`REASONS`];
//! - `google.rpc.RetryInfo {retry_delay}` when a retry may succeed: the
//!   error's own `retry_after`, else the default of its kind above. HTTP
//!   also sends `Retry-After` (whole seconds, rounded up).
//!
//! gRPC: the status message is `"<field>: <message>"` (readable in any
//! client) and `grpc-status-details-bin` holds the encoded google.rpc.Status
//! with the same code and message (what `grpc_status.rpc_status.from_call`
//! checks); the `wysiwyd-field` metadata repeats the field for older clients.
//! HTTP: `{"error": {"code": 400, "status": "INVALID_ARGUMENT", "message":
//! ..., "details": [{"@type": "type.googleapis.com/google.rpc.BadRequest",
//! "fieldViolations": [...]}, {"@type": ".../google.rpc.ErrorInfo", ...},
//! {"@type": ".../google.rpc.RetryInfo", "retryDelay": "0.100s"}]}}`, the
//! proto3 JSON of google.rpc.Status as Google's HTTP APIs send it.
//! Streams: `FrameError.status_details` holds the same bytes as the unary
//! trailer would.

use crate::proto;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};
use std::time::Duration;
use tonic::metadata::{MetadataMap, MetadataValue};
use tonic_types::{ErrorDetails, StatusExt as _};
use wysiwyd_core::error::{Error, ErrorKind};

/// gRPC metadata key carrying the offending field's dotted path.
pub const FIELD_METADATA: &str = "wysiwyd-field";

/// `ErrorInfo.domain` of every error.
pub const DOMAIN: &str = "wysiwyd";

/// Every `ErrorInfo.reason` the service sends, and when. Stable: clients may
/// branch on them. An error without a specific reason sends its kind's code
/// name (the first eight).
pub const REASONS: &[(&str, &str)] = &[
    ("INVALID_ARGUMENT", "the request breaks a rule; the field and the description say which"),
    ("RESOURCE_EXHAUSTED", "overload other than a full queue"),
    ("DEADLINE_EXCEEDED", "the frame's deadline passed before its model work started"),
    ("CANCELLED", "the client went away"),
    ("UNIMPLEMENTED", "a feature this build does not have"),
    ("UNAVAILABLE", "the service cannot serve now (models not loaded, no worker left)"),
    ("INTERNAL", "a bug or a model failure"),
    ("UNAUTHENTICATED", "the call needs a bearer token (`--auth-token-file`)"),
    ("INVALID_MASK", "an instance's mask is malformed, outside the image, empty or too large"),
    ("MALFORMED_BODY", "the body is not a JSON / protobuf DensifyRequest (unknown field, wrong type, bad base64)"),
    ("UNSUPPORTED_MEDIA_TYPE", "HTTP content type other than JSON or protobuf (415)"),
    ("BODY_TOO_LARGE", "HTTP body above the request size limit (413)"),
    ("QUEUE_FULL", "a model's batch queue is full: retry after the RetryInfo delay"),
    ("DRAINING", "the server is shutting down and did not take this frame: send it to another replica"),
    ("MODEL_STALLED", "a model batch hung past its watchdog; its worker is being replaced: resend"),
    ("MODELS_LOADING", "the server is up but its models are still loading: retry after the RetryInfo delay"),
    ("DEADLINE_UNREACHABLE", "the predicted completion is past the frame's deadline: refused before any compute"),
    ("WORK_OVER_BUDGET", "points x instances is over `--max-work`: refused at decode"),
    ("RESPONSE_OVER_BUDGET", "the answer would be larger than `--max-response-bytes`: refused before it is computed"),
    (
        crate::limits::TOO_MANY_FRAMES,
        "the service holds its frame limit already (adaptive, at most `--max-in-flight-frames`): refused at once, \
         retry after the RetryInfo delay",
    ),
    (
        crate::limits::TOO_MANY_FRAMES_ON_CONNECTION,
        "this client connection holds `--max-frames-per-connection` frames already (or, while another connection \
         sends, all but one of the global slots): wait for answers, or retry later",
    ),
    (crate::http::BODY_READ_TIMEOUT, "HTTP body not received within `--http-body-timeout-ms` (408; connection closed)"),
    (TOKEN_MISSING, "no `authorization: Bearer <token>` header, and the server requires one (401)"),
    (TOKEN_INVALID, "the bearer token is not one of the server's `--auth-token-file` tokens (401)"),
];

/// Reason of a call without a bearer token (the server needs one).
pub const TOKEN_MISSING: &str = "TOKEN_MISSING";
/// Reason of a call whose bearer token the server does not know.
pub const TOKEN_INVALID: &str = "TOKEN_INVALID";

/// Retry hint of a RESOURCE_EXHAUSTED without its own: about one batch's wait.
pub const DEFAULT_RETRY_EXHAUSTED: Duration = Duration::from_millis(100);
/// Retry hint of an UNAVAILABLE without its own: a restart or a drain takes seconds.
pub const DEFAULT_RETRY_UNAVAILABLE: Duration = Duration::from_secs(1);

pub fn grpc_code(kind: ErrorKind) -> tonic::Code {
    match kind {
        ErrorKind::InvalidArgument => tonic::Code::InvalidArgument,
        ErrorKind::ResourceExhausted => tonic::Code::ResourceExhausted,
        ErrorKind::DeadlineExceeded => tonic::Code::DeadlineExceeded,
        ErrorKind::Cancelled => tonic::Code::Cancelled,
        ErrorKind::Unimplemented => tonic::Code::Unimplemented,
        ErrorKind::Unavailable => tonic::Code::Unavailable,
        ErrorKind::Internal => tonic::Code::Internal,
        ErrorKind::Unauthenticated => tonic::Code::Unauthenticated,
    }
}

/// 499 is nginx's "client closed request"; `from_u16` accepts any 3-digit code.
const CLIENT_CLOSED_REQUEST: u16 = 499;

pub fn http_status(kind: ErrorKind) -> StatusCode {
    match kind {
        ErrorKind::InvalidArgument => StatusCode::BAD_REQUEST,
        ErrorKind::ResourceExhausted => StatusCode::TOO_MANY_REQUESTS,
        ErrorKind::DeadlineExceeded => StatusCode::GATEWAY_TIMEOUT,
        ErrorKind::Cancelled => StatusCode::from_u16(CLIENT_CLOSED_REQUEST).unwrap_or(StatusCode::BAD_REQUEST),
        ErrorKind::Unimplemented => StatusCode::NOT_IMPLEMENTED,
        ErrorKind::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        ErrorKind::Internal => StatusCode::INTERNAL_SERVER_ERROR,
        ErrorKind::Unauthenticated => StatusCode::UNAUTHORIZED,
    }
}

/// When a retry may succeed: the error's own hint, else its kind's default.
pub fn retry_delay(err: &Error) -> Option<Duration> {
    err.retry_after.or(match err.kind {
        ErrorKind::ResourceExhausted => Some(DEFAULT_RETRY_EXHAUSTED),
        ErrorKind::Unavailable => Some(DEFAULT_RETRY_UNAVAILABLE),
        _ => None,
    })
}

/// The status message: the field path first, so any client shows it.
pub fn message(err: &Error) -> String {
    if err.field.is_empty() {
        err.message.clone()
    } else {
        format!("{}: {}", err.field, err.message)
    }
}

fn details(err: &Error) -> ErrorDetails {
    let mut d = ErrorDetails::new();
    if !err.field.is_empty() {
        d.add_bad_request_violation(err.field.clone(), err.message.clone());
    }
    d.set_error_info(err.reason(), DOMAIN, std::collections::HashMap::new());
    if let Some(delay) = retry_delay(err) {
        d.set_retry_info(Some(delay));
    }
    d
}

/// A tonic status: the message of [`message`], the google.rpc details in
/// `grpc-status-details-bin`, and the field alone in `wysiwyd-field`.
pub fn to_status(err: &Error) -> tonic::Status {
    let mut md = MetadataMap::new();
    if !err.field.is_empty() {
        if let Ok(v) = MetadataValue::try_from(err.field.as_str()) {
            md.insert(FIELD_METADATA, v);
        }
    }
    tonic::Status::with_error_details_and_metadata(grpc_code(err.kind), message(err), details(err), md)
}

/// The in-band error of one stream frame, with the unary call's details.
pub fn frame_error(err: &Error) -> proto::FrameError {
    proto::FrameError {
        code: err.kind.code_name().into(),
        field: err.field.clone(),
        message: err.message.clone(),
        status_details: to_status(err).details().to_vec(),
    }
}

/// `google.protobuf.Duration` in proto3 JSON: seconds with a fraction, "0.100s".
fn duration_json(d: Duration) -> String {
    let nanos = d.subsec_nanos();
    match nanos {
        0 => format!("{}s", d.as_secs()),
        n if n % 1_000_000 == 0 => format!("{}.{:03}s", d.as_secs(), n / 1_000_000),
        n if n % 1_000 == 0 => format!("{}.{:06}s", d.as_secs(), n / 1_000),
        n => format!("{}.{n:09}s", d.as_secs()),
    }
}

/// Google's HTTP error body for `err`, `code` the HTTP status sent.
pub fn error_json(err: &Error, code: StatusCode) -> Value {
    let mut details = Vec::new();
    if !err.field.is_empty() {
        details.push(json!({
            "@type": "type.googleapis.com/google.rpc.BadRequest",
            "fieldViolations": [{"field": err.field, "description": err.message}],
        }));
    }
    details
        .push(json!({"@type": "type.googleapis.com/google.rpc.ErrorInfo", "reason": err.reason(), "domain": DOMAIN}));
    if let Some(delay) = retry_delay(err) {
        details.push(json!({"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": duration_json(delay)}));
    }
    json!({"error": {
        "code": code.as_u16(),
        "status": err.kind.code_name(),
        "message": message(err),
        "details": details,
    }})
}

/// The HTTP response for `err` under the table above.
pub fn http_error(err: &Error) -> Response {
    http_error_with(http_status(err.kind), err)
}

/// Transport-level rejections (408, 413, 415) keep the same JSON body.
pub fn http_error_with(status: StatusCode, err: &Error) -> Response {
    let mut resp = (status, error_json(err, status).to_string()).into_response();
    let headers = resp.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    if let Some(delay) = retry_delay(err) {
        // Whole seconds, rounded up: a 100 ms hint is "1", never "0".
        let secs = delay.as_nanos().div_ceil(1_000_000_000).max(1);
        headers.insert(header::RETRY_AFTER, HeaderValue::from(u64::try_from(secs).unwrap_or(u64::MAX)));
    }
    if err.kind == ErrorKind::Unauthenticated {
        headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static(www_authenticate(err)));
    }
    resp
}

/// The RFC 6750 challenge of a 401: which scheme, and whether the token sent was bad.
fn www_authenticate(err: &Error) -> &'static str {
    if err.reason == TOKEN_INVALID {
        r#"Bearer realm="wysiwyd", error="invalid_token""#
    } else {
        r#"Bearer realm="wysiwyd""#
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message as _;

    #[test]
    fn every_kind_maps_once() {
        let cases = [
            (ErrorKind::InvalidArgument, tonic::Code::InvalidArgument, 400),
            (ErrorKind::ResourceExhausted, tonic::Code::ResourceExhausted, 429),
            (ErrorKind::DeadlineExceeded, tonic::Code::DeadlineExceeded, 504),
            (ErrorKind::Cancelled, tonic::Code::Cancelled, 499),
            (ErrorKind::Unimplemented, tonic::Code::Unimplemented, 501),
            (ErrorKind::Unavailable, tonic::Code::Unavailable, 503),
            (ErrorKind::Internal, tonic::Code::Internal, 500),
            (ErrorKind::Unauthenticated, tonic::Code::Unauthenticated, 401),
        ];
        for (kind, code, http) in cases {
            assert_eq!(grpc_code(kind), code);
            assert_eq!(http_status(kind).as_u16(), http);
            // The in-band code name is tonic's own spelling of the code.
            assert_eq!(format!("{:?}", code).to_uppercase(), kind.code_name().replace('_', ""));
            // Each kind's own name is a documented reason.
            assert!(REASONS.iter().any(|(r, _)| *r == kind.code_name()), "{kind:?}");
        }
    }

    #[test]
    fn reasons_are_upper_snake_and_unique() {
        let mut seen = std::collections::HashSet::new();
        for (r, _) in REASONS {
            assert!(r.bytes().all(|b| b.is_ascii_uppercase() || b == b'_'), "{r}");
            assert!(seen.insert(r), "{r} twice");
        }
    }

    #[test]
    fn status_carries_the_field_and_the_details() {
        let s = to_status(&Error::invalid("instances[2].mask.rle.counts", "runs sum to 3").with_reason("INVALID_MASK"));
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert_eq!(s.message(), "instances[2].mask.rle.counts: runs sum to 3");
        assert_eq!(
            s.metadata().get(FIELD_METADATA).and_then(|v| v.to_str().ok()),
            Some("instances[2].mask.rle.counts")
        );
        let d = s.get_error_details();
        let v = &d.bad_request().unwrap().field_violations[0];
        assert_eq!((v.field.as_str(), v.description.as_str()), ("instances[2].mask.rle.counts", "runs sum to 3"));
        let info = d.error_info().unwrap();
        assert_eq!((info.reason.as_str(), info.domain.as_str()), ("INVALID_MASK", "wysiwyd"));
        assert!(d.retry_info().is_none());
        // The details' status repeats the status line exactly.
        let st = tonic_types::pb::Status::decode(s.details()).unwrap();
        assert_eq!((st.code, st.message.as_str()), (tonic::Code::InvalidArgument as i32, s.message()));

        let s = to_status(&Error::unavailable("starting"));
        assert_eq!(s.message(), "starting");
        assert!(s.metadata().get(FIELD_METADATA).is_none());
        let d = s.get_error_details();
        assert!(d.bad_request().is_none());
        assert_eq!(d.error_info().unwrap().reason, "UNAVAILABLE");
        assert_eq!(d.retry_info().unwrap().retry_delay, Some(DEFAULT_RETRY_UNAVAILABLE));
    }

    #[test]
    fn retry_hints() {
        let full = Error::exhausted("queue full").with_reason("QUEUE_FULL");
        assert_eq!(retry_delay(&full), Some(DEFAULT_RETRY_EXHAUSTED));
        let own = full.clone().with_retry_after(Duration::from_millis(2500));
        assert_eq!(retry_delay(&own), Some(Duration::from_millis(2500)));
        assert_eq!(retry_delay(&Error::invalid("points", "x")), None);
        assert_eq!(retry_delay(&Error::deadline("late")), None);
        let resp = http_error(&own);
        assert_eq!(resp.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(resp.headers()[header::RETRY_AFTER], "3");
        assert_eq!(http_error(&full).headers()[header::RETRY_AFTER], "1");
        assert!(http_error(&Error::invalid("points", "x")).headers().get(header::RETRY_AFTER).is_none());
    }

    #[test]
    fn in_band_errors_carry_the_same_status() {
        let e = Error::exhausted("mdcnet: queue full").with_reason("QUEUE_FULL");
        let fe = frame_error(&e);
        assert_eq!(
            (fe.code.as_str(), fe.field.as_str(), fe.message.as_str()),
            ("RESOURCE_EXHAUSTED", "", "mdcnet: queue full")
        );
        let st = tonic_types::pb::Status::decode(fe.status_details.as_slice()).unwrap();
        assert_eq!(st.code, tonic::Code::ResourceExhausted as i32);
        assert_eq!(st.message, "mdcnet: queue full");
        let mut urls: Vec<_> = st.details.iter().map(|a| a.type_url.as_str()).collect();
        urls.sort_unstable();
        assert_eq!(
            urls,
            ["type.googleapis.com/google.rpc.ErrorInfo", "type.googleapis.com/google.rpc.RetryInfo"],
            "no BadRequest without a field"
        );
    }

    #[test]
    fn a_401_names_the_bearer_scheme() {
        let missing = http_error(&Error::unauthenticated("no token").with_reason(TOKEN_MISSING));
        assert_eq!(missing.status(), StatusCode::UNAUTHORIZED);
        assert_eq!(missing.headers()[header::WWW_AUTHENTICATE], r#"Bearer realm="wysiwyd""#);
        let wrong = http_error(&Error::unauthenticated("bad token").with_reason(TOKEN_INVALID));
        assert_eq!(wrong.headers()[header::WWW_AUTHENTICATE], r#"Bearer realm="wysiwyd", error="invalid_token""#);
        assert!(http_error(&Error::internal("x")).headers().get(header::WWW_AUTHENTICATE).is_none());
        assert_eq!(to_status(&Error::unauthenticated("no token")).code(), tonic::Code::Unauthenticated);
    }

    #[test]
    fn json_body_shape() {
        let v = error_json(&Error::invalid("points", "bad \"x\""), StatusCode::BAD_REQUEST);
        assert_eq!(v["error"]["code"], 400);
        assert_eq!(v["error"]["status"], "INVALID_ARGUMENT");
        assert_eq!(v["error"]["message"], "points: bad \"x\"");
        let d = &v["error"]["details"];
        assert_eq!(d[0]["@type"], "type.googleapis.com/google.rpc.BadRequest");
        assert_eq!(d[0]["fieldViolations"][0]["field"], "points");
        assert_eq!(d[0]["fieldViolations"][0]["description"], "bad \"x\"");
        assert_eq!(d[1]["@type"], "type.googleapis.com/google.rpc.ErrorInfo");
        assert_eq!((&d[1]["reason"], &d[1]["domain"]), (&json!("INVALID_ARGUMENT"), &json!("wysiwyd")));
        assert_eq!(d.as_array().unwrap().len(), 2);
        let v = error_json(&Error::exhausted("full"), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(v["error"]["details"][1]["retryDelay"], "0.100s");
        assert_eq!(v["error"]["message"], "full");
    }

    #[test]
    fn durations_in_proto3_json() {
        assert_eq!(duration_json(Duration::from_secs(1)), "1s");
        assert_eq!(duration_json(Duration::from_millis(100)), "0.100s");
        assert_eq!(duration_json(Duration::from_micros(1_500_001)), "1.500001s");
        assert_eq!(duration_json(Duration::from_nanos(7)), "0.000000007s");
    }
}
