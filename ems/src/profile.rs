//! Load and PV profiles: CSV time series read with chrono, validated, and resampled to
//! the dispatch interval over the planning window.
//!
//! # File format
//!
//! A CSV file with a header row (line 1) holding a `time` column and one or more value
//! columns. `time` is ISO 8601: local naive `YYYY-MM-DDTHH:MM:SS` (fractional seconds and
//! `YYYY-MM-DDTHH:MM` accepted, `T` or a space between date and time), or with a UTC offset
//! (`+02:00`, `+0200`) or `Z`. A file either gives an offset on every row or on none.
//! Values are instantaneous samples at their time stamp (as in `profiles/SOURCES.md`).
//!
//! The caller says what the values mean with [`ProfileKind`]:
//!
//! | kind | value columns | negative values |
//! |---|---|---|
//! | [`ProfileKind::LoadPerUnit`] | exactly one (any name): multiplier of the feeder's nominal loads | rejected |
//! | [`ProfileKind::PvPerUnit`] | exactly one (any name): per unit of the PV plant rating | rejected |
//! | [`ProfileKind::PvKw`] | exactly one (any name): PV plant output, kW (all three phases) | rejected |
//! | [`ProfileKind::PhaseKw`] | `p_a_kw`, `p_b_kw`, `p_c_kw`, optionally all of `q_a_kvar`, `q_b_kvar`, `q_c_kvar` | allowed (net load) |
//! | [`ProfileKind::GroupKw`] | `<group>_kw`, optionally `<group>_kvar`, per load group | allowed (net load) |
//!
//! # Validation
//!
//! Times strictly increasing (a repeated time is [`ProfileError::DuplicateTime`], an
//! earlier one [`ProfileError::NotIncreasing`]); empty, non-numeric, NaN or infinite values
//! and negative values where the table above rejects them are errors naming the file, the
//! line (1-based, the header is line 1) and the column. A step longer than 1.5 times the
//! median step is a *gap*: not an error, but a [`ProfileWarning::Gap`] with both times;
//! resampling interpolates linearly across it.
//!
//! # Resampling
//!
//! The samples define a piecewise-linear signal v(t). Interval k of the window covers
//! `[start + k dt, start + (k+1) dt)` and gets the **exact mean of the piecewise-linear
//! signal over that interval**, `(1/dt) * integral v(t) dt`, computed from the cumulative
//! trapezoidal integral of the samples. The means are therefore energy preserving: when
//! `dt` divides the window, `sum_k mean_k * dt` equals the trapezoidal integral of the
//! samples over the window (to rounding). When the samples fall on the interval
//! boundaries this is the trapezoidal average of the samples inside each interval. The
//! default window is 07:00-19:00 of the first sample's date (144 intervals at 300 s, 720
//! at 60 s); a window not covered by the samples is an error, never extrapolated. If
//! `dt` does not divide the window, the incomplete last interval is dropped and reported
//! in [`Resampled::dropped_tail_s`].
//!
//! ```
//! use ems::profile::{parse_profile, ProfileKind, Window};
//! use std::path::Path;
//! let csv = "time,value\n2019-06-21T07:00:00,0\n2019-06-21T13:00:00,1\n2019-06-21T19:00:00,0\n";
//! let p = parse_profile(csv, Path::new("pv.csv"), ProfileKind::PvPerUnit).unwrap();
//! let r = p.resample(&p.default_window(), 3600.0).unwrap();
//! assert_eq!(r.len(), 12);
//! assert!((r.single()[0] - 1.0 / 12.0).abs() < 1e-12); // mean of the ramp over 07-08 h
//! let energy_pu_h: f64 = r.single().iter().sum::<f64>() * 1.0;
//! assert!((energy_pu_h - 6.0).abs() < 1e-12); // triangle: 12 h x 1 pu / 2
//! ```

use chrono::{DateTime, FixedOffset, NaiveDate, NaiveDateTime, NaiveTime, TimeDelta};
use std::fmt;
use std::path::{Path, PathBuf};

