//! Frame limits at the transport: how many frames the service holds at
//! once, in all and per client connection, so one client flooding cannot
//! take every slot (or fill the model queues) and starve the others.
//!
//! - **Global**: the drain's in-flight count ([`crate::process::Shared`])
//!   is the one counter; a frame that would take it past the limit is
//!   refused at once, RESOURCE_EXHAUSTED (HTTP 429) with reason
//!   [`TOO_MANY_FRAMES`] and a retry hint, before it is decoded. The limit
//!   adapts to the frames answered on time, between
//!   `--min-in-flight-frames` and `--max-in-flight-frames`
//!   ([`crate::in_flight_limit`]; `--in-flight-limit fixed`: the max).
//! - **Per connection** (`--max-frames-per-connection`): frames in flight
//!   per peer socket address (ip and port: one TCP connection, so one
//!   HTTP/2 connection with all its gRPC calls and streams; an HTTP/1
//!   connection has at most one request at a time anyway), and, while a
//!   second connection sends, never all of the global limit's slots
//!   ([`connection_cap`]). Over it:
//!   RESOURCE_EXHAUSTED, reason [`TOO_MANY_FRAMES_ON_CONNECTION`]. The peer
//!   address is what tonic hands each request (`remote_addr`), the same
//!   with TLS and without; a frame whose peer is unknown is not limited per
//!   connection (only globally).
//! - **Per stream** (`--max-frames-per-stream`): frames of one
//!   `DensifyStream` processed at once. Past it the stream stops reading
//!   (backpressure, not an error: the client's sends wait on HTTP/2 flow
//!   control), see [`crate::grpc`]. A stream's frames also count against
//!   its connection's and the global limit, and are refused in-band
//!   (`FrameError`) over those.
//!
//! The defaults are far above what one KITTI client sends (10-20 frames/s,
//! a few in flight): 64 frames per connection, times ~13 instances a KITTI
//! frame, stays under the 1,024-instance IFST queue, so one connection
//! alone cannot fill it.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wysiwyd_core::error::Error;

/// Reason of a frame refused because the service holds `--max-in-flight-frames` already.
pub const TOO_MANY_FRAMES: &str = "TOO_MANY_FRAMES";
/// Reason of a frame refused because its connection holds `--max-frames-per-connection` already.
pub const TOO_MANY_FRAMES_ON_CONNECTION: &str = "TOO_MANY_FRAMES_ON_CONNECTION";

/// How long a client refused by a frame limit is told to wait: about one
/// frame's service time, by when a slot is likely free.
pub const RETRY_AFTER: Duration = Duration::from_millis(50);

/// The limits on frames in flight (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameLimits {
    /// Frames in flight over every transport together: the most.
    pub max_in_flight: usize,
    /// ... and the least the adaptive limit falls to.
    pub min_in_flight: usize,
    /// Adapt the global limit to frames answered on time (false: `max_in_flight`).
    pub adaptive: bool,
    /// Frames in flight from one client connection (peer socket address).
    pub per_connection: usize,
    /// Frames of one `DensifyStream` processed at once (more wait).
    pub per_stream: usize,
}

impl Default for FrameLimits {
    fn default() -> Self {
        FrameLimits { max_in_flight: 256, min_in_flight: 4, adaptive: true, per_connection: 64, per_stream: 4 }
    }
}

pub fn too_many_frames(limit: usize, adaptive: bool) -> Error {
    let which = if adaptive {
        "the adaptive limit, lowered while frames miss their deadlines; at most --max-in-flight-frames"
    } else {
        "--max-in-flight-frames"
    };
    Error::exhausted(format!(
        "the service holds its limit of {limit} frames in flight ({which}): \
         this frame was not taken; retry after the RetryInfo delay"
    ))
    .with_reason(TOO_MANY_FRAMES)
    .with_retry_after(RETRY_AFTER)
}

/// The most frames one connection may hold: `--max-frames-per-connection`,
/// and, while the service is `shared` (another connection sent a frame
/// within [`SHARED_WINDOW`]), never every slot of the global limit (all but
/// one of them), so a flood on one connection, whose late frames may have
/// cut the adaptive limit to a few slots, still leaves a slot for another
/// client. A lone client may use every slot.
pub fn connection_cap(per_connection: usize, global: usize, shared: bool) -> usize {
    if shared {
        per_connection.min(global.saturating_sub(1).max(1))
    } else {
        per_connection
    }
}

/// How long after a frame from a second connection the service counts as
/// shared (see [`connection_cap`]): a refused client retries after
/// [`RETRY_AFTER`], so this covers many retries.
pub const SHARED_WINDOW: Duration = Duration::from_secs(1);

pub fn too_many_on_connection(cap: usize, per_connection: usize) -> Error {
    let which = if cap < per_connection {
        "all but one of the service's frame slots now (its adaptive limit is low; --max-frames-per-connection is higher)"
    } else {
        "--max-frames-per-connection"
    };
    Error::exhausted(format!(
        "this connection holds its limit of {cap} frames in flight ({which}): \
         this frame was not taken; wait for an answer before sending more, or retry after the RetryInfo delay"
    ))
    .with_reason(TOO_MANY_FRAMES_ON_CONNECTION)
    .with_retry_after(RETRY_AFTER)
}

