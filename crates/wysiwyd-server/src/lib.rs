//! The wysiwyd transports: gRPC (tonic) and HTTP (axum), thin over the
//! serving core (`wysiwyd-core`).
//!
//! Every request, whatever its wire form, takes the same path:
//! wire bytes -> `proto::DensifyRequest` (HTTP-JSON is first converted into
//! that message, see [`json`]) -> [`decode::decode_request`] (the one place
//! requests are validated) -> `Core::densify` -> [`encode::encode_response`]
//! -> wire bytes. Errors are mapped to gRPC codes and HTTP statuses only in
//! [`status`], so both transports reject the same input with the same words.
#![forbid(unsafe_code)]

pub mod admit_on_arrival;
pub mod auth;
pub mod decode;
pub mod drain;
pub mod encode;
pub mod exporter;
pub mod fuzzing;
pub mod grpc;
pub mod http;
pub mod in_flight_limit;
pub mod info;
pub mod json;
pub mod limits;
pub mod otlp;
pub mod process;
pub mod proto_map;
pub mod refuse_unread;
pub mod request_context;
pub mod server;
pub mod status;
pub mod tls;
pub mod transport;

pub use limits::FrameLimits;
pub use server::{bind, serve, start, ServeConfig, Servers};
pub use tls::TlsPaths;
pub use transport::TransportConfig;
pub use wysiwyd_proto as proto;
