//! Dispatch problems with known answers (docs/DESIGN.md section 6, issue 5 section 6). Every
//! returned plan also passes the independent checker to 1e-6 per unit.

use ems::groups::{Phase, ShedMode};
use ems::problem::{
    check_plan, Bess, ConstraintKind, DispatchProblem, GroupSeries, PlanStatus, Ramp, RatingModel,
    SequenceCone, TerminalSoc, Weights,
};

const S_KVA: f64 = 2000.0;
const E_KWH: f64 = 4000.0;

/// A group with the same demand in every interval.
fn flat(name: &str, p_kw: [f64; 3], q_kvar: [f64; 3], priority: f64, t: usize) -> GroupSeries {
    GroupSeries {
        name: name.into(),
        priority,
        critical: false,
        shed: ShedMode::Continuous { max_fraction: 1.0 },
        p_kw: vec![p_kw; t],
        q_kvar: vec![q_kvar; t],
    }
}

fn balanced(name: &str, kw: f64, priority: f64, t: usize) -> GroupSeries {
    flat(name, [kw / 3.0; 3], [0.0; 3], priority, t)
}

fn critical(mut g: GroupSeries) -> GroupSeries {
    g.critical = true;
    g
}

fn bess(soc_initial_pct: f64, terminal: TerminalSoc) -> Bess {
    let mut b = Bess::new(S_KVA, E_KWH);
    b.soc_initial_pct = soc_initial_pct;
    b.terminal = terminal;
    b
}

/// No ramp penalty, so that the known answers are exact.
fn exact_weights() -> Weights {
    Weights {
        ramp: Ramp::None,
        ..Weights::default()
    }
}

fn checked(p: &DispatchProblem) -> ems::problem::Plan {
    let plan = p.solve().unwrap();
    let rep = check_plan(p, &plan, 1e-6);
    assert!(
        rep.violations.is_empty() || plan.status == PlanStatus::WithSlack,
        "{:?}",
        rep.violations
    );
    println!(
        "status {:?}, {} solve(s), {} iterations, {:.1} ms in clarabel; residuals {:?}",
        plan.status,
        plan.solver.solves,
        plan.solver.iterations,
        1e3 * plan.solver.solve_time_s,
        rep.max_residual
    );
    plan
}

fn shed_kw(p: &DispatchProblem, plan: &ems::problem::Plan, g: usize, t: usize) -> f64 {
    plan.shed_fraction[g][t] * p.groups[g].p_kw[t].iter().sum::<f64>()
}

#[test]
fn enough_battery_nothing_shed_or_curtailed() {
    let t = 12;
    let pv = vec![
        0.0, 0.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 0.0, 0.0, 0.0, 0.0,
    ];
    let p = DispatchProblem::new(
        3600.0,
        vec![
            balanced("low", 300.0, 1.0, t),
            balanced("high", 300.0, 5.0, t),
        ],
        pv,
        bess(50.0, TerminalSoc::AtLeast { soc_pct: 10.0 }),
    );
    let plan = checked(&p);
    assert_eq!(plan.status, PlanStatus::Optimal);
    println!(
        "shed {:.3e} kWh, curtailed {:.3e} kWh, final SOC {:.3} %",
        plan.totals.shed_kwh, plan.totals.curtailed_kwh, plan.soc_pct[t]
    );
    assert!(plan.totals.shed_kwh < 1e-6 * plan.totals.demand_kwh);
    assert!(plan.totals.curtailed_kwh < 1e-6 * plan.totals.pv_avail_kwh);
    // SOC: 2000 - 2 x 600/0.95 + 6 x 400 x 0.95 - 4 x 600/0.95 kWh.
    let e_end = 2000.0 - 6.0 * 600.0 / 0.95 + 6.0 * 400.0 * 0.95;
    assert!(
        (plan.soc_kwh[t] - e_end).abs() < 1e-6 * E_KWH,
        "{} vs {e_end}",
        plan.soc_kwh[t]
    );
    assert!(
        plan.max_simultaneous_kw < 1e-6 * S_KVA,
        "{}",
        plan.max_simultaneous_kw
    );
}

