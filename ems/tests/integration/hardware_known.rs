//! Known answers of the closed loop's hardware ([`ems::hardware`]) on the default plant
//! (IEEE 123 islanded, Y-Yg + GT, 2 MVA BESS): each characteristic against what the power
//! flow and the characteristic's own equation give, computed here independently of the
//! step's event loop.
//!
//! - an overload beyond the limit in force trips exactly the stages needed, lowest
//!   priority first, and the frequency falls to the last stage's threshold;
//! - on its short-time overload the BESS holds its load and the droop gives
//!   `f = f_set - np (P - P_cont) / 2 pi`;
//! - a full battery curtails the PV along the IEEE 1547 frequency-watt line until it
//!   no longer charges;
//! - an empty battery with no PV blacks the island out, and the unserved energy is the
//!   demand over the blackout;
//! - a black start picks groups up in priority order within the current limit.

use ems::day_ahead::{self, PlanningPlant};
use ems::hardware::{EventKind, Hardware, HardwareSettings, StepIn, Trip};
use ems::scenario::Scenario;
use plant::bess;
use std::path::Path;

struct Rig {
    s: Scenario,
    plant: PlanningPlant,
    plant0: PlanningPlant,
    hw: Hardware,
    n_groups: usize,
}

fn rig() -> Rig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/default.toml");
    let s = Scenario::from_file(&path).unwrap();
    let feeder = ems::limits::islanded_feeder(&s).unwrap();
    let groups = day_ahead::groups_for(&s, &feeder);
    let mut plant = PlanningPlant::new(&s, &feeder, &groups).unwrap();
    plant.pf.solve().unwrap();
    let settings = HardwareSettings::new(&s, &groups).unwrap();
    let hw = Hardware::new(settings, 0.5 * s.bess.energy_kwh, &plant);
    Rig {
        n_groups: groups.len(),
        plant0: plant.clone(),
        plant,
        hw,
        s,
    }
}

/// The BESS at an operating point, solved directly: (largest inverter current in pu
/// of rated, total P in kW).
fn point(r: &mut Rig, m: f64, shed: &[f64], pv_kw: f64) -> (f64, f64) {
    let mult = vec![m; r.n_groups];
    let p = r.plant.solve(0, &mult, shed, pv_kw).unwrap();
    let i = bess::inverter_currents_a(&r.plant.pf, &r.plant.handles).unwrap();
    let i_max = i.iter().map(|c| c.norm()).fold(0.0, f64::max) / r.hw.settings.i_rated_a;
    (i_max, p.p_kw.iter().sum())
}

