//! The real-time scheduler's re-solver: data updated in place in one clarabel solver give
//! the plan a fresh solve gives, bit for bit, and the same optimum as `solve_with`.

use ems::groups::ShedMode;
use ems::problem::{Bess, DispatchProblem, GroupSeries, Resolver, SocTarget, SolveOptions};

fn horizon(shift: usize) -> DispatchProblem {
    let t = 24;
    let f = |i: usize| 1.0 + 0.3 * (((i + shift) as f64) * 0.4).sin();
    let group = |name: &str, kw: f64, priority: f64, skew: [f64; 3]| GroupSeries {
        name: name.into(),
        priority,
        critical: false,
        shed: ShedMode::Continuous { max_fraction: 1.0 },
        p_kw: (0..t).map(|i| skew.map(|s| s * kw * f(i))).collect(),
        q_kvar: (0..t).map(|i| skew.map(|s| 0.3 * s * kw * f(i))).collect(),
    };
    let mut bess = Bess::new(2000.0, 4000.0);
    bess.soc_initial_pct = 40.0 + shift as f64;
    let mut p = DispatchProblem::new(
        300.0,
        vec![
            group("a", 400.0, 1.0, [1.0, 0.2, 0.1]),
            group("b", 300.0, 3.0, [0.1, 1.0, 0.3]),
            group("c", 300.0, 5.0, [0.3, 0.2, 1.0]),
        ],
        (0..t)
            .map(|i| 1500.0 * (((i + shift) as f64) * 0.2).cos().max(0.0))
            .collect(),
        bess,
    );
    p.puf_max = Some(0.3);
    p.loss_kw = vec![[10.0 + shift as f64, 8.0, 12.0]; t];
    p.soc_target = Some(SocTarget {
        soc_pct: 45.0,
        per_kwh: 2.0,
    });
    p
}

#[test]
fn updated_solver_equals_fresh_solver_bit_for_bit() {
    let mut kept = Resolver::new(SolveOptions::default());
    for shift in 0..6 {
        let pr = horizon(shift);
        let a = kept.solve(&pr).unwrap();
        let b = Resolver::new(SolveOptions::default()).solve(&pr).unwrap();
        assert_eq!(a.p_kw, b.p_kw, "shift {shift}");
        assert_eq!(a.shed_fraction, b.shed_fraction, "shift {shift}");
        assert_eq!(a.soc_kwh, b.soc_kwh, "shift {shift}");
        let c = pr.solve().unwrap();
        let (oa, oc) = (a.objective.total(), c.objective.total());
        assert!(
            (oa - oc).abs() <= 1e-5 * oc.abs().max(1.0),
            "shift {shift}: kept {oa} vs solve_with {oc}"
        );
        assert!(ems::problem::check_plan(&pr, &a, 1e-6)
            .violations
            .is_empty());
    }
    assert_eq!(kept.rebuilt, 1, "{kept:?}");
    assert_eq!(kept.updated, 5, "{kept:?}");
}
