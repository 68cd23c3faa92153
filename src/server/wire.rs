//! The JSON messages of the wire contract (`proto/openapi.yaml`). Separate from the domain
//! types: these borrow from them and decide field names, order and optionality.

use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};

use super::error::ApiError;
use super::{floats, frame_json};
use crate::filter::{Expectation, Model, Readout, Role, RoleOutput, StepResult, TaskOutput, Track};
use crate::stream::{CatalogModel, Processed, StreamSummary};

/// serde_json's own formatting, except floats: replies are mostly f32 arrays, and `ryu` writes
/// them about twice as fast as serde_json's default float writer did in the profile.
struct FloatFormatter;

impl serde_json::ser::Formatter for FloatFormatter {
    fn write_f32<W: ?Sized + std::io::Write>(&mut self, writer: &mut W, value: f32) -> std::io::Result<()> {
        if value.is_finite() {
            writer.write_all(ryu::Buffer::new().format_finite(value).as_bytes())
        } else {
            writer.write_all(b"null")
        }
    }
}

/// A JSON frame: the body of a POST and a WebSocket text message.
#[derive(Debug, Deserialize)]
pub struct FrameRequest {
    pub model: Option<String>,
    pub seq: Option<u64>,
    #[serde(deserialize_with = "frame_values")]
    pub frame: Vec<f32>,
}

impl FrameRequest {
    /// A JSON body: read directly when it has the plain shape clients send, else by serde_json
    /// (the same result either way; see [`frame_json`]).
    pub fn from_json(body: &[u8]) -> Result<FrameRequest, serde_json::Error> {
        frame_json::read_plain(body).map_or_else(|| serde_json::from_slice(body), Ok)
    }
}

/// Room for a lane frame (960 values) from the start: a JSON array does not say its length,
/// and growing from empty reallocated ten times per frame.
pub(super) const FRAME_CAPACITY: usize = 1024;

fn frame_values<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Vec<f32>, D::Error> {
    struct Values;
    impl<'de> serde::de::Visitor<'de> for Values {
        type Value = Vec<f32>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an array of numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f32>, A::Error> {
            let mut values = Vec::with_capacity(seq.size_hint().unwrap_or(FRAME_CAPACITY).min(FRAME_CAPACITY));
            while let Some(value) = seq.next_element()? {
                values.push(value);
            }
            Ok(values)
        }
    }
    deserializer.deserialize_seq(Values)
}

/// `?model=..&seq=..&fields=..` on the frame routes.
#[derive(Debug, Default, Deserialize)]
pub struct FrameQuery {
    pub model: Option<String>,
    pub seq: Option<u64>,
    pub fields: Option<String>,
}

/// Which of a reply's optional members to send; `stream`, `seq`, `model` and `gap` always are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fields {
    pub output: bool,
    pub expectation: bool,
    pub difference: bool,
    pub fault_score: bool,
}

impl Fields {
    pub const ALL: Fields = Fields { output: true, expectation: true, difference: true, fault_score: true };

    /// `None` is every field; otherwise a comma-separated list.
    pub fn parse(list: Option<&str>) -> Result<Fields, ApiError> {
        let Some(list) = list else { return Ok(Fields::ALL) };
        let mut fields = Fields { output: false, expectation: false, difference: false, fault_score: false };
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "output" => fields.output = true,
                "expectation" => fields.expectation = true,
                "difference" => fields.difference = true,
                "fault_score" => fields.fault_score = true,
                other => {
                    return Err(ApiError::BadQuery(format!(
                        "unknown field {other:?} (choose from output, expectation, difference, fault_score)"
                    )))
                }
            }
        }
        Ok(fields)
    }
}

/// The reply to one frame.
pub struct FrameReply<'a> {
    pub stream: &'a str,
    pub model: &'a Model,
    pub processed: &'a Processed,
    pub fields: Fields,
}