/// The multiplier at which the untripped BESS current is `i_pu` (bisection on the
/// power flow).
fn multiplier_for(r: &mut Rig, i_pu: f64) -> f64 {
    let zero = vec![0.0; r.n_groups];
    let (mut lo, mut hi) = (0.1, 2.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if point(r, mid, &zero, 0.0).0 > i_pu {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A one-minute step at noon with the BESS at its nominal set point.
fn step_in<'a>(
    mult: &'a [f64],
    group_kw: &'a [f64],
    shed: &'a [f64],
    pv_avail_kw: f64,
    pv_setpoint_kw: f64,
) -> StepIn<'a> {
    StepIn {
        time: "2019-07-24T12:00:00",
        step_s: 60.0,
        multipliers: mult,
        group_kw,
        pv_avail_kw,
        pv_setpoint_kw,
        shed,
        v_setpoint_pu: 1.0,
    }
}

fn demand(r: &Rig, m: f64) -> Vec<f64> {
    r.plant
        .members
        .iter()
        .map(|mem| mem.iter().map(|&(_, p, _)| p * m / 1e3).sum())
        .collect()
}

#[test]
fn overload_beyond_the_limit_trips_exactly_the_stages_needed() {
    let mut r = rig();
    // The short-time allowance is spent: the continuous limit (1 pu) is in force.
    r.hw.state.overload.remaining_s = 0.0;
    let m = multiplier_for(&mut r, 1.2);
    let group_kw = demand(&r, m);
    let mult = vec![m; r.n_groups];
    let zero = vec![0.0; r.n_groups];
    // Expected: trip stage after stage (lowest priority first) while the BESS exceeds
    // its limit, solved here on the power flow.
    let stages = r.hw.settings.stages.clone();
    let mut shed = zero.clone();
    let mut expected = Vec::new();
    for (k, st) in stages.iter().enumerate() {
        if point(&mut r, m, &shed, 0.0).0 <= 1.0 {
            break;
        }
        expected.push(k);
        for &g in &st.groups {
            shed[g] = 1.0;
        }
    }
    assert!(
        expected.len() >= 2,
        "the test needs a multi-stage trip: {expected:?}"
    );
    let inp = step_in(&mult, &group_kw, &zero, 0.0, 0.0);
    let (mut events, mut energy) = (Vec::new(), Vec::new());
    let out =
        r.hw.step(&mut r.plant, 0, &inp, &mut events, &mut energy)
            .unwrap();
    let tripped: Vec<usize> = (0..r.n_groups)
        .filter(|&g| matches!(r.hw.state.trips[g], Some(Trip::Ufls { .. })))
        .collect();
    let mut want: Vec<usize> = expected
        .iter()
        .flat_map(|&k| stages[k].groups.clone())
        .collect();
    want.sort();
    assert_eq!(tripped, want);
    let trips: Vec<_> = events
        .iter()
        .filter(|e| e.kind == EventKind::UflsTrip)
        .collect();
    assert_eq!(trips.len(), expected.len());
    // Lowest priority first: no group left closed is cheaper to shed than a tripped one.
    let feeder = ems::limits::islanded_feeder(&r.s).unwrap();
    let groups = day_ahead::groups_for(&r.s, &feeder);
    let worst_tripped = want
        .iter()
        .map(|&g| groups[g].priority)
        .fold(f64::NEG_INFINITY, f64::max);
    for (g, grp) in groups.iter().enumerate() {
        if !want.contains(&g) && !grp.critical {
            assert!(grp.priority >= worst_tripped, "{} kept, cheaper", grp.name);
        }
    }
    let last = stages[*expected.last().unwrap()].f_hz;
    assert_eq!(out.f_min_hz, last);
    // Within the limit after the trips, and the energy the trips cost is the tripped
    // demand over the step (to rounding).
    assert!(out.i_max_pu <= 1.0 + 1e-6, "{}", out.i_max_pu);
    let tripped_kw: f64 = want.iter().map(|&g| group_kw[g]).sum();
    assert!((out.unplanned_shed_kw - tripped_kw).abs() < 1e-9 * tripped_kw.max(1.0));
    let charged: f64 = energy.iter().map(|e| e.1).sum();
    assert!((charged - tripped_kw / 60.0).abs() < 1e-9 * tripped_kw.max(1.0));
    let served: f64 = group_kw.iter().sum::<f64>() - tripped_kw;
    assert!((out.served_kw - served).abs() < 1e-9 * served);
}

#[test]
fn short_time_overload_holds_and_the_droop_gives_the_frequency() {
    let mut r = rig();
    let m = multiplier_for(&mut r, 1.15);
    let group_kw = demand(&r, m);
    let mult = vec![m; r.n_groups];
    let zero = vec![0.0; r.n_groups];
    let inp = step_in(&mult, &group_kw, &zero, 0.0, 0.0);
    let before = r.hw.state.overload.remaining_s;
    let (mut events, mut energy) = (Vec::new(), Vec::new());
    let out =
        r.hw.step(&mut r.plant, 0, &inp, &mut events, &mut energy)
            .unwrap();
    assert!(r.hw.state.trips.iter().all(Option::is_none));
    assert!((out.i_max_pu - 1.15).abs() < 1e-6, "{}", out.i_max_pu);
    assert_eq!(r.hw.state.overload.remaining_s, before - 60.0);
    let p_w: f64 = out.p_kw.iter().sum::<f64>() * 1e3;
    let np = r.s.bess.control.np;
    let f = 60.0 - np * p_w * (1.0 - 1.0 / out.i_max_pu) / (2.0 * std::f64::consts::PI);
    assert!((out.f_min_hz - f).abs() < 1e-9, "{} vs {f}", out.f_min_hz);
    assert!(60.0 - f > 1e-3, "the droop must move the frequency: {f}");
    assert_eq!(
        events
            .iter()
            .filter(|e| e.kind == EventKind::Overload)
            .count(),
        1
    );
}

#[test]
fn a_full_battery_curtails_pv_along_the_frequency_watt_line() {
    let mut r = rig();
    r.hw.state.soc_kwh = r.s.bess.energy_kwh; // 100 %: the BMS stops charge
    let m = 0.3;
    let group_kw = demand(&r, m);
    let mult = vec![m; r.n_groups];
    let zero = vec![0.0; r.n_groups];
    let pv_avail = 3000.0;
    // Without the fast layer the BESS would charge.
    assert!(point(&mut r, m, &zero, pv_avail).1 < -500.0);
    let inp = step_in(&mult, &group_kw, &zero, pv_avail, 5000.0);
    let (mut events, mut energy) = (Vec::new(), Vec::new());
    let out =
        r.hw.step(&mut r.plant, 0, &inp, &mut events, &mut energy)
            .unwrap();
    let p_tot: f64 = out.p_kw.iter().sum();
    // No charge (0.5 kW: the search's tolerance), and the PV output is what the
    // island uses at that point.
    assert!((-0.5..=1.0).contains(&p_tot), "BESS {p_tot} kW");
    let (_, p_check) = point(&mut r, m, &zero, out.pv_kw);
    // Two solutions of one point from different starts agree to the power flow's
    // tolerance: 1e-6 pu of voltage on about 1 MW moves P by about 1 W (measured 0.02 W).
    assert!((p_check - p_tot).abs() < 5e-3, "{p_check} vs {p_tot}");
    let cut = pv_avail - out.pv_kw;
    assert!((out.unplanned_curtail_kw - cut).abs() < 1e-9);
    // IEEE 1547: f = f0 + db + k f0 cut / P_rated.
    let f = 60.0 + 0.036 + 0.05 * 60.0 * cut / 5000.0;
    assert!((out.f_max_hz - f).abs() < 1e-9, "{} vs {f}", out.f_max_hz);
    assert!(out.soc_pct <= 100.0);
    let fw: f64 = energy.iter().map(|e| e.1).sum();
    assert!((fw - cut / 60.0).abs() < 1e-9);
}

#[test]
fn an_empty_battery_blacks_the_island_out_for_the_demand_over_its_duration() {
    let mut r = rig();
    r.hw.state.soc_kwh = r.s.bess.energy_kwh * r.s.bess.soc_cutoff_low_pct / 100.0;
    let m = 0.5;
    let group_kw = demand(&r, m);
    let mult = vec![m; r.n_groups];
    let zero = vec![0.0; r.n_groups];
    let inp = step_in(&mult, &group_kw, &zero, 0.0, 0.0);
    let (mut events, mut energy) = (Vec::new(), Vec::new());
    let soc0 = r.hw.state.soc_kwh;
    let out =
        r.hw.step(&mut r.plant, 0, &inp, &mut events, &mut energy)
            .unwrap();
    let n_stages = r.hw.settings.stages.len();
    let kinds: Vec<EventKind> = events.iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds.iter().filter(|&&k| k == EventKind::UflsTrip).count(),
        n_stages,
        "{kinds:?}"
    );
    assert_eq!(*kinds.last().unwrap(), EventKind::Blackout);
    assert!(r.hw.state.dark);
    let d: f64 = group_kw.iter().sum();
    assert_eq!(out.dark_s, 60.0);
    assert!((out.blackout_kw - d).abs() < 1e-9 * d);
    assert_eq!(out.served_kw, 0.0);
    assert_eq!(r.hw.state.soc_kwh, soc0);
    // A second dark step: the demand over it, charged to the blackout.
    let (mut ev2, mut en2) = (Vec::new(), Vec::new());
    let out2 =
        r.hw.step(&mut r.plant, 0, &inp, &mut ev2, &mut en2)
            .unwrap();
    assert!(ev2.is_empty());
    assert!((out2.blackout_kw - d).abs() < 1e-9 * d);
    let blackout = events.last().unwrap().id;
    assert!(en2.iter().all(|e| e.0 == blackout));
    assert!((en2.iter().map(|e| e.1).sum::<f64>() - d / 60.0).abs() < 1e-9 * d);
}

