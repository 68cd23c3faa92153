//! The on-disk model format, versions 1 to 6.
//!
//! Layout: an 8-byte magic `EXPECTD\0`, then a little-endian header — format version (u16),
//! model kind (u8 length + UTF-8 name), input rows and columns (u32 each), body length (u64),
//! CRC-32 of the body (u32) — then the body, a postcard encoding of the file types below. The
//! file types are separate from the domain types so the format can change only on purpose.
//!
//! Version 2 adds one role, de-emphasis with the two-frame surprise (`Surprise::LastTwo`). A
//! file is written in the oldest version that holds its model, so every other model's file is
//! byte for byte what version 1 wrote, and a version-1 reader refuses a two-frame model by its
//! version instead of misreading it. Version 3 adds emphasis with a drift direction (the wafer
//! feed policy), in the same way. Version 4 holds nothing new, but a detector of 3n + 1 inputs
//! there reads the difference across the drift (`filter::detector_input`): the version tells a
//! version-3 reader to refuse it rather than report a width error. Version 5 adds two targets
//! tracked at once (the saliency pair: the second target's whole model nested in the role).
//! Version 6 adds the pair rules that version 5 cannot hold: the exchange by summed crossing depth
//! and the side order of a jump from a shared blob.

use std::path::Path;

use ndarray::{Array1, Array2};
use serde::{Deserialize, Serialize};

use crate::filter::{
    reads_across_drift, Axis, Calibration, Detector, Exchange, Expectation, InputRange, Model, ModelError, ModelKind, Pair,
    PairRule, Readout, Role, Saliency, Shape, Surprise, TaskNet,
};
use crate::net::{Activation, Dense, Network};

pub const MAGIC: &[u8; 8] = b"EXPECTD\0";
/// The newest format version, read and written.
pub const FORMAT_VERSION: u16 = 6;
/// The oldest format version read.
pub const OLDEST_VERSION: u16 = 1;

#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    #[error("cannot read or write {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("not an expectd model file (bad magic)")]
    BadMagic,
    #[error("model file is truncated ({0})")]
    Truncated(&'static str),
    #[error(
        "model file format version {found} is not supported (this expectd reads versions {OLDEST_VERSION} to {FORMAT_VERSION})"
    )]
    Version { found: u16 },
    #[error("unknown model kind {0:?}")]
    UnknownKind(String),
    #[error("model file is corrupt: checksum mismatch")]
    Checksum,
    #[error("model file body cannot be decoded: {0}")]
    Decode(String),
    #[error("header says {header} but the body says {body}")]
    HeaderMismatch { header: String, body: String },
    #[error("invalid model: {0}")]
    Invalid(#[from] ModelError),
    /// Any of the above, in a file: the error names it.
    #[error("{path}: {source}")]
    InFile { path: String, source: Box<ModelFileError> },
}

pub fn save(model: &Model, path: &Path) -> Result<(), ModelFileError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ModelFileError::Io { path: dir.display().to_string(), source })?;
    }
    std::fs::write(path, encode(model)?).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })
}

pub fn load(path: &Path) -> Result<Model, ModelFileError> {
    let bytes = std::fs::read(path).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })?;
    decode(&bytes).map_err(|e| ModelFileError::InFile { path: path.display().to_string(), source: Box::new(e) })
}

pub fn encode(model: &Model) -> Result<Vec<u8>, ModelFileError> {
    model.validate()?;
    let body = postcard::to_stdvec(&ModelV1::from(model)).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    let kind = model.kind.name().as_bytes();
    let mut out = Vec::with_capacity(body.len() + 40);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version_needed(model).to_le_bytes());
    out.push(kind.len() as u8);
    out.extend_from_slice(kind);
    out.extend_from_slice(&(model.shape.rows() as u32).to_le_bytes());
    out.extend_from_slice(&(model.shape.cols() as u32).to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// The oldest format version that can hold `model`.
fn version_needed(model: &Model) -> u16 {
    match &model.role {
        Role::Deemphasize { surprise: Surprise::LastTwo { .. }, .. } => 2,
        Role::Emphasize { drift: Some(_), detector: Some(d), .. } if reads_across_drift(d, model.shape.len()) => 4,
        Role::Emphasize { drift: Some(_), .. } => 3,
        Role::SaliencyPair(pair) if PairRuleV5::holds(&pair.rule).is_none() => 6,
        Role::SaliencyPair(_) => 5,
        _ => 1,
    }
}

/// A bounds-checked reader over the header.
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], ModelFileError> {
        if self.0.len() < n {
            return Err(ModelFileError::Truncated(what));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], ModelFileError> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N, what)?);
        Ok(out)
    }
}