/// What a profile's value columns mean (see the module table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProfileKind {
    /// One column: per-unit multiplier of every feeder load's nominal kW and kvar.
    LoadPerUnit,
    /// One column: PV output per unit of the PV plant's rating.
    PvPerUnit,
    /// One column: PV plant output in kW (sum of the three phases).
    PvKw,
    /// `p_a_kw`, `p_b_kw`, `p_c_kw` (and optionally `q_a_kvar`, `q_b_kvar`, `q_c_kvar`):
    /// total demand per phase.
    PhaseKw,
    /// `<group>_kw` (and optionally `<group>_kvar`): demand per load group.
    GroupKw,
}

impl ProfileKind {
    /// True when negative values are rejected for this kind.
    pub fn rejects_negative(self) -> bool {
        matches!(
            self,
            ProfileKind::LoadPerUnit | ProfileKind::PvPerUnit | ProfileKind::PvKw
        )
    }

    /// The largest value that can be right for this kind, with what a larger one most
    /// likely is; `None` where the kind has no bound of its own.
    ///
    /// A per-unit load profile multiplies the feeder's nominal loads: a day at more than
    /// 3 times the feeder's nominal load is not a day a feeder survives, and a value of
    /// hundreds or thousands is a profile in kW or W read as per unit. A per-unit PV
    /// profile is the plant's AC output over its rating, which the inverter caps at 1 (10 %
    /// is allowed for a rating stated in kW against a kVA cap).
    pub fn plausible_max(self) -> Option<(f64, &'static str)> {
        match self {
            ProfileKind::LoadPerUnit => Some((
                3.0,
                "load profiles are per unit of the feeder's nominal load (1 = the feeder's own kW and kvar); values this large look like kW or W",
            )),
            ProfileKind::PvPerUnit => Some((
                1.1,
                "PV profiles are per unit of the PV plant's rating (1 = rated output); values above it look like kW, W or W/m2",
            )),
            _ => None,
        }
    }

    /// True when the kind takes exactly one value column.
    pub fn single_column(self) -> bool {
        matches!(
            self,
            ProfileKind::LoadPerUnit | ProfileKind::PvPerUnit | ProfileKind::PvKw
        )
    }
}

impl fmt::Display for ProfileKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            ProfileKind::LoadPerUnit => "load per-unit profile",
            ProfileKind::PvPerUnit => "PV per-unit profile",
            ProfileKind::PvKw => "PV kW profile",
            ProfileKind::PhaseKw => "per-phase kW/kvar profile",
            ProfileKind::GroupKw => "per-group kW/kvar profile",
        };
        f.write_str(s)
    }
}

