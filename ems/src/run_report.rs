//! Outputs of a closed-loop day ([`crate::verify`]): `intervals.csv`, `steps.csv`,
//! `violations.csv`, `events.csv` (the protection's actions, [`crate::hardware`]),
//! `summary.json`, the paper's Fig. 6 as `fig6.svg`, and one
//! self-contained `report.html`.
//!
//! Powers are positive when the BESS discharges; energies integrate the plant steps
//! (`steps.csv`); every figure is what the plant measured, except the columns named
//! `plan_*` (the real-time plan), `pred_*` (the scheduler's plant model at the planned
//! interval-mean operating point) and `da_*` (the day-ahead plan).
//!
//! `intervals.csv`, one row per dispatch interval: `time`, `interval`, the dispatch
//! (`shed_a_kw..shed_c_kw`, `curtail_kw`, `pv_avail_kw`, `pv_setpoint_kw`, `shed_<group>`
//! fractions), the plan (`plan_p_a_kw..`, `plan_soc_pct`, `soc_target_pct`,
//! `puf_limit`, `status`, `solves`), the prediction (`pred_p_a_kw..`, `pred_vuf_pct`), the
//! plant's means over the interval's steps (`p_a_kw..`, `q_a_kvar..`), its extremes
//! (`puf_max`, `vuf_max_pct`, `v_min_pu`, `v_max_pu`, `f_min_hz`, `f_max_hz`, with the EMT
//! window when one ran), `soc_pct` (plant, interval end), `violations` (count) and
//! `violation_kinds`.

use crate::day_ahead::DayAhead;
use crate::hardware::{Event, EventKind};

use crate::verify::{IntervalRecord, ViolationKind};
use std::collections::BTreeMap;
use std::fmt::Write;

/// Schema version of `summary.json`.
pub const SUMMARY_SCHEMA_VERSION: u32 = 2;

/// Energy totals of a day, kWh.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Energy {
    /// Demand of all groups.
    pub demand_kwh: f64,
    /// Demand served.
    pub served_kwh: f64,
    /// Demand shed.
    pub shed_kwh: f64,
    /// PV available.
    pub pv_avail_kwh: f64,
    /// PV used.
    pub pv_used_kwh: f64,
    /// Demand the dispatch served that UFLS tripped.
    pub unplanned_shed_kwh: f64,
    /// PV the dispatch allowed that frequency-watt or a PV trip took.
    pub unplanned_curtail_kwh: f64,
    /// Demand unserved in blackouts (until picked up again).
    pub blackout_kwh: f64,
    /// PV curtailed (available minus used).
    pub curtailed_kwh: f64,
}

