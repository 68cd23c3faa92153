//! The on-disk model format, versions 1 to 7.
//!
//! Layout: an 8-byte magic `EXPECTD\0`, then a little-endian header — format version (u16),
//! model kind (u8 length + UTF-8 name), input rows and columns (u32 each), body length (u64),
//! CRC-32 of the body (u32) — then the body, a postcard encoding of that version's file types.
//!
//! Each version's file types are frozen in a module of their own (`v1` to `v7`) and read by
//! conversion into today's domain types; the file types never leak out of this module. A version
//! adds role variants after the previous version's, so a body of older roles is the same bytes in
//! every later version. `write` is the one writer: a model is written in the oldest version that
//! holds it (1: de-emphasis against the last frame, emphasis, saliency, observe; 2: the two-frame
//! surprise; 3: emphasis with a drift direction; 4: a detector reading across the drift; 5: the
//! saliency pair; 6: the pair rules 5 cannot hold; 7: emphasis judged by a tracked score).

use std::path::Path;

use crate::filter::{Model, ModelError};

mod v1;
mod v2;
mod v3;
mod v4;
mod v5;
mod v6;
mod v7;
mod write;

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
pub const FORMAT_VERSION: u16 = v7::VERSION;
/// The oldest format version read.
pub const OLDEST_VERSION: u16 = v1::VERSION;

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

pub fn save(file: &ModelFile, path: &Path) -> Result<(), ModelFileError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| ModelFileError::Io { path: dir.display().to_string(), source })?;
    }
    std::fs::write(path, encode(file)?).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })
}

pub fn load(path: &Path) -> Result<ModelFile, ModelFileError> {
    let bytes = std::fs::read(path).map_err(|source| ModelFileError::Io { path: path.display().to_string(), source })?;
    decode(&bytes).map_err(|e| ModelFileError::InFile { path: path.display().to_string(), source: Box::new(e) })
}

pub fn encode(file: &ModelFile) -> Result<Vec<u8>, ModelFileError> {
    let model = &file.model;
    let body = write::body(file)?;
    let kind = file.kind.name().as_bytes();
    let mut out = Vec::with_capacity(body.len() + 40);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&write::version(model).to_le_bytes());
    out.push(kind.len() as u8);
    out.extend_from_slice(kind);
    out.extend_from_slice(&(model.shape().rows() as u32).to_le_bytes());
    out.extend_from_slice(&(model.shape().cols() as u32).to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// A format version's reader of a body: the model and the kind the body names.
type Reader = fn(&[u8]) -> Result<(ModelKind, Model), ModelFileError>;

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
    let read: Reader = match version {
        v1::VERSION => |body| v1::read(body, v1::role),
        v2::VERSION => |body| v1::read(body, v2::role),
        v3::VERSION => |body| v1::read(body, v3::role),
        v4::VERSION => |body| v1::read(body, v4::role),
        v5::VERSION => |body| v1::read(body, v5::role),
        v6::VERSION => |body| v1::read(body, v6::role),
        v7::VERSION => |body| v1::read(body, v7::role),
        found => return Err(ModelFileError::Version { found }),
    };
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
    let (body_kind, model) = read(body)?;
    // Every file is written in the oldest version that holds its model, so any other version in
    // the header is damage (the checksum covers only the body).
    if write::version(&model) != version {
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

fn bad(msg: &str) -> ModelFileError {
    ModelFileError::Decode(msg.to_string())
}