#[test]
fn empty_battery_at_0700_sheds_exactly_the_deficit_lowest_priority_first() {
    let t = 6;
    let pv = vec![100.0, 200.0, 400.0, 900.0, 900.0, 900.0];
    let mut p = DispatchProblem::new(
        3600.0,
        vec![
            balanced("low", 300.0, 1.0, t),
            balanced("high", 300.0, 5.0, t),
        ],
        pv.clone(),
        bess(10.0, TerminalSoc::Free),
    );
    p.weights = exact_weights();
    p.loss_kw = vec![[5.0, 5.0, 5.0]; t];
    let plan = checked(&p);
    for (i, pv_kw) in pv.iter().enumerate() {
        let deficit = (600.0 + 15.0 - pv_kw).max(0.0);
        let low = shed_kw(&p, &plan, 0, i);
        let high = shed_kw(&p, &plan, 1, i);
        println!("interval {i}: deficit {deficit:.1} kW, shed low {low:.6} high {high:.6} kW");
        assert!((low + high - deficit).abs() < 1e-6 * S_KVA, "interval {i}");
        assert!(
            (low - deficit.min(300.0)).abs() < 1e-6 * S_KVA,
            "low first, interval {i}"
        );
    }
    // The surplus afterwards is stored, not curtailed.
    assert!(plan.totals.curtailed_kwh < 1e-6 * plan.totals.pv_avail_kwh);
    let stored = 3.0 * (900.0 - 615.0) * 0.95;
    assert!((plan.soc_kwh[t] - (400.0 + stored)).abs() < 1e-6 * E_KWH);
}

#[test]
fn full_battery_at_noon_curtails_exactly_the_surplus() {
    let t = 6; // 12:00-18:00
    let pv = vec![1500.0, 1500.0, 1200.0, 0.0, 0.0, 0.0];
    let mut p = DispatchProblem::new(
        3600.0,
        vec![
            balanced("low", 300.0, 1.0, t),
            balanced("high", 300.0, 5.0, t),
        ],
        pv.clone(),
        bess(90.0, TerminalSoc::Free),
    );
    p.start = Some("2019-06-21T12:00:00".into());
    p.weights = exact_weights();
    let plan = checked(&p);
    for (i, pv_kw) in pv.iter().enumerate() {
        let surplus = (pv_kw - 600.0).max(0.0);
        println!(
            "interval {i}: surplus {surplus:.1} kW, curtailed {:.6} kW",
            plan.curtail_kw[i]
        );
        assert!(
            (plan.curtail_kw[i] - surplus).abs() < 1e-6 * S_KVA,
            "interval {i}"
        );
    }
    assert!(plan.totals.shed_kwh < 1e-6 * plan.totals.demand_kwh);
    // Simultaneous charge and discharge would dump the surplus without curtailing; the
    // throughput weight makes it unprofitable, and it does not occur.
    println!(
        "max simultaneous charge/discharge in the raw solution: {:.3e} kW",
        plan.max_simultaneous_kw
    );
    assert!(plan.max_simultaneous_kw < 1e-6 * S_KVA);
}

#[test]
fn weights_that_would_allow_energy_dumping_are_rejected() {
    let t = 2;
    let mut p = DispatchProblem::new(
        3600.0,
        vec![balanced("g", 300.0, 1.0, t)],
        vec![0.0; t],
        bess(50.0, TerminalSoc::Free),
    );
    p.weights.throughput_per_kwh = 0.1 * (1.0 - 0.9025) / (1.0 + 0.9025) * 0.99;
    let e = p.solve().unwrap_err();
    println!("{e}");
    assert!(e.to_string().contains("throughput_per_kwh"));
}