/// The day-ahead plan's own figures, for comparison.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DayAheadFigures {
    /// Served, kWh (forecast demand).
    pub served_kwh: f64,
    /// Shed, kWh.
    pub shed_kwh: f64,
    /// Curtailed, kWh (forecast PV).
    pub curtailed_kwh: f64,
    /// Largest VUF the plant predicts at the planned points, %.
    pub max_vuf_pct: f64,
    /// SOC at the window's end, %.
    pub soc_end_pct: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Schema version.
    pub schema_version: u32,
    /// Scenario name.
    pub scenario: String,
    /// Unbalance-limit model (`puf` or `sequence`).
    pub limit: String,
    /// PUF limit of the day-ahead plan (puf model).
    pub puf_limit: Option<f64>,
    /// VUF limit, %.
    pub vuf_limit_pct: f64,
    /// Dispatch interval, s.
    pub interval_s: f64,
    /// Plant step, s.
    pub plant_step_s: f64,
    /// EMT window per dispatch step, s (0 = none).
    pub emt_window_s: f64,
    /// Forecast and actual profiles (as given).
    pub profiles: BTreeMap<String, String>,
    /// Dispatch intervals run.
    pub intervals: usize,
    /// Plant steps run.
    pub steps: usize,
    /// EMT windows run.
    pub emt_windows: usize,
    /// Violations (limit exceeded at a plant step or EMT window).
    pub violations: usize,
    /// Violations by kind (`vuf`, `voltage`, `loading`, `soc`, `frequency`).
    pub violations_by_kind: BTreeMap<String, usize>,
    /// Intervals with at least one violation.
    pub violation_intervals: usize,
    /// Largest PCC VUF, %.
    pub max_vuf_pct: f64,
    /// Largest PUF.
    pub max_puf: f64,
    /// Lowest node voltage, pu.
    pub v_min_pu: f64,
    /// Highest node voltage, pu.
    pub v_max_pu: f64,
    /// Lowest frequency, Hz.
    pub f_min_hz: f64,
    /// Highest frequency, Hz.
    pub f_max_hz: f64,
    /// Largest per-phase BESS |S| over its rating S/3.
    pub max_loading: f64,
    /// Demand, kWh.
    pub demand_kwh: f64,
    /// Served, kWh.
    pub served_kwh: f64,
    /// Shed, kWh.
    pub shed_kwh: f64,
    /// PV available, kWh.
    pub pv_avail_kwh: f64,
    /// PV used, kWh.
    pub pv_used_kwh: f64,
    /// Curtailed, kWh.
    pub curtailed_kwh: f64,
    /// Of the shed energy: demand the dispatch served that UFLS tripped, kWh.
    pub unplanned_shed_kwh: f64,
    /// Of the curtailed energy: PV taken by frequency-watt or a PV trip, kWh.
    pub unplanned_curtail_kwh: f64,
    /// Of the shed energy: demand unserved in blackouts, kWh.
    pub blackout_kwh: f64,
    /// Blackouts.
    pub blackouts: usize,
    /// UFLS stage trips.
    pub ufls_trips: usize,
    /// Events by kind (`events.csv`).
    pub events_by_kind: BTreeMap<String, usize>,
    /// Largest inverter phase current, pu of the rated current.
    pub i_max_pu: f64,
    /// SOC at the start, %.
    pub soc_start_pct: f64,
    /// SOC at the end (plant), %.
    pub soc_end_pct: f64,
    /// Lowest SOC (plant), %.
    pub soc_min_pct: f64,
    /// Highest SOC (plant), %.
    pub soc_max_pct: f64,
    /// Largest |plant SOC - real-time plan's SOC| at an interval's end, % of capacity.
    pub soc_plan_error_max_pct: f64,
    /// Largest |measured mean BESS P - predicted| over intervals and phases, kW.
    pub p_prediction_error_max_kw: f64,
    /// Real-time solves (coupling passes included).
    pub solves: usize,
    /// Intervals whose plan needed slack.
    pub plans_with_slack: usize,
    /// The scheduler's margins at the end: unbalance-limit scale, rating scale, SOC
    /// margins (low, high, %).
    pub final_margins: [f64; 4],
    /// Every limit the plant checked over the day (`vuf`, `voltage_min`, `voltage_max`,
    /// `loading`, `soc_min`, `soc_max`): its worst step, where and when, and the margin.
    #[serde(default)]
    pub limits: Vec<PlantLimit>,
    /// The day-ahead plan's figures.
    pub day_ahead: DayAheadFigures,
    /// Wall time of this invocation, s (day-ahead plan, closed loop, outputs).
    pub wall_s: f64,
    /// Timing (differs from run to run).
    pub timing: Timing,
}

/// Timing figures.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Timing {
    /// Day-ahead plan, s.
    pub day_ahead_s: f64,
    /// Sum of the intervals' wall times over the journal (across resumes), s.
    pub closed_loop_s: f64,
    /// Sum of the dispatch (re-plan) wall times, s.
    pub dispatch_s: f64,
    /// Intervals run by this invocation (the others came from the journal).
    pub intervals_this_run: usize,
    /// Solves with data updated in place in the kept solver (this invocation).
    pub solver_updated: usize,
    /// Solves that rebuilt the kept solver (this invocation).
    pub solver_rebuilt: usize,
    /// Solves handed to the full solve path (this invocation).
    pub solver_full: usize,
}

/// First line of a run's journal (`journal.jsonl`): what the records belong to.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JournalHeader {
    /// Always `gfems run`.
    pub journal: String,
    /// Journal schema version.
    pub schema_version: u32,
    /// Fingerprint of the run's inputs (scenario, limit model, profiles' contents).
    pub fingerprint: String,
    /// Intervals of the day.
    pub intervals: usize,
}

