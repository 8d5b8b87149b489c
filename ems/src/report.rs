//! Plan outputs: `plan.csv`, `plan.json` and `plan.svg`.
//!
//! `plan.csv`, one row per interval (powers are interval means; BESS positive =
//! discharging): `time` (interval start, local ISO 8601), `load_a_kw..load_c_kw` (demand),
//! `shed_a_kw..shed_c_kw`, `shed_<group>_kw` per group, `pv_avail_kw`, `pv_curtail_kw`,
//! `loss_a_kw..loss_c_kw` (network losses carried by the BESS, from the plant), `p_a_kw..
//! p_c_kw`, `q_a_kvar..q_c_kvar` (BESS, the plan's), `soc_pct` (at the interval's end),
//! `puf` (the plan's BESS powers), `vuf_pct` (predicted by the plant's power flow at the
//! planned operating point), then the plant's own `plant_p_a_kw..plant_p_c_kw`, `v_min_pu`,
//! `v_max_pu`.

use crate::day_ahead::DayAhead;
use crate::svg::{Chart, Series, DASHES, PALETTE};
use std::fmt::Write;

/// Schema version of `plan.json`.
pub const PLAN_SCHEMA_VERSION: u32 = 1;

/// `plan.csv`.
pub fn plan_csv(d: &DayAhead) -> String {
    let pr = &d.problem;
    let p = &d.plan;
    let mut o = String::from("time,load_a_kw,load_b_kw,load_c_kw,shed_a_kw,shed_b_kw,shed_c_kw");
    for g in &d.group_names {
        let _ = write!(o, ",shed_{g}_kw");
    }
    o.push_str(",pv_avail_kw,pv_curtail_kw,loss_a_kw,loss_b_kw,loss_c_kw,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar,soc_pct,puf,vuf_pct,plant_p_a_kw,plant_p_b_kw,plant_p_c_kw,v_min_pu,v_max_pu\n");
    for t in 0..pr.intervals() {
        let demand: [f64; 3] =
            [0, 1, 2].map(|k| pr.groups.iter().map(|g| g.p_kw[t][k]).sum::<f64>());
        let _ = write!(
            o,
            "{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
            d.times[t].format("%Y-%m-%dT%H:%M:%S"),
            demand[0],
            demand[1],
            demand[2],
            p.shed_kw[t][0],
            p.shed_kw[t][1],
            p.shed_kw[t][2]
        );
        for (g, group) in pr.groups.iter().enumerate() {
            let kw: f64 = group.p_kw[t].iter().sum::<f64>() * p.shed_fraction[g][t];
            let _ = write!(o, ",{kw:.3}");
        }
        let pl = &d.plant[t];
        let _ = writeln!(
            o,
            ",{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{:.3},{:.3},{:.3},{:.5},{:.5}",
            pr.pv_avail_kw[t],
            p.curtail_kw[t],
            pr.loss(t, 0),
            pr.loss(t, 1),
            pr.loss(t, 2),
            p.p_kw[t][0],
            p.p_kw[t][1],
            p.p_kw[t][2],
            p.q_kvar[t][0],
            p.q_kvar[t][1],
            p.q_kvar[t][2],
            p.soc_pct[t + 1],
            p.puf[t],
            pl.vuf_pct,
            pl.p_kw[0],
            pl.p_kw[1],
            pl.p_kw[2],
            pl.v_min_pu,
            pl.v_max_pu
        );
    }
    o
}

#[derive(serde::Serialize)]
struct PlanJson<'a> {
    schema_version: u32,
    scenario: &'a str,
    limit: &'a str,
    interval_s: f64,
    intervals: usize,
    start: Option<&'a str>,
    puf_limit: Option<f64>,
    vuf_limit_pct: f64,
    totals: TotalsJson,
    solver: &'a crate::problem::SolverSummary,
    status: String,
    binding: &'a [crate::problem::Binding],
    violations: &'a [crate::problem::Violation],
    rounding: &'a Option<crate::problem::Rounding>,
    plant_coupling: CouplingJson<'a>,
    /// Node voltages in the plan (`ems.voltage_in_plan`): the plant's check of them.
    voltage: Option<VoltageJson>,
    /// Every limit the plant checks, with its worst value, where, when and its margin;
    /// `confirmed` false (and `status` `unconfirmed`) when a counted one is broken.
    confirmation: &'a crate::day_ahead::Confirmation,
    /// Each interval's plant VUF against the limit and the plan's own (with margin).
    vuf: VufJson,
    max_vuf_pct: f64,
    max_puf: f64,
    wall_s: f64,
}

