//! What the protocol's two transports share once a request is read: the served models with the
//! tensors they declare, the sequence parameters made into a stream and seq, the outputs asked
//! for, and the step itself, which is `frame::step`, so a frame stepped here follows the native
//! routes' seq rules and gives their bits.
//!
//! Sequences: `sequence_id` (a positive integer, named by its decimal text, or a non-empty
//! string) is the native stream of that name, so either API continues what the other stepped.
//! `sequence_start: true` starts it fresh (a stream that exists is replaced once the frame is
//! stepped), `sequence_end: true` removes it after the reply. Without a sequence id (or with
//! Triton's "none", 0 or ""), a frame is stepped from a fresh state and nothing is kept. `seq`,
//! if given, is the native seq: retries are replayed and an older seq is `stale_seq`.

use std::collections::HashMap;
use std::sync::Arc;

use super::outputs::{self, Declared, Output, INPUT};
use super::tensor::{self, Datatype, InputHead, TensorError};
use crate::auth::Principal;
use crate::server::app::App;
use crate::server::error::ApiError;
use crate::server::events::Removal;
use crate::server::frame::{self, FrameBody, Stepped, Target};
use crate::server::metrics::Transport;
use crate::stream::{CatalogModel, StreamError, StreamId};

/// The server's name in its metadata.
pub const SERVER_NAME: &str = "expectd";
/// The protocol extensions served (Triton's names).
pub const EXTENSIONS: &[&str] = &["binary_tensor_data", "sequence"];
/// The platform a model's metadata names.
pub const PLATFORM: &str = "expectd";

impl From<TensorError> for ApiError {
    fn from(e: TensorError) -> ApiError {
        match e {
            TensorError::Shape { .. } | TensorError::Count { .. } | TensorError::BinarySize { .. } => {
                ApiError::TensorShape(e.to_string())
            }
            _ => ApiError::BadTensor(e.to_string()),
        }
    }
}

/// A request parameter's value, whichever encoding carried it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Param<'a> {
    Bool(bool),
    Int(i64),
    UInt(u64),
    Float(f64),
    Str(&'a str),
}

/// A request's parameters by name (a JSON object, or gRPC's map).
pub trait Params {
    fn param(&self, name: &str) -> Option<Param<'_>>;
}

/// The stream a request names.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    pub id: StreamId,
    pub start: bool,
    pub end: bool,
}

/// Where a request's frame goes and as which seq.
#[derive(Clone, Debug, PartialEq)]
pub struct Stepping {
    pub sequence: Option<Sequence>,
    pub seq: Option<u64>,
}

fn flag(params: &impl Params, name: &'static str) -> Result<bool, ApiError> {
    match params.param(name) {
        None => Ok(false),
        Some(Param::Bool(b)) => Ok(b),
        Some(_) => Err(TensorError::Parameter { name, expected: "a boolean" }.into()),
    }
}

/// A request's one input, which must be named [`INPUT`], with its datatype and value count once
/// its head fits `model` (each transport has its own input type; `head` reads it).
pub fn frame_input<'a, T>(
    model: &CatalogModel,
    inputs: &'a [T],
    head: impl Fn(&'a T) -> InputHead<'a>,
) -> Result<(&'a T, Datatype, usize), ApiError> {
    let name = model.model.name();
    let names = || inputs.iter().map(|i| head(i).name.to_string()).collect();
    let [input] = inputs else {
        return Err(TensorError::Inputs { model: name.into(), got: names() }.into());
    };
    let input_head = head(input);
    if input_head.name != INPUT {
        return Err(TensorError::Inputs { model: name.into(), got: names() }.into());
    }
    let shape = model.model.shape();
    let (datatype, count) = tensor::check_input(&input_head, name, shape.rows(), shape.cols())?;
    Ok((input, datatype, count))
}