impl JournalHeader {
    /// One JSON line (no newline).
    pub fn to_line(&self) -> String {
        serde_json::to_string(self).expect("plain data serialises")
    }

    /// Parses a line written by [`JournalHeader::to_line`].
    pub fn from_line(line: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(line)
    }
}

impl IntervalRecord {
    /// One JSON line (no newline); floats round-trip exactly.
    pub fn to_line(&self) -> String {
        serde_json::to_string(self).expect("plain data serialises")
    }

    /// Parses a line written by [`IntervalRecord::to_line`].
    pub fn from_line(line: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(line)
    }
}

/// Energy totals integrated over the plant steps. `shed_kwh` and `curtailed_kwh` are
/// everything not served or not used; the protection's share of them (UFLS trips,
/// frequency-watt and PV trips, blackouts) is also counted apart.
pub fn energy(records: &[IntervalRecord], step_s: f64) -> Energy {
    let h = step_s / 3600.0;
    let mut e = Energy::default();
    for s in records.iter().flat_map(|r| &r.steps) {
        e.demand_kwh += s.demand_kw * h;
        e.served_kwh += s.served_kw * h;
        e.pv_avail_kwh += s.pv_avail_kw * h;
        e.pv_used_kwh += s.pv_kw * h;
        e.unplanned_shed_kwh += s.unplanned_shed_kw * h;
        e.unplanned_curtail_kwh += s.unplanned_curtail_kw * h;
        e.blackout_kwh += s.blackout_kw * h;
    }
    e.shed_kwh = e.demand_kwh - e.served_kwh;
    e.curtailed_kwh = e.pv_avail_kwh - e.pv_used_kwh;
    e
}

/// Every event of the day with the energy it cost over all intervals, in order.
pub fn events(records: &[IntervalRecord]) -> Vec<Event> {
    let mut out: Vec<Event> = records.iter().flat_map(|r| r.events.clone()).collect();
    for c in records.iter().flat_map(|r| &r.charges) {
        if let Some(e) = out.iter_mut().find(|e| e.id == c.event) {
            e.energy_kwh += c.energy_kwh;
        }
    }
    out.sort_by_key(|e| e.id);
    out
}

/// `events.csv`: every protective action, limit reached and blackout: time, kind, what,
/// why, the frequency it acted at and the energy it cost (unserved load or PV lost,
/// over all the intervals it lasted).
pub fn events_csv(records: &[IntervalRecord]) -> String {
    let mut o = String::from("id,time,interval,kind,what,why,f_hz,energy_kwh\n");
    for e in events(records) {
        let _ = writeln!(
            o,
            "{},{},{},{},{},{},{:.4},{:.3}",
            e.id,
            csv_text(&e.time),
            e.interval,
            e.kind.name(),
            csv_text(&e.what),
            csv_text(&e.why),
            e.f_hz,
            e.energy_kwh
        );
    }
    o
}

/// What a summary is made of besides the records.
#[derive(Debug, Clone)]
pub struct SummaryInputs<'a> {
    /// Scenario name.
    pub scenario: &'a str,
    /// The day-ahead plan.
    pub da: &'a DayAhead,
    /// Dispatch interval, s.
    pub interval_s: f64,
    /// Plant step, s.
    pub plant_step_s: f64,
    /// EMT window, s.
    pub emt_window_s: f64,
    /// Per-phase rating, kVA.
    pub s_phase_kva: f64,
    /// The inverter's continuous current limit, pu of its rated current.
    pub i_continuous_pu: f64,
    /// Profiles by role.
    pub profiles: BTreeMap<String, String>,
    /// Wall time of this invocation, s.
    pub wall_s: f64,
    /// Timing.
    pub timing: Timing,
}

/// One limit the plant held the day to.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantLimit {
    /// What (`vuf`, `voltage_min`, `voltage_max`, `loading`, `soc_min`, `soc_max`).
    pub limit: String,
    /// The limit, in `unit` (loading: the inverter's continuous current; above it within
    /// the short-time allowance is an `overload` event, beyond it a violation).
    pub limit_value: f64,
    /// The worst step's value, in `unit`.
    pub worst: f64,
    /// Unit.
    pub unit: String,
    /// Where (node `bus.node`, `PCC`, `BESS inverter`, `battery`).
    pub location: String,
    /// The worst step's start (local ISO 8601).
    pub time: String,
    /// Limit minus worst, signed so that a negative margin is beyond the limit.
    pub margin: f64,
    /// Violations of this limit (plant steps and EMT windows).
    pub violations: usize,
}