/// Everything that can go wrong reading or resampling a profile. Every variant names the
/// file; row-level variants name the 1-based line (header = line 1) and the column.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", file.display())]
    Io {
        /// Profile file.
        file: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The CSV structure is broken (bad quoting, wrong field count, invalid UTF-8).
    #[error("{}:{line}: malformed CSV: {message}", file.display())]
    Csv {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// What the CSV reader said.
        message: String,
    },
    /// The file is empty (no header line).
    #[error("{}: the file is empty; a profile is a CSV file with a header line `time,<value>` and one row per instant, e.g. `2019-07-24T07:00:00,0.85` ({kind})", file.display())]
    Empty {
        /// Profile file.
        file: PathBuf,
        /// What the file should hold.
        kind: ProfileKind,
    },
    /// The header has no `time` column.
    #[error("{}:1: no `time` column (header: {header})", file.display())]
    NoTimeColumn {
        /// Profile file.
        file: PathBuf,
        /// The header as read.
        header: String,
    },
    /// A column name appears twice in the header.
    #[error("{}:1: column `{column}` appears twice", file.display())]
    DuplicateColumn {
        /// Profile file.
        file: PathBuf,
        /// Column name.
        column: String,
    },
    /// The header does not have the value columns the kind needs.
    #[error("{}:1: {kind} needs column `{column}`", file.display())]
    MissingColumn {
        /// Profile file.
        file: PathBuf,
        /// Column that is missing (or a description such as `one value column`).
        column: String,
        /// What the caller said the file holds.
        kind: ProfileKind,
    },
    /// A value column the kind does not allow.
    #[error("{}:1: column `{column}` is not allowed in a {kind}", file.display())]
    UnexpectedColumn {
        /// Profile file.
        file: PathBuf,
        /// Column name.
        column: String,
        /// What the caller said the file holds.
        kind: ProfileKind,
    },
    /// Fewer than two data rows.
    #[error("{}: {rows} data row(s); a profile needs at least two", file.display())]
    TooFewRows {
        /// Profile file.
        file: PathBuf,
        /// Number of data rows.
        rows: usize,
    },
    /// A `time` value that is not ISO 8601.
    #[error("{}:{line}: column `{column}`: `{value}` is not an ISO 8601 time (YYYY-MM-DDTHH:MM:SS, optionally with offset or Z)", file.display())]
    BadTime {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name (`time`).
        column: String,
        /// The text found.
        value: String,
    },
    /// Some rows carry a UTC offset and others do not.
    #[error("{}:{line}: column `{column}`: `{value}` mixes times with and without UTC offset (line {first_line} set the style)", file.display())]
    MixedOffsets {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name (`time`).
        column: String,
        /// The text found.
        value: String,
        /// Line of the first data row.
        first_line: usize,
    },
    /// The same time twice.
    #[error("{}:{line}: column `{column}`: {time} repeats line {previous_line}", file.display())]
    DuplicateTime {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name (`time`).
        column: String,
        /// The repeated time.
        time: String,
        /// Line that had it first.
        previous_line: usize,
    },
    /// A time earlier than the previous row's.
    #[error("{}:{line}: column `{column}`: {time} is earlier than {previous} on line {previous_line}; times must increase", file.display())]
    NotIncreasing {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name (`time`).
        column: String,
        /// This row's time.
        time: String,
        /// The previous row's time.
        previous: String,
        /// The previous row's line.
        previous_line: usize,
    },
    /// An empty value field.
    #[error("{}:{line}: column `{column}`: empty value", file.display())]
    EmptyValue {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name.
        column: String,
    },
    /// A value that is not a number.
    #[error("{}:{line}: column `{column}`: `{value}` is not a number", file.display())]
    NotANumber {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name.
        column: String,
        /// The text found.
        value: String,
    },
    /// NaN or infinity.
    #[error("{}:{line}: column `{column}`: `{value}` is not finite", file.display())]
    NonFinite {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name.
        column: String,
        /// The text found.
        value: String,
    },
    /// A value no profile of this kind can hold (wrong units, most likely).
    #[error("{}:{line}: column `{column}`: {value} in a {kind} is above the plausible {max}: {hint}", file.display())]
    Implausible {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name.
        column: String,
        /// The value found.
        value: f64,
        /// The largest plausible value.
        max: f64,
        /// What the value most likely is.
        hint: &'static str,
        /// Profile kind.
        kind: ProfileKind,
    },
    /// A negative value where the kind does not allow one (PV, per-unit load).
    #[error("{}:{line}: column `{column}`: negative value {value} in a {kind}", file.display())]
    Negative {
        /// Profile file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// Column name.
        column: String,
        /// The value.
        value: f64,
        /// What the caller said the file holds.
        kind: ProfileKind,
    },
    /// The planning window is empty or reversed.
    #[error("{}: window {start} .. {end} is empty", file.display())]
    EmptyWindow {
        /// Profile file.
        file: PathBuf,
        /// Window start (local clock).
        start: NaiveDateTime,
        /// Window end (local clock).
        end: NaiveDateTime,
    },
    /// The samples do not cover the planning window.
    #[error("{}: window {start} .. {end} is not covered by the samples ({first} .. {last})", file.display())]
    WindowNotCovered {
        /// Profile file.
        file: PathBuf,
        /// Window start (local clock).
        start: NaiveDateTime,
        /// Window end (local clock).
        end: NaiveDateTime,
        /// First sample time (local clock).
        first: NaiveDateTime,
        /// Last sample time (local clock).
        last: NaiveDateTime,
    },
    /// A dispatch interval that is not positive, or longer than the window.
    #[error("{}: dispatch interval {dt_s} s does not fit the {window_s} s window", file.display())]
    BadInterval {
        /// Profile file.
        file: PathBuf,
        /// Requested interval, s.
        dt_s: f64,
        /// Window length, s.
        window_s: f64,
    },
}

