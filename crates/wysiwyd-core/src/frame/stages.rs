//! The stages a frame's time is split into: the one list that the response's
//! `StageTimings` (proto and JSON), the `stage` metric label, the tracing
//! span fields and the printed tables derive from.

/// Calls `$callback! { Variant field "name", ... }` with one row per stage,
/// in pipeline order, `Total` last. Other crates derive their conversions
/// from the same rows (e.g. the server's proto `StageTimings` mapping), so a
/// stage added here is a compile error wherever it is not handled.
#[macro_export]
macro_rules! with_stages {
    ($callback:ident) => {
        $callback! {
            Receive receive_us "receive",
            Decode decode_us "decode",
            Frustum frustum_us "frustum",
            Split split_us "split",
            IfstQueue ifst_queue_us "ifst_queue",
            IfstCompute ifst_compute_us "ifst_compute",
            Mesh mesh_us "mesh",
            MdcnetQueue mdcnet_queue_us "mdcnet_queue",
            MdcnetCompute mdcnet_compute_us "mdcnet_compute",
            Unproject unproject_us "unproject",
            Encode encode_us "encode",
            Total total_us "total",
        }
    };
}

macro_rules! define_stages {
    ($($variant:ident $field:ident $name:literal,)*) => {
        /// One stage of a frame (`Total` is the whole frame, from receipt to encoded).
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum Stage {
            $($variant,)*
        }

        impl Stage {
            /// In pipeline order, `Total` last.
            pub const ALL: &'static [Stage] = &[$(Stage::$variant),*];

            /// The metric label and the printed name.
            pub fn name(self) -> &'static str {
                match self {
                    $(Stage::$variant => $name,)*
                }
            }
        }

        /// Microseconds per stage of one frame (see the proto's
        /// `StageTimings`); serialised as the HTTP JSON response's `timings`,
        /// field for field. Queue + compute of a model stage is its wall time.
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
        #[serde(default)]
        pub struct StageTimings {
            $(pub $field: u64,)*
        }

        impl StageTimings {
            pub fn get(&self, stage: Stage) -> u64 {
                match stage {
                    $(Stage::$variant => self.$field,)*
                }
            }
        }
    };
}

with_stages!(define_stages);

impl StageTimings {
    /// Sets `total_us`: from the request's receipt to now. The core closes
    /// the frame when its last stage ends; a transport closes it again after
    /// encoding, so the total it reports includes the encode.
    pub fn close(&mut self, received: std::time::Instant) {
        self.total_us = u64::try_from(received.elapsed().as_micros()).unwrap_or(u64::MAX);
    }

    /// (stage, microseconds) in pipeline order, `Total` last.
    pub fn stages(&self) -> impl Iterator<Item = (Stage, u64)> + '_ {
        Stage::ALL.iter().map(move |&s| (s, self.get(s)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stage_reads_its_own_field() {
        let t = StageTimings { split_us: 3, total_us: 9, ..StageTimings::default() };
        let read: Vec<(&str, u64)> = t.stages().filter(|(_, us)| *us > 0).map(|(s, us)| (s.name(), us)).collect();
        assert_eq!(read, [("split", 3), ("total", 9)]);
        assert_eq!(Stage::ALL.last(), Some(&Stage::Total));
        assert_eq!(Stage::ALL.len(), 12);
    }
}
