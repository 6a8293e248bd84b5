//! The one error type of the service. Every failure a request can meet is an
//! [`Error`] with a kind (mapped to a gRPC code and an HTTP status by the
//! transports), the dotted path of the offending field, and a reason a
//! person can act on.

use std::fmt;
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// The request is malformed or violates a limit (400 / 422, INVALID_ARGUMENT).
    InvalidArgument,
    /// A queue is full (429, RESOURCE_EXHAUSTED).
    ResourceExhausted,
    /// The request's deadline passed before its model work started (504, DEADLINE_EXCEEDED).
    DeadlineExceeded,
    /// The client went away (499, CANCELLED).
    Cancelled,
    /// The requested feature does not exist in this build (501, UNIMPLEMENTED).
    Unimplemented,
    /// The service is starting or draining (503, UNAVAILABLE).
    Unavailable,
    /// A bug or a model failure (500, INTERNAL).
    Internal,
    /// The caller sent no bearer token or a wrong one (401, UNAUTHENTICATED).
    Unauthenticated,
}

impl ErrorKind {
    /// The gRPC status code name, as used in in-band stream errors.
    pub fn code_name(self) -> &'static str {
        match self {
            ErrorKind::InvalidArgument => "INVALID_ARGUMENT",
            ErrorKind::ResourceExhausted => "RESOURCE_EXHAUSTED",
            ErrorKind::DeadlineExceeded => "DEADLINE_EXCEEDED",
            ErrorKind::Cancelled => "CANCELLED",
            ErrorKind::Unimplemented => "UNIMPLEMENTED",
            ErrorKind::Unavailable => "UNAVAILABLE",
            ErrorKind::Internal => "INTERNAL",
            ErrorKind::Unauthenticated => "UNAUTHENTICATED",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Error {
    pub kind: ErrorKind,
    /// Dotted field path, e.g. `instances[2].mask.rle.counts`; empty when
    /// the error is not about one field.
    pub field: String,
    pub message: String,
    /// A stable machine-readable reason in UPPER_SNAKE_CASE (google.rpc
    /// `ErrorInfo.reason`, e.g. `QUEUE_FULL`, `DEADLINE_UNREACHABLE`);
    /// empty = the kind's own code name.
    pub reason: &'static str,
    /// When a retry may succeed (overload, draining): google.rpc
    /// `RetryInfo` on gRPC, `Retry-After` on HTTP.
    pub retry_after: Option<Duration>,
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn new(kind: ErrorKind, field: impl Into<String>, message: impl Into<String>) -> Self {
        Error { kind, field: field.into(), message: message.into(), reason: "", retry_after: None }
    }
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(ErrorKind::InvalidArgument, field, message)
    }
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Internal, "", message)
    }
    pub fn exhausted(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::ResourceExhausted, "", message)
    }
    pub fn deadline(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::DeadlineExceeded, "", message)
    }
    pub fn cancelled(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Cancelled, "", message)
    }
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Unavailable, "", message)
    }
    pub fn unauthenticated(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Unauthenticated, "", message)
    }
    pub fn unimplemented(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Unimplemented, field, message)
    }

    /// Sets the stable reason (`ErrorInfo.reason`).
    pub fn with_reason(mut self, reason: &'static str) -> Self {
        self.reason = reason;
        self
    }

    /// Sets the retry hint.
    pub fn with_retry_after(mut self, after: Duration) -> Self {
        self.retry_after = Some(after);
        self
    }

    /// The stable reason, or the kind's code name when none was set.
    pub fn reason(&self) -> &'static str {
        if self.reason.is_empty() {
            self.kind.code_name()
        } else {
            self.reason
        }
    }

    /// Prefix the field path with a parent, so nested validators can report
    /// `instances[3].mask...` while only knowing `mask...`.
    pub fn at(mut self, parent: impl AsRef<str>) -> Self {
        let parent = parent.as_ref();
        self.field = match (parent.is_empty(), self.field.is_empty()) {
            (true, _) => self.field,
            (false, true) => parent.to_string(),
            (false, false) if self.field.starts_with('[') => format!("{parent}{}", self.field),
            (false, false) => format!("{parent}.{}", self.field),
        };
        self
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.kind.code_name(), self.message)
        } else {
            write!(f, "{}: {}: {}", self.kind.code_name(), self.field, self.message)
        }
    }
}

impl std::error::Error for Error {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_nest() {
        let e = Error::invalid("counts", "bad").at("rle").at("mask").at("instances[2]");
        assert_eq!(e.field, "instances[2].mask.rle.counts");
        let e = Error::invalid("[3]", "bad").at("instances");
        assert_eq!(e.field, "instances[3]");
        assert_eq!(e.to_string(), "INVALID_ARGUMENT: instances[3]: bad");
    }
}
