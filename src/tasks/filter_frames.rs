//! `expectd filter`: a folder of image frames through any image model, one stream per
//! sequence, as the server would run it. Per frame it writes a picture like the paper's Fig. 3
//! (raw | expectation | what the task network saw, scaled up) and a CSV row of the task output.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::dataset::{load_frames, pixel_to_fraction};
use crate::filter::{step, Model, Readout, Role, RoleState, StepResult, TaskOutput};
use crate::report::{write_grey_png, OutputError};
use crate::tasks::TaskError;

#[derive(Debug, clap::Args)]
pub struct FilterArgs {
    /// A model file of an image model (lane, hand, cross, ...).
    #[arg(long)]
    pub model: PathBuf,
    /// A folder of PNG or JPEG frames (sorted by name; a sub-folder per sequence), or a data
    /// folder holding `frames/`.
    #[arg(long)]
    pub frames: PathBuf,
    /// Where to write the pictures and `output.csv` (one row per frame; a position model's
    /// coordinates as fractions of the frame's width or height, 0 one edge, 1 the other, as
    /// `labels.csv` takes them, so the two compare directly whatever the frames' size).
    #[arg(long)]
    pub out: PathBuf,
    /// How many screen pixels each input pixel becomes.
    #[arg(long, default_value_t = 8)]
    pub scale: u32,
}

/// Summary of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterSummary {
    pub frames: usize,
    pub sequences: usize,
    /// Mean over frames with an expectation of the mean `|x − expected|`.
    pub mean_difference: f32,
}

pub fn run(args: &FilterArgs) -> Result<(), TaskError> {
    let model = crate::modelfile::load(&args.model)?.model;
    let summary = filter_folder(&model, &args.frames, &args.out, args.scale)?;
    eprintln!(
        "{} frames in {} sequence(s) through {} ({}): mean |x - expected| {:.3}; wrote {}",
        summary.frames,
        summary.sequences,
        model.name(),
        model.role().name(),
        summary.mean_difference,
        args.out.display()
    );
    Ok(())
}

/// Runs every sequence under `frames` through `model` from a fresh stream state, writing one
/// picture per frame (same relative path, `.png`) and `output.csv` under `out`.
pub fn filter_folder(model: &Model, frames: &Path, out: &Path, scale: u32) -> Result<FilterSummary, TaskError> {
    if model.shape().rows() < 2 {
        return Err(TaskError::NotImages { model: model.name().to_string(), len: model.shape().len() });
    }
    let set = load_frames(frames, model.shape(), model.range(), &[])?;
    let mut csv = String::new();
    let (mut count, mut diff_sum, mut diff_count) = (0usize, 0.0f64, 0usize);
    for seq in &set.sequences {
        let mut state = RoleState::new(model);
        for (file, input) in seq.files.iter().zip(&seq.inputs) {
            let next = step(model, &state, input)?;
            state = next.state;
            let result = next.result;
            if csv.is_empty() {
                csv = header(model, &result.output);
            }
            let mean_difference = result.mean_difference();
            if let Some(m) = mean_difference {
                diff_sum += f64::from(m);
                diff_count += 1;
            }
            write_row(&mut csv, file, &seq.name, model, &result, mean_difference);
            write_grey_png(
                &out.join(picture_name(file)),
                &triptych(model, input, &result),
                model.shape().rows(),
                3 * model.shape().cols() + 2,
                scale,
            )?;
            count += 1;
        }
    }
    std::fs::create_dir_all(out).map_err(|e| OutputError::new(out, e))?;
    let csv_path = out.join("output.csv");
    std::fs::write(&csv_path, csv).map_err(|e| OutputError::new(&csv_path, e))?;
    Ok(FilterSummary {
        frames: count,
        sequences: set.sequences.len(),
        mean_difference: if diff_count == 0 { 0.0 } else { (diff_sum / diff_count as f64) as f32 },
    })
}

fn picture_name(file: &str) -> PathBuf {
    Path::new(file).with_extension("png")
}

