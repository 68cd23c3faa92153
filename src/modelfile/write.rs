//! The one writer: a model is written in the oldest format version that holds its role, in that
//! version's own file types, so that every model an older version can hold is the bytes that
//! version wrote, and an older reader refuses a newer model by its version instead of misreading
//! it.

use serde::Serialize;

use super::{v1, v2, v3, v4, v5, v6, v7, ModelFile, ModelFileError, ModelKind};
use crate::filter::{DetectorLayout, Emphasize, Expectation, Judge, Learned, Model, ModelError, Pair, Role, Surprise, Target};

/// The oldest format version that holds `model`.
pub fn version(model: &Model) -> u16 {
    match model.role() {
        Role::Deemphasize(d) => match d.surprise() {
            Surprise::Last => v1::VERSION,
            Surprise::LastTwo { .. } => v2::VERSION,
        },
        Role::Observe(_) | Role::Saliency(_) => v1::VERSION,
        Role::Emphasize(e) if matches!(e.judge(), Judge::Tracked(_)) => v7::VERSION,
        Role::Emphasize(e) => match (e.drift(), e.detector().map(|d| d.layout)) {
            (None, _) => v1::VERSION,
            (Some(_), Some(DetectorLayout::AcrossDrift)) => v4::VERSION,
            (Some(_), _) => v3::VERSION,
        },
        Role::Pair(pair) => match v5::Rule::holds(pair.rule()) {
            Some(_) => v5::VERSION,
            None => v6::VERSION,
        },
    }
}

/// The body of `file`, in the types of [`version`]'s format version.
pub fn body(file: &ModelFile) -> Result<Vec<u8>, ModelFileError> {
    let (m, kind) = (&file.model, file.kind);
    match m.role() {
        Role::Deemphasize(d) => {
            let gain = d.gain();
            match d.surprise() {
                Surprise::Last => encode(&learned(m, kind, d.learned(), v1::Role::Deemphasize(v1::Deemphasize { gain }))),
                Surprise::LastTwo { darker } => {
                    let role = v2::Role::DeemphasizeLastTwo(v2::DeemphasizeLastTwo { gain, darker });
                    encode(&learned(m, kind, d.learned(), role))
                }
            }
        }
        Role::Observe(o) => encode(&learned(m, kind, o.learned(), v1::Role::Observe)),
        Role::Emphasize(e) => {
            let (detector, residual_spread) = (e.detector().map(detector), e.residual_spread().map(<[f32]>::to_vec));
            if let Judge::Tracked(t) = e.judge() {
                let drift = e.drift().map(<[f32]>::to_vec);
                let (mean, spread, smoothing, memory) = (t.mean, t.spread, t.smoothing, t.memory);
                let sliding = e.slides();
                let role = v7::EmphasizeTracked { residual_spread, drift, mean, spread, smoothing, memory, sliding };
                return encode(&emphasized(m, kind, e, v7::Role::EmphasizeTracked(role)));
            }
            if e.slides() {
                return Err(ModelError::Inconsistent("only a tracked score's model can slide its frames in a file").into());
            }
            match e.drift() {
                None => encode(&emphasized(m, kind, e, v1::Role::Emphasize(v1::Emphasize { detector, residual_spread }))),
                // Versions 3 and 4 share their types: the header's version tells the layout.
                Some(drift) => {
                    let role = v3::EmphasizeWithDrift { detector, residual_spread, drift: drift.to_vec() };
                    encode(&emphasized(m, kind, e, v3::Role::EmphasizeWithDrift(role)))
                }
            }
        }
        Role::Saliency(t) => encode(&target(m, kind, m.name(), t, v1::Role::Saliency(t.saliency().into()))),
        Role::Pair(pair) => {
            let first = pair.first().saliency().into();
            match v5::Rule::holds(pair.rule()) {
                Some(rule) => {
                    let partner = partner(m, kind, pair, v5::Role::Saliency);
                    encode(&target(m, kind, m.name(), pair.first(), v5::Role::SaliencyPair(v5::Pair { first, partner, rule })))
                }
                None => {
                    let partner = partner(m, kind, pair, v6::Role::Saliency);
                    let rule = pair.rule().into();
                    encode(&target(m, kind, m.name(), pair.first(), v6::Role::SaliencyPairV6(v5::Pair { first, partner, rule })))
                }
            }
        }
    }
}

fn encode(body: &impl Serialize) -> Result<Vec<u8>, ModelFileError> {
    postcard::to_stdvec(body).map_err(|e| ModelFileError::Decode(e.to_string()))
}

/// A body over `m`'s input.
fn body_of<R>(
    m: &Model,
    kind: ModelKind,
    name: &str,
    parts: (Option<v1::Task>, v1::Expectation, Option<Vec<f32>>),
    role: R,
) -> v1::Body<R> {
    let (task, expectation, calibration) = parts;
    v1::Body {
        name: name.to_string(),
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

/// A learned role's body: its task network, expectation and calibration.
fn learned<R>(m: &Model, kind: ModelKind, l: &Learned, role: R) -> v1::Body<R> {
    let expectation = match l.expectation() {
        Expectation::TaskHidden { head } => v1::Expectation::TaskHidden(head.into()),
        Expectation::Predictor { net } => v1::Expectation::Predictor(net.into()),
    };
    let calibration = l.calibration().map(|c| c.values().to_vec());
    body_of(m, kind, m.name(), (Some(l.task().into()), expectation, calibration), role)
}

/// An emphasise role's body: no task network, its predictor, and its calibration when that is
/// its judge.
fn emphasized<R>(m: &Model, kind: ModelKind, e: &Emphasize, role: R) -> v1::Body<R> {
    let calibration = match e.judge() {
        Judge::Calibrated(c) => c.as_ref().map(|c| c.values().to_vec()),
        Judge::Detector(_) | Judge::Tracked(_) => None,
    };
    body_of(m, kind, m.name(), (None, v1::Expectation::Predictor(e.predictor().into()), calibration), role)
}

/// A saliency target's body, named `name` (a pair's partner has a name of its own).
fn target<R>(m: &Model, kind: ModelKind, name: &str, t: &Target, role: R) -> v1::Body<R> {
    let calibration = t.calibration().map(|c| c.values().to_vec());
    body_of(m, kind, name, (Some(t.task().into()), v1::Expectation::APriori, calibration), role)
}

/// A pair's partner as the nested body of `role`'s version.
fn partner<R>(m: &Model, kind: ModelKind, pair: &Pair, role: fn(v1::Saliency) -> R) -> Box<v1::Body<R>> {
    Box::new(target(m, kind, pair.partner_name(), pair.partner(), role(pair.partner().saliency().into())))
}

fn detector(d: &crate::filter::Detector) -> v1::Detector {
    v1::Detector { net: (&d.net).into(), fault_types: d.fault_types.clone() }
}
