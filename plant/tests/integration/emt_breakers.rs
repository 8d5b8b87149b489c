//! Breakers on the EMT plant's loads and PV.
//!
//! - Load breakers (controlled loads and impedance loads): every pole opens at its own
//!   current zero (the interrupted current is at most the change of current over one
//!   step) within half a cycle of the trip, then carries exactly nothing; each distinct
//!   opening instant is one damped step (a numeric refactor) and nothing else refactors.
//! - Shedding a PCC load of the lumped plant at the paper's operating point: the new EMT
//!   steady state equals the phasor power flow with that load disabled (PCC sequence
//!   voltages within 0.5 % of V1).
//! - The PV breaker: one pole at its current zero, the two others together a quarter
//!   cycle later (three-wire), all within a cycle; reclosing brings the power back to
//!   its set point.
//! - The PV current limit: a set point beyond it gives `|i_dq| = i_max`.

use crate::common;

use common::fundamental_node_phasors;
use num_complex::Complex64;
use plant::bess::BessPlantSpec;
use plant::emt::bess::{BessEmtPlant, EmtPlantOptions};
use plant::emt::build::{LoadRepresentation, NetworkOptions};
use plant::emt::grid_following::GridFollowingInverter;
use plant::emt::load_step::{self, PAPER_BEFORE_PU};
use plant::emt::{Circuit, ComponentId, Simulation};
use plant::network::*;
use plant::phasor::PowerFlow;
use plant::sequence::fortescue;
use plant::unbalance::PlantCase;

const F: f64 = 60.0;
const DT: f64 = 50e-6;
const HALF_CYCLE_S: f64 = 0.5 / F;

/// The lumped Y-Yg plant at the paper's operating point before the step.
fn paper_case() -> PlantCase {
    let mut case = PlantCase::lumped(&BessPlantSpec::reference("149"), F).unwrap();
    load_step::realise_currents(&mut case, PAPER_BEFORE_PU, 1.0).unwrap();
    case
}

const PCC_LOADS: [&str; 3] = ["pcc_a", "pcc_b", "pcc_c"];

/// Trips the three PCC loads' breakers and checks every pole's opening.
fn load_breakers_open_at_current_zeros(rep: LoadRepresentation) {
    let case = paper_case();
    let mut opts = EmtPlantOptions::default();
    opts.network.loads = rep;
    let mut emt = BessEmtPlant::from_case(&case, &opts).unwrap();
    emt.run_until(0.05).unwrap();
    // The loads carry current.
    let peak = PCC_LOADS.map(|n| {
        let mut m = 0.0f64;
        for _ in 0..(1.0 / F / DT).round() as usize {
            emt.step().unwrap();
            m = m.max(emt.load_currents_a(n).unwrap()[0].abs());
        }
        m
    });
    assert!(peak.iter().all(|&p| p > 10.0), "{peak:?}");
    let (r0, d0) = (emt.sim.refactor_count(), emt.sim.damped_step_count());
    let t_trip = emt.sim.time();
    emt.open_loads(&PCC_LOADS).unwrap();
    let mut prev = PCC_LOADS.map(|n| emt.load_currents_a(n).unwrap()[0]);
    let mut prev2 = [f64::NAN; 3];
    let mut opened: [Option<(f64, f64, f64)>; 3] = [None; 3];
    for _ in 0..(2.0 / F / DT).round() as usize {
        let t_start = emt.sim.time();
        emt.step().unwrap();
        for (k, n) in PCC_LOADS.iter().enumerate() {
            let closed = emt.load_poles_closed(n).unwrap()[0];
            let i = emt.load_currents_a(n).unwrap()[0];
            match opened[k] {
                None if !closed => opened[k] = Some((t_start, prev[k], prev[k] - prev2[k])),
                Some(_) => assert_eq!(i, 0.0, "{n}: current through an open pole"),
                None => {}
            }
            prev2[k] = prev[k];
            prev[k] = i;
        }
    }
    let mut instants: Vec<f64> = Vec::new();
    for (k, n) in PCC_LOADS.iter().enumerate() {
        let (t_open, i_open, di) = opened[k].unwrap_or_else(|| panic!("{n} did not open"));
        println!(
            "{rep:?} {n}: opened {:.3} ms after the trip, interrupted {:.3e} A (one-step change {:.3e} A, peak {:.1} A)",
            (t_open - t_trip) * 1e3,
            i_open,
            di,
            peak[k]
        );
        assert!(i_open.abs() <= di.abs(), "{n}: {i_open} A vs {di} A");
        assert!(i_open.abs() < 0.05 * peak[k], "{n}: {i_open} A");
        assert!(t_open - t_trip <= HALF_CYCLE_S + 1e-9, "{n}: {t_open}");
        if !instants.iter().any(|&t| (t - t_open).abs() < 0.5 * DT) {
            instants.push(t_open);
        }
    }
    let dr = emt.sim.refactor_count() - r0;
    let dd = emt.sim.damped_step_count() - d0;
    println!(
        "{rep:?}: {} opening instants, {dd} damped steps, {dr} numeric factorisations",
        instants.len()
    );
    assert_eq!(dd as usize, instants.len());
    // One damped step per operation; the present engine factors twice for it (the
    // backward-Euler half-step matrix, then the trapezoidal one back).
    assert!(
        dr as usize == instants.len() || dr as usize == 2 * instants.len(),
        "{dr} factorisations for {} operations",
        instants.len()
    );
}

