//! PNG and JPEG frames: decoded within a pixel budget, strictly (a truncated JPEG or a PNG
//! chunk whose checksum fails is an error, not a picture filled in with grey), made grey,
//! resized and scaled to a model's input range.
//!
//! The decoders are the ones `image` wraps (`png`, `zune-jpeg`), called directly because
//! `image` decodes JPEGs leniently and stops reading a PNG before its last chunks, and neither
//! can be told otherwise.

use std::io::Cursor;

use image::imageops::FilterType;
use image::{DynamicImage, ImageBuffer};
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;

use super::DatasetError;
use crate::filter::{InputRange, Shape};

/// How large an image may be decoded: its width × height, checked from the header before
/// anything is decoded, and what the decoder may allocate besides the picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageLimits {
    pub max_pixels: u64,
}

impl ImageLimits {
    /// The server's default: 4 megapixels (2048 × 2048), far more than any model's input needs.
    pub const SERVER: ImageLimits = ImageLimits { max_pixels: 1 << 22 };
    /// For users' own frame folders (`expectd train lane`, `expectd filter`): camera-sized
    /// pictures, 64 megapixels.
    pub const FILES: ImageLimits = ImageLimits { max_pixels: 1 << 26 };

    /// The most a decoder may hold besides the picture: as much as the widest picture it may
    /// produce (8 bytes a pixel, 16-bit RGBA), so that a small file cannot inflate past it.
    fn max_alloc(self) -> u64 {
        self.max_pixels.saturating_mul(8)
    }

    fn check(self, what: &str, width: u64, height: u64) -> Result<(), DatasetError> {
        if width.saturating_mul(height) > self.max_pixels {
            return Err(DatasetError::ImageTooLarge { what: what.to_string(), width, height, max_pixels: self.max_pixels });
        }
        Ok(())
    }
}

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";
const JPEG_MAGIC: &[u8] = b"\xff\xd8\xff";

/// Decodes PNG or JPEG bytes (told apart by their first bytes) within `limits`.
pub fn decode_image(bytes: &[u8], what: &str, limits: ImageLimits) -> Result<DynamicImage, DatasetError> {
    let decoded = if bytes.starts_with(PNG_MAGIC) {
        decode_png(bytes, what, limits)
    } else if bytes.starts_with(JPEG_MAGIC) {
        decode_jpeg(bytes, what, limits)
    } else {
        Err(bad("not a PNG or JPEG image"))
    };
    decoded.map_err(|e| match e {
        Decoded::Limit(e) => e,
        Decoded::Bad(message) => DatasetError::Image { what: what.to_string(), message },
    })
}

enum Decoded {
    Limit(DatasetError),
    Bad(String),
}

fn bad(e: impl std::fmt::Display) -> Decoded {
    Decoded::Bad(e.to_string())
}

