//! `gfems serve`: the real-time scheduler as an HTTP service a microgrid controller calls
//! every interval (IEEE 2030.7's dispatch function).
//!
//! The engine is `gfems run`'s: the same scenario, profiles, limits, plant linearisations
//! and solver, behind the same state machine ([`ems::scheduler::Operator`]); a dispatch
//! request is what the closed loop hands the scheduler ([`DispatchRequest`]).
//!
//! - **Order.** Requests are applied one at a time, in time order: one fair (FIFO) lock
//!   in front of the scheduler, the solve on a blocking thread; a request for a later
//!   interval than the next waits (up to [`ORDER_WAIT`]) for the ones before it, then is
//!   refused (409); one for an interval already answered gets its stored answer or a
//!   409.
//! - **Durable state.** Every accepted request and its answer (with the scheduler's state
//!   after it) is appended to `serve.jsonl` in `--state-dir` and synced (`fsync`) before
//!   the reply. At start the journal is read back (a last line cut short by a kill is
//!   dropped): the day-ahead plan re-made from its request, the answers kept, the state
//!   restored; so a restart continues with the same answers. A repeated request (same
//!   time, same data, same or no `Idempotency-Key`) gets the stored answer without a
//!   solve (`Idempotent-Replayed: true`); the same time with other data is a 409.
//! - **Security.** Loopback by default; any other address needs `--token-file`, and with
//!   a token every POST needs `Authorization: Bearer <token>` (compared in constant time;
//!   the token is read from the file, never from the command line, never logged). Bodies
//!   are size-limited ([`DISPATCH_BODY_MAX`], [`DAY_AHEAD_BODY_MAX`]). Errors are JSON
//!   naming the field: 400 malformed JSON or wrong types, 409 order, 413 size, 422
//!   implausible values (the bounds of the profile files), 401/403 the token.

use crate::output::{display_path, OutDir};
use crate::run::{read_journal_lines, Day, DayArgs, Journal};
use anyhow::{bail, Context, Result};
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use clap::Args;
use ems::real_time::Dispatch;
use ems::scenario::{LimitModel, Scenario};
use ems::scheduler::{DispatchRequest, Operator, OperatorState, Scheduler, SchedulerError};
use ems::variation::Variation;
use std::collections::BTreeMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Largest `/v1/dispatch` body, bytes.
pub const DISPATCH_BODY_MAX: usize = 64 * 1024;
/// Largest `/v1/day-ahead` body, bytes (a day of 1-s samples as CSV text fits).
pub const DAY_AHEAD_BODY_MAX: usize = 8 * 1024 * 1024;
/// How long a request for a later interval waits for the ones before it.
pub const ORDER_WAIT: Duration = Duration::from_secs(10);
/// The journal's file name in the state directory.
pub const JOURNAL: &str = "serve.jsonl";

/// `gfems serve` arguments.
#[derive(Debug, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Address to listen on (`127.0.0.1:0`: a free port; the address is printed).
    #[arg(long, default_value = "127.0.0.1:8787")]
    listen: String,
    /// Folder of the service's journal (created if missing; locked while serving).
    #[arg(long)]
    state_dir: PathBuf,
    /// File holding the bearer token every POST must carry (required off loopback).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Wait this long between journaling an answer and sending it (restart tests).
    #[arg(long, hide = true)]
    pause_before_reply_ms: Option<u64>,
    /// How long a request for a later interval waits for the ones before it, ms.
    #[arg(long, hide = true)]
    order_wait_ms: Option<u64>,
}

/// Checked `serve` arguments.
#[derive(Debug)]
pub struct ServeConfig {
    day: Day,
    listen: SocketAddr,
    state: OutDir,
    token: Option<Vec<u8>>,
    pause: Option<Duration>,
    order_wait: Duration,
}

/// Reads a bearer token file: one line of printable ASCII, at least 16 characters.
pub fn read_token(path: &Path) -> Result<Vec<u8>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--token-file {}: cannot read it", display_path(path)))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(m) = std::fs::metadata(path) {
            if m.permissions().mode() & 0o077 != 0 {
                eprintln!(
                    "gfems: warning: --token-file {} can be read by other users (chmod 600 it)",
                    display_path(path)
                );
            }
        }
    }
    let token = text.trim();
    if token.len() < 16 || !token.bytes().all(|b| b.is_ascii_graphic()) {
        bail!(
            "--token-file {}: the token must be one line of at least 16 printable ASCII characters without spaces",
            display_path(path)
        );
    }
    Ok(token.as_bytes().to_vec())
}

impl ServeArgs {
    /// Checks everything before work.
    pub fn check(self) -> Result<ServeConfig> {
        let listen: SocketAddr = self.listen.parse().with_context(|| {
            format!(
                "--listen {}: expected IP:PORT (127.0.0.1:8787, [::1]:8787)",
                self.listen
            )
        })?;
        let token = self.token_file.as_deref().map(read_token).transpose()?;
        if !listen.ip().is_loopback() && token.is_none() {
            bail!(
                "--listen {listen}: a non-loopback address needs --token-file (every POST then carries the token)"
            );
        }
        let day = self.day.check()?;
        let state = OutDir::open(&self.state_dir, "serve", false)?;
        Ok(ServeConfig {
            day,
            listen,
            state,
            token,
            pause: self.pause_before_reply_ms.map(Duration::from_millis),
            order_wait: self.order_wait_ms.map_or(ORDER_WAIT, Duration::from_millis),
        })
    }
}

