//! NAB's scoring (Numenta Anomaly Benchmark), standard profile, written from its rules (the
//! same rules as `../shared/tools/nab_score.py`, which a test checks this against):
//!
//! - a file of n records has a probationary period of min(⌊0.15 n⌋, 750) records, never scored;
//! - only the earliest detection inside an anomaly window counts, worth σ(y)/σ(−1) with
//!   y = −(hi − i + 1)/w (1 at the window's first record, about 0 at its end); a window without a
//!   detection costs `A_FN`;
//! - a detection outside every window costs −`A_FP`·σ(y), y measured from the end of the last
//!   window before it in that window's widths (little right after a window, `A_FP` from three
//!   widths on, and `A_FP` before the first window);
//! - a detector gets one threshold for every scored file together, the one (among its distinct
//!   scores, and "nothing detected") that maximises the summed raw score; ties go to the highest;
//! - normalised score = 100 (S − S_null)/(S_perfect − S_null), S_null being a constant score's.

use std::collections::BTreeMap;

/// The standard profile's weights.
pub const A_TP: f64 = 1.0;
pub const A_FP: f64 = -0.11;
pub const A_FN: f64 = -1.0;

/// Records of a file of `n` that NAB never scores (and a detector may learn from).
pub fn probation(n: usize) -> usize {
    (n * 15 / 100).min(750)
}

