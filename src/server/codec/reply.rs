//! The reply to one frame, as JSON text: `stream`, `seq`, `model`, `gap`, `replayed: true` when
//! it answers a retry, then the members `?fields=` asks for. The small members go through serde; the float arrays, nearly all of a
//! full reply, are written straight into the buffer (see [`floats`]).

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

use super::floats;
use crate::filter::{Model, Readout, Role, RoleOutput, StepResult, TaskOutput, Track};
use crate::stream::Processed;

/// serde_json's own formatting, except floats: those go through `ryu`, which writes the same
/// shortest round-trip text faster than serde_json's default float writer.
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

/// Which of a reply's optional members to send; `stream`, `seq`, `model` and `gap` always are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fields {
    pub output: bool,
    pub expectation: bool,
    pub difference: bool,
    pub fault_score: bool,
}

/// A `?fields=` name that is not a reply member.
#[derive(Debug, thiserror::Error)]
#[error("unknown field {0:?} (choose from output, expectation, difference, fault_score)")]
pub struct UnknownField(pub String);

impl Fields {
    pub const ALL: Fields = Fields { output: true, expectation: true, difference: true, fault_score: true };

    /// `None` is every field; otherwise a comma-separated list.
    pub fn parse(list: Option<&str>) -> Result<Fields, UnknownField> {
        let Some(list) = list else { return Ok(Fields::ALL) };
        let mut fields = Fields { output: false, expectation: false, difference: false, fault_score: false };
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            match name {
                "output" => fields.output = true,
                "expectation" => fields.expectation = true,
                "difference" => fields.difference = true,
                "fault_score" => fields.fault_score = true,
                other => return Err(UnknownField(other.to_string())),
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

    /// The reply as JSON text.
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
            // An unlabelled model's raw statistic goes with its score (absent for the others).
            if let Some(statistic) = result.statistic {
                out.extend_from_slice(b",\"statistic\":");
                floats::push_f32(&mut out, statistic);
            }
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
        map.serialize_entry("model", reply.model.name())?;
        map.serialize_entry("gap", &reply.processed.gap)?;
        if reply.processed.replayed {
            map.serialize_entry("replayed", &true)?;
        }
        if reply.fields.output {
            map.serialize_entry("output", &OutputWire::of(reply.model, &reply.processed.result))?;
        }
        map.end()
    }
}

/// The task output, named by the model's readout: `{"class","label","probabilities"}`,
/// `{"<axis>":..,"fit_errors","units"}` (a saliency model adds its `track`, a pair model its
/// `partner` in the same shape), or `{"fault","fault_type","probabilities"}`.
pub struct OutputWire<'a> {
    readout: Option<&'a Readout>,
    fault_types: &'a [String],
    output: &'a TaskOutput,
    track: Option<Track>,
    partner: Option<Box<OutputWire<'a>>>,
    /// A position's output units (the readout's raw activations): in replies, not in events.
    units: bool,
}

impl<'a> OutputWire<'a> {
    pub fn of(model: &'a Model, result: &'a StepResult) -> Self {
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
                    units: true,
                };
                (&[], p.track, Some(Box::new(partner)))
            }
            (_, RoleOutput::Saliency { track }) => (&[], *track, None),
            (Role::Deemphasize(_) | Role::Observe(_) | Role::Saliency(_) | Role::Pair(_), _) => (&[], None, None),
        };
        OutputWire { readout, fault_types, output: &result.output, track, partner, units: true }
    }

    /// The same without a position's `units`, the largest part of an output and one a watcher
    /// does not draw: a step event is built for every frame while someone watches.
    pub fn without_units(mut self) -> Self {
        self.units = false;
        if let Some(p) = &mut self.partner {
            p.units = false;
        }
        self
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
                if self.units {
                    map.serialize_entry("units", units)?;
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn reply_json(expectation: Vec<f32>, fields: Fields) -> serde_json::Value {
        let models = crate::builtin::builtin_models().expect("built-in models");
        let model = &models.iter().find(|f| f.model.name() == "cross").expect("cross model").model;
        let result = StepResult {
            output: TaskOutput::None,
            difference: Some(expectation.iter().map(|v| v.abs()).collect()),
            expectation: Some(expectation),
            filtered: None,
            fault_score: 0.25,
            statistic: Some(3.5),
            role: RoleOutput::Observe,
        };
        let processed = Processed { seq: 3, gap: false, replayed: false, created: false, result };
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
        assert_eq!(json["statistic"], 3.5);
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
