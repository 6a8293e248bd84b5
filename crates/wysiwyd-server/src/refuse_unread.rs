//! A unary gRPC call refused at its headers, its body unread, when a frame
//! like the one its connection sent last could not be answered by the
//! call's deadline.
//!
//! Why: under overload most refusals are `DEADLINE_UNREACHABLE`, decided on
//! the decoded frame (`Core::densify`'s admission). By then the refused 2 MB
//! body has crossed the connection beside the admitted frames' bodies, been
//! copied and decoded; at twice the saturation rate that is more than one
//! refused body per served one, on the same two cores. Refused at the
//! headers, the client stops sending the body (a trailers-only status, as
//! for the frame limits in [`crate::admit_on_arrival`]).
//!
//! What the headers tell: the call's `grpc-timeout` bounds its deadline
//! (the sooner of it and `options.deadline_ms` wins), and a client's frames
//! are alike from one call to the next (a detector's, frame after frame).
//! So the connection's last decoded frame ([`FrameLike`]: its instance
//! count, method and `allow_degrade`) stands in for the unread one, and the
//! call is refused with the error the core's admission gives that frame at
//! that deadline (`Core::refuse_unread`). The time the body would take to
//! arrive only counts against a call read in full, so this is never
//! stricter than reading it.
//!
//! What it cannot see is a frame unlike the last one (fewer instances, a
//! cheaper method, `allow_degrade` newly set). So of the calls a connection
//! would have refused unread in a row, every [`PROBE_EVERY`]th is read
//! instead and decided on its own frame, which then stands for the next
//! calls. Calls without `grpc-timeout`, the first call on a connection, HTTP
//! requests and stream frames are always read.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use wysiwyd_core::core::Core;
use wysiwyd_core::error::Error;
use wysiwyd_core::frame::FrameLike;

/// Of the calls on one connection that would be refused unread in a row,
/// this one is read instead (so a client whose frames changed is judged on
/// them within a few calls).
pub const PROBE_EVERY: u32 = 4;

/// Connections remembered at most; past it the one heard from longest ago
/// is forgotten (its next call is read in full).
pub const MAX_CONNECTIONS: usize = 4096;

#[derive(Clone, Copy, Debug)]
struct Entry {
    like: FrameLike,
    /// Calls refused unread since this connection's last decoded frame.
    unread_in_row: u32,
    heard: Instant,
}

/// The last frame of each connection that sent unary calls.
#[derive(Debug, Default)]
pub struct UnreadRefusals {
    state: Mutex<HashMap<SocketAddr, Entry>>,
}

impl UnreadRefusals {
    /// Notes the frame a unary call on `peer` carried, once decoded.
    pub fn remember(&self, peer: SocketAddr, like: FrameLike) {
        let now = Instant::now();
        let mut map = self.lock();
        if map.len() >= MAX_CONNECTIONS && !map.contains_key(&peer) {
            if let Some(oldest) = map.iter().min_by_key(|(_, e)| e.heard).map(|(p, _)| *p) {
                map.remove(&oldest);
            }
        }
        map.insert(peer, Entry { like, unread_in_row: 0, heard: now });
    }

    /// The refusal for a call on `peer` with `timeout` whose headers
    /// arrived at `arrived`, or `None` to read it. `judge` is the core's
    /// decision on a frame like the connection's last one
    /// ([`Core::refuse_unread`]; a closure so that this is tested without
    /// models).
    pub fn check(
        &self,
        peer: SocketAddr,
        arrived: Instant,
        timeout: Duration,
        judge: impl FnOnce(&FrameLike, Instant) -> Option<Error>,
    ) -> Option<Error> {
        let like = {
            let mut map = self.lock();
            let entry = map.get_mut(&peer)?;
            if entry.unread_in_row + 1 >= PROBE_EVERY {
                // The probe: read in full whatever the judge would say, so it
                // is not asked (a refusal it made would be logged as made).
                entry.unread_in_row = 0;
                entry.heard = Instant::now();
                return None;
            }
            entry.like
        };
        // The lock is not held while the core predicts (it takes its own).
        let err = judge(&like, arrived.checked_add(timeout)?)?;
        let mut map = self.lock();
        let entry = map.get_mut(&peer)?;
        entry.heard = Instant::now();
        entry.unread_in_row += 1;
        Some(err)
    }

    /// [`Self::check`] against `core`.
    pub fn check_on(&self, core: &Core, peer: SocketAddr, arrived: Instant, timeout: Duration) -> Option<Error> {
        self.check(peer, arrived, timeout, |like, deadline| core.refuse_unread(like, deadline))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<SocketAddr, Entry>> {
        // A poisoned lock only means another call panicked holding it; the entries are still whole.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wysiwyd_core::frame::Method;

    const LEARNED: FrameLike = FrameLike { instances: 13, method: Method::Wysiwyd, allow_degrade: false };

    fn busy(_: &FrameLike, _: Instant) -> Option<Error> {
        Some(Error::exhausted("busy").with_reason("DEADLINE_UNREACHABLE"))
    }

    fn peer(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn a_connection_that_has_sent_no_frame_is_read() {
        let r = UnreadRefusals::default();
        let t = Duration::from_millis(50);
        assert!(r.check(peer(1), Instant::now(), t, busy).is_none());
    }

    #[test]
    fn the_last_frame_stands_in_and_every_fourth_refusal_in_a_row_is_read() {
        let r = UnreadRefusals::default();
        let t = Duration::from_millis(50);
        r.remember(peer(1), LEARNED);
        let judged = std::cell::Cell::new(0);
        let counting = |l: &FrameLike, d: Instant| {
            judged.set(judged.get() + 1);
            busy(l, d)
        };
        let refused: Vec<bool> = (0..8).map(|_| r.check(peer(1), Instant::now(), t, counting).is_some()).collect();
        assert_eq!(refused, [true, true, true, false, true, true, true, false]);
        // The probes are read without being judged.
        assert_eq!(judged.get(), 6);
        // Another connection has its own history.
        assert!(r.check(peer(2), Instant::now(), t, busy).is_none());
        // A decoded frame restarts the count.
        r.check(peer(1), Instant::now(), t, busy);
        r.remember(peer(1), LEARNED);
        let refused: Vec<bool> = (0..4).map(|_| r.check(peer(1), Instant::now(), t, busy).is_some()).collect();
        assert_eq!(refused, [true, true, true, false]);
    }

    #[test]
    fn the_judge_sees_the_last_frame_and_the_deadline_the_timeout_bounds() {
        let r = UnreadRefusals::default();
        let like = FrameLike { instances: 3, method: Method::Nearest, allow_degrade: true };
        r.remember(peer(1), like);
        let arrived = Instant::now();
        let mut seen = None;
        let out = r.check(peer(1), arrived, Duration::from_millis(40), |l, d| {
            seen = Some((*l, d));
            None
        });
        assert!(out.is_none(), "a call the judge lets in is read");
        assert_eq!(seen, Some((like, arrived + Duration::from_millis(40))));
    }

    #[test]
    fn the_memory_is_bounded() {
        let r = UnreadRefusals::default();
        for port in 0..(MAX_CONNECTIONS as u16 + 10) {
            r.remember(peer(port), LEARNED);
        }
        assert_eq!(r.lock().len(), MAX_CONNECTIONS);
        assert!(r.lock().contains_key(&peer(MAX_CONNECTIONS as u16 + 9)), "the newest is kept");
    }
}
