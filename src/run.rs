//! `gfems run`: the day-ahead plan, the closed-loop day with the real-time scheduler and
//! the plant ([`ems::verify`]), and the report ([`ems::run_report`]).
//!
//! Every finished interval is appended to `journal.jsonl` in the output directory and
//! flushed to disk (`fsync`) before the next starts, so Ctrl-C or a kill loses at most the
//! interval in progress; `--resume` reads the journal (its first line fingerprints the
//! scenario, the profiles' contents and the settings, and must match), restores the
//! scheduler's state after the last finished interval and continues. Because every
//! interval's results depend only on that state and the inputs, the resumed day ends with
//! the same results as an uninterrupted run. The final files are written atomically.

use crate::outln;
use crate::output::{display_path, OutDir};
use anyhow::{bail, Context, Result};
use clap::Args;
use ems::real_time::RealTimeState;
use ems::run_report::{self, JournalHeader, SummaryInputs, Timing};
use ems::scenario::{LimitModel, Scenario};
use ems::verify::{ClosedLoop, EmtWindow, IntervalRecord, PhasorOnly};
use std::collections::BTreeMap;
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The default scenario (IEEE 123, Y-Yg with grounding transformer, shipped profiles):
/// `scenarios/default.toml` under the working directory, else in the source tree this
/// binary was built from.
fn default_scenario() -> PathBuf {
    let local = PathBuf::from("scenarios/default.toml");
    if local.is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/default.toml")
}

/// The day's inputs, shared by `gfems run`, `serve` and `replay`.
#[derive(Debug, Args)]
pub struct DayArgs {
    /// Scenario file (TOML); default: scenarios/default.toml.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Forecast load profile (per unit) for the day-ahead plan and the later intervals
    /// of each horizon; default: the scenario's `ems.load_profile`.
    #[arg(long)]
    forecast_load: Option<PathBuf>,
    /// Actual load profile (per unit) the plant runs on (its within-interval variation
    /// is what the real-time plans cover); default: the scenario's
    /// `ems.actual_load_profile`, else the forecast.
    #[arg(long)]
    actual_load: Option<PathBuf>,
    /// Forecast PV profile (per unit); default: the scenario's `ems.pv_profile`.
    #[arg(long)]
    forecast_pv: Option<PathBuf>,
    /// Actual PV profile (per unit); default: the scenario's `ems.actual_pv_profile`,
    /// else the forecast.
    #[arg(long)]
    actual_pv: Option<PathBuf>,
    /// Unbalance limit model (default: the scenario's).
    #[arg(long, value_parser = ["puf", "sequence"])]
    limit: Option<String>,
    /// Plant step, s (overrides `ems.plant_step_s`; must divide the dispatch interval).
    #[arg(long)]
    plant_step_s: Option<f64>,
    /// EMT window at each dispatch step, s (overrides `ems.emt_window_s`; 0 = none).
    #[arg(long)]
    emt_window_s: Option<f64>,
    /// Dispatch window `HH:MM-HH:MM` (overrides `ems.window_start`/`window_end`).
    #[arg(long)]
    window: Option<String>,
}

/// The checked inputs of a day: the scenario with the command line's overrides, the four
/// profiles (read and checked), the limit model.
#[derive(Debug, Clone)]
pub struct Day {
    /// The scenario.
    pub scenario: Scenario,
    /// Forecast load, actual load, forecast PV, actual PV.
    pub profiles: [PathBuf; 4],
    /// The unbalance limit model.
    pub limit: LimitModel,
}