/// A finding that does not stop the read.
#[derive(Debug, Clone, PartialEq)]
pub enum ProfileWarning {
    /// A step longer than 1.5 times the median step.
    Gap {
        /// Profile file.
        file: PathBuf,
        /// Line of the sample after the gap.
        line: usize,
        /// Time of the sample before the gap (as written).
        after: String,
        /// Time of the sample after the gap (as written).
        before: String,
        /// Length of the step, s.
        step_s: f64,
        /// Median step of the file, s.
        median_step_s: f64,
    },
}

impl fmt::Display for ProfileWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProfileWarning::Gap {
                file,
                line,
                after,
                before,
                step_s,
                median_step_s,
            } => write!(
                f,
                "{}:{line}: gap of {step_s} s between {after} and {before} (median step {median_step_s} s); interpolated linearly",
                file.display()
            ),
        }
    }
}

/// The planning window in local clock time: `[start, end)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// First instant of the window (local clock).
    pub start: NaiveDateTime,
    /// End of the window, exclusive (local clock).
    pub end: NaiveDateTime,
}

impl Window {
    /// `[start, end)`.
    pub fn new(start: NaiveDateTime, end: NaiveDateTime) -> Self {
        Self { start, end }
    }

    /// 07:00-19:00 of `date`, the default planning window.
    pub fn daytime(date: NaiveDate) -> Self {
        Self {
            start: date.and_time(NaiveTime::from_hms_opt(7, 0, 0).expect("valid time")),
            end: date.and_time(NaiveTime::from_hms_opt(19, 0, 0).expect("valid time")),
        }
    }

    /// Window length, s.
    pub fn duration_s(&self) -> f64 {
        seconds(self.end - self.start)
    }
}

/// A validated profile: sample times and values, column by column.
#[derive(Debug, Clone)]
pub struct Profile {
    /// The file it came from (or the origin given to [`parse_profile`]).
    pub file: PathBuf,
    /// What the values mean.
    pub kind: ProfileKind,
    /// Value column names (lower case, header order, without `time`).
    pub columns: Vec<String>,
    /// Local clock time of each sample (for offset-carrying files: the wall time at the
    /// first sample's offset).
    pub times: Vec<NaiveDateTime>,
    /// The first sample's UTC offset, if the file gives offsets.
    pub offset: Option<FixedOffset>,
    /// Sample times, s after the first sample (from the absolute instants when offsets
    /// are given).
    pub t_s: Vec<f64>,
    /// Values, `values[column][row]`.
    pub values: Vec<Vec<f64>>,
    /// 1-based line of each sample.
    pub lines: Vec<usize>,
    /// Gaps and other findings that did not stop the read.
    pub warnings: Vec<ProfileWarning>,
}

/// A profile resampled to the dispatch interval over a window.
#[derive(Debug, Clone)]
pub struct Resampled {
    /// The file it came from.
    pub file: PathBuf,
    /// What the values mean.
    pub kind: ProfileKind,
    /// Value column names (as in [`Profile::columns`]).
    pub columns: Vec<String>,
    /// Start of interval 0 (local clock).
    pub start: NaiveDateTime,
    /// UTC offset of the local clock, if the file gave one.
    pub offset: Option<FixedOffset>,
    /// Dispatch interval, s.
    pub dt_s: f64,
    /// Interval means, `values[column][interval]`.
    pub values: Vec<Vec<f64>>,
    /// Length of the window's incomplete tail that was dropped, s (0 when `dt_s`
    /// divides the window).
    pub dropped_tail_s: f64,
}

impl Resampled {
    /// Number of intervals.
    pub fn len(&self) -> usize {
        self.values.first().map_or(0, Vec::len)
    }

    /// True when there are no intervals.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The interval means of the column called `name` (lower case).
    pub fn series(&self, name: &str) -> Option<&[f64]> {
        let name = name.to_ascii_lowercase();
        self.columns
            .iter()
            .position(|c| *c == name)
            .map(|i| self.values[i].as_slice())
    }

    /// The first (for single-column kinds, the only) column's interval means.
    pub fn single(&self) -> &[f64] {
        &self.values[0]
    }