/// A forecast profile in a day-ahead request: CSV text as in the profile files, or
/// samples from a start time at a fixed step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileIn {
    /// The profile file's text (`time,value` rows).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub csv: Option<String>,
    /// The first sample's time (local ISO 8601).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<String>,
    /// Seconds between samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_s: Option<f64>,
    /// The samples, per unit (load: of the feeder's nominal load; PV: of its rating).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values_pu: Option<Vec<f64>>,
}

/// Limit model in a day-ahead request.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LimitIn {
    /// The plant's PUF limit.
    Puf,
    /// VUF through the sequence model.
    Sequence,
}

/// `POST /v1/day-ahead`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DayAheadRequest {
    /// Forecast load.
    pub load: ProfileIn,
    /// Forecast PV.
    pub pv: ProfileIn,
    /// Limit model; default: the service's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limit: Option<LimitIn>,
}

/// A request refused, or a failure: the status, the field, the message.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    status: StatusCode,
    field: String,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            status,
            field: field.into(),
            message: message.into(),
        }
    }
}

impl From<SchedulerError> for ApiError {
    fn from(e: SchedulerError) -> Self {
        match &e {
            SchedulerError::Implausible { field, message } => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, field, message)
            }
            SchedulerError::OutOfOrder { .. } => {
                ApiError::new(StatusCode::CONFLICT, "time", e.to_string())
            }
            _ => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::json!({
            "error": {"status": self.status.as_u16(), "field": self.field, "message": self.message}
        });
        let mut r = (self.status, axum::Json(body)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert("www-authenticate", HeaderValue::from_static("Bearer"));
        }
        r
    }
}

/// Decodes a JSON body; an error names the field (JSON path) and says what is wrong.
pub fn decode<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let de = &mut serde_json::Deserializer::from_slice(body);
    let v: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let field = if path == "." { String::new() } else { path };
        ApiError::new(StatusCode::BAD_REQUEST, field, e.into_inner().to_string())
    })?;
    Ok(v)
}

/// One line of the journal after its header.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum Entry {
    /// A day-ahead plan accepted (the real-time scheduler starts again on it).
    DayAhead {
        request: DayAheadRequest,
        plan: serde_json::Value,
    },
    /// A dispatch answered.
    Dispatch {
        key: Option<String>,
        request: DispatchRequest,
        answer: serde_json::Value,
        state: Box<OperatorState>,
    },
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Header {
    journal: String,
    schema_version: u32,
    fingerprint: String,
}

/// An answered dispatch.
#[derive(Debug, Clone)]
struct Answered {
    key: Option<String>,
    request: DispatchRequest,
    answer: serde_json::Value,
}

/// Where the requests are: the plan's epoch, its interval starts, the next to dispatch.
#[derive(Debug, Clone)]
struct Order {
    epoch: u64,
    times: Arc<Vec<String>>,
    next: usize,
}

/// The scheduler and its journal (behind the service's lock).
struct Service {
    scenario: Scenario,
    limit: LimitModel,
    variation: Variation,
    op: Operator,
    plan: serde_json::Value,
    epoch: u64,
    answers: Vec<Answered>,
    journal: Journal,
    pause: Option<Duration>,
}

/// The answer to a dispatch: its time, the groups (the order of `shed_fraction`) and the
/// dispatch.
#[derive(serde::Serialize)]
struct DispatchAnswer<'a> {
    time: &'a str,
    groups: &'a [String],
    #[serde(flatten)]
    dispatch: &'a Dispatch,
}

fn profile_text(p: &ProfileIn, field: &str) -> Result<String, ApiError> {
    let bad = |f: &str, m: String| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, f, m);
    match (&p.csv, &p.start, p.step_s, &p.values_pu) {
        (Some(csv), None, None, None) => Ok(csv.clone()),
        (None, Some(start), Some(step), Some(values)) => {
            let t0 =
                chrono::NaiveDateTime::parse_from_str(start, "%Y-%m-%dT%H:%M:%S").map_err(|e| {
                    bad(
                        &format!("{field}.start"),
                        format!("`{start}` is not local ISO 8601 (2019-07-24T07:00:00): {e}"),
                    )
                })?;
            if !(step.is_finite() && (1.0..=3600.0).contains(&step) && step.fract() == 0.0) {
                return Err(bad(
                    &format!("{field}.step_s"),
                    format!("{step} s: give whole seconds within 1..3600"),
                ));
            }
            let mut text = String::with_capacity(32 * values.len() + 16);
            text.push_str("time,value_pu\n");
            for (i, v) in values.iter().enumerate() {
                let t = t0 + chrono::Duration::seconds(i as i64 * step as i64);
                text.push_str(&format!("{},{v}\n", t.format("%Y-%m-%dT%H:%M:%S")));
            }
            Ok(text)
        }
        _ => Err(bad(
            field,
            "give either `csv` (the profile file's text) or `start`, `step_s` and `values_pu`"
                .into(),
        )),
    }
}

