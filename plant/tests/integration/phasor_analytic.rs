//! Tiny circuits with closed-form answers, one per behaviour of the phasor solver.

use num_complex::Complex64;
use plant::linalg::RMat;
use plant::network::*;
use plant::phasor::PowerFlow;
use std::f64::consts::PI;

const KV: f64 = 4.16;

fn source(z_ohm: Complex64) -> Vsource {
    Vsource {
        name: "source".into(),
        phases: 3,
        bus1: Terminal::new("src", vec![1, 2, 3]),
        bus2: Terminal::new("src", vec![0, 0, 0]),
        base_kv: KV,
        pu: 1.0,
        angle_rad: 0.0,
        frequency_hz: 60.0,
        z1_ohm: z_ohm,
        z0_ohm: z_ohm,
        enabled: true,
    }
}

fn line(name: &str, from: &str, to: &str, r: f64, x: f64, len_m: f64) -> Line {
    Line {
        name: name.into(),
        phases: 3,
        bus1: Terminal::new(from, vec![1, 2, 3]),
        bus2: Terminal::new(to, vec![1, 2, 3]),
        length_m: len_m,
        r_ohm_per_m: RMat::self_mutual(3, r, 0.0),
        x_ohm_per_m: RMat::self_mutual(3, x, 0.0),
        x_frequency_hz: 60.0,
        c_f_per_m: RMat::zeros(3),
        linecode: None,
        is_switch: false,
        closed: [true, true],
        enabled: true,
    }
}

fn load(name: &str, bus: &str, model: LoadModel, p_w: f64, q_var: f64) -> Load {
    Load {
        name: name.into(),
        phases: 3,
        bus1: Terminal::new(bus, vec![1, 2, 3, 0]),
        conn: Connection::Wye,
        kv: KV,
        p_w,
        q_var,
        model,
        vminpu: 0.95,
        vmaxpu: 1.05,
        vlowpu: 0.5,
        enabled: true,
    }
}

fn net() -> Network {
    let mut n = Network::new("test");
    n.options.voltage_bases_kv = vec![KV];
    n.options.tolerance_pu = 1e-12;
    n.options.max_iter = 100;
    n.vsources.push(source(Complex64::new(0.0, 1e-6)));
    n
}

fn vln() -> f64 {
    KV * 1000.0 / 3f64.sqrt()
}

/// Constant-impedance load behind a line: a voltage divider per phase.
#[test]
fn constant_z_load_is_a_voltage_divider() {
    let mut n = net();
    n.lines.push(line("l1", "src", "a", 0.3e-3, 0.6e-3, 1000.0));
    n.loads
        .push(load("z", "a", LoadModel::ConstantZ, 900e3, 300e3));
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let zl = Complex64::new(0.3, 0.6);
    // Load impedance per phase at rated voltage: |V|^2 / conj(S).
    let zload = vln() * vln() / Complex64::new(300e3, -100e3);
    let zs = Complex64::new(0.0, 1e-6);
    let want = vln() * zload / (zs + zl + zload);
    let k = pf.node_index("a", 1).unwrap();
    let got = pf.voltages()[k];
    assert!((got - want).norm() / vln() < 1e-9, "{got} vs {want}");
    // Phase b lags by 120 degrees.
    let kb = pf.node_index("a", 2).unwrap();
    let ang = (pf.voltages()[kb] / got).arg();
    assert!((ang + 2.0 * PI / 3.0).abs() < 1e-9);
}

/// A constant-PQ load draws exactly its rating inside [vmin, vmax], and the source
/// supplies load plus line losses.
#[test]
fn constant_pq_load_draws_its_rating_and_power_balances() {
    let mut n = net();
    n.lines.push(line("l1", "src", "a", 0.1e-3, 0.2e-3, 1000.0));
    n.loads
        .push(load("pq", "a", LoadModel::ConstantPq, 1.5e6, 0.6e6));
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let s = pf.total_load_power();
    assert!((s - Complex64::new(1.5e6, 0.6e6)).norm() < 1e-3, "{s}");
    let src: Complex64 = pf.source_powers()[0].iter().sum();
    let losses = pf.losses();
    assert!(
        (src - s - losses).norm() / src.norm() < 1e-8,
        "src {src} load {s} losses {losses}"
    );
    // Line losses = 3 |I|^2 R with I = conj(S_phase / V_phase).
    let k = pf.node_index("a", 1).unwrap();
    let i = (Complex64::new(0.5e6, 0.2e6) / pf.voltages()[k]).conj();
    let want = 3.0 * i.norm_sqr() * 0.1;
    assert!((losses.re - want).abs() / want < 1e-9);
}

