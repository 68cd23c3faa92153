//! Format version 3, frozen: adds emphasis with a drift direction (the wafer feed policy). Its
//! detectors read the plain layout.

use serde::{Deserialize, Serialize};

use super::v1::{self, Outer, Rest};
use super::{v2, ModelFileError};
use crate::filter::{self, detector_width, DetectorLayout};

pub const VERSION: u16 = 3;

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(v1::Deemphasize),
    Emphasize(v1::Emphasize),
    Saliency(v1::Saliency),
    Observe,
    DeemphasizeLastTwo(v2::DeemphasizeLastTwo),
    EmphasizeWithDrift(EmphasizeWithDrift),
}

#[derive(Serialize, Deserialize)]
pub struct EmphasizeWithDrift {
    pub detector: Option<v1::Detector>,
    pub residual_spread: Option<Vec<f32>>,
    pub drift: Vec<f32>,
}

/// Which layout a detector beside a drift direction reads: version 3 knows only the plain one;
/// from version 4 on, one of 3n + 1 inputs reads across the drift.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Layouts {
    Plain,
    AcrossWhenWide,
}

/// Version 3's roles.
pub fn role(role: Role, rest: Rest, outer: Outer) -> Result<filter::Role, ModelFileError> {
    roles(role, rest, outer, Layouts::Plain)
}

/// Version 3's role types, read under `layouts` (version 4 reads the same types).
pub fn roles(role: Role, rest: Rest, outer: Outer, layouts: Layouts) -> Result<filter::Role, ModelFileError> {
    match role {
        Role::Deemphasize(d) => v2::role(v2::Role::Deemphasize(d), rest, outer),
        Role::Emphasize(e) => v2::role(v2::Role::Emphasize(e), rest, outer),
        Role::Saliency(s) => v2::role(v2::Role::Saliency(s), rest, outer),
        Role::Observe => v2::role(v2::Role::Observe, rest, outer),
        Role::DeemphasizeLastTwo(d) => v2::role(v2::Role::DeemphasizeLastTwo(d), rest, outer),
        Role::EmphasizeWithDrift(e) => e.read(rest, outer.input.len(), layouts),
    }
}

impl EmphasizeWithDrift {
    fn read(self, rest: Rest, n: usize, layouts: Layouts) -> Result<filter::Role, ModelFileError> {
        let detector = self
            .detector
            .map(|d| {
                let wide = d.net.layers.first().is_some_and(|l| l.inputs as usize == detector_width(n, true));
                let across = layouts == Layouts::AcrossWhenWide && wide;
                d.read(if across { DetectorLayout::AcrossDrift } else { DetectorLayout::Plain })
            })
            .transpose()?;
        rest.emphasize(detector, self.residual_spread, Some(self.drift))
    }
}
