//! The densification methods: the one list every spelling derives from (the
//! proto enum `METHOD_<NAME>`, the JSON and CLI names, the metric label, the
//! response's `method`).

/// One row per method: variant, name, what it does.
macro_rules! methods {
    ($($(#[$doc:meta])* $variant:ident => $name:literal,)*) => {
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
        pub enum Method {
            $($(#[$doc])* $variant,)*
        }

        impl Method {
            /// Every method, the default (the paper's) first.
            pub const ALL: &'static [Method] = &[$(Method::$variant),*];

            /// The lowercase name used on the CLI, in JSON and as the metric label.
            pub fn name(self) -> &'static str {
                match self {
                    $(Method::$variant => $name,)*
                }
            }
        }
    };
}

methods! {
    /// IFST + MDCNet, the paper's method.
    #[default]
    Wysiwyd => "wysiwyd",
    /// MVP-style: each sampled mask pixel takes the depth of the nearest
    /// projected lidar point of the same mask.
    Nearest => "nearest",
    /// IP-Basic-style morphological completion on the mask region.
    IpBasic => "ipbasic",
}

impl Method {
    pub fn parse(s: &str) -> Option<Method> {
        Method::ALL.iter().copied().find(|m| m.name() == s)
    }

    /// `"wysiwyd", "nearest" or "ipbasic"`, for error messages.
    pub fn choices() -> String {
        let names: Vec<String> = Method::ALL.iter().map(|m| format!("{:?}", m.name())).collect();
        match names.split_last() {
            Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
            _ => names.concat(),
        }
    }

    /// The protobuf enum value's name, `METHOD_<NAME>` (proto/wysiwyd/v1/densify.proto).
    pub fn proto_name(self) -> String {
        format!("METHOD_{}", self.name().to_ascii_uppercase())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_the_default_comes_first() {
        for &m in Method::ALL {
            assert_eq!(Method::parse(m.name()), Some(m));
        }
        assert_eq!(Method::ALL.first(), Some(&Method::default()));
        assert_eq!(Method::parse("IPBASIC"), None);
        assert_eq!(Method::choices(), r#""wysiwyd", "nearest" or "ipbasic""#);
        assert_eq!(Method::IpBasic.proto_name(), "METHOD_IPBASIC");
    }
}
