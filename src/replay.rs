//! `gfems replay` and `gfems bench serve`: a day's closed loop driven over HTTP against a
//! running `gfems serve`.
//!
//! - `replay` runs the closed loop (the plant of `gfems run`, its measurements) with the
//!   service as its scheduler ([`Http`] behind [`Deferred`]: each interval's measurement
//!   goes with the next request), and compares every dispatch with the in-process
//!   scheduler's (`gfems run`'s engine), or with a `gfems run` journal (`--compare`).
//! - `bench serve` records the day's request stream in process, then for each rate
//!   re-plans the service's day (`POST /v1/day-ahead` with the forecasts) and sends the
//!   stream open loop at that rate (one thread per request, so a slow answer does not
//!   slow the sender), a bounded count that stops by itself; it reports p50/p99 latency,
//!   errors, lost requests and the answers' largest difference from the recorded ones.

use crate::output::display_path;
use crate::run::{emt_window, Day, DayArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use ems::real_time::Dispatch;
use ems::scheduler::{Deferred, DispatchRequest, Operator, Scheduler, SchedulerError};
use ems::verify::{ActualDay, ClosedLoop, IntervalRecord};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// POSTs `body` (JSON) to `url`; the status and the body of the answer. A transport
/// error is retried twice (the request is idempotent with its key).
pub fn post(
    agent: &ureq::Agent,
    url: &str,
    token: Option<&str>,
    key: Option<&str>,
    body: &str,
) -> Result<(u16, String), String> {
    let mut last = String::new();
    for attempt in 0..3 {
        if attempt > 0 {
            std::thread::sleep(Duration::from_millis(100 * attempt));
        }
        let mut r = agent.post(url).set("Content-Type", "application/json");
        if let Some(t) = token {
            r = r.set("Authorization", &format!("Bearer {t}"));
        }
        if let Some(k) = key {
            r = r.set("Idempotency-Key", k);
        }
        match r.send_string(body) {
            Ok(resp) => {
                let code = resp.status();
                return resp
                    .into_string()
                    .map(|t| (code, t))
                    .map_err(|e| e.to_string());
            }
            Err(ureq::Error::Status(code, resp)) => {
                return Ok((code, resp.into_string().unwrap_or_default()));
            }
            Err(ureq::Error::Transport(t)) => last = t.to_string(),
        }
    }
    Err(last)
}

/// The HTTP client of a `gfems serve`'s `/v1/dispatch` (wrap it in [`Deferred`]: it
/// sends each measurement with the next request).
pub struct Http {
    agent: ureq::Agent,
    url: String,
    token: Option<String>,
    key_prefix: String,
    /// Latency of every request, s.
    pub latency_s: Vec<f64>,
}

impl Http {
    /// A client of the service at `url` (`http://127.0.0.1:8787`).
    pub fn new(url: &str, token: Option<String>, key_prefix: &str) -> Self {
        Self {
            agent: agent(),
            url: url.trim_end_matches('/').to_string(),
            token,
            key_prefix: key_prefix.to_string(),
            latency_s: Vec::new(),
        }
    }
}

fn agent() -> ureq::Agent {
    ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(120))
        .build()
}

impl Scheduler for Http {
    fn dispatch(&mut self, req: &DispatchRequest) -> Result<Dispatch, SchedulerError> {
        let body = serde_json::to_string(req).map_err(|e| SchedulerError::Remote(e.to_string()))?;
        let key = format!("{}-{}", self.key_prefix, req.time);
        let t0 = Instant::now();
        let (code, text) = post(
            &self.agent,
            &format!("{}/v1/dispatch", self.url),
            self.token.as_deref(),
            Some(&key),
            &body,
        )
        .map_err(SchedulerError::Remote)?;
        self.latency_s.push(t0.elapsed().as_secs_f64());
        if code != 200 {
            return Err(SchedulerError::Remote(format!("HTTP {code}: {text}")));
        }
        serde_json::from_str(&text).map_err(|e| SchedulerError::Remote(format!("{e}: {text}")))
    }