impl FrameReply<'_> {
    /// Bytes the reply will take, roughly: its float arrays at ~12 bytes a value.
    pub fn size_hint(&self) -> usize {
        let result = &self.processed.result;
        let arrays = result.expectation.as_ref().map_or(0, Vec::len) + result.difference.as_ref().map_or(0, Vec::len);
        let output = match &result.output {
            TaskOutput::Class { probabilities, .. } | TaskOutput::Fault { probabilities, .. } => probabilities.len(),
            TaskOutput::Position { units, .. } => units.len() * if matches!(result.role, RoleOutput::Pair(_)) { 2 } else { 1 },
            TaskOutput::None => 0,
        };
        256 + 12 * (output + if self.fields.expectation || self.fields.difference { arrays } else { 0 })
    }
}

impl FrameReply<'_> {
    /// The reply as JSON text. The small members go through serde; the float arrays, nearly
    /// all of a full reply, are written straight into the buffer (see [`floats`]).
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        let result = &self.processed.result;
        let mut out = Vec::with_capacity(self.size_hint());
        ReplyHead(self).serialize(&mut serde_json::Serializer::with_formatter(&mut out, FloatFormatter))?;
        // The head is a JSON object: reopen it to append the arrays.
        out.pop();
        if self.fields.expectation {
            out.extend_from_slice(b",\"expectation\":");
            floats::push_array(&mut out, result.expectation.as_deref());
        }
        if self.fields.difference {
            out.extend_from_slice(b",\"difference\":");
            floats::push_array(&mut out, result.difference.as_deref());
        }
        if self.fields.fault_score {
            out.extend_from_slice(b",\"fault_score\":");
            floats::push_f32(&mut out, result.fault_score);
        }
        out.push(b'}');
        // serde_json and ryu write only UTF-8.
        String::from_utf8(out).map_err(serde::ser::Error::custom)
    }
}

/// The members of a reply before its float arrays.
struct ReplyHead<'r, 'a>(&'r FrameReply<'a>);

impl Serialize for ReplyHead<'_, '_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let reply = self.0;
        let mut map = serializer.serialize_map(None)?;
        map.serialize_entry("stream", reply.stream)?;
        map.serialize_entry("seq", &reply.processed.seq)?;
        map.serialize_entry("model", &reply.model.name())?;
        map.serialize_entry("gap", &reply.processed.gap)?;
        if reply.fields.output {
            map.serialize_entry("output", &OutputWire::of(reply.model, &reply.processed.result))?;
        }
        map.end()
    }
}

/// The task output, named by the model's readout: `{"class","label","probabilities"}`,
/// `{"<axis>":..,"fit_errors","units"}` (a saliency model adds its `track`, a pair model its
/// `partner` in the same shape), or `{"fault","fault_type","probabilities"}`.
struct OutputWire<'a> {
    readout: Option<&'a Readout>,
    fault_types: &'a [String],
    output: &'a TaskOutput,
    track: Option<Track>,
    partner: Option<Box<OutputWire<'a>>>,
}

impl<'a> OutputWire<'a> {
    fn of(model: &'a Model, result: &'a StepResult) -> Self {
        let readout = model.task().map(|t| &t.readout);
        let (fault_types, track, partner): (&[String], _, _) = match (model.role(), &result.role) {
            (Role::Emphasize(e), _) => (e.detector().map_or(&[], |d| &d.fault_types), None, None),
            (Role::Pair(pair), RoleOutput::Pair(p)) => {
                let partner = OutputWire {
                    readout: Some(&pair.partner().task().readout),
                    fault_types: &[],
                    output: &p.partner.output,
                    track: p.partner.track,
                    partner: None,
                };
                (&[], p.track, Some(Box::new(partner)))
            }
            (_, RoleOutput::Saliency { track }) => (&[], *track, None),
            (Role::Deemphasize(_) | Role::Observe(_) | Role::Saliency(_) | Role::Pair(_), _) => (&[], None, None),
        };
        OutputWire { readout, fault_types, output: &result.output, track, partner }
    }
}

/// Where a saliency model's track is after the frame: `{"x","y","radius"}`.
#[derive(Serialize)]
struct TrackWire {
    x: f32,
    y: f32,
    radius: f32,
}

