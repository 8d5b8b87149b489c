//! The EMT plant against the phasor model it is built from.
//!
//! - Sequence shunts, controlled (constant-power, constant-current) loads and the
//!   PLL-synchronised PV against the phasor law they implement (analytic `Y V`, the
//!   phasor power flow), and the loads' time constant.
//! - The grid-forming BESS (averaged inverter, LC filter, droop, secondary, alpha-beta PR
//!   or dual dq PI inner loops) replacing the phasor model's ideal source: first cycle
//!   after the phasor initialisation, and the steady state after the paper's load step
//!   (BESS in-phase currents (0.1, 0.6, 0.3) pu -> (-0.4, 0.2, -0.1) pu), for Y-Yg,
//!   Y-Yg with a zigzag grounding transformer and Delta-Yg, loads lumped at the PCC and on
//!   the full IEEE 123 feeder: PCC V1 within 0.04 % (lumped, 1 s after the step) or
//!   0.05 % (feeder, 0.6 s), V2 and V0 within 0.003 % of V1, VUF within 0.003 percentage
//!   point of the phasor solution of the final point, and every node within 4e-4 pu
//!   (lumped) or 5.5e-4 pu (feeder); see [`Bounds`].

use crate::common;

use common::{fundamental_node_phasors, islanded_ieee123};
use num_complex::Complex64;
use plant::bess::{BessPlantSpec, GroundingKind, GroundingTransformer, VectorGroup};
use plant::emt::bess::{BessEmtPlant, EmtPlantOptions, InnerLoop};
use plant::emt::build::NetworkOptions;
use plant::emt::elements::{IdealVoltageSource, TheveninSource, Waveform};
use plant::emt::load_step::{self, LoadStep, PAPER_AFTER_PU, PAPER_BEFORE_PU};
use plant::emt::loads::PowerLoads;
use plant::emt::port::instantaneous;
use plant::emt::shunt::SequenceShunt;
use plant::emt::{Circuit, Simulation};
use plant::network::*;
use plant::phasor::PowerFlow;
use plant::sequence::fortescue;
use plant::unbalance::PlantCase;
use std::f64::consts::PI;

const DT: f64 = 50e-6;
const F: f64 = 60.0;

/// Y-Yg, Y-Yg + zigzag GT, Delta-Yg: the paper's three configurations, three-limb core
/// with the calibrated zero-sequence magnetising reactance (0.4105 pu).
fn configs() -> Vec<(&'static str, BessPlantSpec)> {
    let mut base = BessPlantSpec::reference("149");
    base.transformer.zm0_pu = Complex64::new(0.0, 0.4105);
    let mut gt = base.clone();
    gt.grounding = Some(GroundingTransformer {
        kind: GroundingKind::Zigzag,
        rating_va: 3.772e6,
        z0_pu: Complex64::new(0.0, 0.6185),
    });
    let mut dyg = base.clone();
    dyg.transformer.vector_group = VectorGroup::DeltaYg;
    vec![("Y-Yg", base), ("Y-Yg+GT", gt), ("Delta-Yg", dyg)]
}