impl DayArgs {
    /// Reads the scenario, applies the overrides and checks every profile before work.
    pub fn check(self) -> Result<Day> {
        let path = self.scenario.unwrap_or_else(default_scenario);
        if !path.is_file() {
            bail!("scenario file {} does not exist", display_path(&path));
        }
        let mut s = Scenario::from_file(&path)?;
        if let Some(v) = self.plant_step_s {
            let n = s.ems.interval_s / v;
            if !(v >= 1.0 && (n - n.round()).abs() < 1e-9 && n >= 1.0) {
                bail!(
                    "--plant-step-s must be at least 1 s and divide the dispatch interval ({} s), got {v}",
                    s.ems.interval_s
                );
            }
            s.ems.plant_step_s = v;
        }
        if let Some(v) = self.emt_window_s {
            if !(0.0..=10.0).contains(&v) {
                bail!("--emt-window-s must be within 0..10 s, got {v}");
            }
            s.ems.emt_window_s = v;
        }
        if let Some(w) = &self.window {
            let (a, b) = w
                .split_once('-')
                .with_context(|| format!("--window {w}: expected HH:MM-HH:MM"))?;
            let t = |x: &str| {
                chrono_free_time(x).with_context(|| format!("--window {w}: `{x}` is not HH:MM"))
            };
            if t(a)? >= t(b)? {
                bail!("--window {w}: the end must be after the start");
            }
            s.ems.window_start = a.to_string();
            s.ems.window_end = b.to_string();
        }
        s.check()
            .context("the scenario with the command line's overrides")?;
        let (fl, fp) = ems::day_ahead::default_profiles(&s);
        let fl = self.forecast_load.unwrap_or(fl);
        let fp = self.forecast_pv.unwrap_or(fp);
        let al = self
            .actual_load
            .or_else(|| s.ems.actual_load_profile.as_ref().map(|p| s.resolve(p)))
            .unwrap_or_else(|| fl.clone());
        let ap = self
            .actual_pv
            .or_else(|| s.ems.actual_pv_profile.as_ref().map(|p| s.resolve(p)))
            .unwrap_or_else(|| fp.clone());
        let profiles = [fl, al, fp, ap];
        for (p, role) in profiles.iter().zip(ROLES) {
            if !p.is_file() {
                bail!("{role} profile {} does not exist", display_path(p));
            }
        }
        // Every profile is read and checked (units, window) before any work.
        for (p, role) in profiles.iter().zip(ROLES) {
            let kind = if role.ends_with("pv") {
                ems::profile::ProfileKind::PvPerUnit
            } else {
                ems::profile::ProfileKind::LoadPerUnit
            };
            let prof =
                ems::profile::read_profile(p, kind).with_context(|| format!("{role} profile"))?;
            ems::day_ahead::window_for(&s, &prof)
                .and_then(|w| {
                    prof.resample(&w, s.ems.plant_step_s)
                        .map_err(|e| Box::new(e).into())
                })
                .with_context(|| format!("{role} profile {}", display_path(p)))?;
        }
        let limit = match self.limit.as_deref() {
            Some("sequence") => LimitModel::Sequence,
            Some(_) => LimitModel::Puf,
            None => s.ems.limit,
        };
        Ok(Day {
            scenario: s,
            profiles,
            limit,
        })
    }
}

/// `gfems run` arguments.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Output folder (created if missing).
    #[arg(long, default_value = "out/run")]
    out: PathBuf,
    /// Write into an output folder that holds another command's outputs.
    #[arg(long)]
    force: bool,
    /// Continue the run whose journal is in the output directory.
    #[arg(long)]
    resume: bool,
    /// Stop after this many intervals of the day as if interrupted (the journal is
    /// kept; `--resume` continues).
    #[arg(long, hide = true)]
    stop_after: Option<usize>,
}

/// Checked `run` arguments.
#[derive(Debug)]
pub struct RunConfig {
    day: Day,
    out: OutDir,
    resume: bool,
    stop_after: Option<usize>,
}

const ROLES: [&str; 4] = ["forecast_load", "actual_load", "forecast_pv", "actual_pv"];

impl RunArgs {
    /// Reads the scenario, applies the overrides and checks everything before work.
    pub fn check(self) -> Result<RunConfig> {
        let day = self.day.check()?;
        let out = OutDir::open(&self.out, "run", self.force)?;
        if self.resume && !self.out.join(JOURNAL).is_file() {
            bail!(
                "--resume: no journal {} to continue",
                display_path(&self.out.join(JOURNAL))
            );
        }
        Ok(RunConfig {
            day,
            out,
            resume: self.resume,
            stop_after: self.stop_after,
        })
    }
}

/// Minutes since midnight of `HH:MM`.
fn chrono_free_time(x: &str) -> Option<u32> {
    let (h, m) = x.split_once(':')?;
    let (h, m): (u32, u32) = (h.parse().ok()?, m.parse().ok()?);
    (h < 24 && m < 60 && x.len() == 5).then_some(h * 60 + m)
}

/// The journal's file name in the output directory.
pub const JOURNAL: &str = "journal.jsonl";

/// FNV-1a, 64 bit.
fn fnv(h: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *h ^= u64::from(*b);
        *h = h.wrapping_mul(0x100_0000_01b3);
    }
}

/// What a day's results depend on: the scenario (every value), the limit model and
/// the profiles' contents.
pub fn fingerprint(c: &Day) -> Result<String> {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut s = c.scenario.clone();
    s.origin = PathBuf::new();
    fnv(
        &mut h,
        format!("{s:?}|{:?}|{}", c.limit, env!("CARGO_PKG_VERSION")).as_bytes(),
    );
    for p in &c.profiles {
        let bytes = std::fs::read(p).with_context(|| format!("reading {}", display_path(p)))?;
        fnv(&mut h, &bytes);
        fnv(&mut h, b"|");
    }
    Ok(format!("{h:016x}"))
}

