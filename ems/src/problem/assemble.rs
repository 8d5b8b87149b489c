//! Assembly of the conic program: variables, equality rows, cones and their meaning.

use super::*;
use clarabel::algebra::CscMatrix;
use clarabel::solver::SupportedConeT;
// ---------------------------------------------------------------------------------------
// Building the conic program
// ---------------------------------------------------------------------------------------

/// Rows of one cone family: sparse entries `(row, col, value)` and right-hand sides.
#[derive(Default)]
pub(super) struct Rows {
    pub(super) trip: Vec<(usize, usize, f64)>,
    pub(super) b: Vec<f64>,
}

impl Rows {
    /// Append the row `sum a_j x_j + s = b` (s in the family's cone).
    fn push(&mut self, entries: &[(usize, f64)], b: f64) -> usize {
        let r = self.b.len();
        for &(c, v) in entries {
            if v != 0.0 {
                self.trip.push((r, c, v));
            }
        }
        self.b.push(b);
        r
    }
}

/// Shed variable or fixed value of group g in interval t.
#[derive(Clone, Copy)]
pub(super) enum Shed {
    Var(usize),
    Fixed(f64),
}

/// What an inequality or cone row means, for binding reports.
#[derive(Clone, Copy)]
pub(super) struct Meta {
    pub(super) kind: ConstraintKind,
    pub(super) t: usize,
    pub(super) phase: Option<usize>,
}

pub(super) struct Built {
    pub(super) p: CscMatrix<f64>,
    pub(super) q: Vec<f64>,
    pub(super) a: CscMatrix<f64>,
    pub(super) b: Vec<f64>,
    pub(super) cones: Vec<SupportedConeT<f64>>,
    pub(super) n: usize,
    // layout
    pub(super) c0: usize,
    pub(super) shed: Vec<Vec<Shed>>,
    pub(super) ch0: usize,
    pub(super) dis0: usize,
    /// (row offset in the whole A, meta) of the first row of each reported constraint.
    pub(super) meta: Vec<(usize, Meta)>,
    /// Slack variables, in a fixed order (empty without slack).
    pub(super) slack_vars: Vec<usize>,
    /// Row of each interval's SOC-dynamics equation (its dual is the value of energy).
    pub(super) dyn_rows: Vec<usize>,
    /// First BESS set-point variable, if the set point is a decision.
    pub(super) vset0: Option<usize>,
}

pub(super) struct Scale {
    /// Per-phase rating, kW (power base).
    pub(super) p_base: f64,
}

/// The inequality and cone rows being assembled, with what each reported row means.
pub(super) struct CircleRows<'a> {
    pub(super) ineq: &'a mut Rows,
    pub(super) ineq_meta: &'a mut Vec<(usize, Meta)>,
    pub(super) soc: &'a mut Rows,
    pub(super) soc_dims: &'a mut Vec<usize>,
    pub(super) soc_meta: &'a mut Vec<(usize, Meta)>,
}

/// `|| (P', Q') ||_2 <= radius` in the rating's form (the cone, or the inscribed n-gon's
/// faces `cos(th_i) P' + sin(th_i) Q' <= radius cos(pi/n)`), for `P' = p . x + p0` and
/// `Q' = q . x + q0` given as entries over the variables, with an optional slack column
/// on the radius.
pub(super) fn push_circle(
    out: &mut CircleRows<'_>,
    model: RatingModel,
    (p, p0): (&[(usize, f64)], f64),
    (q, q0): (&[(usize, f64)], f64),
    radius: f64,
    slack: Option<usize>,
    meta: Meta,
) {
    match model {
        RatingModel::Polygon { sides } => {
            let nn = sides as f64;
            let r_in = radius * (std::f64::consts::PI / nn).cos();
            for i in 0..sides {
                let th = (2 * i + 1) as f64 * std::f64::consts::PI / nn;
                let (cs, sn) = (th.cos(), th.sin());
                let mut row: Vec<(usize, f64)> = p.iter().map(|&(j, a)| (j, cs * a)).collect();
                row.extend(q.iter().map(|&(j, a)| (j, sn * a)));
                row.extend(slack.map(|c| (c, -1.0)));
                let r = out.ineq.push(&row, r_in - cs * p0 - sn * q0);
                out.ineq_meta.push((r, meta));
            }
        }
        RatingModel::Cone => {
            let first = match slack {
                Some(c) => out.soc.push(&[(c, -1.0)], radius),
                None => out.soc.push(&[], radius),
            };
            // s = b - a.x: s1 = P', s2 = Q'.
            let neg = |e: &[(usize, f64)]| e.iter().map(|&(j, a)| (j, -a)).collect::<Vec<_>>();
            out.soc.push(&neg(p), p0);
            out.soc.push(&neg(q), q0);
            out.soc_dims.push(3);
            out.soc_meta.push((first, meta));
        }
    }
}