/// Controlled (constant-power) PCC loads.
#[test]
fn controlled_load_breaker_poles_open_at_their_current_zeros() {
    load_breakers_open_at_current_zeros(LoadRepresentation::Controlled);
}

/// The same loads as impedances ([`plant::emt::elements::ImpedanceLoad`]).
#[test]
fn impedance_load_breaker_poles_open_at_their_current_zeros() {
    load_breakers_open_at_current_zeros(LoadRepresentation::Impedance);
}

/// PCC sequence errors |dV1|, |dV2|, |dV0| in % of V1 of `got` against `pf`.
fn pcc_sequence_errors(emt: &BessEmtPlant, got: &[Complex64], pf: &PowerFlow) -> [f64; 3] {
    let want = emt.sim.phasor_voltages(pf);
    let sg = fortescue(emt.pcc.map(|n| got[n]));
    let sw = fortescue(emt.pcc.map(|n| want[n]));
    let v1 = sw.positive.norm();
    [
        (sg.positive.norm() - v1).abs() / v1 * 100.0,
        (sg.negative.norm() - sw.negative.norm()).abs() / v1 * 100.0,
        (sg.zero.norm() - sw.zero.norm()).abs() / v1 * 100.0,
    ]
}

/// Shedding phase b's PCC load (the heaviest at this point) by its breaker: 0.35 s later
/// the EMT steady state is the phasor power flow with that load disabled, and not the
/// one before.
#[test]
fn shedding_a_load_by_its_breaker_reaches_the_phasor_flow_without_it() {
    let case = paper_case();
    let mut emt = BessEmtPlant::from_case(&case, &EmtPlantOptions::default()).unwrap();
    emt.run_until(0.05).unwrap();
    emt.open_loads(&["Load.pcc_b"]).unwrap();
    emt.run_until(0.4).unwrap();
    assert_eq!(emt.load_poles_closed("pcc_b").unwrap(), vec![false]);
    let got = fundamental_node_phasors(&mut emt.sim, F, 3);
    let mut net = case.pf.network().clone();
    assert!(net.disable("Load.pcc_b"));
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.set_max_iterations(100);
    pf.solve().unwrap();
    let d = pcc_sequence_errors(&emt, &got, &pf);
    let before = pcc_sequence_errors(&emt, &got, &case.pf);
    println!(
        "shed pcc_b: |dV1| {:.4} %, |dV2| {:.4} %, |dV0| {:.4} % of V1 (against the flow before: {:.3} %, {:.3} %, {:.3} %)",
        d[0], d[1], d[2], before[0], before[1], before[2]
    );
    // Measured |dV1| 0.017 %, |dV2| 0.0005 %, |dV0| 0.0003 %: V1's is the secondary
    // voltage control still closing the droop's offset (it decays as e^{-t / 2 s}, see
    // `emt_bess.rs`), V2's and V0's the trapezoid's 3e-5. Bounds 1.5x and 4x.
    assert!(d[0] < 0.025, "{d:?}");
    assert!(d[1] < 0.002 && d[2] < 0.002, "{d:?}");
    // The shed load moved V0 by 0.98 % of V1, 500 times the bound: not vacuous.
    assert!(before[2] > 0.5, "{before:?}");
}

/// In the BESS plant the PV's current limit is the nameplate one on the PCC's rated
/// voltage (4.16 kV / sqrt 3, the base the phasor solution gives the bus): 1.1 sqrt(2)
/// 5 MVA / (3 x 2401.8 V) = 1079.5 A peak, not one on the operating voltage (0.9994 pu
/// here would give 1080.2 A).
#[test]
fn bess_plant_pv_limit_is_the_nameplate_one() {
    let case = paper_case();
    let emt = BessEmtPlant::from_case(&case, &EmtPlantOptions::default()).unwrap();
    let want = 1.1 * 2f64.sqrt() * 5e6 / (3.0 * 4160.0 / 3f64.sqrt());
    let got = emt.pv().unwrap().current_limit_a();
    println!("BESS plant PV limit {got:.2} A, nameplate {want:.2} A");
    assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
}