/// A sequence shunt driven by an unbalanced ideal source draws `Y V` per phase: the
/// magnetising branch (conductance, inverse inductance in both sequences), a zigzag
/// grounding transformer (Y1 = 0: a rank-one inverse inductance) and a capacitive zero
/// sequence with an inductive positive sequence.
#[test]
fn sequence_shunt_draws_its_phasor_admittance() {
    let v = [
        Complex64::from_polar(2400.0, 0.1),
        Complex64::from_polar(2300.0, 0.1 - 2.0),
        Complex64::from_polar(2500.0, 0.1 + 2.2),
    ];
    let cases = [
        (Complex64::new(1e-3, -5e-3), Complex64::new(0.0, -0.2)),
        (Complex64::new(0.0, 0.0), Complex64::new(0.0, -0.35)),
        (Complex64::new(2e-4, -1e-3), Complex64::new(1e-3, 4e-3)),
    ];
    for (y1, y0) in cases {
        let mut c = Circuit::new();
        let n = [c.node("b", 1), c.node("b", 2), c.node("b", 3)];
        let waves = v
            .iter()
            .map(|&rms| Waveform::Sinusoid {
                rms,
                frequency_hz: F,
            })
            .collect();
        c.add(IdealVoltageSource::new("src", &n, waves).unwrap());
        let sh = c.add(SequenceShunt::new("sh", n, y1, y0, F).unwrap());
        let mut sim = Simulation::new(c, DT).unwrap();
        let mut ph = vec![Complex64::new(0.0, 0.0); 4];
        ph[1..].copy_from_slice(&v);
        sim.set_state_from_phasor(&ph, F).unwrap();
        let y = plant::phasor::yprim::sequence_shunt(y1, y0);
        let want = y.mul_vec(&v);
        let w = 2.0 * PI * F;
        let mut worst = 0.0f64;
        for _ in 0..1000 {
            sim.step().unwrap();
            let i = sim
                .component::<SequenceShunt>(sh)
                .unwrap()
                .phase_currents(sim.voltages());
            for k in 0..3 {
                let e = instantaneous(want[k], w, sim.time());
                worst = worst.max((i[k] - e).abs() / want[k].norm().max(1.0));
            }
        }
        println!("Y1 = {y1}, Y0 = {y0}: worst current error {worst:.2e} of the phase current");
        // The trapezoid turns w L into (2/h) tan(w h / 2) L: a relative (w h)^2 / 12 =
        // 3.0e-5 at 60 Hz and 50 us, the same in C. Measured 8-9e-5 of the phase current
        // (the warping of both sequences' parts, with the phase shift of a half step in
        // the instantaneous comparison): bound 2e-4.
        assert!(worst < 2e-4, "Y1 = {y1}, Y0 = {y0}: {worst}");
    }
}

/// A load on bus `s` drawing `s_va` at rated voltage.
fn pq_load(
    name: &str,
    nodes: Vec<u32>,
    phases: usize,
    conn: Connection,
    kv: f64,
    s_va: Complex64,
    model: LoadModel,
) -> Load {
    Load {
        name: name.into(),
        phases,
        bus1: Terminal::new("s", nodes),
        conn,
        kv,
        p_w: s_va.re,
        q_var: s_va.im,
        model,
        vminpu: 0.9,
        vmaxpu: 1.1,
        vlowpu: 0.5,
        enabled: true,
    }
}

/// Constant-power (wye and delta) and constant-current loads and a grid-following PV on
/// a bus fed through an impedance (so the voltages are unbalanced and off rated): the
/// EMT steady state equals the phasor power flow node by node, each load draws its
/// phasor power, and after a set-point step the load current covers 1 - 1/e of the
/// change in one time constant.
///
/// The step's fraction is checked on a stiff source (its impedance scaled by 1e-4), where
/// the load law's target `S / V` does not move: the current filter `I(k+1) = I(k) +
/// a (target - I(k))` with `a = 1 - e^{-T_s/tau}` covers exactly `1 - e^{-n T_s / tau}`
/// after `n` samples, `1 - 1/e` after `tau = 20 T_s` (measured 0.63212, within 5e-6;
/// bound 1e-4). Behind the 1.2 ohm source the voltage moves while the current changes,
/// and the constant-power target `S / V~` (a phasor: magnitude and angle) moves with it
/// through the notch-filtered estimate `V~`: the fraction of the complex change covered
/// after one time constant is then 0.682, a property of that coupled response, not of
/// the time constant (which the stiff case isolates).
#[test]
fn controlled_loads_and_pv_match_the_phasor_model() {
    let (worst, worst_s, _) = loads_and_pv(1.0);
    // Measured 4.4e-6 pu and 3.7e-7: the steady state equals the phasor law exactly
    // (module docs of `plant::emt::loads`) up to the trapezoid's warping of the source
    // and line reactance, (w h)^2 / 12 = 3e-5 relative on a 1.2 ohm source drop of a few
    // percent, about 1e-6 pu: bounds 2e-5 pu and 2e-6.
    assert!(worst < 2e-5, "{worst}");
    assert!(worst_s < 2e-6, "{worst_s}");
    let (_, _, frac) = loads_and_pv(1e-4);
    let want = 1.0 - (-1.0f64).exp();
    println!("stiff source: {frac:.5} of the change after one time constant ({want:.5})");
    assert!((frac - want).abs() < 1e-4, "{frac}");
}