/// Reads the journal: the records of the finished intervals, in order. A last line cut
/// short by a kill is dropped (and cut from the file).
fn read_journal(path: &Path, header: &JournalHeader) -> Result<Vec<IntervalRecord>> {
    let (first, lines) = read_journal_lines(path, |line| {
        IntervalRecord::from_line(line).map_err(|e| e.to_string())
    })?;
    let h = JournalHeader::from_line(&first)
        .with_context(|| format!("{}:1: not a gfems run journal", display_path(path)))?;
    if h != *header {
        bail!(
            "{}:1: the journal is of another run (fingerprint {} over {} intervals; this run: {} over {}): rerun without --resume",
            display_path(path),
            h.fingerprint,
            h.intervals,
            header.fingerprint,
            header.intervals
        );
    }
    let mut records: Vec<IntervalRecord> = Vec::new();
    for (i, r) in lines.into_iter().enumerate() {
        if r.interval != records.len() {
            bail!(
                "{}:{}: interval {} where {} was expected",
                display_path(path),
                i + 2,
                r.interval,
                records.len()
            );
        }
        records.push(r);
    }
    Ok(records)
}

/// Reads a journal of JSON lines: its first line (the header) and the records after it,
/// each decoded by `parse`. A last line cut short by a kill (one `parse` refuses) is
/// dropped and cut from the file; any other line `parse` refuses is an error naming it.
pub(crate) fn read_journal_lines<T>(
    path: &Path,
    mut parse: impl FnMut(&str) -> std::result::Result<T, String>,
) -> Result<(String, Vec<T>)> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", display_path(path)))?;
    let mut lines = std::io::BufReader::new(f).lines();
    let first = lines
        .next()
        .transpose()
        .with_context(|| format!("reading {}", display_path(path)))?
        .with_context(|| format!("{}: empty journal", display_path(path)))?;
    let mut good_bytes = first.len() + 1;
    let all: Vec<String> = lines
        .collect::<std::io::Result<_>>()
        .with_context(|| format!("reading {}", display_path(path)))?;
    let n = all.len();
    let mut records = Vec::with_capacity(n);
    for (i, line) in all.into_iter().enumerate() {
        match parse(&line) {
            Ok(r) => {
                good_bytes += line.len() + 1;
                records.push(r);
            }
            Err(e) if i + 1 == n => {
                eprintln!(
                    "gfems: {}:{}: dropping a record cut short ({e})",
                    display_path(path),
                    i + 2
                );
            }
            Err(e) => bail!("{}:{}: {e}", display_path(path), i + 2),
        }
    }
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .with_context(|| format!("opening {}", display_path(path)))?;
    f.set_len(good_bytes as u64)
        .with_context(|| format!("truncating {}", display_path(path)))?;
    Ok((first, records))
}

/// Appends lines to the journal, each flushed and synced.
pub(crate) struct Journal {
    file: std::fs::File,
    path: PathBuf,
}

impl Journal {
    pub(crate) fn create(path: &Path, header: &str) -> Result<Self> {
        let mut j = Self {
            file: std::fs::File::create(path)
                .with_context(|| format!("creating {}", display_path(path)))?,
            path: path.to_path_buf(),
        };
        j.append_line(header)?;
        Ok(j)
    }

    pub(crate) fn open(path: &Path) -> Result<Self> {
        Ok(Self {
            file: std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .with_context(|| format!("opening {}", display_path(path)))?,
            path: path.to_path_buf(),
        })
    }

    /// Appends one line; a line that could not be written whole (a full disk) is cut
    /// off again, so the journal stays a sequence of whole lines.
    pub(crate) fn append_line(&mut self, line: &str) -> Result<()> {
        let mut text = String::with_capacity(line.len() + 1);
        text.push_str(line);
        text.push('\n');
        let before = self.file.metadata().map(|m| m.len());
        let r = self
            .file
            .write_all(text.as_bytes())
            .and_then(|_| self.file.flush())
            .and_then(|_| self.file.sync_data());
        if r.is_err() {
            if let Ok(len) = before {
                let _ = self.file.set_len(len);
            }
        }
        r.with_context(|| format!("appending to {}", display_path(&self.path)))
    }
}