/// The plant's limits over the day from the steps (energised steps only).
fn plant_limits(records: &[IntervalRecord], x: &SummaryInputs<'_>) -> Vec<PlantLimit> {
    let lim = |name: &str, fallback: f64| {
        x.da.confirmation
            .checks
            .iter()
            .find(|c| c.limit == name)
            .map_or(fallback, |c| c.limit_value)
    };
    let b = &x.da.problem.bess;
    let steps: Vec<&crate::verify::StepRecord> = records
        .iter()
        .flat_map(|r| &r.steps)
        .filter(|s| s.dark_s < x.plant_step_s)
        .collect();
    // Violations of a kind, against one of its limits when given.
    let count = |kind: ViolationKind, limit: Option<f64>| {
        records
            .iter()
            .flat_map(|r| &r.violations)
            .filter(|v| v.kind == kind && limit.is_none_or(|l| (v.limit - l).abs() < 1e-9))
            .count()
    };
    type Get<'a> = &'a dyn Fn(&crate::verify::StepRecord) -> (f64, String);
    let worst = |f: Get<'_>, max: bool| {
        steps
            .iter()
            .map(|s| {
                let (v, at) = f(s);
                (v, at, s.time.clone())
            })
            .fold(None::<(f64, String, String)>, |a, b| match a {
                Some(a) if (max && a.0 >= b.0) || (!max && a.0 <= b.0) => Some(a),
                _ => Some(b),
            })
            .unwrap_or((f64::NAN, String::new(), String::new()))
    };
    let mut out = Vec::new();
    let mut add = |limit: &str,
                   value: f64,
                   unit: &str,
                   (w, at, time): (f64, String, String),
                   upper: bool,
                   n: usize| {
        out.push(PlantLimit {
            limit: limit.into(),
            limit_value: value,
            worst: w,
            unit: unit.into(),
            location: at,
            time,
            margin: if upper { value - w } else { w - value },
            violations: n,
        })
    };
    let (v_lo, v_hi) = (lim("voltage_min", 0.95), lim("voltage_max", 1.05));
    add(
        "vuf",
        x.da.vuf_limit_pct,
        "%",
        worst(&|s| (s.vuf_pct, "PCC".into()), true),
        true,
        count(ViolationKind::Vuf, None),
    );
    add(
        "voltage_min",
        v_lo,
        "pu",
        worst(&|s| (s.v_min_pu, s.v_min_node.clone()), false),
        false,
        count(ViolationKind::Voltage, Some(v_lo)),
    );
    add(
        "voltage_max",
        v_hi,
        "pu",
        worst(&|s| (s.v_max_pu, s.v_max_node.clone()), true),
        true,
        count(ViolationKind::Voltage, Some(v_hi)),
    );
    add(
        "loading",
        x.i_continuous_pu,
        "pu",
        worst(&|s| (s.i_max_pu, "BESS inverter".into()), true),
        true,
        count(ViolationKind::Loading, None),
    );
    add(
        "soc_min",
        b.soc_min_pct,
        "%",
        worst(&|s| (s.soc_pct, "battery".into()), false),
        false,
        count(ViolationKind::Soc, Some(b.soc_min_pct)),
    );
    add(
        "soc_max",
        b.soc_max_pct,
        "%",
        worst(&|s| (s.soc_pct, "battery".into()), true),
        true,
        count(ViolationKind::Soc, Some(b.soc_max_pct)),
    );
    out
}