impl Serialize for OutputWire<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(None)?;
        let readout = self.readout;
        match self.output {
            TaskOutput::Class { index, probabilities } => {
                let label = match readout {
                    Some(Readout::Classes { labels }) => labels.get(*index).map(String::as_str),
                    _ => None,
                };
                map.serialize_entry("class", index)?;
                map.serialize_entry("label", &label)?;
                map.serialize_entry("probabilities", probabilities)?;
            }
            TaskOutput::Position { values, fit_errors, units } => {
                if let Some(Readout::Gaussian { axes }) = readout {
                    for (axis, value) in axes.iter().zip(values) {
                        map.serialize_entry(&axis.name, value)?;
                    }
                }
                map.serialize_entry("fit_errors", fit_errors)?;
                map.serialize_entry("units", units)?;
                if let Some(t) = self.track {
                    map.serialize_entry("track", &TrackWire { x: t.x, y: t.y, radius: t.radius })?;
                }
                if let Some(partner) = &self.partner {
                    map.serialize_entry("partner", partner)?;
                }
            }
            TaskOutput::Fault { fault_type, probabilities } => {
                let name = fault_type.and_then(|i| self.fault_types.get(i)).map(String::as_str);
                map.serialize_entry("fault", &fault_type.is_some())?;
                map.serialize_entry("fault_type", &name)?;
                map.serialize_entry("probabilities", probabilities)?;
            }
            TaskOutput::None => {}
        }
        map.end()
    }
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
    pub limit: Option<usize>,
}

#[derive(Debug, Deserialize)]
pub struct ViewQuery {
    pub layer: Option<String>,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::StepResult;

    fn reply_json(expectation: Vec<f32>, fields: Fields) -> serde_json::Value {
        let models = crate::builtin::builtin_models().expect("built-in models");
        let model = &models.iter().find(|f| f.model.name() == "cross").expect("cross model").model;
        let result = StepResult {
            output: TaskOutput::None,
            difference: Some(expectation.iter().map(|v| v.abs()).collect()),
            expectation: Some(expectation),
            filtered: None,
            fault_score: 0.25,
            role: RoleOutput::Observe,
        };
        let processed = Processed { seq: 3, gap: false, replayed: false, result };
        let text = FrameReply { stream: "a \"quoted\" name", model, processed: &processed, fields }.to_json().expect("encodes");
        serde_json::from_str(&text).expect("the reply is valid JSON")
    }

    #[test]
    fn reply_floats_round_trip_exactly_and_non_finite_values_are_null() {
        let values =
            vec![0.0, -0.0, 1.0, -0.959_194_66, f32::MIN_POSITIVE, f32::MAX, -1.234_567_8e-38, 1e-45, f32::NAN, f32::INFINITY];
        let json = reply_json(values.clone(), Fields::ALL);
        assert_eq!(json["stream"], "a \"quoted\" name");
        assert_eq!(json["seq"], 3);
        assert_eq!(json["fault_score"], 0.25);
        let written = json["expectation"].as_array().expect("an array");
        assert_eq!(written.len(), values.len());
        for (v, w) in values.iter().zip(written) {
            match w.as_f64() {
                Some(w) => assert_eq!(w as f32, *v, "{v} did not round-trip"),
                None => assert!(!v.is_finite() && w.is_null(), "{v} was written as {w}"),
            }
        }
        assert_eq!(json["difference"].as_array().map(Vec::len), Some(values.len()));
    }

    #[test]
    fn a_trimmed_reply_has_only_the_fields_asked_for() {
        let fields = Fields { output: false, expectation: false, difference: true, fault_score: false };
        let json = reply_json(vec![0.5, -0.5], fields);
        let mut keys: Vec<&str> = json.as_object().expect("an object").keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(keys, ["difference", "gap", "model", "seq", "stream"]);
        assert_eq!(json["difference"], serde_json::json!([0.5, 0.5]));
    }
}
