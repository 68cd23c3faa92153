//! Format version 1, frozen: the body every later version keeps, and the roles it holds
//! (de-emphasis against the last frame, emphasis, one saliency target, observe).
//!
//! A later version's role enum lists these variants again, in this order, before its own: postcard
//! writes a variant as its index, so a body of version-1 roles is the same bytes in every version.
//! The payload types here are shared by the later versions, never changed.

use ndarray::{Array1, Array2};
use serde::{Deserialize, Serialize};

use super::{bad, ModelFileError, ModelKind};
use crate::filter::{self, Calibration, Input, InputRange, Learned, Model, ModelError, Shape, Surprise, TaskNet};
use crate::net::{Activation, Dense, Network};

pub const VERSION: u16 = 1;

/// A model file's body; `R` is the version's role enum.
#[derive(Serialize, Deserialize)]
pub struct Body<R> {
    pub name: String,
    pub kind: String,
    pub rows: u32,
    pub cols: u32,
    pub range: (f32, f32),
    pub task: Option<Task>,
    pub expectation: Expectation,
    pub role: R,
    pub background: Vec<f32>,
    pub calibration: Option<Vec<f32>>,
}

#[derive(Serialize, Deserialize)]
pub enum Role {
    Deemphasize(Deemphasize),
    Emphasize(Emphasize),
    Saliency(Saliency),
    Observe,
}

#[derive(Serialize, Deserialize)]
pub struct Task {
    pub net: Net,
    pub hidden_layers: u32,
    pub readout: Readout,
}

#[derive(Serialize, Deserialize)]
pub enum Readout {
    Classes(Vec<String>),
    /// Per axis: name, output units, pixels.
    Gaussian(Vec<(String, u32, u32)>),
}

#[derive(Serialize, Deserialize)]
pub enum Expectation {
    TaskHidden(Net),
    Predictor(Net),
    APriori,
}

#[derive(Serialize, Deserialize)]
pub struct Net {
    pub layers: Vec<Layer>,
}

#[derive(Serialize, Deserialize)]
pub struct Layer {
    pub inputs: u32,
    pub outputs: u32,
    /// 0 tanh, 1 logistic, 2 linear.
    pub activation: u8,
    /// Row-major, `outputs × inputs`.
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

#[derive(Serialize, Deserialize)]
pub struct Deemphasize {
    pub gain: f32,
}

#[derive(Serialize, Deserialize)]
pub struct Emphasize {
    pub detector: Option<Detector>,
    pub residual_spread: Option<Vec<f32>>,
}

#[derive(Serialize, Deserialize)]
pub struct Detector {
    pub net: Net,
    pub fault_types: Vec<String>,
}

#[derive(Serialize, Deserialize)]
pub struct Saliency {
    pub radius: f32,
    pub core: f32,
    pub max_radius: f32,
    pub growth: f32,
    pub lost_peak: f32,
}

/// What a body says besides its role, read into domain types: the role's conversion takes it.
pub struct Rest {
    pub task: Option<TaskNet>,
    pub expectation: Expectation,
    pub calibration: Option<Calibration>,
}

/// The kind and input of the model being read: what a pair's nested partner must agree with.
pub struct Outer<'a> {
    pub kind: ModelKind,
    pub input: &'a Input,
}

/// Decodes a body of role enum `R` and converts it with `role` (the version's conversion).
pub fn read<R: for<'de> Deserialize<'de>>(
    bytes: &[u8],
    role: impl FnOnce(R, Rest, Outer) -> Result<filter::Role, ModelFileError>,
) -> Result<(ModelKind, Model), ModelFileError> {
    let body: Body<R> = postcard::from_bytes(bytes).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    model(body, role)
}

/// A body's model: the common fields here, its role by `role`.
pub fn model<R>(
    body: Body<R>,
    role: impl FnOnce(R, Rest, Outer) -> Result<filter::Role, ModelFileError>,
) -> Result<(ModelKind, Model), ModelFileError> {
    let kind = ModelKind::from_name(&body.kind).ok_or(ModelFileError::UnknownKind(body.kind))?;
    let (low, high) = body.range;
    let shape = Shape::new(body.rows as usize, body.cols as usize)?;
    let input = Input::new(shape, InputRange { low, high }, body.background)?;
    let calibration = match body.calibration {
        Some(values) => Some(Calibration::from_normal(values).ok_or_else(|| bad("empty or non-finite calibration"))?),
        None => None,
    };
    let rest = Rest { task: body.task.map(Task::into_task).transpose()?, expectation: body.expectation, calibration };
    let role = role(body.role, rest, Outer { kind, input: &input })?;
    Ok((kind, Model::new(body.name, input, role)?))
}

/// Version 1's roles.
pub fn role(role: Role, rest: Rest, _: Outer) -> Result<filter::Role, ModelFileError> {
    match role {
        Role::Deemphasize(d) => d.read(rest),
        Role::Emphasize(e) => e.read(rest),
        Role::Saliency(s) => s.read(rest).map(filter::Role::Saliency),
        Role::Observe => Ok(filter::Role::Observe(filter::Observe::new(rest.learned()?))),
    }
}

impl Rest {
    /// The task network and learned expectation of de-emphasis and observe.
    pub fn learned(self) -> Result<Learned, ModelFileError> {
        let task = self.task.ok_or(ModelError::Inconsistent("a learned expectation needs a task network"))?;
        let expectation = match self.expectation {
            Expectation::TaskHidden(head) => filter::Expectation::TaskHidden { head: head.into_network()? },
            Expectation::Predictor(net) => filter::Expectation::Predictor { net: net.into_network()? },
            Expectation::APriori => return Err(ModelError::Inconsistent("an a-priori expectation needs a saliency role").into()),
        };
        Ok(Learned::new(task, expectation, self.calibration)?)
    }

