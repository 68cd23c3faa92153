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
    detector_width, Axis, Calibration, Deemphasize, Detector, DetectorLayout, Emphasize, Exchange, Expectation, Input,
    InputRange, Judge, Learned, Model, ModelError, Observe, Pair, PairRule, Readout, Role, Saliency, Shape, Surprise, Target,
    TaskNet,
};
use crate::net::{Activation, Dense, Network};

pub const MAGIC: &[u8; 8] = b"EXPECTD\0";

/// What a model is for, as the application names it: metadata of its file and of the catalogue
/// (the core knows nothing of applications).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKind {
    Cross,
    Lane,
    Wafer,
    Hand,
    Trace,
}

impl ModelKind {
    pub const ALL: [ModelKind; 5] = [ModelKind::Cross, ModelKind::Lane, ModelKind::Wafer, ModelKind::Hand, ModelKind::Trace];

    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Cross => "cross",
            ModelKind::Lane => "lane",
            ModelKind::Wafer => "wafer",
            ModelKind::Hand => "hand",
            ModelKind::Trace => "trace",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// A model and the kind its file names.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelFile {
    pub kind: ModelKind,
    pub model: Model,
}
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
}

pub fn save(file: &ModelFile, path: &Path) -> Result<(), ModelFileError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ModelFileError::Io { path: dir.display().to_string(), source })?;
    }
    std::fs::write(path, encode(file)?).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })
}

pub fn load(path: &Path) -> Result<ModelFile, ModelFileError> {
    let bytes = std::fs::read(path).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })?;
    decode(&bytes)
}