/// The summary of a closed-loop day.
pub fn summarize(records: &[IntervalRecord], x: &SummaryInputs<'_>) -> Summary {
    let e = energy(records, x.plant_step_s);
    let steps = || records.iter().flat_map(|r| &r.steps);
    let mut by_kind: BTreeMap<String, usize> = ViolationKind::ALL
        .iter()
        .map(|k| (k.name().to_string(), 0))
        .collect();
    for v in records.iter().flat_map(|r| &r.violations) {
        *by_kind.entry(v.kind.name().to_string()).or_default() += 1;
    }
    let fold = |f: &dyn Fn(&IntervalRecord) -> f64, max: bool| {
        records.iter().map(f).fold(
            if max {
                f64::NEG_INFINITY
            } else {
                f64::INFINITY
            },
            |a, b| if max { a.max(b) } else { a.min(b) },
        )
    };
    let da = x.da;
    let b = &da.problem.bess;
    let last = records.last();
    let mut soc_err = 0.0f64;
    let mut p_err = 0.0f64;
    for r in records {
        soc_err =
            soc_err.max((100.0 * r.measured.soc_kwh / b.e_kwh - r.dispatch.plan_soc_end_pct).abs());
        for k in 0..3 {
            p_err = p_err.max((r.measured.p_mean_kw[k] - r.dispatch.predicted_p_kw[k]).abs());
        }
    }
    let s = last.and_then(|r| r.state.clone());
    let evs = events(records);
    let count = |k: EventKind| evs.iter().filter(|e| e.kind == k).count();
    let mut ev_by_kind: BTreeMap<String, usize> = BTreeMap::new();
    for e in &evs {
        *ev_by_kind.entry(e.kind.name().to_string()).or_default() += 1;
    }
    Summary {
        schema_version: SUMMARY_SCHEMA_VERSION,
        scenario: x.scenario.to_string(),
        limit: format!("{:?}", da.limit).to_lowercase(),
        puf_limit: da.puf_limit,
        vuf_limit_pct: da.vuf_limit_pct,
        interval_s: x.interval_s,
        plant_step_s: x.plant_step_s,
        emt_window_s: x.emt_window_s,
        profiles: x.profiles.clone(),
        intervals: records.len(),
        steps: steps().count(),
        emt_windows: records.iter().filter(|r| r.emt.is_some()).count(),
        violations: records.iter().map(|r| r.violations.len()).sum(),
        violations_by_kind: by_kind,
        violation_intervals: records.iter().filter(|r| !r.violations.is_empty()).count(),
        max_vuf_pct: fold(&|r| r.measured.vuf_max_pct, true),
        max_puf: steps().map(|s| s.puf).fold(0.0, f64::max),
        v_min_pu: fold(&|r| interval_v(r).0, false),
        v_max_pu: fold(&|r| interval_v(r).1, true),
        f_min_hz: fold(&|r| interval_f(r).0, false),
        f_max_hz: fold(&|r| interval_f(r).1, true),
        max_loading: fold(&|r| r.measured.s_max_kva, true) / x.s_phase_kva,
        demand_kwh: e.demand_kwh,
        served_kwh: e.served_kwh,
        shed_kwh: e.shed_kwh,
        pv_avail_kwh: e.pv_avail_kwh,
        pv_used_kwh: e.pv_used_kwh,
        curtailed_kwh: e.curtailed_kwh,
        unplanned_shed_kwh: e.unplanned_shed_kwh,
        unplanned_curtail_kwh: e.unplanned_curtail_kwh,
        blackout_kwh: e.blackout_kwh,
        blackouts: count(EventKind::Blackout),
        ufls_trips: count(EventKind::UflsTrip),
        events_by_kind: ev_by_kind,
        i_max_pu: steps().map(|s| s.i_max_pu).fold(0.0, f64::max),
        soc_start_pct: b.soc_initial_pct,
        soc_end_pct: last.map_or(b.soc_initial_pct, |r| 100.0 * r.measured.soc_kwh / b.e_kwh),
        soc_min_pct: fold(&|r| r.measured.soc_min_pct, false),
        soc_max_pct: fold(&|r| r.measured.soc_max_pct, true),
        soc_plan_error_max_pct: soc_err,
        p_prediction_error_max_kw: p_err,
        solves: records.iter().map(|r| r.dispatch.solves).sum(),
        plans_with_slack: records
            .iter()
            .filter(|r| r.dispatch.status == crate::problem::PlanStatus::WithSlack)
            .count(),
        limits: plant_limits(records, x),
        final_margins: s.map_or([1.0, 1.0, 0.0, 0.0], |s| {
            [
                s.unbalance_scale,
                s.rating_scale,
                s.soc_margin_pct[0],
                s.soc_margin_pct[1],
            ]
        }),
        day_ahead: DayAheadFigures {
            served_kwh: da.plan.totals.served_kwh,
            shed_kwh: da.plan.totals.shed_kwh,
            curtailed_kwh: da.plan.totals.curtailed_kwh,
            max_vuf_pct: da.plant.iter().map(|p| p.vuf_pct).fold(0.0, f64::max),
            soc_end_pct: da.plan.soc_pct.last().copied().unwrap_or(f64::NAN),
        },
        wall_s: x.wall_s,
        timing: x.timing,
    }
}

