//! Format version 6, frozen: adds the pair rules version 5 cannot hold, the exchange by summed
//! crossing depth and the side order of a jump from a shared blob.

use serde::{Deserialize, Serialize};

use super::v1::{self, Outer, Rest};
use super::{v2, v3, v5, ModelFileError};
use crate::filter::{self, PairRule};

pub const VERSION: u16 = 6;

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(v1::Deemphasize),
    Emphasize(v1::Emphasize),
    Saliency(v1::Saliency),
    Observe,
    DeemphasizeLastTwo(v2::DeemphasizeLastTwo),
    EmphasizeWithDrift(v3::EmphasizeWithDrift),
    SaliencyPair(v5::Pair<Role, v5::Rule>),
    SaliencyPairV6(v5::Pair<Role, Rule>),
}

#[derive(Serialize, Deserialize)]
pub struct Rule {
    pub edge: f32,
    pub same_blob: f32,
    pub exclusion_fit: f32,
    pub apart: f32,
    pub exclusion_frames: u32,
    pub exchange: Exchange,
    pub shared: f32,
}

#[derive(Serialize, Deserialize)]
pub enum Exchange {
    Frames { by: f32, frames: u32 },
    Depth { margin: f32, depth: u32, jump: u32 },
}

/// Version 6's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    let older = match role {
        Role::Deemphasize(d) => v5::Role::Deemphasize(d),
        Role::Emphasize(e) => v5::Role::Emphasize(e),
        Role::Saliency(s) => v5::Role::Saliency(s),
        Role::Observe => v5::Role::Observe,
        Role::DeemphasizeLastTwo(d) => v5::Role::DeemphasizeLastTwo(d),
        Role::EmphasizeWithDrift(e) => v5::Role::EmphasizeWithDrift(e),
        Role::SaliencyPair(p) => return p.read(rest, outer, self::role),
        Role::SaliencyPairV6(p) => return p.read(rest, outer, self::role),
    };
    v5::role(older, rest, outer)
}

impl From<Rule> for PairRule {
    fn from(r: Rule) -> Self {
        PairRule {
            edge: r.edge,
            same_blob: r.same_blob,
            exclusion_fit: r.exclusion_fit,
            apart: r.apart,
            exclusion_frames: r.exclusion_frames,
            exchange: match r.exchange {
                Exchange::Frames { by, frames } => filter::Exchange::Frames { by, frames },
                Exchange::Depth { margin, depth, jump } => filter::Exchange::Depth { margin, depth, jump },
            },
            shared: r.shared,
        }
    }
}

impl From<&PairRule> for Rule {
    fn from(r: &PairRule) -> Self {
        Rule {
            edge: r.edge,
            same_blob: r.same_blob,
            exclusion_fit: r.exclusion_fit,
            apart: r.apart,
            exclusion_frames: r.exclusion_frames,
            exchange: match r.exchange {
                filter::Exchange::Frames { by, frames } => Exchange::Frames { by, frames },
                filter::Exchange::Depth { margin, depth, jump } => Exchange::Depth { margin, depth, jump },
            },
            shared: r.shared,
        }
    }
}