/// The stream `sequence_id` names, if any (see the module notes).
pub fn sequence_name(params: &impl Params) -> Result<Option<String>, ApiError> {
    const ID: TensorError = TensorError::Parameter { name: "sequence_id", expected: "a positive integer or a stream name" };
    Ok(match params.param("sequence_id") {
        None | Some(Param::Int(0) | Param::UInt(0) | Param::Str("")) => None,
        Some(Param::Int(i)) if i > 0 => Some(i.to_string()),
        Some(Param::UInt(u)) => Some(u.to_string()),
        Some(Param::Str(s)) => Some(s.to_string()),
        Some(_) => return Err(ID.into()),
    })
}

/// The sequence parameters and `seq`; other parameters (Triton's `priority`, `timeout`, a
/// client's own) are ignored, as the protocol allows.
pub fn stepping(params: &impl Params) -> Result<Stepping, ApiError> {
    let name = sequence_name(params)?;
    let (start, end) = (flag(params, "sequence_start")?, flag(params, "sequence_end")?);
    let seq = match params.param("seq") {
        None => None,
        Some(Param::UInt(u)) => Some(u),
        Some(Param::Int(i)) if i >= 0 => Some(i as u64),
        Some(_) => return Err(TensorError::Parameter { name: "seq", expected: "a non-negative integer" }.into()),
    };
    let sequence = match name {
        Some(name) => Some(Sequence { id: StreamId::parse(&name).map_err(ApiError::Stream)?, start, end }),
        None if start || end => {
            return Err(
                TensorError::Parameter { name: "sequence_id", expected: "given with sequence_start or sequence_end" }.into()
            )
        }
        None => None,
    };
    Ok(Stepping { sequence, seq })
}

/// The served models and what each declares, shared by the REST routes and the gRPC service.
pub struct Oip {
    pub app: Arc<App>,
    declared: HashMap<String, Vec<Declared>>,
}

impl Oip {
    pub fn new(app: Arc<App>) -> Oip {
        let declared = app.catalog.iter().map(|m| (m.model.name().to_string(), outputs::declared(&m.model))).collect();
        Oip { app, declared }
    }

    /// The model of that name and, if one is asked for, version (`GET /v1/models` gives it).
    pub fn model(&self, name: &str, version: Option<&str>) -> Result<Arc<CatalogModel>, ApiError> {
        let model = self.app.catalog.get(name).ok_or_else(|| ApiError::UnknownModel(name.to_string()))?;
        match version {
            Some(v) if !v.is_empty() && v != model.version => Err(ApiError::UnknownModel(format!("{name} version {v}"))),
            _ => Ok(model.clone()),
        }
    }

    /// The outputs the model declares (empty for a model not served).
    pub fn declared(&self, model: &str) -> &[Declared] {
        self.declared.get(model).map_or(&[], Vec::as_slice)
    }

    /// Checks that the model has every output asked for.
    pub fn check_outputs<'n>(&self, model: &str, asked: impl IntoIterator<Item = &'n str>) -> Result<(), ApiError> {
        let declared = self.declared(model);
        match asked.into_iter().find(|name| !declared.iter().any(|d| d.name == *name)) {
            Some(name) => Err(TensorError::UnknownOutput { model: model.to_string(), name: name.to_string() }.into()),
            None => Ok(()),
        }
    }
}

/// The outputs of a reply: those asked for, in the order asked (each with the caller's `T`,
/// e.g. whether it goes as binary data), or all the step has; an output without a value this
/// frame is left out.
pub fn select<'a, T: Copy>(all: Vec<Output<'a>>, asked: Option<&[(&str, T)]>, default: T) -> Vec<(Output<'a>, T)> {
    match asked {
        None => all.into_iter().map(|o| (o, default)).collect(),
        Some(asked) => {
            let mut all: Vec<Option<Output<'a>>> = all.into_iter().map(Some).collect();
            asked
                .iter()
                .filter_map(|(name, how)| {
                    let slot = all.iter_mut().find(|o| o.as_ref().is_some_and(|o| o.name == *name))?;
                    slot.take().map(|o| (o, *how))
                })
                .collect()
        }
    }
}

