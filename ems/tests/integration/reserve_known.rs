//! The per-phase reserve ([`ems::problem::Reserve`]) and the margins from the profiles'
//! within-interval variation ([`ems::variation`]), on cases whose answer is known:
//!
//! - a PV drop the continuous rating would carry but the short-time rating would not:
//!   the reserve sheds exactly what keeps the dropped point on the short-time circle,
//!   and the plan without it leaves that point outside (the overload it prevents);
//! - the same with a load rise instead, in the n-gon (LP) form of the rating;
//! - the checker flags a plan that breaks a reserve it was not solved with;
//! - the margins a flat profile gives are zero, a ramp's are its half span.

use ems::groups::ShedMode;
use ems::problem::{
    check_plan, Bess, ConstraintKind, DispatchProblem, GroupSeries, RatingModel, Reserve,
};
use ems::variation::Variation;

/// One 1-hour interval: 1500 kW balanced load (one continuous group), PV 3000 kW, a
/// 3 MVA BESS (1000 kVA per phase), 1330 kVA per phase short-time.
fn case(rating: RatingModel) -> DispatchProblem {
    let g = GroupSeries {
        name: "load".into(),
        priority: 1.0,
        critical: false,
        shed: ShedMode::Continuous { max_fraction: 1.0 },
        p_kw: vec![[1500.0; 3]],
        q_kvar: vec![[0.0; 3]],
    };
    let mut b = Bess::new(3000.0, 100_000.0);
    b.soc_initial_pct = 50.0;
    let mut pr = DispatchProblem::new(3600.0, vec![g], vec![3000.0], b);
    pr.rating = rating;
    pr
}

/// The reserve's operating point per phase, kW (Q is zero here).
fn dropped_p_kw(pr: &DispatchProblem, plan: &ems::problem::Plan, r: &Reserve) -> [f64; 3] {
    let x = plan.shed_fraction[0][0];
    let pv_used = pr.pv_avail_kw[0] - plan.curtail_kw[0];
    [0, 1, 2].map(|k| {
        plan.p_kw[0][k]
            + r.load_rise * (1.0 - x) * pr.groups[0].p_kw[0][k]
            + r.pv_drop * pv_used / 3.0
    })
}

#[test]
fn a_pv_drop_beyond_the_short_time_rating_is_shed_ahead() {
    let reserve = Reserve {
        load_rise: 0.0,
        pv_drop: 0.9,
        s_phase_kva: 1330.0,
        intervals: 1,
    };
    // Without the reserve: nothing shed, P = 1500 - 1000 = 500 kW per phase, and after a
    // 90 % PV drop the phase would carry 500 + 900 = 1400 kW > 1330 kVA.
    let pr = case(RatingModel::Cone);
    let plan = pr.solve().unwrap();
    assert!(plan.totals.shed_kwh < 1e-3, "{}", plan.totals.shed_kwh);
    let without = dropped_p_kw(&pr, &plan, &reserve);
    assert!((without[0] - 1400.0).abs() < 1e-3, "{without:?}");
    // With it: (1 - x) 1500 - 1000 + 900 = 1330, x = 70 / 1500 (70 kW per phase).
    let mut pr = case(RatingModel::Cone);
    pr.reserve = Some(reserve);
    let plan = pr.solve().unwrap();
    let x = plan.shed_fraction[0][0];
    assert!((x - 70.0 / 1500.0).abs() < 1e-6, "shed fraction {x}");
    for (k, p) in dropped_p_kw(&pr, &plan, &reserve).iter().enumerate() {
        assert!((p - 1330.0).abs() < 1e-3, "phase {k}: {p}");
    }
    assert!((plan.p_kw[0][0] - 430.0).abs() < 1e-3);
    let rep = check_plan(&pr, &plan, 1e-6);
    assert!(rep.violations.is_empty(), "{:?}", rep.violations);
    assert!(plan
        .binding
        .iter()
        .any(|b| b.constraint == ConstraintKind::Reserve));
}

#[test]
fn a_load_rise_is_reserved_in_the_polygon_form_too() {
    // 60 % load rise, no PV drop: unshed, P' = 1500 x 1.6 - 1000 = 1400 > 1330. In the
    // inscribed 32-gon the faces next to Q = 0 have normals at +-pi/32 and the offset
    // S' cos(pi/32), so at Q = 0 they hold P' <= S' exactly.
    let mut pr = case(RatingModel::Polygon { sides: 32 });
    pr.reserve = Some(Reserve {
        load_rise: 0.6,
        pv_drop: 0.0,
        s_phase_kva: 1330.0,
        intervals: 1,
    });
    let plan = pr.solve().unwrap();
    // (1 - x) 1500 x 1.6 - 1000 = 1330.
    let served = (1330.0 + 1000.0) / 1.6;
    let x = 1.0 - served / 1500.0;
    assert!(
        (plan.shed_fraction[0][0] - x).abs() < 1e-6,
        "{} vs {x}",
        plan.shed_fraction[0][0]
    );
    assert!(check_plan(&pr, &plan, 1e-6).violations.is_empty());
}

#[test]
fn the_checker_flags_a_plan_that_breaks_its_reserve() {
    let pr = case(RatingModel::Cone);
    let plan = pr.solve().unwrap();
    let mut with = pr.clone();
    with.reserve = Some(Reserve {
        load_rise: 0.0,
        pv_drop: 0.9,
        s_phase_kva: 1330.0,
        intervals: 1,
    });
    let rep = check_plan(&with, &plan, 1e-6);
    let v: Vec<_> = rep
        .violations
        .iter()
        .filter(|v| v.constraint == ConstraintKind::Reserve)
        .collect();
    assert_eq!(v.len(), 3, "{:?}", rep.violations);
    // 1400 - 1330 = 70 kVA beyond, on every phase.
    for x in v {
        assert!((x.amount - 70.0).abs() < 1e-3, "{x:?}");
    }
}

#[test]
fn flat_profiles_give_no_margin_and_a_ramp_its_half_span() {
    let flat = Variation::of_steps(&[100.0; 10], &[50.0; 10], 5, 60.0, 0.95, (0.95, 0.95));
    assert_eq!(flat.load_rise, 0.0);
    assert_eq!(flat.pv_drop, 0.0);
    assert!(flat.soc_dip_kwh.abs() < 1e-12 && flat.soc_rise_kwh.abs() < 1e-12);
    assert_eq!(flat.unbalance_factor(), 1.0);
    // Two intervals of a PV ramp 40..60 and 60..40 kW: drop 10/50 = 20 % in both.
    let pv = [40.0, 45.0, 50.0, 55.0, 60.0, 60.0, 55.0, 50.0, 45.0, 40.0];
    let v = Variation::of_steps(&[100.0; 10], &pv, 5, 60.0, 1.0, (1.0, 1.0));
    assert!((v.pv_drop - 0.2).abs() < 1e-12, "{}", v.pv_drop);
    // Net load 60..40 in the first interval: the running sums of (N - 50) kW-steps are
    // 10, 15, 15, 10, 0 (the stored energy dips 15 kW x 1 min below the line); 40..60 in
    // the second: -10, -15, -15, -10, 0 (it rises as much above it).
    assert!(
        (v.soc_dip_kwh - 15.0 / 60.0).abs() < 1e-12,
        "{}",
        v.soc_dip_kwh
    );
    assert!(
        (v.soc_rise_kwh - 15.0 / 60.0).abs() < 1e-12,
        "{}",
        v.soc_rise_kwh
    );
}
