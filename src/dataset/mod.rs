//! Reading users' data: image frames with labels, and numeric tables.

mod frames;
mod images;
mod table;

pub use frames::{fraction_to_pixel, load_frames, pixel_to_fraction, FrameSet, Sequence};
pub use images::{decode_image, image_to_input, ImageLimits};
pub use table::{parse_table, read_table, sliding_windows, Table, TableLayout};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("cannot decode image {what}: {message}")]
    Image { what: String, message: String },
    #[error("image {what} is {width}x{height} pixels, more than the limit of {max_pixels}")]
    ImageTooLarge { what: String, width: u64, height: u64, max_pixels: u64 },
    #[error("{path}, line {line}: {message}")]
    Parse { path: String, line: usize, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl DatasetError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        DatasetError::Io { path: path.display().to_string(), source }
    }
}
