//! Day-ahead plans on the islanded IEEE 123 feeder with the plant in the loop: every plan
//! passes the independent feasibility check, and its BESS P and Q per phase agree with a
//! plant power flow of the planned operating point within 1 % of the rating.

use ems::day_ahead;
use ems::problem::check_plan;
use ems::scenario::{LimitModel, Scenario};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scenario() -> Scenario {
    Scenario::from_file(&root().join("scenarios/ieee123-yyg-gt.toml")).unwrap()
}

fn check(d: &day_ahead::DayAhead) {
    let rep = check_plan(&d.problem, &d.plan, 1e-6);
    assert!(rep.violations.is_empty(), "{:?}", rep.violations);
    let s3 = d.problem.bess.phase_rating_kva();
    for (t, pl) in d.plant.iter().enumerate() {
        for k in 0..3 {
            let dp = (pl.p_kw[k] - d.plan.p_kw[t][k]).abs();
            let dq = (pl.q_kvar[k] - d.plan.q_kvar[t][k]).abs();
            assert!(
                dp < 0.01 * s3,
                "interval {t} phase {k}: P plan {} plant {}",
                d.plan.p_kw[t][k],
                pl.p_kw[k]
            );
            assert!(
                dq < 0.01 * s3,
                "interval {t} phase {k}: Q plan {} plant {}",
                d.plan.q_kvar[t][k],
                pl.q_kvar[k]
            );
        }
    }
    // Served + shed = demand.
    let t = &d.plan.totals;
    assert!((t.served_kwh + t.shed_kwh - t.demand_kwh).abs() < 1e-6 * t.demand_kwh);
}

/// The shipped summer day with the `puf` limit, checked.
fn summer_puf_plan(s: &Scenario) -> day_ahead::DayAhead {
    let d = day_ahead::plan(
        s,
        &root().join("profiles/load_ckt24_summer_peak_day.csv"),
        &root().join("profiles/pv_tmy3_greensboro_clear_summer.csv"),
        Some(LimitModel::Puf),
    )
    .unwrap();
    check(&d);
    d
}

#[test]
fn puf_plan_is_feasible_and_matches_the_plant() {
    let s = scenario();
    let d = summer_puf_plan(&s);
    let lim = d.puf_limit.unwrap();
    assert!(d.plan.puf.iter().all(|&p| p <= lim + 1e-6));
    assert!(
        d.problem.loss_kw.len() == d.problem.intervals(),
        "plant losses fed back"
    );
    // Losses are positive on the day and a few percent of the load.
    let loss: f64 = d.problem.loss_kw.iter().flatten().sum::<f64>() * d.problem.dt_h();
    assert!(
        loss > 0.0 && loss < 0.1 * d.plan.totals.served_kwh,
        "losses {loss} kWh"
    );
}

#[test]
fn sequence_plan_keeps_the_plant_vuf_within_its_limit() {
    let s = scenario();
    let d = day_ahead::plan(
        &s,
        &root().join("profiles/load_ckt24_winter_peak_day.csv"),
        &root().join("profiles/pv_tmy3_greensboro_clear_winter.csv"),
        Some(LimitModel::Sequence),
    )
    .unwrap();
    check(&d);
    let max_vuf = d.plant.iter().map(|p| p.vuf_pct).fold(0.0, f64::max);
    // The cone is linearised at each interval's operating point: allow 0.05 points.
    assert!(max_vuf <= s.ems.vuf_limit_pct + 0.05, "max VUF {max_vuf} %");
}

/// On the load basis the planner constrains the PUF of the net demand (the meter's phase
/// powers less the grounding transformer's, fed back from the plant): the plant's own
/// load-basis PUF stays at the limit within the coupling tolerance, and its VUF within
/// the VUF limit on every interval.
#[test]
fn load_basis_plan_keeps_the_plant_within_its_limits() {
    let mut s = scenario();
    s.ems.puf_basis = ems::scenario::PufBasis::Load;
    s.ems.window_start = "10:00".into();
    s.ems.window_end = "14:00".into();
    let d = summer_puf_plan(&s);
    let lim = d.puf_limit.unwrap();
    // The load-basis limit of Y-Yg+GT is above the meter's: the GT's exchange is not
    // counted against it.
    assert!(lim > 0.30 && lim < 0.40, "puf_load limit {lim}");
    assert_eq!(d.problem.puf_offset_kw.len(), d.problem.intervals());
    for (t, pl) in d.plant.iter().enumerate() {
        // 0.5 % of the rating on each phase moves PUF by at most 0.01.
        assert!(
            pl.puf_load <= lim + 0.01,
            "interval {t}: plant puf_load {}",
            pl.puf_load
        );
        assert!(
            (pl.puf_load - d.plan.puf[t]).abs() < 0.01,
            "interval {t}: plan {} plant {}",
            d.plan.puf[t],
            pl.puf_load
        );
        assert!(
            pl.vuf_pct <= s.ems.vuf_limit_pct,
            "interval {t}: VUF {}",
            pl.vuf_pct
        );
    }
}