impl Service {
    fn order(&self) -> Order {
        let st = self.op.real_time().state();
        Order {
            epoch: self.epoch,
            times: Arc::new(self.op.real_time().times().to_vec()),
            next: st.next_interval + usize::from(st.pending.is_some()),
        }
    }

    /// Plans the day of a day-ahead request and starts the real-time scheduler on it.
    fn plan(&self, req: &DayAheadRequest) -> Result<(Operator, serde_json::Value), ApiError> {
        use ems::profile::{parse_profile, ProfileKind};
        let unprocessable =
            |f: &str, m: String| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, f, m);
        let load_text = profile_text(&req.load, "load")?;
        let pv_text = profile_text(&req.pv, "pv")?;
        let load = parse_profile(&load_text, Path::new("load"), ProfileKind::LoadPerUnit)
            .map_err(|e| unprocessable("load", e.to_string()))?;
        let pv = parse_profile(&pv_text, Path::new("pv"), ProfileKind::PvPerUnit)
            .map_err(|e| unprocessable("pv", e.to_string()))?;
        let limit = match req.limit {
            Some(LimitIn::Puf) => LimitModel::Puf,
            Some(LimitIn::Sequence) => LimitModel::Sequence,
            None => self.limit,
        };
        let da = ems::day_ahead::plan_profiles(&self.scenario, &load, &pv, Some(limit)).map_err(
            |e| match e {
                ems::day_ahead::DayAheadError::Window(_)
                | ems::day_ahead::DayAheadError::Profile(_) => {
                    unprocessable("load", format!("{e:#}"))
                }
                e => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()),
            },
        )?;
        let plan: serde_json::Value =
            serde_json::from_str(&ems::report::plan_json(&da, &self.scenario.name))
                .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()))?;
        let op = Operator::new(&self.scenario, da, self.variation)?;
        Ok((op, plan))
    }

    fn append(&mut self, e: &Entry) -> Result<(), ApiError> {
        let line = serde_json::to_string(e)
            .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()))?;
        self.journal.append_line(&line).map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "",
                format!("journal: {e:#}"),
            )
        })
    }

    fn day_ahead(&mut self, req: DayAheadRequest) -> Result<serde_json::Value, ApiError> {
        let (op, plan) = self.plan(&req)?;
        let entry = Entry::DayAhead {
            request: req,
            plan: plan.clone(),
        };
        self.append(&entry)?;
        self.op = op;
        self.plan = plan.clone();
        self.epoch += 1;
        self.answers.clear();
        Ok(plan)
    }

    /// The stored answer of a repeated request, a 409 for the same time with other data,
    /// or `None` for a new interval.
    fn repeated(
        &self,
        req: &DispatchRequest,
        key: Option<&str>,
    ) -> Result<Option<serde_json::Value>, ApiError> {
        let Some(a) = self.answers.iter().find(|a| a.request.time == req.time) else {
            return Ok(None);
        };
        if a.request != *req {
            return Err(ApiError::new(
                StatusCode::CONFLICT,
                "time",
                format!(
                    "{} was already answered with different data (a repeated request must be identical)",
                    req.time
                ),
            ));
        }
        match (key, a.key.as_deref()) {
            (Some(k), Some(stored)) if k != stored => Err(ApiError::new(
                StatusCode::CONFLICT,
                "Idempotency-Key",
                format!(
                    "{} was already answered under another Idempotency-Key",
                    req.time
                ),
            )),
            _ => Ok(Some(a.answer.clone())),
        }
    }

    fn dispatch(
        &mut self,
        req: DispatchRequest,
        key: Option<String>,
        metrics: &Metrics,
    ) -> Result<(serde_json::Value, bool), ApiError> {
        if let Some(a) = self.repeated(&req, key.as_deref())? {
            return Ok((a, true));
        }
        let before = self.op.snapshot();
        let d = self.op.dispatch(&req)?;
        let answer = serde_json::to_value(DispatchAnswer {
            time: &req.time,
            groups: &self.op.real_time().day_ahead().group_names,
            dispatch: &d,
        })
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()))?;
        let entry = Entry::Dispatch {
            key: key.clone(),
            request: req.clone(),
            answer: answer.clone(),
            state: Box::new(self.op.snapshot()),
        };
        let t_journal = Instant::now();
        if let Err(e) = self.append(&entry) {
            // Not journaled: not accepted; the scheduler goes back to before it.
            self.op.resume(before);
            return Err(e);
        }
        metrics.journaled(t_journal.elapsed().as_secs_f64());
        metrics.dispatched(&d, &self.scenario);
        self.answers.push(Answered {
            key,
            request: req,
            answer: answer.clone(),
        });
        if let Some(p) = self.pause {
            std::thread::sleep(p);
        }
        Ok((answer, false))
    }

    fn state_json(&self) -> serde_json::Value {
        let b = &self.scenario.bess;
        let soc: Vec<serde_json::Value> = self
            .answers
            .iter()
            .map(|a| {
                let start = a
                    .request
                    .previous
                    .as_ref()
                    .map_or(b.soc_initial_pct, |m| 100.0 * m.soc_kwh / b.energy_kwh);
                serde_json::json!({
                    "time": a.request.time,
                    "soc_start_measured_pct": start,
                    "plan_soc_end_pct": a.answer.get("plan_soc_end_pct"),
                })
            })
            .collect();
        serde_json::json!({
            "scenario": self.scenario.name,
            "next_time": self.op.next_time(),
            "dispatched": self.answers.len(),
            "last_dispatch": self.answers.last().map(|a| &a.answer),
            "soc_trajectory": soc,
            "real_time": self.op.snapshot(),
            "day_ahead": self.plan,
        })
    }
}