pub fn decode(bytes: &[u8]) -> Result<Model, ModelFileError> {
    let mut cur = Cursor(bytes);
    if cur.take(MAGIC.len(), "magic").map_err(|_| ModelFileError::BadMagic)? != MAGIC {
        return Err(ModelFileError::BadMagic);
    }
    let version = u16::from_le_bytes(cur.array("version")?);
    if !(OLDEST_VERSION..=FORMAT_VERSION).contains(&version) {
        return Err(ModelFileError::Version { found: version });
    }
    let kind_len = cur.array::<1>("kind")?[0] as usize;
    let kind_name = String::from_utf8_lossy(cur.take(kind_len, "kind")?).into_owned();
    let kind = ModelKind::from_name(&kind_name).ok_or(ModelFileError::UnknownKind(kind_name))?;
    let rows = u32::from_le_bytes(cur.array("rows")?) as usize;
    let cols = u32::from_le_bytes(cur.array("cols")?) as usize;
    let body_len = u64::from_le_bytes(cur.array("body length")?);
    let crc = u32::from_le_bytes(cur.array("checksum")?);
    let body_len = usize::try_from(body_len).map_err(|_| ModelFileError::Truncated("body"))?;
    let body = cur.take(body_len, "body")?;
    if crc32fast::hash(body) != crc {
        return Err(ModelFileError::Checksum);
    }
    let file: ModelV1 = postcard::from_bytes(body).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    let model = file.into_model()?;
    // Every file is written in the oldest version that holds its model, so any other version in
    // the header is damage (the checksum covers only the body).
    if version_needed(&model) != version {
        return Err(bad("the header's format version is not the one the model's role needs"));
    }
    if model.kind != kind || model.shape.rows() != rows || model.shape.cols() != cols {
        return Err(ModelFileError::HeaderMismatch {
            header: format!("{} {rows}x{cols}", kind.name()),
            body: format!("{} {}x{}", model.kind.name(), model.shape.rows(), model.shape.cols()),
        });
    }
    model.validate()?;
    Ok(model)
}

// ---- file types (version 1; versions 2, 3, 5 and 6 each add a role variant at the end) ----

#[derive(Serialize, Deserialize)]
struct ModelV1 {
    name: String,
    kind: String,
    rows: u32,
    cols: u32,
    range: (f32, f32),
    task: Option<TaskV1>,
    expectation: ExpectationV1,
    role: RoleV1,
    background: Vec<f32>,
    calibration: Option<Vec<f32>>,
}

#[derive(Serialize, Deserialize)]
struct TaskV1 {
    net: NetV1,
    hidden_layers: u32,
    readout: ReadoutV1,
}

#[derive(Serialize, Deserialize)]
enum ReadoutV1 {
    Classes(Vec<String>),
    Gaussian(Vec<(String, u32, u32)>),
}

#[derive(Serialize, Deserialize)]
enum ExpectationV1 {
    TaskHidden(NetV1),
    Predictor(NetV1),
    APriori,
}

