//! EMT sinusoidal steady state against the phasor power flow of the same network:
//! transformers of every vector group feeding resistive loads (balanced and single-phase,
//! so the zero-sequence paths are exercised), and a coupled three-phase pi section with
//! unbalanced loads. Both solvers get the same `Network`; the EMT circuit starts from the
//! phasor solution, runs 10 cycles, and the fundamental of the last 3 cycles is compared
//! node by node.

use crate::common;

use common::fundamental_node_phasors;
use num_complex::Complex64;
use plant::emt::build::NetworkOptions;
use plant::emt::transformer::{Transformer as EmtTransformer, TransformerOptions};
use plant::emt::{Circuit, Simulation};
use plant::linalg::RMat;
use plant::network::*;
use plant::phasor::PowerFlow;

const DT: f64 = 50e-6;

fn source(bus: &str, kv: f64) -> Vsource {
    Vsource {
        name: "source".into(),
        phases: 3,
        bus1: Terminal::new(bus, vec![1, 2, 3]),
        bus2: Terminal::new(bus, vec![0, 0, 0]),
        base_kv: kv,
        pu: 1.0,
        angle_rad: 0.2,
        frequency_hz: 60.0,
        z1_ohm: Complex64::new(0.05, 0.4),
        z0_ohm: Complex64::new(0.1, 1.2),
        enabled: true,
    }
}

fn winding(bus: &str, nodes: Vec<u32>, conn: Connection, kv: f64) -> Winding {
    Winding {
        terminal: Terminal::new(bus, nodes),
        conn,
        kv,
        kva: 5000.0,
        r_pct: 0.12,
        tap_pu: 1.0,
        min_tap_pu: 0.9,
        max_tap_pu: 1.1,
        num_taps: 32,
        rneut_ohm: -1.0,
        xneut_ohm: 0.0,
    }
}

/// The paper's output transformer: 5 MVA, 4160/480 V, r = 0.0012 pu per winding,
/// X = 0.06 pu, Rm = Lm = 200 pu (0.5 % no-load loss and magnetising current).
fn transformer(hv: Winding, lv: Winding) -> Transformer {
    Transformer {
        name: "xfmr".into(),
        phases: 3,
        windings: vec![hv, lv],
        xsc_pct: vec![6.0],
        noload_loss_pct: 0.5,
        imag_pct: 0.5,
        ppm_antifloat: 1.0,
        bank: None,
        enabled: true,
    }
}

fn r_load(name: &str, bus: &str, nodes: Vec<u32>, phases: usize, kv: f64, p_w: f64) -> Load {
    Load {
        name: name.into(),
        phases,
        bus1: Terminal::new(bus, nodes),
        conn: Connection::Wye,
        kv,
        p_w,
        q_var: 0.2 * p_w,
        model: LoadModel::ConstantZ,
        vminpu: 0.0,
        vmaxpu: 10.0,
        vlowpu: 0.0,
        enabled: true,
    }
}

/// Largest |V_emt - V_phasor| over the nodes, relative to the nominal phase voltage, and
/// the EMT fundamental at every node.
fn compare(net: &Network, vnom: f64) -> (f64, Simulation, PowerFlow) {
    compare_from(net, vnom, true)
}

/// As [`compare`]; `from_phasor = false` starts from zero state and runs 1 s first.
fn compare_from(net: &Network, vnom: f64, from_phasor: bool) -> (f64, Simulation, PowerFlow) {
    let mut pf = PowerFlow::new(net).unwrap();
    pf.set_tolerance_pu(1e-12);
    pf.set_max_iterations(100);
    pf.solve().unwrap();
    let mut c = Circuit::new();
    c.add_network(net, &NetworkOptions::default()).unwrap();
    let mut sim = Simulation::new(c, DT).unwrap();
    if from_phasor {
        let v0 = sim.phasor_voltages(&pf);
        sim.set_state_from_phasor(&v0, 60.0).unwrap();
        sim.run_until(7.0 / 60.0).unwrap();
    } else {
        sim.run_until(1.0).unwrap();
    }
    let got = fundamental_node_phasors(&mut sim, 60.0, 3);
    let mut worst = 0.0f64;
    for (i, g) in got.iter().enumerate().skip(1) {
        let (bus, k) = sim.circuit().node_key(i);
        let p = pf
            .node_index(bus, k)
            .expect("every EMT node is a phasor node");
        let want = pf.voltages()[p];
        worst = worst.max((g - want).norm() / vnom);
    }
    (worst, sim, pf)
}

