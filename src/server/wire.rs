//! The JSON messages of the wire contract (`proto/openapi.yaml`) other than a frame and its
//! reply (those are [`super::codec`]): queries, errors, stream summaries, the model list.
//! Separate from the domain types: these borrow from them and decide field names, order and
//! optionality.

use serde::{Deserialize, Serialize};

use crate::filter::{Expectation, Readout, Role};
use crate::stream::{CatalogModel, StreamSummary};

/// `?model=..&seq=..&fields=..` on the frame routes.
#[derive(Debug, Default, Deserialize)]
pub struct FrameQuery {
    pub model: Option<String>,
    pub seq: Option<u64>,
    pub fields: Option<String>,
}

#[derive(Serialize)]
pub struct ErrorBody<'a> {
    error: ErrorDetail<'a>,
}

#[derive(Serialize)]
struct ErrorDetail<'a> {
    code: &'a str,
    message: &'a str,
}

impl<'a> ErrorBody<'a> {
    pub fn new(code: &'a str, message: &'a str) -> Self {
        ErrorBody { error: ErrorDetail { code, message } }
    }
}

#[derive(Serialize)]
pub struct StreamWire<'a> {
    stream: &'a str,
    model: &'a str,
    last_seq: u64,
    frames_seen: u64,
    last_seen_unix_ms: u64,
    last_fault_score: f32,
}

impl<'a> From<&'a StreamSummary> for StreamWire<'a> {
    fn from(s: &'a StreamSummary) -> Self {
        StreamWire {
            stream: s.id.as_str(),
            model: &s.model,
            last_seq: s.last_seq,
            frames_seen: s.frames_seen,
            last_seen_unix_ms: s.last_seen.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64),
            last_fault_score: s.last_fault_score,
        }
    }
}

#[derive(Serialize)]
pub struct StreamPage<'a> {
    pub streams: Vec<StreamWire<'a>>,
    /// Pass as `?after=` for the next page; `null` on the last page.
    pub next: Option<&'a str>,
}

/// `?after=..&limit=..` on the stream list.
#[derive(Debug, Deserialize)]
pub struct PageQuery {
    pub after: Option<String>,
    /// Only streams whose names start with this.
    pub prefix: Option<String>,
    pub limit: Option<usize>,
}

#[derive(Debug, Deserialize)]
pub struct ViewQuery {
    pub layer: Option<String>,
    /// Pixels per input; without it, about a 320-pixel picture.
    pub scale: Option<u32>,
}

#[derive(Serialize)]
pub struct ModelWire<'a> {
    name: &'a str,
    kind: &'a str,
    input: InputWire,
    role: &'a str,
    expectation: &'a str,
    version: &'a str,
    output: ReadoutWire<'a>,
}

#[derive(Serialize)]
struct InputWire {
    rows: usize,
    cols: usize,
    len: usize,
    range: [f32; 2],
}

#[derive(Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum ReadoutWire<'a> {
    Classes { labels: &'a [String] },
    Positions { axes: Vec<&'a str> },
    Fault { fault_types: &'a [String] },
    None,
}

impl<'a> From<&'a CatalogModel> for ModelWire<'a> {
    fn from(c: &'a CatalogModel) -> Self {
        let m = &c.model;
        let output = match (m.task().map(|t| &t.readout), m.role()) {
            (Some(Readout::Classes { labels }), _) => ReadoutWire::Classes { labels },
            (Some(Readout::Gaussian { axes }), _) => {
                ReadoutWire::Positions { axes: axes.iter().map(|a| a.name.as_str()).collect() }
            }
            (None, Role::Emphasize(e)) => {
                e.detector().map_or(ReadoutWire::None, |d| ReadoutWire::Fault { fault_types: &d.fault_types })
            }
            (None, _) => ReadoutWire::None,
        };
        ModelWire {
            name: m.name(),
            kind: c.kind.name(),
            input: InputWire {
                rows: m.shape().rows(),
                cols: m.shape().cols(),
                len: m.shape().len(),
                range: [m.range().low, m.range().high],
            },
            role: m.role().name(),
            expectation: match m.role() {
                Role::Deemphasize(r) => learned_name(r.learned().expectation()),
                Role::Observe(r) => learned_name(r.learned().expectation()),
                Role::Emphasize(_) => "predictor",
                Role::Saliency(_) | Role::Pair(_) => "a_priori",
            },
            version: &c.version,
            output,
        }
    }
}

fn learned_name(e: &Expectation) -> &'static str {
    match e {
        Expectation::TaskHidden { .. } => "task_hidden",
        Expectation::Predictor { .. } => "predictor",
    }
}

#[derive(Serialize)]
pub struct ModelList<'a> {
    pub models: Vec<ModelWire<'a>>,
}