/// A progress bar on stderr: redrawn in place on a terminal, a line per tenth otherwise.
struct Progress {
    total: usize,
    tty: bool,
    last_tenth: usize,
    t0: Instant,
}

impl Progress {
    fn new(total: usize) -> Self {
        Self {
            total,
            tty: std::io::stderr().is_terminal(),
            last_tenth: usize::MAX,
            t0: Instant::now(),
        }
    }

    fn update(&mut self, done: usize, r: &IntervalRecord, shed_kwh: f64, violations: usize) {
        let frac = done as f64 / self.total.max(1) as f64;
        let width = 30;
        let filled = (frac * width as f64).round() as usize;
        let text = format!(
            "[{}{}] {done}/{} {} SOC {:.1} % shed {:.0} kWh violations {violations} ({:.1} s)",
            "#".repeat(filled),
            "-".repeat(width - filled),
            self.total,
            &r.time[11..16],
            r.steps.last().map_or(f64::NAN, |s| s.soc_pct),
            shed_kwh,
            self.t0.elapsed().as_secs_f64()
        );
        if self.tty {
            eprint!("\r{text}");
            if done == self.total {
                eprintln!();
            }
        } else {
            let tenth = (frac * 10.0).floor() as usize;
            if tenth != self.last_tenth {
                self.last_tenth = tenth;
                eprintln!("{text}");
            }
        }
    }
}

/// The EMT window model for `gfems run`: the plant crate's grid-forming BESS EMT model
/// when `ems.emt_window_s` > 0, else none (phasor only).
pub(crate) fn emt_window(s: &Scenario) -> Box<dyn EmtWindow> {
    if s.ems.emt_window_s > 0.0 {
        Box::new(ems::emt_window::BessEmtWindow::new(s))
    } else {
        Box::new(PhasorOnly)
    }
}

