//! Format version 2, frozen: adds de-emphasis with the two-frame surprise
//! (`Surprise::LastTwo`).

use serde::{Deserialize, Serialize};

use super::v1::{self, Outer, Rest};
use super::ModelFileError;
use crate::filter::{self, Surprise};

pub const VERSION: u16 = 2;

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(v1::Deemphasize),
    Emphasize(v1::Emphasize),
    Saliency(v1::Saliency),
    Observe,
    DeemphasizeLastTwo(DeemphasizeLastTwo),
}

#[derive(Serialize, Deserialize)]
pub struct DeemphasizeLastTwo {
    pub gain: f32,
    pub darker: f32,
}

/// Version 2's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    match role {
        Role::Deemphasize(d) => v1::role(v1::Role::Deemphasize(d), rest, outer),
        Role::Emphasize(e) => v1::role(v1::Role::Emphasize(e), rest, outer),
        Role::Saliency(s) => v1::role(v1::Role::Saliency(s), rest, outer),
        Role::Observe => v1::role(v1::Role::Observe, rest, outer),
        Role::DeemphasizeLastTwo(d) => d.read(rest),
    }
}

impl DeemphasizeLastTwo {
    fn read(self, rest: Rest) -> Result<filter::Role, ModelFileError> {
        let surprise = Surprise::LastTwo { darker: self.darker };
        Ok(filter::Role::Deemphasize(filter::Deemphasize::new(rest.learned()?, self.gain, surprise)?))
    }
}