fn lv_nominal() -> f64 {
    480.0 / 3f64.sqrt()
}

fn network_with(t: Transformer, loads: Vec<Load>) -> Network {
    let mut n = Network::new("xfmr-test");
    n.options.voltage_bases_kv = vec![4.16, 0.48];
    n.vsources.push(source("hv", 4.16));
    n.transformers.push(t);
    n.loads.extend(loads);
    n
}

/// Unbalanced LV load: a three-phase load plus a heavy single-phase one on phase a.
fn unbalanced_loads() -> Vec<Load> {
    vec![
        r_load("l3", "lv", vec![1, 2, 3, 0], 3, 0.48, 2.0e6),
        r_load("l1", "lv", vec![1, 0], 1, 0.277, 0.8e6),
    ]
}

/// A few times the trapezoid's relative warping of a reactance, (w h)^2 / 12 = 2.96e-5
/// at 60 Hz and 50 us, for circuits whose voltages are set by transformer reactances.
const WARPING_BOUND: f64 = 1e-4;

/// Where the reactive drop is a tenth of the voltage or less (a line section, a feeder),
/// the warping moves the nodes by that fraction of 3e-5: measured 3-4e-6; bound 1.5e-5.
const LINE_WARPING_BOUND: f64 = 1.5e-5;

fn check_config(name: &str, hv: Winding, lv: Winding) {
    let net = network_with(transformer(hv, lv), unbalanced_loads());
    let (worst, sim, pf) = compare(&net, lv_nominal());
    // Sequence quantities at the LV bus agree too.
    let k = |ph: u32| pf.node_index("lv", ph).unwrap();
    let vpf = [
        pf.voltages()[k(1)],
        pf.voltages()[k(2)],
        pf.voltages()[k(3)],
    ];
    let s = plant::sequence::fortescue(vpf);
    println!(
        "{name}: worst node error {:.2e} of V_nom; LV |V1| {:.1} V, |V2| {:.2} V, |V0| {:.2} V; {} nodes",
        worst,
        s.positive.norm(),
        s.negative.norm(),
        s.zero.norm(),
        sim.circuit().n_nodes()
    );
    // The trapezoid turns every reactance w L into (2/h) tan(w h / 2) L (and every
    // susceptance likewise): a relative (w h)^2 / 12 = 2.96e-5 at 60 Hz and 50 us. The
    // node errors are that level (measured 1.8-3.0e-5 of V_nom): bound 1e-4.
    assert!(
        worst < WARPING_BOUND,
        "{name}: expected the trapezoidal warping level, got {worst:e}"
    );
    // The same steady state is reached from zero state: it is the EMT's own, not the
    // initial condition kept.
    let (worst0, _, _) = compare_from(&net, lv_nominal(), false);
    println!("{name} from zero state after 1 s: worst node error {worst0:.2e} of V_nom");
    // Measured 2.3-3.9e-5: the same warping once the start-up transient has decayed.
    assert!(worst0 < WARPING_BOUND, "{name} from zero: {worst0:e}");
}

/// Delta (HV) - grounded wye (LV): the ANSI 30 degree shift and the delta's
/// zero-sequence trap come out of the connections in both models.
#[test]
fn delta_wye_grounded_matches_phasor() {
    check_config(
        "Dyg",
        winding("hv", vec![1, 2, 3], Connection::Delta, 4.16),
        winding("lv", vec![1, 2, 3, 0], Connection::Wye, 0.48),
    );
}

/// Ungrounded wye (HV neutral on a node of its own) - grounded wye: the LV zero-sequence
/// current has no HV return and must flow through the magnetising branch, so the LV
/// zero-sequence voltage is large; both models must agree on it.
#[test]
fn wye_wye_grounded_matches_phasor() {
    check_config(
        "Yyg",
        winding("hv", vec![1, 2, 3, 4], Connection::Wye, 4.16),
        winding("lv", vec![1, 2, 3, 0], Connection::Wye, 0.48),
    );
}