/// The soft voltage margin's shortfall variable counts in this unit, pu (1 mpu: its
/// price per unit is then of the order of the other costs, which the interior-point
/// iterations need without equilibration).
const MARGIN_UNIT_PU: f64 = 1e-3;

/// `caps`: in the second phase of a best-effort solve, the slack found in the first
/// phase; each slack is then bounded by its cap and costs nothing, so that the original
/// objective is optimised at its own scale (lexicographic: least slack, then the rest).
pub(super) fn build(
    pr: &DispatchProblem,
    fixed: &[Vec<Option<f64>>],
    slack: bool,
    caps: Option<&[f64]>,
) -> Built {
    let t_n = pr.intervals();
    let sc = Scale {
        p_base: pr.bess.phase_rating_kva(),
    };
    let pb = sc.p_base;
    let dt_h = pr.dt_h();
    let b = &pr.bess;
    let mut n = 0;
    let mut alloc = |k: usize| {
        let s = n;
        n += k;
        s
    };
    let c0 = alloc(t_n);
    let mut shed = Vec::with_capacity(pr.groups.len());
    for (gi, g) in pr.groups.iter().enumerate() {
        let mut row = Vec::with_capacity(t_n);
        for t in 0..t_n {
            let f = if g.critical || g.shed.max_fraction() == 0.0 {
                Some(0.0)
            } else {
                fixed[gi][t]
            };
            row.push(match f {
                Some(v) => Shed::Fixed(v),
                None => Shed::Var(alloc(1)),
            });
        }
        shed.push(row);
    }
    let p0 = alloc(3 * t_n);
    let q0 = alloc(3 * t_n);
    let ch0 = alloc(t_n);
    let dis0 = alloc(t_n);
    let e0 = alloc(t_n); // e[t+1] for t = 0..T-1
    let l1 = matches!(pr.weights.ramp, Ramp::L1 { per_kw } if per_kw > 0.0);
    let ramp_first = usize::from(pr.initial_p_kw.is_none());
    let r0 = if l1 { alloc(3 * t_n) } else { 0 };
    let seq_any = !pr.sequence.is_empty();
    let term_lo = matches!(
        b.terminal,
        TerminalSoc::AtLeast { .. } | TerminalSoc::Exactly { .. }
    );
    let term_hi = matches!(b.terminal, TerminalSoc::Exactly { .. });
    let (s_min0, s_max0, s_term_lo, s_term_hi, s_puf0, s_rat0, s_seq0) = if slack {
        (
            alloc(t_n),
            alloc(t_n),
            alloc(1),
            alloc(1),
            if pr.puf_max.is_some() { alloc(t_n) } else { 0 },
            alloc(3 * t_n),
            if seq_any { alloc(t_n) } else { 0 },
        )
    } else {
        (0, 0, 0, 0, 0, 0, 0)
    };
    // Shortfall below the soft SOC target, pu-h.
    let s_target = pr.soc_target.map(|_| alloc(1));
    // BESS set point per interval (pu) and the voltage rows' slack (pu, per interval).
    let vset0 = pr.vset.map(|_| alloc(t_n));
    let volt_any = pr.voltage.iter().any(|r| !r.is_empty());
    let s_volt0 = if slack && volt_any { alloc(t_n) } else { 0 };
    // Shortfall into the soft margin, pu, per interval with rows.
    let margin_any = pr.voltage.iter().flatten().any(|r| r.margin_pu > 0.0);
    let s_margin0 = if margin_any { alloc(t_n) } else { 0 };
    // The reserve's point keeps the lower margin at the same price, but may give way past
    // the limit (it is a point the plant may reach, not the one dispatched).
    let reserve_rows = margin_any && pr.reserve.is_some();
    let s_reserve0 = if reserve_rows { alloc(t_n) } else { 0 };

    let p = |t: usize, k: usize| p0 + 3 * t + k;
    let qv = |t: usize, k: usize| q0 + 3 * t + k;
    let e_at = |t: usize| e0 + t - 1; // stored energy at boundary t (1..=T)

    // Objective (scaled by 1/p_base; energy in pu-h).
    let mut q = vec![0.0; n];
    let w = &pr.weights;
    let mut p_trip: Vec<(usize, usize, f64)> = Vec::new();
    for (gi, g) in pr.groups.iter().enumerate() {
        for t in 0..t_n {
            if let Shed::Var(j) = shed[gi][t] {
                // The value of shedding the group whole in the interval.
                let d: f64 = g.p_kw[t].iter().sum::<f64>() / pb;
                let v = g.priority * dt_h * d;
                q[j] += v;
                // The proximal term about the slope's point:
                // rho/2 v (x - x0)^2 = 1/2 (rho v) x^2 - rho v x0 x + const.
                let h = pr.proximal_weight * v;
                if let (Some(sl), true) = (pr.loss_slope_at(t), h > 0.0) {
                    p_trip.push((j, j, h));
                    q[j] -= h * sl.x0[gi];
                }
            }
        }
    }
    for t in 0..t_n {
        q[c0 + t] += w.curtail_per_kwh * dt_h;
        q[ch0 + t] += w.throughput_per_kwh * dt_h;
        q[dis0 + t] += w.throughput_per_kwh * dt_h;
    }
    match w.ramp {
        Ramp::L1 { per_kw } if per_kw > 0.0 => {
            for t in ramp_first..t_n {
                for k in 0..3 {
                    q[r0 + 3 * t + k] += per_kw;
                }
            }
        }
        Ramp::Quadratic { per_kw2 } if per_kw2 > 0.0 => {
            // per_kw2 * (pb dp)^2 / pb = per_kw2 pb dp^2; 1/2 x'Px => P = 2 per_kw2 pb.
            let h = 2.0 * per_kw2 * pb;
            for t in 0..t_n {
                for k in 0..3 {
                    if t >= 1 {
                        p_trip.push((p(t, k), p(t, k), h));
                        p_trip.push((p(t - 1, k), p(t - 1, k), h));
                        p_trip.push((p(t - 1, k), p(t, k), -h));
                    } else if let Some(init) = pr.initial_p_kw {
                        p_trip.push((p(0, k), p(0, k), h));
                        q[p(0, k)] -= h * init[k] / pb;
                    }
                }
            }
        }
        _ => {}
    }
    let m = if caps.is_some() {
        0.0
    } else {
        pr.slack_penalty()
    };
    if slack {
        for t in 0..t_n {
            q[s_min0 + t] += m;
            q[s_max0 + t] += m;
            if pr.puf_max.is_some() {
                q[s_puf0 + t] += m * dt_h;
            }
            for k in 0..3 {
                q[s_rat0 + 3 * t + k] += m * dt_h;
            }
            if seq_any {
                q[s_seq0 + t] += m * dt_h;
            }
        }
        q[s_term_lo] += m;
        q[s_term_hi] += m;
    }
    if let (Some(j), Some(st)) = (s_target, pr.soc_target) {
        // per_kwh x (shortfall pu-h x p_base) / p_base.
        q[j] += st.per_kwh;
    }
    if slack && volt_any {
        for t in 0..t_n {
            q[s_volt0 + t] += m * dt_h;
        }
    }
    if margin_any {
        for t in 0..t_n {
            q[s_margin0 + t] += VOLTAGE_MARGIN_PER_PU_H * MARGIN_UNIT_PU * dt_h;
            if reserve_rows {
                q[s_reserve0 + t] += VOLTAGE_MARGIN_PER_PU_H * MARGIN_UNIT_PU * dt_h;
            }
        }
    }
    if let (Some(v0), Some(vr)) = (vset0, pr.vset) {
        // per_pu2 (v - nominal)^2 = 1/2 (2 per_pu2) v^2 - 2 per_pu2 nominal v + const.
        for t in 0..t_n {
            p_trip.push((v0 + t, v0 + t, 2.0 * vr.per_pu2));
            q[v0 + t] -= 2.0 * vr.per_pu2 * vr.nominal_pu;
        }
    }

    let mut eq = Rows::default();
    let mut ineq = Rows::default();
    let mut soc = Rows::default();
    let mut soc_dims: Vec<usize> = Vec::new();
    let mut ineq_meta: Vec<(usize, Meta)> = Vec::new();
    let mut soc_meta: Vec<(usize, Meta)> = Vec::new();
    let mut entries: Vec<(usize, f64)> = Vec::with_capacity(pr.groups.len() + 4);
    let mut dyn_rows: Vec<usize> = Vec::with_capacity(t_n);

    let e_init = b.e_kwh * b.soc_initial_pct / 100.0 / pb;
    let e_min = b.e_kwh * b.soc_min_pct / 100.0 / pb;
    let e_max = b.e_kwh * b.soc_max_pct / 100.0 / pb;
    let rating = 1.0; // S/3 in pu of S/3

    for t in 0..t_n {
        let pv = pr.pv_avail_kw[t] / pb;
        // Balances: p = served(x) - (pv - c)/3 + loss(x, c, v), and the same for q,
        // with the losses moving along their slope (if any) about its point.
        let slope = pr.loss_slope_at(t);
        for k in 0..3 {
            for reactive in [false, true] {
                entries.clear();
                entries.push((if reactive { qv(t, k) } else { p(t, k) }, 1.0));
                let mut rhs = if reactive {
                    pr.q_feeder(t, k) / pb
                } else {
                    -pv / 3.0 + pr.loss(t, k) / pb
                };
                let mut c_coef = if reactive { 0.0 } else { -1.0 / 3.0 };
                if let Some(sl) = slope {
                    // loss + a (x - x0): the slope's terms go to the left as -a x.
                    let (dc, dv) = if reactive {
                        (sl.dq_curtail[k], sl.dq_vset_kvar[k] / pb)
                    } else {
                        (sl.dp_curtail[k], sl.dp_vset_kw[k] / pb)
                    };
                    c_coef -= dc;
                    rhs -= dc * sl.c0_kw / pb;
                    if let Some(v0) = vset0 {
                        entries.push((v0 + t, -dv));
                        rhs -= dv * sl.vset0_pu;
                    }
                }
                for (gi, g) in pr.groups.iter().enumerate() {
                    let d = if reactive {
                        g.q_kvar[t][k]
                    } else {
                        g.p_kw[t][k]
                    } / pb;
                    let a = slope.map_or(0.0, |sl| {
                        if reactive {
                            sl.dq_shed_kvar[gi][k]
                        } else {
                            sl.dp_shed_kw[gi][k]
                        }
                    }) / pb;
                    let x0 = slope.map_or(0.0, |sl| sl.x0[gi]);
                    rhs += d - a * x0;
                    match shed[gi][t] {
                        Shed::Var(j) => entries.push((j, d - a)),
                        Shed::Fixed(v) => rhs -= v * (d - a),
                    }
                }
                if c_coef != 0.0 {
                    entries.push((c0 + t, c_coef));
                }
                eq.push(&entries, rhs);
            }
        }
        // DC side.
        eq.push(
            &[
                (p(t, 0), 1.0),
                (p(t, 1), 1.0),
                (p(t, 2), 1.0),
                (dis0 + t, -1.0),
                (ch0 + t, 1.0),
            ],
            0.0,
        );
        // SOC dynamics: e[t+1] - e[t] - dt (eta_c ch - dis/eta_d) = 0.
        let mut dyn_entries = vec![
            (e_at(t + 1), 1.0),
            (ch0 + t, -dt_h * b.eta_charge),
            (dis0 + t, dt_h / b.eta_discharge),
        ];
        let rhs = if t == 0 {
            e_init
        } else {
            dyn_entries.push((e_at(t), -1.0));
            0.0
        };
        dyn_rows.push(eq.push(&dyn_entries, rhs));

        // Bounds.
        ineq.push(&[(c0 + t, 1.0)], pv);
        ineq.push(&[(c0 + t, -1.0)], 0.0);
        for (gi, g) in pr.groups.iter().enumerate() {
            if let Shed::Var(j) = shed[gi][t] {
                ineq.push(&[(j, 1.0)], g.shed.max_fraction());
                ineq.push(&[(j, -1.0)], 0.0);
            }
        }
        ineq.push(&[(ch0 + t, -1.0)], 0.0);
        ineq.push(&[(dis0 + t, -1.0)], 0.0);
        // SOC bounds on e[t+1].
        let tb = t + 1;
        let mut row = vec![(e_at(tb), 1.0)];
        if slack {
            row.push((s_max0 + t, -1.0));
        }
        let r = ineq.push(&row, e_max);
        ineq_meta.push((
            r,
            Meta {
                kind: ConstraintKind::SocMax,
                t,
                phase: None,
            },
        ));
        let mut row = vec![(e_at(tb), -1.0)];
        if slack {
            row.push((s_min0 + t, -1.0));
        }
        let r = ineq.push(&row, -e_min);
        ineq_meta.push((
            r,
            Meta {
                kind: ConstraintKind::SocMin,
                t,
                phase: None,
            },
        ));

        // PUF.
        if let Some(puf) = pr.puf_limit_at(t) {
            let lim = puf * rating;
            let o = [0, 1, 2].map(|k| pr.puf_offset(t, k) / pb);
            let o_avg = (o[0] + o[1] + o[2]) / 3.0;
            for k in 0..3 {
                for sign in [1.0, -1.0] {
                    let mut row: Vec<(usize, f64)> = (0..3)
                        .map(|j| (p(t, j), sign * (if j == k { 1.0 } else { 0.0 } - 1.0 / 3.0)))
                        .collect();
                    if slack {
                        row.push((s_puf0 + t, -1.0));
                    }
                    // sign (p_k - o_k - mean(p - o)) <= lim.
                    let r = ineq.push(&row, lim + sign * (o[k] - o_avg));
                    ineq_meta.push((
                        r,
                        Meta {
                            kind: ConstraintKind::Puf,
                            t,
                            phase: Some(k),
                        },
                    ));
                }
            }
        }
        // L1 ramp.
        if l1 && t >= ramp_first {
            for k in 0..3 {
                for sign in [1.0, -1.0] {
                    let mut row = vec![(p(t, k), sign), (r0 + 3 * t + k, -1.0)];
                    let rhs = if t == 0 {
                        sign * pr.initial_p_kw.expect("ramp_first = 0")[k] / pb
                    } else {
                        row.push((p(t - 1, k), -sign));
                        0.0
                    };
                    ineq.push(&row, rhs);
                }
            }
        }
        // Rating: || (P, Q) || <= S/3 per phase.
        let mut out = CircleRows {
            ineq: &mut ineq,
            ineq_meta: &mut ineq_meta,
            soc: &mut soc,
            soc_dims: &mut soc_dims,
            soc_meta: &mut soc_meta,
        };
        for k in 0..3 {
            let meta = Meta {
                kind: ConstraintKind::Rating,
                t,
                phase: Some(k),
            };
            let slack_col = slack.then_some(s_rat0 + 3 * t + k);
            let (pk, qk) = ([(p(t, k), 1.0)], [(qv(t, k), 1.0)]);
            push_circle(
                &mut out,
                pr.rating,
                (&pk, 0.0),
                (&qk, 0.0),
                rating,
                slack_col,
                meta,
            );
        }
        // Reserve: the operating point after the load rises and the PV falls, within the
        // short-time rating.
        if let Some(rs) = pr.reserve.filter(|r| t < r.intervals) {
            for k in 0..3 {
                // P' = P + r_L served_k + r_G (PV - c) / 3, Q' = Q + r_L served Q_k, as
                // entries over the variables and a constant.
                let mut dp: Vec<(usize, f64)> = vec![(p(t, k), 1.0)];
                let mut dq: Vec<(usize, f64)> = vec![(qv(t, k), 1.0)];
                let mut dp0 = rs.pv_drop * pv / 3.0;
                let mut dq0 = 0.0;
                for (gi, g) in pr.groups.iter().enumerate() {
                    let (d, dqk) = (g.p_kw[t][k] / pb, g.q_kvar[t][k] / pb);
                    let served = match shed[gi][t] {
                        Shed::Var(j) => {
                            dp.push((j, -rs.load_rise * d));
                            dq.push((j, -rs.load_rise * dqk));
                            1.0
                        }
                        Shed::Fixed(v) => 1.0 - v,
                    };
                    dp0 += rs.load_rise * served * d;
                    dq0 += rs.load_rise * served * dqk;
                }
                dp.push((c0 + t, -rs.pv_drop / 3.0));
                let meta = Meta {
                    kind: ConstraintKind::Reserve,
                    t,
                    phase: Some(k),
                };
                let slack_col = slack.then_some(s_rat0 + 3 * t + k);
                let radius = rs.s_phase_kva / pb;
                push_circle(
                    &mut out,
                    pr.rating,
                    (&dp, dp0),
                    (&dq, dq0),
                    radius,
                    slack_col,
                    meta,
                );
            }
        }
        // Sequence cone.
        if let Some(s) = pr.sequence_at(t) {
            let first = if slack {
                soc.push(&[(s_seq0 + t, -1.0)], s.bound)
            } else {
                soc.push(&[], s.bound)
            };
            for (row, off) in s.rows.iter().zip(&s.offset) {
                let e: Vec<(usize, f64)> = (0..3)
                    .map(|k| (p(t, k), -row[k] * pb))
                    .chain((0..3).map(|k| (qv(t, k), -row[3 + k] * pb)))
                    .collect();
                soc.push(&e, *off);
            }
            soc_dims.push(1 + s.rows.len());
            soc_meta.push((
                first,
                Meta {
                    kind: ConstraintKind::Sequence,
                    t,
                    phase: None,
                },
            ));
        }
        // BESS set point and node voltages.
        if let (Some(v0), Some(vr)) = (vset0, pr.vset) {
            ineq.push(&[(v0 + t, 1.0)], vr.max_pu);
            ineq.push(&[(v0 + t, -1.0)], -vr.min_pu);
        }
        if let Some(rows) = pr.voltage.get(t) {
            for vr in rows {
                // V = konst + sum_j a_j x_j over the free decisions.
                let mut konst = vr.v0_pu - vr.d_curtail * vr.c0_kw - vr.d_vset * vr.vset0_pu;
                entries.clear();
                for (gi, d) in vr.d_shed.iter().enumerate() {
                    konst -= d * vr.x0[gi];
                    match shed[gi][t] {
                        Shed::Var(j) => entries.push((j, *d)),
                        Shed::Fixed(v) => konst += d * v,
                    }
                }
                entries.push((c0 + t, vr.d_curtail * pb));
                match vset0 {
                    Some(v0) => entries.push((v0 + t, vr.d_vset)),
                    None => konst += vr.d_vset * vr.vset0_pu,
                }
                // The reserve's operating point (load up by r_L, PV down by r_G) keeps the
                // lower soft margin too: V' = V - r_L sum_g (1 - x_g) dV/dx_g
                // + r_G (PV - c) dV/dc.
                if let Some(rs) = pr
                    .reserve
                    .filter(|r| t < r.intervals && vr.margin_pu > 0.0 && vr.side.lower())
                {
                    let mut k1 = konst + rs.pv_drop * vr.d_curtail * pr.pv_avail_kw[t];
                    let mut row: Vec<(usize, f64)> = Vec::with_capacity(entries.len() + 1);
                    for (gi, d) in vr.d_shed.iter().enumerate() {
                        match shed[gi][t] {
                            Shed::Var(j) => {
                                k1 -= rs.load_rise * d;
                                row.push((j, -d * (1.0 + rs.load_rise)));
                            }
                            Shed::Fixed(v) => k1 -= rs.load_rise * (1.0 - v) * d,
                        }
                    }
                    row.push((c0 + t, -vr.d_curtail * pb * (1.0 - rs.pv_drop)));
                    if let Some(v0) = vset0 {
                        row.push((v0 + t, -vr.d_vset));
                    }
                    row.push((s_reserve0 + t, -MARGIN_UNIT_PU));
                    ineq.push(&row, k1 - vr.lo_pu - vr.margin_pu);
                }
                for upper in [true, false] {
                    if !vr.side.holds(upper) {
                        continue;
                    }
                    let sign = if upper { 1.0 } else { -1.0 };
                    // One row holds the limit and its soft margin: V within the limit less
                    // the margin, less what the interval's shortfall gives up (at most the
                    // margin, below), less the best-effort slack.
                    let mut row: Vec<(usize, f64)> =
                        entries.iter().map(|&(j, a)| (j, sign * a)).collect();
                    if vr.margin_pu > 0.0 {
                        row.push((s_margin0 + t, -MARGIN_UNIT_PU));
                    }
                    if slack {
                        row.push((s_volt0 + t, -1.0));
                    }
                    let rhs = if upper {
                        vr.hi_pu - vr.margin_pu - konst
                    } else {
                        konst - vr.lo_pu - vr.margin_pu
                    };
                    let r = ineq.push(&row, rhs);
                    ineq_meta.push((
                        r,
                        Meta {
                            kind: ConstraintKind::Voltage,
                            t,
                            phase: None,
                        },
                    ));
                }
            }
        }
    }
    // Terminal SOC.
    if let TerminalSoc::AtLeast { soc_pct } | TerminalSoc::Exactly { soc_pct } = b.terminal {
        let e_f = b.e_kwh * soc_pct / 100.0 / pb;
        if term_lo {
            let mut row = vec![(e_at(t_n), -1.0)];
            if slack {
                row.push((s_term_lo, -1.0));
            }
            let r = ineq.push(&row, -e_f);
            ineq_meta.push((
                r,
                Meta {
                    kind: ConstraintKind::TerminalSoc,
                    t: t_n - 1,
                    phase: None,
                },
            ));
        }
        if term_hi {
            let mut row = vec![(e_at(t_n), 1.0)];
            if slack {
                row.push((s_term_hi, -1.0));
            }
            let r = ineq.push(&row, e_f);
            ineq_meta.push((
                r,
                Meta {
                    kind: ConstraintKind::TerminalSoc,
                    t: t_n - 1,
                    phase: None,
                },
            ));
        }
    }
    if margin_any {
        // 0 <= shortfall <= the interval's least margin: beyond it, the limit itself.
        for t in 0..t_n {
            let margin = pr.voltage.get(t).map_or(0.0, |rows| {
                rows.iter()
                    .map(|r| r.margin_pu)
                    .filter(|&m| m > 0.0)
                    .fold(f64::INFINITY, f64::min)
            });
            ineq.push(&[(s_margin0 + t, -1.0)], 0.0);
            if reserve_rows {
                ineq.push(&[(s_reserve0 + t, -1.0)], 0.0);
            }
            if margin.is_finite() {
                ineq.push(&[(s_margin0 + t, 1.0)], margin / MARGIN_UNIT_PU);
            }
        }
    }
    // Soft SOC target: e[T] + shortfall >= target, shortfall >= 0.
    if let (Some(j), Some(st)) = (s_target, pr.soc_target) {
        ineq.push(
            &[(e_at(t_n), -1.0), (j, -1.0)],
            -b.e_kwh * st.soc_pct / 100.0 / pb,
        );
        ineq.push(&[(j, -1.0)], 0.0);
    }
    // Slack signs (and caps).
    let mut slack_vars: Vec<usize> = Vec::new();
    if slack {
        let mut all: Vec<usize> = Vec::new();
        all.extend(s_min0..s_min0 + t_n);
        all.extend(s_max0..s_max0 + t_n);
        all.push(s_term_lo);
        all.push(s_term_hi);
        if pr.puf_max.is_some() {
            all.extend(s_puf0..s_puf0 + t_n);
        }
        all.extend(s_rat0..s_rat0 + 3 * t_n);
        if seq_any {
            all.extend(s_seq0..s_seq0 + t_n);
        }
        if volt_any {
            all.extend(s_volt0..s_volt0 + t_n);
        }
        for &j in &all {
            ineq.push(&[(j, -1.0)], 0.0);
        }
        if let Some(caps) = caps {
            for (&j, &cap) in all.iter().zip(caps) {
                ineq.push(&[(j, 1.0)], cap);
            }
        }
        slack_vars = all;
    }

    // Assemble A = [eq; ineq; soc].
    let m_eq = eq.b.len();
    let m_in = ineq.b.len();
    let m_soc = soc.b.len();
    let m = m_eq + m_in + m_soc;
    let nnz = eq.trip.len() + ineq.trip.len() + soc.trip.len();
    let (mut ii, mut jj, mut vv) = (
        Vec::with_capacity(nnz),
        Vec::with_capacity(nnz),
        Vec::with_capacity(nnz),
    );
    for (off, rows) in [(0, &eq), (m_eq, &ineq), (m_eq + m_in, &soc)] {
        for &(r, c, v) in &rows.trip {
            ii.push(off + r);
            jj.push(c);
            vv.push(v);
        }
    }
    let a = CscMatrix::new_from_triplets(m, n, ii, jj, vv);
    let mut bvec = eq.b;
    bvec.extend(ineq.b);
    bvec.extend(soc.b);
    let mut cones = Vec::new();
    if m_eq > 0 {
        cones.push(SupportedConeT::ZeroConeT(m_eq));
    }
    if m_in > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(m_in));
    }
    for d in soc_dims {
        cones.push(SupportedConeT::SecondOrderConeT(d));
    }
    let (pi, pj, pv): (Vec<usize>, Vec<usize>, Vec<f64>) = {
        let mut pi = Vec::with_capacity(p_trip.len());
        let mut pj = Vec::with_capacity(p_trip.len());
        let mut pv = Vec::with_capacity(p_trip.len());
        for (r, c, v) in p_trip {
            // upper triangle: row <= col
            let (r, c) = if r <= c { (r, c) } else { (c, r) };
            pi.push(r);
            pj.push(c);
            pv.push(v);
        }
        (pi, pj, pv)
    };
    let pmat = CscMatrix::new_from_triplets(n, n, pi, pj, pv);
    let mut meta: Vec<(usize, Meta)> = ineq_meta.into_iter().map(|(r, x)| (m_eq + r, x)).collect();
    meta.extend(soc_meta.into_iter().map(|(r, x)| (m_eq + m_in + r, x)));
    Built {
        p: pmat,
        q,
        a,
        b: bvec,
        cones,
        n,
        c0,
        shed,
        ch0,
        dis0,
        meta,
        slack_vars,
        dyn_rows,
        vset0,
    }
}