    /// An emphasise role: no task network, a predictor's expectation, and a detector or the
    /// body's calibration as its judge.
    pub fn emphasize(
        self,
        detector: Option<filter::Detector>,
        residual_spread: Option<Vec<f32>>,
        drift: Option<Vec<f32>>,
    ) -> Result<filter::Role, ModelFileError> {
        if self.task.is_some() {
            return Err(ModelError::Inconsistent("an emphasize model has no task network").into());
        }
        let Expectation::Predictor(net) = self.expectation else {
            return Err(ModelError::Inconsistent("an emphasize model's expectation is a predictor").into());
        };
        let judge = match (detector, self.calibration) {
            (Some(d), None) => filter::Judge::Detector(d),
            (None, c) => filter::Judge::Calibrated(c),
            (Some(_), Some(_)) => return Err(ModelError::Inconsistent("a detector's fault score needs no calibration").into()),
        };
        Ok(filter::Role::Emphasize(filter::Emphasize::new(net.into_network()?, judge, residual_spread, drift)?))
    }
}

impl Deemphasize {
    fn read(self, rest: Rest) -> Result<filter::Role, ModelFileError> {
        Ok(filter::Role::Deemphasize(filter::Deemphasize::new(rest.learned()?, self.gain, Surprise::Last)?))
    }
}

impl Emphasize {
    fn read(self, rest: Rest) -> Result<filter::Role, ModelFileError> {
        let detector = self.detector.map(|d| d.read(filter::DetectorLayout::Plain)).transpose()?;
        rest.emphasize(detector, self.residual_spread, None)
    }
}

impl Detector {
    /// The detector, reading `layout` (which a version's rules decide).
    pub fn read(self, layout: filter::DetectorLayout) -> Result<filter::Detector, ModelFileError> {
        Ok(filter::Detector { net: self.net.into_network()?, fault_types: self.fault_types, layout })
    }
}

impl Saliency {
    /// One saliency target: the body's task network and calibration under this region.
    pub fn read(self, rest: Rest) -> Result<filter::Target, ModelFileError> {
        let task = rest.task.ok_or(ModelError::Inconsistent("a saliency target needs a task network"))?;
        if !matches!(rest.expectation, Expectation::APriori) {
            return Err(ModelError::Inconsistent("a saliency model's expectation is a-priori").into());
        }
        Ok(filter::Target::new(task, self.into(), rest.calibration)?)
    }
}

impl From<Saliency> for filter::Saliency {
    fn from(s: Saliency) -> Self {
        filter::Saliency { radius: s.radius, core: s.core, max_radius: s.max_radius, growth: s.growth, lost_peak: s.lost_peak }
    }
}

impl From<&filter::Saliency> for Saliency {
    fn from(s: &filter::Saliency) -> Self {
        Saliency { radius: s.radius, core: s.core, max_radius: s.max_radius, growth: s.growth, lost_peak: s.lost_peak }
    }
}

impl Task {
    fn into_task(self) -> Result<TaskNet, ModelFileError> {
        let readout = match self.readout {
            Readout::Classes(labels) => filter::Readout::Classes { labels },
            Readout::Gaussian(axes) => filter::Readout::Gaussian {
                axes: axes
                    .into_iter()
                    .map(|(name, units, pixels)| filter::Axis { name, units: units as usize, pixels: pixels as usize })
                    .collect(),
            },
        };
        Ok(TaskNet { net: self.net.into_network()?, hidden_layers: self.hidden_layers as usize, readout })
    }
}

impl From<&TaskNet> for Task {
    fn from(t: &TaskNet) -> Self {
        let readout = match &t.readout {
            filter::Readout::Classes { labels } => Readout::Classes(labels.clone()),
            filter::Readout::Gaussian { axes } => {
                Readout::Gaussian(axes.iter().map(|a| (a.name.clone(), a.units as u32, a.pixels as u32)).collect())
            }
        };
        Task { net: (&t.net).into(), hidden_layers: t.hidden_layers as u32, readout }
    }
}

impl Net {
    pub fn into_network(self) -> Result<Network, ModelFileError> {
        let layers = self
            .layers
            .into_iter()
            .map(|l| {
                let activation = match l.activation {
                    0 => Activation::Tanh,
                    1 => Activation::Logistic,
                    2 => Activation::Linear,
                    _ => return Err(bad("unknown activation")),
                };
                let weights = Array2::from_shape_vec((l.outputs as usize, l.inputs as usize), l.weights)
                    .map_err(|_| bad("layer weights do not match their shape"))?;
                if weights.iter().chain(&l.bias).any(|v| !v.is_finite()) {
                    return Err(bad("non-finite weight"));
                }
                Dense::from_parts(weights, Array1::from(l.bias), activation).map_err(|e| bad(&e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Network::from_layers(layers).map_err(|e| ModelFileError::Invalid(e.into()))
    }
}

impl From<&Network> for Net {
    fn from(net: &Network) -> Self {
        let layers = net
            .layers()
            .iter()
            .map(|l| Layer {
                inputs: l.inputs() as u32,
                outputs: l.outputs() as u32,
                activation: match l.activation() {
                    Activation::Tanh => 0,
                    Activation::Logistic => 1,
                    Activation::Linear => 2,
                },
                weights: l.weights().iter().copied().collect(),
                bias: l.bias().to_vec(),
            })
            .collect();
        Net { layers }
    }
}