/// Grounded wye - grounded wye.
#[test]
fn grounded_wye_wye_matches_phasor() {
    check_config(
        "YgYg",
        winding("hv", vec![1, 2, 3, 0], Connection::Wye, 4.16),
        winding("lv", vec![1, 2, 3, 0], Connection::Wye, 0.48),
    );
}

/// Grounded wye (HV) - delta (LV), with a neutral impedance on the HV side and an
/// off-nominal tap: the delta direction is reversed (HV wye leads) and the neutral
/// impedance carries the HV zero-sequence current of an unbalanced delta-connected LV
/// load.
#[test]
fn wye_grounded_delta_with_neutral_impedance_and_tap_matches_phasor() {
    let mut hv = winding("hv", vec![1, 2, 3, 0], Connection::Wye, 4.16);
    hv.rneut_ohm = 2.0;
    hv.xneut_ohm = 3.0;
    hv.tap_pu = 1.025;
    let lv = winding("lv", vec![1, 2, 3], Connection::Delta, 0.48);
    let mut loads = vec![r_load("l3", "lv", vec![1, 2, 3], 3, 0.48, 2.0e6)];
    loads[0].conn = Connection::Delta;
    let mut l1 = r_load("l1", "lv", vec![1, 2], 1, 0.48, 0.9e6);
    l1.conn = Connection::Delta;
    loads.push(l1);
    // A single-phase HV load gives the HV neutral impedance a zero-sequence current.
    loads.push(r_load("h1", "hv", vec![2, 0], 1, 2.4, 0.6e6));
    let net = network_with(transformer(hv, lv), loads);
    let (worst, _, _) = compare(&net, lv_nominal());
    println!("YgD with Zn and tap: worst node error {worst:.2e} of V_nom");
    assert!(worst < WARPING_BOUND, "{worst:e}");
}

/// Three-winding transformer (Yg-yg-d, tertiary loaded): the (nw-1) coupled branch model.
#[test]
fn three_winding_transformer_matches_phasor() {
    let hv = winding("hv", vec![1, 2, 3, 0], Connection::Wye, 4.16);
    let lv = winding("lv", vec![1, 2, 3, 0], Connection::Wye, 0.48);
    let mut tv = winding("tv", vec![1, 2, 3], Connection::Delta, 0.48);
    tv.kva = 2500.0;
    let mut t = transformer(hv, lv);
    t.windings.push(tv);
    t.xsc_pct = vec![6.0, 8.0, 4.0];
    let mut loads = unbalanced_loads();
    let mut lt = r_load("t3", "tv", vec![1, 2, 3], 3, 0.48, 0.5e6);
    lt.conn = Connection::Delta;
    loads.push(lt);
    let mut net = network_with(t, loads);
    net.options.voltage_bases_kv = vec![4.16, 0.48];
    let (worst, _, _) = compare(&net, lv_nominal());
    println!("three-winding: worst node error {worst:.2e} of V_nom");
    assert!(worst < WARPING_BOUND, "{worst:e}");
}