    fn observe(&mut self, _m: &ems::real_time::Measured) -> Result<(), SchedulerError> {
        Err(SchedulerError::Remote(
            "the service takes a measurement with the next request (wrap the client in Deferred)"
                .into(),
        ))
    }

    fn state(&self) -> Option<&ems::real_time::RealTimeState> {
        None
    }

    fn restore(&mut self, _state: ems::real_time::RealTimeState) -> Result<(), SchedulerError> {
        Err(SchedulerError::Remote(
            "a remote scheduler keeps its own state".into(),
        ))
    }
}

/// Every number of a dispatch but its wall time, by JSON path; strings (status,
/// constraint names) as themselves.
fn leaves(v: &serde_json::Value, path: String, out: &mut Vec<(String, serde_json::Value)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                if k != "wall_s" {
                    leaves(x, format!("{path}.{k}"), out);
                }
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                leaves(x, format!("{path}[{i}]"), out);
            }
        }
        x => out.push((path, x.clone())),
    }
}

/// The largest difference between two dispatches (infinite where a string, a count of
/// entries or a null differs) and its field.
pub fn dispatch_difference(a: &Dispatch, b: &Dispatch) -> (f64, String) {
    let (mut la, mut lb) = (Vec::new(), Vec::new());
    leaves(
        &serde_json::to_value(a).unwrap_or_default(),
        String::new(),
        &mut la,
    );
    leaves(
        &serde_json::to_value(b).unwrap_or_default(),
        String::new(),
        &mut lb,
    );
    if la.len() != lb.len() {
        return (f64::INFINITY, "the fields".into());
    }
    let mut worst = (0.0, String::new());
    for ((p, x), (_, y)) in la.iter().zip(&lb) {
        let d = match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => (x - y).abs(),
            _ if x == y => 0.0,
            _ => f64::INFINITY,
        };
        if d > worst.0 || worst.1.is_empty() {
            worst = (d, p.trim_start_matches('.').to_string());
        }
    }
    worst
}

/// p-quantile (nearest rank) of samples.
fn quantile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = ((p * s.len() as f64).ceil() as usize).clamp(1, s.len());
    s[k - 1]
}

/// A client's arguments: the day, the service, its token.
#[derive(Debug, Args)]
pub struct ClientArgs {
    #[command(flatten)]
    day: DayArgs,
    /// The service (`http://127.0.0.1:8787`), started on the same day's arguments.
    #[arg(long)]
    url: String,
    /// File holding the service's bearer token.
    #[arg(long)]
    token_file: Option<PathBuf>,
}

impl ClientArgs {
    /// The day, the URL (without a trailing `/`), the token.
    fn check(self) -> Result<(Day, String, Option<String>)> {
        if !self.url.starts_with("http://") {
            bail!("--url {}: expected http://HOST:PORT", self.url);
        }
        let token = self
            .token_file
            .as_deref()
            .map(crate::serve::read_token)
            .transpose()?
            .map(|b| String::from_utf8_lossy(&b).into_owned());
        Ok((
            self.day.check()?,
            self.url.trim_end_matches('/').to_string(),
            token,
        ))
    }
}

/// `gfems replay` arguments.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// A `gfems run` journal (journal.jsonl) of the same day to compare with; default:
    /// the in-process scheduler, run alongside.
    #[arg(long)]
    compare: Option<PathBuf>,
    /// Largest difference accepted from the reference, in the dispatch's own units.
    #[arg(long, default_value_t = 1e-6)]
    tolerance: f64,
}

/// Checked `replay` arguments.
#[derive(Debug)]
pub struct ReplayConfig {
    day: Day,
    url: String,
    token: Option<String>,
    compare: Option<PathBuf>,
    tolerance: f64,
}

impl ReplayArgs {
    /// Checks everything before work.
    pub fn check(self) -> Result<ReplayConfig> {
        if let Some(c) = &self.compare {
            if !c.is_file() {
                bail!("--compare {}: no such journal", display_path(c));
            }
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            bail!("--tolerance must be a non-negative number");
        }
        let (day, url, token) = self.client.check()?;
        Ok(ReplayConfig {
            token,
            day,
            url,
            compare: self.compare,
            tolerance: self.tolerance,
        })
    }
}