#[test]
fn puf_limit_binding_sheds_the_predicted_amount_on_the_heavy_phase() {
    let t = 3;
    // a: 600 kW sheddable, b and c: 200 kW critical; PV 0.
    let groups = vec![
        flat("heavy_a", [600.0, 0.0, 0.0], [0.0; 3], 1.0, t),
        critical(flat("b", [0.0, 200.0, 0.0], [0.0; 3], 1.0, t)),
        critical(flat("c", [0.0, 0.0, 200.0], [0.0; 3], 1.0, t)),
    ];
    // 90 % of 4 MWh covers the 3 x 900 kWh / 0.95 the BESS delivers.
    let mut p = DispatchProblem::new(3600.0, groups, vec![0.0; t], bess(90.0, TerminalSoc::Free));
    p.weights = exact_weights();
    p.puf_max = Some(0.3);
    let plan = checked(&p);
    // P_a - avg = (800 - 2 s)/3 <= 0.3 x 2000/3 = 200  =>  s = 100 kW.
    for i in 0..t {
        let s = shed_kw(&p, &plan, 0, i);
        println!(
            "interval {i}: shed on a {s:.6} kW (predicted 100), PUF {:.6}",
            plan.puf[i]
        );
        assert!((s - 100.0).abs() < 1e-6 * S_KVA);
        assert!((plan.puf[i] - 0.3).abs() < 1e-6);
    }
    let b = plan
        .binding
        .iter()
        .find(|b| b.constraint == ConstraintKind::Puf)
        .expect("PUF binding");
    println!("binding: {b:?}");
    assert_eq!(
        (b.first_interval, b.last_interval, b.phase),
        (0, t - 1, Some(Phase::A))
    );
}

#[test]
fn rating_cone_binding_sheds_the_predicted_fraction_and_the_polygon_is_conservative() {
    let t = 2;
    let groups = vec![flat("a", [600.0, 0.0, 0.0], [400.0, 0.0, 0.0], 1.0, t)];
    let mut p = DispatchProblem::new(3600.0, groups, vec![0.0; t], bess(80.0, TerminalSoc::Free));
    p.weights = exact_weights();
    let plan = checked(&p);
    let s_load = 600f64.hypot(400.0);
    let x = 1.0 - (S_KVA / 3.0) / s_load;
    println!(
        "cone: shed fraction {:.9} (predicted {x:.9})",
        plan.shed_fraction[0][0]
    );
    assert!((plan.shed_fraction[0][0] - x).abs() < 1e-6);
    assert!(plan
        .binding
        .iter()
        .any(|b| b.constraint == ConstraintKind::Rating));
    // Inscribed 16-gon: the facet normals are at (2i + 1) 11.25 deg; the load direction
    // (33.69 deg) meets the facet whose normal is at 33.75 deg, so the limit along it is
    // (S/3) cos(pi/16) / cos(33.69 - 33.75 deg).
    p.rating = RatingModel::Polygon { sides: 16 };
    let plan16 = checked(&p);
    let phi = 400f64.atan2(600.0);
    let th = 33.75f64.to_radians();
    let lim = (S_KVA / 3.0) * (std::f64::consts::PI / 16.0).cos() / (phi - th).cos();
    let x16 = 1.0 - lim / s_load;
    println!(
        "16-gon: shed fraction {:.9} (predicted {x16:.9})",
        plan16.shed_fraction[0][0]
    );
    assert!((plan16.shed_fraction[0][0] - x16).abs() < 1e-6);
}

#[test]
fn sequence_cone_hook_limits_the_affine_outputs() {
    let t = 2;
    let groups = vec![
        flat("a", [400.0, 0.0, 0.0], [0.0; 3], 1.0, t),
        critical(flat("b", [0.0, 200.0, 0.0], [0.0; 3], 1.0, t)),
        critical(flat("c", [0.0, 0.0, 300.0], [0.0; 3], 1.0, t)),
    ];
    let mut p = DispatchProblem::new(3600.0, groups, vec![0.0; t], bess(80.0, TerminalSoc::Free));
    p.weights = exact_weights();
    // ||(P_a - P_b, 0)|| <= 100 kW  =>  P_a <= 300 kW  =>  shed 100 kW.
    p.sequence = vec![SequenceCone {
        name: "pa_minus_pb_kw".into(),
        rows: vec![[1.0, -1.0, 0.0, 0.0, 0.0, 0.0], [0.0; 6]],
        offset: vec![0.0, 0.0],
        bound: 100.0,
    }];
    let plan = checked(&p);
    let s = shed_kw(&p, &plan, 0, 0);
    println!("sequence cone: shed {s:.6} kW (predicted 100)");
    assert!((s - 100.0).abs() < 1e-6 * S_KVA);
    assert!(plan
        .binding
        .iter()
        .any(|b| b.constraint == ConstraintKind::Sequence));
}