#[derive(serde::Serialize)]
struct VufJson {
    /// The limit, %.
    limit_pct: f64,
    /// The forecast's load rise inside an interval the margin covers (relative), and
    /// the quantile it is taken at.
    load_rise: f64,
    quantile: f64,
    /// Per interval: the plant's VUF at the plan, %.
    plant_vuf_pct: Vec<f64>,
    /// Per interval: the VUF the plan held itself to, %.
    plan_limit_pct: Vec<f64>,
    /// Intervals whose plant VUF is above the limit.
    above_limit: Vec<usize>,
}

#[derive(serde::Serialize)]
struct TotalsJson {
    demand_kwh: f64,
    served_kwh: f64,
    shed_kwh: f64,
    pv_available_kwh: f64,
    curtailed_kwh: f64,
    charged_kwh: f64,
    discharged_kwh: f64,
}

#[derive(serde::Serialize)]
struct VoltageJson {
    /// Largest |plan's linear model - plant| on a constrained node, pu.
    disagreement_pu: f64,
    /// Largest plant excursion beyond range A on a constrained node, pu.
    excess_pu: f64,
    /// Lowest and highest constrained node voltage on the plant, pu.
    v_min_pu: f64,
    v_max_pu: f64,
    /// Voltage rows in the last pass, all intervals.
    rows: usize,
    /// The plant confirms the plan's voltages.
    confirmed: bool,
    /// BESS set point per interval, pu.
    v_setpoint_pu: Vec<f64>,
}

#[derive(serde::Serialize)]
struct CouplingJson<'a> {
    passes: usize,
    per_pass: &'a [crate::day_ahead::PassLog],
    max_p_error_kw: f64,
    max_p_error_pct_of_phase_rating: f64,
}

/// `plan.json`.
pub fn plan_json(d: &DayAhead, scenario: &str) -> String {
    let t = &d.plan.totals;
    let doc = PlanJson {
        schema_version: PLAN_SCHEMA_VERSION,
        scenario,
        limit: match d.limit {
            crate::scenario::LimitModel::Puf => "puf",
            crate::scenario::LimitModel::Sequence => "sequence",
        },
        interval_s: d.problem.dt_s,
        intervals: d.problem.intervals(),
        start: d.problem.start.as_deref(),
        puf_limit: d.puf_limit,
        vuf_limit_pct: d.vuf_limit_pct,
        totals: TotalsJson {
            demand_kwh: t.demand_kwh,
            served_kwh: t.served_kwh,
            shed_kwh: t.shed_kwh,
            pv_available_kwh: t.pv_avail_kwh,
            curtailed_kwh: t.curtailed_kwh,
            charged_kwh: t.charged_kwh,
            discharged_kwh: t.discharged_kwh,
        },
        solver: &d.plan.solver,
        status: if d.confirmation.confirmed {
            serde_json::to_value(d.plan.status)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default()
        } else {
            "unconfirmed".to_string()
        },
        confirmation: &d.confirmation,
        binding: &d.plan.binding,
        violations: &d.plan.violations,
        rounding: &d.plan.rounding,
        plant_coupling: CouplingJson {
            passes: d.passes,
            per_pass: &d.pass_log,
            max_p_error_kw: d.coupling_error_kw,
            max_p_error_pct_of_phase_rating: 100.0 * d.coupling_error_kw
                / d.problem.bess.phase_rating_kva(),
        },
        voltage: (!d.plan.vset_pu.is_empty()).then(|| VoltageJson {
            disagreement_pu: d.voltage_fit.disagreement_pu,
            excess_pu: d.voltage_fit.excess_pu,
            v_min_pu: d.voltage_fit.v_min_pu,
            v_max_pu: d.voltage_fit.v_max_pu,
            rows: d.voltage_fit.rows,
            confirmed: d.voltage_fit.confirmed(),
            v_setpoint_pu: d.plan.vset_pu.clone(),
        }),
        vuf: VufJson {
            limit_pct: d.vuf_limit_pct,
            load_rise: d.variation.load_rise,
            quantile: d.variation.quantile,
            plant_vuf_pct: d.plant.iter().map(|p| p.vuf_pct).collect(),
            plan_limit_pct: d.vuf_plan_pct.clone(),
            above_limit: (0..d.plant.len())
                .filter(|&t| d.plant[t].vuf_pct > d.vuf_limit_pct)
                .collect(),
        },
        max_vuf_pct: d.plant.iter().map(|p| p.vuf_pct).fold(0.0, f64::max),
        max_puf: d.plan.puf.iter().copied().fold(0.0, f64::max),
        wall_s: d.wall_s,
    };
    serde_json::to_string_pretty(&doc).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
}

