//! One frame of one stream, whichever transport brought it: the model resolved, the body made
//! into the model's input, the stream stepped, the reply encoded. HTTP (`routes`), the
//! WebSocket (`ws`) and the Open Inference Protocol (`oip`) differ only in how they read a
//! request and send the reply.

use std::sync::Arc;

use super::app::App;
use super::codec::{Fields, FrameReply, FrameRequest};
use super::error::ApiError;
use super::metrics::Transport;
use crate::dataset::{decode_image, image_to_input, DatasetError};
use crate::stream::{step_alone, CatalogModel, Processed, StreamId};

/// A frame as it arrived, before it is made into the model's input.
pub enum FrameBody<'a> {
    Values(Vec<f32>),
    /// Little-endian f32.
    Binary(&'a [u8]),
    /// PNG or JPEG.
    Image(&'a [u8]),
}

/// A JSON frame body (a POST's or a WebSocket text message).
pub fn json_request(body: &[u8]) -> Result<FrameRequest, ApiError> {
    FrameRequest::from_json(body).map_err(|e| ApiError::MalformedJson(e.to_string()))
}

/// The catalogue's model of that name, if a name is given.
pub fn resolve_model(app: &App, name: Option<&str>) -> Result<Option<Arc<CatalogModel>>, ApiError> {
    name.map(|n| app.catalog.get(n).cloned().ok_or_else(|| ApiError::UnknownModel(n.to_string()))).transpose()
}

/// Where a frame goes.
#[derive(Clone, Copy, Debug)]
pub enum Target<'a> {
    /// The stream's next frame, by the seq rules.
    Stream(&'a StreamId),
    /// The stream started again: the frame, stepped from a fresh state, replaces it (a refused
    /// frame leaves it as it was).
    Restart(&'a StreamId),
    /// One step from a fresh state, kept nowhere.
    Alone,
}

/// A frame stepped: the model it went through, and what the step made of it.
pub struct Stepped {
    pub model: Arc<CatalogModel>,
    pub processed: Processed,
}

/// Steps the frame into `target`. Without a `model`, the stream's own; a new stream (and a
/// frame kept nowhere) must name one. Counts the stepped frame; callers count rejections.
pub fn step(
    app: &App,
    target: Target<'_>,
    model: Option<&Arc<CatalogModel>>,
    seq: Option<u64>,
    body: FrameBody<'_>,
    transport: Transport,
) -> Result<Stepped, ApiError> {
    let named = model.is_some();
    let model = match (model, target) {
        (Some(m), _) => m.clone(),
        (None, Target::Stream(id) | Target::Restart(id)) => {
            app.store.model_of(id, &app.catalog)?.ok_or(ApiError::ModelRequired)?
        }
        (None, Target::Alone) => return Err(ApiError::ModelRequired),
    };
    let shape = model.model.shape();
    let values = match body {
        FrameBody::Values(v) => v,
        FrameBody::Binary(bytes) => {
            if bytes.len() != shape.len() * 4 {
                return Err(ApiError::BinaryLength {
                    model: model.model.name().to_string(),
                    expected: shape.len(),
                    bytes: bytes.len(),
                });
            }
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        }
        FrameBody::Image(bytes) => {
            let img = decode_image(bytes, "request body", app.image_limits).map_err(|e| match e {
                DatasetError::ImageTooLarge { .. } => ApiError::ImageTooLarge(e.to_string()),
                _ => ApiError::BadImage(e.to_string()),
            })?;
            image_to_input(&img, shape, model.model.range())
        }
    };
    let processed = match target {
        Target::Stream(id) => app.store.submit(id, &model, named, seq, &values, &app.catalog)?,
        Target::Restart(id) => app.store.restart(id, &model, seq, &values, &app.catalog)?,
        Target::Alone => step_alone(&model, seq, &values)?,
    };
    if !processed.replayed {
        app.metrics.frame(model.model.name(), transport, processed.result.fault_score);
        if let Target::Stream(id) | Target::Restart(id) = target {
            app.events.stepped(id, &model.model, &values, &processed);
        }
    }
    Ok(Stepped { model, processed })
}

/// Steps stream `id` with the frame and returns the reply's JSON (see [`step`]).
pub fn process(
    app: &App,
    id: &StreamId,
    model: Option<&Arc<CatalogModel>>,
    seq: Option<u64>,
    body: FrameBody<'_>,
    fields: Fields,
    transport: Transport,
) -> Result<String, ApiError> {
    let Stepped { model, processed } = step(app, Target::Stream(id), model, seq, body, transport)?;
    let reply = FrameReply { stream: id.as_str(), model: &model.model, processed: &processed, fields };
    reply.to_json().map_err(|_| ApiError::Internal)
}
