//! Format version 4, frozen: version 3's types, but a detector of 3n + 1 inputs beside a drift
//! direction reads the difference across the drift (`filter::detector_input`). The version
//! tells a version-3 reader to refuse such a file rather than report a width error.

use super::v1::{Outer, Rest};
use super::{v3, ModelFileError};
use crate::filter;

pub const VERSION: u16 = 4;

pub use v3::Role;

/// Version 4's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    v3::roles(role, rest, outer, v3::Layouts::AcrossWhenWide)
}
