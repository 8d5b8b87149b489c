//! The dispatch LP against optima computed independently and stored in the repository:
//! `bench/results/ieee123_lp_3600s.json` is the 07:00-19:00 IEEE 123 problem at 1-hour
//! intervals with the rating as an inscribed 32-gon (the linear variant; written by
//! `cargo run --release -p ems --example day_ahead_bench -- --interval-s 3600 --export
//! bench/results`), and `bench/results/highs_lp.json` and `cvxpy_dispatch.json` hold
//! what HiGHS (its own formulation in physical units, `bench/highs_lp.py`) and CVXPY
//! with Clarabel (`bench/cvxpy_dispatch.py`) found for it, with their versions and date.
//! clarabel here must reach the same optimum.

use ems::problem::{check_plan, DispatchProblem, SolveOptions};
use std::path::{Path, PathBuf};

fn results() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/results")
}

fn stored(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(results().join(name)).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Bound: clarabel stops at a relative duality gap of `SolveOptions::tol` = 1e-8, HiGHS's
/// simplex at its 1e-9 feasibility tolerances (an exact vertex otherwise), CVXPY's
/// Clarabel at its default 1e-8 gap; so the optima agree to 1e-8 relative at worst
/// (measured: 7.7e-12 against HiGHS, 8.4e-11 against CVXPY).
const REL_TOL: f64 = 1e-8;

#[test]
fn dispatch_lp_reaches_the_stored_highs_and_cvxpy_optima() {
    let name = "ieee123_lp_3600s.json";
    let path = results().join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let p = DispatchProblem::from_json(&text).unwrap();
    assert_eq!(p.intervals(), 12);
    let plan = p
        .solve_with(&SolveOptions {
            round_blocks: false,
            ..SolveOptions::default()
        })
        .unwrap();
    let rep = check_plan(&p, &plan, 1e-6);
    assert!(rep.violations.is_empty(), "{:?}", rep.violations);
    let ours = plan.objective.total();
    for (file, solver) in [("highs_lp.json", "HiGHS"), ("cvxpy_dispatch.json", "CVXPY")] {
        let r = stored(file);
        // The stored result is of this very file.
        assert_eq!(r["problem"], name, "{file}");
        assert_eq!(
            r["problem_bytes"].as_u64().unwrap(),
            text.len() as u64,
            "{file}"
        );
        assert!(
            r["versions"].as_object().unwrap().len() >= 2 && r["date_utc"].is_string(),
            "{file}: versions and date"
        );
        let theirs = r["objective"].as_f64().unwrap();
        let rel = (ours - theirs).abs() / theirs.abs();
        println!("{solver}: {theirs:.10} (stored {}), clarabel {ours:.10}: relative difference {rel:.1e}", r["date_utc"]);
        assert!(
            rel < REL_TOL,
            "{solver}: {theirs} vs clarabel {ours} ({rel:e})"
        );
    }
}
