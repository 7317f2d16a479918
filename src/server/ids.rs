//! Scan and job ids, parsed at the edge (path segments, form fields, query parameters) into
//! their own types, so that a handler never passes a bare string on and one kind of id is
//! never taken for the other.

use std::fmt;

use super::error::{ApiError, ApiResult, Code};

macro_rules! id_type {
    ($name:ident, $what:literal) => {
        #[doc = concat!("The id of a ", $what, " (a UUID).")]
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub struct $name(uuid::Uuid);

        impl $name {
            /// A new random id.
            pub fn random() -> Self {
                $name(uuid::Uuid::new_v4())
            }
            /// Parse a client's text: 400 `invalid_id` unless it is a UUID.
            pub fn parse(s: &str) -> ApiResult<Self> {
                uuid::Uuid::parse_str(s.trim()).map($name).map_err(|_| ApiError::new(Code::InvalidId, format!("{s:?} is not a UUID")))
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                self.0.fmt(f)
            }
        }
    };
}

id_type!(ScanId, "scan");
id_type!(JobId, "job");