    /// Start of interval `k` (local clock).
    pub fn interval_start(&self, k: usize) -> NaiveDateTime {
        self.start + delta_s(k as f64 * self.dt_s)
    }

    /// Energy of column `c` over the resampled window, value-hours (pu-h or kWh).
    pub fn energy_h(&self, c: usize) -> f64 {
        self.values[c].iter().sum::<f64>() * self.dt_s / 3600.0
    }
}

fn seconds(d: TimeDelta) -> f64 {
    d.num_seconds() as f64 + f64::from(d.subsec_nanos()) * 1e-9
}

fn delta_s(s: f64) -> TimeDelta {
    let whole = s.floor();
    let nanos = ((s - whole) * 1e9).round() as i64;
    TimeDelta::seconds(whole as i64) + TimeDelta::nanoseconds(nanos)
}

/// A parsed time stamp: local clock and, when given, the offset.
enum Stamp {
    Naive(NaiveDateTime),
    Offset(DateTime<FixedOffset>),
}

fn parse_time(text: &str) -> Option<Stamp> {
    const NAIVE: [&str; 4] = [
        "%Y-%m-%dT%H:%M:%S%.f",
        "%Y-%m-%d %H:%M:%S%.f",
        "%Y-%m-%dT%H:%M",
        "%Y-%m-%d %H:%M",
    ];
    for f in NAIVE {
        if let Ok(t) = NaiveDateTime::parse_from_str(text, f) {
            return Some(Stamp::Naive(t));
        }
    }
    if let Ok(t) = DateTime::parse_from_rfc3339(text) {
        return Some(Stamp::Offset(t));
    }
    const OFFSET: [&str; 4] = [
        "%Y-%m-%dT%H:%M:%S%.f%z",
        "%Y-%m-%d %H:%M:%S%.f%z",
        "%Y-%m-%dT%H:%M%z",
        "%Y-%m-%dT%H:%M%:z",
    ];
    for f in OFFSET {
        if let Ok(t) = DateTime::parse_from_str(text, f) {
            return Some(Stamp::Offset(t));
        }
    }
    None
}