/// Lowest and highest node voltage of an interval (steps and EMT window at the PCC), pu.
fn interval_v(r: &IntervalRecord) -> (f64, f64) {
    let mut lo = r
        .steps
        .iter()
        .map(|s| s.v_min_pu)
        .fold(f64::INFINITY, f64::min);
    let mut hi = r
        .steps
        .iter()
        .map(|s| s.v_max_pu)
        .fold(f64::NEG_INFINITY, f64::max);
    if let Some(e) = &r.emt {
        lo = lo.min(e.v_pcc_min_pu);
        hi = hi.max(e.v_pcc_max_pu);
    }
    (lo, hi)
}

/// Lowest and highest frequency of an interval, Hz.
fn interval_f(r: &IntervalRecord) -> (f64, f64) {
    // Dark steps have no frequency.
    let lit = || r.steps.iter().filter(|s| s.dark_s < s_len(r));
    let mut lo = lit().map(|s| s.f_min_hz).fold(f64::INFINITY, f64::min);
    let mut hi = lit().map(|s| s.f_max_hz).fold(f64::NEG_INFINITY, f64::max);
    if let Some(e) = &r.emt {
        lo = lo.min(e.f_min_hz);
        hi = hi.max(e.f_max_hz);
    }
    (lo, hi)
}

/// A plant step's length in an interval, s (from the step times; 0 if one step).
fn s_len(r: &IntervalRecord) -> f64 {
    match (r.steps.first(), r.steps.get(1)) {
        (Some(a), Some(b)) => {
            let t = |x: &str| chrono::NaiveDateTime::parse_from_str(x, "%Y-%m-%dT%H:%M:%S");
            match (t(&a.time), t(&b.time)) {
                (Ok(a), Ok(b)) => (b - a).num_milliseconds() as f64 / 1e3,
                _ => f64::INFINITY,
            }
        }
        _ => f64::INFINITY,
    }
}