/// An unknown load name is an error naming it, and no breaker operates.
#[test]
fn unknown_load_names_are_rejected() {
    let case = paper_case();
    let mut emt = BessEmtPlant::from_case(&case, &EmtPlantOptions::default()).unwrap();
    let e = emt.open_loads(&["pcc_a", "nonesuch"]).unwrap_err();
    assert!(e.to_string().contains("nonesuch"), "{e}");
    emt.run_until(0.02).unwrap();
    assert_eq!(emt.load_poles_closed("pcc_a").unwrap(), vec![true]);
    assert!(emt.close_loads(&["x"]).is_err());
    assert_eq!(emt.pv_poles_closed().unwrap(), [true; 3]);
}

/// A 4.16 kV bus behind an impedance with a PV (rating 1 MVA) and a constant-power load.
fn pv_circuit(p_pv_w: f64) -> (Simulation, ComponentId) {
    let mut net = Network::new("pv");
    net.vsources.push(Vsource {
        name: "src".into(),
        phases: 3,
        bus1: Terminal::new("s", vec![1, 2, 3]),
        bus2: Terminal::new("s", vec![0, 0, 0]),
        base_kv: 4.16,
        pu: 1.0,
        angle_rad: 0.3,
        frequency_hz: F,
        z1_ohm: Complex64::new(0.2, 1.2),
        z0_ohm: Complex64::new(0.4, 3.0),
        enabled: true,
    });
    net.loads.push(Load {
        name: "l".into(),
        phases: 3,
        bus1: Terminal::new("s", vec![1, 2, 3, 0]),
        conn: Connection::Wye,
        kv: 4.16,
        p_w: 600e3,
        q_var: 200e3,
        model: LoadModel::ConstantPq,
        vminpu: 0.9,
        vmaxpu: 1.1,
        vlowpu: 0.5,
        enabled: true,
    });
    net.inverters.push(CurrentInverter {
        name: "pv".into(),
        bus1: Terminal::new("s", vec![1, 2, 3]),
        p_w: p_pv_w,
        q_var: 0.0,
        rating_va: 1e6,
        enabled: true,
    });
    // The bus's rated voltage, as a feeder script gives it (`setkVBase`): the PV's
    // current limit is defined on it.
    net.bus_kv_base.insert("s".into(), 4.16);
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.solve().unwrap();
    let mut c = Circuit::new();
    let map = c.add_network(&net, &NetworkOptions::default()).unwrap();
    let mut sim = Simulation::new(c, DT).unwrap();
    let v0 = sim.phasor_voltages(&pf);
    sim.set_state_from_phasor(&v0, F).unwrap();
    (sim, map.inverters[0].1)
}

fn pv(sim: &Simulation, id: ComponentId) -> &GridFollowingInverter {
    sim.component::<GridFollowingInverter>(id).unwrap()
}

/// Power delivered by the PV averaged over the next cycle, W.
fn pv_power_over_a_cycle(sim: &mut Simulation, id: ComponentId) -> f64 {
    let n = (1.0 / F / DT).round() as usize;
    let mut acc = 0.0;
    for _ in 0..n {
        sim.step().unwrap();
        acc -= sim.absorbed_power(id);
    }
    acc / n as f64
}

