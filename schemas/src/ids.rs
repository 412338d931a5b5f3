//! Names that become parts of object-store keys. They are validated once, here, so that no
//! user-supplied string can escape its prefix (`../x`, absolute paths, control characters).

use serde::{Deserialize, Serialize};
use std::fmt;

/// Why a name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {what} {}: {reason}", crate::limits::quote(.name))]
pub struct InvalidName {
    pub what: &'static str,
    pub name: String,
    pub reason: &'static str,
}

/// The longest name.
pub const MAX_NAME_CHARS: usize = 128;

/// The rule of [`validate_segment`] as a regular expression (the OpenAPI document's pattern).
pub const NAME_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9._-]*$";

/// Checks that `name` is a safe single key segment: 1..=128 characters of `[A-Za-z0-9._-]`,
/// not starting with `.` (so neither `.` nor `..` nor hidden names).
pub fn validate_segment(what: &'static str, name: &str) -> Result<(), InvalidName> {
    let refuse = |reason| {
        Err(InvalidName {
            what,
            name: name.to_string(),
            reason,
        })
    };
    if name.is_empty() {
        return refuse("must not be empty");
    }
    if name.len() > MAX_NAME_CHARS {
        return refuse("must be at most 128 characters");
    }
    if name.starts_with('.') {
        return refuse("must not start with '.'");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return refuse("may only contain letters, digits, '.', '_' and '-'");
    }
    Ok(())
}

macro_rules! segment_name {
    ($(#[$doc:meta])* $type:ident, $what:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $type(String);

        impl $type {
            /// Validates and wraps a name.
            pub fn new(name: impl Into<String>) -> Result<Self, InvalidName> {
                let name = name.into();
                validate_segment($what, &name)?;
                Ok(Self(name))
            }

            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        /// A string of the rule of [`validate_segment`], as the OpenAPI document says it.
        impl utoipa::PartialSchema for $type {
            fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::schema::Type::String)
                    .min_length(Some(1))
                    .max_length(Some(MAX_NAME_CHARS))
                    .pattern(Some(NAME_PATTERN))
                    .into()
            }
        }

        impl utoipa::ToSchema for $type {}

        impl TryFrom<String> for $type {
            type Error = InvalidName;
            fn try_from(name: String) -> Result<Self, InvalidName> {
                Self::new(name)
            }
        }

        impl From<$type> for String {
            fn from(name: $type) -> String {
                name.0
            }
        }

        impl fmt::Display for $type {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl std::str::FromStr for $type {
            type Err = InvalidName;
            fn from_str(name: &str) -> Result<Self, InvalidName> {
                Self::new(name)
            }
        }
    };
}

segment_name!(
    /// A dataset name, e.g. `lerf_ovs` or `synth-tiny`.
    DatasetName,
    "dataset name"
);
segment_name!(
    /// A scene name within a dataset, e.g. `figurines`.
    SceneName,
    "scene name"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_ordinary_names() {
        for name in ["figurines", "waldo_kitchen", "synth-tiny", "scene.v2", "A1"] {
            assert!(SceneName::new(name).is_ok(), "{name}");
        }
    }

    #[test]
    fn refuses_path_like_and_odd_names() {
        for name in [
            "", "..", ".", "../x", "a/b", "/abs", ".hidden", "a b", "a\0b", "é",
        ] {
            let error = SceneName::new(name).unwrap_err();
            assert_eq!(error.what, "scene name");
        }
        assert!(SceneName::new("x".repeat(129)).is_err());
    }

    #[test]
    fn serde_validates() {
        let ok: DatasetName = serde_json::from_str("\"lerf_ovs\"").unwrap();
        assert_eq!(ok.as_str(), "lerf_ovs");
        assert!(serde_json::from_str::<DatasetName>("\"../etc\"").is_err());
    }
}