/// The loads-and-PV bus with the source impedance scaled by `z_scale`: worst node error
/// (pu), worst load power error (relative), and the wye load's step fraction after one
/// time constant.
fn loads_and_pv(z_scale: f64) -> (f64, f64, f64) {
    let mut net = Network::new("loads");
    net.vsources.push(Vsource {
        name: "src".into(),
        phases: 3,
        bus1: Terminal::new("s", vec![1, 2, 3]),
        bus2: Terminal::new("s", vec![0, 0, 0]),
        base_kv: 4.16,
        pu: 1.02,
        angle_rad: 0.3,
        frequency_hz: F,
        z1_ohm: Complex64::new(0.2, 1.2) * z_scale,
        z0_ohm: Complex64::new(0.4, 3.0) * z_scale,
        enabled: true,
    });
    let kv = 4.16;
    net.loads.push(pq_load(
        "a",
        vec![1, 0],
        1,
        Connection::Wye,
        kv / 3f64.sqrt(),
        Complex64::new(400e3, 150e3),
        LoadModel::ConstantPq,
    ));
    net.loads.push(pq_load(
        "bc",
        vec![2, 3],
        1,
        Connection::Delta,
        kv,
        Complex64::new(300e3, -80e3),
        LoadModel::ConstantPq,
    ));
    net.loads.push(pq_load(
        "i3",
        vec![1, 2, 3, 0],
        3,
        Connection::Wye,
        kv,
        Complex64::new(250e3, 100e3),
        LoadModel::ConstantI,
    ));
    net.inverters.push(CurrentInverter {
        name: "pv".into(),
        bus1: Terminal::new("s", vec![1, 2, 3]),
        p_w: 350e3,
        q_var: 60e3,
        rating_va: 1e6,
        enabled: true,
    });
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.set_tolerance_pu(1e-12);
    pf.set_max_iterations(200);
    pf.solve().unwrap();
    let mut c = Circuit::new();
    let map = c
        .add_network(pf.network(), &NetworkOptions::default())
        .unwrap();
    let bank = map.power_loads.expect("the controlled loads");
    let mut sim = Simulation::new(c, DT).unwrap();
    let v0 = sim.phasor_voltages(&pf);
    sim.set_state_from_phasor(&v0, F).unwrap();
    sim.run_until(0.1).unwrap();
    let got = fundamental_node_phasors(&mut sim, F, 3);
    let vb = 4160.0 / 3f64.sqrt();
    let worst = (1..got.len())
        .map(|i| (got[i] - v0[i]).norm() / vb)
        .fold(0.0, f64::max);
    let loads = sim.component::<PowerLoads>(bank).unwrap();
    let mut worst_s = 0.0f64;
    for (i, s) in pf.load_powers() {
        let e = (loads.power(i).unwrap() - s).norm() / s.norm();
        worst_s = worst_s.max(e);
    }
    println!("controlled loads + PV (source x {z_scale}): worst node error {worst:.2e} pu, worst load power error {worst_s:.2e}");
    // Set-point step of the wye load: after one time constant 1 - 1/e of the way.
    let tau = NetworkOptions::default().power_loads.tau_s;
    let i0 = sim
        .component::<PowerLoads>(bank)
        .unwrap()
        .current_phasors(0)
        .unwrap()[0];
    sim.component_mut::<PowerLoads>(bank)
        .unwrap()
        .set_power(0, 800e3, 300e3);
    sim.run_until(sim.time() + tau).unwrap();
    let i1 = sim
        .component::<PowerLoads>(bank)
        .unwrap()
        .current_phasors(0)
        .unwrap()[0];
    sim.run_until(sim.time() + 20.0 * tau).unwrap();
    let i_inf = sim
        .component::<PowerLoads>(bank)
        .unwrap()
        .current_phasors(0)
        .unwrap()[0];
    let frac = (i1 - i0).norm() / (i_inf - i0).norm();
    println!("load step (source x {z_scale}): {frac:.4} of the change after one time constant");
    (worst, worst_s, frac)
}

