//! The independent feasibility checker: a plan against its problem, without the solver.

use super::solve::*;
use super::*;
// ---------------------------------------------------------------------------------------
// Independent feasibility checker
// ---------------------------------------------------------------------------------------

/// What [`check_plan`] found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeasibilityReport {
    /// Every constraint exceeded by more than the tolerance, by decreasing amount
    /// relative to its base.
    pub violations: Vec<Violation>,
    /// Largest absolute residual per constraint kind (in its unit), violated or not.
    pub max_residual: Vec<(ConstraintKind, f64)>,
}

/// Check a plan against the problem, independently of the solver: P and Q balance per
/// phase, DC side, SOC dynamics from the initial SOC, SOC bounds, terminal SOC, the
/// rating circle `sqrt(P^2 + Q^2) <= S/3` (a polygon plan satisfies it a fortiori), the
/// PUF limit, the sequence cones, curtailment and shed bounds (critical groups at 0),
/// block levels (when the plan was rounded), charge/discharge signs and no simultaneous
/// charge and discharge. `tol_pu` is per unit of the bases: the per-phase rating S/3 for
/// powers, the capacity E for energies, 1 for PUF and fractions, `max(bound, 1)` for
/// sequence cones.
pub fn check_plan(pr: &DispatchProblem, plan: &Plan, tol_pu: f64) -> FeasibilityReport {
    let t_n = pr.intervals();
    let b = &pr.bess;
    let pb = b.phase_rating_kva();
    let dt_h = pr.dt_h();
    let mut rep = FeasibilityReport::default();
    let mut worst: Vec<(ConstraintKind, f64)> = Vec::new();
    let mut note = |rep: &mut FeasibilityReport,
                    kind: ConstraintKind,
                    t: usize,
                    phase: Option<usize>,
                    group: Option<usize>,
                    excess: f64,
                    base: f64| {
        match worst.iter_mut().find(|(k, _)| *k == kind) {
            Some((_, w)) => *w = w.max(excess.abs()),
            None => worst.push((kind, excess.abs())),
        }
        if excess > tol_pu * base {
            rep.violations.push(Violation {
                interval: t,
                constraint: kind,
                phase: phase.map(|k| Phase::ALL[k]),
                group,
                amount: excess,
            });
        }
    };
    let lengths_ok = plan.p_kw.len() == t_n
        && plan.q_kvar.len() == t_n
        && plan.curtail_kw.len() == t_n
        && plan.charge_kw.len() == t_n
        && plan.discharge_kw.len() == t_n
        && plan.soc_kwh.len() == t_n + 1
        && plan.shed_fraction.len() == pr.groups.len()
        && plan.shed_fraction.iter().all(|r| r.len() == t_n);
    if !lengths_ok {
        rep.violations.push(Violation {
            interval: 0,
            constraint: ConstraintKind::BalanceP,
            phase: None,
            group: None,
            amount: f64::INFINITY,
        });
        return rep;
    }
    let rounded = plan.rounding.is_some();
    let rounded_upto = plan
        .rounding
        .as_ref()
        .and_then(|r| r.intervals)
        .unwrap_or(usize::MAX);
    let e_min = b.e_kwh * b.soc_min_pct / 100.0;
    let e_max = b.e_kwh * b.soc_max_pct / 100.0;
    let e0 = b.e_kwh * b.soc_initial_pct / 100.0;
    note(
        &mut rep,
        ConstraintKind::SocDynamics,
        0,
        None,
        None,
        (plan.soc_kwh[0] - e0).abs(),
        b.e_kwh,
    );
    for t in 0..t_n {
        let c = plan.curtail_kw[t];
        note(
            &mut rep,
            ConstraintKind::Curtailment,
            t,
            None,
            None,
            (-c).max(c - pr.pv_avail_kw[t]),
            pb,
        );
        for (g, grp) in pr.groups.iter().enumerate() {
            let f = plan.shed_fraction[g][t];
            let hi = if grp.critical {
                0.0
            } else {
                grp.shed.max_fraction()
            };
            note(
                &mut rep,
                ConstraintKind::Shed,
                t,
                None,
                Some(g),
                (-f).max(f - hi),
                1.0,
            );
            if rounded && !grp.critical && t < rounded_upto {
                if let ShedMode::Blocks { .. } = grp.shed {
                    let d = grp
                        .shed
                        .levels()
                        .iter()
                        .map(|l| (l - f).abs())
                        .fold(f64::INFINITY, f64::min);
                    note(
                        &mut rep,
                        ConstraintKind::BlockLevel,
                        t,
                        None,
                        Some(g),
                        d,
                        1.0,
                    );
                }
            }
        }
        for k in 0..3 {
            let (loss, q_feeder) = pr.loss_at_plan(t, k, &plan.shed_fraction, c, &plan.vset_pu);
            let mut p = -(pr.pv_avail_kw[t] - c) / 3.0 + loss;
            let mut q = q_feeder;
            for (g, grp) in pr.groups.iter().enumerate() {
                let f = plan.shed_fraction[g][t];
                p += (1.0 - f) * grp.p_kw[t][k];
                q += (1.0 - f) * grp.q_kvar[t][k];
            }
            note(
                &mut rep,
                ConstraintKind::BalanceP,
                t,
                Some(k),
                None,
                (plan.p_kw[t][k] - p).abs(),
                pb,
            );
            note(
                &mut rep,
                ConstraintKind::BalanceQ,
                t,
                Some(k),
                None,
                (plan.q_kvar[t][k] - q).abs(),
                pb,
            );
            let s = plan.p_kw[t][k].hypot(plan.q_kvar[t][k]);
            note(
                &mut rep,
                ConstraintKind::Rating,
                t,
                Some(k),
                None,
                s - pb,
                pb,
            );
            if let Some(rs) = pr.reserve.filter(|r| t < r.intervals) {
                let (mut served, mut served_q) = (0.0, 0.0);
                for (g, grp) in pr.groups.iter().enumerate() {
                    let f = plan.shed_fraction[g][t];
                    served += (1.0 - f) * grp.p_kw[t][k];
                    served_q += (1.0 - f) * grp.q_kvar[t][k];
                }
                let p1 = plan.p_kw[t][k]
                    + rs.load_rise * served
                    + rs.pv_drop * (pr.pv_avail_kw[t] - c) / 3.0;
                let q1 = plan.q_kvar[t][k] + rs.load_rise * served_q;
                note(
                    &mut rep,
                    ConstraintKind::Reserve,
                    t,
                    Some(k),
                    None,
                    p1.hypot(q1) - rs.s_phase_kva,
                    pb,
                );
            }
        }
        let (ch, dis) = (plan.charge_kw[t], plan.discharge_kw[t]);
        note(
            &mut rep,
            ConstraintKind::ChargeSign,
            t,
            None,
            None,
            (-ch).max(-dis),
            pb,
        );
        note(
            &mut rep,
            ConstraintKind::SimultaneousChargeDischarge,
            t,
            None,
            None,
            ch.min(dis),
            pb,
        );
        let net: f64 = plan.p_kw[t].iter().sum();
        note(
            &mut rep,
            ConstraintKind::DcSide,
            t,
            None,
            None,
            (net - (dis - ch)).abs(),
            pb,
        );
        let e_next = plan.soc_kwh[t] + dt_h * (b.eta_charge * ch - dis / b.eta_discharge);
        note(
            &mut rep,
            ConstraintKind::SocDynamics,
            t,
            None,
            None,
            (plan.soc_kwh[t + 1] - e_next).abs(),
            b.e_kwh,
        );
        let e = plan.soc_kwh[t + 1];
        note(
            &mut rep,
            ConstraintKind::SocMin,
            t,
            None,
            None,
            e_min - e,
            b.e_kwh,
        );
        note(
            &mut rep,
            ConstraintKind::SocMax,
            t,
            None,
            None,
            e - e_max,
            b.e_kwh,
        );
        if let Some(lim) = pr.puf_limit_at(t) {
            let puf = puf_of(&pr.puf_powers(t, &plan.p_kw[t]), pb);
            note(&mut rep, ConstraintKind::Puf, t, None, None, puf - lim, 1.0);
        }
        if let Some(sq) = pr.sequence_at(t) {
            let u = [
                plan.p_kw[t][0],
                plan.p_kw[t][1],
                plan.p_kw[t][2],
                plan.q_kvar[t][0],
                plan.q_kvar[t][1],
                plan.q_kvar[t][2],
            ];
            let norm = sq
                .rows
                .iter()
                .zip(&sq.offset)
                .map(|(r, o)| {
                    let v: f64 = r.iter().zip(&u).map(|(a, b)| a * b).sum::<f64>() + o;
                    v * v
                })
                .sum::<f64>()
                .sqrt();
            note(
                &mut rep,
                ConstraintKind::Sequence,
                t,
                None,
                None,
                norm - sq.bound,
                sq.bound.max(1.0),
            );
        }
        if let Some(rows) = pr.voltage.get(t) {
            let x: Vec<f64> = plan.shed_fraction.iter().map(|g| g[t]).collect();
            let v_set = plan.vset_pu.get(t).copied();
            for vr in rows {
                let v = vr.predict(&x, plan.curtail_kw[t], v_set.unwrap_or(vr.vset0_pu));
                note(
                    &mut rep,
                    ConstraintKind::Voltage,
                    t,
                    None,
                    None,
                    vr.excess_pu(v),
                    1.0,
                );
            }
        }
    }
    let e_end = plan.soc_kwh[t_n];
    match b.terminal {
        TerminalSoc::Free => {}
        TerminalSoc::AtLeast { soc_pct } => note(
            &mut rep,
            ConstraintKind::TerminalSoc,
            t_n - 1,
            None,
            None,
            b.e_kwh * soc_pct / 100.0 - e_end,
            b.e_kwh,
        ),
        TerminalSoc::Exactly { soc_pct } => note(
            &mut rep,
            ConstraintKind::TerminalSoc,
            t_n - 1,
            None,
            None,
            (b.e_kwh * soc_pct / 100.0 - e_end).abs(),
            b.e_kwh,
        ),
    }
    let base = |k: ConstraintKind| match k {
        ConstraintKind::SocDynamics
        | ConstraintKind::SocMin
        | ConstraintKind::SocMax
        | ConstraintKind::TerminalSoc => b.e_kwh,
        ConstraintKind::Puf
        | ConstraintKind::Shed
        | ConstraintKind::BlockLevel
        | ConstraintKind::Sequence
        | ConstraintKind::Voltage => 1.0,
        _ => pb,
    };
    rep.violations.sort_by(|a, c| {
        (c.amount / base(c.constraint)).total_cmp(&(a.amount / base(a.constraint)))
    });
    rep.max_residual = worst;
    rep
}