#[test]
fn infeasible_terminal_soc_returns_a_plan_naming_the_binding_constraint() {
    let t = 12;
    let mut p = DispatchProblem::new(
        3600.0,
        vec![
            balanced("low", 300.0, 1.0, t),
            balanced("high", 300.0, 5.0, t),
        ],
        vec![0.0; t],
        bess(20.0, TerminalSoc::AtLeast { soc_pct: 90.0 }),
    );
    p.weights = exact_weights();
    let plan = checked(&p);
    assert_eq!(plan.status, PlanStatus::WithSlack);
    println!("statuses {:?}", plan.solver.statuses);
    let v = &plan.violations[0];
    println!("binding: {v}");
    assert_eq!(v.constraint, ConstraintKind::TerminalSoc);
    assert_eq!(v.interval, t - 1);
    // No PV: nothing can charge the battery, every load is shed to keep what is stored,
    // and the terminal SOC falls short by (90 - 20) % of 4000 kWh.
    assert!((v.amount - 2800.0).abs() < 1e-6 * E_KWH, "{}", v.amount);
    assert!((plan.totals.shed_kwh - plan.totals.demand_kwh).abs() < 1e-6 * plan.totals.demand_kwh);
    assert_eq!(plan.violations.len(), 1, "{:?}", plan.violations);

    // With a critical load the shortfall grows by its energy over the discharge efficiency.
    p.groups.push(critical(balanced("crit", 150.0, 1.0, t)));
    let plan = checked(&p);
    let v = &plan.violations[0];
    let want = 2800.0 + 150.0 * 12.0 / 0.95;
    println!("with 150 kW critical: {v} (predicted {want:.3} kWh)");
    assert_eq!(v.constraint, ConstraintKind::TerminalSoc);
    assert!((v.amount - want).abs() < 1e-6 * E_KWH);
}

#[test]
fn critical_load_above_the_rating_names_the_rating_and_its_interval() {
    let t = 4;
    let mut crit = critical(flat("crit", [700.0, 0.0, 0.0], [0.0; 3], 1.0, t));
    crit.p_kw[2] = [800.0, 0.0, 0.0];
    let mut p = DispatchProblem::new(
        1800.0,
        vec![crit, balanced("g", 300.0, 1.0, t)],
        vec![0.0; t],
        bess(80.0, TerminalSoc::Free),
    );
    p.weights = exact_weights();
    let plan = checked(&p);
    assert_eq!(plan.status, PlanStatus::WithSlack);
    let v = &plan.violations[0];
    println!(
        "worst: {v}; all: {:?}",
        plan.violations
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        (v.constraint, v.interval, v.phase),
        (ConstraintKind::Rating, 2, Some(Phase::A))
    );
    assert!((v.amount - (800.0 - S_KVA / 3.0)).abs() < 1e-6 * S_KVA);
    assert_eq!(plan.violations.len(), t);
}

/// Two intervals of a block group (blocks 0.25, 0.25, 0.5 of 300 kW, priority 1) and a
/// continuous group (300 kW, priority 5) against 420 kW of PV, the battery at its
/// minimum: 180 kW to shed.
fn blocks_case() -> DispatchProblem {
    let t = 2;
    let mut blocks = balanced("blocks", 300.0, 1.0, t);
    blocks.shed = ShedMode::Blocks {
        sizes: vec![0.25, 0.25, 0.5],
    };
    let cont = balanced("cont", 300.0, 5.0, t);
    let mut p = DispatchProblem::new(
        3600.0,
        vec![blocks, cont],
        vec![420.0; t],
        bess(10.0, TerminalSoc::Free),
    );
    p.weights = exact_weights();
    p
}