/// Steps the frame (on a step thread): into its stream, a restarted one, or alone. A token
/// bound to a prefix sees only its streams: another is answered as not found.
pub fn step(
    app: &App,
    model: &Arc<CatalogModel>,
    stepping: &Stepping,
    frame: Vec<f32>,
    principal: Option<&Principal>,
    transport: Transport,
) -> Result<Stepped, ApiError> {
    let target = match &stepping.sequence {
        None => Target::Alone,
        Some(s) if principal.is_some_and(|p| !p.sees(s.id.as_str())) => {
            return Err(ApiError::StreamNotFound(s.id.as_str().to_string()))
        }
        Some(s) if s.start => Target::Restart(&s.id),
        Some(s) => Target::Stream(&s.id),
    };
    frame::step(app, target, Some(model), stepping.seq, FrameBody::Values(frame), transport)
}

/// After a reply to `sequence_end`: the stream is removed (its watchers told).
pub async fn end(app: &App, stepping: &Stepping) -> Result<(), StreamError> {
    if let Some(s) = stepping.sequence.as_ref().filter(|s| s.end) {
        if app.store.delete(&s.id).await? {
            app.events.removed(&s.id, Removal::Deleted);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Map(Vec<(&'static str, Param<'static>)>);

    impl Params for Map {
        fn param(&self, name: &str) -> Option<Param<'_>> {
            self.0.iter().find(|(k, _)| *k == name).map(|(_, v)| *v)
        }
    }

    #[test]
    fn a_sequence_id_names_the_native_stream() {
        let by_int = stepping(&Map(vec![("sequence_id", Param::Int(42)), ("sequence_start", Param::Bool(true))])).expect("int");
        let s = by_int.sequence.expect("a sequence");
        assert_eq!((s.id.as_str(), s.start, s.end), ("42", true, false));
        let by_name = stepping(&Map(vec![("sequence_id", Param::Str("cam-1")), ("seq", Param::UInt(7))])).expect("name");
        assert_eq!(by_name.sequence.map(|s| s.id.as_str().to_string()).as_deref(), Some("cam-1"));
        assert_eq!(by_name.seq, Some(7));
        // Triton's "no sequence".
        for none in [Param::Int(0), Param::Str("")] {
            assert_eq!(stepping(&Map(vec![("sequence_id", none)])).expect("none").sequence, None);
        }
        assert_eq!(stepping(&Map(vec![("priority", Param::UInt(1))])).expect("ignored"), Stepping { sequence: None, seq: None });
    }

    #[test]
    fn bad_sequence_parameters_are_refused() {
        let code =
            |params: Vec<(&'static str, Param<'static>)>| stepping(&Map(params)).map(|_| "ok").unwrap_or_else(|e| e.code());
        assert_eq!(code(vec![("sequence_id", Param::Int(-1))]), "bad_tensor");
        assert_eq!(code(vec![("sequence_id", Param::Bool(true))]), "bad_tensor");
        assert_eq!(code(vec![("sequence_id", Param::Str("a/b"))]), "bad_stream_name");
        assert_eq!(code(vec![("sequence_id", Param::Int(1)), ("sequence_end", Param::Int(1))]), "bad_tensor");
        assert_eq!(code(vec![("sequence_start", Param::Bool(true))]), "bad_tensor");
        assert_eq!(code(vec![("sequence_id", Param::Int(1)), ("seq", Param::Float(1.5))]), "bad_tensor");
    }

    #[test]
    fn outputs_come_in_the_order_asked_and_absent_ones_are_left_out() {
        let (a, b) = ([1.0f32], [2.0f32]);
        let all = || {
            vec![
                Output { name: "output", shape: vec![1], values: super::super::tensor::Values::F32(&a) },
                Output { name: "fault_score", shape: vec![1], values: super::super::tensor::Values::F32(&b) },
            ]
        };
        let names = |v: Vec<(Output<'_>, bool)>| v.into_iter().map(|(o, binary)| (o.name, binary)).collect::<Vec<_>>();
        assert_eq!(names(select(all(), None, true)), [("output", true), ("fault_score", true)]);
        let asked = [("fault_score", false), ("expectation", true), ("output", true)];
        assert_eq!(names(select(all(), Some(&asked), false)), [("fault_score", false), ("output", true)]);
    }
}