/// The dispatches of a `gfems run` journal.
fn journal_dispatches(path: &std::path::Path) -> Result<Vec<Dispatch>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", display_path(path)))?;
    text.lines()
        .skip(1)
        .enumerate()
        .map(|(i, l)| {
            IntervalRecord::from_line(l)
                .map(|r| r.dispatch)
                .map_err(|e| anyhow::anyhow!("{}:{}: {e}", display_path(path), i + 2))
        })
        .collect()
}

/// The in-process closed loop of the day (`gfems run`'s engine) with its scheduler
/// deferred as a service's is (each measurement with the next request): its records and
/// the requests it sent.
fn local_day(day: &Day) -> Result<(Vec<IntervalRecord>, Vec<DispatchRequest>)> {
    let s = &day.scenario;
    let [fl, al, fp, ap] = &day.profiles;
    let da = ems::day_ahead::plan(s, fl, fp, Some(day.limit)).context("day-ahead planning")?;
    let actual = ActualDay::read(s, al, ap)?;
    let op = Operator::new(s, da, actual.variation(s))?;
    let mut cl = ClosedLoop::with_scheduler(s, actual, Deferred::new(op), emt_window(s))?;
    let mut records = Vec::with_capacity(cl.intervals());
    while cl.next_interval() < cl.intervals() {
        records.push(cl.run_interval()?);
    }
    let sent = cl.scheduler().sent.clone();
    Ok((records, sent))
}

/// Runs `gfems replay`.
pub fn replay(c: ReplayConfig) -> Result<()> {
    let s = &c.day.scenario;
    let [_, al, _, ap] = &c.day.profiles;
    let reference: Vec<Dispatch> = match &c.compare {
        Some(j) => journal_dispatches(j)?,
        None => {
            eprintln!("gfems replay: running the day in process for the reference");
            local_day(&c.day)?
                .0
                .into_iter()
                .map(|r| r.dispatch)
                .collect()
        }
    };
    let actual = ActualDay::read(s, al, ap)?;
    let http = Http::new(&c.url, c.token.clone(), "replay");
    let mut cl = ClosedLoop::with_scheduler(s, actual, Deferred::new(http), emt_window(s))?;
    let n = cl.intervals();
    if reference.len() != n {
        bail!(
            "the reference has {} intervals, the day {n}",
            reference.len()
        );
    }
    eprintln!("gfems replay: {n} intervals against {}", c.url);
    let mut worst = (0.0f64, String::new(), String::new());
    while cl.next_interval() < n {
        let t = cl.next_interval();
        let r = cl
            .run_interval()
            .with_context(|| format!("replay, interval {t}"))?;
        let (d, field) = dispatch_difference(&r.dispatch, &reference[t]);
        if d > worst.0 || worst.2.is_empty() {
            worst = (d, field, r.time.clone());
        }
    }
    let lat = &cl.scheduler().inner.latency_s;
    let at = if worst.0 > 0.0 {
        format!("{} at {}", worst.1, worst.2)
    } else {
        "every field of every dispatch equal but wall_s".to_string()
    };
    crate::outln!(
        "replayed {n} intervals over HTTP: largest difference from {} {:e} ({at}); request latency p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        c.compare
            .as_ref()
            .map_or("the in-process scheduler".to_string(), |p| display_path(p)),
        worst.0,
        1e3 * quantile(lat, 0.5),
        1e3 * quantile(lat, 0.99),
        1e3 * lat.iter().copied().fold(0.0, f64::max)
    );
    if worst.0 > c.tolerance {
        bail!(
            "the service's dispatches differ from the reference by {:e} (> --tolerance {:e}) in {} at {}",
            worst.0,
            c.tolerance,
            worst.1,
            worst.2
        );
    }
    Ok(())
}

/// `gfems bench serve` arguments.
#[derive(Debug, Args)]
pub struct BenchServeArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// Request rates, per second.
    #[arg(long, default_value = "1,10,100")]
    rates: String,
    /// Longest send time per rate, s (requests: rate x this, at most the day's).
    #[arg(long, default_value_t = 30.0)]
    max_seconds: f64,
    /// Print the result as one JSON object.
    #[arg(long)]
    json: bool,
}