#[test]
fn blocks_are_rounded_in_priority_order_and_the_gap_is_reported() {
    let p = blocks_case();
    let plan = checked(&p);
    // Deficit 180 kW: relaxed, the block group sheds 0.6 (cost 180 per h); rounded to the
    // nearest level 0.5 (150 kW) the continuous group sheds the other 30 kW at 5 /kWh.
    let r = plan.rounding.as_ref().unwrap();
    println!(
        "rounding {r:?}; fractions {:?} {:?}",
        plan.shed_fraction[0], plan.shed_fraction[1]
    );
    assert!((plan.shed_fraction[0][0] - 0.5).abs() < 1e-9);
    assert!((plan.shed_fraction[1][0] - 0.1).abs() < 1e-6);
    assert!((r.relaxed_objective - 2.0 * 180.0).abs() < 1e-5);
    assert!((r.rounded_objective - 2.0 * 300.0).abs() < 1e-5);
    assert!((r.relative_gap - 120.0 / 180.0).abs() < 1e-6);
}

/// Rounding at the levels of a relaxed plan in one solve (`solve_at_levels`), against the
/// relaxed solve and its rounding (`solve_with`) on the same case: the same plan (block
/// group at 0.5, continuous at 0.1) and gap. With a second block group at another
/// priority it does not apply (`None`: the levels' order could matter), nor when the
/// rounded problem is infeasible.
#[test]
fn rounding_at_the_levels_of_a_relaxed_plan_is_the_rounding_in_one_solve() {
    let t = 2;
    let p = blocks_case();
    let opts = ems::problem::SolveOptions::default();
    let relaxed = p.solve_relaxed(&opts).unwrap().plan().clone();
    assert!((relaxed.shed_fraction[0][0] - 0.6).abs() < 1e-6);
    let at = p
        .solve_at_levels(&relaxed, &opts)
        .unwrap()
        .expect("one priority");
    let rounded = checked(&p);
    assert_eq!(at.solver.solves, 1);
    for g in 0..2 {
        for k in 0..t {
            assert!(
                (at.shed_fraction[g][k] - rounded.shed_fraction[g][k]).abs() < 1e-7,
                "group {g} interval {k}: {} against {}",
                at.shed_fraction[g][k],
                rounded.shed_fraction[g][k]
            );
        }
    }
    assert_eq!(at.shed_fraction[0][0], 0.5);
    let (ra, rr) = (at.rounding.unwrap(), rounded.rounding.unwrap());
    assert!(
        (ra.relative_gap - rr.relative_gap).abs() < 1e-6,
        "{ra:?} {rr:?}"
    );
    // Two block priorities: not this way.
    let mut other = p.groups[0].clone();
    other.name = "other".into();
    other.priority = 2.0;
    let mut two = p.clone();
    two.groups.push(other);
    let relaxed2 = two.solve_relaxed(&opts).unwrap().plan().clone();
    assert!(two.solve_at_levels(&relaxed2, &opts).unwrap().is_none());
    // Levels that cannot be served (block group held at 0 where 180 kW must go, the
    // continuous group capped at 0.1): infeasible, so `None`.
    let mut capped = p.clone();
    capped.groups[1].shed = ShedMode::Continuous { max_fraction: 0.1 };
    let mut low = relaxed.clone();
    low.shed_fraction[0] = vec![0.1; t];
    assert!(capped.solve_at_levels(&low, &opts).unwrap().is_none());
}

