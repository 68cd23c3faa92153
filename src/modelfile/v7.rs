//! Format version 7, frozen: adds emphasis judged by a tracked score (the statistic against a
//! fitted distribution that each stream keeps following: `filter::Tracking`).

use serde::{Deserialize, Serialize};

use super::v1::{self, Outer, Rest};
use super::{v2, v3, v5, v6, ModelFileError};
use crate::filter::{self, Judge, ModelError, Tracking};

pub const VERSION: u16 = 7;

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(v1::Deemphasize),
    Emphasize(v1::Emphasize),
    Saliency(v1::Saliency),
    Observe,
    DeemphasizeLastTwo(v2::DeemphasizeLastTwo),
    EmphasizeWithDrift(v3::EmphasizeWithDrift),
    SaliencyPair(v5::Pair<Role, v5::Rule>),
    SaliencyPairV6(v5::Pair<Role, v6::Rule>),
    EmphasizeTracked(EmphasizeTracked),
}

#[derive(Serialize, Deserialize)]
pub struct EmphasizeTracked {
    pub residual_spread: Option<Vec<f32>>,
    pub drift: Option<Vec<f32>>,
    pub mean: f32,
    pub spread: f32,
    pub smoothing: f32,
    pub memory: f32,
    pub sliding: bool,
}

/// Version 7's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    let older = match role {
        Role::Deemphasize(d) => v6::Role::Deemphasize(d),
        Role::Emphasize(e) => v6::Role::Emphasize(e),
        Role::Saliency(s) => v6::Role::Saliency(s),
        Role::Observe => v6::Role::Observe,
        Role::DeemphasizeLastTwo(d) => v6::Role::DeemphasizeLastTwo(d),
        Role::EmphasizeWithDrift(e) => v6::Role::EmphasizeWithDrift(e),
        Role::SaliencyPair(p) => return p.read(rest, outer, self::role),
        Role::SaliencyPairV6(p) => return p.read(rest, outer, self::role),
        Role::EmphasizeTracked(e) => return e.read(rest),
    };
    v6::role(older, rest, outer)
}

impl EmphasizeTracked {
    fn read(self, rest: Rest) -> Result<filter::Role, ModelFileError> {
        if rest.calibration.is_some() {
            return Err(ModelError::Inconsistent("a tracked score needs no calibration").into());
        }
        let tracking = Tracking::new(self.mean, self.spread, self.smoothing, self.memory)?;
        match rest.emphasize(None, self.residual_spread, self.drift)? {
            filter::Role::Emphasize(e) => {
                let e = e.with_judge(Judge::Tracked(tracking))?;
                Ok(filter::Role::Emphasize(if self.sliding { e.with_sliding_frames()? } else { e }))
            }
            other => Ok(other),
        }
    }
}