/// Checked `bench serve` arguments.
#[derive(Debug)]
pub struct BenchServeConfig {
    day: Day,
    url: String,
    token: Option<String>,
    rates: Vec<f64>,
    max_seconds: f64,
    json: bool,
}

impl BenchServeArgs {
    /// Checks everything before work.
    pub fn check(self) -> Result<BenchServeConfig> {
        let rates = self
            .rates
            .split(',')
            .map(|r| {
                r.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite() && *x > 0.0 && *x <= 1000.0)
                    .with_context(|| {
                        format!("--rates: `{r}` is not a rate in (0, 1000] per second")
                    })
            })
            .collect::<Result<Vec<f64>>>()?;
        if !(self.max_seconds > 0.0 && self.max_seconds <= 600.0) {
            bail!("--max-seconds must be in (0, 600]");
        }
        let (day, url, token) = self.client.check()?;
        Ok(BenchServeConfig {
            token,
            day,
            url,
            rates,
            max_seconds: self.max_seconds,
            json: self.json,
        })
    }
}

/// One rate's results.
#[derive(Debug, serde::Serialize)]
struct RateResult {
    rate_per_s: f64,
    requests: usize,
    answered: usize,
    errors: usize,
    lost: usize,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    solve_p50_ms: f64,
    solve_p99_ms: f64,
    solves_mean: f64,
    journal_mean_ms: f64,
    journal_over_100ms: f64,
    send_s: f64,
    largest_difference: f64,
    first_error: Option<String>,
}

/// The service's journal appends from `/metrics`: seconds in all, count, count within
/// 0.1 s.
fn journal_metrics(agent: &ureq::Agent, url: &str) -> [f64; 3] {
    let text = agent
        .get(&format!("{url}/metrics"))
        .call()
        .ok()
        .and_then(|r| r.into_string().ok())
        .unwrap_or_default();
    let get = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name)?.trim().parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    [
        get("gfems_journal_append_seconds_sum"),
        get("gfems_journal_append_seconds_count"),
        get("gfems_journal_append_seconds_bucket{le=\"0.1\"}"),
    ]
}