#[test]
fn checker_catches_a_tampered_plan_and_json_round_trips() {
    let t = 4;
    let p = DispatchProblem::new(
        3600.0,
        vec![balanced("g", 900.0, 1.0, t)],
        vec![300.0; t],
        bess(50.0, TerminalSoc::Free),
    );
    let plan = checked(&p);
    let mut bad = plan.clone();
    bad.p_kw[1][2] += 1.0;
    let rep = check_plan(&p, &bad, 1e-6);
    assert!(rep
        .violations
        .iter()
        .any(|v| v.constraint == ConstraintKind::BalanceP
            && v.interval == 1
            && v.phase == Some(Phase::C)));
    let mut bad = plan.clone();
    bad.soc_kwh[3] -= 1.0;
    let rep = check_plan(&p, &bad, 1e-6);
    assert!(rep
        .violations
        .iter()
        .any(|v| v.constraint == ConstraintKind::SocDynamics));
    let back = DispatchProblem::from_json(&p.to_json()).unwrap();
    assert_eq!(back, p);
}

#[test]
fn quadratic_ramp_and_initial_power_are_accepted() {
    let t = 8;
    let pv = vec![0.0, 200.0, 800.0, 1200.0, 1200.0, 800.0, 200.0, 0.0];
    let mut p = DispatchProblem::new(
        1800.0,
        vec![balanced("g", 600.0, 1.0, t)],
        pv,
        bess(50.0, TerminalSoc::Exactly { soc_pct: 50.0 }),
    );
    p.weights.ramp = Ramp::Quadratic { per_kw2: 1e-6 };
    p.initial_p_kw = Some([200.0; 3]);
    let plan = checked(&p);
    assert_eq!(plan.status, PlanStatus::Optimal);
    assert!((plan.soc_pct[t] - 50.0).abs() < 1e-6 * 100.0);
}

/// Losses that move with the decisions (`DispatchProblem::loss_slope`): a phase rating
/// of S/3 = 666.7 kVA against 900 kW a phase of demand and 30 kW of losses that fall by
/// 20 kW when the whole group is shed. The rating binds at `900 (1 - x) + 30 - 20 x =
/// 666.7`, so `x = 263.3 / 920 = 0.28623` (with constant losses it would be `263.3 /
/// 900 = 0.29259`); the balance the checker recomputes holds the slope too.
#[test]
fn losses_moving_with_the_shedding_set_the_shed_fraction() {
    let t = 1;
    let g = flat("g", [900.0; 3], [0.0; 3], 1.0, t);
    let mut p = DispatchProblem::new(300.0, vec![g], vec![0.0], bess(50.0, TerminalSoc::Free));
    p.weights = exact_weights();
    p.loss_kw = vec![[30.0; 3]];
    let slope = ems::problem::LossSlope {
        x0: vec![0.0],
        c0_kw: 0.0,
        vset0_pu: 1.0,
        dp_shed_kw: vec![[-20.0; 3]],
        dq_shed_kvar: vec![[0.0; 3]],
        dp_curtail: [0.0; 3],
        dq_curtail: [0.0; 3],
        dp_vset_kw: [0.0; 3],
        dq_vset_kvar: [0.0; 3],
    };
    let rating = S_KVA / 3.0;
    let with = |slope: Option<ems::problem::LossSlope>| {
        let mut p = p.clone();
        p.loss_slope = vec![slope];
        checked(&p).shed_fraction[0][0]
    };
    let x = with(Some(slope.clone()));
    let x_const = with(None);
    let want = (930.0 - rating) / 920.0;
    let want_const = (930.0 - rating) / 900.0;
    println!("shed {x:.6} (want {want:.6}); constant losses {x_const:.6} (want {want_const:.6})");
    assert!((x - want).abs() < 1e-5, "shed {x} want {want}");
    assert!(
        (x_const - want_const).abs() < 1e-5,
        "shed {x_const} want {want_const}"
    );
    // A slope of the wrong length is refused, naming the field.
    let mut bad = p.clone();
    bad.loss_slope = vec![Some(slope.clone()), None];
    let e = bad.solve().unwrap_err().to_string();
    assert!(e.contains("loss_slope"), "{e}");
    let mut bad = p.clone();
    let mut s = slope;
    s.dp_shed_kw[0][1] = f64::NAN;
    bad.loss_slope = vec![Some(s)];
    let e = bad.solve().unwrap_err().to_string();
    assert!(e.contains("loss_slope[0]"), "{e}");
}

