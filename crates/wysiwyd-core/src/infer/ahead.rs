//! Model work that admitted frames will submit but have not yet.
//!
//! A batcher's backlog holds only what is queued or computing in it. A frame
//! admitted behind others that are still in their CPU stages (or, for
//! MDCNet, still anywhere before their mesh) was forecast as if those were
//! not ahead of it, so the forecast under load was short by about the work
//! of the frames in flight, the calibration had to make that up with a wide
//! factor, and the factor refused frames on a quiet pipeline and let
//! frames in on a busy one. Each admitted frame now adds its expected
//! padded units for each model here and takes them out as it submits to
//! that model (or ends), so admission sees the whole pipeline ahead.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Padded units admitted frames have not yet submitted, per model, and how
/// many admitted frames are in flight.
#[derive(Debug, Default)]
pub struct Ahead {
    ifst: AtomicUsize,
    mdcnet: AtomicUsize,
    frames: AtomicUsize,
}

/// Both models' units, IFST first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Units {
    pub ifst: usize,
    pub mdcnet: usize,
}

fn take(counter: &AtomicUsize, units: usize) {
    // Saturating: the amounts match exactly, but a wrap would make every
    // later forecast infinite.
    let _ = counter.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |v| Some(v.saturating_sub(units)));
}

impl Ahead {
    /// Units not yet submitted by the frames in flight.
    pub fn units(&self) -> Units {
        Units { ifst: self.ifst.load(Ordering::SeqCst), mdcnet: self.mdcnet.load(Ordering::SeqCst) }
    }

    /// Admitted frames in flight (each until its [`Pending`] is dropped).
    pub fn frames(&self) -> usize {
        self.frames.load(Ordering::SeqCst)
    }

    /// An admitted frame's expected units, counted until it submits them.
    pub fn enter(&self, own: Units) -> Pending<'_> {
        self.frames.fetch_add(1, Ordering::SeqCst);
        self.ifst.fetch_add(own.ifst, Ordering::SeqCst);
        self.mdcnet.fetch_add(own.mdcnet, Ordering::SeqCst);
        Pending { ahead: self, own }
    }
}

/// One frame's units in [`Ahead`]; whatever it has not submitted when it
/// is dropped (answered, stopped, cancelled) is taken out then.
#[derive(Debug)]
pub struct Pending<'a> {
    ahead: &'a Ahead,
    own: Units,
}

impl Pending<'_> {
    /// The units of the other frames in flight (not this one's).
    pub fn others(&self) -> Units {
        let all = self.ahead.units();
        Units { ifst: all.ifst.saturating_sub(self.own.ifst), mdcnet: all.mdcnet.saturating_sub(self.own.mdcnet) }
    }

    /// The frame's expected units are now `own` (a degraded frame keeps
    /// only some instances on the learned path).
    pub fn revise(&mut self, own: Units) {
        self.ahead.ifst.fetch_add(own.ifst, Ordering::SeqCst);
        self.ahead.mdcnet.fetch_add(own.mdcnet, Ordering::SeqCst);
        self.ifst_submitted();
        self.mdcnet_submitted();
        self.own = own;
    }

    /// The frame's IFST items are in IFST's batcher now.
    pub fn ifst_submitted(&mut self) {
        take(&self.ahead.ifst, std::mem::take(&mut self.own.ifst));
    }

    /// The frame's meshes are in MDCNet's batcher now.
    pub fn mdcnet_submitted(&mut self) {
        take(&self.ahead.mdcnet, std::mem::take(&mut self.own.mdcnet));
    }
}

impl Drop for Pending<'_> {
    fn drop(&mut self) {
        self.ifst_submitted();
        self.mdcnet_submitted();
        take(&self.ahead.frames, 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_counts_until_it_submits_or_ends() {
        let ahead = Ahead::default();
        let mut a = ahead.enter(Units { ifst: 1000, mdcnet: 300 });
        let b = ahead.enter(Units { ifst: 500, mdcnet: 200 });
        assert_eq!(ahead.units(), Units { ifst: 1500, mdcnet: 500 });
        assert_eq!(ahead.frames(), 2);
        assert_eq!(b.others(), Units { ifst: 1000, mdcnet: 300 });
        a.ifst_submitted();
        assert_eq!(ahead.units(), Units { ifst: 500, mdcnet: 500 });
        // Submitting twice takes nothing more.
        a.ifst_submitted();
        assert_eq!(ahead.units(), Units { ifst: 500, mdcnet: 500 });
        drop(b);
        assert_eq!(ahead.units(), Units { ifst: 0, mdcnet: 300 });
        assert_eq!(ahead.frames(), 1);
        a.mdcnet_submitted();
        drop(a);
        assert_eq!(ahead.units(), Units::default());
        assert_eq!(ahead.frames(), 0);
        // A degraded frame keeps a share.
        let mut c = ahead.enter(Units { ifst: 800, mdcnet: 400 });
        let d = ahead.enter(Units { ifst: 100, mdcnet: 100 });
        c.revise(Units { ifst: 200, mdcnet: 50 });
        assert_eq!(ahead.units(), Units { ifst: 300, mdcnet: 150 });
        assert_eq!(d.others(), Units { ifst: 200, mdcnet: 50 });
        drop(c);
        assert_eq!(ahead.units(), Units { ifst: 100, mdcnet: 100 });
    }
}
