//! Node voltages in the plan ([`ems::voltage`], [`ems::problem::VoltageRow`]):
//!
//! - the linearisation against finite differences of the plant's own power flow (taps
//!   fixed): per group shed, PV curtailment and the BESS set point;
//! - tiny problems with one voltage row whose answer is known: a node that only the set
//!   point can lift, one that only shedding its group can lift;
//! - a day-ahead window planned with `ems.voltage_in_plan`: the plant confirms every
//!   constrained node within range A and within 0.002 pu of the plan's model.

use ems::day_ahead::{self, PlanningPlant};
use ems::groups::ShedMode;
use ems::problem::{Bess, DispatchProblem, GroupSeries, VoltageRow, VsetRange};
use ems::scenario::Scenario;
use ems::voltage;
use plant::network::ControlMode;
use std::path::Path;

fn repo() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn plant() -> PlanningPlant {
    let s = Scenario::from_file(&repo().join("scenarios/default.toml")).unwrap();
    let feeder = ems::limits::islanded_feeder(&s).unwrap();
    let groups = day_ahead::groups_for(&s, &feeder);
    let mut p = PlanningPlant::new(&s, &feeder, &groups).unwrap();
    p.pf.solve().unwrap();
    p
}

/// The default scenario over `start`-`end` with `ems.voltage_in_plan = on`.
fn window(start: &str, end: &str, on: bool) -> Scenario {
    let path = repo().join("scenarios/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text
        .lines()
        .filter(|l| !l.starts_with("window_"))
        .collect::<Vec<_>>()
        .join("\n");
    Scenario::from_toml_str(
        &format!(
            "{text}\nwindow_start = \"{start}\"\nwindow_end = \"{end}\"\nvoltage_in_plan = {on}\n"
        ),
        &path,
    )
    .unwrap()
}

fn mags(p: &PlanningPlant, nodes: &[(usize, String)]) -> Vec<f64> {
    let v = p.pf.voltages();
    nodes
        .iter()
        .map(|&(k, _)| v[k].norm() / p.pf.nodes()[k].vbase_v)
        .collect()
}

/// Largest |finite difference - linearised| over the nodes, relative to the largest
/// finite-difference sensitivity.
fn rel_err(fd: &[f64], lin: &[f64]) -> f64 {
    let scale = fd.iter().map(|d| d.abs()).fold(0.0, f64::max);
    let err = fd
        .iter()
        .zip(lin)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    err / scale.max(1e-12)
}

#[test]
fn sensitivities_match_finite_differences_of_the_power_flow() {
    let mut p = plant();
    let n_g = p.members.len();
    let m = vec![0.8; n_g];
    let mut x = vec![0.0; n_g];
    // Half of one group already shed: its sensitivity is still that of its whole demand.
    x[5] = 0.5;
    let pv = 1500.0;
    p.solve(0, &m, &x, pv).unwrap();
    p.pf.set_control_mode(ControlMode::Off);
    p.solve(0, &m, &x, pv).unwrap();
    let nodes = voltage::constrained_nodes(&p);
    assert!(nodes.len() > 100, "{} nodes", nodes.len());
    let lin = voltage::linearise(&mut p, &nodes, &m, &x);
    let v0 = mags(&p, &nodes);
    // The linearisation treats the loads as impedances (Y as stamped) where most of
    // IEEE 123's are constant power: measured up to 16 % of the largest sensitivity of
    // a group, 27 % for the small PV term, 11 % for the set point. The plan's
    // re-linearisation converges on the plant's own solution regardless (last test).
    let mut worst = 0.0f64;
    for g in 0..n_g {
        let x1 = x[g];
        x[g] = x1 + 0.1;
        p.solve(0, &m, &x, pv).unwrap();
        let fd: Vec<f64> = mags(&p, &nodes)
            .iter()
            .zip(&v0)
            .map(|(a, b)| (a - b) / 0.1)
            .collect();
        let d: Vec<f64> = lin.d_shed.iter().map(|r| r[g]).collect();
        worst = worst.max(rel_err(&fd, &d));
        x[g] = x1;
    }
    assert!(worst < 0.2, "groups: {worst}");
    p.solve(0, &m, &x, pv - 100.0).unwrap();
    let fd: Vec<f64> = mags(&p, &nodes)
        .iter()
        .zip(&v0)
        .map(|(a, b)| (a - b) / 100.0)
        .collect();
    let e = rel_err(&fd, &lin.d_curtail);
    assert!(e < 0.35, "curtailment: {e}");
    p.set_v_setpoint(1.01);
    p.solve(0, &m, &x, pv).unwrap();
    let fd: Vec<f64> = mags(&p, &nodes)
        .iter()
        .zip(&v0)
        .map(|(a, b)| (a - b) / 0.01)
        .collect();
    let e = rel_err(&fd, &lin.d_vset);
    assert!(e < 0.15, "set point: {e}");
    // Raising the set point raises every node by about as much (0.9-1.2 pu per pu).
    assert!(
        lin.d_vset.iter().all(|d| (0.8..1.3).contains(d)),
        "{:?}",
        lin.d_vset
    );
}

fn one_group_problem(shed: ShedMode) -> DispatchProblem {
    let t = 2;
    let g = GroupSeries {
        name: "far".into(),
        priority: 5.0,
        critical: false,
        shed,
        p_kw: vec![[100.0, 100.0, 100.0]; t],
        q_kvar: vec![[0.0; 3]; t],
    };
    let mut pr = DispatchProblem::new(3600.0, vec![g], vec![0.0; t], Bess::new(2000.0, 4000.0));
    pr.vset = Some(VsetRange {
        min_pu: 0.95,
        max_pu: 1.05,
        nominal_pu: 1.0,
        per_pu2: day_ahead::VSET_COST_PER_PU2,
    });
    pr
}

fn row(d_shed: f64, d_vset: f64, v0: f64) -> VoltageRow {
    VoltageRow {
        node: "far.1".into(),
        v0_pu: v0,
        x0: vec![0.0],
        d_shed: vec![d_shed],
        c0_kw: 0.0,
        d_curtail: 0.0,
        vset0_pu: 1.0,
        d_vset,
        lo_pu: 0.95,
        hi_pu: 1.05,
        margin_pu: 0.0,
        side: ems::problem::RowSide::Both,
    }
}

#[test]
fn a_node_only_the_set_point_can_lift_gets_the_set_point() {
    // 0.93 pu at nominal, 1.1 pu per pu of set point, shedding does nothing there (the
    // node is on another branch): the set point rises to (0.95 - 0.93) / 1.1 above
    // nominal and nothing is shed.
    let mut pr = one_group_problem(ShedMode::Continuous { max_fraction: 1.0 });
    pr.voltage = vec![vec![row(0.0, 1.1, 0.93)]; 2];
    let plan = pr.solve().unwrap();
    for t in 0..2 {
        let want = 1.0 + 0.02 / 1.1;
        assert!(
            (plan.vset_pu[t] - want).abs() < 1e-6,
            "{} vs {want}",
            plan.vset_pu[t]
        );
        assert!(plan.shed_fraction[0][t] < 1e-6);
    }
    assert!(ems::problem::check_plan(&pr, &plan, 1e-6)
        .violations
        .is_empty());
}

#[test]
fn a_node_only_shedding_can_lift_sheds_its_group() {
    // The set point is pinned at nominal (its range is one point) and the upper limit
    // keeps it there anyway; shedding the whole group lifts the node by 0.05 pu: 0.93
    // needs 40 % of it shed.
    let mut pr = one_group_problem(ShedMode::Continuous { max_fraction: 1.0 });
    pr.vset = Some(VsetRange {
        min_pu: 1.0,
        max_pu: 1.0,
        nominal_pu: 1.0,
        per_pu2: day_ahead::VSET_COST_PER_PU2,
    });
    pr.voltage = vec![vec![row(0.05, 1.1, 0.93)]; 2];
    let plan = pr.solve().unwrap();
    for t in 0..2 {
        assert!(
            (plan.shed_fraction[0][t] - 0.4).abs() < 1e-6,
            "{}",
            plan.shed_fraction[0][t]
        );
        assert!((plan.vset_pu[t] - 1.0).abs() < 1e-6);
    }
    // Without a decision that can lift it, the plan says which constraint needs slack.
    pr.groups[0].shed = ShedMode::Continuous { max_fraction: 0.2 };
    let plan = pr.solve().unwrap();
    assert_eq!(plan.status, ems::problem::PlanStatus::WithSlack);
    assert!(plan
        .violations
        .iter()
        .all(|v| v.constraint == ems::problem::ConstraintKind::Voltage));
    assert!(
        (plan.violations[0].amount - 0.01).abs() < 1e-5,
        "{:?}",
        plan.violations[0]
    );
}

#[test]
fn the_plant_confirms_the_planned_voltages() {
    // Midday on the default day: far-end undervoltages without the voltage rows.
    let mk = |on: bool| window("11:00", "13:00", on);
    let load = repo().join("profiles/load_ckt24_summer_peak_day.csv");
    let pv = repo().join("profiles/pv_opendss_1day_1s_solar2_1min.csv");
    let without = day_ahead::plan(&mk(false), &load, &pv, None).unwrap();
    let lowest = without
        .plant
        .iter()
        .map(|p| p.v_min_pu)
        .fold(f64::INFINITY, f64::min);
    assert!(lowest < 0.945, "the test needs undervoltage: {lowest}");
    let with = day_ahead::plan(&mk(true), &load, &pv, None).unwrap();
    let fit = with.voltage_fit;
    assert!(fit.confirmed(), "{fit:?}");
    assert!(fit.disagreement_pu <= day_ahead::VOLTAGE_AGREEMENT_PU);
    assert!(
        fit.v_min_pu >= 0.95 - 1e-4 && fit.v_max_pu <= 1.05 + 1e-4,
        "{fit:?}"
    );
    // The plant's own check of every feeder node (not only the constrained ones).
    for p in &with.plant {
        assert!(p.v_min_pu >= 0.95 - 1e-4, "{}", p.v_min_pu);
    }
    assert!(
        with.plan.vset_pu.iter().any(|&v| v > 1.0 + 1e-3),
        "{:?}",
        with.plan.vset_pu
    );
}

#[test]
fn the_closed_loop_with_voltages_in_the_dispatch_holds_range_a() {
    use ems::verify::{ClosedLoop, PhasorOnly, ViolationKind};
    let load = repo().join("profiles/load_ckt24_summer_peak_day.csv");
    let clear = repo().join("profiles/pv_tmy3_greensboro_clear_summer.csv");
    let cloudy = repo().join("profiles/pv_opendss_1day_1s_solar2_1min.csv");
    let day = |on: bool| {
        let s = window("14:30", "15:30", on);
        let da = day_ahead::plan(&s, &load, &clear, None).unwrap();
        let mut cl = ClosedLoop::new(&s, da, &load, &cloudy, Box::new(PhasorOnly)).unwrap();
        let mut recs = Vec::new();
        while cl.next_interval() < cl.intervals() {
            recs.push(cl.run_interval().unwrap());
        }
        recs
    };
    let count = |recs: &[ems::verify::IntervalRecord]| {
        recs.iter()
            .flat_map(|r| &r.violations)
            .filter(|v| v.kind == ViolationKind::Voltage)
            .count()
    };
    let without = day(false);
    assert!(
        count(&without) > 0,
        "the hour needs undervoltage without the rows"
    );
    let with = day(true);
    let lowest = with
        .iter()
        .flat_map(|r| &r.steps)
        .map(|s| s.v_min_pu)
        .fold(f64::INFINITY, f64::min);
    // The plan holds 0.952 at the interval means; the 1-minute steps scatter around them.
    assert!(lowest >= 0.95 - 1e-3, "{lowest}");
    assert!(
        count(&with) < count(&without),
        "{} vs {}",
        count(&with),
        count(&without)
    );
    assert!(with.iter().any(|r| r.dispatch.v_setpoint_pu > 1.0 + 1e-3));
}

/// The nodes whose voltages count (`PlanningPlant::service_nodes`, the plan's
/// constrained nodes, the closed loop's and the confirmation's extremes): every phase
/// node of each bus with a load on IEEE 123, and the PCC's; no node of a bus without load
/// (IEEE 123 has junctions without, as bus 13 and 18 of its trunk; IEEE 34 has its
/// regulators' input buses), nor of the plant's own buses. From IEEE123Loads.DSS: S1a is
/// the load at bus 1 (phase a), no load is at 13 or 18.
#[test]
fn the_voltages_that_count_are_at_the_loads_and_the_pcc() {
    let p = plant();
    let nodes = p.pf.nodes();
    let want: Vec<usize> = p.service_nodes.clone();
    let bus_of = |i: usize| nodes[i].bus.as_str();
    let named = |bus: &str| {
        (0..nodes.len())
            .filter(|&i| nodes[i].bus == bus && (1..=3).contains(&nodes[i].node))
            .collect::<Vec<_>>()
    };
    // Bus 1's phase nodes (a load's bus), the PCC's; not 13's or 18's.
    for bus in ["1", p.handles.pcc_bus.as_str()] {
        let on = named(bus);
        assert!(!on.is_empty(), "bus {bus} in the feeder");
        assert!(on.iter().all(|i| want.contains(i)), "bus {bus}");
    }
    for bus in ["13", "18"] {
        let on = named(bus);
        assert!(!on.is_empty(), "bus {bus} in the feeder");
        assert!(on.iter().all(|i| !want.contains(i)), "bus {bus}");
    }
    assert!(want
        .iter()
        .all(|&i| !bus_of(i).starts_with("bess_") && !bus_of(i).starts_with("gt_")));
    // Every phase node a load connects to is in.
    for l in
        p.pf.network()
            .loads
            .iter()
            .filter(|l| l.enabled && !l.name.starts_with("probe_"))
    {
        for i in named(&l.bus1.bus.to_ascii_lowercase()) {
            assert!(want.contains(&i), "load {} at {}", l.name, bus_of(i));
        }
    }
    // Some feeder phase nodes are left out (buses without load).
    let feeder_phase_nodes = (0..nodes.len())
        .filter(|&i| {
            (1..=3).contains(&nodes[i].node)
                && !nodes[i].bus.starts_with("bess_")
                && !nodes[i].bus.starts_with("gt_")
        })
        .count();
    println!(
        "{} service nodes of {} feeder phase nodes",
        want.len(),
        feeder_phase_nodes
    );
    assert!(want.len() > 100 && want.len() < feeder_phase_nodes);
    let names: Vec<String> = voltage::constrained_nodes(&p)
        .into_iter()
        .map(|(_, n)| n)
        .collect();
    assert!(names.iter().any(|n| n.starts_with("65.")), "load bus 65");
    assert!(names
        .iter()
        .any(|n| n == &format!("{}.1", p.handles.pcc_bus)));
    // The extremes are over these nodes.
    let ((lo, v_lo), (hi, v_hi)) = p.service_extremes().unwrap();
    assert!(want.contains(&lo) && want.contains(&hi) && v_lo <= v_hi);
    for &i in &want {
        let v = p.pf.voltages()[i].norm() / nodes[i].vbase_v;
        assert!(v >= v_lo && v <= v_hi);
    }
}
