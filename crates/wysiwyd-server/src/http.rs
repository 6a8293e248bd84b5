//! The HTTP API (axum):
//!
//! - `POST /v1/densify`: body `application/json` (canonical proto3 JSON, see
//!   [`super::json`]) or `application/x-protobuf` (`DensifyRequest` bytes);
//!   the response has the request's content type. Errors are always Google's
//!   JSON error body of [`super::status`] (with `Retry-After` on overload),
//!   whatever the request's type, so they stay readable.
//! - `GET /health/live`: 200 while the process serves HTTP at all (from
//!   the moment it listens, before the models load).
//! - `GET /health/ready`: 200 when the core is ready; 503 while the models
//!   load, while draining and when a model has no worker left. The body
//!   says which: `{"ready": false, "state": "loading", "reason": "..."}`.
//! - `GET /metrics`: Prometheus text exposition (here unless the server was
//!   given a metrics address of its own, see [`metrics_router`]).
//! - `GET /v1/info`: the core's contract, models and methods as JSON (503
//!   while the models load).
//!
//! A `POST` body must arrive within the body read timeout
//! (`--http-body-timeout-ms`) once its head has: a slower client gets 408
//! with reason `BODY_READ_TIMEOUT` and its connection closed, so it cannot
//! hold a task and a buffer for ever.
//!
//! Every response carries `x-request-id`: the caller's, or one generated
//! for it (see [`super::request_context`]).
//!
//! With a token file (see [`super::auth`]) every route needs
//! `authorization: Bearer <token>` (401 with `WWW-Authenticate: Bearer`
//! otherwise), the health routes too unless the server exempts them.

use super::auth::Auth;
use super::process::{Shared, HTTP};
use super::request_context::{RequestContext, REQUEST_ID};
use super::{json, status};
use crate::proto;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{ConnectInfo, DefaultBodyLimit, FromRequest, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use metrics_exporter_prometheus::PrometheusHandle;
use prost::Message as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use wysiwyd_core::error::{Error, ErrorKind};

pub const JSON: &str = "application/json";
pub const PROTOBUF: &str = "application/x-protobuf";

/// Reason of a request whose body did not arrive within the body read timeout (408).
pub const BODY_READ_TIMEOUT: &str = "BODY_READ_TIMEOUT";

struct HttpState {
    shared: Arc<Shared>,
    body_limit: usize,
    body_timeout: Option<Duration>,
}

/// The router over the shared core. `body_limit` bounds `POST` bodies,
/// `body_timeout` the time to read one (None = no limit).
/// `/metrics` is served here when `metrics_here` (false when it has a port
/// of its own, see [`metrics_router`]); `metrics` is None when no Prometheus
/// recorder could be installed. `auth`: the tokens every route needs (see
/// the module docs); None = no authentication.
pub fn router(
    shared: Arc<Shared>,
    metrics: Option<PrometheusHandle>,
    metrics_here: bool,
    body_limit: usize,
    body_timeout: Option<Duration>,
    auth: Option<&Auth>,
) -> Router {
    let state = Arc::new(HttpState { shared: shared.clone(), body_limit, body_timeout });
    let api = Router::new()
        .route("/v1/densify", post(densify))
        .route("/v1/info", get(info))
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state.clone());
    let api = if metrics_here { api.merge(scrape_router(metrics)) } else { api };
    let health = Router::new().route("/health/live", get(live)).route("/health/ready", get(ready)).with_state(state);
    let health = guarded(health, auth.filter(|a| a.covers_health()));
    guarded(api, auth)
        .merge(health)
        .layer(axum::middleware::from_fn(with_request_id))
        .layer(axum::middleware::from_fn_with_state(shared, close_when_draining))
}

