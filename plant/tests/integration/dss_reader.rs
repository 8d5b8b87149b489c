//! Tests of the OpenDSS reader (`plant::dss`): the IEEE 123-bus files, every syntax form
//! on small inline scripts, errors naming file and line, and mangled input (no panic).

use num_complex::Complex64;
use plant::dss::{self, DssError, DssScript};
use plant::network::{Connection, ControlMode, LoadModel, Network};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

fn ieee123(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123")
        .join(file)
}

fn read(text: &str) -> Result<DssScript, DssError> {
    dss::read_str(text, Path::new("inline.dss"))
}

fn net(text: &str) -> Network {
    match read(text) {
        Ok(s) => s.network,
        Err(e) => panic!("{e}"),
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

/// A fresh empty directory under the system temp dir.
fn temp_dir(tag: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "plant-dss-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const HEAD: &str = "Clear\nNew Circuit.t basekv=4.16 bus1=src\n";

// ---------------------------------------------------------------------------------------
// IEEE 123
// ---------------------------------------------------------------------------------------

#[test]
fn ieee123_master_loads() {
    let s = dss::read_file(&ieee123("IEEE123Master.dss")).unwrap();
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let n = &s.network;
    assert_eq!(n.name, "ieee123");
    assert_eq!(n.loads.len(), 91);
    let (p, q) = n.total_load();
    assert!(
        close(p, 3_490e3, 1e-12) && close(q, 1_920e3, 1e-12),
        "{p} {q}"
    );
    let delta = n
        .loads
        .iter()
        .filter(|l| l.conn == Connection::Delta)
        .count();
    assert_eq!(delta, 7);
    let model = |m| n.loads.iter().filter(|l| l.model == m).count();
    assert_eq!(
        (
            model(LoadModel::ConstantPq),
            model(LoadModel::ConstantZ),
            model(LoadModel::ConstantI)
        ),
        (59, 17, 15)
    );
    let load = |name: &str| n.loads.iter().find(|l| l.name == name).unwrap();
    let s1a = load("s1a");
    assert_eq!(
        (s1a.bus1.bus.as_str(), s1a.bus1.nodes.as_slice()),
        ("1", &[1, 0][..])
    );
    assert_eq!(
        (s1a.phases, s1a.kv, s1a.p_w, s1a.q_var),
        (1, 2.4, 40e3, 20e3)
    );
    assert_eq!((s1a.vminpu, s1a.vmaxpu, s1a.vlowpu), (0.95, 1.05, 0.5));
    assert_eq!(load("s35a").bus1.nodes, vec![1, 2]);
    assert_eq!(load("s65c").bus1.nodes, vec![3, 1]);
    let s47 = load("s47");
    assert_eq!(
        (s47.phases, s47.bus1.nodes.as_slice()),
        (3, &[1, 2, 3, 0][..])
    );
    assert_eq!(s47.model, LoadModel::ConstantI);
    assert!(n.loads.iter().all(|l| l.enabled));
}

#[test]
fn ieee123_master_devices() {
    let n = dss::read_file(&ieee123("IEEE123Master.dss"))
        .unwrap()
        .network;
    // Capacitors.
    assert_eq!(n.capacitors.len(), 4);
    let c83 = &n.capacitors[0];
    assert_eq!(
        (c83.name.as_str(), c83.phases, c83.q_var, c83.kv),
        ("c83", 3, 600e3, 4.16)
    );
    assert_eq!(c83.bus1.nodes, vec![1, 2, 3]);
    assert_eq!(
        (c83.bus2.bus.as_str(), &c83.bus2.nodes[..]),
        ("83", &[0, 0, 0][..])
    );
    for (c, node) in n.capacitors[1..].iter().zip([1, 2, 3]) {
        assert_eq!((c.phases, c.q_var, c.kv), (1, 50e3, 2.402));
        assert_eq!(
            (c.bus1.nodes.clone(), c.bus2.nodes.clone()),
            (vec![node], vec![0])
        );
        assert_eq!(c.conn, Connection::Wye);
    }
    // Transformers.
    let mut names: Vec<&str> = n.transformers.iter().map(|t| t.name.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        ["reg1a", "reg2a", "reg3a", "reg3c", "reg4a", "reg4b", "reg4c", "xfm1"]
    );
    let reg1a = n.transformer("reg1a").unwrap();
    assert_eq!(reg1a.phases, 3);
    assert_eq!(reg1a.windings[0].terminal.nodes, vec![1, 2, 3, 0]);
    assert_eq!(reg1a.windings[1].terminal.bus, "150r");
    assert_eq!(
        (reg1a.windings[0].kv, reg1a.windings[1].kva),
        (4.16, 5000.0)
    );
    assert_eq!(reg1a.xsc_pct, vec![0.001]);
    assert!(close(reg1a.windings[0].r_pct, 0.000005, 1e-12));
    assert!(close(reg1a.windings[1].r_pct, 0.000005, 1e-12));
    assert_eq!(reg1a.ppm_antifloat, 0.0);
    let reg3c = n.transformer("reg3c").unwrap();
    assert_eq!(reg3c.phases, 1);
    assert_eq!(reg3c.bank.as_deref(), Some("reg3"));
    assert_eq!(reg3c.windings[0].terminal.nodes, vec![3, 0]);
    assert_eq!(reg3c.windings[1].terminal.bus, "25r");
    assert_eq!(
        (reg3c.windings[1].kv, reg3c.windings[1].kva),
        (2.402, 2000.0)
    );
    assert_eq!(reg3c.xsc_pct, vec![0.01]);
    let step = reg3c.windings[1].tap_step_pu();
    assert!(close(step, 0.00625, 1e-12));
    let xfm1 = n.transformer("xfm1").unwrap();
    assert_eq!(xfm1.windings[0].conn, Connection::Delta);
    assert_eq!(xfm1.windings[0].terminal.nodes, vec![1, 2, 3]);
    assert_eq!(xfm1.windings[1].terminal.bus, "610");
    assert_eq!((xfm1.windings[1].kv, xfm1.windings[1].kva), (0.48, 150.0));
    assert_eq!(xfm1.windings[1].r_pct, 0.635);
    assert_eq!(
        (xfm1.xsc_pct.clone(), xfm1.ppm_antifloat),
        (vec![2.72], 1.0)
    );
    // Regulator controls: (name, transformer, vreg, band, ptratio, ctprim, R, X).
    let want = [
        ("creg1a", "reg1a", 120.0, 2.0, 20.0, 700.0, 3.0, 7.5),
        ("creg2a", "reg2a", 120.0, 2.0, 20.0, 50.0, 0.4, 0.4),
        ("creg3a", "reg3a", 120.0, 1.0, 20.0, 50.0, 0.4, 0.4),
        ("creg3c", "reg3c", 120.0, 1.0, 20.0, 50.0, 0.4, 0.4),
        ("creg4a", "reg4a", 124.0, 2.0, 20.0, 300.0, 0.6, 1.3),
        ("creg4b", "reg4b", 124.0, 2.0, 20.0, 300.0, 1.4, 2.6),
        ("creg4c", "reg4c", 124.0, 2.0, 20.0, 300.0, 0.2, 1.4),
    ];
    assert_eq!(n.reg_controls.len(), 7);
    for (rc, w) in n.reg_controls.iter().zip(want) {
        let got = (
            rc.name.as_str(),
            rc.transformer.as_str(),
            rc.vreg_v,
            rc.band_v,
            rc.pt_ratio,
            rc.ct_primary_a,
            rc.r_ldc_v,
            rc.x_ldc_v,
        );
        assert_eq!(got, w);
        assert_eq!(
            (rc.winding, rc.pt_phase, rc.delay_s, rc.max_tap_change),
            (2, 1, 15.0, 16)
        );
        assert!(rc.enabled);
    }
}

#[test]
fn ieee123_master_lines_source_options() {
    let n = dss::read_file(&ieee123("IEEE123Master.dss"))
        .unwrap()
        .network;
    assert_eq!(n.lines.len(), 118 + 8);
    let line = |name: &str| n.lines.iter().find(|l| l.name == name).unwrap();
    let l115 = line("l115");
    assert_eq!(l115.linecode.as_deref(), Some("1"));
    assert!(close(l115.length_m, 121.92, 1e-12));
    assert!(close(
        l115.r_ohm_per_m.get(0, 0),
        0.086666667 / 304.8,
        1e-12
    ));
    assert!(close(l115.r_ohm_per_m.get(2, 0), 0.02907197 / 304.8, 1e-12));
    assert!(close(
        l115.x_ohm_per_m.get(0, 1),
        0.095018939 / 304.8,
        1e-12
    ));
    assert!(close(
        l115.c_f_per_m.get(1, 2),
        -0.585011253e-9 / 304.8,
        1e-12
    ));
    assert_eq!(l115.x_frequency_hz, 60.0);
    assert_eq!(
        (l115.bus1.nodes.clone(), l115.bus2.bus.clone()),
        (vec![1, 2, 3], "1".into())
    );
    let l25 = line("l25");
    assert_eq!((l25.phases, l25.bus1.bus.as_str()), (2, "25r"));
    assert_eq!(l25.bus1.nodes, vec![1, 3]);
    assert_eq!(l25.r_ohm_per_m.n(), 2);
    let l1 = line("l1");
    assert_eq!((l1.phases, l1.bus1.nodes.as_slice()), (1, &[2][..]));
    assert!(close(
        l1.r_ohm_per_m.get(0, 0) * l1.length_m,
        0.251742424 * 0.175,
        1e-12
    ));
    // Switches: r1 = r0 = 1e-3 ohm per unit length (no units), length 0.001.
    let switches: Vec<_> = n.lines.iter().filter(|l| l.is_switch).collect();
    assert_eq!(switches.len(), 8);
    for sw in &switches {
        assert_eq!(sw.length_m, 0.001);
        assert!(close(sw.r_ohm_per_m.get(0, 0), 1e-3, 1e-12));
        assert_eq!(sw.x_ohm_per_m.get(0, 0), 0.0);
        assert_eq!(sw.c_f_per_m.get(0, 0), 0.0);
        if sw.phases == 3 {
            assert!(sw.r_ohm_per_m.get(0, 1).abs() < 1e-18);
        }
        assert_eq!(sw.closed, [true, true]);
        assert!(close(sw.r_ohm_per_m.get(0, 0) * sw.length_m, 1e-6, 1e-12));
    }
    assert_eq!(line("sw7").bus2.bus, "300_open");
    assert_eq!(line("sw8").bus1.nodes, vec![1]);
    // Source.
    assert_eq!(n.vsources.len(), 1);
    let v = &n.vsources[0];
    assert_eq!(
        (v.bus1.bus.as_str(), v.bus1.nodes.as_slice()),
        ("150", &[1, 2, 3][..])
    );
    assert_eq!(v.bus2.nodes, vec![0, 0, 0]);
    assert_eq!(
        (v.base_kv, v.pu, v.angle_rad, v.frequency_hz),
        (4.16, 1.0, 0.0, 60.0)
    );
    assert_eq!(v.z1_ohm, Complex64::new(0.0, 0.0001));
    assert_eq!(v.z0_ohm, Complex64::new(0.0, 0.0001));
    // Options.
    assert_eq!(n.options.voltage_bases_kv, vec![4.16, 0.48]);
    assert_eq!(n.options.base_frequency_hz, 60.0);
    assert!(n.calc_voltage_bases);
    assert_eq!(n.solve_requests, 0);
}

#[test]
fn ieee123_switches_file() {
    let n = dss::read_file(&ieee123("IEEE123Switches.dss"))
        .unwrap()
        .network;
    let line = |name: &str| n.lines.iter().find(|l| l.name == name).unwrap();
    for sw in ["sw7", "sw8"] {
        assert_eq!(line(sw).closed, [true, false], "{sw}");
    }
    assert_eq!(line("sw7").bus2.bus, "300");
    assert_eq!(line("sw8").bus2.bus, "94");
    assert_eq!(line("sw1").closed, [true, true]);
    assert_eq!(n.loads.len(), 91);
}

#[test]
fn ieee123_run_scripts_short_form_and_compile() {
    let s = dss::read_file(&ieee123("run_fixedtaps.dss")).unwrap();
    let n = &s.network;
    let tap = |t: &str| n.transformer(t).unwrap().windings[1].tap_pu;
    assert_eq!(tap("reg1a"), 1.04375);
    assert_eq!(tap("reg4c"), 1.03125);
    assert_eq!(n.transformer("reg1a").unwrap().windings[0].tap_pu, 1.0);
    assert_eq!(n.options.control_mode, ControlMode::Off);
    assert_eq!(n.solve_requests, 1);

    let s = dss::read_file(&ieee123("run_regcontrol.dss")).unwrap();
    let n = &s.network;
    assert_eq!(n.options.max_control_iter, 30);
    for rc in &n.reg_controls {
        let delay = if rc.name == "creg1a" { 15.0 } else { 30.0 };
        assert_eq!((rc.max_tap_change, rc.delay_s), (1, delay), "{}", rc.name);
    }
    // EnergyMeter is ignored with a warning naming the line.
    assert_eq!(s.warnings.len(), 1);
    assert!(s.warnings[0].message.contains("EnergyMeter.feeder"));
    assert_eq!(s.warnings[0].line, 17);
}

#[test]
fn ieee123_bus_coords() {
    let s = dss::read_str(
        "New Circuit.c\nBusCoords BusCoords.dat",
        &ieee123("inline.dss"),
    )
    .unwrap();
    let c = &s.network.bus_coords;
    assert!(c.len() > 120);
    assert_eq!(c["1"], (700.0, 1500.0));
    assert_eq!(c["9r"], (1200.0, 1725.0));
}

// ---------------------------------------------------------------------------------------
// Syntax forms
// ---------------------------------------------------------------------------------------

#[test]
fn positional_properties() {
    let n = net(&format!(
        "{HEAD}New LineCode.lc 1 0.3 0.6 0.9 1.8 10 5 km\n\
         New Line.l1 a.2 b.2 lc 0.5 units=km\n\
         New Load.ld 1 b.2 2.4 100 0.8\n\
         New Capacitor.cp b.2 b.0 1 60 2.4\n\
         New Transformer.t 1 2 1 a.1 wye 2.4 50\n\
         ~ wdg=2 bus=c.1 kv=0.24\n\
         New Vsource.v2 c 0.24 1.02 30 phases=1\n"
    ));
    let l = &n.lines[0];
    assert_eq!((l.phases, l.bus1.nodes.as_slice()), (1, &[2][..]));
    assert_eq!(l.length_m, 500.0);
    // 1-phase line from sequence values: Z = Z1.
    assert!(close(l.r_ohm_per_m.get(0, 0), 0.3e-3, 1e-12));
    assert!(close(l.c_f_per_m.get(0, 0), 10e-12, 1e-12));
    let ld = &n.loads[0];
    assert_eq!((ld.phases, ld.kv, ld.p_w), (1, 2.4, 100e3));
    assert!(close(ld.q_var, 75e3, 1e-12));
    let c = &n.capacitors[0];
    assert_eq!((c.phases, c.q_var, c.kv), (1, 60e3, 2.4));
    assert_eq!(c.bus2.nodes, vec![0]);
    let t = &n.transformers[0];
    assert_eq!(t.phases, 1);
    assert_eq!(t.windings[0].terminal.nodes, vec![1, 0]);
    assert_eq!((t.windings[0].kv, t.windings[0].kva), (2.4, 50.0));
    assert_eq!((t.windings[1].kv, t.windings[1].kva), (0.24, 50.0));
    let v = &n.vsources[1];
    assert_eq!((v.bus1.bus.as_str(), v.base_kv, v.pu), ("c", 0.24, 1.02));
    assert!(close(v.angle_rad, 30f64.to_radians(), 1e-12));
    assert_eq!(v.bus1.nodes, vec![1]);
}

#[test]
fn continuation_short_form_and_like() {
    let n = net(&format!(
        "{HEAD}New Load.a bus1=n.1 phases=1\n\
         ~ kV=2.4\n\
         more kW=30\n\
         m kvar=10 vminpu=0.9\n\
         Load.a.model=2 vmaxpu=1.1\n\
         New Load.b like=a bus1=n.2\n\
         New Load.c like=a kvar=-5\n\
         Edit Load.a kW=40\n"
    ));
    let l = |k: usize| &n.loads[k];
    // `Edit ... kW=40` after kW=30 kvar=10: as in OpenDSS, a kW given last re-derives
    // kvar from the power factor (30/sqrt(1000) from the earlier kW and kvar).
    assert_eq!((l(0).kv, l(0).p_w), (2.4, 40e3));
    assert!(close(l(0).q_var, 40e3 / 3.0, 1e-12));
    assert_eq!(
        (l(0).vminpu, l(0).vmaxpu, l(0).model),
        (0.9, 1.1, LoadModel::ConstantZ)
    );
    // like= copies the state at that point; later edits of `a` do not propagate.
    assert_eq!(
        (l(1).p_w, l(1).q_var, l(1).model),
        (30e3, 10e3, LoadModel::ConstantZ)
    );
    assert_eq!(l(1).bus1.nodes, vec![2, 0]);
    assert_eq!((l(2).bus1.nodes.clone(), l(2).q_var), (vec![1, 0], -5e3));
}

#[test]
fn array_and_bracket_styles() {
    for v in [
        "[4.16 0.48]",
        "(4.16, 0.48)",
        "\"4.16 0.48\"",
        "'4.16, 0.48'",
        "{4.16 0.48}",
    ] {
        let n = net(&format!("{HEAD}Set VoltageBases = {v}\n"));
        assert_eq!(n.options.voltage_bases_kv, vec![4.16, 0.48], "{v}");
    }
    let n = net(&format!(
        "{HEAD}New Transformer.t phases=1 windings=3 buses=(a.1, b.1 'c.1') kvs=\"2.4 0.24 0.24\"\n\
         ~ kvas={{100 50 50}} conns=[wye, delta wye] taps=[1 1.0125 0.99] %Rs=(1 2 3)\n\
         ~ XscArray=[2 3 4]\n"
    ));
    let t = &n.transformers[0];
    let buses: Vec<&str> = t.windings.iter().map(|w| w.terminal.bus.as_str()).collect();
    assert_eq!(buses, ["a", "b", "c"]);
    let kv: Vec<f64> = t.windings.iter().map(|w| w.kv).collect();
    assert_eq!(kv, [2.4, 0.24, 0.24]);
    assert_eq!(t.windings[1].conn, Connection::Delta);
    assert_eq!(t.windings[1].terminal.nodes, vec![1, 0]);
    assert_eq!((t.windings[2].kva, t.windings[1].tap_pu), (50.0, 1.0125));
    assert_eq!(t.windings[2].r_pct, 3.0);
    assert_eq!(t.xsc_pct, vec![2.0, 3.0, 4.0]);
}

#[test]
fn matrices_lower_triangular_and_full() {
    let n = net(&format!(
        "{HEAD}New LineCode.low nphases=3 units=ft\n\
         ~ rmatrix=[1 | 2 3 | 4 5 6] xmatrix=(1 2 3 4 5 6) cmatrix=\"1 2 4 | 2 3 5 | 4 5 6\"\n\
         New LineCode.two nphases=2 rmatrix=[1 0.5 0.5 2] xmatrix=[1|0.5 2] cmatrix=[3|1 3]\n\
         New Line.a bus1=x bus2=y linecode=low length=10 units=ft\n\
         New Line.b bus1=x.1.3 bus2=z.1.3 linecode=two length=3\n"
    ));
    let a = &n.lines[0];
    for m in [&a.r_ohm_per_m, &a.x_ohm_per_m] {
        assert!(close(m.get(2, 0) * 0.3048, 4.0, 1e-12));
        assert!(close(m.get(0, 2) * 0.3048, 4.0, 1e-12));
        assert!(close(m.get(1, 2) * 0.3048, 5.0, 1e-12));
    }
    assert!(close(a.c_f_per_m.get(2, 1), 5e-9 / 0.3048, 1e-12));
    assert!(close(a.length_m, 3.048, 1e-12));
    let b = &n.lines[1];
    assert_eq!(b.phases, 2);
    assert_eq!(b.r_ohm_per_m.get(1, 0), 0.5);
    assert_eq!(b.x_ohm_per_m.get(0, 1), 0.5);
    assert!(close(b.c_f_per_m.get(1, 1), 3e-9, 1e-12));
    assert_eq!(b.length_m, 3.0);
}

#[test]
fn units_conversions() {
    let n = net(&format!(
        "{HEAD}New LineCode.mi nphases=1 r1=1.609344 x1=3.218688 c1=16.09344 units=mi\n\
         New Line.km bus1=a bus2=b linecode=mi length=2 units=km\n\
         New Line.ft bus1=a bus2=c linecode=mi length=1000 units=ft\n\
         New Line.none bus1=a bus2=d linecode=mi length=0.5\n\
         New Line.own bus1=a bus2=e phases=3 r1=0.1 x1=0.2 r0=0.3 x0=0.6 c1=9 c0=3 units=kft length=2\n\
         New Line.def bus1=a bus2=f phases=3 length=1 units=mi\n"
    ));
    let by = |name: &str| n.lines.iter().find(|l| l.name == name).unwrap();
    // 1.609344 ohm per mile = 1e-3 ohm/m, whatever unit the line's length is in.
    for (name, len) in [("km", 2000.0), ("ft", 304.8), ("none", 804.672)] {
        let l = by(name);
        assert!(close(l.length_m, len, 1e-12), "{name} {}", l.length_m);
        assert!(close(l.r_ohm_per_m.get(0, 0), 1e-3, 1e-12), "{name}");
        assert!(close(l.x_ohm_per_m.get(0, 0), 2e-3, 1e-12), "{name}");
        assert!(close(l.c_f_per_m.get(0, 0), 1e-11, 1e-12), "{name}");
    }
    // Impedances on the line itself, per kft: self (2 Z1 + Z0) / 3, mutual (Z0 - Z1) / 3.
    let own = by("own");
    assert!(close(own.length_m, 609.6, 1e-12));
    assert!(close(
        own.r_ohm_per_m.get(0, 0) * 304.8,
        (0.2 + 0.3) / 3.0,
        1e-12
    ));
    assert!(close(
        own.x_ohm_per_m.get(1, 0) * 304.8,
        (0.6 - 0.2) / 3.0,
        1e-12
    ));
    assert!(close(own.c_f_per_m.get(0, 0) * 304.8, 7e-9, 1e-12));
    assert!(close(own.c_f_per_m.get(0, 2) * 304.8, -2e-9, 1e-12));
    // OpenDSS's default line: per unit of whatever length unit is given.
    let def = by("def");
    assert!(close(
        def.r_ohm_per_m.get(0, 0) * 1609.344,
        (2.0 * 0.058 + 0.1784) / 3.0,
        1e-12
    ));
}

#[test]
fn switch_property_resets_impedance_then_later_values_win() {
    let n = net(&format!(
        "{HEAD}New LineCode.lc nphases=3 r1=5 x1=5 units=km\n\
         New Line.s1 bus1=a bus2=b linecode=lc length=3 units=km switch=yes\n\
         New Line.s2 bus1=a bus2=c switch=yes r1=0.01 x1=0 r0=0.01 x0=0 c1=0 c0=0\n"
    ));
    let s1 = &n.lines[0];
    assert!(s1.is_switch);
    assert_eq!(s1.length_m, 0.001);
    assert!(close(s1.r_ohm_per_m.get(0, 0), 1.0, 1e-12));
    assert!(close(
        s1.c_f_per_m.get(0, 0),
        (2.0 * 1.1 + 1.0) / 3.0 * 1e-9,
        1e-12
    ));
    let s2 = &n.lines[1];
    assert!(close(s2.r_ohm_per_m.get(0, 0), 0.01, 1e-12));
    assert_eq!(s2.x_ohm_per_m.get(0, 0), 0.0);
    assert_eq!(s2.c_f_per_m.get(0, 0), 0.0);
    assert_eq!(s2.length_m, 0.001);
}

#[test]
fn comments_everywhere() {
    let n = net("! leading comment\r\n\
         // another\r\n\
         /* block comment\r\n\
         New Circuit.bogus\r\n\
         */\r\n\
         New Circuit.c // trailing\r\n\
         ~ basekv=12.47 ! trailing too\r\n\
         New Load.l bus1=x /* inline */ kW=5 pf=1\r\n\
         \r\n");
    assert_eq!(n.name, "c");
    assert_eq!(n.vsources[0].base_kv, 12.47);
    assert_eq!((n.loads[0].p_w, n.loads[0].q_var), (5e3, 0.0));
}

#[test]
fn redirect_and_compile_relative_paths() {
    let d = temp_dir("redirect");
    std::fs::create_dir_all(d.join("sub/deeper")).unwrap();
    std::fs::write(
        d.join("master.dss"),
        "Clear\r\nNew Circuit.c bus1=s basekv=4.16\r\nRedirect sub/codes.dss\r\n\
         New Line.l1 bus1=s bus2=a linecode=c1 length=1\r\nRedirect inner.dss\r\n",
    )
    .unwrap();
    std::fs::write(
        d.join("sub/codes.dss"),
        "New LineCode.c1 nphases=3 r1=0.1 units=km\nRedirect deeper/more.dss\n",
    )
    .unwrap();
    std::fs::write(d.join("sub/deeper/more.dss"), "New LineCode.c2 r1=0.2\n").unwrap();
    std::fs::write(d.join("inner.dss"), "New Load.ld bus1=a kW=1\n").unwrap();
    let n = dss::read_file(&d.join("master.dss")).unwrap().network;
    assert_eq!((n.lines.len(), n.loads.len()), (1, 1));
    assert_eq!(n.lines[0].length_m, 1000.0);

    // Compile keeps the compiled file's directory for what follows.
    std::fs::write(d.join("sub/run.dss"), "New Load.other bus1=b\n").unwrap();
    std::fs::write(
        d.join("top.dss"),
        "Compile master.dss\nRedirect sub/run.dss\n",
    )
    .unwrap();
    let n = dss::read_file(&d.join("top.dss")).unwrap().network;
    assert_eq!(n.loads.len(), 2);
    std::fs::write(
        d.join("sub/top2.dss"),
        "Compile ../master.dss\nRedirect sub/run.dss\n",
    )
    .unwrap();
    assert_eq!(
        dss::read_file(&d.join("sub/top2.dss"))
            .unwrap()
            .network
            .loads
            .len(),
        2
    );

    // read_str with a directory as origin, and Windows separators / letter case.
    let s = dss::read_str("Redirect MASTER.DSS\nRedirect sub\\run.dss", &d).unwrap();
    assert_eq!(s.network.loads.len(), 2);
    assert!(s.warnings.iter().any(|w| w.message.contains("found as")));

    // A file redirecting to itself is refused, not a stack overflow.
    std::fs::write(d.join("loop.dss"), "New Circuit.c\nRedirect loop2.dss\n").unwrap();
    std::fs::write(d.join("loop2.dss"), "Redirect loop2.dss\n").unwrap();
    let e = dss::read_file(&d.join("loop.dss")).unwrap_err();
    assert!(matches!(e, DssError::TooDeep { .. }), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn commands_open_close_enable_setkvbase_coords() {
    let d = temp_dir("coords");
    std::fs::write(d.join("xy.csv"), "a, 1.5, 2\r\nB 3 4 ! comment\r\n\r\n").unwrap();
    std::fs::write(d.join("ll.csv"), "a, 45.5, -73.5\n").unwrap();
    let s = dss::read_str(
        &format!(
            "{HEAD}New Line.l1 bus1=a bus2=b\nNew Line.l2 bus1=b bus2=c\n\
             Open Line.l1 2\nOpen line.l2 terminal=1\nClose Line.l2 1\nOpen Line.l2\n\
             New Load.x bus1=c\nDisable Load.x\nNew Capacitor.k bus1=c enabled=no\nEnable Capacitor.k\n\
             SetkVBase bus=a kVLL=4.16\nSetkVBase b kvln=2.4\n\
             BusCoords xy.csv\nShow voltages\nExport powers\nSolve\nCalcVoltageBases\nPlot circuit\n"
        ),
        &d.join("inline.dss"),
    )
    .unwrap();
    let n = &s.network;
    assert_eq!(n.lines[0].closed, [true, false]);
    assert_eq!(n.lines[1].closed, [false, true]);
    assert!(!n.loads[0].enabled);
    assert!(n.capacitors[0].enabled);
    assert_eq!(n.bus_kv_base["a"], 4.16);
    assert!(close(n.bus_kv_base["b"], 2.4 * 3f64.sqrt(), 1e-12));
    assert_eq!(
        (n.bus_coords["a"], n.bus_coords["b"]),
        ((1.5, 2.0), (3.0, 4.0))
    );
    assert_eq!(n.solve_requests, 1);
    assert!(n.calc_voltage_bases);
    let skipped: Vec<usize> = s
        .warnings
        .iter()
        .filter(|w| w.message.contains("skipped"))
        .map(|w| w.line)
        .collect();
    assert_eq!(skipped, vec![16, 17, 20]);
    // LatLongCoords: latitude is y, longitude x.
    let s = dss::read_str(&format!("{HEAD}LatLongCoords ll.csv"), &d.join("x.dss")).unwrap();
    assert_eq!(s.network.bus_coords["a"], (-73.5, 45.5));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bus_spec_defaults() {
    let n = net(&format!(
        "{HEAD}New Load.w3 bus1=675 phases=3\nNew Load.w3n bus1=675.1.2.3 phases=3\n\
         New Load.w1 bus1=1.2 phases=1\nNew Load.d1 bus1=35.1.2 phases=1 conn=delta\n\
         New Load.d3 bus1=x phases=3 conn=d\nNew Load.neut bus1=y.1.2.3.4 phases=3\n\
         New Load.ll bus1=z.2.3 phases=1 conn=LL\n\
         New Line.l bus1=61s.1.2.3 bus2=25r.1.3 phases=2\n\
         New Transformer.t phases=1 buses=[a.3 b.2.0] conns=[wye delta]\n"
    ));
    let nodes = |k: usize| n.loads[k].bus1.nodes.clone();
    assert_eq!(nodes(0), vec![1, 2, 3, 0]);
    assert_eq!(nodes(1), vec![1, 2, 3, 0]);
    assert_eq!(nodes(2), vec![2, 0]);
    assert_eq!(nodes(3), vec![1, 2]);
    assert_eq!(nodes(4), vec![1, 2, 3]);
    assert_eq!(nodes(5), vec![1, 2, 3, 4]);
    assert_eq!((nodes(6), n.loads[6].conn), (vec![2, 3], Connection::Delta));
    let l = &n.lines[0];
    assert_eq!(
        (l.bus1.bus.as_str(), l.bus1.nodes.as_slice()),
        ("61s", &[1, 2][..])
    );
    assert_eq!(l.bus2.nodes, vec![1, 3]);
    assert!(read(&format!("{HEAD}New Line.x bus1=a.1.2.3.0 bus2=b"))
        .unwrap()
        .warnings
        .iter()
        .any(|w| w.message.contains("extra nodes")));
    let t = &n.transformers[0];
    assert_eq!(t.windings[0].terminal.nodes, vec![3, 0]);
    assert_eq!(t.windings[1].terminal.nodes, vec![2, 0]);
}

#[test]
fn load_power_definitions() {
    let n = net(&format!(
        "{HEAD}New Load.a bus1=x kW=100 pf=0.8\nNew Load.b bus1=x kW=100 pf=-0.8\n\
         New Load.c bus1=x pf=0.8 kvar=30 kW=40\nNew Load.d bus1=x kVA=50 pf=0.6\n\
         New Load.e bus1=x\nNew Load.f bus1=x kW=40 kvar=30\nEdit Load.f pf=0.5\n"
    ));
    let pq = |k: usize| (n.loads[k].p_w / 1e3, n.loads[k].q_var / 1e3);
    assert!(close(pq(0).1, 75.0, 1e-12));
    assert!(close(pq(1).1, -75.0, 1e-12));
    // The last of kW / kvar / kVA decides (OpenDSS): kW after kvar -> kvar from pf.
    assert!(close(pq(2).1, 30.0, 1e-12) && pq(2).0 == 40.0);
    let d = pq(3);
    assert!(close(d.0, 30.0, 1e-12) && close(d.1, 40.0, 1e-12));
    // Defaults: 3 phases, 12.47 kV, 10 kW, pf 0.88.
    let e = &n.loads[4];
    assert_eq!((e.phases, e.kv, e.p_w), (3, 12.47, 10e3));
    assert!(close(
        e.q_var,
        10e3 * (1.0f64 / 0.88 / 0.88 - 1.0).sqrt(),
        1e-12
    ));
    // pf alone does not override a kW/kvar definition.
    assert_eq!(pq(5), (40.0, 30.0));
}

#[test]
fn vsource_and_circuit_impedances() {
    let n = net("New Circuit.c bus1=b basekv=115 pu=1.02 angle=-30\n\
         New Vsource.mva bus1=m basekv=12.47 MVAsc3=200 MVAsc1=180 x1r1=8 x0r0=4\n\
         New Vsource.z bus1=z phases=1 basekv=7.2 Z1=[0.5 2] Z0=[1 3]\n\
         New Vsource.pu bus1=p basekv=10 baseMVA=50 puZ1=[0.01 0.1] puZ0=[0.02 0.3]\n");
    let c = &n.vsources[0];
    assert!(close(c.z1_ohm.norm(), 115.0 * 115.0 / 2000.0, 1e-12));
    assert!(close(c.angle_rad, -30f64.to_radians(), 1e-12));
    let m = &n.vsources[1];
    assert!(close(m.z1_ohm.norm(), 12.47 * 12.47 / 200.0, 1e-12));
    assert!(close(m.z1_ohm.im / m.z1_ohm.re, 8.0, 1e-12));
    assert!(close(
        (2.0 * m.z1_ohm + m.z0_ohm).norm(),
        3.0 * 12.47 * 12.47 / 180.0,
        1e-12
    ));
    assert!(close(m.z0_ohm.im / m.z0_ohm.re, 4.0, 1e-12));
    // A 1-phase source has Z0 = Z1.
    let z = &n.vsources[2];
    assert_eq!(
        (z.z1_ohm, z.z0_ohm),
        (Complex64::new(0.5, 2.0), Complex64::new(0.5, 2.0))
    );
    assert_eq!(
        (z.bus1.nodes.clone(), z.bus2.nodes.clone()),
        (vec![1], vec![0])
    );
    let p = &n.vsources[3];
    assert!((p.z1_ohm - Complex64::new(0.02, 0.2)).norm() < 1e-12);
    assert!((p.z0_ohm - Complex64::new(0.04, 0.6)).norm() < 1e-12);
}

#[test]
fn transformer_windings_and_defaults() {
    let n = net(&format!(
        "{HEAD}New Transformer.d\nEdit Transformer.d bus=a wdg=2 bus=b\n\
         New Transformer.t3 windings=3 XHL=5 XHT=6 XLT=7 %loadloss=1 %noloadloss=0.2 %imag=0.5\n\
         ~ wdg=1 bus=h kv=115 kva=10000 wdg=2 bus=x kv=12.47 conn=delta wdg=3 bus=y kv=4.16 tap=1.05\n\
         ~ maxtap=1.15 mintap=0.85 numtaps=16 rneut=5 xneut=1\n\
         New RegControl.r transformer=t3 winding=3 tapnum=4 ptphase=2 vreg=122\n"
    ));
    let d = &n.transformers[0];
    assert_eq!(d.windings.len(), 2);
    let w = &d.windings[0];
    assert_eq!((w.kv, w.kva, w.r_pct, w.tap_pu), (12.47, 1000.0, 0.2, 1.0));
    assert_eq!((w.min_tap_pu, w.max_tap_pu, w.num_taps), (0.9, 1.1, 32));
    assert_eq!(
        (w.conn, w.rneut_ohm, w.xneut_ohm),
        (Connection::Wye, -1.0, 0.0)
    );
    assert_eq!((d.xsc_pct.clone(), d.ppm_antifloat), (vec![7.0], 1.0));
    assert_eq!(d.windings[1].terminal.bus, "b");
    let t = &n.transformers[1];
    assert_eq!(t.xsc_pct, vec![5.0, 6.0, 7.0]);
    assert_eq!(
        (
            t.windings[0].r_pct,
            t.windings[1].r_pct,
            t.windings[2].r_pct
        ),
        (0.5, 0.5, 0.2)
    );
    assert_eq!((t.noload_loss_pct, t.imag_pct), (0.2, 0.5));
    assert!(t.windings.iter().all(|w| w.kva == 10000.0));
    assert_eq!(t.windings[1].conn, Connection::Delta);
    assert_eq!(t.windings[1].terminal.nodes, vec![1, 2, 3]);
    let w3 = &t.windings[2];
    assert_eq!(
        (w3.min_tap_pu, w3.max_tap_pu, w3.num_taps),
        (0.85, 1.15, 16)
    );
    assert_eq!((w3.rneut_ohm, w3.xneut_ohm), (5.0, 1.0));
    // TapNum sets the controlled winding's tap: 1 + 4 * (0.3 / 16).
    assert!(close(w3.tap_pu, 1.075, 1e-12));
    let r = &n.reg_controls[0];
    assert_eq!((r.winding, r.pt_phase, r.vreg_v), (3, 2, 122.0));
    assert_eq!(
        (
            r.band_v,
            r.pt_ratio,
            r.ct_primary_a,
            r.delay_s,
            r.max_tap_change
        ),
        (3.0, 60.0, 300.0, 15.0, 16)
    );
}

#[test]
fn capacitor_steps_and_delta() {
    let n = net(&format!(
        "{HEAD}New Capacitor.s bus1=a kvar=[100 200 300] kv=4.16 states=[1 0 1]\n\
         New Capacitor.n bus1=a numsteps=4 kvar=400\n\
         New Capacitor.d bus1=b.1.2 phases=1 conn=delta kvar=50 kv=4.16\n\
         New Capacitor.y bus1=c bus2=c.4.4.4\n"
    ));
    assert_eq!(n.capacitors[0].q_var, 400e3);
    assert_eq!(n.capacitors[1].q_var, 400e3);
    assert_eq!(n.capacitors[2].conn, Connection::Delta);
    assert_eq!(n.capacitors[2].bus1.nodes, vec![1]);
    assert_eq!(n.capacitors[3].bus2.nodes, vec![4, 4, 4]);
    assert_eq!(n.capacitors[3].q_var, 1200e3);
}

#[test]
fn ignored_classes_and_options_warn() {
    let s = read(&format!(
        "{HEAD}New LoadShape.ls npts=3 mult=(1 2 3)\n\
         New EnergyMeter.m element=Line.x\nNew Monitor.mon element=Line.x mode=1\n\
         New Load.l bus1=a yearly=ls daily=ls status=fixed xfkVA=50 spectrum=defaultload\n\
         Set markswitches=yes\n"
    ))
    .unwrap();
    let msgs: Vec<&str> = s.warnings.iter().map(|w| w.message.as_str()).collect();
    // A load shape is kept (not ignored), with the load that names it.
    assert!(!msgs.iter().any(|m| m.contains("LoadShape.ls")), "{msgs:?}");
    assert_eq!(s.network.load_shapes[0].p_mult, vec![1.0, 2.0, 3.0]);
    let refs = s.network.shapes_of("l").unwrap();
    assert_eq!(
        (refs.yearly.as_deref(), refs.daily.as_deref()),
        (Some("ls"), Some("ls"))
    );
    assert!(msgs.iter().any(|m| m.contains("EnergyMeter.m")));
    assert!(msgs.iter().any(|m| m.contains("Monitor.mon")));
    // xfkVA=50 at OpenDSS's default allocation factor 0.5 and pf 0.88.
    assert!((s.network.loads[0].p_w - 50.0 * 0.5 * 0.88 * 1e3).abs() < 1e-6);
    assert!(msgs.iter().any(|m| m.contains("markswitches")));
    assert_eq!(s.network.loads.len(), 1);
}

/// A LineGeometry line and the same conductors as a LineSpacing with wires give the same
/// impedances; `Set EarthModel` applies to lines created after it; units are sticky
/// between geometry conductors. A line's own `earthmodel=` changes a spacing line and
/// not a geometry line, whose impedances are the geometry's (OpenDSS 0.14.5 on this
/// script: line c's R11 equals line a's, 8.66557e-5 ohm/ft; line e's is 0.0855581
/// ohm/kft against b's 0.0866557).
#[test]
fn geometry_and_spacing_lines_agree() {
    let n = net(&format!(
        "{HEAD}Set EarthModel=Carson\n\
         New WireData.c Rac=0.306 Runits=mi GMRac=0.0244 GMRunits=ft Diam=0.721 Radunits=in\n\
         New WireData.n Rac=0.592 Runits=mi GMRac=0.00814 GMRunits=ft Diam=0.563 Radunits=in\n\
         New LineGeometry.g nconds=4 nphases=3 reduce=yes\n\
         ~ cond=1 wire=c units=ft x=-4 h=28\n~ cond=2 wire=c x=-1.5 h=28\n\
         ~ cond=3 wire=c x=3 h=28\n~ cond=4 wire=n x=0 h=24\n\
         New LineSpacing.s nconds=4 nphases=3 units=ft x=[-4 -1.5 3 0] h=[28 28 28 24]\n\
         New Line.a bus1=src bus2=b geometry=g length=2000 units=ft\n\
         New Line.b bus1=b bus2=c spacing=s wires=[c c c n] length=2 units=kft\n\
         New Line.c bus1=b bus2=d geometry=g length=2000 units=ft earthmodel=deri\n\
         New Line.e bus1=b bus2=e spacing=s wires=[c c c n] length=2 units=kft earthmodel=deri\n"
    ));
    let line = |name: &str| n.lines.iter().find(|l| l.name == name).unwrap();
    let (a, b, c, e) = (line("a"), line("b"), line("c"), line("e"));
    assert_eq!((a.phases, b.phases), (3, 3));
    assert!((a.length_m - 609.6).abs() < 1e-9 && (b.length_m - 609.6).abs() < 1e-9);
    for i in 0..3 {
        for j in 0..3 {
            assert_eq!(a.r_ohm_per_m.get(i, j), b.r_ohm_per_m.get(i, j));
            assert_eq!(a.x_ohm_per_m.get(i, j), b.x_ohm_per_m.get(i, j));
            assert_eq!(a.c_f_per_m.get(i, j), b.c_f_per_m.get(i, j));
        }
    }
    // Kersting's example 4.1 (this geometry, Carson's simplified equations), phase a
    // self impedance: 0.4576 + j 1.0780 ohm/mile.
    let per_mile = 1609.344;
    assert!((a.r_ohm_per_m.get(0, 0) * per_mile - 0.4576).abs() < 5e-4);
    assert!((a.x_ohm_per_m.get(0, 0) * per_mile - 1.0780).abs() < 5e-4);
    // OpenDSS's figures, per kft: Deri on the spacing line e, Carson on a, b and c.
    assert_eq!(c.r_ohm_per_m.get(0, 0), a.r_ohm_per_m.get(0, 0));
    assert!((b.r_ohm_per_m.get(0, 0) * 304.8 - 0.086655712166776).abs() < 1e-12);
    assert!((e.r_ohm_per_m.get(0, 0) * 304.8 - 0.08555808498766199).abs() < 1e-12);
}

/// `kron=y` on a 4-conductor line code leaves a 3-phase code with the neutral eliminated
/// from Z (Schur complement) and from the potential coefficients.
#[test]
fn linecode_kron_reduction() {
    let n = net(&format!(
        "{HEAD}New LineCode.k4 nphases=4 units=mi\n\
         ~ rmatrix=[0.3 | 0.1 0.3 | 0.1 0.1 0.3 | 0.1 0.1 0.1 0.6]\n\
         ~ xmatrix=[1.2 | 0.5 1.2 | 0.4 0.5 1.2 | 0.45 0.42 0.4 1.3]\n\
         ~ cmatrix=[12 | -3 12 | -2 -3 12 | -2 -2 -2 10]\n\
         ~ kron=y\n\
         New Line.l bus1=src bus2=b linecode=k4 length=1 units=mi\n"
    ));
    let l = &n.lines[0];
    assert_eq!(l.phases, 3);
    let z = |i: usize, j: usize| {
        let r = [
            [0.3, 0.1, 0.1, 0.1],
            [0.1, 0.3, 0.1, 0.1],
            [0.1, 0.1, 0.3, 0.1],
            [0.1, 0.1, 0.1, 0.6],
        ];
        let x = [
            [1.2, 0.5, 0.4, 0.45],
            [0.5, 1.2, 0.5, 0.42],
            [0.4, 0.5, 1.2, 0.4],
            [0.45, 0.42, 0.4, 1.3],
        ];
        Complex64::new(r[i][j], x[i][j])
    };
    let want = z(0, 1) - z(0, 3) * z(3, 1) / z(3, 3);
    let per_mile = 1609.344;
    let got = Complex64::new(l.r_ohm_per_m.get(0, 1), l.x_ohm_per_m.get(0, 1)) * per_mile;
    assert!((got - want).norm() < 1e-12, "{got} vs {want}");
    // The capacitance stays symmetric and nodal (positive diagonal, negative mutual).
    assert!(l.c_f_per_m.get(0, 0) > 0.0 && l.c_f_per_m.get(0, 1) < 0.0);
    assert!((l.c_f_per_m.get(0, 1) - l.c_f_per_m.get(1, 0)).abs() < 1e-24);
}

/// The style of the IEEE 13-node master: RPN values, `~` lines with several windings,
/// `units=` on the line code after its matrices, delta loads, a switch without units.
#[test]
fn ieee13_style_script() {
    let s = read(
        "Clear\n\
         Set DefaultBaseFrequency=60\n\
         new circuit.IEEE13Nodeckt\n\
         ~ basekv=115 pu=1.0001 phases=3 bus1=SourceBus\n\
         ~ Angle=30\n\
         ~ MVAsc3=20000 MVASC1=21000    ! stiffen the source to approximate inf source\n\
         New Transformer.Sub Phases=3 Windings=2   XHL=(8 1000 /)\n\
         ~ wdg=1 bus=SourceBus   conn=delta  kv=115  kva=5000   %r=(.5 1000 /)  XHT=4\n\
         ~ wdg=2 bus=650         conn=wye    kv=4.16  kva=5000   %r=(.5 1000 /)  XLT=4\n\
         New Transformer.Reg1 phases=1 XHL=0.01 kVAs=[1666 1666]\n\
         ~ Buses=[650.1 RG60.1] kVs=[2.4  2.4] %LoadLoss=0.01\n\
         new regcontrol.Reg1  transformer=Reg1 winding=2  vreg=122  band=2  ptratio=20 ctprim=700  R=3   X=9\n\
         New linecode.mtx601 nphases=3 BaseFreq=60\n\
         ~ rmatrix = (0.3465 | 0.1560 0.3375 | 0.1580 0.1535 0.3414 )\n\
         ~ xmatrix = (1.0179 | 0.5017 1.0478 | 0.4236 0.3849 1.0348 )\n\
         ~ units=mi\n\
         New Load.671 Bus1=671.1.2.3  Phases=3 Conn=Delta Model=1 kV=4.16   kW=1155 kvar=660\n\
         New Load.634a Bus1=634.1     Phases=1 Conn=Wye   Model=1 kV=0.277  kW=160   kvar=110\n\
         New Capacitor.Cap1 Bus1=675 phases=3 kVAR=600 kV=4.16\n\
         New Line.650632    Phases=3 Bus1=RG60.1.2.3 Bus2=632.1.2.3  LineCode=mtx601 Length=2000 units=ft\n\
         New Line.671692    Phases=3 Bus1=671   Bus2=692   Switch=y  r1=1e-4 r0=1e-4 x1=0.000 x0=0.000 c1=0.000 c0=0.000\n\
         Set Voltagebases=[115, 4.16, .48]\n\
         calcv\n\
         Transformer.Reg1.Taps=[1.0 1.0625]\n\
         Set Controlmode=OFF\n\
         Solve\n\
         Show Voltages LN Nodes\n",
    )
    .unwrap();
    let n = &s.network;
    assert_eq!(n.name, "ieee13nodeckt");
    let v = &n.vsources[0];
    assert_eq!(
        (v.base_kv, v.pu, v.bus1.bus.as_str()),
        (115.0, 1.0001, "sourcebus")
    );
    assert!(close(v.z1_ohm.norm(), 115.0 * 115.0 / 20000.0, 1e-12));
    let sub = n.transformer("sub").unwrap();
    assert!(close(sub.xsc_pct[0], 0.008, 1e-12));
    assert!(close(sub.windings[0].r_pct, 0.0005, 1e-12));
    assert_eq!(sub.windings[0].terminal.nodes, vec![1, 2, 3]);
    assert_eq!(sub.windings[1].terminal.nodes, vec![1, 2, 3, 0]);
    let reg = n.transformer("reg1").unwrap();
    assert_eq!(
        (
            reg.windings[1].terminal.bus.as_str(),
            reg.windings[1].tap_pu
        ),
        ("rg60", 1.0625)
    );
    assert_eq!(
        (reg.windings[0].r_pct, reg.windings[1].kva),
        (0.005, 1666.0)
    );
    let l = &n.lines[0];
    assert!(close(l.length_m, 609.6, 1e-12));
    assert!(close(l.r_ohm_per_m.get(0, 0), 0.3465 / 1609.344, 1e-12));
    assert!(close(l.x_ohm_per_m.get(2, 1), 0.3849 / 1609.344, 1e-12));
    assert!(n.lines[1].is_switch && close(n.lines[1].r_ohm_per_m.get(0, 0), 1e-4, 1e-12));
    assert_eq!(n.loads[0].bus1.nodes, vec![1, 2, 3]);
    assert_eq!(n.loads[1].bus1.nodes, vec![1, 0]);
    assert_eq!(n.options.voltage_bases_kv, vec![115.0, 4.16, 0.48]);
    assert_eq!(
        (n.options.control_mode, n.solve_requests),
        (ControlMode::Off, 1)
    );
    assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
}

// ---------------------------------------------------------------------------------------
// Errors: each names the file and the line
// ---------------------------------------------------------------------------------------

/// Reads `body` (after a 2-line head) and checks the error is on line `line` of
/// inline.dss and mentions every string of `words`.
fn err_at(body: &str, line: usize, words: &[&str]) -> DssError {
    let e = match read(&format!("{HEAD}{body}")) {
        Ok(_) => panic!("no error for {body:?}"),
        Err(e) => e,
    };
    let msg = e.to_string();
    assert!(msg.starts_with(&format!("inline.dss:{line}: ")), "{msg}");
    for w in words {
        assert!(msg.contains(w), "`{w}` not in: {msg}");
    }
    e
}

#[test]
fn error_malformed_values() {
    let e = err_at("New Load.s1a bus1=x kW=abc", 3, &["Load.s1a", "kw", "abc"]);
    assert!(matches!(e, DssError::BadValue { .. }));
    err_at(
        "\n\nNew Line.l bus1=a bus2=b length=1.2.3",
        5,
        &["Line.l", "length", "1.2.3"],
    );
    err_at(
        "New LineCode.c nphases=3 rmatrix=[1 2 3 4 5]",
        3,
        &["LineCode.c", "rmatrix", "5 values"],
    );
    err_at("New Line.l bus1=a bus2=b switch=maybe", 3, &["switch"]);
    err_at("New Load.l bus1=a phases=0", 3, &["phases"]);
    err_at(
        "New Load.l bus1=a model=9",
        3,
        &["Load.l", "model", "1 to 8"],
    );
    err_at("New Load.l bus1=a model=8", 3, &["Load.l", "ZIPV"]);
    err_at(
        "New Load.l bus1=a zipv=[1 2 3]",
        3,
        &["Load.l", "zipv", "7 values"],
    );
    err_at(
        "New Line.l bus1=a bus2=b geometry=nowhere",
        3,
        &["LineGeometry.nowhere", "not defined"],
    );
    err_at(
        "New WireData.w Rac=0.3\nNew LineGeometry.g nconds=1 nphases=1 cond=1 wire=w",
        4,
        &["LineGeometry.g", "WireData.w", "no size"],
    );
    err_at(
        "New Load.l bus1=a kV=[1 2",
        3,
        &["syntax", "missing closing `]`"],
    );
    err_at("Set ControlMode=time", 3, &["ControlMode=time"]);
    err_at("Set mode=yearly", 3, &["mode", "yearly"]);
    err_at(
        "New Line.l bus1=a bus2=b units=parsec",
        3,
        &["units", "parsec"],
    );
}

#[test]
fn error_unknown_names() {
    let e = err_at("New WindGen.w bus1=a", 3, &["windgen"]);
    assert!(matches!(e, DssError::UnknownClass { .. }));
    let e = err_at(
        "New Load.s1a bus1=x kvx=1",
        3,
        &["unknown property `kvx` for Load.s1a"],
    );
    assert!(matches!(e, DssError::UnknownProperty { .. }));
    err_at(
        "Frobnicate everything",
        3,
        &["unknown command `Frobnicate`"],
    );
    err_at("Edit Line.nothere r1=1", 3, &["Line.nothere"]);
    err_at("New Load.b like=zz", 3, &["Load.zz"]);
    err_at("Line.nope.r1=3", 3, &["Line.nope"]);
    err_at(
        "New RegControl.r transformer=nothere",
        3,
        &["RegControl.r", "nothere"],
    );
}

#[test]
fn error_bad_bus_specs() {
    for (spec, why) in [
        ("61s..2", "empty node"),
        (".1", "empty bus name"),
        ("x.a", "`a`"),
    ] {
        let e = err_at(
            &format!("New Load.l bus1={spec}"),
            3,
            &["Load.l", "bus1", why],
        );
        assert!(matches!(e, DssError::BadBus { .. }), "{e}");
    }
    err_at("New Transformer.t buses=[a b..1]", 3, &["buses", "b..1"]);
}

#[test]
fn error_missing_linecode_and_bus() {
    let e = err_at(
        "New LineCode.ok\n\nNew Line.l7 bus1=a bus2=b linecode=nosuch length=1",
        5,
        &["Line.l7", "line code `nosuch`"],
    );
    assert!(matches!(e, DssError::MissingLineCode { .. }));
    // Errors found when the element is finished name the line that defined it.
    err_at("New Line.x bus1=a\n~ length=3", 3, &["Line.x", "bus2"]);
    err_at(
        "New Transformer.t bus=a",
        3,
        &["Transformer.t", "winding 2"],
    );
}

#[test]
fn error_missing_redirect_target_names_includer() {
    let d = temp_dir("missing");
    std::fs::write(
        d.join("master.dss"),
        "New Circuit.c\r\n! comment\r\nRedirect sub/inner.dss\r\n",
    )
    .unwrap();
    std::fs::create_dir_all(d.join("sub")).unwrap();
    std::fs::write(d.join("sub/inner.dss"), "\n\nRedirect gone.dss\n").unwrap();
    let e = dss::read_file(&d.join("master.dss")).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DssError::File { .. }), "{msg}");
    assert_eq!(e.file(), d.join("sub/inner.dss"));
    assert_eq!(e.line(), 3);
    assert!(msg.contains("inner.dss:3:"), "{msg}");
    assert!(
        msg.contains(&d.join("sub").join("gone.dss").display().to_string()),
        "{msg}"
    );
    // An error inside a redirected file names that file.
    std::fs::write(d.join("sub/inner.dss"), "New Load.l bus1=a kW=x\n").unwrap();
    let e = dss::read_file(&d.join("master.dss")).unwrap_err();
    assert_eq!((e.file(), e.line()), (d.join("sub/inner.dss").as_path(), 1));
    // The top-level file missing.
    let e = dss::read_file(&d.join("absent.dss")).unwrap_err();
    assert!(e.to_string().contains("absent.dss"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn error_no_circuit() {
    let e = read("New Line.l bus1=a bus2=b").unwrap_err();
    assert!(matches!(e, DssError::NoCircuit { line: 1, .. }), "{e}");
    // Line codes are general objects and may come first.
    assert!(read("New LineCode.c\nNew Circuit.x").is_ok());
}

// ---------------------------------------------------------------------------------------
// Mangled input never panics
// ---------------------------------------------------------------------------------------

/// xorshift64*.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const NOISE: &[&str] = &[
    "=",
    "[",
    "]",
    "(",
    ")",
    "{",
    "}",
    "\"",
    "'",
    "|",
    ".",
    "..",
    ",",
    "~",
    "!",
    "//",
    "/*",
    "*/",
    "0",
    "-1",
    "1e308",
    "1e999",
    "nan",
    "inf",
    "99999999999999999999",
    " ",
    "\r\n",
    "\n",
    "é",
    "Line.",
    "New ",
    "Edit ",
    "like=",
    "bus1=",
    "phases=",
    "windings=",
    "windings=1",
    "phases=100000",
    "nphases=64",
    "rmatrix=",
    "numsteps=",
    "wdg=3",
    "kv=",
    "Redirect ",
    "Compile ",
    "Open ",
    "terminal=3",
    "more",
    "Set ",
    "mode=",
    "\u{0}",
    "\t",
    "buses=[",
    "conns=(",
    "%r=",
    "taps=",
    "Transformer.",
    "RegControl.",
    "tapnum=",
    "x.",
    "geometry=",
    "wire=",
    "nconds=0",
    "cond=9",
    "h=0",
    "model=8",
    "zipv=[1 2]",
    "xfkva=",
    "CapControl.",
    "type=pf",
    "BatchEdit ",
    ".*",
    "xfmrcode=",
    "Reactor.",
    "earthmodel=",
    "kron=y",
    "PVSystem.",
    "Storage.",
    "Generator.",
    "model=3",
    "model=7",
    "vpu=",
    "maxkvar=",
    "irradiance=",
    "%pmpp=",
    "effcurve=",
    "p-tcurve=",
    "XYcurve.",
    "kvarmax=",
    "state=",
    "kw=-",
    "limitcurrent=yes",
    "LoadShape.",
    "mult=(file=",
    "useactual=yes",
    "npts=",
    "interval=0",
    "hour=[",
    "CNData.",
    "TSData.",
    "cncable=",
    "tscable=",
    "cncables=[",
    "k=1",
    "diacable=",
    "tapelap=100",
    "type=time",
    "Set Hour=",
];

fn mangle(text: &str, rng: &mut Rng) -> String {
    let mut chars: Vec<char> = text.chars().collect();
    for _ in 0..1 + rng.below(12) {
        if chars.is_empty() {
            break;
        }
        let at = rng.below(chars.len());
        match rng.below(6) {
            0 => {
                let len = 1 + rng.below(20);
                chars.drain(at..(at + len).min(chars.len()));
            }
            1 => {
                let ins: Vec<char> = NOISE[rng.below(NOISE.len())].chars().collect();
                chars.splice(at..at, ins);
            }
            2 => chars[at] = char::from(32 + rng.below(95) as u8),
            3 => {
                // Duplicate a chunk elsewhere.
                let len = 1 + rng.below(40);
                let chunk: Vec<char> = chars[at..(at + len).min(chars.len())].to_vec();
                let to = rng.below(chars.len());
                chars.splice(to..to, chunk);
            }
            4 => {
                // Swap two characters.
                let b = rng.below(chars.len());
                chars.swap(at, b);
            }
            _ => chars.truncate(at),
        }
    }
    chars.into_iter().collect()
}

#[test]
fn mangled_ieee123_never_panics() {
    let files = [
        "IEEE123Master.dss",
        "IEEELineCodes.DSS",
        "IEEE123Regulators.DSS",
        "IEEE123Loads.DSS",
        "IEEE123Switches.dss",
        "run_fixedtaps.dss",
        "BusCoords.dat",
    ];
    let originals: Vec<String> = files
        .iter()
        .map(|f| std::fs::read_to_string(ieee123(f)).unwrap())
        .collect();
    let d = temp_dir("mangle");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (mut ok, mut err) = (0, 0);
    // DSS_FUZZ_ROUNDS=<n> runs a longer campaign.
    let rounds = std::env::var("DSS_FUZZ_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(150);
    for round in 0..rounds {
        // Mangle one or two of the files, keep the others intact.
        let pick = rng.below(files.len());
        for (k, (f, text)) in files.iter().zip(&originals).enumerate() {
            let t = if k == pick || rng.below(4) == 0 {
                mangle(text, &mut rng)
            } else {
                text.clone()
            };
            std::fs::write(d.join(f), t).unwrap();
        }
        std::fs::write(
            d.join("extra.dss"),
            format!("Redirect IEEE123Master.dss\nBusCoords BusCoords.dat\n{}", {
                let mut s = String::new();
                for _ in 0..rng.below(8) {
                    s.push_str(NOISE[rng.below(NOISE.len())]);
                }
                s
            }),
        )
        .unwrap();
        let master = if round % 3 == 0 {
            "extra.dss"
        } else {
            "IEEE123Master.dss"
        };
        let path = d.join(master);
        let r = std::panic::catch_unwind(|| dss::read_file(&path).map(|_| ()));
        match r {
            Ok(Ok(())) => ok += 1,
            Ok(Err(e)) => {
                // Every error names a file and renders.
                assert!(!e.to_string().is_empty());
                err += 1;
            }
            Err(_) => {
                let kept = d.with_extension(format!("panic{round}"));
                let _ = std::fs::rename(&d, &kept);
                panic!(
                    "reader panicked on mangled input kept in {}",
                    kept.display()
                );
            }
        }
    }
    assert!(ok > 0 && err > 0, "ok {ok} err {err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn random_garbage_never_panics() {
    let mut rng = Rng(12345);
    let rounds: usize = std::env::var("DSS_FUZZ_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .map_or(3000, |n: usize| n * 20);
    for _ in 0..rounds {
        let mut s = String::from("New Circuit.c\n");
        for _ in 0..rng.below(30) {
            s.push_str(NOISE[rng.below(NOISE.len())]);
            if rng.below(3) == 0 {
                s.push(' ');
            }
        }
        let r = std::panic::catch_unwind(|| read(&s).map(|_| ()));
        assert!(r.is_ok(), "panic on {s:?}");
    }
}

/// The public OpenDSS feeders in `tests/data/feeders`, the DER feeder (`tests/data/der`:
/// generators, PVSystem, Storage, XYcurves, load shapes) and the cable lines
/// (`tests/data/cables`), mangled: reading, compiling and solving never panic, and a
/// solution that is returned is finite.
#[test]
fn mangled_opendss_feeders_never_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let feeders = [
        ("feeders/ieee13", "IEEE13Nodeckt.dss"),
        ("feeders/ieee34-mod1", "ieee34Mod1.dss"),
        ("feeders/ieee37", "ieee37.dss"),
        ("feeders/ieee4-yy-bal", "4Bus-YY-Bal.DSS"),
        ("feeders/ieee4-oyod-unbal", "4bus-OYOD-UnBal.dss"),
        ("der", "der_feeder.dss"),
        ("cables", "cables.dss"),
    ];
    let d = temp_dir("mangle-feeders");
    std::fs::create_dir_all(d.join("feeders")).unwrap();
    std::fs::copy(
        root.join("feeders/IEEELineCodes.DSS"),
        d.join("feeders/IEEELineCodes.DSS"),
    )
    .unwrap();
    let copy_dir = |src: &Path, dst: &Path| {
        std::fs::create_dir_all(dst).unwrap();
        for e in std::fs::read_dir(src).unwrap().flatten() {
            std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
        }
    };
    let mut rng = Rng(0xD1B5_4A32_D192_ED03);
    let rounds = std::env::var("DSS_FUZZ_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    let (mut solved, mut refused) = (0, 0);
    for round in 0..rounds {
        let (folder, master) = feeders[round % feeders.len()];
        if folder == "der" {
            // The DER feeder builds on IEEE 13 with fixed taps: that one intact.
            copy_dir(&root.join("feeders/ieee13"), &d.join("feeders/ieee13"));
        }
        let src = root.join(folder);
        let dst = d.join(folder);
        std::fs::create_dir_all(&dst).unwrap();
        for e in std::fs::read_dir(&src).unwrap().flatten() {
            let name = e.file_name();
            let text = String::from_utf8_lossy(&std::fs::read(e.path()).unwrap()).into_owned();
            let is_script = name.to_string_lossy().to_lowercase().ends_with(".dss");
            let t = if is_script && (name.to_string_lossy() == master || rng.below(3) == 0) {
                mangle(&text, &mut rng)
            } else {
                text
            };
            std::fs::write(dst.join(&name), t).unwrap();
        }
        let path = dst.join(master);
        let r = std::panic::catch_unwind(|| {
            let s = dss::read_file(&path)?;
            let mut net = s.network;
            net.options.max_iter = net.options.max_iter.min(30);
            net.options.max_control_iter = net.options.max_control_iter.min(10);
            let mut pf = match plant::phasor::PowerFlow::new(&net) {
                Ok(pf) => pf,
                Err(_) => return Ok(false),
            };
            match pf.solve() {
                Ok(_) => {
                    assert!(
                        pf.voltages().iter().all(|v| v.is_finite()),
                        "non-finite voltages"
                    );
                    Ok(true)
                }
                Err(_) => Ok(false),
            }
        });
        match r {
            Ok(Ok::<bool, DssError>(true)) => solved += 1,
            Ok(_) => refused += 1,
            Err(_) => {
                let kept = d.with_extension(format!("panic{round}"));
                let _ = std::fs::rename(&d, &kept);
                panic!("panicked on mangled {folder} kept in {}", kept.display());
            }
        }
    }
    assert!(
        solved > 0 && refused > 0,
        "solved {solved} refused {refused}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