/// `summary.json` text.
pub fn summary_json(s: &Summary) -> String {
    let mut t = serde_json::to_string_pretty(s).expect("plain data serialises");
    t.push('\n');
    t
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `intervals.csv` (module doc).
pub fn intervals_csv(records: &[IntervalRecord], group_names: &[String], e_kwh: f64) -> String {
    let mut o = String::from(
        "time,interval,shed_a_kw,shed_b_kw,shed_c_kw,curtail_kw,pv_avail_kw,pv_setpoint_kw",
    );
    for g in group_names {
        let _ = write!(o, ",shed_{g}");
    }
    o.push_str(",plan_p_a_kw,plan_p_b_kw,plan_p_c_kw,plan_soc_pct,soc_target_pct,puf_limit,status,solves,pred_p_a_kw,pred_p_b_kw,pred_p_c_kw,pred_vuf_pct,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar,puf_max,vuf_max_pct,v_min_pu,v_max_pu,f_min_hz,f_max_hz,soc_pct,violations,violation_kinds\n");
    for r in records {
        let d = &r.dispatch;
        let _ = write!(
            o,
            "{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
            r.time,
            r.interval,
            d.shed_kw[0],
            d.shed_kw[1],
            d.shed_kw[2],
            d.curtail_kw,
            d.pv_avail_kw,
            d.pv_setpoint_kw
        );
        for x in &d.shed_fraction {
            let _ = write!(o, ",{x:.4}");
        }
        let (vlo, vhi) = interval_v(r);
        let (flo, fhi) = interval_f(r);
        let mut kinds: Vec<&str> = r.violations.iter().map(|v| v.kind.name()).collect();
        kinds.sort_unstable();
        kinds.dedup();
        let m = &r.measured;
        let _ = writeln!(
            o,
            ",{:.3},{:.3},{:.3},{:.4},{},{},{:?},{},{:.3},{:.3},{:.3},{:.4},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.5},{:.5},{:.4},{:.4},{:.4},{},{}",
            d.plan_p_kw[0],
            d.plan_p_kw[1],
            d.plan_p_kw[2],
            d.plan_soc_end_pct,
            d.soc_target_pct.map(|x| format!("{x:.4}")).unwrap_or_default(),
            d.puf_limit.map(|x| format!("{x:.4}")).unwrap_or_default(),
            d.status,
            d.solves,
            d.predicted_p_kw[0],
            d.predicted_p_kw[1],
            d.predicted_p_kw[2],
            d.predicted.vuf_pct,
            m.p_mean_kw[0],
            m.p_mean_kw[1],
            m.p_mean_kw[2],
            m.q_mean_kvar[0],
            m.q_mean_kvar[1],
            m.q_mean_kvar[2],
            r.steps.iter().map(|s| s.puf).fold(0.0, f64::max),
            m.vuf_max_pct,
            vlo,
            vhi,
            flo,
            fhi,
            100.0 * m.soc_kwh / e_kwh,
            r.violations.len(),
            kinds.join(";")
        );
    }
    o
}

/// `steps.csv`: one row per plant step.
pub fn steps_csv(records: &[IntervalRecord]) -> String {
    let mut o = String::from("time,interval,demand_kw,served_kw,pv_avail_kw,pv_kw,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar,puf,vuf_pct,vuf_iec_pct,v_pcc_a_pu,v_pcc_b_pu,v_pcc_c_pu,v_min_pu,v_min_node,v_max_pu,v_max_node,f_hz,soc_pct,f_min_hz,f_max_hz,i_max_pu,emf_scale,unplanned_shed_kw,unplanned_curtail_kw,blackout_kw,dark_s\n");
    for r in records {
        for s in &r.steps {
            let _ = writeln!(
                o,
                "{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{},{:.5},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3},{:.3},{:.3},{:.1}",
                s.time,
                r.interval,
                s.demand_kw,
                s.served_kw,
                s.pv_avail_kw,
                s.pv_kw,
                s.p_kw[0],
                s.p_kw[1],
                s.p_kw[2],
                s.q_kvar[0],
                s.q_kvar[1],
                s.q_kvar[2],
                s.puf,
                s.vuf_pct,
                s.vuf_iec_pct,
                s.v_pcc_pu[0],
                s.v_pcc_pu[1],
                s.v_pcc_pu[2],
                s.v_min_pu,
                s.v_min_node,
                s.v_max_pu,
                s.v_max_node,
                s.f_hz,
                s.soc_pct,
                s.f_min_hz,
                s.f_max_hz,
                s.i_max_pu,
                s.emf_scale,
                s.unplanned_shed_kw,
                s.unplanned_curtail_kw,
                s.blackout_kw,
                s.dark_s
            );
        }
    }
    o
}

/// `violations.csv`: every violation with its time, kind, value, limit and cause.
pub fn violations_csv(records: &[IntervalRecord]) -> String {
    let mut o = String::from("time,interval,kind,value,limit,unit,cause\n");
    for v in records.iter().flat_map(|r| &r.violations) {
        let _ = writeln!(
            o,
            "{},{},{},{:.5},{:.5},{},{}",
            v.time,
            v.interval,
            v.kind.name(),
            v.value,
            v.limit,
            v.unit,
            csv_text(&v.cause)
        );
    }
    o
}

/// Hours since midnight of an ISO 8601 local time.
fn hours(t: &str) -> f64 {
    chrono::NaiveDateTime::parse_from_str(t, "%Y-%m-%dT%H:%M:%S")
        .map(|d| {
            use chrono::Timelike;
            d.hour() as f64 + d.minute() as f64 / 60.0 + d.second() as f64 / 3600.0
        })
        .unwrap_or(f64::NAN)
}

mod html;
pub use html::{fig6_charts, fig6_svg, report_html, Episode, LimitRow};