/// A coupled three-phase pi section (IEEE 123 line code 1 matrices, 1.2 km, with shunt
/// capacitance) feeding unbalanced wye and delta loads.
#[test]
fn coupled_pi_line_matches_phasor() {
    let per_mile = 1.0 / 1609.344;
    let r = RMat::from_rows(&[
        vec![0.3465, 0.1560, 0.1580],
        vec![0.1560, 0.3375, 0.1535],
        vec![0.1580, 0.1535, 0.3414],
    ])
    .unwrap()
    .scaled(per_mile);
    let x = RMat::from_rows(&[
        vec![1.0179, 0.5017, 0.4236],
        vec![0.5017, 1.0478, 0.3849],
        vec![0.4236, 0.3849, 1.0348],
    ])
    .unwrap()
    .scaled(per_mile);
    // Nodal capacitance from the line code's susceptance (uS/mile at 60 Hz).
    let b = RMat::from_rows(&[
        vec![6.2998, -1.9958, -1.2595],
        vec![-1.9958, 5.9597, -0.7417],
        vec![-1.2595, -0.7417, 5.6386],
    ])
    .unwrap();
    let c = b.scaled(1e-6 * per_mile / (2.0 * std::f64::consts::PI * 60.0));
    let mut net = Network::new("line-test");
    net.options.voltage_bases_kv = vec![4.16];
    net.vsources.push(source("src", 4.16));
    net.lines.push(Line {
        name: "l1".into(),
        phases: 3,
        bus1: Terminal::new("src", vec![1, 2, 3]),
        bus2: Terminal::new("far", vec![1, 2, 3]),
        length_m: 1200.0,
        r_ohm_per_m: r,
        x_ohm_per_m: x,
        x_frequency_hz: 60.0,
        c_f_per_m: c,
        linecode: Some("1".into()),
        is_switch: false,
        closed: [true, true],
        enabled: true,
    });
    net.loads
        .push(r_load("a", "far", vec![1, 0], 1, 2.4, 0.5e6));
    net.loads
        .push(r_load("b", "far", vec![2, 0], 1, 2.4, 0.2e6));
    let mut d = r_load("d", "far", vec![2, 3], 1, 4.16, 0.3e6);
    d.conn = Connection::Delta;
    d.q_var = -0.1e6; // capacitive: the C branch of the load model
    net.loads.push(d);
    let (worst, _, _) = compare(&net, 4160.0 / 3f64.sqrt());
    println!("pi line: worst node error {worst:.2e} of V_nom");
    assert!(worst < LINE_WARPING_BOUND, "{worst:e}");
}

/// Three-limb core option: the zero-sequence magnetising path of a Y-yg transformer,
/// measured by applying a zero-sequence voltage on the open-circuited HV side... here the
/// LV side with HV open: the zero-sequence impedance seen from LV is then the parallel of
/// the per-phase magnetising branch and the extra Z_m0 path (both on winding 1 but
/// reflected through the leakage), checked against the analytic value.
#[test]
fn three_limb_zero_sequence_path() {
    // Yg (HV, winding 1) - y (LV floating neutral node): drive HV with a zero-sequence
    // voltage; HV winding current = v0 / (Zm || Zm0) since LV carries no zero sequence.
    let hv = winding("hv", vec![1, 2, 3, 0], Connection::Wye, 4.16);
    let lv = winding("lv", vec![1, 2, 3, 4], Connection::Wye, 0.48);
    let mut t = transformer(hv, lv);
    t.ppm_antifloat = 0.0;
    let zm0_pu = Complex64::new(0.02, 0.6);
    let opts = TransformerOptions {
        zero_sequence_magnetising_pu: Some(zm0_pu),
        no_antifloat: true,
    };
    let mut c = Circuit::new();
    let hvn: Vec<usize> = (1..=3).map(|k| c.node("hv", k)).collect();
    let lvn: Vec<usize> = (1..=4).map(|k| c.node("lv", k)).collect();
    let mut wn = vec![hvn.clone(), lvn.clone()];
    wn[0].push(0);
    let tr = EmtTransformer::from_transformer(&t, &wn, 60.0, &opts).unwrap();
    c.add(tr);
    // LV phases loaded lightly so that the LV nodes are defined (1 Mohm each to ground).
    for (k, &n) in lvn.iter().enumerate() {
        c.add(plant::emt::elements::Resistor::new(&format!("r{k}"), n, 0, 1e6).unwrap());
    }
    let v0 = Complex64::new(100.0, 0.0);
    let src = c.add(
        plant::emt::elements::IdealVoltageSource::new(
            "v0",
            &hvn,
            vec![
                plant::emt::elements::Waveform::Sinusoid {
                    rms: v0,
                    frequency_hz: 60.0
                };
                3
            ],
        )
        .unwrap(),
    );
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.run_until(2.0).unwrap();
    let (mut xs, mut ts) = (Vec::new(), Vec::new());
    for _ in 0..1000 {
        sim.step().unwrap();
        xs.push(
            sim.component::<plant::emt::elements::IdealVoltageSource>(src)
                .unwrap()
                .currents()[0],
        );
        ts.push(sim.time());
    }
    let i = common::fundamental(&xs, &ts, 60.0);
    let vb = 4160.0 / 3f64.sqrt();
    let zb = vb * vb / (5e6 / 3.0);
    let zm = 1.0 / Complex64::new(0.005, -0.005) * zb;
    let zm0 = zm0_pu * zb;
    let want = v0 / zm + v0 / zm0;
    let err = (i - want).norm() / want.norm();
    println!("three-limb: zero-sequence current {i:.3} A vs {want:.3} A (error {err:.1e})");
    // An inductive path: its current is off by the warping, 3e-5 (measured 3.0e-5).
    assert!(err < WARPING_BOUND, "{err:e}");
}