struct Point {
    case: PlantCase,
    after: PlantCase,
    step: LoadStep,
}

fn paper_points(mut case: PlantCase) -> Point {
    load_step::realise_currents(&mut case, PAPER_BEFORE_PU, 1.0).unwrap();
    let mut after = case.clone();
    load_step::step_to(&mut after, PAPER_AFTER_PU, 1.0).unwrap();
    let step = LoadStep::from_case(&after);
    Point { case, after, step }
}

fn options(scheme: InnerLoop) -> EmtPlantOptions {
    let mut o = EmtPlantOptions::default();
    o.control.scheme = scheme;
    o
}

/// PCC sequence errors |dV1|, |dV2|, |dV0| in % of V1, VUF error in percentage points,
/// and the worst node error in pu of the node base (angle-aligned, see below), of `got`
/// against the phasor solution `pf`.
fn compare(emt: &BessEmtPlant, got: &[Complex64], pf: &PowerFlow) -> ([f64; 3], f64, f64) {
    let want = emt.sim.phasor_voltages(pf);
    let pcc = emt.pcc;
    let sg = fortescue(pcc.map(|n| got[n]));
    let sw = fortescue(pcc.map(|n| want[n]));
    let v1 = sw.positive.norm();
    let d = [
        (sg.positive.norm() - v1).abs() / v1 * 100.0,
        (sg.negative.norm() - sw.negative.norm()).abs() / v1 * 100.0,
        (sg.zero.norm() - sw.zero.norm()).abs() / v1 * 100.0,
    ];
    let vuf = |s: &plant::sequence::Sequence| s.vuf_paper().unwrap() * 100.0;
    let dvuf = (vuf(&sg) - vuf(&sw)).abs();
    // The island's absolute angle is arbitrary: the transient of the frequency (droop,
    // then secondary) leaves an angle offset. Nodes are compared after aligning the PCC
    // positive sequence.
    let align = Complex64::from_polar(1.0, sw.positive.arg() - sg.positive.arg());
    let got: Vec<Complex64> = got.iter().map(|g| g * align).collect();
    let star = emt.bess().nodes().1;
    let mut worst = 0.0f64;
    for (i, g) in got.iter().enumerate().skip(1) {
        let (bus, k) = emt.sim.circuit().node_key(i);
        if let Some(p) = pf.node_index(bus, k) {
            let (g, w) = relative_to_star(emt, i, *g, want[i], got[star], want[star]);
            let e = (g - w).norm() / pf.nodes()[p].vbase_v;
            if e > worst {
                worst = e;
                if std::env::var("WHERE").is_ok() {
                    println!(
                        "  {} {:.3e} got {g:.3} want {w:.3}",
                        emt.sim.circuit().node_name(i),
                        e
                    );
                }
            }
        }
    }
    (d, dvuf, worst)
}

/// The inverter side of the BESS transformer floats (ungrounded wye or delta winding,
/// the filter capacitors' star point, the DC midpoint): its common-mode voltage to
/// ground is set in the phasor model by OpenDSS's anti-floating susceptances alone and in
/// the EMT also by the modulator's common-mode (min-max) offset. It carries no current
/// and is not part of either model's result, so nodes of that bus are compared relative
/// to the capacitor star point (the star point itself gives 0).
fn relative_to_star(
    emt: &BessEmtPlant,
    i: usize,
    got: Complex64,
    want: Complex64,
    got_star: Complex64,
    want_star: Complex64,
) -> (Complex64, Complex64) {
    if emt.sim.circuit().node_key(i).0 == plant::bess::names::INVERTER_BUS {
        (got - got_star, want - want_star)
    } else {
        (got, want)
    }
}