pub fn encode(file: &ModelFile) -> Result<Vec<u8>, ModelFileError> {
    let model = &file.model;
    let body = postcard::to_stdvec(&ModelV1::of(model, file.kind)).map_err(|e| ModelFileError::Decode(e.to_string()))?;
    let kind = file.kind.name().as_bytes();
    let mut out = Vec::with_capacity(body.len() + 40);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version_needed(model).to_le_bytes());
    out.push(kind.len() as u8);
    out.extend_from_slice(kind);
    out.extend_from_slice(&(model.shape().rows() as u32).to_le_bytes());
    out.extend_from_slice(&(model.shape().cols() as u32).to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// The oldest format version that can hold `model`.
fn version_needed(model: &Model) -> u16 {
    match model.role() {
        Role::Deemphasize(d) => match d.surprise() {
            Surprise::Last => 1,
            Surprise::LastTwo { .. } => 2,
        },
        Role::Observe(_) | Role::Saliency(_) => 1,
        Role::Emphasize(e) => match (e.drift(), e.detector().map(|d| d.layout)) {
            (None, _) => 1,
            (Some(_), Some(DetectorLayout::AcrossDrift)) => 4,
            (Some(_), _) => 3,
        },
        Role::Pair(pair) => match PairRuleV5::holds(pair.rule()) {
            Some(_) => 5,
            None => 6,
        },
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

pub fn decode(bytes: &[u8]) -> Result<ModelFile, ModelFileError> {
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
    let (body_kind, model) = file.into_model()?;
    // Every file is written in the oldest version that holds its model, so any other version in
    // the header is damage (the checksum covers only the body).
    if version_needed(&model) != version {
        return Err(bad("the header's format version is not the one the model's role needs"));
    }
    let shape = model.shape();
    if body_kind != kind || shape.rows() != rows || shape.cols() != cols {
        return Err(ModelFileError::HeaderMismatch {
            header: format!("{} {rows}x{cols}", kind.name()),
            body: format!("{} {}x{}", body_kind.name(), shape.rows(), shape.cols()),
        });
    }
    Ok(ModelFile { kind, model })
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

impl TaskV1 {
    fn of(t: &TaskNet) -> Self {
        TaskV1 {
            net: (&t.net).into(),
            hidden_layers: t.hidden_layers as u32,
            readout: match &t.readout {
                Readout::Classes { labels } => ReadoutV1::Classes(labels.clone()),
                Readout::Gaussian { axes } => {
                    ReadoutV1::Gaussian(axes.iter().map(|a| (a.name.clone(), a.units as u32, a.pixels as u32)).collect())
                }
            },
        }
    }

    fn into_task(self) -> Result<TaskNet, ModelFileError> {
        Ok(TaskNet {
            net: self.net.into_network()?,
            hidden_layers: self.hidden_layers as usize,
            readout: match self.readout {
                ReadoutV1::Classes(labels) => Readout::Classes { labels },
                ReadoutV1::Gaussian(axes) => Readout::Gaussian {
                    axes: axes
                        .into_iter()
                        .map(|(name, units, pixels)| Axis { name, units: units as usize, pixels: pixels as usize })
                        .collect(),
                },
            },
        })
    }
}

/// What a learned role's file parts say: its task network, expectation and calibration.
fn learned_parts(l: &Learned) -> (Option<TaskV1>, ExpectationV1, Option<Vec<f32>>) {
    let expectation = match l.expectation() {
        Expectation::TaskHidden { head } => ExpectationV1::TaskHidden(head.into()),
        Expectation::Predictor { net } => ExpectationV1::Predictor(net.into()),
    };
    (Some(TaskV1::of(l.task())), expectation, l.calibration().map(|c| c.values().to_vec()))
}

fn saliency_of(s: &Saliency) -> RoleV1 {
    RoleV1::Saliency { radius: s.radius, core: s.core, max_radius: s.max_radius, growth: s.growth, lost_peak: s.lost_peak }
}

impl ModelV1 {
    /// The file body of `model` (of `kind`).
    fn of(m: &Model, kind: ModelKind) -> Self {
        let detector_of = |e: &Emphasize| e.detector().map(|d| ((&d.net).into(), d.fault_types.clone()));
        let (task, expectation, role, calibration) = match m.role() {
            Role::Deemphasize(d) => {
                let (task, expectation, calibration) = learned_parts(d.learned());
                let role = match d.surprise() {
                    Surprise::Last => RoleV1::Deemphasize { gain: d.gain() },
                    Surprise::LastTwo { darker } => RoleV1::DeemphasizeLastTwo { gain: d.gain(), darker },
                };
                (task, expectation, role, calibration)
            }
            Role::Observe(o) => {
                let (task, expectation, calibration) = learned_parts(o.learned());
                (task, expectation, RoleV1::Observe, calibration)
            }
            Role::Emphasize(e) => {
                let (detector, residual_spread) = (detector_of(e), e.residual_spread().map(<[f32]>::to_vec));
                let role = match e.drift() {
                    None => RoleV1::Emphasize { detector, residual_spread },
                    Some(drift) => RoleV1::EmphasizeWithDrift { detector, residual_spread, drift: drift.to_vec() },
                };
                let calibration = match e.judge() {
                    Judge::Calibrated(c) => c.as_ref().map(|c| c.values().to_vec()),
                    Judge::Detector(_) => None,
                };
                (None, ExpectationV1::Predictor(e.predictor().into()), role, calibration)
            }
            Role::Saliency(t) => {
                (Some(TaskV1::of(t.task())), ExpectationV1::APriori, saliency_of(t.saliency()), calibration_of(t))
            }
            Role::Pair(pair) => {
                let partner = pair.partner();
                let partner = ModelV1 {
                    name: pair.partner_name().to_string(),
                    kind: kind.name().to_string(),
                    rows: m.shape().rows() as u32,
                    cols: m.shape().cols() as u32,
                    range: (m.range().low, m.range().high),
                    task: Some(TaskV1::of(partner.task())),
                    expectation: ExpectationV1::APriori,
                    role: saliency_of(partner.saliency()),
                    background: m.background().to_vec(),
                    calibration: calibration_of(partner),
                };
                let (first, partner) = (pair.first().saliency().into(), Box::new(partner));
                let role = match PairRuleV5::holds(pair.rule()) {
                    Some(rule) => RoleV1::SaliencyPair { first, partner, rule },
                    None => RoleV1::SaliencyPairV6 { first, partner, rule: pair.rule().into() },
                };
                (Some(TaskV1::of(pair.first().task())), ExpectationV1::APriori, role, calibration_of(pair.first()))
            }
        };
        ModelV1 {
            name: m.name().to_string(),
            kind: kind.name().to_string(),
            rows: m.shape().rows() as u32,
            cols: m.shape().cols() as u32,
            range: (m.range().low, m.range().high),
            task,
            expectation,
            role,
            background: m.background().to_vec(),
            calibration,
        }
    }
}

fn calibration_of(t: &Target) -> Option<Vec<f32>> {
    t.calibration().map(|c| c.values().to_vec())
}

fn detector_of(file: Option<(NetV1, Vec<String>)>, n: usize, drift: bool) -> Result<Option<Detector>, ModelFileError> {
    file.map(|(net, fault_types)| {
        let net = net.into_network()?;
        // A detector of 3n + 1 inputs beside a drift direction reads across it (version 4's rule).
        let layout =
            if drift && net.input_len() == detector_width(n, true) { DetectorLayout::AcrossDrift } else { DetectorLayout::Plain };
        Ok(Detector { net, fault_types, layout })
    })
    .transpose()
}

fn calibration_from(values: Option<Vec<f32>>) -> Result<Option<Calibration>, ModelFileError> {
    match values {
        Some(values) => Ok(Some(Calibration::from_normal(values).ok_or_else(|| bad("empty calibration"))?)),
        None => Ok(None),
    }
}

impl ModelV1 {
    fn into_model(self) -> Result<(ModelKind, Model), ModelFileError> {
        let kind = ModelKind::from_name(&self.kind).ok_or(ModelFileError::UnknownKind(self.kind))?;
        let (low, high) = self.range;
        let shape = Shape::new(self.rows as usize, self.cols as usize)?;
        let input = Input::new(shape, InputRange { low, high }, self.background)?;
        let n = shape.len();
        let task = self.task.map(TaskV1::into_task).transpose()?;
        let calibration = calibration_from(self.calibration)?;
        let learned = |task: Option<TaskNet>, expectation, calibration| -> Result<Learned, ModelFileError> {
            let task = task.ok_or(ModelError::Inconsistent("only an emphasize model may have no task network"))?;
            let expectation = match expectation {
                ExpectationV1::TaskHidden(net) => Expectation::TaskHidden { head: net.into_network()? },
                ExpectationV1::Predictor(net) => Expectation::Predictor { net: net.into_network()? },
                ExpectationV1::APriori => return Err(ModelError::Inconsistent("an a-priori expectation needs a saliency role").into()),
            };
            Ok(Learned::new(task, expectation, calibration)?)
        };
        let a_priori = matches!(self.expectation, ExpectationV1::APriori);
        let target = |task: Option<TaskNet>, s: SaliencyV1, calibration| -> Result<Target, ModelFileError> {
            let task = task.ok_or(ModelError::Inconsistent("only an emphasize model may have no task network"))?;
            if !a_priori {
                return Err(ModelError::Inconsistent("a saliency model's expectation is a-priori").into());
            }
            Ok(Target::new(task, s.into(), calibration)?)
        };
        let role = match self.role {
            RoleV1::Deemphasize { gain } => Role::Deemphasize(Deemphasize::new(learned(task, self.expectation, calibration)?, gain, Surprise::Last)?),
            RoleV1::DeemphasizeLastTwo { gain, darker } => {
                Role::Deemphasize(Deemphasize::new(learned(task, self.expectation, calibration)?, gain, Surprise::LastTwo { darker })?)
            }
            RoleV1::Observe => Role::Observe(Observe::new(learned(task, self.expectation, calibration)?)),
            RoleV1::Emphasize { detector, residual_spread } => {
                Role::Emphasize(emphasis(task, self.expectation, detector_of(detector, n, false)?, residual_spread, None, calibration)?)
            }
            RoleV1::EmphasizeWithDrift { detector, residual_spread, drift } => Role::Emphasize(emphasis(
                task,
                self.expectation,
                detector_of(detector, n, true)?,
                residual_spread,
                Some(drift),
                calibration,
            )?),
            RoleV1::Saliency { radius, core, max_radius, growth, lost_peak } => {
                Role::Saliency(target(task, SaliencyV1 { radius, core, max_radius, growth, lost_peak }, calibration)?)
            }
            RoleV1::SaliencyPair { first, partner, rule } => {
                let rule = PairRule {
                    edge: rule.edge,
                    same_blob: rule.same_blob,
                    exclusion_fit: rule.exclusion_fit,
                    apart: rule.apart,
                    exclusion_frames: rule.exclusion_frames,
                    exchange: Exchange::Frames { by: rule.crossed_by, frames: rule.crossed_frames },
                    shared: 0.0,
                };
                let (name, partner) = partner_of(*partner, kind, &input)?;
                Role::Pair(Box::new(Pair::new(target(task, first, calibration)?, partner, name, rule)?))
            }
            RoleV1::SaliencyPairV6 { first, partner, rule } => {
                let (name, partner) = partner_of(*partner, kind, &input)?;
                Role::Pair(Box::new(Pair::new(target(task, first, calibration)?, partner, name, rule.into())?))
            }
        };
        Ok((kind, Model::new(self.name, input, role)?))
    }
}

/// An emphasise role from its file parts: no task network, a predictor's expectation.
fn emphasis(
    task: Option<TaskNet>,
    expectation: ExpectationV1,
    detector: Option<Detector>,
    residual_spread: Option<Vec<f32>>,
    drift: Option<Vec<f32>>,
    calibration: Option<Calibration>,
) -> Result<Emphasize, ModelFileError> {
    if task.is_some() {
        return Err(ModelError::Inconsistent("an emphasize model has no task network").into());
    }
    let ExpectationV1::Predictor(net) = expectation else {
        return Err(ModelError::Inconsistent("an emphasize model's expectation is a predictor").into());
    };
    let judge = match (detector, calibration) {
        (Some(d), None) => Judge::Detector(d),
        (None, c) => Judge::Calibrated(c),
        (Some(_), Some(_)) => return Err(ModelError::Inconsistent("a detector's fault score needs no calibration").into()),
    };
    Ok(Emphasize::new(net.into_network()?, judge, residual_spread, drift)?)
}

/// A pair's partner from its nested file model: its name and target, which must read the
/// outer model's input and be of its kind.
fn partner_of(partner: ModelV1, kind: ModelKind, input: &Input) -> Result<(String, Target), ModelFileError> {
    let (partner_kind, model) = partner.into_model()?;
    if partner_kind != kind {
        return Err(ModelError::Inconsistent("a pair's two targets must be of one kind").into());
    }
    if model.input() != input {
        return Err(ModelError::Inconsistent("a pair's two targets must read the same input (shape, range, background)").into());
    }
    let (name, _, role) = model.into_parts();
    match role {
        Role::Saliency(target) => Ok((name, target)),
        _ => Err(ModelError::Inconsistent("a pair's partner must be a one-target saliency model").into()),
    }
}