#[derive(Serialize, Deserialize)]
enum RoleV1 {
    Deemphasize {
        gain: f32,
    },
    Emphasize {
        detector: Option<(NetV1, Vec<String>)>,
        residual_spread: Option<Vec<f32>>,
    },
    Saliency {
        radius: f32,
        core: f32,
        max_radius: f32,
        growth: f32,
        lost_peak: f32,
    },
    Observe,
    /// Version 2: de-emphasis with `Surprise::LastTwo`. Appended, so that version 1's variants
    /// keep their postcard indices.
    DeemphasizeLastTwo {
        gain: f32,
        darker: f32,
    },
    /// Version 3: emphasis with a drift direction. Appended, as version 2's variant was.
    EmphasizeWithDrift {
        detector: Option<(NetV1, Vec<String>)>,
        residual_spread: Option<Vec<f32>>,
        drift: Vec<f32>,
    },
    /// Version 5: two targets tracked at once. Appended, as the others were.
    SaliencyPair {
        first: SaliencyV1,
        partner: Box<ModelV1>,
        rule: PairRuleV5,
    },
    /// Version 6: two targets tracked at once under a rule version 5 cannot hold. Appended.
    SaliencyPairV6 {
        first: SaliencyV1,
        partner: Box<ModelV1>,
        rule: PairRuleV6,
    },
}

#[derive(Serialize, Deserialize)]
struct SaliencyV1 {
    radius: f32,
    core: f32,
    max_radius: f32,
    growth: f32,
    lost_peak: f32,
}

#[derive(Serialize, Deserialize)]
struct PairRuleV5 {
    edge: f32,
    same_blob: f32,
    exclusion_fit: f32,
    apart: f32,
    exclusion_frames: u32,
    crossed_by: f32,
    crossed_frames: u32,
}

