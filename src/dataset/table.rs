use std::path::Path;

use super::DatasetError;

/// How a numeric table is laid out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TableLayout {
    /// The first column of each row is its label (the UCR archive's layout).
    pub label_first: bool,
    /// The file holds one variable per row: rows become columns.
    pub transpose: bool,
    /// Turn a one-column stream (or `timestamp,value` lines) into rows of `W` consecutive
    /// values, one row per `W` values (a trailing partial window is dropped).
    pub window: Option<usize>,
}

/// Numeric rows in stream order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    pub rows: Vec<Vec<f32>>,
    /// Per row, its label as written, when the layout has labels.
    pub labels: Option<Vec<String>>,
    /// Per row, the non-numeric key that led its line (e.g. a timestamp; for a window, the first
    /// value's), when the lines had one.
    pub keys: Option<Vec<String>>,
}

impl Table {
    pub fn width(&self) -> usize {
        self.rows.first().map_or(0, Vec::len)
    }
}

/// Reads a table of numbers separated by tabs, commas or spaces. A first line that is not
/// numeric is a header and skipped; so are blank lines and lines starting with `#`. A leading
/// field that is not a number (a timestamp) is kept as the row's key.
pub fn read_table(path: &Path, layout: &TableLayout) -> Result<Table, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    parse_table(&text, &path.display().to_string(), layout)
}

/// [`read_table`] on text; `what` names the source in errors.
pub fn parse_table(text: &str, what: &str, layout: &TableLayout) -> Result<Table, DatasetError> {
    let err = |line: usize, message: String| DatasetError::Parse { path: what.to_string(), line, message };
    let mut labels = Vec::new();
    let mut keys = Vec::new();
    let mut rows: Vec<Vec<f32>> = Vec::new();
    let mut first_content = true;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut fields = split_fields(line);
        let header = first_content && fields.last().is_some_and(|f| f.parse::<f32>().is_err());
        let key_led = fields.len() > 1 && fields[0].parse::<f32>().is_err() && !layout.label_first;
        first_content = false;
        if header {
            continue;
        }
        if key_led {
            keys.push(fields.remove(0).to_string());
        }
        if layout.label_first && !layout.transpose {
            if fields.len() < 2 {
                return Err(err(i + 1, "a labelled row needs a label and at least one value".into()));
            }
            labels.push(fields.remove(0).to_string());
        }
        let row = fields
            .iter()
            .enumerate()
            .map(|(j, f)| match f.parse::<f32>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(err(i + 1, format!("field {} `{f}` is not a finite number", j + 1))),
            })
            .collect::<Result<Vec<f32>, _>>()?;
        if let Some(first) = rows.first() {
            if first.len() != row.len() && layout.window.is_none() {
                return Err(err(i + 1, format!("{} values, earlier rows have {}", row.len(), first.len())));
            }
        }
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(DatasetError::Invalid(format!("{what} has no numeric rows")));
    }
    if layout.transpose {
        let width = rows[0].len();
        rows = (0..width).map(|j| rows.iter().map(|r| r[j]).collect()).collect();
        if layout.label_first {
            labels = rows.iter_mut().map(|r| r.remove(0).to_string()).collect();
        }
    }
    let keys = (keys.len() == rows.len() && !layout.transpose).then_some(keys);
    let mut table = Table { rows, labels: layout.label_first.then_some(labels), keys };
    if let Some(w) = layout.window {
        table = windowed(table, w, what)?;
    }
    Ok(table)
}

/// Tabs or commas when the line has them (so a timestamp may hold spaces), else runs of spaces.
fn split_fields(line: &str) -> Vec<&str> {
    let fields: Vec<&str> = if line.contains('\t') {
        line.split('\t').collect()
    } else if line.contains(',') {
        line.split(',').collect()
    } else {
        line.split(' ').collect()
    };
    fields.into_iter().map(str::trim).filter(|f| !f.is_empty()).collect()
}