/// The proximal term about the linearisation point (`DispatchProblem::proximal_weight`).
/// Two groups of one priority, 450 kW a phase each, against a phase rating of
/// S/3 = 666.7 kVA: `x_a + x_b = 233.3 / 450 = 0.51852` is all the problem asks, any
/// split costs the same. About the point (0.5, 0) the term picks the split nearest it,
/// `x_a - 0.5 = x_b`: (0.50926, 0.00926). About the point (0.2, 0.3) it is
/// (0.20926, 0.30926). With one group worth more, its point at the optimum
/// (`x_a = 0.51852, x_b = 0`) is a fixed point: the term leaves it where it is, and from
/// (0, 0.5) the move to it is worth more than the term holds back.
#[test]
fn the_proximal_term_keeps_the_split_nearest_the_point() {
    let t = 1;
    let slope = |x0: [f64; 2]| ems::problem::LossSlope {
        x0: x0.to_vec(),
        c0_kw: 0.0,
        vset0_pu: 1.0,
        dp_shed_kw: vec![[0.0; 3]; 2],
        dq_shed_kvar: vec![[0.0; 3]; 2],
        dp_curtail: [0.0; 3],
        dq_curtail: [0.0; 3],
        dp_vset_kw: [0.0; 3],
        dq_vset_kvar: [0.0; 3],
    };
    let need = (900.0 - S_KVA / 3.0) / 450.0;
    let solve = |prio_b: f64, x0: [f64; 2], weight: f64| {
        let groups = vec![
            flat("a", [450.0; 3], [0.0; 3], 1.0, t),
            flat("b", [450.0; 3], [0.0; 3], prio_b, t),
        ];
        let mut p = DispatchProblem::new(300.0, groups, vec![0.0], bess(50.0, TerminalSoc::Free));
        p.weights = exact_weights();
        p.loss_slope = vec![Some(slope(x0))];
        p.proximal_weight = weight;
        let plan = checked(&p);
        [plan.shed_fraction[0][0], plan.shed_fraction[1][0]]
    };
    for (x0, want) in [
        ([0.5, 0.0], [0.5 + (need - 0.5) / 2.0, (need - 0.5) / 2.0]),
        (
            [0.2, 0.3],
            [0.2 + (need - 0.5) / 2.0, 0.3 + (need - 0.5) / 2.0],
        ),
    ] {
        let x = solve(1.0, x0, 0.1);
        println!("about {x0:?}: shed {x:?}, want {want:?}");
        for g in 0..2 {
            assert!(
                (x[g] - want[g]).abs() < 1e-5,
                "about {x0:?}: {x:?}, want {want:?}"
            );
        }
    }
    // A fixed point stays: b worth twice a, the point at the optimum.
    let x = solve(2.0, [need, 0.0], 0.1);
    assert!((x[0] - need).abs() < 1e-5 && x[1].abs() < 1e-5, "{x:?}");
    // A move worth more than the term goes the whole way: from (0, 0.5), stationarity
    // `1 + 0.1 x_a = 2 + 0.2 (x_b - 0.5)` has no split with x_b >= 0, so (0.51852, 0).
    let x = solve(2.0, [0.0, 0.5], 0.1);
    assert!((x[0] - need).abs() < 1e-5 && x[1].abs() < 1e-5, "{x:?}");
    // A negative or non-finite weight is refused, naming the field.
    for w in [-0.1, f64::NAN] {
        let groups = vec![flat("a", [450.0; 3], [0.0; 3], 1.0, t)];
        let mut p = DispatchProblem::new(300.0, groups, vec![0.0], bess(50.0, TerminalSoc::Free));
        p.proximal_weight = w;
        let e = p.solve().unwrap_err().to_string();
        assert!(e.contains("proximal_weight"), "{e}");
    }
}
