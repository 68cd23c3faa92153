use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::{decode_image, image_to_input, DatasetError, ImageLimits};
use crate::filter::{InputRange, Shape};

/// One sequence of frames (one folder), in file-name order.
#[derive(Clone, Debug)]
pub struct Sequence {
    pub name: String,
    /// Paths relative to `frames/`.
    pub files: Vec<String>,
    pub inputs: Vec<Vec<f32>>,
    /// Per frame, the requested label columns (`None` when the frame has no label row).
    pub labels: Vec<Option<Vec<f32>>>,
}

/// A user data folder: `frames/` (PNG or JPEG, a sub-folder per sequence if there are
/// several) and optionally `labels.csv`, whose first column is `frame` (path relative to
/// `frames/`) followed by numeric columns.
#[derive(Clone, Debug)]
pub struct FrameSet {
    pub sequences: Vec<Sequence>,
}

impl FrameSet {
    pub fn frame_count(&self) -> usize {
        self.sequences.iter().map(|s| s.inputs.len()).sum()
    }
}

/// A position given as a fraction of the image's width or height (0 one edge, 1 the other), as
/// `labels.csv` and `filter`'s `output.csv` give it, in a model's pixels along an axis of
/// `pixels` (pixel centres at 0, 1, …, pixels − 1): the same place whatever the frames' size.
pub fn fraction_to_pixel(fraction: f32, pixels: usize) -> f32 {
    (fraction * pixels as f32 - 0.5).clamp(0.0, pixels as f32 - 1.0)
}

/// The inverse of [`fraction_to_pixel`].
pub fn pixel_to_fraction(pixel: f32, pixels: usize) -> f32 {
    (pixel + 0.5) / pixels as f32
}

/// Loads `dir` (either a data folder holding `frames/`, or a folder of images itself), resizing
/// each image to `shape`. `columns` names the label columns to read, in order; required ones
/// missing from the header are an error, optional ones (suffix `?`) become NaN.
pub fn load_frames(dir: &Path, shape: Shape, range: InputRange, columns: &[&str]) -> Result<FrameSet, DatasetError> {
    let frames_dir = if dir.join("frames").is_dir() { dir.join("frames") } else { dir.to_path_buf() };
    let labels_path = dir.join("labels.csv");
    let labels = if labels_path.is_file() { read_labels(&labels_path, columns)? } else { HashMap::new() };

    let mut groups: Vec<(String, Vec<PathBuf>)> = Vec::new();
    let mut top = image_files(&frames_dir)?;
    if !top.is_empty() {
        top.sort();
        groups.push((String::new(), top));
    }
    let mut subdirs: Vec<PathBuf> = read_dir(&frames_dir)?.into_iter().filter(|p| p.is_dir()).collect();
    subdirs.sort();
    for sub in subdirs {
        let mut files = image_files(&sub)?;
        files.sort();
        if !files.is_empty() {
            let name = sub.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            groups.push((name, files));
        }
    }
    if groups.is_empty() {
        return Err(DatasetError::Invalid(format!("no PNG or JPEG frames under {}", frames_dir.display())));
    }
    let mut sequences = Vec::with_capacity(groups.len());
    for (name, files) in groups {
        let mut seq = Sequence { name, files: Vec::new(), inputs: Vec::new(), labels: Vec::new() };
        for path in files {
            let rel = path.strip_prefix(&frames_dir).unwrap_or(&path).to_string_lossy().replace('\\', "/");
            let bytes = std::fs::read(&path).map_err(|e| DatasetError::io(&path, e))?;
            let img = decode_image(&bytes, &rel, ImageLimits::FILES)?;
            seq.inputs.push(image_to_input(&img, shape, range));
            seq.labels.push(labels.get(&rel).cloned());
            seq.files.push(rel);
        }
        sequences.push(seq);
    }
    Ok(FrameSet { sequences })
}

fn read_dir(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let entries = std::fs::read_dir(dir).map_err(|e| DatasetError::io(dir, e))?;
    entries.map(|e| e.map(|e| e.path()).map_err(|err| DatasetError::io(dir, err))).collect()
}

fn image_files(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    Ok(read_dir(dir)?
        .into_iter()
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect())
}

fn read_labels(path: &Path, columns: &[&str]) -> Result<HashMap<String, Vec<f32>>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let parse_err = |line: usize, message: String| DatasetError::Parse { path: path.display().to_string(), line, message };
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else { return Err(parse_err(1, "empty labels file".into())) };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if names.first() != Some(&"frame") {
        return Err(parse_err(1, "the first column must be `frame`".into()));
    }
    let index: Vec<Option<usize>> = columns
        .iter()
        .map(|c| {
            let (name, optional) = c.strip_suffix('?').map_or((*c, false), |n| (n, true));
            match names.iter().position(|n| *n == name) {
                Some(i) => Ok(Some(i)),
                None if optional => Ok(None),
                None => Err(parse_err(1, format!("missing column `{name}`"))),
            }
        })
        .collect::<Result<_, _>>()?;
    let mut out = HashMap::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let mut values = Vec::with_capacity(index.len());
        for (col, idx) in columns.iter().zip(&index) {
            let v = match idx {
                Some(j) => {
                    let field = fields.get(*j).ok_or_else(|| parse_err(i + 1, format!("missing value for `{col}`")))?;
                    if field.is_empty() {
                        f32::NAN
                    } else {
                        field.parse::<f32>().map_err(|_| parse_err(i + 1, format!("`{field}` is not a number")))?
                    }
                }
                None => f32::NAN,
            };
            values.push(v);
        }
        out.insert(fields[0].to_string(), values);
    }
    Ok(out)
}