/// A constant-current load's current magnitude does not depend on the voltage.
#[test]
fn constant_current_load_keeps_its_current() {
    let mut n = net();
    n.lines.push(line("l1", "src", "a", 0.1e-3, 0.3e-3, 1000.0));
    n.loads
        .push(load("i", "a", LoadModel::ConstantI, 1.2e6, 0.5e6));
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let k = pf.node_index("a", 1).unwrap();
    let v = pf.voltages()[k];
    assert!(v.norm() / vln() < 0.999 && v.norm() / vln() > 0.95);
    let s = pf.load_powers()[0].1 / 3.0;
    let i = (s / v).norm();
    let want = Complex64::new(0.4e6, 0.5e6 / 3.0).norm() / vln();
    assert!((i - want).abs() / want < 1e-9, "{i} vs {want}");
}

/// Below vminpu a constant-PQ load follows OpenDSS's transition: its current magnitude
/// runs linearly from the rated-impedance current at Vlow to the rated-power current at
/// Vmin, so P = P_rated v (vlow + (1/vmin - vlow) (v - vlow)/(vmin - vlow)), continuous
/// with constant Z at vlow (P = P_rated vlow^2) and with constant P at vmin.
#[test]
fn constant_pq_load_below_vmin_becomes_impedance() {
    let mut n = net();
    n.lines.push(line("l1", "src", "a", 0.0, 4e-3, 1000.0));
    n.loads
        .push(load("pq", "a", LoadModel::ConstantPq, 2.0e6, 0.0));
    n.loads[0].vminpu = 0.99;
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let k = pf.node_index("a", 1).unwrap();
    let vpu = pf.voltages()[k].norm() / vln();
    assert!(vpu < 0.99 && vpu > 0.5, "vpu {vpu}");
    let p = pf.total_load_power().re;
    let f = (vpu - 0.5) / (0.99 - 0.5);
    let want = 2.0e6 * vpu * (0.5 + (1.0 / 0.99 - 0.5) * f);
    assert!((p - want).abs() / want < 1e-9, "{p} vs {want}");
}

fn xfmr(conn1: Connection, conn2: Connection, bus2: &str) -> Transformer {
    let w = |bus: &str, conn: Connection, kv: f64| Winding {
        terminal: Terminal::new(
            bus,
            if conn == Connection::Wye {
                vec![1, 2, 3, 0]
            } else {
                vec![1, 2, 3]
            },
        ),
        conn,
        kv,
        kva: 500.0,
        r_pct: 0.5,
        tap_pu: 1.0,
        min_tap_pu: 0.9,
        max_tap_pu: 1.1,
        num_taps: 32,
        rneut_ohm: -1.0,
        xneut_ohm: 0.0,
    };
    Transformer {
        name: "t1".into(),
        phases: 3,
        windings: vec![w("src", conn1, KV), w(bus2, conn2, 0.48)],
        xsc_pct: vec![4.0],
        noload_loss_pct: 0.0,
        imag_pct: 0.0,
        ppm_antifloat: 0.0,
        bank: None,
        enabled: true,
    }
}

/// Delta-wye at no load: the secondary is the rated voltage, lagging by 30 degrees (ANSI,
/// as OpenDSS connects a high-voltage delta).
#[test]
fn delta_wye_shifts_by_thirty_degrees() {
    let mut n = net();
    n.options.voltage_bases_kv = vec![KV, 0.48];
    n.transformers
        .push(xfmr(Connection::Delta, Connection::Wye, "lv"));
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let k = pf.node_index("lv", 1).unwrap();
    let v = pf.voltages()[k];
    let vln_lv = 480.0 / 3f64.sqrt();
    assert!((v.norm() - vln_lv).abs() / vln_lv < 1e-9, "{}", v.norm());
    // Phase a's delta winding joins conductors 1 and 3: Vac lags Va by 30 degrees.
    assert!(
        (v.arg() + PI / 6.0).abs() < 1e-9,
        "angle {}",
        v.arg().to_degrees()
    );
    let base = pf.nodes()[k].vbase_v;
    assert!((base - vln_lv).abs() < 1e-9);
}