/// A histogram with Prometheus's cumulative buckets.
#[derive(Debug, Clone, Default)]
struct Histogram {
    counts: Vec<u64>,
    sum: f64,
    n: u64,
}

const BUCKETS_S: [f64; 12] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
];

impl Histogram {
    fn add(&mut self, x: f64) {
        if self.counts.is_empty() {
            self.counts = vec![0; BUCKETS_S.len()];
        }
        for (c, b) in self.counts.iter_mut().zip(BUCKETS_S) {
            if x <= b {
                *c += 1;
            }
        }
        self.sum += x;
        self.n += 1;
    }

    fn render(&self, name: &str, labels: &str, out: &mut String) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (i, b) in BUCKETS_S.iter().enumerate() {
            let c = self.counts.get(i).copied().unwrap_or(0);
            out.push_str(&format!("{name}_bucket{{{labels}{sep}le=\"{b}\"}} {c}\n"));
        }
        out.push_str(&format!(
            "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}\n",
            self.n
        ));
        let braces = if labels.is_empty() {
            String::new()
        } else {
            format!("{{{labels}}}")
        };
        out.push_str(&format!("{name}_sum{braces} {}\n", self.sum));
        out.push_str(&format!("{name}_count{braces} {}\n", self.n));
    }
}

#[derive(Debug, Default)]
struct MetricsInner {
    requests: BTreeMap<(String, u16), u64>,
    latency: BTreeMap<String, Histogram>,
    solve: Histogram,
    journal: Histogram,
    violations: BTreeMap<&'static str, u64>,
}

/// The service's counters (`GET /metrics`).
#[derive(Debug, Default)]
pub struct Metrics(Mutex<MetricsInner>);

impl Metrics {
    fn request(&self, route: &str, status: u16, seconds: f64) {
        let mut m = self.0.lock().unwrap_or_else(|e| e.into_inner());
        *m.requests.entry((route.to_string(), status)).or_default() += 1;
        m.latency.entry(route.to_string()).or_default().add(seconds);
    }

    fn journaled(&self, seconds: f64) {
        let mut m = self.0.lock().unwrap_or_else(|e| e.into_inner());
        m.journal.add(seconds);
    }

    fn dispatched(&self, d: &Dispatch, s: &Scenario) {
        let mut m = self.0.lock().unwrap_or_else(|e| e.into_inner());
        m.solve.add(d.wall_s);
        let p = &d.predicted;
        for (kind, broken) in [
            ("vuf", p.vuf_pct > s.ems.vuf_limit_pct),
            ("voltage_min", p.v_min_pu < s.ems.v_min_pu),
            ("voltage_max", p.v_max_pu > s.ems.v_max_pu),
            ("plan_slack", !d.plan_violations.is_empty()),
        ] {
            let c = m.violations.entry(kind).or_default();
            *c += u64::from(broken);
        }
    }

    fn render(&self) -> String {
        let m = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let mut out = String::new();
        out.push_str("# HELP gfems_requests_total HTTP requests by route and status code.\n# TYPE gfems_requests_total counter\n");
        for ((route, code), n) in &m.requests {
            out.push_str(&format!(
                "gfems_requests_total{{route=\"{route}\",code=\"{code}\"}} {n}\n"
            ));
        }
        out.push_str("# HELP gfems_request_duration_seconds Time from request to response, by route.\n# TYPE gfems_request_duration_seconds histogram\n");
        for (route, h) in &m.latency {
            h.render(
                "gfems_request_duration_seconds",
                &format!("route=\"{route}\""),
                &mut out,
            );
        }
        out.push_str("# HELP gfems_dispatch_solve_seconds Wall time of the real-time scheduler's dispatch (all its solves).\n# TYPE gfems_dispatch_solve_seconds histogram\n");
        m.solve.render("gfems_dispatch_solve_seconds", "", &mut out);
        out.push_str("# HELP gfems_journal_append_seconds Appending an answer to the journal and syncing it (fsync).\n# TYPE gfems_journal_append_seconds histogram\n");
        m.journal
            .render("gfems_journal_append_seconds", "", &mut out);
        out.push_str("# HELP gfems_predicted_violations_total Dispatches whose plant-model prediction breaks a limit (or whose plan needed slack), by limit.\n# TYPE gfems_predicted_violations_total counter\n");
        for kind in ["vuf", "voltage_min", "voltage_max", "plan_slack"] {
            let n = m.violations.get(kind).copied().unwrap_or(0);
            out.push_str(&format!(
                "gfems_predicted_violations_total{{limit=\"{kind}\"}} {n}\n"
            ));
        }
        out
    }
}

