//! A frame's deadline as the stages see it: checked at every stage
//! boundary and, inside the per-instance loops of the CPU stages, before
//! each instance, so a frame past its deadline stops where it is and is
//! answered DEADLINE_EXCEEDED instead of being finished for nobody.

use crate::error::{Error, Result};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Deadline(pub Option<Instant>);

impl Deadline {
    /// No deadline: every check passes (the offline tools).
    pub const NONE: Deadline = Deadline(None);

    /// `Err(DEADLINE_EXCEEDED)` naming `stage` once the deadline has passed.
    pub fn check(self, stage: &str) -> Result<()> {
        match self.0 {
            Some(d) if Instant::now() >= d => Err(Error::deadline(format!(
                "the deadline passed {stage}; the frame was stopped there, nothing after it was computed"
            ))
            .with_reason("DEADLINE_EXCEEDED")),
            _ => Ok(()),
        }
    }

    /// Time left from `now` (zero once passed); `None` without a deadline.
    pub fn remaining(self, now: Instant) -> Option<Duration> {
        self.0.map(|d| d.saturating_duration_since(now))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;

    #[test]
    fn a_passed_deadline_names_the_stage() {
        assert!(Deadline::NONE.check("anywhere").is_ok());
        let now = Instant::now();
        assert!(Deadline(Some(now + Duration::from_secs(60))).check("in split").is_ok());
        let e = Deadline(Some(now)).check("after the frustum stage").unwrap_err();
        assert_eq!(e.kind, ErrorKind::DeadlineExceeded);
        assert!(e.message.contains("after the frustum stage"), "{e}");
        assert_eq!(Deadline(Some(now)).remaining(now + Duration::from_secs(1)), Some(Duration::ZERO));
    }
}
