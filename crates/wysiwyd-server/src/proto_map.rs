//! The core's tables in protobuf form: methods (`frame::Method`, proto enum
//! `METHOD_<NAME>`) and stage timings (`frame::with_stages!`, field for
//! field). Derived from the tables, never listed again here.

use crate::proto;
use wysiwyd_core::frame::{Method, StageTimings};

/// The proto enum value of a method.
pub fn method_to_proto(m: Method) -> proto::Method {
    proto::Method::from_str_name(&m.proto_name()).unwrap_or(proto::Method::Unspecified)
}

/// The method of a proto enum value; `Unspecified` is the default method,
/// `None` a number the proto does not define.
pub fn method_from_proto(value: i32) -> Option<Method> {
    match proto::Method::try_from(value).ok()? {
        proto::Method::Unspecified => Some(Method::default()),
        p => Method::ALL.iter().copied().find(|m| method_to_proto(*m) == p),
    }
}

macro_rules! timing_conversions {
    ($($variant:ident $field:ident $name:literal,)*) => {
        pub fn timings_to_proto(t: &StageTimings) -> proto::StageTimings {
            proto::StageTimings { $($field: t.$field,)* }
        }

        /// The inverse of [`timings_to_proto`], for clients reading a response.
        pub fn timings_from_proto(t: proto::StageTimings) -> StageTimings {
            StageTimings { $($field: t.$field,)* }
        }
    };
}

wysiwyd_core::with_stages!(timing_conversions);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_has_its_own_proto_value_and_back() {
        let mut seen = std::collections::HashSet::new();
        for &m in Method::ALL {
            let p = method_to_proto(m);
            assert_ne!(p, proto::Method::Unspecified, "{m:?}");
            assert!(seen.insert(p as i32));
            assert_eq!(method_from_proto(p as i32), Some(m));
        }
        assert_eq!(method_from_proto(0), Some(Method::default()));
        assert_eq!(method_from_proto(99), None);
    }

    #[test]
    fn timings_round_trip() {
        let t = StageTimings { decode_us: 1, mesh_us: 6, total_us: 11, ..StageTimings::default() };
        assert_eq!(timings_from_proto(timings_to_proto(&t)), t);
    }
}