/// Short-circuited secondary: the source current is V / Z_sc, Z_sc from %R and %X.
#[test]
fn transformer_short_circuit_impedance() {
    let mut n = net();
    n.transformers
        .push(xfmr(Connection::Wye, Connection::Wye, "lv"));
    // A 1 micro-ohm line from the secondary to ground stands in for a bolted fault.
    let mut short = line("sc", "lv", "gnd", 1e-9, 0.0, 1.0);
    short.bus2 = Terminal::new("gnd", vec![0, 0, 0]);
    n.lines.push(short);
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let zbase = KV * KV * 1e6 / 500e3;
    let zsc = Complex64::new(0.01, 0.04) * zbase;
    let want = vln() / zsc.norm();
    let e = pf
        .elements()
        .iter()
        .find(|e| e.name == "Vsource.source")
        .unwrap();
    let i = pf.element_currents(e)[0].norm();
    assert!((i - want).abs() / want < 1e-4, "{i} vs {want}");
}

/// A floating node is reported by name, not as a NaN voltage.
#[test]
fn isolated_part_is_dead_at_zero_volts() {
    // A line connected to nothing that reaches a source is a dead part: OpenDSS solves
    // it at 0 V instead of failing on a singular matrix, and so does gfems.
    let mut n = net();
    let mut l = line("l1", "src", "a", 1e-3, 1e-3, 10.0);
    l.bus2 = Terminal::new("a", vec![1, 2, 3]);
    n.lines.push(l);
    let mut lone = line("l2", "b", "c", 1e-3, 1e-3, 10.0);
    lone.r_ohm_per_m = RMat::self_mutual(3, 1e-3, 0.0);
    n.lines.push(lone);
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let dead: Vec<&str> = pf.dead_nodes().iter().map(|d| d.bus.as_str()).collect();
    assert_eq!(dead.len(), 6, "{dead:?}");
    assert!(dead.iter().all(|b| *b == "b" || *b == "c"));
    for d in ["b", "c"] {
        let k = pf.node_index(d, 1).unwrap();
        assert_eq!(pf.voltages()[k].norm(), 0.0);
    }
    assert!(pf.voltages()[pf.node_index("a", 1).unwrap()].norm() > 1000.0);
}

/// A source scaled to `a` of its EMF on a linear circuit (constant-Z load) scales every
/// node voltage by `a` (superposition); set back to 1 it gives the first solution again.
#[test]
fn scaled_source_scales_a_linear_circuit() {
    let mut n = net();
    n.lines.push(line("l1", "src", "a", 0.3e-3, 0.6e-3, 1000.0));
    n.loads
        .push(load("z", "a", LoadModel::ConstantZ, 900e3, 300e3));
    let mut pf = PowerFlow::new(&n).unwrap();
    pf.solve().unwrap();
    let v1: Vec<Complex64> = pf.voltages().to_vec();
    pf.set_source_scale(0, 0.8);
    assert!((pf.source_scale(0) - 0.8).abs() < 1e-15);
    pf.solve().unwrap();
    for (a, b) in pf.voltages().iter().zip(&v1) {
        // The solver's tolerance is 1e-12 pu: the ratio holds to about that.
        assert!((a - b * 0.8).norm() / vln() < 1e-10, "{a} vs 0.8 x {b}");
    }
    pf.set_source_scale(0, 1.0);
    pf.solve().unwrap();
    for (a, b) in pf.voltages().iter().zip(&v1) {
        assert!((a - b).norm() / vln() < 1e-10);
    }
}

/// The regulators' taps read back as set, clamped to the winding's range; a list of the
/// wrong length is refused.
#[test]
fn regulator_taps_are_set_and_read_back() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let script = plant::dss::read_file(&path).unwrap();
    let mut pf = PowerFlow::new(&script.network).unwrap();
    pf.solve().unwrap();
    let taps = pf.tap_positions();
    assert_eq!(taps.len(), pf.regulators().len());
    assert!(taps.len() >= 4);
    let step = 0.00625;
    let mut moved = taps.clone();
    moved[0] += 2.0 * step;
    moved[1] = 5.0; // beyond the range: clamped to its maximum
    pf.set_tap_positions(&moved).unwrap();
    let back = pf.tap_positions();
    assert!((back[0] - moved[0]).abs() < 1e-12);
    let w = &pf
        .network()
        .transformers
        .iter()
        .find(|t| t.name == pf.regulators()[1].transformer)
        .unwrap()
        .windings;
    let max = w.iter().map(|w| w.max_tap_pu).fold(0.0, f64::max);
    assert!((back[1] - max).abs() < 1e-12, "{} vs {max}", back[1]);
    assert!(pf.set_tap_positions(&taps[..1]).is_err());
}
