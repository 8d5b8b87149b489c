//! `report.html` in an operator's order, and the paper's Fig. 6 (`fig6.svg`).
//!
//! 1. **Verdict**: every limit with its worst value, when, where and margin; the
//!    protection's unplanned actions and blackouts (`events.csv`); the violations
//!    grouped into episodes with a cause in words drawn from the loop's own records
//!    (forecast against actual PV and demand, the plan's set points and its prediction).
//! 2. **What was done**: shedding per group (stacked), curtailment, the BESS set points.
//! 3. **Why**: the constraint that bound each real-time interval, read off the interval's
//!    plan against its limits (the real-time records carry no multipliers), above the
//!    day-ahead plan's binding constraints with their shadow prices (the solver's duals).
//! 4. **The plant's limits over time**: node voltage (ANSI C84.1 range A and B), VUF,
//!    loading, SOC (planning limits and BMS cutoffs), frequency.
//! 5. **The paper's Fig. 6 panels**.
//!
//! One self-contained file: inline CSS and SVG, no script, no external resource.

use super::{events, hours, interval_f, Summary};
use crate::day_ahead::DayAhead;
use crate::hardware::EventKind;
use crate::problem::ConstraintKind;
use crate::scenario::Scenario;
use crate::svg::{self, Chart, Series, TimelineRow, DASHES, PALETTE};
use crate::verify::{IntervalRecord, StepRecord, ViolationKind};
use std::fmt::Write;

/// ANSI C84.1 range A (service voltage), pu of nominal.
pub const ANSI_A_PU: (f64, f64) = (0.95, 1.05);

const X_LABEL: &str = "time of day (h)";
const PHASES: [char; 3] = ['a', 'b', 'c'];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `HH:MM` of an ISO 8601 local time (or the text as it is).
fn hm(t: &str) -> &str {
    t.get(11..16).unwrap_or(t)
}

/// A bound as a person writes it: up to four decimals, trailing zeros dropped.
fn num(x: f64) -> String {
    let t = format!("{x:.4}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" {
        "0".into()
    } else {
        t.into()
    }
}

/// One limit of the verdict table.
#[derive(Debug, Clone, PartialEq)]
pub struct LimitRow {
    /// What is limited.
    pub name: String,
    /// The limit, with its unit.
    pub limit: String,
    /// The worst value over the day.
    pub worst: f64,
    /// Its unit.
    pub unit: &'static str,
    /// When (plant step time).
    pub when: String,
    /// Where (node, phase, PCC).
    pub place: String,
    /// Distance from the worst value to the limit, in `unit`: negative = broken.
    pub margin: f64,
    /// Plant steps beyond the limit.
    pub steps_beyond: usize,
    /// Counted as a violation (false: a planning proxy shown for reference).
    pub counted: bool,
}

/// Consecutive violations of one kind and side (intervals at most one apart).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// `undervoltage`, `overvoltage`, `loading`, `vuf`, `soc low`, ...
    pub kind: String,
    /// First violation's time.
    pub start: String,
    /// Last violation's time.
    pub end: String,
    /// First and last interval.
    pub intervals: (usize, usize),
    /// Plant steps (and EMT windows) in violation.
    pub count: usize,
    /// Worst value.
    pub worst: f64,
    /// Its limit.
    pub limit: f64,
    /// Unit.
    pub unit: String,
    /// When the worst value was.
    pub worst_time: String,
    /// Where (node, phase).
    pub place: String,
    /// The cause, in words, from the loop's data.
    pub cause: String,
}

/// A violation as the episode grouping needs it.
#[derive(Debug, Clone)]
struct Item {
    side: &'static str,
    interval: usize,
    time: String,
    value: f64,
    limit: f64,
    unit: String,
    low: bool,
}

fn side(kind: ViolationKind, value: f64, limit: f64) -> (&'static str, bool) {
    let low = value < limit;
    let s = match (kind, low) {
        (ViolationKind::Voltage, true) => "undervoltage",
        (ViolationKind::Voltage, false) => "overvoltage",
        (ViolationKind::Soc, true) => "SOC below its planning limit",
        (ViolationKind::Soc, false) => "SOC above its planning limit",
        (ViolationKind::Frequency, true) => "underfrequency",
        (ViolationKind::Frequency, false) => "overfrequency",
        (ViolationKind::Loading, _) => "BESS overload",
        (ViolationKind::Vuf, _) => "VUF above its limit",
    };
    (s, low)
}

/// Groups violations (in time order) into episodes: one kind and side, intervals at most
/// one apart. Returns (side, first item, last item, worst item index) per episode.
fn group(items: &[Item]) -> Vec<(usize, usize, usize)> {
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| {
        items[a]
            .side
            .cmp(items[b].side)
            .then(items[a].interval.cmp(&items[b].interval))
            .then(items[a].time.cmp(&items[b].time))
    });
    let mut out: Vec<(usize, usize, usize)> = Vec::new();
    for &i in &order {
        let it = &items[i];
        match out.last_mut() {
            Some((_, last, worst))
                if items[*last].side == it.side && it.interval <= items[*last].interval + 1 =>
            {
                *last = i;
                let w = &items[*worst];
                if (it.low && it.value < w.value) || (!it.low && it.value > w.value) {
                    *worst = i;
                }
            }
            _ => out.push((i, i, i)),
        }
    }
    out
}

/// What the day-ahead forecast said for interval `t`: demand (kW, all groups) and PV
/// available (kW).
fn forecast(da: &DayAhead, t: usize) -> Option<(f64, f64)> {
    let pr = &da.problem;
    let pv = *pr.pv_avail_kw.get(t)?;
    let demand = pr
        .groups
        .iter()
        .map(|g| g.p_kw.get(t).map_or(0.0, |p| p.iter().sum::<f64>()))
        .sum();
    Some((demand, pv))
}

/// Actual interval means: demand (kW, from the steps) and PV available (kW).
fn actual(r: &IntervalRecord) -> (f64, f64) {
    let n = r.steps.len().max(1) as f64;
    (
        r.steps.iter().map(|s| s.demand_kw).sum::<f64>() / n,
        r.dispatch.pv_avail_kw,
    )
}

/// The run-up to interval `t`: the earliest interval from which every interval up to `t`
/// had PV at least 10 % below its forecast (or demand 10 % above), with the shortfall.
fn run_up(records: &[IntervalRecord], da: &DayAhead, t: usize, pv: bool) -> Option<(String, f64)> {
    let pos = records.iter().position(|r| r.interval == t)?;
    let off = |r: &IntervalRecord| -> Option<(f64, f64)> {
        let (fd, fp) = forecast(da, r.interval)?;
        let (ad, ap) = actual(r);
        if pv {
            (fp > 1.0 && ap < 0.9 * fp).then_some((ap, fp))
        } else {
            (fd > 1.0 && ad > 1.1 * fd).then_some((ad, fd))
        }
    };
    let mut first = None;
    let (mut a_sum, mut f_sum) = (0.0, 0.0);
    for r in records[..=pos].iter().rev() {
        match off(r) {
            Some((a, f)) => {
                first = Some(r);
                a_sum += a;
                f_sum += f;
            }
            None => break,
        }
    }
    let r = first?;
    Some((hm(&r.time).to_string(), 100.0 * (a_sum / f_sum - 1.0)))
}