/// Everything the handlers share.
struct App {
    svc: Arc<tokio::sync::Mutex<Service>>,
    order: tokio::sync::watch::Sender<Order>,
    token: Option<Vec<u8>>,
    metrics: Metrics,
    scenario: Scenario,
    limits: tokio::sync::OnceCell<Result<String, String>>,
    order_wait: Duration,
}

/// Equal byte strings, in time that depends only on the longer one's length.
pub fn same_token(a: &[u8], b: &[u8]) -> bool {
    let mut diff = (a.len() ^ b.len()) as u64;
    for i in 0..a.len().max(b.len()) {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= u64::from(x ^ y);
    }
    std::hint::black_box(diff) == 0
}

const ROUTES: [&str; 7] = [
    "/v1/day-ahead",
    "/v1/dispatch",
    "/v1/limits",
    "/v1/state",
    "/healthz",
    "/metrics",
    "/v1/openapi.json",
];

/// Counts and times every request; checks the token on every POST.
async fn guard(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let t0 = Instant::now();
    let path = req.uri().path();
    let route = ROUTES
        .iter()
        .find(|r| **r == path)
        .map_or("other", |r| *r)
        .to_string();
    let denied = match (&app.token, req.method() == Method::POST) {
        (Some(token), true) => {
            match req
                .headers()
                .get("authorization")
                .and_then(|v| v.to_str().ok())
            {
                None => Some(ApiError::new(
                    StatusCode::UNAUTHORIZED,
                    "Authorization",
                    "a bearer token is required (Authorization: Bearer <token>)",
                )),
                Some(v) => match v.strip_prefix("Bearer ") {
                    None => Some(ApiError::new(
                        StatusCode::UNAUTHORIZED,
                        "Authorization",
                        "expected `Bearer <token>`",
                    )),
                    Some(given) if !same_token(given.trim().as_bytes(), token) => {
                        Some(ApiError::new(
                            StatusCode::FORBIDDEN,
                            "Authorization",
                            "the token is not accepted",
                        ))
                    }
                    Some(_) => None,
                },
            }
        }
        _ => None,
    };
    let resp = match denied {
        Some(e) => e.into_response(),
        None => next.run(req).await,
    };
    app.metrics
        .request(&route, resp.status().as_u16(), t0.elapsed().as_secs_f64());
    resp
}

fn body_or_error(body: Result<Bytes, BytesRejection>) -> Result<Bytes, ApiError> {
    body.map_err(|e| {
        let status = e.status();
        let message = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "the body is larger than this endpoint accepts".to_string()
        } else {
            e.body_text()
        };
        ApiError::new(status, "body", message)
    })
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(v) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    match v.to_str() {
        Ok(k) if !k.is_empty() && k.len() <= 200 => Ok(Some(k.to_string())),
        _ => Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "Idempotency-Key",
            "1..200 visible ASCII characters",
        )),
    }
}

async fn dispatch(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    match dispatch_inner(&app, &headers, body).await {
        Ok((answer, replayed)) => {
            let mut r = axum::Json(answer).into_response();
            if replayed {
                r.headers_mut()
                    .insert("idempotent-replayed", HeaderValue::from_static("true"));
            }
            r
        }
        Err(e) => e.into_response(),
    }
}

async fn dispatch_inner(
    app: &Arc<App>,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(serde_json::Value, bool), ApiError> {
    let body = body_or_error(body)?;
    let key = idempotency_key(headers)?;
    let req: DispatchRequest = decode(&body)?;
    // A request for a later interval waits for the ones before it.
    let mut rx = app.order.subscribe();
    let deadline = tokio::time::Instant::now() + app.order_wait;
    let epoch = rx.borrow().epoch;
    loop {
        let ahead = {
            let o = rx.borrow_and_update();
            o.epoch == epoch
                && o.times
                    .iter()
                    .position(|t| *t == req.time)
                    .is_some_and(|i| i > o.next)
        };
        if !ahead {
            break;
        }
        match tokio::time::timeout_at(deadline, rx.changed()).await {
            Ok(Ok(())) => {}
            _ => break,
        }
    }
    let guard = app.svc.clone().lock_owned().await;
    let app2 = app.clone();
    tokio::task::spawn_blocking(move || {
        let mut svc = guard;
        let r = svc.dispatch(req, key, &app2.metrics);
        app2.order.send_replace(svc.order());
        r
    })
    .await
    .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()))?
}