/// Read and validate the profile in `path`.
pub fn read_profile(path: &Path, kind: ProfileKind) -> Result<Profile, ProfileError> {
    let text = std::fs::read_to_string(path).map_err(|source| ProfileError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    parse_profile(&text, path, kind)
}

/// Check the header against the kind; returns the value column names.
fn check_columns(file: &Path, kind: ProfileKind, columns: &[String]) -> Result<(), ProfileError> {
    let missing = |column: &str| ProfileError::MissingColumn {
        file: file.to_path_buf(),
        column: column.to_string(),
        kind,
    };
    let unexpected = |column: &str| ProfileError::UnexpectedColumn {
        file: file.to_path_buf(),
        column: column.to_string(),
        kind,
    };
    match kind {
        ProfileKind::LoadPerUnit | ProfileKind::PvPerUnit | ProfileKind::PvKw => {
            match columns.len() {
                0 => return Err(missing("one value column")),
                1 => {}
                _ => return Err(unexpected(&columns[1])),
            }
        }
        ProfileKind::PhaseKw => {
            for c in ["p_a_kw", "p_b_kw", "p_c_kw"] {
                if !columns.iter().any(|x| x == c) {
                    return Err(missing(c));
                }
            }
            let q = ["q_a_kvar", "q_b_kvar", "q_c_kvar"];
            let n_q = q.iter().filter(|c| columns.iter().any(|x| x == *c)).count();
            if n_q > 0 && n_q < 3 {
                let absent = q.iter().find(|c| !columns.iter().any(|x| x == *c)).unwrap();
                return Err(missing(absent));
            }
            for c in columns {
                if !["p_a_kw", "p_b_kw", "p_c_kw"].contains(&c.as_str()) && !q.contains(&c.as_str())
                {
                    return Err(unexpected(c));
                }
            }
        }
        ProfileKind::GroupKw => {
            if columns.is_empty() {
                return Err(missing("<group>_kw"));
            }
            for c in columns {
                if let Some(g) = c.strip_suffix("_kvar") {
                    let kw = format!("{g}_kw");
                    if g.is_empty() {
                        return Err(unexpected(c));
                    }
                    if !columns.contains(&kw) {
                        return Err(missing(&kw));
                    }
                } else {
                    match c.strip_suffix("_kw") {
                        Some(g) if !g.is_empty() => {}
                        _ => return Err(unexpected(c)),
                    }
                }
            }
        }
    }
    Ok(())
}

/// Parse and validate profile text; `origin` names the file in errors.
pub fn parse_profile(
    text: &str,
    origin: &Path,
    kind: ProfileKind,
) -> Result<Profile, ProfileError> {
    let file = origin.to_path_buf();
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(false)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let csv_err = |e: csv::Error, fallback_line: usize| {
        let line = e
            .position()
            .map_or(fallback_line, |p| p.line() as usize)
            .max(1);
        let message = match e.kind() {
            csv::ErrorKind::UnequalLengths {
                expected_len, len, ..
            } => format!("{len} fields where the header has {expected_len}"),
            _ => e.to_string(),
        };
        ProfileError::Csv {
            file: origin.to_path_buf(),
            line,
            message,
        }
    };
    let header = rdr.headers().map_err(|e| csv_err(e, 1))?.clone();
    if header.iter().all(|h| h.trim().is_empty()) {
        return Err(ProfileError::Empty { file, kind });
    }
    let names: Vec<String> = header
        .iter()
        .map(|h| h.trim_start_matches('\u{feff}').to_ascii_lowercase())
        .collect();
    for (i, n) in names.iter().enumerate() {
        if names[..i].contains(n) {
            return Err(ProfileError::DuplicateColumn {
                file,
                column: n.clone(),
            });
        }
    }
    let time_col =
        names
            .iter()
            .position(|n| n == "time")
            .ok_or_else(|| ProfileError::NoTimeColumn {
                file: file.clone(),
                header: header.iter().collect::<Vec<_>>().join(","),
            })?;
    let value_cols: Vec<usize> = (0..names.len()).filter(|&i| i != time_col).collect();
    let columns: Vec<String> = value_cols.iter().map(|&i| names[i].clone()).collect();
    check_columns(&file, kind, &columns)?;

    let mut times = Vec::new();
    let mut instants: Vec<f64> = Vec::new();
    let mut raw_times: Vec<String> = Vec::new();
    let mut lines = Vec::new();
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); columns.len()];
    let mut offset: Option<FixedOffset> = None;
    let mut with_offset: Option<bool> = None;
    let mut origin_naive: Option<NaiveDateTime> = None;
    let mut origin_abs: Option<DateTime<FixedOffset>> = None;
    let mut first_line = 0;

    let mut record = csv::StringRecord::new();
    let mut last_line = 1;
    loop {
        match rdr.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_err(e, last_line + 1)),
        }
        let line = record
            .position()
            .map_or(last_line + 1, |p| p.line() as usize);
        last_line = line;
        let ttext = record.get(time_col).unwrap_or("");
        let stamp = parse_time(ttext).ok_or_else(|| ProfileError::BadTime {
            file: file.clone(),
            line,
            column: "time".into(),
            value: ttext.to_string(),
        })?;
        let is_offset = matches!(stamp, Stamp::Offset(_));
        match with_offset {
            None => {
                with_offset = Some(is_offset);
                first_line = line;
            }
            Some(w) if w != is_offset => {
                return Err(ProfileError::MixedOffsets {
                    file,
                    line,
                    column: "time".into(),
                    value: ttext.to_string(),
                    first_line,
                })
            }
            Some(_) => {}
        }
        let (local, t) = match stamp {
            Stamp::Naive(n) => {
                let o = *origin_naive.get_or_insert(n);
                (n, seconds(n - o))
            }
            Stamp::Offset(d) => {
                let o = *origin_abs.get_or_insert(d);
                let off = *offset.get_or_insert(*d.offset());
                (d.with_timezone(&off).naive_local(), seconds(d - o))
            }
        };
        if let Some(&prev) = instants.last() {
            let prev_line = *lines.last().unwrap();
            if t == prev {
                return Err(ProfileError::DuplicateTime {
                    file,
                    line,
                    column: "time".into(),
                    time: ttext.to_string(),
                    previous_line: prev_line,
                });
            }
            if t < prev {
                return Err(ProfileError::NotIncreasing {
                    file,
                    line,
                    column: "time".into(),
                    time: ttext.to_string(),
                    previous: raw_times.last().unwrap().clone(),
                    previous_line: prev_line,
                });
            }
        }
        for (j, &c) in value_cols.iter().enumerate() {
            let column = &columns[j];
            let s = record.get(c).unwrap_or("");
            if s.is_empty() {
                return Err(ProfileError::EmptyValue {
                    file,
                    line,
                    column: column.clone(),
                });
            }
            let v: f64 = s.parse().map_err(|_| ProfileError::NotANumber {
                file: file.clone(),
                line,
                column: column.clone(),
                value: s.to_string(),
            })?;
            if !v.is_finite() {
                return Err(ProfileError::NonFinite {
                    file,
                    line,
                    column: column.clone(),
                    value: s.to_string(),
                });
            }
            if v < 0.0 && kind.rejects_negative() {
                return Err(ProfileError::Negative {
                    file,
                    line,
                    column: column.clone(),
                    value: v,
                    kind,
                });
            }
            if let Some((max, hint)) = kind.plausible_max() {
                if v > max {
                    return Err(ProfileError::Implausible {
                        file,
                        line,
                        column: column.clone(),
                        value: v,
                        max,
                        hint,
                        kind,
                    });
                }
            }
            values[j].push(v);
        }
        times.push(local);
        instants.push(t);
        raw_times.push(ttext.to_string());
        lines.push(line);
    }
    if times.len() < 2 {
        return Err(ProfileError::TooFewRows {
            file,
            rows: times.len(),
        });
    }

    // Gaps: steps longer than 1.5 x the median step.
    let mut steps: Vec<f64> = instants.windows(2).map(|w| w[1] - w[0]).collect();
    let raw_steps = steps.clone();
    steps.sort_by(f64::total_cmp);
    let n = steps.len();
    let median = if n % 2 == 1 {
        steps[n / 2]
    } else {
        0.5 * (steps[n / 2 - 1] + steps[n / 2])
    };
    let mut warnings = Vec::new();
    for (i, &s) in raw_steps.iter().enumerate() {
        if s > 1.5 * median {
            warnings.push(ProfileWarning::Gap {
                file: file.clone(),
                line: lines[i + 1],
                after: raw_times[i].clone(),
                before: raw_times[i + 1].clone(),
                step_s: s,
                median_step_s: median,
            });
        }
    }

    Ok(Profile {
        file,
        kind,
        columns,
        times,
        offset,
        t_s: instants,
        values,
        lines,
        warnings,
    })
}