fn step_at<'a>(
    records: &'a [IntervalRecord],
    interval: usize,
    time: &str,
) -> Option<&'a StepRecord> {
    let r = records.iter().find(|r| r.interval == interval)?;
    r.steps
        .iter()
        .find(|s| s.time == time)
        .or_else(|| r.steps.last())
}

/// The worst-loaded phase of a step: (phase index, |S| kVA).
fn worst_phase(s: &StepRecord) -> (usize, f64) {
    (0..3)
        .map(|k| (k, s.p_kw[k].hypot(s.q_kvar[k])))
        .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a })
}

/// The episodes of the day, each with its cause in words.
pub fn episodes(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> Vec<Episode> {
    let mut items = Vec::new();
    let mut kinds = Vec::new();
    for v in records.iter().flat_map(|r| &r.violations) {
        let (s, low) = side(v.kind, v.value, v.limit);
        items.push(Item {
            side: s,
            interval: v.interval,
            time: v.time.clone(),
            value: v.value,
            limit: v.limit,
            unit: v.unit.clone(),
            low,
        });
        kinds.push(v.kind);
    }
    let mut out = Vec::new();
    for (a, b, w) in group(&items) {
        let worst = &items[w];
        let kind = kinds[w];
        let count = items
            .iter()
            .filter(|i| {
                i.side == worst.side
                    && i.interval >= items[a].interval
                    && i.interval <= items[b].interval
            })
            .count();
        let r = records.iter().find(|r| r.interval == worst.interval);
        let st = step_at(records, worst.interval, &worst.time);
        let (place, cause) = match (r, st) {
            (Some(r), Some(st)) => cause(kind, worst, r, st, records, da, sc),
            _ => (String::new(), String::new()),
        };
        out.push(Episode {
            kind: worst.side.to_string(),
            start: items[a].time.clone(),
            end: items[b].time.clone(),
            intervals: (items[a].interval, items[b].interval),
            count,
            worst: worst.value,
            limit: worst.limit,
            unit: worst.unit.clone(),
            worst_time: worst.time.clone(),
            place,
            cause,
        });
    }
    out.sort_by(|x, y| x.start.cmp(&y.start).then(x.kind.cmp(&y.kind)));
    out
}

/// Where and why, from the records: the worst step, the interval's plan and prediction,
/// the forecast against the actual inputs.
fn cause(
    kind: ViolationKind,
    it: &Item,
    r: &IntervalRecord,
    st: &StepRecord,
    records: &[IntervalRecord],
    da: &DayAhead,
    sc: &Scenario,
) -> (String, String) {
    let d = &r.dispatch;
    let shed: f64 = d.shed_kw.iter().sum();
    let fc = forecast(da, r.interval);
    let (ad, ap) = actual(r);
    let vs_forecast = |a: f64, f: Option<f64>, what: &str| match f {
        Some(f) if f > 1.0 && ((a / f) - 1.0).abs() >= 0.05 => {
            format!(
                ", {what} {:+.0} % against the forecast",
                100.0 * (a / f - 1.0)
            )
        }
        _ => String::new(),
    };
    match kind {
        ViolationKind::Voltage => {
            let low = it.low;
            let node = if low { &st.v_min_node } else { &st.v_max_node };
            let pred = if low {
                d.predicted.v_min_pu
            } else {
                d.predicted.v_max_pu
            };
            let place = format!("node {node}");
            // The scheduler knew (its model predicted it) but does not plan node voltages.
            let not_planned = if sc.ems.voltage_in_plan {
                ""
            } else {
                " (node voltages are not in the plan: ems.voltage_in_plan = false)"
            };
            let c = if low {
                format!(
                    "far-end undervoltage at node {node}: {:.0} kW served, {shed:.0} kW shed, PV {:.0} kW{}; BESS voltage set point {:.3} pu, PCC {:.3}..{:.3} pu; the plan's model predicted {pred:.4} pu",
                    st.served_kw,
                    st.pv_kw,
                    vs_forecast(ad, fc.map(|f| f.0), "demand"),
                    d.v_setpoint_pu,
                    st.v_pcc_pu.iter().copied().fold(f64::INFINITY, f64::min),
                    st.v_pcc_pu.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                ) + not_planned
            } else {
                format!(
                    "overvoltage at node {node}: PV {:.0} kW against {:.0} kW served{}; BESS voltage set point {:.3} pu; the plan's model predicted {pred:.4} pu",
                    st.pv_kw,
                    st.served_kw,
                    vs_forecast(ap, fc.map(|f| f.1), "PV"),
                    d.v_setpoint_pu
                ) + not_planned
            };
            (place, c)
        }
        ViolationKind::Loading => {
            let (k, s) = worst_phase(st);
            let rating = sc.bess.rating_kva / 3.0;
            (
                format!("BESS phase {}", PHASES[k]),
                format!(
                    "BESS phase {} at {s:.0} kVA ({:.0} kW, {:.0} kvar) over its {rating:.0} kVA: the plan set {:.0} kW on it for the interval's means; at this step PV {:.0} kW (interval mean {:.0} kW), demand {:.0} kW (mean {ad:.0} kW){}",
                    PHASES[k],
                    st.p_kw[k],
                    st.q_kvar[k],
                    d.plan_p_kw[k],
                    st.pv_avail_kw,
                    d.pv_avail_kw,
                    st.demand_kw,
                    vs_forecast(ap, fc.map(|f| f.1), "interval PV"),
                ),
            )
        }
        ViolationKind::Soc => {
            let b = &sc.bess;
            let c = if it.low {
                let why = run_up(records, da, r.interval, true)
                    .map(|(t, p)| format!(" after PV {:.0} % below forecast since {t}", -p))
                    .or_else(|| {
                        run_up(records, da, r.interval, false)
                            .map(|(t, p)| format!(" after demand {p:.0} % above forecast since {t}"))
                    })
                    .unwrap_or_default();
                format!(
                    "battery at {:.1} % (planning limit {} %, BMS cutoff {} %){why}; {:.0} kW served, {shed:.0} kW shed",
                    st.soc_pct, b.soc_min_pct, b.soc_cutoff_low_pct, st.served_kw
                )
            } else {
                format!(
                    "battery at {:.1} % (planning limit {} %, BMS cutoff {} %) with PV {:.0} kW against {:.0} kW served, {:.0} kW curtailed{}",
                    st.soc_pct,
                    b.soc_max_pct,
                    b.soc_cutoff_high_pct,
                    st.pv_kw,
                    st.served_kw,
                    d.curtail_kw,
                    vs_forecast(ap, fc.map(|f| f.1), "PV")
                )
            };
            ("BESS".into(), c)
        }
        ViolationKind::Vuf => (
            "PCC".into(),
            format!(
                "VUF {:.2} % with BESS phase powers {:.0} / {:.0} / {:.0} kW (PUF {:.3}{}); the plan's model predicted {:.2} %",
                it.value,
                st.p_kw[0],
                st.p_kw[1],
                st.p_kw[2],
                st.puf,
                d.puf_limit
                    .map(|l| format!(", limit {l:.3}"))
                    .unwrap_or_default(),
                d.predicted.vuf_pct
            ),
        ),
        ViolationKind::Frequency => {
            let evs: Vec<String> = r
                .events
                .iter()
                .map(|e| format!("{} ({})", e.kind.name(), e.what))
                .collect();
            (
                "island".into(),
                format!(
                    "frequency {:.3} Hz; protection in the interval: {}",
                    it.value,
                    if evs.is_empty() {
                        "none".to_string()
                    } else {
                        evs.join(", ")
                    }
                ),
            )
        }
    }
}

/// The verdict table: every limit with its worst value, when, where and margin.
pub fn limit_rows(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> Vec<LimitRow> {
    let steps: Vec<&StepRecord> = records.iter().flat_map(|r| &r.steps).collect();
    let e = &sc.ems;
    let b = &sc.bess;
    let mut rows = Vec::new();
    let arg = |f: &dyn Fn(&StepRecord) -> f64, max: bool| -> Option<&StepRecord> {
        steps.iter().copied().filter(|s| f(s).is_finite()).fold(
            None,
            |best: Option<&StepRecord>, s| match best {
                Some(x) if (max && f(x) >= f(s)) || (!max && f(x) <= f(s)) => Some(x),
                _ => Some(s),
            },
        )
    };
    let mut push = |name: &str,
                    limit: f64,
                    unit: &'static str,
                    f: &dyn Fn(&StepRecord) -> f64,
                    max: bool,
                    place: &dyn Fn(&StepRecord) -> String,
                    counted: bool| {
        let Some(s) = arg(f, max) else { return };
        let worst = f(s);
        let beyond = steps
            .iter()
            .filter(|x| {
                let v = f(x);
                if max {
                    v > limit
                } else {
                    v < limit
                }
            })
            .count();
        rows.push(LimitRow {
            name: name.into(),
            limit: format!("{} {}", if max { "<=" } else { ">=" }, num(limit)),
            worst,
            unit,
            when: s.time.clone(),
            place: place(s),
            margin: if max { limit - worst } else { worst - limit },
            steps_beyond: beyond,
            counted,
        });
    };
    push(
        "node voltage, lowest",
        e.v_min_pu,
        "pu",
        &|s| s.v_min_pu,
        false,
        &|s| format!("node {}", s.v_min_node),
        true,
    );
    push(
        "node voltage, highest",
        e.v_max_pu,
        "pu",
        &|s| s.v_max_pu,
        true,
        &|s| format!("node {}", s.v_max_node),
        true,
    );
    push(
        "PCC VUF",
        e.vuf_limit_pct,
        "%",
        &|s| s.vuf_pct,
        true,
        &|_| "PCC".into(),
        true,
    );
    push(
        "BESS loading per phase, |S|",
        b.rating_kva / 3.0,
        "kVA",
        &|s| s.s_max_kva,
        true,
        &|s| format!("phase {}", PHASES[worst_phase(s).0]),
        true,
    );
    push(
        "SOC, lowest (planning limit)",
        b.soc_min_pct,
        "%",
        &|s| s.soc_pct,
        false,
        &|_| "BESS".into(),
        true,
    );
    push(
        "SOC, highest (planning limit)",
        b.soc_max_pct,
        "%",
        &|s| s.soc_pct,
        true,
        &|_| "BESS".into(),
        true,
    );
    let lit = |s: &StepRecord| s.dark_s <= 0.0;
    push(
        "frequency, lowest",
        e.f_min_hz,
        "Hz",
        &|s| if lit(s) { s.f_min_hz } else { f64::NAN },
        false,
        &|_| "island".into(),
        true,
    );
    push(
        "frequency, highest",
        e.f_max_hz,
        "Hz",
        &|s| if lit(s) { s.f_max_hz } else { f64::NAN },
        true,
        &|_| "island".into(),
        true,
    );
    if let Some(l) = da.puf_limit {
        push(
            "PUF of the BESS powers (the plan's proxy for VUF)",
            l,
            "",
            &|s| s.puf,
            true,
            &|_| "BESS".into(),
            false,
        );
    }
    push(
        "inverter current (continuous rating)",
        1.0,
        "pu",
        &|s| s.i_max_pu,
        true,
        &|_| "inverter".into(),
        false,
    );
    rows
}

/// The constraints the real-time plan of one interval sits on, read off the plan against
/// the limits it was made under (the margins in force are those after the previous
/// interval).
fn binding_rt(
    r: &IntervalRecord,
    prev: Option<&IntervalRecord>,
    sc: &Scenario,
) -> Vec<(&'static str, String)> {
    let d = &r.dispatch;
    let b = &sc.bess;
    let (rating_scale, margins) = prev
        .and_then(|p| p.state.as_ref())
        .map_or((1.0, [0.0, 0.0]), |s| (s.rating_scale, s.soc_margin_pct));
    let mut out = Vec::new();
    let lim = b.rating_kva / 3.0 * rating_scale;
    for k in 0..3 {
        let s = d.plan_p_kw[k].hypot(d.plan_q_kvar[k]);
        if s >= 0.995 * lim {
            out.push((
                "rating",
                format!("phase {} at {s:.0} of {lim:.0} kVA", PHASES[k]),
            ));
            break;
        }
    }
    if let Some(l) = d.puf_limit {
        let p = d.plan_p_kw;
        let avg = (p[0] + p[1] + p[2]) / 3.0;
        let puf = p.iter().map(|x| (x - avg).abs()).fold(0.0, f64::max) / (b.rating_kva / 3.0);
        if l > 0.0 && puf >= 0.99 * l {
            out.push(("PUF", format!("PUF {puf:.3} at its limit {l:.3}")));
        }
    }
    if sc.ems.vuf_limit_pct > 0.0 && d.predicted.vuf_pct >= 0.98 * sc.ems.vuf_limit_pct {
        out.push((
            "VUF",
            format!(
                "predicted VUF {:.2} % at its limit {} %",
                d.predicted.vuf_pct, sc.ems.vuf_limit_pct
            ),
        ));
    }
    let lo = b.soc_min_pct + margins[0];
    let hi = b.soc_max_pct - margins[1];
    if d.plan_soc_end_pct <= lo + 0.1 {
        out.push((
            "SOC min",
            format!("plan ends at {:.2} % (bound {lo:.2} %)", d.plan_soc_end_pct),
        ));
    }
    if d.plan_soc_end_pct >= hi - 0.1 {
        out.push((
            "SOC max",
            format!("plan ends at {:.2} % (bound {hi:.2} %)", d.plan_soc_end_pct),
        ));
    }
    // No hard limit within the interval, yet the plan sheds or curtails: what it trades
    // against is the energy at its horizon's end, a soft target at its price per kWh
    // (the record's own) or, when the horizon reaches the window's end, the end SOC.
    let shed: f64 = d.shed_kw.iter().sum();
    if out.is_empty() && (shed > 0.5 || d.curtail_kw > 0.5) {
        let what = match (d.soc_target_pct, d.soc_target_per_kwh) {
            (Some(t), Some(price)) => {
                format!("target {t:.1} % at the horizon's end, {price:.3} per kWh short")
            }
            _ => format!(
                "the window's end SOC (at least {:.1} %)",
                sc.ems.terminal_soc_pct.unwrap_or(lo).max(lo)
            ),
        };
        out.push((
            "SOC at horizon end",
            format!(
                "{what}; shed {shed:.0} kW, curtailed {:.0} kW",
                d.curtail_kw
            ),
        ));
    }
    if sc.ems.voltage_in_plan {
        if d.predicted.v_min_pu <= sc.ems.v_min_pu + 0.002 {
            out.push((
                "node voltage",
                format!("predicted {:.4} pu", d.predicted.v_min_pu),
            ));
        } else if d.predicted.v_max_pu >= sc.ems.v_max_pu - 0.002 {
            out.push((
                "node voltage",
                format!("predicted {:.4} pu", d.predicted.v_max_pu),
            ));
        }
    }
    // The solver's own multipliers of the dispatched interval (records that carry them).
    for bnd in &d.binding {
        let Some(name) = da_row(bnd.constraint) else {
            continue;
        };
        let price = format!("shadow price {:.3}", bnd.max_dual);
        match out.iter_mut().find(|(n, _)| *n == name) {
            Some((_, detail)) => *detail = format!("{detail}; {price}"),
            None => out.push((name, price)),
        }
    }
    out
}

const RT_ROWS: [&str; 8] = [
    "rating",
    "reserve",
    "PUF",
    "VUF",
    "SOC min",
    "SOC max",
    "node voltage",
    "SOC at horizon end",
];

fn da_row(c: ConstraintKind) -> Option<&'static str> {
    Some(match c {
        ConstraintKind::Rating => "rating",
        ConstraintKind::Reserve => "reserve",
        ConstraintKind::Puf => "PUF",
        ConstraintKind::Sequence => "VUF",
        ConstraintKind::SocMin => "SOC min",
        ConstraintKind::SocMax => "SOC max",
        ConstraintKind::TerminalSoc => "terminal SOC",
        ConstraintKind::Voltage => "node voltage",
        _ => return None,
    })
}

/// Interval spans (start h, end h) of the records.
fn span(r: &IntervalRecord, interval_s: f64) -> (f64, f64) {
    let h = hours(&r.time);
    (h, h + interval_s / 3600.0)
}

/// Step-shaped points of one value per interval.
fn stepped(
    records: &[IntervalRecord],
    interval_s: f64,
    f: &dyn Fn(&IntervalRecord) -> f64,
) -> Vec<(f64, f64)> {
    let mut v = Vec::with_capacity(2 * records.len());
    for r in records {
        let (a, b) = span(r, interval_s);
        let y = f(r);
        v.push((a, y));
        v.push((b, y));
    }
    v
}

fn step_points(records: &[IntervalRecord], f: &dyn Fn(&StepRecord) -> f64) -> Vec<(f64, f64)> {
    records
        .iter()
        .flat_map(|r| &r.steps)
        .map(|s| (hours(&s.time), f(s)))
        .collect()
}

/// Shed per group per interval, kW: the dispatch's shed (sum of its phases, which the
/// records carry) shared among the groups in proportion to each group's shed fraction
/// times its forecast demand (the records carry fractions, not per-group kW).
fn shed_by_group(r: &IntervalRecord, da: &DayAhead) -> Vec<f64> {
    let total: f64 = r.dispatch.shed_kw.iter().sum();
    let w: Vec<f64> = r
        .dispatch
        .shed_fraction
        .iter()
        .enumerate()
        .map(|(g, f)| {
            let d = da
                .problem
                .groups
                .get(g)
                .and_then(|g| g.p_kw.get(r.interval));
            f * d.map_or(0.0, |p| p.iter().sum::<f64>())
        })
        .collect();
    let sum: f64 = w.iter().sum();
    if sum <= 1e-9 || !total.is_finite() {
        return vec![0.0; w.len()];
    }
    w.iter().map(|x| total * x / sum).collect()
}

/// The "what was done" charts: stacked shedding per group, curtailment, BESS set points.
pub fn done_charts(records: &[IntervalRecord], da: &DayAhead, interval_s: f64) -> Vec<Chart> {
    let mut shed = Chart::new(
        "Load shed per group (stacked, dispatch)",
        X_LABEL,
        "shed (kW)",
    );
    let n_groups = da.group_names.len();
    let by: Vec<Vec<f64>> = records.iter().map(|r| shed_by_group(r, da)).collect();
    // The groups that shed most get a colour of their own (largest at the bottom); the
    // rest share one grey layer, so that no two layers share a colour.
    let energy: Vec<f64> = (0..n_groups)
        .map(|g| by.iter().map(|v| v.get(g).copied().unwrap_or(0.0)).sum())
        .collect();
    let mut order: Vec<usize> = (0..n_groups).filter(|&g| energy[g] > 1e-6).collect();
    order.sort_by(|&a, &b| energy[b].total_cmp(&energy[a]).then(a.cmp(&b)));
    let own = PALETTE.len() - 1;
    let mut layers: Vec<(String, &str, Vec<usize>)> = order
        .iter()
        .take(own)
        .enumerate()
        .map(|(k, &g)| (da.group_names[g].clone(), PALETTE[k], vec![g]))
        .collect();
    if order.len() > own {
        let rest = order[own..].to_vec();
        layers.push((format!("{} other groups", rest.len()), "#9a9a9a", rest));
    }
    let pts = |v: &[f64]| -> Vec<(f64, f64)> {
        records
            .iter()
            .zip(v)
            .flat_map(|(r, y)| {
                let (a, b) = span(r, interval_s);
                [(a, *y), (b, *y)]
            })
            .collect()
    };
    let mut base = vec![0.0; records.len()];
    for (label, color, groups) in layers {
        let top: Vec<f64> = base
            .iter()
            .zip(&by)
            .map(|(b, v)| {
                b + groups
                    .iter()
                    .map(|&g| v.get(g).copied().unwrap_or(0.0))
                    .sum::<f64>()
            })
            .collect();
        shed.series
            .push(Series::band(&label, color, pts(&top), pts(&base)));
        base = top;
    }
    if shed.series.is_empty() {
        shed.series.push(Series::plain(
            "nothing shed",
            PALETTE[7],
            "",
            stepped(records, interval_s, &|_| 0.0),
        ));
    }
    let mut cur = Chart::new(
        "PV: available, set point and curtailed",
        X_LABEL,
        "power (kW)",
    );
    cur.series.push(Series::plain(
        "PV available (interval mean)",
        PALETTE[3],
        DASHES[1],
        stepped(records, interval_s, &|r| r.dispatch.pv_avail_kw),
    ));
    cur.series.push(Series::plain(
        "curtailed by the dispatch",
        PALETTE[1],
        "",
        stepped(records, interval_s, &|r| r.dispatch.curtail_kw),
    ));
    cur.series.push(Series::plain(
        "curtailed by protection",
        PALETTE[4],
        DASHES[2],
        step_points(records, &|s| s.unplanned_curtail_kw),
    ));
    let mut sp = Chart::new(
        "BESS active-power set points per phase (+ = discharging)",
        X_LABEL,
        "P (kW)",
    );
    sp.y_from_zero = false;
    for k in 0..3 {
        sp.series.push(Series::plain(
            &format!("set point, phase {}", PHASES[k]),
            PALETTE[k],
            DASHES[k],
            stepped(records, interval_s, &|r| r.dispatch.plan_p_kw[k]),
        ));
    }
    let mut vs = Chart::new("BESS voltage set point", X_LABEL, "V set point (pu)");
    vs.y_from_zero = false;
    vs.series.push(Series::plain(
        "voltage set point",
        PALETTE[0],
        "",
        stepped(records, interval_s, &|r| r.dispatch.v_setpoint_pu),
    ));
    vec![shed, cur, sp, vs]
}

/// The plant's limits over time.
pub fn limit_charts(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> Vec<Chart> {
    let e = &sc.ems;
    let b = &sc.bess;
    let mut v = Chart::new(
        "Lowest and highest node voltage (plant steps)",
        X_LABEL,
        "node voltage (pu)",
    );
    v.y_from_zero = false;
    v.range(
        e.v_alarm_min_pu,
        e.v_alarm_max_pu,
        &format!("ANSI B {}-{} pu", e.v_alarm_min_pu, e.v_alarm_max_pu),
        "#dde8f3",
    );
    v.range(ANSI_A_PU.0, ANSI_A_PU.1, "ANSI A 0.95-1.05 pu", "#b9d3ea");
    v.series.push(Series::plain(
        "lowest node",
        PALETTE[1],
        "",
        step_points(records, &|s| s.v_min_pu),
    ));
    v.series.push(Series::plain(
        "highest node",
        PALETTE[0],
        DASHES[1],
        step_points(records, &|s| s.v_max_pu),
    ));
    v.hline(e.v_min_pu, &format!("limit {} pu", e.v_min_pu));
    v.hline(e.v_max_pu, &format!("limit {} pu", e.v_max_pu));
    let steps: Vec<&StepRecord> = records.iter().flat_map(|r| &r.steps).collect();
    if let Some(s) = steps
        .iter()
        .min_by(|a, b| a.v_min_pu.total_cmp(&b.v_min_pu))
    {
        v.notes.push((
            hours(&s.time),
            s.v_min_pu,
            format!(
                "lowest {:.4} pu at node {}, {}",
                s.v_min_pu,
                s.v_min_node,
                hm(&s.time)
            ),
        ));
    }
    if let Some(s) = steps
        .iter()
        .max_by(|a, b| a.v_max_pu.total_cmp(&b.v_max_pu))
    {
        v.notes.push((
            hours(&s.time),
            s.v_max_pu,
            format!(
                "highest {:.4} pu at node {}, {}",
                s.v_max_pu,
                s.v_max_node,
                hm(&s.time)
            ),
        ));
    }
    let mut u = Chart::new(
        "PCC voltage unbalance (paper definition)",
        X_LABEL,
        "VUF (%)",
    );
    u.series.push(Series::plain(
        "VUF",
        PALETTE[0],
        "",
        step_points(records, &|s| s.vuf_pct),
    ));
    u.hline(e.vuf_limit_pct, &format!("VUF limit {} %", e.vuf_limit_pct));
    let mut l = Chart::new(
        "BESS loading, largest phase",
        X_LABEL,
        "|S| per phase (kVA)",
    );
    l.series.push(Series::plain(
        "largest phase |S|",
        PALETTE[0],
        "",
        step_points(records, &|s| s.s_max_kva),
    ));
    let rating = b.rating_kva / 3.0;
    l.hline(rating, &format!("rating {rating:.0} kVA per phase"));
    let mut s = soc_chart(records, da, sc);
    s.title = "State of charge with planning limits and BMS cutoffs".into();
    let mut f = Chart::new(
        "Frequency (lowest and highest in each step)",
        X_LABEL,
        "frequency (Hz)",
    );
    f.y_from_zero = false;
    f.series.push(Series::plain(
        "lowest",
        PALETTE[1],
        "",
        step_points(records, &|s| {
            if s.dark_s > 0.0 {
                f64::NAN
            } else {
                s.f_min_hz
            }
        }),
    ));
    f.series.push(Series::plain(
        "highest",
        PALETTE[0],
        DASHES[1],
        step_points(records, &|s| {
            if s.dark_s > 0.0 {
                f64::NAN
            } else {
                s.f_max_hz
            }
        }),
    ));
    f.hline(e.f_min_hz, &format!("limit {} Hz", e.f_min_hz));
    f.hline(e.f_max_hz, &format!("limit {} Hz", e.f_max_hz));
    vec![v, u, l, s, f]
}

fn soc_chart(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> Chart {
    let b = &sc.bess;
    let mut d = Chart::new("State of charge", X_LABEL, "SOC (%)");
    d.series.push(Series::plain(
        "plant (closed loop)",
        PALETTE[0],
        "",
        step_points(records, &|s| s.soc_pct),
    ));
    let da_pts: Vec<(f64, f64)> = da
        .times
        .iter()
        .enumerate()
        .filter_map(|(t, time)| {
            let h = hours(&time.format("%Y-%m-%dT%H:%M:%S").to_string()) + da.problem.dt_s / 3600.0;
            Some((h, *da.plan.soc_pct.get(t + 1)?))
        })
        .collect();
    d.series.push(Series::plain(
        "day-ahead plan",
        PALETTE[3],
        DASHES[1],
        da_pts,
    ));
    d.hline(b.soc_min_pct, &format!("planning min {} %", b.soc_min_pct));
    d.hline(b.soc_max_pct, &format!("planning max {} %", b.soc_max_pct));
    d.hline(
        b.soc_cutoff_low_pct,
        &format!("BMS cutoff {} %", b.soc_cutoff_low_pct),
    );
    if b.soc_cutoff_high_pct < 100.0 {
        d.hline(
            b.soc_cutoff_high_pct,
            &format!("BMS cutoff {} %", b.soc_cutoff_high_pct),
        );
    }
    d.y_range = Some((0.0, 105.0));
    d
}

/// The paper's Fig. 6 for the closed-loop day, stacked: (a) PV and load power, (b) BESS
/// power per phase with the rating, (b') PUF with its limit, (c) PCC voltage per phase,
/// (c') VUF with its limit, and the SOC against the day-ahead plan with its limits.
pub fn fig6_charts(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> Vec<Chart> {
    let pts = |f: &dyn Fn(&StepRecord) -> f64| step_points(records, f);
    let mut a = Chart::new("(a) PV and load power", X_LABEL, "power (kW)");
    a.series.push(Series::plain(
        "load demand",
        PALETTE[7],
        DASHES[1],
        pts(&|s| s.demand_kw),
    ));
    a.series.push(Series::plain(
        "load served",
        PALETTE[0],
        "",
        pts(&|s| s.served_kw),
    ));
    a.series.push(Series::plain(
        "PV available",
        PALETTE[3],
        DASHES[2],
        pts(&|s| s.pv_avail_kw),
    ));
    a.series.push(Series::plain(
        "PV output",
        PALETTE[1],
        "",
        pts(&|s| s.pv_kw),
    ));
    let mut b = Chart::new(
        "(b) BESS power per phase (+ = discharging)",
        X_LABEL,
        "P (kW)",
    );
    b.y_from_zero = false;
    for k in 0..3 {
        b.series.push(Series::plain(
            &format!("P{}", PHASES[k]),
            PALETTE[k],
            DASHES[k],
            pts(&|s| s.p_kw[k]),
        ));
    }
    let rating = sc.bess.rating_kva / 3.0;
    b.hline(rating, &format!("rating {rating:.0} kVA per phase"));
    b.hline(-rating, &format!("-{rating:.0} kVA (charging)"));
    let mut b2 = Chart::new("(b') PUF of the BESS phase powers", X_LABEL, "PUF (ratio)");
    b2.series
        .push(Series::plain("PUF", PALETTE[4], "", pts(&|s| s.puf)));
    if let Some(p) = da.puf_limit {
        b2.hline(p, &format!("PUF limit {p:.3}"));
    }
    let mut c = Chart::new("(c) PCC phase voltage", X_LABEL, "V (pu)");
    for k in 0..3 {
        c.series.push(Series::plain(
            &format!("V{}", PHASES[k]),
            PALETTE[k],
            DASHES[k],
            pts(&|s| s.v_pcc_pu[k]),
        ));
    }
    c.y_range = Some((0.94, 1.06));
    c.hline(ANSI_A_PU.0, "range A 0.95 pu");
    c.hline(ANSI_A_PU.1, "range A 1.05 pu");
    let mut c2 = Chart::new("(c') PCC VUF (paper definition)", X_LABEL, "VUF (%)");
    c2.series
        .push(Series::plain("VUF", PALETTE[5], "", pts(&|s| s.vuf_pct)));
    c2.hline(
        da.vuf_limit_pct,
        &format!("VUF limit {} %", da.vuf_limit_pct),
    );
    let d = soc_chart(records, da, sc);
    vec![a, b, b2, c, c2, d]
}

/// `fig6.svg`: [`fig6_charts`] stacked.
pub fn fig6_svg(records: &[IntervalRecord], da: &DayAhead, sc: &Scenario) -> String {
    svg::stack_with_prefix(&fig6_charts(records, da, sc), 960.0, 260.0, "fig6-")
}

fn why_svg(
    records: &[IntervalRecord],
    da: &DayAhead,
    sc: &Scenario,
    interval_s: f64,
) -> (String, String) {
    let mut rows: Vec<TimelineRow> = RT_ROWS
        .iter()
        .enumerate()
        .map(|(i, l)| TimelineRow {
            label: format!("real time: {l}"),
            color: PALETTE[i % PALETTE.len()].into(),
            spans: Vec::new(),
        })
        .collect();
    let mut free = TimelineRow {
        label: "real time: none binding".into(),
        color: "#bbbbbb".into(),
        spans: Vec::new(),
    };
    for (i, r) in records.iter().enumerate() {
        let (a, b) = span(r, interval_s);
        let bind = binding_rt(r, i.checked_sub(1).map(|p| &records[p]), sc);
        if bind.is_empty() {
            free.spans
                .push((a, b, format!("{}: no limit binding", hm(&r.time))));
        }
        for (name, detail) in bind {
            if let Some(row) = rows.iter_mut().find(|x| x.label.ends_with(name)) {
                row.spans.push((a, b, format!("{}: {detail}", hm(&r.time))));
            }
        }
    }
    rows.push(free);
    // Day-ahead: the solver's binding runs with their multipliers.
    let dt_h = da.problem.dt_s / 3600.0;
    let t0 = da
        .times
        .first()
        .map(|t| hours(&t.format("%Y-%m-%dT%H:%M:%S").to_string()))
        .unwrap_or(f64::NAN);
    let mut table = String::new();
    let mut da_rows: Vec<TimelineRow> = Vec::new();
    for bnd in &da.plan.binding {
        let Some(name) = da_row(bnd.constraint) else {
            continue;
        };
        let label = format!(
            "day ahead: {name}{}",
            bnd.phase
                .map(|p| format!(" {}", p.letter()))
                .unwrap_or_default()
        );
        let (a, b) = (
            t0 + bnd.first_interval as f64 * dt_h,
            t0 + (bnd.last_interval + 1) as f64 * dt_h,
        );
        let tip = format!(
            "{name}: intervals {}-{}, shadow price up to {:.3} per unit of the bound",
            bnd.first_interval, bnd.last_interval, bnd.max_dual
        );
        let idx = da_rows
            .iter()
            .position(|r| r.label == label)
            .unwrap_or_else(|| {
                da_rows.push(TimelineRow {
                    label: label.clone(),
                    color: "#555555".into(),
                    spans: Vec::new(),
                });
                da_rows.len() - 1
            });
        da_rows[idx].spans.push((a, b, tip));
        let fmt = |h: f64| {
            format!(
                "{:02}:{:02}",
                h.floor() as u32,
                ((h.fract() * 60.0).round() as u32).min(59)
            )
        };
        let _ = writeln!(
            table,
            "<tr><td class=\"l\">{}</td><td class=\"l\">{}-{}</td><td>{:.3}</td></tr>",
            esc(&label["day ahead: ".len()..]),
            fmt(a),
            fmt(b),
            bnd.max_dual
        );
    }
    rows.extend(da_rows);
    let x0 = records.first().map_or(7.0, |r| span(r, interval_s).0);
    let x1 = records.last().map_or(19.0, |r| span(r, interval_s).1);
    (
        svg::timeline(
            "Binding constraint per interval (hover a bar for the detail)",
            X_LABEL,
            &rows,
            (x0, x1),
            960.0,
        ),
        table,
    )
}

/// `report.html` (module doc).
pub fn report_html(
    s: &Summary,
    records: &[IntervalRecord],
    da: &DayAhead,
    sc: &Scenario,
) -> String {
    let mut o = String::new();
    let _ = write!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>gfems run: {}</title>\n<style>body{{font-family:sans-serif;margin:1.5em;max-width:1000px;color:#111}}table{{border-collapse:collapse;margin:0.5em 0}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right;vertical-align:top}}th{{background:#f4f4f4}}td.l,th.l{{text-align:left}}.bad{{color:#B00020;font-weight:bold}}.ok{{color:#00703c;font-weight:bold}}.verdict{{font-size:1.15em;padding:0.6em;border:2px solid #888;background:#fafafa}}svg{{display:block;margin:0.4em 0}}nav a{{margin-right:1em}}small{{color:#555}}</style></head><body>\n<h1>Closed-loop day: {}</h1>\n<nav><a href=\"#verdict\">Verdict</a><a href=\"#done\">What was done</a><a href=\"#why\">Why</a><a href=\"#limits\">Limits over time</a><a href=\"#fig6\">Fig. 6</a><a href=\"#totals\">Totals</a></nav>\n",
        esc(&s.scenario),
        esc(&s.scenario)
    );
    let _ = writeln!(
        o,
        "<p><small>Limit model <b>{}</b>{}, VUF limit {} %. {} dispatch intervals of {} s, plant steps of {} s, {}. Every figure is measured on the plant unless it says plan or set point.</small></p>",
        esc(&s.limit),
        s.puf_limit.map(|p| format!(" (PUF &le; {p:.3})")).unwrap_or_default(),
        s.vuf_limit_pct,
        s.intervals,
        s.interval_s,
        s.plant_step_s,
        if s.emt_windows > 0 {
            format!("{} EMT windows of {} s", s.emt_windows, s.emt_window_s)
        } else {
            "no EMT windows (phasor only)".to_string()
        }
    );
    // 1. Verdict.
    let rows = limit_rows(records, da, sc);
    let broken: Vec<&LimitRow> = rows
        .iter()
        .filter(|r| r.counted && r.steps_beyond > 0)
        .collect();
    let eps = episodes(records, da, sc);
    let evs = events(records);
    let unplanned = evs
        .iter()
        .filter(|e| {
            matches!(
                e.kind,
                EventKind::UflsTrip
                    | EventKind::FrequencyWatt
                    | EventKind::Blackout
                    | EventKind::DischargeCutoff
                    | EventKind::ChargeCutoff
            )
        })
        .count();
    o.push_str("<h2 id=\"verdict\">1. Verdict</h2>\n<p class=\"verdict\">");
    if broken.is_empty() {
        o.push_str("<span class=\"ok\">Every limit held</span> at every plant step.");
    } else {
        let list: Vec<String> = broken
            .iter()
            .map(|r| {
                format!(
                    "{} ({} steps, worst {:.4} {} at {} {})",
                    esc(&r.name),
                    r.steps_beyond,
                    r.worst,
                    r.unit,
                    esc(&r.place),
                    hm(&r.when)
                )
            })
            .collect();
        let _ = write!(
            o,
            "<span class=\"bad\">{} limit(s) broken</span> in {} episode(s): {}.",
            broken.len(),
            eps.len(),
            list.join("; ")
        );
    }
    let _ = writeln!(
        o,
        " Protection: {} UFLS trip(s), {} blackout(s), {} unplanned action(s) in all ({} events); unplanned shed {:.0} kWh, blackout {:.0} kWh, unplanned curtailment {:.0} kWh.</p>",
        s.ufls_trips, s.blackouts, unplanned, evs.len(), s.unplanned_shed_kwh, s.blackout_kwh, s.unplanned_curtail_kwh
    );
    o.push_str("<h3>Limits</h3>\n<table>\n<tr><th class=\"l\">limit</th><th>bound</th><th>worst</th><th class=\"l\">when</th><th class=\"l\">where</th><th>margin</th><th>steps beyond</th></tr>\n");
    for r in &rows {
        let cls = if r.steps_beyond > 0 && r.counted {
            " class=\"bad\""
        } else {
            ""
        };
        let _ = writeln!(
            o,
            "<tr><td class=\"l\">{}{}</td><td>{} {}</td><td{cls}>{:.4} {}</td><td class=\"l\">{}</td><td class=\"l\">{}</td><td{cls}>{:+.4} {}</td><td{cls}>{}</td></tr>",
            esc(&r.name),
            if r.counted { "" } else { " <small>(reference, not counted)</small>" },
            esc(&r.limit),
            r.unit,
            r.worst,
            r.unit,
            hm(&r.when),
            esc(&r.place),
            r.margin,
            r.unit,
            r.steps_beyond
        );
    }
    o.push_str("</table>\n<p><small>Margin: distance from the worst value to the bound, negative when broken. Steps beyond: plant steps past the bound (violations.csv also counts EMT windows).</small></p>\n");
    let _ = writeln!(
        o,
        "<h3>Unplanned actions and blackouts ({})</h3>",
        evs.len()
    );
    if evs.is_empty() {
        o.push_str("<p>None: no UFLS trip, frequency-watt curtailment, overload, current limiting, BMS cutoff or blackout.</p>\n");
    } else {
        o.push_str("<table>\n<tr><th class=\"l\">time</th><th class=\"l\">event</th><th class=\"l\">what</th><th class=\"l\">why</th><th>f (Hz)</th><th>energy (kWh)</th></tr>\n");
        for e in evs.iter().take(50) {
            let _ = writeln!(
                o,
                "<tr><td class=\"l\">{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td><td>{:.3}</td><td>{:.1}</td></tr>",
                esc(&e.time), e.kind.name(), esc(&e.what), esc(&e.why), e.f_hz, e.energy_kwh
            );
        }
        o.push_str("</table>\n");
        if evs.len() > 50 {
            let _ = writeln!(o, "<p>... and {} more in events.csv.</p>", evs.len() - 50);
        }
    }
    let _ = writeln!(
        o,
        "<h3>Violation episodes ({}, from {} violations)</h3>",
        eps.len(),
        s.violations
    );
    if eps.is_empty() {
        o.push_str("<p>None.</p>\n");
    } else {
        o.push_str("<table>\n<tr><th class=\"l\">from</th><th class=\"l\">to</th><th class=\"l\">kind</th><th>steps</th><th>worst</th><th>bound</th><th class=\"l\">where, when</th><th class=\"l\">cause (from the loop's data)</th></tr>\n");
        for e in &eps {
            let _ = writeln!(
                o,
                "<tr><td class=\"l\">{}</td><td class=\"l\">{}</td><td class=\"l\">{}</td><td>{}</td><td class=\"bad\">{:.4} {}</td><td>{:.4} {}</td><td class=\"l\">{}, {}</td><td class=\"l\">{}</td></tr>",
                hm(&e.start), hm(&e.end), esc(&e.kind), e.count, e.worst, esc(&e.unit), e.limit, esc(&e.unit), esc(&e.place), hm(&e.worst_time), esc(&e.cause)
            );
        }
        o.push_str("</table>\n<p><small>Every violation is in violations.csv.</small></p>\n");
    }
    // 2. What was done.
    o.push_str("<h2 id=\"done\">2. What was done</h2>\n");
    let _ = writeln!(
        o,
        "<p>Shed {:.0} kWh (day-ahead plan {:.0}), curtailed {:.0} kWh (plan {:.0}). <small>Per-group shedding shares each interval's shed kW among the groups by shed fraction times forecast demand (the records carry fractions).</small></p>",
        s.shed_kwh, s.day_ahead.shed_kwh, s.curtailed_kwh, s.day_ahead.curtailed_kwh
    );
    o.push_str(&svg::stack_with_prefix(
        &done_charts(records, da, s.interval_s),
        960.0,
        250.0,
        "done-",
    ));
    // 3. Why.
    o.push_str("<h2 id=\"why\">3. Why: the binding constraints</h2>\n<p><small>Real time: the constraint each interval's plan sits on, read off its set points against the limits in force (rating with its margin, PUF limit, predicted VUF, SOC bounds with their margins, node voltages when planned; when none binds but the plan sheds or curtails, the energy it must hold at its horizon's end: the soft SOC target with its price per kWh, or the window's end SOC), with the solver's shadow price of each constraint binding in the dispatched interval (the reserve's too). Day ahead: the solver's binding runs with their largest shadow price (objective cost per unit of the bound: kW, kWh or pu).</small></p>\n");
    let (tl, table) = why_svg(records, da, sc, s.interval_s);
    o.push_str(&tl);
    if !table.is_empty() {
        o.push_str("<table>\n<tr><th class=\"l\">day-ahead constraint</th><th class=\"l\">from-to</th><th>shadow price</th></tr>\n");
        o.push_str(&table);
        o.push_str("</table>\n");
    }
    // 4. Limits over time.
    o.push_str("<h2 id=\"limits\">4. The plant's limits over time</h2>\n");
    o.push_str(&svg::stack_with_prefix(
        &limit_charts(records, da, sc),
        960.0,
        260.0,
        "lim-",
    ));
    // 5. Fig. 6.
    o.push_str("<h2 id=\"fig6\">5. The day (paper Fig. 6)</h2>\n");
    o.push_str(&fig6_svg(records, da, sc));
    // Totals.
    o.push_str("<h2 id=\"totals\">Totals</h2>\n<table>\n<tr><th class=\"l\">quantity</th><th>closed loop (plant)</th><th>day-ahead plan</th></tr>\n");
    let (flo, fhi) = records
        .iter()
        .map(interval_f)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, b| {
            (a.0.min(b.0), a.1.max(b.1))
        });
    let rowsx: Vec<(&str, String, String)> = vec![
        (
            "demand (kWh)",
            format!("{:.0}", s.demand_kwh),
            String::new(),
        ),
        (
            "served (kWh)",
            format!("{:.0}", s.served_kwh),
            format!("{:.0}", s.day_ahead.served_kwh),
        ),
        (
            "shed (kWh)",
            format!("{:.0}", s.shed_kwh),
            format!("{:.0}", s.day_ahead.shed_kwh),
        ),
        (
            "PV available (kWh)",
            format!("{:.0}", s.pv_avail_kwh),
            String::new(),
        ),
        (
            "PV curtailed (kWh)",
            format!("{:.0}", s.curtailed_kwh),
            format!("{:.0}", s.day_ahead.curtailed_kwh),
        ),
        (
            "max VUF (%)",
            format!("{:.3}", s.max_vuf_pct),
            format!("{:.3}", s.day_ahead.max_vuf_pct),
        ),
        ("max PUF", format!("{:.3}", s.max_puf), String::new()),
        (
            "node voltage (pu)",
            format!("{:.4} .. {:.4}", s.v_min_pu, s.v_max_pu),
            String::new(),
        ),
        (
            "frequency (Hz)",
            format!("{flo:.3} .. {fhi:.3}"),
            String::new(),
        ),
        (
            "max BESS loading, |S|/(S/3)",
            format!("{:.3}", s.max_loading),
            String::new(),
        ),
        (
            "SOC start / end (%)",
            format!("{:.2} / {:.2}", s.soc_start_pct, s.soc_end_pct),
            format!("{:.2} / {:.2}", s.soc_start_pct, s.day_ahead.soc_end_pct),
        ),
        (
            "SOC min / max (%)",
            format!("{:.2} / {:.2}", s.soc_min_pct, s.soc_max_pct),
            String::new(),
        ),
        ("violations", format!("{}", s.violations), String::new()),
        (
            "largest inverter current (pu of rated)",
            format!("{:.3}", s.i_max_pu),
            String::new(),
        ),
        (
            "wall time (s)",
            format!("{:.2}", s.wall_s),
            format!("{:.2}", s.timing.day_ahead_s),
        ),
    ];
    for (name, v, d) in rowsx {
        let _ = writeln!(
            o,
            "<tr><td class=\"l\">{name}</td><td>{v}</td><td>{d}</td></tr>"
        );
    }
    o.push_str("</table>\n</body></html>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(side: &'static str, interval: usize, value: f64, low: bool) -> Item {
        Item {
            side,
            interval,
            time: format!(
                "2019-07-24T{:02}:{:02}:00",
                7 + interval / 12,
                (interval % 12) * 5
            ),
            value,
            limit: 0.95,
            unit: "pu".into(),
            low,
        }
    }

    #[test]
    fn violations_group_into_episodes_by_side_and_gap() {
        let items = vec![
            item("undervoltage", 10, 0.94, true),
            item("undervoltage", 11, 0.93, true),
            item("BESS overload", 11, 1.01, false),
            item("undervoltage", 12, 0.945, true),
            // A gap of two intervals starts a new episode.
            item("undervoltage", 15, 0.948, true),
            item("BESS overload", 12, 1.03, false),
        ];
        let g = group(&items);
        assert_eq!(g.len(), 3, "{g:?}");
        // Sorted by side: overload first.
        assert_eq!(g[0], (2, 5, 5));
        assert_eq!(g[1], (0, 3, 1), "worst undervoltage is 0.93 at interval 11");
        assert_eq!(g[2], (4, 4, 4));
    }

    #[test]
    fn voltage_side_names() {
        assert_eq!(
            side(ViolationKind::Voltage, 0.93, 0.95),
            ("undervoltage", true)
        );
        assert_eq!(
            side(ViolationKind::Voltage, 1.06, 1.05),
            ("overvoltage", false)
        );
        assert_eq!(
            side(ViolationKind::Soc, 8.0, 10.0).0,
            "SOC below its planning limit"
        );
    }
}