/// Consecutive, non-overlapping windows of `w` values from a one-value-per-line stream (the last
/// value of each line is taken, so `timestamp,value` works).
fn windowed(table: Table, w: usize, what: &str) -> Result<Table, DatasetError> {
    if w == 0 {
        return Err(DatasetError::Invalid("--window must be positive".into()));
    }
    if table.labels.is_some() {
        return Err(DatasetError::Invalid("--window reads a one-column stream; it cannot take --label-column".into()));
    }
    // Windows over several columns would mix variables: refused, not a column silently kept.
    if let Some((i, row)) = table.rows.iter().enumerate().find(|(_, r)| r.len() != 1) {
        return Err(DatasetError::Invalid(format!(
            "{what}: data row {} has {} values; --window reads a one-column stream (or timestamp,value lines)",
            i + 1,
            row.len()
        )));
    }
    let values: Vec<f32> = table.rows.iter().map(|r| r[0]).collect();
    let rows: Vec<Vec<f32>> = values.chunks_exact(w).map(<[f32]>::to_vec).collect();
    if rows.is_empty() {
        return Err(DatasetError::Invalid(format!("{what} has fewer than {w} values for one window")));
    }
    let keys = table.keys.map(|k| k.iter().step_by(w).take(rows.len()).cloned().collect());
    Ok(Table { rows, labels: None, keys })
}

/// Every value's window of `w` (one row per value from the `w`-th on): row j holds values
/// j .. j + w, so it ends at value j + w − 1.
pub fn sliding_windows(values: &[f32], w: usize) -> ndarray::Array2<f32> {
    let rows = values.len().saturating_sub(w.saturating_sub(1));
    ndarray::Array2::from_shape_fn((rows, w), |(j, k)| values[j + k])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(text: &str, layout: TableLayout, rows: &[&[f32]], labels: Option<&[&str]>) {
        let t = parse_table(text, "test", &layout).expect("parses");
        assert_eq!(t.rows, rows.iter().map(|r| r.to_vec()).collect::<Vec<_>>());
        assert_eq!(t.labels, labels.map(|l| l.iter().map(|s| s.to_string()).collect()));
    }

    #[test]
    fn separators_labels_transpose_and_windows() {
        check("1\t2\t3\n4,5,6\n7 8  9\n", TableLayout::default(), &[&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0], &[7.0, 8.0, 9.0]], None);
        let labelled = TableLayout { label_first: true, ..Default::default() };
        check("1\t0.5\t0.25\n-1\t2\t3\n", labelled, &[&[0.5, 0.25], &[2.0, 3.0]], Some(&["1", "-1"]));
        let transposed = TableLayout { transpose: true, ..Default::default() };
        check("1 2 3\n4 5 6\n", transposed, &[&[1.0, 4.0], &[2.0, 5.0], &[3.0, 6.0]], None);
        let windows = TableLayout { window: Some(2), ..Default::default() };
        let t =
            parse_table("timestamp,value\n2014-01-01 00:00:00,1\nt1,2\nt2,3\nt3,4\nt4,5\n", "test", &windows).expect("parses");
        assert_eq!(t.rows, vec![vec![1.0, 2.0], vec![3.0, 4.0]]);
        assert_eq!(t.keys, Some(vec!["2014-01-01 00:00:00".to_string(), "t2".to_string()]));
    }

    #[test]
    fn a_sliding_window_ends_at_each_value() {
        let rows = sliding_windows(&[1.0, 2.0, 3.0, 4.0], 3);
        assert_eq!(rows, ndarray::array![[1.0, 2.0, 3.0], [2.0, 3.0, 4.0]]);
        assert_eq!(sliding_windows(&[1.0], 3).nrows(), 0);
    }

    #[test]
    fn ragged_or_non_numeric_rows_are_errors_not_panics() {
        assert!(parse_table("1 2\n3\n", "t", &TableLayout::default()).is_err());
        assert!(parse_table("1 2\n3 x\n", "t", &TableLayout::default()).is_err());
        assert!(parse_table("1 2\n3 NaN\n", "t", &TableLayout::default()).is_err());
        assert!(parse_table("", "t", &TableLayout::default()).is_err());
        assert!(parse_table("1\n", "t", &TableLayout { window: Some(0), ..Default::default() }).is_err());
        let err =
            parse_table("1 2\n3 4\n", "t", &TableLayout { window: Some(2), ..Default::default() }).expect_err("two columns");
        assert!(err.to_string().contains("one-column"), "{err}");
    }
}