/// Integral of the piecewise-linear signal through `(t[i], v[i])` from `t[0]` to `x`,
/// given its cumulative trapezoidal integral `cum` at the samples. `x` must lie in
/// `[t[0], t[n-1]]`.
fn pl_integral(t: &[f64], v: &[f64], cum: &[f64], x: f64) -> f64 {
    // Segment i with t[i] <= x <= t[i+1].
    let i = match t.partition_point(|&ti| ti <= x) {
        0 => 0,
        p => (p - 1).min(t.len() - 2),
    };
    let h = t[i + 1] - t[i];
    let a = x - t[i];
    let vx = v[i] + (v[i + 1] - v[i]) * a / h;
    cum[i] + 0.5 * a * (v[i] + vx)
}

/// Mean of the piecewise-linear signal through `(t_s[i], v[i])` over `[a_s, b_s]`
/// (`b_s > a_s`, both within the samples' span).
pub fn piecewise_linear_mean(t_s: &[f64], v: &[f64], a_s: f64, b_s: f64) -> f64 {
    let cum = cumulative_trapezoid(t_s, v);
    (pl_integral(t_s, v, &cum, b_s) - pl_integral(t_s, v, &cum, a_s)) / (b_s - a_s)
}

/// Cumulative trapezoidal integral of the samples, `cum[0] = 0`.
pub fn cumulative_trapezoid(t_s: &[f64], v: &[f64]) -> Vec<f64> {
    let mut cum = Vec::with_capacity(t_s.len());
    let mut acc = 0.0;
    cum.push(0.0);
    for i in 1..t_s.len() {
        acc += 0.5 * (t_s[i] - t_s[i - 1]) * (v[i] + v[i - 1]);
        cum.push(acc);
    }
    cum
}

