//! Speed check of the day-ahead dispatch on IEEE 123 (no criterion; timings are printed,
//! never asserted). Builds the 07:00-19:00 problem from the real profiles, solves it at
//! each requested interval, checks the plan, and optionally exports the problems as JSON
//! for `bench/highs_lp.py` and `bench/cvxpy_dispatch.py`.
//!
//! ```text
//! cargo run --release -p ems --example day_ahead_bench -- [--interval-s 300,60]
//!     [--repeat 5] [--export DIR] [--load FILE] [--pv FILE] [--no-round]
//!     [--soc-pct INITIAL,FINAL_MIN]
//! ```
//!
//! Problem: the default IEEE 123 groups (ems::groups), the load multiplier profile on
//! the feeder's nominal loads, PV = profile x 5000 kW, BESS 2 MVA / 4 MWh, SOC 10-90 %,
//! 50 % at 07:00 and at least 50 % at 19:00 (`--soc-pct`), efficiencies 0.95, PUF <= 0.55 (Y-Yg + GT),
//! feeder reactive balance = minus the capacitors' rated kvar, losses 0 (the plant
//! coupling is not in yet). Two variants: `socp` (rating cone, L1 ramp) and `lp` (rating
//! as an inscribed 32-gon, L1 ramp), the one HiGHS checks.

use ems::groups::{
    capacitor_kvar_per_phase, demand_from_profile, ieee123_default_groups, nominal_per_phase,
};
use ems::problem::{
    check_plan, Bess, DispatchProblem, Plan, RatingModel, SolveOptions, TerminalSoc,
};
use ems::profile::{read_profile, ProfileKind};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn problem(
    load: &Path,
    pv: &Path,
    dt_s: f64,
    rating: RatingModel,
    soc: (f64, f64),
) -> DispatchProblem {
    let net = plant::dss::read_file(&root().join("scenarios/ieee123/IEEE123Master.dss"))
        .expect("IEEE 123")
        .network;
    let nominal = nominal_per_phase(&net, &ieee123_default_groups()).expect("groups");
    let load = read_profile(load, ProfileKind::LoadPerUnit).expect("load profile");
    let pv = read_profile(pv, ProfileKind::PvPerUnit).expect("PV profile");
    let w = load.default_window();
    let load_r = load.resample(&w, dt_s).expect("resample load");
    let pv_r = pv
        .resample(&pv.default_window(), dt_s)
        .expect("resample PV");
    let demand = demand_from_profile(&nominal, &load_r).expect("demand");
    let mut bess = Bess::new(2000.0, 4000.0);
    bess.soc_initial_pct = soc.0;
    bess.terminal = TerminalSoc::AtLeast { soc_pct: soc.1 };
    let mut p =
        DispatchProblem::from_demand(dt_s, &demand, pv_r.pv_available_kw(5000.0).unwrap(), bess);
    p.start = Some(w.start.format("%Y-%m-%dT%H:%M:%S").to_string());
    let cap = capacitor_kvar_per_phase(&net);
    p.q_feeder_kvar = vec![[-cap[0], -cap[1], -cap[2]]; p.intervals()];
    p.puf_max = Some(0.55);
    p.rating = rating;
    p
}