/// Frames in flight per peer address. An address with none has no entry,
/// so the map holds only the connections with work in flight.
#[derive(Debug, Default)]
pub struct ConnectionSlots {
    state: Mutex<Slots>,
}

/// The counts, and which connection sent the last frame and until when the
/// service counts as shared by more than one: one lock for all of it.
#[derive(Debug, Default)]
struct Slots {
    counts: HashMap<SocketAddr, usize>,
    last_peer: Option<SocketAddr>,
    shared_until: Option<Instant>,
}

/// One frame's slot on its connection, given back when dropped.
#[derive(Debug)]
pub struct ConnectionSlot {
    slots: Arc<ConnectionSlots>,
    peer: SocketAddr,
}

impl ConnectionSlots {
    /// Notes a frame from `peer`, before any limit is checked (a frame the
    /// global limit refuses counts too: that is the client being starved);
    /// true while the service is shared (see [`connection_cap`]).
    pub fn note(&self, peer: SocketAddr) -> bool {
        let now = Instant::now();
        let mut s = self.lock();
        if s.counts.keys().any(|p| *p != peer) || s.last_peer.is_some_and(|p| p != peer) {
            s.shared_until = Some(now + SHARED_WINDOW);
        }
        s.last_peer = Some(peer);
        s.shared_until.is_some_and(|until| now < until)
    }

    /// Takes a slot for a frame from `peer`, unless it holds `limit` already.
    pub fn try_take(self: &Arc<Self>, peer: SocketAddr, limit: usize) -> Option<ConnectionSlot> {
        let counts = &mut self.lock().counts;
        let n = counts.entry(peer).or_insert(0);
        if *n >= limit {
            if *n == 0 {
                counts.remove(&peer);
            }
            return None;
        }
        *n += 1;
        Some(ConnectionSlot { slots: self.clone(), peer })
    }

    /// Frames in flight from `peer`.
    pub fn held(&self, peer: SocketAddr) -> usize {
        self.lock().counts.get(&peer).copied().unwrap_or(0)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Slots> {
        // A poisoned lock only means another frame panicked holding it; the counts are still whole.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl ConnectionSlot {
    /// The connection this slot is on.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }
}

impl Drop for ConnectionSlot {
    fn drop(&mut self) {
        let counts = &mut self.slots.lock().counts;
        if let Some(n) = counts.get_mut(&self.peer) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                counts.remove(&self.peer);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_connection_never_holds_every_global_slot_while_others_send() {
        assert_eq!(connection_cap(64, 256, true), 64);
        assert_eq!(connection_cap(64, 16, true), 15);
        assert_eq!(connection_cap(64, 4, true), 3);
        assert_eq!(connection_cap(64, 1, true), 1, "a limit of one frame is one frame");
        assert_eq!(connection_cap(64, 4, false), 64, "a lone client is held by the global limit alone");
        assert!(too_many_on_connection(3, 64).message.contains("all but one"));
        assert!(too_many_on_connection(4, 4).message.contains("--max-frames-per-connection"));
    }

    #[test]
    fn the_service_is_shared_once_a_second_connection_sends() {
        let slots = Arc::new(ConnectionSlots::default());
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:4001".parse().unwrap();
        assert!(!slots.note(a) && !slots.note(a), "one client alone");
        assert!(slots.note(b), "a second one");
        assert!(slots.note(a), "and the first one's next frame sees it");
        let held = slots.try_take(b, 4).unwrap();
        assert!(slots.note(a), "another connection holds a frame");
        drop(held);
    }

    #[test]
    fn a_connection_gets_at_most_its_limit_and_the_slots_come_back() {
        let slots = Arc::new(ConnectionSlots::default());
        let a: SocketAddr = "127.0.0.1:4000".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:4001".parse().unwrap();
        let held: Vec<_> = (0..3).map(|_| slots.try_take(a, 3).unwrap()).collect();
        assert!(slots.try_take(a, 3).is_none(), "a fourth frame on a full connection");
        let other = slots.try_take(b, 3).expect("another connection is not affected");
        assert_eq!((slots.held(a), slots.held(b)), (3, 1));
        drop(held);
        drop(other);
        assert_eq!((slots.held(a), slots.held(b)), (0, 0));
        assert!(slots.lock().counts.is_empty(), "idle connections leave no entry");
        assert!(slots.try_take(a, 0).is_none(), "limit 0 takes nothing");
        assert!(slots.lock().counts.is_empty());
    }

    #[test]
    fn the_refusals_are_resource_exhausted_with_their_reason_and_a_retry_hint() {
        for (e, reason) in
            [(too_many_frames(8, true), TOO_MANY_FRAMES), (too_many_on_connection(2, 2), TOO_MANY_FRAMES_ON_CONNECTION)]
        {
            assert_eq!(e.kind, wysiwyd_core::error::ErrorKind::ResourceExhausted);
            assert_eq!(e.reason(), reason);
            assert_eq!(e.retry_after, Some(RETRY_AFTER));
        }
    }
}