impl Profile {
    /// 07:00-19:00 of the first sample's date (local clock).
    pub fn default_window(&self) -> Window {
        Window::daytime(self.times[0].date())
    }

    /// The window's start and end as seconds on this profile's time axis (`t_s`).
    fn window_axis(&self, w: &Window) -> (f64, f64) {
        let origin = self.times[0];
        (seconds(w.start - origin), seconds(w.end - origin))
    }

    /// Trapezoidal integral of column `c` over the window, value-hours (the exact
    /// integral of the piecewise-linear signal).
    pub fn energy_h(&self, c: usize, window: &Window) -> Result<f64, ProfileError> {
        self.covers(window)?;
        let (a, b) = self.window_axis(window);
        let cum = cumulative_trapezoid(&self.t_s, &self.values[c]);
        Ok((pl_integral(&self.t_s, &self.values[c], &cum, b)
            - pl_integral(&self.t_s, &self.values[c], &cum, a))
            / 3600.0)
    }

    fn covers(&self, w: &Window) -> Result<(), ProfileError> {
        if w.end <= w.start {
            return Err(ProfileError::EmptyWindow {
                file: self.file.clone(),
                start: w.start,
                end: w.end,
            });
        }
        let (a, b) = self.window_axis(w);
        let eps = 1e-9;
        if a < self.t_s[0] - eps || b > self.t_s[self.t_s.len() - 1] + eps {
            return Err(ProfileError::WindowNotCovered {
                file: self.file.clone(),
                start: w.start,
                end: w.end,
                first: self.times[0],
                last: self.times[self.times.len() - 1],
            });
        }
        Ok(())
    }

    /// Resample every value column to `dt_s` over `window` (exact piecewise-linear
    /// means, see the module doc).
    pub fn resample(&self, window: &Window, dt_s: f64) -> Result<Resampled, ProfileError> {
        self.covers(window)?;
        let window_s = window.duration_s();
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= window_s + 1e-9) {
            return Err(ProfileError::BadInterval {
                file: self.file.clone(),
                dt_s,
                window_s,
            });
        }
        let n = ((window_s / dt_s) + 1e-9).floor() as usize;
        let dropped_tail_s = (window_s - n as f64 * dt_s).max(0.0);
        let dropped_tail_s = if dropped_tail_s < 1e-6 {
            0.0
        } else {
            dropped_tail_s
        };
        let (a0, _) = self.window_axis(window);
        let last = self.t_s[self.t_s.len() - 1];
        let first = self.t_s[0];
        let values = self
            .values
            .iter()
            .map(|v| {
                let cum = cumulative_trapezoid(&self.t_s, v);
                let mut out = Vec::with_capacity(n);
                let mut left = pl_integral(&self.t_s, v, &cum, a0.clamp(first, last));
                for k in 0..n {
                    let b = (a0 + (k + 1) as f64 * dt_s).clamp(first, last);
                    let right = pl_integral(&self.t_s, v, &cum, b);
                    out.push((right - left) / dt_s);
                    left = right;
                }
                out
            })
            .collect();
        Ok(Resampled {
            file: self.file.clone(),
            kind: self.kind,
            columns: self.columns.clone(),
            start: window.start,
            offset: self.offset,
            dt_s,
            values,
            dropped_tail_s,
        })
    }
}

impl Resampled {
    /// PV available per interval, kW (total of the three phases), for a PV profile:
    /// per unit times `rating_kw`, or the kW column as is. `None` for load profiles.
    pub fn pv_available_kw(&self, rating_kw: f64) -> Option<Vec<f64>> {
        match self.kind {
            ProfileKind::PvPerUnit => Some(self.single().iter().map(|v| v * rating_kw).collect()),
            ProfileKind::PvKw => Some(self.single().to_vec()),
            _ => None,
        }
    }
}