/// While draining, every response closes its HTTP/1 connection: the
/// client's next request then opens a new one, which the closed listener
/// refuses before anything is sent, instead of racing the server's close
/// of an idle keep-alive connection (a request lost in flight).
async fn close_when_draining(State(shared): State<Arc<Shared>>, req: Request, next: Next) -> Response {
    let mut resp = next.run(req).await;
    if shared.is_draining() {
        resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    resp
}

/// `GET /metrics` alone, for `--metrics-addr` (the same token rule as the API).
pub fn metrics_router(handle: Option<PrometheusHandle>, auth: Option<&Auth>) -> Router {
    guarded(scrape_router(handle), auth)
}

fn scrape_router(handle: Option<PrometheusHandle>) -> Router {
    Router::new().route("/metrics", get(scrape)).with_state(Arc::new(handle))
}

/// `routes` behind the bearer-token check, when there is one.
fn guarded(routes: Router, auth: Option<&Auth>) -> Router {
    match auth {
        Some(auth) => routes.layer(axum::middleware::from_fn_with_state(auth.clone(), require_token)),
        None => routes,
    }
}

async fn require_token(State(auth): State<Auth>, req: Request, next: Next) -> Response {
    match auth.check(req.headers().get(header::AUTHORIZATION).map(|v| v.as_bytes())) {
        Ok(()) => next.run(req).await,
        Err(e) => status::http_error(&e),
    }
}

/// Takes or makes the request id (and the trace context), hands it to the
/// handler as an extension, and echoes the id on the response.
async fn with_request_id(mut req: Request, next: Next) -> Response {
    let ctx = RequestContext::from_headers(req.headers());
    let id = HeaderValue::from_str(&ctx.request_id).ok();
    req.extensions_mut().insert(ctx);
    let mut resp = next.run(req).await;
    if let Some(id) = id {
        resp.headers_mut().insert(REQUEST_ID, id);
    }
    resp
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BodyFormat {
    Json,
    Protobuf,
}

fn body_format(headers: &HeaderMap) -> Result<BodyFormat, Error> {
    let raw = headers.get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("(not text)"));
    let essence = raw.map(|s| s.split(';').next().unwrap_or("").trim().to_ascii_lowercase());
    match essence.as_deref() {
        Some("application/json") => Ok(BodyFormat::Json),
        Some("application/x-protobuf" | "application/protobuf" | "application/vnd.google.protobuf") => {
            Ok(BodyFormat::Protobuf)
        }
        _ => Err(Error::invalid(
            "content-type",
            format!(
                "unsupported content type {}; send {JSON} or {PROTOBUF}",
                raw.map_or_else(|| "(none)".to_string(), |s| format!("{s:?}"))
            ),
        )
        .with_reason("UNSUPPORTED_MEDIA_TYPE")),
    }
}

fn rejection_response(rej: BytesRejection, limit: usize) -> Response {
    if rej.status() == StatusCode::PAYLOAD_TOO_LARGE {
        let err = Error::invalid("body", format!("the body is above the limit of {limit} bytes"))
            .with_reason("BODY_TOO_LARGE");
        return status::http_error_with(StatusCode::PAYLOAD_TOO_LARGE, &err);
    }
    status::http_error(
        &Error::invalid("body", format!("could not read the body: {}", rej.body_text()))
            .with_reason(json::MALFORMED_BODY),
    )
}

/// The body, or (when it does not arrive within `timeout`) the 408 to send.
async fn read_body(req: Request, timeout: Option<Duration>) -> Result<Result<Bytes, BytesRejection>, Response> {
    let Some(timeout) = timeout else { return Ok(Bytes::from_request(req, &()).await) };
    match tokio::time::timeout(timeout, Bytes::from_request(req, &())).await {
        Ok(body) => Ok(body),
        Err(_) => {
            let err = Error::new(
                ErrorKind::DeadlineExceeded,
                "body",
                format!(
                    "the body did not arrive within {} ms of the request's head (--http-body-timeout-ms)",
                    timeout.as_millis()
                ),
            )
            .with_reason(BODY_READ_TIMEOUT);
            wysiwyd_core::metrics::record_request(HTTP, err.kind.code_name());
            wysiwyd_core::metrics::record_refusal(BODY_READ_TIMEOUT);
            let mut resp = status::http_error_with(StatusCode::REQUEST_TIMEOUT, &err);
            // The rest of the body is not read: the connection cannot carry another request.
            resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
            Err(resp)
        }
    }
}

async fn densify(State(st): State<Arc<HttpState>>, req: Request) -> Response {
    let received = Instant::now();
    let ctx =
        req.extensions().get::<RequestContext>().cloned().unwrap_or_else(|| RequestContext::from_lookup(|_| None));
    let peer = req.extensions().get::<ConnectInfo<SocketAddr>>().map(|c| c.0);
    let format = match body_format(req.headers()) {
        Ok(f) => f,
        Err(e) => {
            wysiwyd_core::metrics::record_request(HTTP, e.kind.code_name());
            return status::http_error_with(StatusCode::UNSUPPORTED_MEDIA_TYPE, &e);
        }
    };
    // The frame's slots before its body (gRPC takes them at the headers,
    // `admit_on_arrival`), so bodies in transit count against the limits.
    let admitted = match st.shared.admit(HTTP, peer) {
        Ok(a) => a,
        Err(e) => return refuse_at_head(&e, req, st.body_timeout).await,
    };
    let body = match read_body(req, st.body_timeout).await {
        Err(timed_out) => return timed_out,
        Ok(Ok(b)) => b,
        Ok(Err(rej)) => {
            wysiwyd_core::metrics::record_request(HTTP, "INVALID_ARGUMENT");
            return rejection_response(rej, st.body_limit);
        }
    };
    let parse = || match format {
        BodyFormat::Json => json::request_from_json(&body),
        BodyFormat::Protobuf => proto::DensifyRequest::decode(body.as_ref()).map_err(|e| {
            Error::invalid("", format!("the body is not a valid wysiwyd.v1.DensifyRequest: {e}"))
                .with_reason(json::MALFORMED_BODY)
        }),
    };
    let resp = match st.shared.densify_admitted(admitted, HTTP, &ctx, received, parse).await {
        Ok(r) => r,
        Err(e) if format == BodyFormat::Json => return status::http_error(&json::error_in_json_terms(e, &body)),
        Err(e) => return status::http_error(&e),
    };
    match format {
        BodyFormat::Protobuf => with_content_type(resp.encode_to_vec().into_response(), PROTOBUF),
        BodyFormat::Json => match json::response_to_json(&resp) {
            Ok(bytes) => with_content_type(bytes.into_response(), JSON),
            Err(e) => status::http_error(&e),
        },
    }
}

/// A refusal at the request's head. A client that sent `Expect:
/// 100-continue` (curl does for bodies over 1 MB) waits for a go-ahead
/// before its body: it is answered at once and sends nothing more. Any other
/// client is sending its body now and reads the answer only after it (a
/// connection closed under it reads as a broken pipe, not as this
/// refusal), so its body is read and dropped first: the transfer is spent,
/// the decode is not.
async fn refuse_at_head(e: &Error, req: Request, body_timeout: Option<Duration>) -> Response {
    let waits = req.headers().get(header::EXPECT).is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"100-continue"));
    if waits {
        let mut resp = status::http_error(e);
        // No 100 Continue was sent, so no body follows; nor another request.
        resp.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
        return resp;
    }
    match read_body(req, body_timeout).await {
        Err(timed_out) => timed_out,
        Ok(_) => status::http_error(e),
    }
}