async fn day_ahead(State(app): State<Arc<App>>, body: Result<Bytes, BytesRejection>) -> Response {
    let r = async {
        let body = body_or_error(body)?;
        let req: DayAheadRequest = decode(&body)?;
        let guard = app.svc.clone().lock_owned().await;
        let app2 = app.clone();
        tokio::task::spawn_blocking(move || {
            let mut svc = guard;
            let r = svc.day_ahead(req);
            app2.order.send_replace(svc.order());
            r
        })
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.to_string()))?
    }
    .await;
    match r {
        Ok(plan) => axum::Json(plan).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn state(State(app): State<Arc<App>>) -> Response {
    let svc = app.svc.lock().await;
    axum::Json(svc.state_json()).into_response()
}

async fn limits(State(app): State<Arc<App>>) -> Response {
    let s = app.scenario.clone();
    let r = app
        .limits
        .get_or_init(|| async move {
            tokio::task::spawn_blocking(move || {
                let settings = plant::unbalance::SweepSettings::default();
                ems::limits::analyse_all(&s, std::slice::from_ref(&s), &settings)
                    .map(|r| ems::limits::limits_json(&r, plant::unbalance::Basis::Load, &settings))
                    .map_err(|e| e.to_string())
            })
            .await
            .unwrap_or_else(|e| Err(e.to_string()))
        })
        .await;
    match r {
        Ok(text) => (
            [(axum::http::header::CONTENT_TYPE, "application/json")],
            text.clone(),
        )
            .into_response(),
        Err(e) => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "", e.clone()).into_response(),
    }
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    (
        [(
            axum::http::header::CONTENT_TYPE,
            "text/plain; version=0.0.4",
        )],
        app.metrics.render(),
    )
        .into_response()
}

async fn openapi() -> Response {
    axum::Json(openapi_doc()).into_response()
}

async fn not_found() -> Response {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "",
        format!("no such endpoint; the API: {}", ROUTES.join(", ")),
    )
    .into_response()
}

async fn method_not_allowed(req: Request) -> Response {
    let allowed = if ["/v1/day-ahead", "/v1/dispatch"].contains(&req.uri().path()) {
        "POST"
    } else {
        "GET"
    };
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "",
        format!("{} takes {allowed} only", req.uri().path()),
    )
    .into_response()
}