/// NAB's scaled sigmoid.
fn sigma(y: f64) -> f64 {
    if y > 3.0 {
        -1.0
    } else {
        2.0 / (1.0 + (5.0 * y).exp()) - 1.0
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NabError {
    #[error("{file}: `{timestamp}` is not a timestamp (YYYY-MM-DD HH:MM:SS[.ffffff])")]
    Timestamp { file: String, timestamp: String },
    #[error("{file}: the window {start} .. {end} covers no record")]
    EmptyWindow { file: String, start: String, end: String },
    #[error("{file}: anomaly windows overlap")]
    Overlapping { file: String },
}

/// A timestamp as a string that sorts in time: `YYYY-MM-DD HH:MM:SS.ffffff` (a `T` between date
/// and time and 0–6 fraction digits accepted), `None` for anything else.
pub fn instant(timestamp: &str) -> Option<String> {
    let s = timestamp.trim();
    let b = s.as_bytes();
    let digits = |r: std::ops::Range<usize>| b.get(r).is_some_and(|d| d.iter().all(u8::is_ascii_digit));
    let shape = b.len() >= 19
        && digits(0..4)
        && b[4] == b'-'
        && digits(5..7)
        && b[7] == b'-'
        && digits(8..10)
        && (b[10] == b' ' || b[10] == b'T')
        && digits(11..13)
        && b[13] == b':'
        && digits(14..16)
        && b[16] == b':'
        && digits(17..19);
    if !shape {
        return None;
    }
    let fraction = match &s[19..] {
        "" => "",
        f if f.len() <= 7 && f.starts_with('.') && digits(20..b.len()) => &f[1..],
        _ => return None,
    };
    Some(format!("{} {}.{fraction:0<6}", &s[..10], &s[11..19]))
}

/// One data file: what detecting each record is worth, fixed by its windows and its probation.
#[derive(Clone, Debug)]
pub struct NabFile {
    pub name: String,
    pub group: String,
    probation: usize,
    /// Per record, the corpus-wide id of its window (`None` outside every window).
    window_of: Vec<Option<usize>>,
    /// Per record, what detecting it adds: a window's share of `A_TP`, or a false positive's cost.
    value: Vec<f64>,
    windows: usize,
}

impl NabFile {
    /// `name` is `group/file.csv`; `windows` the labelled `[start, end]` pairs (inclusive);
    /// `first_window` the corpus-wide id its first window takes.
    pub fn new(name: &str, timestamps: &[String], windows: &[(String, String)], first_window: usize) -> Result<Self, NabError> {
        let parse = |t: &str| instant(t).ok_or_else(|| NabError::Timestamp { file: name.into(), timestamp: t.into() });
        let times = timestamps.iter().map(|t| parse(t)).collect::<Result<Vec<_>, _>>()?;
        let mut bounds = windows.iter().map(|(s, e)| Ok((parse(s)?, parse(e)?))).collect::<Result<Vec<_>, NabError>>()?;
        bounds.sort();
        let n = times.len();
        let mut spans: Vec<(usize, usize)> = Vec::with_capacity(bounds.len());
        for (start, end) in &bounds {
            let lo = times.partition_point(|t| t < start);
            if lo == n || times[lo] > *end {
                return Err(NabError::EmptyWindow { file: name.into(), start: start.clone(), end: end.clone() });
            }
            let mut hi = lo;
            while hi + 1 < n && times[hi + 1] <= *end {
                hi += 1;
            }
            if spans.last().is_some_and(|&(_, last)| lo <= last) {
                return Err(NabError::Overlapping { file: name.into() });
            }
            spans.push((lo, hi));
        }
        let sigma_start = sigma(-1.0);
        let (mut window_of, mut value) = (vec![None; n], vec![0.0; n]);
        let (mut k, mut previous): (usize, Option<(usize, usize)>) = (0, None);
        for i in 0..n {
            while k < spans.len() && i > spans[k].1 {
                previous = Some(spans[k]);
                k += 1;
            }
            value[i] = match (spans.get(k), previous) {
                (Some(&(lo, hi)), _) if lo <= i => {
                    window_of[i] = Some(first_window + k);
                    A_TP * sigma(-((hi - i + 1) as f64) / (hi - lo + 1) as f64) / sigma_start
                }
                (_, None) => A_FP,
                (_, Some((lo, hi))) => -A_FP * sigma((i - hi) as f64 / (hi - lo).max(1) as f64),
            };
        }
        let group = name.split('/').next().unwrap_or_default().to_string();
        Ok(NabFile { name: name.into(), group, probation: probation(n), window_of, value, windows: spans.len() })
    }

    pub fn records(&self) -> usize {
        self.value.len()
    }

    pub fn windows(&self) -> usize {
        self.windows
    }

    /// Raw score, windows hit and false-positive detections of `scores` (one per record) at
    /// `threshold` (`None`: nothing detected).
    pub fn score(&self, scores: &[f64], threshold: Option<f64>) -> FileScore {
        let mut hit = std::collections::BTreeSet::new();
        let (mut raw, mut false_positives) = (0.0, 0);
        if let Some(t) = threshold {
            for i in self.probation..self.records() {
                if scores.get(i).is_none_or(|&s| s < t) {
                    continue;
                }
                match self.window_of[i] {
                    None => {
                        raw += self.value[i];
                        false_positives += 1;
                    }
                    Some(w) => {
                        if hit.insert(w) {
                            raw += self.value[i];
                        }
                    }
                }
            }
        }
        FileScore { raw: raw + A_FN * (self.windows - hit.len()) as f64, hit: hit.len(), false_positives }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FileScore {
    pub raw: f64,
    pub hit: usize,
    pub false_positives: usize,
}

/// A detector's result on a corpus, at its threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorScore {
    /// `None`: the best it could do was to detect nothing.
    pub threshold: Option<f64>,
    pub raw: f64,
    pub normalised: f64,
    pub hit: usize,
    pub false_positives: usize,
    /// Per group: the normalised score (`None` without windows) and the false positives.
    pub groups: BTreeMap<String, (Option<f64>, usize)>,
}

/// The scored files, scored together.
#[derive(Clone, Debug)]
pub struct Corpus {
    files: Vec<NabFile>,
    /// A constant score's raw score, per file (S_null's parts).
    null: Vec<f64>,
}

impl Corpus {
    pub fn new(files: Vec<NabFile>) -> Self {
        let mut corpus = Corpus { files, null: Vec::new() };
        let constant: Vec<Vec<f64>> = corpus.files.iter().map(|f| vec![0.5; f.records()]).collect();
        let threshold = corpus.optimise(&constant).0;
        corpus.null = corpus.files.iter().zip(&constant).map(|(f, s)| f.score(s, threshold).raw).collect();
        corpus
    }

    pub fn files(&self) -> &[NabFile] {
        &self.files
    }

    pub fn windows(&self) -> usize {
        self.files.iter().map(NabFile::windows).sum()
    }

    /// The threshold that maximises the summed raw score of `scores` (per file, one per record),
    /// and that score: every distinct score is tried from the highest down, so ties go to the
    /// highest threshold.
    pub fn optimise(&self, scores: &[Vec<f64>]) -> (Option<f64>, f64) {
        best_threshold(self.files.iter().zip(scores.iter().map(Vec::as_slice)))
    }

    /// Leave-one-file-out: each file scored at the threshold best on all the others, the sum
    /// normalised as [`Corpus::score`] normalises. What a threshold learnt elsewhere gives on a
    /// file it never saw.
    pub fn leave_one_out(&self, scores: &[Vec<f64>]) -> f64 {
        let raw: f64 = (0..self.files.len())
            .map(|i| {
                let others =
                    self.files.iter().zip(scores).enumerate().filter(|&(j, _)| j != i).map(|(_, (f, s))| (f, s.as_slice()));
                self.files[i].score(&scores[i], best_threshold(others).0).raw
            })
            .sum();
        let (null, perfect): (f64, f64) = (self.null.iter().sum(), A_TP * self.windows() as f64);
        100.0 * (raw - null) / (perfect - null)
    }

    /// Each file's score at `threshold`.
    pub fn score_at(&self, scores: &[Vec<f64>], threshold: Option<f64>) -> Vec<FileScore> {
        self.files.iter().zip(scores).map(|(f, s)| f.score(s, threshold)).collect()
    }

    /// A detector's score: its best threshold over the whole corpus, and per group at that one.
    pub fn score(&self, scores: &[Vec<f64>]) -> DetectorScore {
        let threshold = self.optimise(scores).0;
        self.score_with(scores, threshold)
    }

    /// A detector's score at a given threshold.
    pub fn score_with(&self, scores: &[Vec<f64>], threshold: Option<f64>) -> DetectorScore {
        let per_file = self.score_at(scores, threshold);
        let normalise = |raw: f64, null: f64, windows: usize| {
            let perfect = A_TP * windows as f64;
            (perfect != null).then(|| 100.0 * (raw - null) / (perfect - null))
        };
        let mut groups: BTreeMap<String, (f64, f64, usize, usize)> = BTreeMap::new();
        for ((f, s), null) in self.files.iter().zip(&per_file).zip(&self.null) {
            let g = groups.entry(f.group.clone()).or_default();
            g.0 += s.raw;
            g.1 += null;
            g.2 += f.windows();
            g.3 += s.false_positives;
        }
        let raw = per_file.iter().map(|s| s.raw).sum();
        DetectorScore {
            threshold,
            raw,
            normalised: normalise(raw, self.null.iter().sum(), self.windows()).unwrap_or(f64::NAN),
            hit: per_file.iter().map(|s| s.hit).sum(),
            false_positives: per_file.iter().map(|s| s.false_positives).sum(),
            groups: groups.into_iter().map(|(k, (raw, null, w, fp))| (k, (normalise(raw, null, w), fp))).collect(),
        }
    }
}

/// The threshold that maximises the summed raw score of the files' scores, and that score.
fn best_threshold<'a>(files: impl Iterator<Item = (&'a NabFile, &'a [f64])>) -> (Option<f64>, f64) {
    let mut points: Vec<(f64, Option<usize>, f64)> = Vec::new();
    let mut windows = 0;
    for (f, s) in files {
        windows += f.windows();
        points.extend(
            (f.probation..f.records()).map(|i| (s.get(i).copied().unwrap_or(f64::NEG_INFINITY), f.window_of[i], f.value[i])),
        );
    }
    // Stable, as NAB's: within a tie the records keep their order.
    points.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut raw = A_FN * windows as f64;
    let (mut best_raw, mut best) = (raw, None);
    let mut earliest: BTreeMap<usize, f64> = BTreeMap::new();
    let mut j = 0;
    while j < points.len() {
        let t = points[j].0;
        while j < points.len() && points[j].0 == t {
            let (_, window, value) = points[j];
            match window {
                None => raw += value,
                Some(w) => match earliest.get(&w).copied() {
                    None => {
                        earliest.insert(w, value);
                        raw += value - A_FN;
                    }
                    Some(b) if value > b => {
                        earliest.insert(w, value);
                        raw += value - b;
                    }
                    Some(_) => {}
                },
            }
            j += 1;
        }
        if raw > best_raw {
            (best_raw, best) = (raw, Some(t));
        }
    }
    (best, best_raw)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamps(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("2020-01-01 {:02}:{:02}:00", i / 60, i % 60)).collect()
    }

    #[test]
    fn timestamps_sort_in_time_whatever_their_fraction() {
        assert_eq!(instant("2014-04-10 07:15:00").as_deref(), Some("2014-04-10 07:15:00.000000"));
        assert_eq!(instant("2014-04-10T07:15:00.5").as_deref(), Some("2014-04-10 07:15:00.500000"));
        assert!(instant("2014-04-10 07:15:00") < instant("2014-04-10 07:15:00.000001"));
        for bad in ["", "2014-04-10", "2014-04-10 07:15", "x014-04-10 07:15:00", "2014-04-10 07:15:00.1234567"] {
            assert!(instant(bad).is_none(), "{bad}");
        }
    }

    #[test]
    fn an_early_detection_in_a_window_is_worth_most_and_a_false_one_costs() {
        // 200 records: probation 30, one window over records 100..=119.
        let t = stamps(200);
        let file = NabFile::new("g/f.csv", &t, &[(t[100].clone(), t[119].clone())], 0).expect("file");
        assert_eq!(file.probation, 30);
        let at = |i: usize| {
            let mut s = vec![0.0; 200];
            s[i] = 1.0;
            file.score(&s, Some(0.5))
        };
        assert!((at(100).raw - 1.0).abs() < 1e-12, "the window's first record is worth A_TP");
        assert!(at(119).raw > 0.0 && at(119).raw < 0.15, "its last is worth little");
        assert_eq!(at(50).raw, A_FP + A_FN, "before the first window: A_FP, and the window missed");
        assert!(at(121).raw < A_FN && at(121).raw > A_FN + 0.3 * A_FP, "just after a window a detection costs little");
        assert!((at(199).raw - (-A_FP * sigma(80.0 / 19.0) + A_FN)).abs() < 1e-12);
        assert_eq!(at(10).raw, A_FN, "the probation is never scored");
        // Nothing detected, or a threshold above every score: the window is missed.
        assert_eq!(file.score(&vec![0.0; 200], None).raw, A_FN);
        let corpus = Corpus::new(vec![file]);
        let mut s = vec![0.0; 200];
        s[105] = 0.9;
        s[60] = 0.7;
        // 0.9 catches the window and nothing else; 0.7 would add a false positive.
        assert_eq!(corpus.optimise(&[s.clone()]).0, Some(0.9));
        let score = corpus.score(&[s]);
        assert_eq!((score.hit, score.false_positives), (1, 0));
        assert!(score.normalised > 90.0 && score.normalised < 100.0, "{}", score.normalised);
    }

    #[test]
    fn windows_that_cover_nothing_or_overlap_are_errors() {
        let t = stamps(50);
        let late = ("2021-01-01 00:00:00".to_string(), "2021-01-02 00:00:00".to_string());
        assert!(matches!(NabFile::new("g/f.csv", &t, &[late], 0), Err(NabError::EmptyWindow { .. })));
        let (a, b) = ((t[10].clone(), t[20].clone()), (t[15].clone(), t[25].clone()));
        assert!(matches!(NabFile::new("g/f.csv", &t, &[a, b], 0), Err(NabError::Overlapping { .. })));
    }
}
