//! The `wysiwyd.v1` API, generated from `proto/wysiwyd/v1/densify.proto`:
//! messages (prost), the `Densifier` client and server stubs (tonic), and
//! the canonical proto3 JSON mapping of every message (pbjson: `serde`
//! `Serialize` writes lowerCamelCase, uint64 as strings, enums by name,
//! bytes as base64, defaults omitted; `Deserialize` also takes the proto
//! field names, numbers for enums and 64-bit integers as numbers or strings).
//! Nothing here knows about the pipeline; `wysiwyd-server` converts these
//! messages to and from the core's types.
#![forbid(unsafe_code)]
#![allow(clippy::all, clippy::pedantic)]

tonic::include_proto!("wysiwyd.v1");
include!(concat!(env!("OUT_DIR"), "/wysiwyd.v1.serde.rs"));

/// Encoded descriptor set, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("wysiwyd_descriptor");

/// Largest gRPC message either side sends or accepts: the server's response
/// limit (merged clouds of big frames with many instances), and what a
/// client should allow for receiving. Requests are held to a tighter limit
/// derived from the server's `max_points`.
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;