/// Phasor initialisation starts the EMT in steady state: over the first cycle every
/// instantaneous node voltage stays within 0.1 % of the nominal peak of the phasor
/// waveform `sqrt(2) Re(V e^{j w t})` (issue 4 asks for 1 %), at the Yyg transformer
/// with its large zero-sequence voltage.
#[test]
fn phasor_initialisation_starts_in_steady_state() {
    let net = network_with(
        transformer(
            winding("hv", vec![1, 2, 3, 4], Connection::Wye, 4.16),
            winding("lv", vec![1, 2, 3, 0], Connection::Wye, 0.48),
        ),
        unbalanced_loads(),
    );
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.set_tolerance_pu(1e-12);
    pf.solve().unwrap();
    let mut c = Circuit::new();
    c.add_network(&net, &NetworkOptions::default()).unwrap();
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.set_time(0.0123);
    let v0 = sim.phasor_voltages(&pf);
    sim.set_state_from_phasor(&v0, 60.0).unwrap();
    let w = 2.0 * std::f64::consts::PI * 60.0;
    let mut worst = 0.0f64;
    for _ in 0..334 {
        sim.step().unwrap();
        for (i, p) in v0.iter().enumerate().skip(1) {
            let (bus, _) = sim.circuit().node_key(i);
            let vpk = if bus == "hv" { 4160.0 } else { 480.0 } * (2.0f64 / 3.0).sqrt();
            let want = plant::emt::port::instantaneous(*p, w, sim.time());
            worst = worst.max((sim.voltage(i) - want).abs() / vpk);
        }
    }
    println!("first cycle after phasor initialisation: worst deviation {worst:.2e} of peak");
    // Measured 3.2e-6 of the peak: line-section warping (see LINE_WARPING_BOUND).
    assert!(worst < LINE_WARPING_BOUND, "{worst:e}");
}

/// The full IEEE 123 feeder (every line code, single-phase laterals, regulators at the
/// taps the phasor control settled on, switches, capacitors, wye and delta loads), loads
/// as constant impedance in both models: the EMT steady state equals the phasor solution
/// node by node.
#[test]
fn ieee123_steady_state_matches_phasor() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let mut net = plant::dss::read_file(&path).unwrap().network;
    for l in &mut net.loads {
        l.model = LoadModel::ConstantZ;
    }
    let mut pf = PowerFlow::new(&net).unwrap();
    pf.set_tolerance_pu(1e-10);
    pf.set_max_iterations(200);
    pf.solve().unwrap();
    let solved = pf.network().clone();
    let mut c = Circuit::new();
    c.add_network(&solved, &NetworkOptions::default()).unwrap();
    let mut sim = Simulation::new(c, DT).unwrap();
    let v0 = sim.phasor_voltages(&pf);
    sim.set_state_from_phasor(&v0, 60.0).unwrap();
    sim.run_until(7.0 / 60.0).unwrap();
    let got = fundamental_node_phasors(&mut sim, 60.0, 3);
    let mut worst = (0.0f64, String::new());
    for (i, g) in got.iter().enumerate().skip(1) {
        let (bus, k) = sim.circuit().node_key(i);
        let p = pf
            .node_index(bus, k)
            .expect("every EMT node is a phasor node");
        let base = pf.nodes()[p].vbase_v;
        let e = (g - pf.voltages()[p]).norm() / base;
        if e > worst.0 {
            worst = (e, format!("{bus}.{k}"));
        }
    }
    println!(
        "IEEE 123: {} EMT nodes, L nnz {}, worst node error {:.2e} pu at {}",
        sim.circuit().n_nodes(),
        sim.lu_nnz(),
        worst.0,
        worst.1
    );
    // Measured 3.9e-6 pu: the feeder's reactive drops are a few percent of the voltage.
    assert!(worst.0 < LINE_WARPING_BOUND, "{worst:?}");
}
