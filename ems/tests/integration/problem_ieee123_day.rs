//! The whole pipeline on real data: IEEE 123 loads and default groups, the summer load
//! day and the measured 1-s PV (its 1-minute file), resampled to 5 minutes, planned for
//! 07:00-19:00; every plan passes the independent checker. Timings are printed, not
//! asserted (speed is measured by `examples/day_ahead_bench.rs`).

use ems::groups::{
    capacitor_kvar_per_phase, demand_from_profile, ieee123_default_groups, nominal_per_phase,
};
use ems::problem::{
    check_plan, Bess, ConstraintKind, DispatchProblem, PlanStatus, RatingModel, TerminalSoc,
};
use ems::profile::{read_profile, ProfileKind};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn day(load: &str, pv: &str, dt_s: f64) -> DispatchProblem {
    let net = plant::dss::read_file(&root().join("scenarios/ieee123/IEEE123Master.dss"))
        .unwrap()
        .network;
    let nominal = nominal_per_phase(&net, &ieee123_default_groups()).unwrap();
    let load = read_profile(
        &root().join("profiles").join(load),
        ProfileKind::LoadPerUnit,
    )
    .unwrap();
    let pv = read_profile(&root().join("profiles").join(pv), ProfileKind::PvPerUnit).unwrap();
    let l = load.resample(&load.default_window(), dt_s).unwrap();
    let s = pv.resample(&pv.default_window(), dt_s).unwrap();
    let demand = demand_from_profile(&nominal, &l).unwrap();
    let mut bess = Bess::new(2000.0, 4000.0);
    bess.terminal = TerminalSoc::AtLeast { soc_pct: 50.0 };
    let mut p =
        DispatchProblem::from_demand(dt_s, &demand, s.pv_available_kw(5000.0).unwrap(), bess);
    let cap = capacitor_kvar_per_phase(&net);
    p.q_feeder_kvar = vec![[-cap[0], -cap[1], -cap[2]]; p.intervals()];
    p.puf_max = Some(0.55);
    p
}

#[test]
fn summer_day_with_measured_pv_at_five_minutes() {
    for (load, pv) in [
        (
            "load_ckt24_summer_peak_day.csv",
            "pv_opendss_1day_1s_solar2_1min.csv",
        ),
        (
            "load_ckt24_winter_peak_day.csv",
            "pv_tmy3_greensboro_clear_winter.csv",
        ),
        (
            "load_opendss_1wk15min_day.csv",
            "pv_tmy3_greensboro_clear_summer.csv",
        ),
    ] {
        for rating in [RatingModel::Cone, RatingModel::Polygon { sides: 32 }] {
            let p = day(load, pv, 300.0);
            let mut p = p;
            p.rating = rating;
            let plan = p.solve().unwrap();
            let rep = check_plan(&p, &plan, 1e-6);
            let t = &plan.totals;
            println!(
                "{load} + {pv} ({rating:?}): {:?}, {} solves, {} it, {:.1} ms; demand {:.0} kWh, shed {:.1}, PV {:.0}, curtailed {:.1}, SOC {:.1} -> {:.1} %, max PUF {:.3}, rounding gap {:.2e}, violations {}, max simultaneous ch/dis {:.1e} kW",
                plan.status,
                plan.solver.solves,
                plan.solver.iterations,
                1e3 * plan.solver.wall_time_s,
                t.demand_kwh,
                t.shed_kwh,
                t.pv_avail_kwh,
                t.curtailed_kwh,
                plan.soc_pct[0],
                plan.soc_pct[p.intervals()],
                plan.puf.iter().cloned().fold(0.0, f64::max),
                plan.rounding.as_ref().map_or(0.0, |r| r.relative_gap),
                rep.violations.len(),
                plan.max_simultaneous_kw
            );
            for b in plan
                .binding
                .iter()
                .filter(|b| b.constraint != ConstraintKind::Rating)
                .take(6)
            {
                println!(
                    "    binding {} {:?} intervals {}..={} dual {:.3}",
                    b.constraint, b.phase, b.first_interval, b.last_interval, b.max_dual
                );
            }
            assert_eq!(plan.status, PlanStatus::Optimal);
            assert!(rep.violations.is_empty(), "{:?}", rep.violations);
            assert!(plan.max_simultaneous_kw < 1e-6 * p.bess.s_kva);
            // Critical groups are never shed; the energy balance closes.
            for (g, grp) in p.groups.iter().enumerate() {
                if grp.critical {
                    assert!(plan.shed_fraction[g].iter().all(|&x| x == 0.0));
                }
            }
            let dt_h = p.dt_h();
            let delivered: f64 =
                plan.p_kw.iter().map(|x| x.iter().sum::<f64>()).sum::<f64>() * dt_h;
            let served_minus_pv = t.served_kwh - (t.pv_avail_kwh - t.curtailed_kwh);
            assert!((delivered - served_minus_pv).abs() < 1e-6 * t.demand_kwh);
        }
    }
}