/// The PV breaker: the first pole opens at its current zero within half a cycle, the two
/// others together at their common zero, all within one cycle; the currents are then
/// exactly zero. Reclosed after 0.1 s, the PLL (which kept tracking the grid side)
/// brings the power back to its set point within 2 % in 0.3 s.
#[test]
fn pv_breaker_opens_pole_by_pole_and_recloses_in_sync() {
    let p_set = 400e3;
    let (mut sim, id) = pv_circuit(p_set);
    sim.run_until(0.05).unwrap();
    let p0 = pv_power_over_a_cycle(&mut sim, id);
    assert!((p0 - p_set).abs() < 0.01 * p_set, "{p0}");
    let t_trip = sim.time();
    assert!(sim
        .component_mut::<GridFollowingInverter>(id)
        .unwrap()
        .trip());
    let mut prev = pv(&sim, id).phase_currents_a();
    let mut prev2 = [f64::NAN; 3];
    let mut opened: [Option<(f64, f64, f64)>; 3] = [None; 3];
    let r0 = sim.refactor_count();
    for _ in 0..(1.0 / F / DT).round() as usize {
        let t_start = sim.time();
        sim.step().unwrap();
        let poles = pv(&sim, id).poles_closed();
        let i = pv(&sim, id).phase_currents_a();
        for k in 0..3 {
            match opened[k] {
                None if !poles[k] => opened[k] = Some((t_start, prev[k], prev[k] - prev2[k])),
                Some(_) => assert_eq!(i[k], 0.0, "phase {k} open but carries current"),
                None => {}
            }
        }
        prev2 = prev;
        prev = i;
    }
    let t: Vec<f64> = (0..3)
        .map(|k| {
            let (t_open, i_open, di) = opened[k].unwrap_or_else(|| panic!("pole {k} still closed"));
            println!(
                "PV pole {k}: opened {:.3} ms after the trip, interrupted {:.3e} A (one-step change {:.3e} A)",
                (t_open - t_trip) * 1e3,
                i_open,
                di
            );
            assert!(i_open.abs() <= di.abs() + 1e-9, "pole {k}: {i_open} vs {di}");
            t_open - t_trip
        })
        .collect();
    let first = t.iter().cloned().fold(f64::INFINITY, f64::min);
    let last = t.iter().cloned().fold(0.0, f64::max);
    assert!(first <= HALF_CYCLE_S + 1e-9, "{t:?}");
    assert!(last <= 2.0 * HALF_CYCLE_S, "{t:?}");
    // The two last poles open together a quarter cycle after the first.
    let mut sorted = t.clone();
    sorted.sort_by(f64::total_cmp);
    assert!((sorted[2] - sorted[1]).abs() < 0.5 * DT, "{t:?}");
    assert!(
        (sorted[1] - sorted[0] - 0.25 / F).abs() < 0.1 / F,
        "{t:?}: the line-line current's zero is a quarter cycle later"
    );
    println!(
        "PV trip: {} numeric factorisations for 2 opening instants",
        sim.refactor_count() - r0
    );
    sim.run_until(t_trip + 0.1).unwrap();
    assert_eq!(pv(&sim, id).phase_currents_a(), [0.0; 3]);
    assert!(pv_power_over_a_cycle(&mut sim, id).abs() < 1e-9);
    assert!(sim
        .component_mut::<GridFollowingInverter>(id)
        .unwrap()
        .close());
    let t_close = sim.time();
    sim.step().unwrap();
    assert_eq!(pv(&sim, id).poles_closed(), [true; 3]);
    sim.run_until(t_close + 0.3).unwrap();
    let p1 = pv_power_over_a_cycle(&mut sim, id);
    let w = pv(&sim, id).omega();
    println!(
        "PV reclosed: {:.2} kW after 0.3 s (set point {:.0} kW), PLL {:.4} Hz",
        p1 / 1e3,
        p_set / 1e3,
        w / (2.0 * std::f64::consts::PI)
    );
    assert!((p1 - p_set).abs() < 0.02 * p_set, "{p1}");
}

/// A set point of 1.6 MW on a 1 MVA PV: the current magnitude saturates at the
/// nameplate limit `i_max = 1.1 sqrt(2) S_rated / (3 V_rated)` with V_rated the bus's
/// 4.16 kV / sqrt(3): 215.9 A peak, in the dq frame and in the phase currents' peaks.
#[test]
fn pv_current_reference_saturates_at_the_limit() {
    let (mut sim, id) = pv_circuit(400e3);
    let i_max = 1.1 * 2f64.sqrt() * 1e6 / (3.0 * 4160.0 / 3f64.sqrt());
    assert!((i_max - 215.9).abs() < 0.05, "{i_max}");
    assert!(
        (pv(&sim, id).current_limit_a() - i_max).abs() < 1e-9 * i_max,
        "the model's limit {} A",
        pv(&sim, id).current_limit_a()
    );
    sim.component_mut::<GridFollowingInverter>(id)
        .unwrap()
        .set_power(Complex64::new(1.6e6, 0.0));
    sim.run_until(0.3).unwrap();
    let idq = pv(&sim, id).current_dq().norm();
    let mut peak = [0.0f64; 3];
    for _ in 0..(1.0 / F / DT).round() as usize {
        sim.step().unwrap();
        let i = pv(&sim, id).phase_currents_a();
        for k in 0..3 {
            peak[k] = peak[k].max(i[k].abs());
        }
    }
    let p = pv_power_over_a_cycle(&mut sim, id);
    println!(
        "PV at 1.6 MW set point: |i_dq| {idq:.2} A, phase peaks {peak:.2?} A, i_max {i_max:.2} A, power {:.1} kW",
        p / 1e3
    );
    // Saturated, the current loop holds |i_dq| at the limit (measured to 1e-5); the phase
    // peaks are sampled every 50 us, at most (w h / 2)^2 / 2 = 4.4e-5 below the true peak.
    // Bound 1e-3 on both (a quarter of the 0.4 % between the nameplate limit and one on
    // the operating voltage).
    assert!((idq - i_max).abs() < 1e-3 * i_max, "{idq} vs {i_max}");
    for x in peak {
        assert!((x - i_max).abs() < 1e-3 * i_max, "{x} vs {i_max}");
    }
    // Unlimited it would deliver 1.6 MW; limited, about 1.1 MW.
    assert!(p < 1.2e6 && p > 1.0e6, "{p}");
}
