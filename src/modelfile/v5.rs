//! Format version 5, frozen: adds two targets tracked at once (the saliency pair), the second
//! target's whole model nested in the role, exchanged after frames in a row.

use serde::{Deserialize, Serialize};

use super::v1::{self, Outer, Rest};
use super::{v2, v3, v4, ModelFileError};
use crate::filter::{self, Exchange, ModelError, PairRule};

pub const VERSION: u16 = 5;

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(v1::Deemphasize),
    Emphasize(v1::Emphasize),
    Saliency(v1::Saliency),
    Observe,
    DeemphasizeLastTwo(v2::DeemphasizeLastTwo),
    EmphasizeWithDrift(v3::EmphasizeWithDrift),
    SaliencyPair(Pair<Role, Rule>),
}

/// The first target's region beside the body's task network, the partner as a model of its
/// own (of this version's roles: `R`), and the rule (`P`: this version's, or version 6's).
#[derive(Serialize, Deserialize)]
pub struct Pair<R, P> {
    pub first: v1::Saliency,
    pub partner: Box<v1::Body<R>>,
    pub rule: P,
}

#[derive(Serialize, Deserialize)]
pub struct Rule {
    pub edge: f32,
    pub same_blob: f32,
    pub exclusion_fit: f32,
    pub apart: f32,
    pub exclusion_frames: u32,
    pub crossed_by: f32,
    pub crossed_frames: u32,
}

/// Version 5's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    let older = match role {
        Role::Deemphasize(d) => v4::Role::Deemphasize(d),
        Role::Emphasize(e) => v4::Role::Emphasize(e),
        Role::Saliency(s) => v4::Role::Saliency(s),
        Role::Observe => v4::Role::Observe,
        Role::DeemphasizeLastTwo(d) => v4::Role::DeemphasizeLastTwo(d),
        Role::EmphasizeWithDrift(e) => v4::Role::EmphasizeWithDrift(e),
        Role::SaliencyPair(p) => return p.read(rest, outer, self::role),
    };
    v4::role(older, rest, outer)
}

impl<R, P: Into<PairRule>> Pair<R, P> {
    /// The pair: the first target from the body, the partner from its nested model (read by
    /// `role`), which must be a one-target saliency model of the outer model's kind and input.
    pub fn read(
        self,
        rest: Rest,
        outer: Outer,
        role: impl FnOnce(R, Rest, Outer) -> Result<filter::Role, ModelFileError>,
    ) -> Result<filter::Role, ModelFileError> {
        let first = self.first.read(rest)?;
        let (kind, partner) = v1::model(*self.partner, role)?;
        if kind != outer.kind {
            return Err(ModelError::Inconsistent("a pair's two targets must be of one kind").into());
        }
        if partner.input() != outer.input {
            return Err(
                ModelError::Inconsistent("a pair's two targets must read the same input (shape, range, background)").into()
            );
        }
        let (name, _, role) = partner.into_parts();
        let filter::Role::Saliency(partner) = role else {
            return Err(ModelError::Inconsistent("a pair's partner must be a one-target saliency model").into());
        };
        Ok(filter::Role::Pair(Box::new(filter::Pair::new(first, partner, name, self.rule.into())?)))
    }
}

impl From<Rule> for PairRule {
    fn from(r: Rule) -> Self {
        PairRule {
            edge: r.edge,
            same_blob: r.same_blob,
            exclusion_fit: r.exclusion_fit,
            apart: r.apart,
            exclusion_frames: r.exclusion_frames,
            exchange: Exchange::Frames { by: r.crossed_by, frames: r.crossed_frames },
            shared: 0.0,
        }
    }
}

impl Rule {
    /// The rule in version 5's fields, if they can hold it (the exchange after frames in a row,
    /// no side order for shared blobs).
    pub fn holds(r: &PairRule) -> Option<Self> {
        match r.exchange {
            Exchange::Frames { by, frames } if r.shared == 0.0 => Some(Rule {
                edge: r.edge,
                same_blob: r.same_blob,
                exclusion_fit: r.exclusion_fit,
                apart: r.apart,
                exclusion_frames: r.exclusion_frames,
                crossed_by: by,
                crossed_frames: frames,
            }),
            _ => None,
        }
    }
}