/// Hours since midnight of each interval's midpoint.
fn hours(d: &DayAhead) -> Vec<f64> {
    d.times
        .iter()
        .map(|t| {
            use chrono::Timelike;
            t.hour() as f64
                + t.minute() as f64 / 60.0
                + t.second() as f64 / 3600.0
                + d.problem.dt_s / 7200.0
        })
        .collect()
}

/// `plan.svg`: (a) PV available and used, load served and shed; (b) SOC; (c) PUF and VUF
/// with their limits.
pub fn plan_svg(d: &DayAhead) -> String {
    let h = hours(d);
    let pr = &d.problem;
    let p = &d.plan;
    let n = pr.intervals();
    let demand: Vec<f64> = (0..n)
        .map(|t| {
            pr.groups
                .iter()
                .map(|g| g.p_kw[t].iter().sum::<f64>())
                .sum()
        })
        .collect();
    let shed: Vec<f64> = (0..n).map(|t| p.shed_kw[t].iter().sum()).collect();
    let zip = |v: &[f64]| h.iter().copied().zip(v.iter().copied()).collect::<Vec<_>>();
    let mut a = Chart::new("(a) Power", "time of day (h)", "power (kW)");
    a.series.push(Series::line(
        "PV available",
        PALETTE[3],
        zip(&pr.pv_avail_kw),
    ));
    let used: Vec<f64> = (0..n)
        .map(|t| pr.pv_avail_kw[t] - p.curtail_kw[t])
        .collect();
    a.series
        .push(Series::line("PV used", PALETTE[1], zip(&used)));
    let served: Vec<f64> = (0..n).map(|t| demand[t] - shed[t]).collect();
    a.series
        .push(Series::line("load served", PALETTE[0], zip(&served)));
    a.series
        .push(Series::line("load shed", PALETTE[7], zip(&shed)));
    let bess: Vec<f64> = (0..n).map(|t| p.p_kw[t].iter().sum()).collect();
    a.series.push(Series::line("BESS", PALETTE[2], zip(&bess)));
    for (k, s) in a.series.iter_mut().enumerate() {
        s.dash = DASHES[k % DASHES.len()].into();
    }
    for s in &mut a.series {
        s.markers = false;
    }
    let mut b = Chart::new("(b) State of charge", "time of day (h)", "SOC (%)");
    let soc_end: Vec<f64> = p.soc_pct[1..].to_vec();
    b.series
        .push(Series::line("SOC", PALETTE[0], zip(&soc_end)));
    b.hline(
        pr.bess.soc_min_pct,
        &format!("SOC min {} %", pr.bess.soc_min_pct),
    );
    b.hline(
        pr.bess.soc_max_pct,
        &format!("SOC max {} %", pr.bess.soc_max_pct),
    );
    b.y_range = Some((0.0, 100.0));
    let mut c = Chart::new("(c) Unbalance", "time of day (h)", "PUF (ratio), VUF (%)");
    c.series
        .push(Series::line("PUF (plan)", PALETTE[4], zip(&p.puf)));
    let vuf: Vec<f64> = d.plant.iter().map(|x| x.vuf_pct).collect();
    c.series
        .push(Series::line("VUF % (plant)", PALETTE[5], zip(&vuf)));
    if let Some(l) = d.puf_limit {
        c.hline(l, &format!("PUF limit {l:.3}"));
    }
    c.hline(d.vuf_limit_pct, &format!("VUF limit {} %", d.vuf_limit_pct));
    for ch in [&mut b, &mut c] {
        for s in &mut ch.series {
            s.markers = false;
        }
    }
    crate::svg::stack(&[a, b, c], 900.0, 300.0)
}
