//! What admission needs to know of a frame, kept from one a connection
//! sent so that its next call can be judged at its headers, before its
//! body is read (`Core::refuse_unread`).

use super::{Frame, Method};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameLike {
    pub instances: usize,
    pub method: Method,
    /// `options.allow_degrade` (the server's policy is added when judged).
    pub allow_degrade: bool,
}

impl FrameLike {
    pub fn of(frame: &Frame) -> Self {
        FrameLike {
            instances: frame.instances.len(),
            method: frame.options.method,
            allow_degrade: frame.options.allow_degrade,
        }
    }
}
