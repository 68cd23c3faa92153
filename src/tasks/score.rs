//! `expectd score`: the rows of a trace file through a model, in order, as one stream, exactly
//! as the server steps them; one line per row with the fault score (and type, where the model
//! has a detector; the raw statistic, where it has none).

use std::io::Write;
use std::path::PathBuf;

use serde_json::json;

use crate::dataset::read_table;
use crate::filter::Role;
use crate::report::OutputError;
use crate::tasks::wafer::eval::run_stream;
use crate::tasks::wafer::{rows_array, TableArgs};
use crate::tasks::TaskError;

#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[command(flatten)]
    pub table: TableArgs,
    /// A model without a detector flags rows whose `fault_score > 1 − a`.
    #[arg(long, default_value_t = 0.01)]
    pub false_alarm: f32,
    /// One JSON object per line.
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// CSV with a header line.
    #[arg(long)]
    pub csv: bool,
}

pub fn run(args: &ScoreArgs) -> Result<(), TaskError> {
    if !(0.0..=1.0).contains(&args.false_alarm) {
        return Err(TaskError::argument("--false-alarm", "in [0, 1]"));
    }
    let model = crate::modelfile::load(&args.model)?.model;
    let table = read_table(&args.table.data, &args.table.layout())?;
    if table.width() != model.shape().len() {
        // One value too many, unlabelled: most likely the label column of a labelled file.
        let hint = if table.width() == model.shape().len() + 1 && table.labels.is_none() {
            "; if each row starts with its label, add --label-column first"
        } else {
            ""
        };
        let what = format!("the rows of {} (for model {}{hint})", args.table.data.display(), model.name());
        return Err(TaskError::Width { what, expected: model.shape().len(), got: table.width() });
    }
    let rows = rows_array(&table)?;
    let verdicts = run_stream(&model, rows.view(), args.false_alarm)?;
    let fault_types: &[String] = match model.role() {
        Role::Emphasize(e) => e.detector().map_or(&[], |d| &d.fault_types),
        _ => &[],
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let write_err = |e: std::io::Error| OutputError::new(std::path::Path::new("stdout"), e);
    if args.csv {
        writeln!(out, "row,key,label,fault_score,statistic,flagged,fault_type").map_err(write_err)?;
    }
    for (i, v) in verdicts.iter().enumerate() {
        let key = table.keys.as_ref().and_then(|k| k.get(i)).map_or("", String::as_str);
        let label = table.labels.as_ref().and_then(|l| l.get(i)).map_or("", String::as_str);
        let fault_type = v.fault_type.and_then(|t| fault_types.get(t)).map_or("", String::as_str);
        let statistic = v.statistic.map_or(String::new(), |s| s.to_string());
        if args.json {
            let line = json!({"row": i, "key": key, "label": label, "fault_score": v.fault_score, "statistic": v.statistic,
                              "flagged": v.flagged, "fault_type": (!fault_type.is_empty()).then_some(fault_type)});
            writeln!(out, "{line}").map_err(write_err)?;
        } else if args.csv {
            writeln!(out, "{i},{key},{label},{},{statistic},{},{fault_type}", v.fault_score, v.flagged).map_err(write_err)?;
        } else {
            let mark = if v.flagged { "FAULT" } else { "ok" };
            let statistic = v.statistic.map_or(String::new(), |s| format!("{s:.4}"));
            writeln!(out, "{i:>6} {key} {label} {:.4} {statistic} {mark} {fault_type}", v.fault_score).map_err(write_err)?;
        }
    }
    Ok(out.flush().map_err(write_err)?)
}