/// Raw | expectation | filtered input (or, for roles that do not change the input, the
/// difference), side by side with a white column between panels, scaled to [0, 1].
fn triptych(model: &Model, raw: &[f32], result: &StepResult) -> Vec<f32> {
    let (rows, cols) = (model.shape().rows(), model.shape().cols());
    let span = (model.range().high - model.range().low).max(f32::EPSILON);
    let level = |v: f32| (v - model.range().low) / span;
    let third: Vec<f32> = match (&result.filtered, &result.difference) {
        (Some(f), _) => f.iter().map(|&v| level(v)).collect(),
        (None, Some(d)) => d.iter().map(|&v| v / span).collect(),
        (None, None) => raw.iter().map(|&v| level(v)).collect(),
    };
    // Before the first expectation exists, show the background: nothing is expected yet.
    let expectation: Vec<f32> = result.expectation.as_deref().unwrap_or(model.background()).iter().map(|&v| level(v)).collect();
    let panels = [raw.iter().map(|&v| level(v)).collect::<Vec<f32>>(), expectation, third];
    let width = 3 * cols + 2;
    let mut out = vec![1.0; rows * width];
    for (p, panel) in panels.iter().enumerate() {
        for r in 0..rows {
            let start = r * width + p * (cols + 1);
            out[start..start + cols].copy_from_slice(&panel[r * cols..(r + 1) * cols]);
        }
    }
    out
}

fn header(model: &Model, output: &TaskOutput) -> String {
    let mut columns = vec!["frame".to_string(), "sequence".to_string()];
    match (output, model.task().map(|t| &t.readout)) {
        (TaskOutput::Position { .. }, Some(Readout::Gaussian { axes })) => {
            for axis in axes {
                columns.push(axis.name.clone());
                columns.push(format!("{}_fit_error", axis.name));
            }
        }
        (TaskOutput::Class { .. }, _) => columns.extend(["class".into(), "probability".into()]),
        (TaskOutput::Fault { .. }, _) => columns.extend(["fault_type".into(), "probability".into()]),
        _ => {}
    }
    columns.extend(["mean_difference".into(), "fault_score".into()]);
    columns.join(",") + "\n"
}

fn write_row(csv: &mut String, file: &str, sequence: &str, model: &Model, result: &StepResult, mean_difference: Option<f32>) {
    let mut fields = vec![quoted(file), quoted(sequence)];
    match &result.output {
        TaskOutput::Position { values, fit_errors, .. } => {
            let axes = match model.task().map(|t| &t.readout) {
                Some(Readout::Gaussian { axes }) => axes.as_slice(),
                _ => &[],
            };
            for ((v, e), axis) in values.iter().zip(fit_errors).zip(axes) {
                fields.push(pixel_to_fraction(*v, axis.pixels).to_string());
                fields.push(e.to_string());
            }
        }
        TaskOutput::Class { index, probabilities } => {
            let label = match model.task().map(|t| &t.readout) {
                Some(Readout::Classes { labels }) => labels.get(*index).cloned().unwrap_or_else(|| index.to_string()),
                _ => index.to_string(),
            };
            fields.push(quoted(&label));
            fields.push(probabilities.get(*index).copied().unwrap_or(0.0).to_string());
        }
        TaskOutput::Fault { fault_type, probabilities } => {
            let index = fault_type.map_or(0, |t| t + 1);
            let name = match (model.role(), fault_type) {
                (_, None) => "normal".to_string(),
                (Role::Emphasize(e), Some(t)) => {
                    e.detector().and_then(|d| d.fault_types.get(*t).cloned()).unwrap_or_else(|| t.to_string())
                }
                (_, Some(t)) => t.to_string(),
            };
            fields.push(quoted(&name));
            fields.push(probabilities.get(index).copied().unwrap_or(0.0).to_string());
        }
        TaskOutput::None => {}
    }
    fields.push(mean_difference.map_or_else(String::new, |m| m.to_string()));
    fields.push(result.fault_score.to_string());
    let _ = writeln!(csv, "{}", fields.join(","));
}

/// A CSV field, quoted when it holds a comma, quote or line break.
fn quoted(field: &str) -> String {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_string()
    }
}
