//! The plan's marginal value of stored energy (the SOC-dynamics multipliers) against a
//! finite difference of the objective, and the soft SOC target and external shed
//! fixings the real-time scheduler relies on.

use ems::groups::ShedMode;
use ems::problem::{Bess, DispatchProblem, GroupSeries, SocTarget, TerminalSoc};

fn group(name: &str, kw: f64, priority: f64, t: usize) -> GroupSeries {
    GroupSeries {
        name: name.into(),
        priority,
        critical: false,
        shed: ShedMode::Continuous { max_fraction: 1.0 },
        p_kw: vec![[kw / 3.0; 3]; t],
        q_kvar: vec![[0.0; 3]; t],
    }
}

fn day(soc_initial_pct: f64) -> DispatchProblem {
    day_with(soc_initial_pct, 100.0)
}

fn day_with(soc_initial_pct: f64, high_kw: f64) -> DispatchProblem {
    let t = 12;
    let mut bess = Bess::new(2000.0, 4000.0);
    bess.soc_initial_pct = soc_initial_pct;
    bess.terminal = TerminalSoc::Free;
    DispatchProblem::new(
        3600.0,
        vec![group("low", 100.0, 1.0, t), group("high", high_kw, 10.0, t)],
        vec![0.0; t],
        bess,
    )
}

#[test]
fn soc_value_is_the_marginal_cost() {
    let p0 = day(50.0).solve().unwrap();
    let p1 = day(51.0).solve().unwrap();
    // One percent of 4000 kWh more at the start saves d objective.
    let fd = (p0.objective.total() - p1.objective.total()) / 40.0;
    let v = p0.soc_value_per_kwh[0];
    // 0.95 kWh delivered per kWh stored saves 0.95 kWh of the low group (priority 1),
    // less the throughput cost of delivering it.
    assert!(
        (fd - 0.95 * (1.0 - 0.02)).abs() < 2e-3,
        "finite difference {fd}"
    );
    assert!(
        (v - fd).abs() < 1e-3,
        "multiplier {v} vs finite difference {fd}"
    );
    assert_eq!(p0.soc_value_per_kwh.len(), 12);
}

#[test]
fn soft_target_trades_shedding_against_its_price() {
    // Cheap target: the battery is used down to its minimum, the target is missed.
    // 12 h of 100 kW (priority 1) and 50 kW (priority 10); 1600 kWh above the minimum.
    let mut p = day_with(50.0, 50.0);
    p.soc_target = Some(SocTarget {
        soc_pct: 30.0,
        per_kwh: 0.5,
    });
    let plan = p.solve().unwrap();
    assert!(
        (plan.soc_pct[12] - 10.0).abs() < 1e-4,
        "{}",
        plan.soc_pct[12]
    );
    assert!(plan.objective.soc_target > 0.0);
    // Dear target (above the low group's priority): low load is shed to keep it.
    p.soc_target = Some(SocTarget {
        soc_pct: 30.0,
        per_kwh: 2.0,
    });
    let plan = p.solve().unwrap();
    assert!(
        (plan.soc_pct[12] - 30.0).abs() < 1e-4,
        "{}",
        plan.soc_pct[12]
    );
    assert!(plan.totals.shed_kwh > 100.0);
    assert!(plan.objective.soc_target.abs() < 1e-6);
}

#[test]
fn fixed_shed_is_held() {
    let mut p = day(90.0);
    // Without fixing nothing is shed in the first hours (energy suffices early on).
    p.shed_fixed = vec![vec![None; 12], vec![None; 12]];
    p.shed_fixed[1][0] = Some(0.5);
    let plan = p.solve().unwrap();
    assert!((plan.shed_fraction[1][0] - 0.5).abs() < 1e-12);
    p.shed_fixed[1][0] = Some(1.5);
    assert!(p.solve().is_err());
}