fn with_content_type(mut resp: Response, content_type: &'static str) -> Response {
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    resp
}

async fn info(State(st): State<Arc<HttpState>>) -> Response {
    match st.shared.core_or_unavailable() {
        Ok(core) => Json(crate::info::Info::of(core)).into_response(),
        Err(e) => status::http_error(&e),
    }
}

async fn live() -> Response {
    Json(serde_json::json!({"live": true})).into_response()
}

async fn ready(State(st): State<Arc<HttpState>>) -> Response {
    let r = st.shared.readiness();
    let code = if r.is_ready() { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    let mut body = serde_json::json!({"ready": r.is_ready(), "state": r.state()});
    if !r.is_ready() {
        body["reason"] = r.reason().into();
    }
    (code, Json(body)).into_response()
}

async fn scrape(State(handle): State<Arc<Option<PrometheusHandle>>>) -> Response {
    match handle.as_ref() {
        Some(handle) => {
            let mut resp = handle.render().into_response();
            resp.headers_mut()
                .insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"));
            resp
        }
        None => status::http_error(&Error::unavailable(
            "no Prometheus recorder: another metrics recorder was installed in this process first",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(ct: Option<&'static str>) -> HeaderMap {
        let mut h = HeaderMap::new();
        if let Some(ct) = ct {
            h.insert(header::CONTENT_TYPE, HeaderValue::from_static(ct));
        }
        h
    }

    #[test]
    fn content_types() {
        assert_eq!(body_format(&headers(Some("application/json"))), Ok(BodyFormat::Json));
        assert_eq!(body_format(&headers(Some("Application/JSON; charset=utf-8"))), Ok(BodyFormat::Json));
        assert_eq!(body_format(&headers(Some("application/x-protobuf"))), Ok(BodyFormat::Protobuf));
        let e = body_format(&headers(Some("text/plain"))).unwrap_err();
        assert_eq!(e.field, "content-type");
        assert!(e.message.contains("\"text/plain\""), "{}", e.message);
        assert!(body_format(&headers(None)).unwrap_err().message.contains("(none)"));
    }
}