/// The phasor initialisation starts the BESS plant in steady state: over the first
/// cycle every node voltage stays within 1e-4 of its phasor waveform (of the node's peak
/// base), for each configuration and both inner-loop schemes.
#[test]
fn bess_first_cycle_within_1e_4_of_the_phasor_voltages() {
    for (name, spec) in configs() {
        let p = paper_points(PlantCase::lumped(&spec, F).unwrap());
        for scheme in InnerLoop::ALL {
            let mut emt = BessEmtPlant::from_case(&p.case, &options(scheme)).unwrap();
            let want = emt.sim.phasor_voltages(&p.case.pf);
            let base: Vec<f64> = (0..want.len())
                .map(|i| {
                    let (bus, k) = emt.sim.circuit().node_key(i);
                    p.case
                        .pf
                        .node_index(bus, k)
                        .map_or(0.0, |n| p.case.pf.nodes()[n].vbase_v * 2f64.sqrt())
                })
                .collect();
            let w = 2.0 * PI * F;
            let star = emt.bess().nodes().1;
            let on_inv: Vec<bool> = (0..want.len())
                .map(|i| emt.sim.circuit().node_key(i).0 == plant::bess::names::INVERTER_BUS)
                .collect();
            let mut worst = (0.0f64, String::new());
            for _ in 0..334 {
                emt.step().unwrap();
                let t = emt.sim.time();
                for i in 1..want.len() {
                    if base[i] == 0.0 {
                        continue;
                    }
                    // Inverter side: relative to the floating star (see relative_to_star).
                    let (g, x) = if on_inv[i] {
                        (
                            emt.sim.voltage(i) - emt.sim.voltage(star),
                            want[i] - want[star],
                        )
                    } else {
                        (emt.sim.voltage(i), want[i])
                    };
                    let e = (g - instantaneous(x, w, t)).abs() / base[i];
                    if e > worst.0 {
                        worst = (e, emt.sim.circuit().node_name(i));
                    }
                }
            }
            println!(
                "{name} {}: first cycle worst {:.2e} of peak at {}",
                scheme.label(),
                worst.0,
                worst.1
            );
            // The trapezoid's warping, (w h)^2 / 12 = 2.96e-5 at 60 Hz and 50 us, is what
            // is left (measured 1.9-3.0e-5 of the peak): bound 1e-4.
            assert!(worst.0 < 1e-4, "{name} {}: {worst:?}", scheme.label());
        }
    }
}

/// Runs the paper's step at `t_step`, then `settle` seconds more, and compares the last
/// three cycles with the phasor solution of the point after the step.
fn step_and_compare(
    p: &Point,
    scheme: InnerLoop,
    t_step: f64,
    settle: f64,
) -> ([f64; 3], f64, f64) {
    let mut emt = BessEmtPlant::from_case(&p.case, &options(scheme)).unwrap();
    emt.run_until(t_step).unwrap();
    p.step.apply(&mut emt).unwrap();
    emt.run_until(t_step + settle).unwrap();
    let got = fundamental_node_phasors(&mut emt.sim, F, 3);
    compare(&emt, &got, &p.after.pf)
}

/// Bounds on the settled state after the step: |dV1| (% of V1), |dV2| and |dV0| (% of V1),
/// |dVUF| (percentage points), worst node (pu).
///
/// What is left after the step is the secondary voltage control's integral action
/// closing the V1 offset of the Q-V droop: it decays as e^{-t / 2 s} (ki_v = 0.5 /s),
/// measured on Y-Yg + GT lumped |dV1| = 0.034, 0.026, 0.016, 0.006 % at 0.5, 1, 2 and 4 s
/// after the step, and the node error follows it (2.7e-4 pu at 1 s, 6e-5 at 4 s). The
/// tests stop at 1 s (lumped) and 0.6 s (feeder), where the measured worst cases are
/// |dV1| 0.026 / 0.033 %, |dV2| 0.0002 %, |dV0| 0.0010 %, |dVUF| 0.0018 / 0.0020 pp and
/// nodes 2.7e-4 / 3.6e-4 pu; each bound is about 1.5x that (V2 and V0, whose errors are
/// at the trapezoid's 3e-5 of V1, 3x).
struct Bounds {
    dv1_pct: f64,
    dv20_pct: f64,
    dvuf_pp: f64,
    node_pu: f64,
}