fn decode_png(bytes: &[u8], what: &str, limits: ImageLimits) -> Result<DynamicImage, Decoded> {
    use png::{BitDepth, ColorType};
    let mut options = png::DecodeOptions::default();
    // Every chunk's checksum counts, ancillary ones too.
    options.set_skip_ancillary_crc_failures(false);
    let mut decoder = png::Decoder::new_with_options(Cursor::new(bytes), options);
    decoder.set_limits(png::Limits { bytes: usize::try_from(limits.max_alloc()).unwrap_or(usize::MAX) });
    let (width, height) = {
        let info = decoder.read_header_info().map_err(bad)?;
        (info.width, info.height)
    };
    limits.check(what, u64::from(width), u64::from(height)).map_err(Decoded::Limit)?;
    // Palettes and bit depths below 8 expanded to 8-bit channels, as `image` does.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(bad)?;
    let size = reader.output_buffer_size().ok_or_else(|| bad("image too large"))?;
    let mut buffer = vec![0u8; size];
    reader.next_frame(&mut buffer).map_err(bad)?;
    // The chunks after the picture, up to IEND, with their checksums.
    reader.finish().map_err(bad)?;
    let wide = |buffer: &[u8]| buffer.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect::<Vec<u16>>();
    let mismatch = || bad("decoded size does not match the header");
    let image = match reader.output_color_type() {
        (ColorType::Grayscale, BitDepth::Eight) => ImageBuffer::from_raw(width, height, buffer).map(DynamicImage::ImageLuma8),
        (ColorType::GrayscaleAlpha, BitDepth::Eight) => {
            ImageBuffer::from_raw(width, height, buffer).map(DynamicImage::ImageLumaA8)
        }
        (ColorType::Rgb, BitDepth::Eight) => ImageBuffer::from_raw(width, height, buffer).map(DynamicImage::ImageRgb8),
        (ColorType::Rgba, BitDepth::Eight) => ImageBuffer::from_raw(width, height, buffer).map(DynamicImage::ImageRgba8),
        (ColorType::Grayscale, BitDepth::Sixteen) => {
            ImageBuffer::from_raw(width, height, wide(&buffer)).map(DynamicImage::ImageLuma16)
        }
        (ColorType::GrayscaleAlpha, BitDepth::Sixteen) => {
            ImageBuffer::from_raw(width, height, wide(&buffer)).map(DynamicImage::ImageLumaA16)
        }
        (ColorType::Rgb, BitDepth::Sixteen) => ImageBuffer::from_raw(width, height, wide(&buffer)).map(DynamicImage::ImageRgb16),
        (ColorType::Rgba, BitDepth::Sixteen) => {
            ImageBuffer::from_raw(width, height, wide(&buffer)).map(DynamicImage::ImageRgba16)
        }
        (color, depth) => return Err(bad(format!("unsupported PNG colour type {color:?} at {depth:?}"))),
    };
    image.ok_or_else(mismatch)
}

fn decode_jpeg(bytes: &[u8], what: &str, limits: ImageLimits) -> Result<DynamicImage, Decoded> {
    // The pixel budget is the limit, not the decoder's own 16384 a side.
    let options = DecoderOptions::default().set_strict_mode(true).set_max_width(usize::MAX).set_max_height(usize::MAX);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    decoder.decode_headers().map_err(bad)?;
    let (width, height) = decoder.dimensions().ok_or_else(|| bad("no dimensions in the JPEG header"))?;
    limits.check(what, width as u64, height as u64).map_err(Decoded::Limit)?;
    // The colour spaces `image` keeps; any other is converted to RGB, as `image` does.
    let colour = match decoder.input_colorspace().ok_or_else(|| bad("no colour space in the JPEG header"))? {
        c @ (ColorSpace::RGB | ColorSpace::RGBA | ColorSpace::Luma | ColorSpace::LumaA) => c,
        _ => ColorSpace::RGB,
    };
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options.jpeg_set_out_colorspace(colour));
    let pixels = decoder.decode().map_err(bad)?;
    let (width, height) = (width as u32, height as u32);
    let image = match colour {
        ColorSpace::Luma => ImageBuffer::from_raw(width, height, pixels).map(DynamicImage::ImageLuma8),
        ColorSpace::LumaA => ImageBuffer::from_raw(width, height, pixels).map(DynamicImage::ImageLumaA8),
        ColorSpace::RGBA => ImageBuffer::from_raw(width, height, pixels).map(DynamicImage::ImageRgba8),
        _ => ImageBuffer::from_raw(width, height, pixels).map(DynamicImage::ImageRgb8),
    };
    image.ok_or_else(|| bad("decoded size does not match the header"))
}

/// Grey, resized to `shape` (rows × cols, area-averaging), and scaled so that black is
/// `range.low` and white `range.high`.
pub fn image_to_input(img: &DynamicImage, shape: Shape, range: InputRange) -> Vec<f32> {
    let grey = img.to_luma8();
    let resized = image::imageops::resize(&grey, shape.cols() as u32, shape.rows() as u32, FilterType::Triangle);
    let span = range.high - range.low;
    resized.pixels().map(|p| range.low + span * f32::from(p.0[0]) / 255.0).collect()
}