/// The API described (OpenAPI 3.1).
pub fn openapi_doc() -> serde_json::Value {
    let err = serde_json::json!({"description": "error", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}});
    let f3 = |d: &str| serde_json::json!({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3, "description": d});
    serde_json::json!({
        "openapi": "3.1.0",
        "info": {"title": "gfems real-time scheduler", "version": env!("CARGO_PKG_VERSION"),
                 "description": "Day-ahead plan and real-time dispatch of an islanded, battery-formed microgrid. Units are in every field name (kW, kvar, kWh, pu, %). POST requests need `Authorization: Bearer <token>` when the service runs with --token-file."},
        "paths": {
            "/v1/day-ahead": {"post": {"summary": "Plan the day on forecast load and PV; the real-time scheduler starts again on the plan",
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/DayAheadRequest"}}}},
                "responses": {"200": {"description": "the plan, in plan.json's schema"}, "400": err, "401": err, "403": err, "413": err, "422": err}}},
            "/v1/dispatch": {"post": {"summary": "Dispatch the next interval from its measurements and the previous interval's",
                "parameters": [{"name": "Idempotency-Key", "in": "header", "required": false, "schema": {"type": "string"}, "description": "a repeated request with the same time, data and key gets the stored answer"}],
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/DispatchRequest"}}}},
                "responses": {"200": {"description": "the dispatch", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Dispatch"}}}}, "400": err, "401": err, "403": err, "409": err, "413": err, "422": err}}},
            "/v1/limits": {"get": {"summary": "The constraint table (limits.json) of the scenario's plant (computed at the first call)", "responses": {"200": {"description": "limits.json"}}}},
            "/v1/state": {"get": {"summary": "Last dispatch, SOC trajectory, the scheduler's state, the day-ahead plan in use", "responses": {"200": {"description": "state"}}}},
            "/healthz": {"get": {"summary": "Liveness", "responses": {"200": {"description": "ok"}}}},
            "/metrics": {"get": {"summary": "Prometheus text: requests, latency histogram, solve times, predicted violations", "responses": {"200": {"description": "metrics"}}}},
            "/v1/openapi.json": {"get": {"summary": "This document", "responses": {"200": {"description": "OpenAPI"}}}}
        },
        "components": {"schemas": {
            "Error": {"type": "object", "properties": {"error": {"type": "object", "properties": {"status": {"type": "integer"}, "field": {"type": "string", "description": "the request's field (JSON path or header)"}, "message": {"type": "string"}}}}},
            "Profile": {"type": "object", "description": "either csv, or start + step_s + values_pu", "properties": {
                "csv": {"type": "string", "description": "profile file text: time,value rows"},
                "start": {"type": "string", "description": "first sample, local ISO 8601"},
                "step_s": {"type": "number"}, "values_pu": {"type": "array", "items": {"type": "number"}}}},
            "DayAheadRequest": {"type": "object", "required": ["load", "pv"], "properties": {
                "load": {"$ref": "#/components/schemas/Profile"}, "pv": {"$ref": "#/components/schemas/Profile"},
                "limit": {"type": "string", "enum": ["puf", "sequence"]}}},
            "GroupLoad": {"type": "object", "required": ["name", "p_kw", "q_kvar"], "properties": {"name": {"type": "string"}, "p_kw": f3("kW per phase"), "q_kvar": f3("kvar per phase")}},
            "Measured": {"type": "object", "required": ["soc_kwh", "bess_p_kw", "bess_q_kvar"], "properties": {
                "soc_kwh": {"type": "number", "description": "stored energy at the interval's end"},
                "bess_p_kw": f3("mean BESS P per phase, discharging positive"), "bess_q_kvar": f3("mean BESS Q per phase"),
                "bess_p_last_kw": f3("BESS P per phase at the interval's end (default: the mean)"),
                "vuf_max_pct": {"type": "number"}, "s_max_kva": {"type": "number"},
                "soc_min_pct": {"type": "number"}, "soc_max_pct": {"type": "number"},
                "node_voltages": {"type": "array", "description": "measured node voltages (checked and journaled; not planned on)", "items": {"type": "object", "required": ["node", "vm_pu"], "properties": {"node": {"type": "string", "description": "bus.phase"}, "vm_pu": {"type": "number", "description": "pu of the line-to-neutral base"}}}}}},
            "DispatchRequest": {"type": "object", "required": ["time", "pv_avail_kw"], "description": "the demand either per group (groups) or per phase (load_per_phase)", "properties": {
                "time": {"type": "string", "description": "interval start, local ISO 8601"},
                "previous": {"$ref": "#/components/schemas/Measured"},
                "groups": {"type": "array", "items": {"$ref": "#/components/schemas/GroupLoad"}},
                "load_per_phase": {"type": "object", "description": "the feeder's demand, shared by the groups' nominal shares", "properties": {"p_kw": f3("kW per phase"), "q_kvar": f3("kvar per phase")}},
                "pv_avail_kw": {"type": "number"},
                "regulator_taps": {"type": "array", "items": {"type": "number"}, "description": "pu"}}},
            "Dispatch": {"type": "object", "properties": {
                "time": {"type": "string"}, "groups": {"type": "array", "items": {"type": "string"}},
                "shed_fraction": {"type": "array", "items": {"type": "number"}}, "shed_kw": f3("kW per phase"),
                "curtail_kw": {"type": "number"}, "pv_setpoint_kw": {"type": "number"}, "v_setpoint_pu": {"type": "number"},
                "plan_p_kw": f3("kW"), "plan_q_kvar": f3("kvar"), "plan_soc_end_pct": {"type": "number"},
                "predicted": {"type": "object", "properties": {"p_kw": f3("kW"), "q_kvar": f3("kvar"), "puf": {"type": "number"}, "vuf_pct": {"type": "number"}, "v_min_pu": {"type": "number"}, "v_max_pu": {"type": "number"}}},
                "status": {"type": "string"}, "binding": {"type": "array"}, "plan_violations": {"type": "array", "items": {"type": "string"}},
                "wall_s": {"type": "number"}}}
        }}
    })
}

/// Builds the service from the day's inputs and the journal in the state directory.
fn start(c: &ServeConfig) -> Result<Service> {
    let s = &c.day.scenario;
    let [fl, al, fp, ap] = &c.day.profiles;
    let da = ems::day_ahead::plan(s, fl, fp, Some(c.day.limit)).context("day-ahead planning")?;
    let variation = ems::verify::ActualDay::read(s, al, ap)
        .context("the profiles of the within-interval variation")?
        .variation(s);
    let plan: serde_json::Value = serde_json::from_str(&ems::report::plan_json(&da, &s.name))?;
    let op = Operator::new(s, da, variation)?;
    let header = Header {
        journal: "gfems serve".into(),
        schema_version: 1,
        fingerprint: crate::run::fingerprint(&c.day)?,
    };
    let jpath = c.state.join(JOURNAL);
    let mut entries = Vec::new();
    let journal = if jpath.is_file() {
        let (first, lines) = read_journal_lines(&jpath, |l| {
            serde_json::from_str::<Entry>(l).map_err(|e| e.to_string())
        })?;
        let h: Header = serde_json::from_str(&first)
            .with_context(|| format!("{}:1: not a gfems serve journal", display_path(&jpath)))?;
        if h != header {
            bail!(
                "{}:1: the journal is of another scenario, limit or profiles (fingerprint {}; this service: {}): give another --state-dir",
                display_path(&jpath),
                h.fingerprint,
                header.fingerprint
            );
        }
        entries = lines;
        Journal::open(&jpath)?
    } else {
        c.state.claim()?;
        Journal::create(&jpath, &serde_json::to_string(&header)?)?
    };
    let mut svc = Service {
        scenario: s.clone(),
        limit: c.day.limit,
        variation,
        op,
        plan,
        epoch: 0,
        answers: Vec::new(),
        journal,
        pause: c.pause,
    };
    let n = entries.len();
    let mut last_state = None;
    for e in entries {
        match e {
            Entry::DayAhead { request, .. } => {
                let (op, plan) = svc.plan(&request).map_err(|e| {
                    anyhow::anyhow!(
                        "{}: re-planning a day-ahead request: {}",
                        display_path(&jpath),
                        e.message
                    )
                })?;
                svc.op = op;
                svc.plan = plan;
                svc.epoch += 1;
                svc.answers.clear();
                last_state = None;
            }
            Entry::Dispatch {
                key,
                request,
                answer,
                state,
            } => {
                svc.answers.push(Answered {
                    key,
                    request,
                    answer,
                });
                last_state = Some(state);
            }
        }
    }
    if let Some(st) = last_state {
        svc.op.resume(*st);
    }
    if n > 0 {
        eprintln!(
            "gfems serve: continuing from {} ({n} records; {} dispatches answered on the plan in use; next interval {})",
            display_path(&jpath),
            svc.answers.len(),
            svc.op.next_time().unwrap_or("none")
        );
    }
    Ok(svc)
}

/// Runs `gfems serve` until Ctrl-C or SIGTERM.
pub fn run(c: ServeConfig) -> Result<()> {
    let s = &c.day.scenario;
    eprintln!(
        "gfems serve: {} ({}), limit {}; planning the day",
        s.name,
        s.config_label(),
        crate::cli::limit_name(c.day.limit)
    );
    let svc = start(&c)?;
    let order = svc.order();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let app = Arc::new(App {
            svc: Arc::new(tokio::sync::Mutex::new(svc)),
            order: tokio::sync::watch::Sender::new(order),
            token: c.token.clone(),
            metrics: Metrics::default(),
            scenario: c.day.scenario.clone(),
            limits: tokio::sync::OnceCell::new(),
            order_wait: c.order_wait,
        });
        let router = Router::new()
            .route(
                "/v1/dispatch",
                post(dispatch).layer(DefaultBodyLimit::max(DISPATCH_BODY_MAX)),
            )
            .route(
                "/v1/day-ahead",
                post(day_ahead).layer(DefaultBodyLimit::max(DAY_AHEAD_BODY_MAX)),
            )
            .route("/v1/limits", get(limits))
            .route("/v1/state", get(state))
            .route("/v1/openapi.json", get(openapi))
            .route("/healthz", get(|| async { "ok\n" }))
            .route("/metrics", get(metrics))
            .fallback(not_found)
            .method_not_allowed_fallback(method_not_allowed)
            .layer(axum::middleware::from_fn_with_state(app.clone(), guard))
            .with_state(app);
        let listener = tokio::net::TcpListener::bind(c.listen)
            .await
            .with_context(|| format!("--listen {}: cannot bind", c.listen))?;
        let addr = listener.local_addr()?;
        let mut out = std::io::stdout().lock();
        writeln!(out, "gfems serve: listening on http://{addr}")?;
        out.flush()?;
        drop(out);
        axum::serve(listener, router)
            .with_graceful_shutdown(shutdown())
            .await
            .context("serving")?;
        eprintln!("gfems serve: stopped");
        Ok(())
    })
}

async fn shutdown() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_compare_by_every_byte_and_the_length() {
        let t = b"test-token-0123456789abcdef";
        assert!(same_token(t, t));
        assert!(!same_token(b"test-token-0123456789abcdeX", t));
        assert!(!same_token(b"Xest-token-0123456789abcdef", t));
        assert!(!same_token(b"test-token-0123456789abcde", t));
        assert!(!same_token(b"test-token-0123456789abcdef\0", t));
        assert!(!same_token(b"", t));
    }

    #[test]
    fn a_decoding_error_names_the_field() {
        let e = decode::<DayAheadRequest>(br#"{"load": {"step_s": "x"}, "pv": {}}"#).unwrap_err();
        assert_eq!(
            (e.status, e.field.as_str()),
            (StatusCode::BAD_REQUEST, "load.step_s")
        );
        let e =
            decode::<DayAheadRequest>(br#"{"load": {}, "pv": {}, "limit": "vuf"}"#).unwrap_err();
        assert_eq!(e.field, "limit");
        assert!(e.message.contains("unknown variant `vuf`"), "{}", e.message);
    }

    #[test]
    fn a_profile_is_csv_or_samples_not_both() {
        let p = ProfileIn {
            csv: None,
            start: Some("2019-07-24T07:00:00".into()),
            step_s: Some(300.0),
            values_pu: Some(vec![0.5, 0.6]),
        };
        assert_eq!(
            profile_text(&p, "load").unwrap(),
            "time,value_pu\n2019-07-24T07:00:00,0.5\n2019-07-24T07:05:00,0.6\n"
        );
        let both = ProfileIn {
            csv: Some("time,value\n".into()),
            ..p.clone()
        };
        let e = profile_text(&both, "load").unwrap_err();
        assert_eq!(
            (e.status, e.field.as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, "load")
        );
        let bad_step = ProfileIn {
            step_s: Some(0.5),
            ..p
        };
        assert_eq!(
            profile_text(&bad_step, "pv").unwrap_err().field,
            "pv.step_s"
        );
    }
}