impl PairRuleV5 {
    /// The rule in version 5's fields, if they can hold it (the exchange after frames in a row,
    /// no side order for shared blobs).
    fn holds(r: &PairRule) -> Option<Self> {
        match r.exchange {
            Exchange::Frames { by, frames } if r.shared == 0.0 => Some(PairRuleV5 {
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

#[derive(Serialize, Deserialize)]
struct PairRuleV6 {
    edge: f32,
    same_blob: f32,
    exclusion_fit: f32,
    apart: f32,
    exclusion_frames: u32,
    exchange: ExchangeV6,
    shared: f32,
}

#[derive(Serialize, Deserialize)]
enum ExchangeV6 {
    Frames { by: f32, frames: u32 },
    Depth { margin: f32, depth: u32, jump: u32 },
}

impl From<&PairRule> for PairRuleV6 {
    fn from(r: &PairRule) -> Self {
        PairRuleV6 {
            edge: r.edge,
            same_blob: r.same_blob,
            exclusion_fit: r.exclusion_fit,
            apart: r.apart,
            exclusion_frames: r.exclusion_frames,
            exchange: match r.exchange {
                Exchange::Frames { by, frames } => ExchangeV6::Frames { by, frames },
                Exchange::Depth { margin, depth, jump } => ExchangeV6::Depth { margin, depth, jump },
            },
            shared: r.shared,
        }
    }
}

impl From<PairRuleV6> for PairRule {
    fn from(r: PairRuleV6) -> Self {
        PairRule {
            edge: r.edge,
            same_blob: r.same_blob,
            exclusion_fit: r.exclusion_fit,
            apart: r.apart,
            exclusion_frames: r.exclusion_frames,
            exchange: match r.exchange {
                ExchangeV6::Frames { by, frames } => Exchange::Frames { by, frames },
                ExchangeV6::Depth { margin, depth, jump } => Exchange::Depth { margin, depth, jump },
            },
            shared: r.shared,
        }
    }
}

impl From<&Saliency> for SaliencyV1 {
    fn from(s: &Saliency) -> Self {
        SaliencyV1 { radius: s.radius, core: s.core, max_radius: s.max_radius, growth: s.growth, lost_peak: s.lost_peak }
    }
}

impl From<SaliencyV1> for Saliency {
    fn from(s: SaliencyV1) -> Self {
        Saliency { radius: s.radius, core: s.core, max_radius: s.max_radius, growth: s.growth, lost_peak: s.lost_peak }
    }
}

#[derive(Serialize, Deserialize)]
struct NetV1 {
    layers: Vec<LayerV1>,
}

#[derive(Serialize, Deserialize)]
struct LayerV1 {
    inputs: u32,
    outputs: u32,
    activation: u8,
    weights: Vec<f32>,
    bias: Vec<f32>,
}

fn bad(msg: &str) -> ModelFileError {
    ModelFileError::Decode(msg.to_string())
}

impl From<&Network> for NetV1 {
    fn from(net: &Network) -> Self {
        NetV1 {
            layers: net
                .layers()
                .iter()
                .map(|l| LayerV1 {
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
                .collect(),
        }
    }
}

impl NetV1 {
    fn into_network(self) -> Result<Network, ModelFileError> {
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

impl From<&Model> for ModelV1 {
    fn from(m: &Model) -> Self {
        ModelV1 {
            name: m.name.clone(),
            kind: m.kind.name().to_string(),
            rows: m.shape.rows() as u32,
            cols: m.shape.cols() as u32,
            range: (m.range.low, m.range.high),
            task: m.task.as_ref().map(|t| TaskV1 {
                net: (&t.net).into(),
                hidden_layers: t.hidden_layers as u32,
                readout: match &t.readout {
                    Readout::Classes { labels } => ReadoutV1::Classes(labels.clone()),
                    Readout::Gaussian { axes } => {
                        ReadoutV1::Gaussian(axes.iter().map(|a| (a.name.clone(), a.units as u32, a.pixels as u32)).collect())
                    }
                },
            }),
            expectation: match &m.expectation {
                Expectation::TaskHidden { head } => ExpectationV1::TaskHidden(head.into()),
                Expectation::Predictor { net } => ExpectationV1::Predictor(net.into()),
                Expectation::APriori => ExpectationV1::APriori,
            },
            role: match &m.role {
                Role::Deemphasize { gain, surprise: Surprise::Last } => RoleV1::Deemphasize { gain: *gain },
                Role::Deemphasize { gain, surprise: Surprise::LastTwo { darker } } => {
                    RoleV1::DeemphasizeLastTwo { gain: *gain, darker: *darker }
                }
                Role::Emphasize { detector, residual_spread, drift: None } => RoleV1::Emphasize {
                    detector: detector.as_ref().map(|d| ((&d.net).into(), d.fault_types.clone())),
                    residual_spread: residual_spread.clone(),
                },
                Role::Emphasize { detector, residual_spread, drift: Some(drift) } => RoleV1::EmphasizeWithDrift {
                    detector: detector.as_ref().map(|d| ((&d.net).into(), d.fault_types.clone())),
                    residual_spread: residual_spread.clone(),
                    drift: drift.clone(),
                },
                Role::Saliency(s) => RoleV1::Saliency {
                    radius: s.radius,
                    core: s.core,
                    max_radius: s.max_radius,
                    growth: s.growth,
                    lost_peak: s.lost_peak,
                },
                Role::Observe => RoleV1::Observe,
                Role::SaliencyPair(pair) => {
                    let (first, partner) = ((&pair.first).into(), Box::new((&pair.partner).into()));
                    match PairRuleV5::holds(&pair.rule) {
                        Some(rule) => RoleV1::SaliencyPair { first, partner, rule },
                        None => RoleV1::SaliencyPairV6 { first, partner, rule: (&pair.rule).into() },
                    }
                }
            },
            background: m.background.clone(),
            calibration: m.calibration.as_ref().map(|c| c.values().to_vec()),
        }
    }
}

fn detector_of(file: Option<(NetV1, Vec<String>)>) -> Result<Option<Detector>, ModelFileError> {
    file.map(|(net, fault_types)| Ok(Detector { net: net.into_network()?, fault_types })).transpose()
}

impl ModelV1 {
    fn into_model(self) -> Result<Model, ModelFileError> {
        let kind = ModelKind::from_name(&self.kind).ok_or(ModelFileError::UnknownKind(self.kind))?;
        let task = match self.task {
            Some(t) => Some(TaskNet {
                net: t.net.into_network()?,
                hidden_layers: t.hidden_layers as usize,
                readout: match t.readout {
                    ReadoutV1::Classes(labels) => Readout::Classes { labels },
                    ReadoutV1::Gaussian(axes) => Readout::Gaussian {
                        axes: axes
                            .into_iter()
                            .map(|(name, units, pixels)| Axis { name, units: units as usize, pixels: pixels as usize })
                            .collect(),
                    },
                },
            }),
            None => None,
        };
        let expectation = match self.expectation {
            ExpectationV1::TaskHidden(net) => Expectation::TaskHidden { head: net.into_network()? },
            ExpectationV1::Predictor(net) => Expectation::Predictor { net: net.into_network()? },
            ExpectationV1::APriori => Expectation::APriori,
        };
        let role = match self.role {
            RoleV1::Deemphasize { gain } => Role::Deemphasize { gain, surprise: Surprise::Last },
            RoleV1::DeemphasizeLastTwo { gain, darker } => Role::Deemphasize { gain, surprise: Surprise::LastTwo { darker } },
            RoleV1::Emphasize { detector, residual_spread } => {
                Role::Emphasize { detector: detector_of(detector)?, residual_spread, drift: None }
            }
            RoleV1::EmphasizeWithDrift { detector, residual_spread, drift } => {
                Role::Emphasize { detector: detector_of(detector)?, residual_spread, drift: Some(drift) }
            }
            RoleV1::Saliency { radius, core, max_radius, growth, lost_peak } => {
                Role::Saliency(Saliency { radius, core, max_radius, growth, lost_peak })
            }
            RoleV1::Observe => Role::Observe,
            RoleV1::SaliencyPair { first, partner, rule } => Role::SaliencyPair(Box::new(Pair {
                first: first.into(),
                partner: partner.into_model()?,
                rule: PairRule {
                    edge: rule.edge,
                    same_blob: rule.same_blob,
                    exclusion_fit: rule.exclusion_fit,
                    apart: rule.apart,
                    exclusion_frames: rule.exclusion_frames,
                    exchange: Exchange::Frames { by: rule.crossed_by, frames: rule.crossed_frames },
                    shared: 0.0,
                },
            })),
            RoleV1::SaliencyPairV6 { first, partner, rule } => {
                Role::SaliencyPair(Box::new(Pair { first: first.into(), partner: partner.into_model()?, rule: rule.into() }))
            }
        };
        let (low, high) = self.range;
        if !(low.is_finite() && high.is_finite() && low < high) {
            return Err(bad("input range must be finite and increasing"));
        }
        Ok(Model {
            name: self.name,
            kind,
            shape: Shape::new(self.rows as usize, self.cols as usize)?,
            range: InputRange { low, high },
            task,
            expectation,
            role,
            background: self.background,
            calibration: match self.calibration {
                Some(values) => Some(Calibration::from_normal(values).ok_or_else(|| bad("empty calibration"))?),
                None => None,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::small_deemphasis_model as model;

    fn version(bytes: &[u8]) -> u16 {
        u16::from_le_bytes([bytes[8], bytes[9]])
    }

    #[test]
    fn each_surprise_rule_survives_a_round_trip_in_the_oldest_version_that_holds_it() {
        for (surprise, v) in [(Surprise::Last, 1), (Surprise::LastTwo { darker: 2.0 }, 2)] {
            let m = model(surprise);
            let bytes = encode(&m).unwrap();
            assert_eq!(version(&bytes), v, "{surprise:?}");
            assert_eq!(decode(&bytes).unwrap(), m);
        }
    }

    #[test]
    fn a_two_frame_model_under_a_version_1_header_is_refused() {
        let mut bytes = encode(&model(Surprise::LastTwo { darker: 2.0 })).unwrap();
        bytes[8..10].copy_from_slice(&1u16.to_le_bytes());
        assert!(matches!(decode(&bytes), Err(ModelFileError::Decode(_))));
    }
}