const LUMPED_BOUNDS: Bounds = Bounds {
    dv1_pct: 0.04,
    dv20_pct: 0.003,
    dvuf_pp: 0.003,
    node_pu: 4e-4,
};

const FEEDER_BOUNDS: Bounds = Bounds {
    dv1_pct: 0.05,
    dv20_pct: 0.003,
    dvuf_pp: 0.003,
    node_pu: 5.5e-4,
};

fn check_settled(name: &str, scheme: InnerLoop, d: [f64; 3], dvuf: f64, worst: f64, b: Bounds) {
    let l = scheme.label();
    assert!(d[0] < b.dv1_pct, "{name} {l}: |dV1| {d:?}");
    assert!(d[1] < b.dv20_pct && d[2] < b.dv20_pct, "{name} {l}: {d:?}");
    assert!(dvuf < b.dvuf_pp, "{name} {l}: {dvuf}");
    assert!(worst < b.node_pu, "{name} {l}: {worst}");
}

/// Loads lumped at the PCC: after the load step and the controls' transient (1 s), the
/// EMT steady state equals the phasor solution of the new point, for each configuration
/// and both schemes.
#[test]
fn bess_steady_state_after_the_step_matches_the_phasor_lumped() {
    for (name, spec) in configs() {
        let p = paper_points(PlantCase::lumped(&spec, F).unwrap());
        let cur = load_step::in_phase_currents_pu(
            &p.after,
            &plant::bess::measure(&p.after.pf, &p.after.handles).unwrap(),
        );
        assert!(
            (0..3).all(|k| (cur[k] - PAPER_AFTER_PU[k]).abs() < 1e-5),
            "{cur:?}"
        );
        for scheme in InnerLoop::ALL {
            let (d, dvuf, worst) = step_and_compare(&p, scheme, 0.3, 1.0);
            println!(
                "{name} {} lumped: |dV1| {:.4} %, |dV2| {:.4} %, |dV0| {:.4} % of V1, |dVUF| {:.4} pp, worst node {:.2e} pu",
                scheme.label(), d[0], d[1], d[2], dvuf, worst
            );
            check_settled(name, scheme, d, dvuf, worst, LUMPED_BOUNDS);
        }
    }
}

/// What is left after the step decays with the secondary voltage control's integral
/// action (ki_v = 0.5 /s): |dV1| 1 s and 2 s after the step give the time constant
/// 1 s / ln(dV1(1 s) / dV1(2 s)) = 1 / ki_v = 2 s (measured 2.0 s on Y-Yg + GT; within
/// 10 %, the fast modes being gone after 1 s).
#[test]
fn what_is_left_after_the_step_decays_with_the_secondary_time_constant() {
    let spec = configs().remove(1).1;
    let p = paper_points(PlantCase::lumped(&spec, F).unwrap());
    let (d1, _, _) = step_and_compare(&p, InnerLoop::AlphaBetaPr, 0.3, 1.0);
    let (d2, _, _) = step_and_compare(&p, InnerLoop::AlphaBetaPr, 0.3, 2.0);
    let tau = 1.0 / (d1[0] / d2[0]).ln();
    println!(
        "|dV1| {:.4} % after 1 s, {:.4} % after 2 s: time constant {tau:.2} s",
        d1[0], d2[0]
    );
    assert!((tau - 2.0).abs() < 0.2, "{tau} s");
}