/// Runs `gfems run`.
pub fn run(c: RunConfig) -> Result<()> {
    let t0 = Instant::now();
    let s = &c.day.scenario;
    let [fl, al, fp, ap] = &c.day.profiles;
    eprintln!(
        "gfems: {} ({}), limit {}: forecast {} + {}, actual {} + {}",
        s.name,
        s.config_label(),
        crate::cli::limit_name(c.day.limit),
        display_path(fl),
        display_path(fp),
        display_path(al),
        display_path(ap)
    );
    let da = ems::day_ahead::plan(s, fl, fp, Some(c.day.limit)).context("day-ahead planning")?;
    let da_s = t0.elapsed().as_secs_f64();
    let mut cl = ClosedLoop::new(s, da.clone(), al, ap, emt_window(s))
        .context("setting up the closed loop")?;
    let n = cl.intervals();
    let header = JournalHeader {
        journal: "gfems run".into(),
        schema_version: 1,
        fingerprint: fingerprint(&c.day)?,
        intervals: n,
    };
    let jpath = c.out.join(JOURNAL);
    let (mut records, mut journal) = if c.resume {
        let r = read_journal(&jpath, &header)?;
        eprintln!(
            "gfems: resuming after {} of {n} intervals from {}",
            r.len(),
            display_path(&jpath)
        );
        (r, Journal::open(&jpath)?)
    } else {
        c.out.claim()?;
        (Vec::new(), Journal::create(&jpath, &header.to_line())?)
    };
    if let Some(last) = records.last() {
        let st: RealTimeState = last.state.clone().with_context(|| {
            format!(
                "{}: a record without the scheduler's state",
                display_path(&jpath)
            )
        })?;
        cl.restore(st, last.hardware.clone())?;
    }
    let from_journal = records.len();
    let mut progress = Progress::new(n);
    let step_h = s.ems.plant_step_s / 3600.0;
    let mut shed_kwh: f64 = run_report::energy(&records, s.ems.plant_step_s).shed_kwh;
    let mut violations: usize = records.iter().map(|r| r.violations.len()).sum();
    while cl.next_interval() < n {
        if c.stop_after.is_some_and(|k| cl.next_interval() >= k) {
            eprintln!(
                "gfems: stopped after {} of {n} intervals as asked; the journal {} is kept, continue with --resume",
                cl.next_interval(),
                display_path(&jpath)
            );
            return Ok(());
        }
        let r = cl
            .run_interval()
            .with_context(|| format!("closed loop, interval {}", cl.next_interval()))?;
        journal.append_line(&r.to_line())?;
        shed_kwh += r
            .steps
            .iter()
            .map(|x| (x.demand_kw - x.served_kw) * step_h)
            .sum::<f64>();
        violations += r.violations.len();
        progress.update(r.interval + 1, &r, shed_kwh, violations);
        records.push(r);
    }
    let (updated, rebuilt, full) = cl.operator().real_time().solver_counts();
    let mut profiles = BTreeMap::new();
    for (p, role) in c.day.profiles.iter().zip(ROLES) {
        profiles.insert(role.to_string(), display_path(p));
    }
    let group_names = da.group_names.clone();
    let timing = Timing {
        day_ahead_s: da_s,
        closed_loop_s: records.iter().map(|r| r.wall_s).sum(),
        dispatch_s: records.iter().map(|r| r.dispatch.wall_s).sum(),
        intervals_this_run: records.len() - from_journal,
        solver_updated: updated,
        solver_rebuilt: rebuilt,
        solver_full: full,
    };
    let out = &c.out;
    let e_kwh = s.bess.energy_kwh;
    out.write("plan.csv", &ems::report::plan_csv(&da))?;
    out.write(
        "intervals.csv",
        &run_report::intervals_csv(&records, &group_names, e_kwh),
    )?;
    out.write("steps.csv", &run_report::steps_csv(&records))?;
    out.write("violations.csv", &run_report::violations_csv(&records))?;
    out.write("events.csv", &run_report::events_csv(&records))?;
    out.write("fig6.svg", &run_report::fig6_svg(&records, &da, s))?;
    let inputs = SummaryInputs {
        scenario: &s.name,
        da: &da,
        interval_s: s.ems.interval_s,
        plant_step_s: s.ems.plant_step_s,
        emt_window_s: s.ems.emt_window_s,
        s_phase_kva: s.bess.rating_kva / 3.0,
        i_continuous_pu: s.bess.current_limit_pu,
        profiles,
        wall_s: t0.elapsed().as_secs_f64(),
        timing,
    };
    let summary = run_report::summarize(&records, &inputs);
    out.write(
        "report.html",
        &run_report::report_html(&summary, &records, &da, s),
    )?;
    out.write("summary.json", &run_report::summary_json(&summary))?;
    let by_kind: Vec<String> = summary
        .violations_by_kind
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    outln!(
        "{} intervals ({} from the journal), limit {}{}: served {:.0} kWh, shed {:.0} kWh, curtailed {:.0} kWh (day-ahead plan: shed {:.0}, curtailed {:.0}); max VUF {:.2} %, max PUF {:.3}, V {:.4}..{:.4} pu, SOC {:.1} -> {:.1} %",
        summary.intervals,
        from_journal,
        summary.limit,
        summary
            .puf_limit
            .map(|p| format!(" (PUF <= {p:.3})"))
            .unwrap_or_default(),
        summary.served_kwh,
        summary.shed_kwh,
        summary.curtailed_kwh,
        summary.day_ahead.shed_kwh,
        summary.day_ahead.curtailed_kwh,
        summary.max_vuf_pct,
        summary.max_puf,
        summary.v_min_pu,
        summary.v_max_pu,
        summary.soc_start_pct,
        summary.soc_end_pct
    );
    outln!(
        "violations: {} ({}) in {} interval(s); see {}",
        summary.violations,
        by_kind.join(", "),
        summary.violation_intervals,
        display_path(&out.join("violations.csv"))
    );
    let ev: Vec<String> = summary
        .events_by_kind
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    outln!(
        "protection: {} UFLS trips, {} blackouts; unplanned shed {:.0} kWh, unplanned curtailment {:.0} kWh, blackout {:.0} kWh; f {:.3}..{:.3} Hz, inverter current up to {:.3} pu; events: {}; see {}",
        summary.ufls_trips,
        summary.blackouts,
        summary.unplanned_shed_kwh,
        summary.unplanned_curtail_kwh,
        summary.blackout_kwh,
        summary.f_min_hz,
        summary.f_max_hz,
        summary.i_max_pu,
        if ev.is_empty() { "none".to_string() } else { ev.join(", ") },
        display_path(&out.join("events.csv"))
    );
    outln!(
        "wall {:.2} s (day-ahead {:.2} s, closed loop {:.2} s of which re-planning {:.2} s; solver: {} updated in place, {} rebuilt, {} full)",
        summary.wall_s,
        timing.day_ahead_s,
        timing.closed_loop_s,
        timing.dispatch_s,
        updated,
        rebuilt,
        full
    );
    outln!(
        "{}",
        out.wrote(
            "report.html",
            &[
                "summary.json",
                "intervals.csv",
                "steps.csv",
                "violations.csv",
                "events.csv",
                "fig6.svg",
                "plan.csv",
                "journal.jsonl"
            ]
        )
    );
    Ok(())
}