#[test]
fn a_black_start_picks_groups_up_in_priority_order_within_the_current_limit() {
    let mut r = rig();
    r.hw.state.dark = true;
    for t in &mut r.hw.state.trips {
        *t = Some(Trip::Blackout { event: 0 });
    }
    r.hw.state.next_event = 1;
    // Heavy demand: not everything fits within 95 % of the continuous current.
    let m = 1.0;
    let group_kw = demand(&r, m);
    let mult = vec![m; r.n_groups];
    let zero = vec![0.0; r.n_groups];
    let inp = step_in(&mult, &group_kw, &zero, 2000.0, 5000.0);
    let mut events = Vec::new();
    let plant0 = r.plant0.clone();
    r.hw.begin_interval(&mut r.plant, &plant0, 0, &inp, &mut events)
        .unwrap();
    assert!(!r.hw.state.dark);
    assert_eq!(events[0].kind, EventKind::BlackStart);
    // The PV waits its enter-service delay.
    assert_eq!(r.hw.state.pv_wait_s, 300.0);
    let order = r.hw.settings.pickup_order.clone();
    let picked: Vec<usize> = events[1..]
        .iter()
        .map(|e| {
            assert_eq!(e.kind, EventKind::Reclose);
            r.hw.settings
                .group_names
                .iter()
                .position(|n| *n == e.what)
                .unwrap()
        })
        .collect();
    // In pick-up order (critical first, then by falling priority).
    let pos: Vec<usize> = picked
        .iter()
        .map(|g| order.iter().position(|o| o == g).unwrap())
        .collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
    assert!(!picked.is_empty() && picked.len() < r.n_groups);
    // Within the limit with what was picked; each group left out would break it.
    let lim = 0.95;
    let shed_of = |closed: &[usize]| -> Vec<f64> {
        (0..zero.len())
            .map(|g| if closed.contains(&g) { 0.0 } else { 1.0 })
            .collect()
    };
    let (i, _) = point(&mut r, m, &shed_of(&picked), 0.0);
    assert!(i <= lim, "{i}");
    for g in (0..r.n_groups).filter(|g| !picked.contains(g)) {
        let mut more = picked.clone();
        more.push(g);
        let (i, _) = point(&mut r, m, &shed_of(&more), 0.0);
        assert!(
            i > lim,
            "{} left out but fits: {i}",
            r.hw.settings.group_names[g]
        );
    }
}
