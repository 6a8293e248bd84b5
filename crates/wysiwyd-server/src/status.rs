//! The one mapping from the service's [`ErrorKind`] to gRPC codes and HTTP
//! statuses, and the error bodies both transports send.
//!
//! HTTP rule: every INVALID_ARGUMENT is **400**, whether the body could not
//! be parsed or parsed into values that break a rule. One status keeps
//! clients simple and matches the gRPC-HTTP mapping Google APIs use; the
//! JSON body's `field` and `message` say what was wrong. The only other
//! client-error statuses are transport-level: 413 for a body above the size
//! limit and 415 for a content type other than JSON or protobuf.
//!
//! | kind               | gRPC               | HTTP |
//! |--------------------|--------------------|------|
//! | InvalidArgument    | INVALID_ARGUMENT   | 400  |
//! | ResourceExhausted  | RESOURCE_EXHAUSTED | 429  |
//! | DeadlineExceeded   | DEADLINE_EXCEEDED  | 504  |
//! | Cancelled          | CANCELLED          | 499  |
//! | Unimplemented      | UNIMPLEMENTED      | 501  |
//! | Unavailable        | UNAVAILABLE        | 503  |
//! | Internal           | INTERNAL           | 500  |

use crate::proto;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tonic::metadata::{MetadataMap, MetadataValue};
use wysiwyd_core::error::{Error, ErrorKind};

/// gRPC metadata key carrying the offending field's dotted path.
pub const FIELD_METADATA: &str = "wysiwyd-field";

pub fn grpc_code(kind: ErrorKind) -> tonic::Code {
    match kind {
        ErrorKind::InvalidArgument => tonic::Code::InvalidArgument,
        ErrorKind::ResourceExhausted => tonic::Code::ResourceExhausted,
        ErrorKind::DeadlineExceeded => tonic::Code::DeadlineExceeded,
        ErrorKind::Cancelled => tonic::Code::Cancelled,
        ErrorKind::Unimplemented => tonic::Code::Unimplemented,
        ErrorKind::Unavailable => tonic::Code::Unavailable,
        ErrorKind::Internal => tonic::Code::Internal,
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
    }
}

/// A tonic status whose message starts with the field path (readable in
/// any gRPC client) and whose `wysiwyd-field` metadata holds it alone.
pub fn to_status(err: &Error) -> tonic::Status {
    let mut md = MetadataMap::new();
    if !err.field.is_empty() {
        if let Ok(v) = MetadataValue::try_from(err.field.as_str()) {
            md.insert(FIELD_METADATA, v);
        }
    }
    let message = if err.field.is_empty() { err.message.clone() } else { format!("{}: {}", err.field, err.message) };
    tonic::Status::with_metadata(grpc_code(err.kind), message, md)
}

/// The in-band error of one stream frame.
pub fn frame_error(err: &Error) -> proto::FrameError {
    proto::FrameError { code: err.kind.code_name().into(), field: err.field.clone(), message: err.message.clone() }
}

#[derive(Serialize)]
struct ErrorBody<'a> {
    error: ErrorDetail<'a>,
}

#[derive(Serialize)]
struct ErrorDetail<'a> {
    code: &'a str,
    field: &'a str,
    message: &'a str,
}

/// `{"error": {"code": "INVALID_ARGUMENT", "field": "...", "message": "..."}}`.
pub fn error_json(err: &Error) -> String {
    let body =
        ErrorBody { error: ErrorDetail { code: err.kind.code_name(), field: &err.field, message: &err.message } };
    serde_json::to_string(&body).unwrap_or_else(|_| String::from(r#"{"error":{"code":"INTERNAL"}}"#))
}

/// The HTTP response for `err` under the table above.
pub fn http_error(err: &Error) -> Response {
    http_error_with(http_status(err.kind), err)
}

/// Transport-level rejections (413, 415) keep the same JSON body.
pub fn http_error_with(status: StatusCode, err: &Error) -> Response {
    let mut resp = (status, error_json(err)).into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    resp
}

#[cfg(test)]
mod tests {
    use super::*;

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
        ];
        for (kind, code, http) in cases {
            assert_eq!(grpc_code(kind), code);
            assert_eq!(http_status(kind).as_u16(), http);
            // The in-band code name is tonic's own spelling of the code.
            assert_eq!(format!("{:?}", code).to_uppercase(), kind.code_name().replace('_', ""));
        }
    }

    #[test]
    fn status_carries_the_field_twice() {
        let s = to_status(&Error::invalid("instances[2].mask.rle.counts", "runs sum to 3"));
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert_eq!(s.message(), "instances[2].mask.rle.counts: runs sum to 3");
        assert_eq!(
            s.metadata().get(FIELD_METADATA).and_then(|v| v.to_str().ok()),
            Some("instances[2].mask.rle.counts")
        );
        let s = to_status(&Error::unavailable("starting"));
        assert_eq!(s.message(), "starting");
        assert!(s.metadata().get(FIELD_METADATA).is_none());
    }

    #[test]
    fn json_body_shape() {
        let v: serde_json::Value = serde_json::from_str(&error_json(&Error::invalid("points", "bad \"x\""))).unwrap();
        assert_eq!(v["error"]["code"], "INVALID_ARGUMENT");
        assert_eq!(v["error"]["field"], "points");
        assert_eq!(v["error"]["message"], "bad \"x\"");
    }
}