/// Runs `gfems bench serve`.
pub fn bench(c: BenchServeConfig) -> Result<()> {
    let [fl, _, fp, _] = &c.day.profiles;
    eprintln!("gfems bench serve: recording the day's requests in process");
    let (records, sent) = local_day(&c.day)?;
    let day_ahead = crate::serve::DayAheadRequest {
        load: crate::serve::ProfileIn {
            csv: Some(std::fs::read_to_string(fl)?),
            start: None,
            step_s: None,
            values_pu: None,
        },
        pv: crate::serve::ProfileIn {
            csv: Some(std::fs::read_to_string(fp)?),
            start: None,
            step_s: None,
            values_pu: None,
        },
        limit: Some(match c.day.limit {
            ems::scenario::LimitModel::Puf => crate::serve::LimitIn::Puf,
            ems::scenario::LimitModel::Sequence => crate::serve::LimitIn::Sequence,
        }),
    };
    let da_body = serde_json::to_string(&day_ahead)?;
    let bodies: Vec<String> = sent
        .iter()
        .map(serde_json::to_string)
        .collect::<std::result::Result<_, _>>()?;
    let agent = agent();
    let mut results = Vec::new();
    for &rate in &c.rates {
        let count = ((rate * c.max_seconds).ceil() as usize).clamp(1, bodies.len());
        let t_da = Instant::now();
        let (code, text) = post(
            &agent,
            &format!("{}/v1/day-ahead", c.url),
            c.token.as_deref(),
            None,
            &da_body,
        )
        .map_err(|e| anyhow::anyhow!("POST /v1/day-ahead: {e}"))?;
        if code != 200 {
            bail!("POST /v1/day-ahead: HTTP {code}: {text}");
        }
        eprintln!(
            "gfems bench serve: {rate}/s, {count} requests (day-ahead re-planned in {:.2} s)",
            t_da.elapsed().as_secs_f64()
        );
        let journal0 = journal_metrics(&agent, &c.url);
        let t0 = Instant::now();
        let mut handles = Vec::with_capacity(count);
        for (i, body) in bodies.iter().take(count).enumerate() {
            let due = t0 + Duration::from_secs_f64(i as f64 / rate);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let (agent, url, token, body) = (
                agent.clone(),
                format!("{}/v1/dispatch", c.url),
                c.token.clone(),
                body.clone(),
            );
            let key = format!("bench-{rate}-{i}");
            handles.push(std::thread::spawn(move || {
                let t = Instant::now();
                let r = post(&agent, &url, token.as_deref(), Some(&key), &body);
                (r, t.elapsed().as_secs_f64())
            }));
        }
        let send_s = t0.elapsed().as_secs_f64();
        let mut lat = Vec::new();
        let mut solve = Vec::new();
        let mut solves = 0usize;
        let (mut errors, mut lost, mut worst) = (0, 0, 0.0f64);
        let mut first_error = None;
        for (i, h) in handles.into_iter().enumerate() {
            match h.join() {
                Ok((Ok((200, text)), s)) => match serde_json::from_str::<Dispatch>(&text) {
                    Ok(d) => {
                        lat.push(s);
                        solve.push(d.wall_s);
                        solves += d.solves;
                        worst = worst.max(dispatch_difference(&d, &records[i].dispatch).0);
                    }
                    Err(e) => {
                        errors += 1;
                        first_error.get_or_insert(format!("request {i}: {e}"));
                    }
                },
                Ok((Ok((code, text)), _)) => {
                    errors += 1;
                    first_error.get_or_insert(format!("request {i}: HTTP {code}: {text}"));
                }
                Ok((Err(e), _)) => {
                    lost += 1;
                    first_error.get_or_insert(format!("request {i}: {e}"));
                }
                Err(_) => lost += 1,
            }
        }
        let journal1 = journal_metrics(&agent, &c.url);
        let appends = (journal1[1] - journal0[1]).max(1.0);
        results.push(RateResult {
            rate_per_s: rate,
            requests: count,
            answered: lat.len(),
            errors,
            lost,
            p50_ms: 1e3 * quantile(&lat, 0.5),
            p99_ms: 1e3 * quantile(&lat, 0.99),
            max_ms: 1e3 * lat.iter().copied().fold(0.0, f64::max),
            solve_p50_ms: 1e3 * quantile(&solve, 0.5),
            solve_p99_ms: 1e3 * quantile(&solve, 0.99),
            solves_mean: solves as f64 / solve.len().max(1) as f64,
            journal_mean_ms: 1e3 * (journal1[0] - journal0[0]) / appends,
            journal_over_100ms: (journal1[1] - journal1[2]) - (journal0[1] - journal0[2]),
            send_s,
            largest_difference: worst,
            first_error,
        });
    }
    if c.json {
        crate::outln!("{}", serde_json::to_string(&results)?);
    } else {
        crate::outln!(
            "rate/s  requests  answered  errors  lost  p50 ms  p99 ms  max ms  solve p50 ms  solve p99 ms  solves  journal ms  journal >100 ms  largest difference"
        );
        for r in &results {
            crate::outln!(
                "{:>6}  {:>8}  {:>8}  {:>6}  {:>4}  {:>6.1}  {:>6.1}  {:>6.1}  {:>12.1}  {:>12.1}  {:>6.2}  {:>10.2}  {:>15}  {:e}",
                r.rate_per_s,
                r.requests,
                r.answered,
                r.errors,
                r.lost,
                r.p50_ms,
                r.p99_ms,
                r.max_ms,
                r.solve_p50_ms,
                r.solve_p99_ms,
                r.solves_mean,
                r.journal_mean_ms,
                r.journal_over_100ms,
                r.largest_difference
            );
            if let Some(e) = &r.first_error {
                crate::outln!("        first error: {e}");
            }
        }
    }
    Ok(())
}