/// The full IEEE 123 feeder (islanded, its loads rescaled per phase to the pattern,
/// constant-power and constant-current loads as controlled sources, capacitors,
/// regulators at the phasor solution's taps): after the step the EMT steady state
/// equals the phasor solution at the PCC and node by node. Shorter settling than the
/// lumped case (0.6 s) to keep the test fast; the alpha-beta scheme for every
/// configuration, the dq scheme for Y-Yg + GT.
#[test]
fn bess_steady_state_after_the_step_matches_the_phasor_ieee123() {
    let feeder = islanded_ieee123();
    for (name, spec) in configs() {
        let p = paper_points(PlantCase::feeder(&feeder, &spec).unwrap());
        let schemes: &[InnerLoop] = if name == "Y-Yg+GT" {
            &InnerLoop::ALL
        } else {
            &[InnerLoop::AlphaBetaPr]
        };
        for &scheme in schemes {
            let (d, dvuf, worst) = step_and_compare(&p, scheme, 0.2, 0.6);
            println!(
                "{name} {} IEEE 123: |dV1| {:.4} %, |dV2| {:.4} %, |dV0| {:.4} % of V1, |dVUF| {:.4} pp, worst node {:.2e} pu",
                scheme.label(), d[0], d[1], d[2], dvuf, worst
            );
            check_settled(name, scheme, d, dvuf, worst, FEEDER_BOUNDS);
        }
    }
}

/// The ideal-source side of the build: a Thevenin source is still mapped when the
/// network has one (the BESS plant excludes only its own source by name).
#[test]
fn exclude_leaves_out_only_the_named_element() {
    let mut net = Network::new("x");
    for name in ["a", "b"] {
        net.vsources.push(Vsource {
            name: name.into(),
            phases: 3,
            bus1: Terminal::new(name, vec![1, 2, 3]),
            bus2: Terminal::new(name, vec![0, 0, 0]),
            base_kv: 4.16,
            pu: 1.0,
            angle_rad: 0.0,
            frequency_hz: F,
            z1_ohm: Complex64::new(0.1, 1.0),
            z0_ohm: Complex64::new(0.1, 1.0),
            enabled: true,
        });
    }
    let mut c = Circuit::new();
    let opts = NetworkOptions {
        exclude: vec!["VSOURCE.A".into()],
        ..NetworkOptions::default()
    };
    let map = c.add_network(&net, &opts).unwrap();
    assert_eq!(map.vsources.len(), 1);
    assert_eq!(map.vsources[0].0, 1);
    let sim = Simulation::new(c, DT).unwrap();
    assert!(sim.component::<TheveninSource>(map.vsources[0].1).is_some());
}

/// The line banks ([`plant::emt::bank`]) are the same circuit as a component per line
/// and per bus shunt: IEEE 123 (loads at rated impedance) from the phasor solution, 400
/// steps both ways, node voltages equal to rounding (1e-8 of the peak; the matrices sum
/// the same entries in another order) and the same stored energy.
#[test]
fn line_banks_equal_separate_line_components() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let mut net = plant::dss::read_file(&path).unwrap().network;
    for l in &mut net.loads {
        l.model = LoadModel::ConstantZ;
    }
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.solve().unwrap();
    let solved = pf.network().clone();
    let run = |no_banks: bool| {
        let mut c = Circuit::new();
        let opts = NetworkOptions {
            no_banks,
            ..NetworkOptions::default()
        };
        c.add_network(&solved, &opts).unwrap();
        let n = c.n_components();
        let mut sim = Simulation::new(c, DT).unwrap();
        let v0 = sim.phasor_voltages(&pf);
        sim.set_state_from_phasor(&v0, F).unwrap();
        let mut trace = Vec::new();
        for _ in 0..400 {
            sim.step().unwrap();
            trace.extend_from_slice(sim.voltages());
        }
        (n, trace, sim.stored_energy())
    };
    let (nb, banked, eb) = run(false);
    let (ns, separate, es) = run(true);
    let scale = separate.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let worst = banked
        .iter()
        .zip(&separate)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!("{nb} components banked, {ns} separate: worst difference {:.1e} of the peak, energy {eb:.6e} vs {es:.6e} J", worst / scale);
    assert!(ns - nb >= 200, "{nb} vs {ns}");
    assert!(worst < 1e-8 * scale, "{worst}");
    assert!((eb - es).abs() < 1e-9 * es.abs());
}