fn main() {
    let mut intervals = vec![300.0, 60.0];
    let mut repeat = 5;
    let mut export: Option<PathBuf> = None;
    let mut load = root().join("profiles/load_ckt24_summer_peak_day.csv");
    let mut pv = root().join("profiles/pv_opendss_1day_1s_solar2_1min.csv");
    let mut round = true;
    let mut soc = (50.0, 50.0);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--interval-s" => {
                intervals = args
                    .next()
                    .unwrap()
                    .split(',')
                    .map(|s| s.parse().unwrap())
                    .collect()
            }
            "--repeat" => repeat = args.next().unwrap().parse().unwrap(),
            "--export" => export = Some(PathBuf::from(args.next().unwrap())),
            "--load" => load = PathBuf::from(args.next().unwrap()),
            "--pv" => pv = PathBuf::from(args.next().unwrap()),
            "--no-round" => round = false,
            "--soc-pct" => {
                let v: Vec<f64> = args
                    .next()
                    .unwrap()
                    .split(',')
                    .map(|s| s.parse().unwrap())
                    .collect();
                soc = (v[0], v[1]);
            }
            other => panic!("unknown argument {other}"),
        }
    }
    println!("load {}, PV {}", load.display(), pv.display());
    for &dt in &intervals {
        for (name, rating) in [
            ("socp", RatingModel::Cone),
            ("lp", RatingModel::Polygon { sides: 32 }),
        ] {
            let t0 = Instant::now();
            let p = problem(&load, &pv, dt, rating, soc);
            let t_build = t0.elapsed().as_secs_f64();
            let opts = SolveOptions {
                round_blocks: round,
                ..SolveOptions::default()
            };
            let relaxed = SolveOptions {
                round_blocks: false,
                ..opts
            };
            let mut best: Option<(f64, Plan)> = None;
            let mut best_relaxed = f64::INFINITY;
            for _ in 0..repeat {
                let t1 = Instant::now();
                let plan = p.solve_with(&opts).expect("solve");
                let wall = t1.elapsed().as_secs_f64();
                if best.as_ref().is_none_or(|(w, _)| wall < *w) {
                    best = Some((wall, plan));
                }
                let t2 = Instant::now();
                let _ = p.solve_with(&relaxed).expect("solve");
                best_relaxed = best_relaxed.min(t2.elapsed().as_secs_f64());
            }
            let (wall, plan) = best.unwrap();
            let rep = check_plan(&p, &plan, 1e-6);
            println!(
                "{name:4} T={:4} ({dt:.0} s): {} vars x {} rows, status {:?}, {} solve(s), {} iterations; best of {repeat}: relaxed solve {:.1} ms, with block rounding {:.1} ms (clarabel {:.1} ms); data build {:.1} ms",
                p.intervals(),
                plan.solver.size.0,
                plan.solver.size.1,
                plan.status,
                plan.solver.solves,
                plan.solver.iterations,
                1e3 * best_relaxed,
                1e3 * wall,
                1e3 * plan.solver.solve_time_s,
                1e3 * t_build
            );
            let t = &plan.totals;
            println!(
                "     demand {:.0} kWh, shed {:.1} kWh, PV {:.0} kWh, curtailed {:.1} kWh, SOC {:.1} -> {:.1} %, max PUF {:.3}, objective {:.4}, rounding gap {:?}, checker violations {}, max simultaneous ch/dis {:.2e} kW",
                t.demand_kwh,
                t.shed_kwh,
                t.pv_avail_kwh,
                t.curtailed_kwh,
                plan.soc_pct[0],
                plan.soc_pct[p.intervals()],
                plan.puf.iter().cloned().fold(0.0, f64::max),
                plan.objective.total(),
                plan.rounding.as_ref().map(|r| r.relative_gap),
                rep.violations.len(),
                plan.max_simultaneous_kw
            );
            if let Some(dir) = &export {
                std::fs::create_dir_all(dir).unwrap();
                let tag = if soc == (50.0, 50.0) {
                    String::new()
                } else {
                    format!("_soc{:.0}-{:.0}", soc.0, soc.1)
                };
                let f = dir.join(format!("ieee123_{name}_{dt:.0}s{tag}.json"));
                std::fs::write(&f, p.to_json()).unwrap();
                // The relaxed optimum (what the Python solvers compute: no block rounding).
                let r = p.solve_with(&relaxed).unwrap();
                let f2 = dir.join(format!("ieee123_{name}_{dt:.0}s{tag}.objective.json"));
                std::fs::write(
                    &f2,
                    serde_json::json!({
                        "objective": r.objective.total(),
                        "terms": r.objective,
                        "solve_time_s": r.solver.solve_time_s,
                        "wall_time_s": r.solver.wall_time_s,
                        "iterations": r.solver.iterations,
                        "status": r.status,
                    })
                    .to_string(),
                )
                .unwrap();
                println!("     exported {} and {}", f.display(), f2.display());
            }
        }
    }
}
