//! Generators (models 3, 4, 5, 7), PVSystem, Storage and `UseActual` load shapes against
//! OpenDSS's own solution of the same feeder (`data/der/der_feeder.dss`: IEEE 13 with its
//! taps fixed and one of each form added; `data/der/make_reference.py` made the reference
//! with DSS C-API 0.14.5 through dss-python 0.15.7, tolerance 1e-10), and analytic
//! checks of the PVSystem and current-limited models on a two-bus line.

use num_complex::Complex64;
use plant::phasor::PowerFlow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/der")
        .join(name)
}

fn csv_rows(name: &str) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(data(name)).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|s| s.to_string()).collect())
        .collect()
}

/// Every node and every element's power against OpenDSS.
///
/// Bounds: OpenDSS's CSV prints volts with 6 decimals (1e-6 V, 4e-10 pu of 2.4 kV) and
/// powers with 6 decimals (1e-6 kW). Both solutions are converged to 1e-10 pu per
/// iteration; OpenDSS's Generator model 3 moves Q by a tenth of its measured slope per
/// iteration, so its last step leaves it about 1e-10 / (1 - 0.9) = 1e-9 pu from its fixed
/// point. Angles are printed with 6 decimals (5e-7 deg rounding). Measured: 1.75e-9 pu,
/// 6.0e-7 deg, 8.1e-6 kW/kvar. Bounds 1e-8 pu, 2e-6 deg,
/// 1e-4 kW/kvar (an error in any rule of the models, a wrong limit or sign, is at least
/// 1e-2 kW here).
#[test]
fn der_feeder_matches_opendss() {
    let script = plant::dss::read_file(&data("der_feeder.dss")).unwrap();
    let net = &script.network;
    let mut pf = PowerFlow::new(net).unwrap();
    pf.solve().unwrap();
    let v = pf.voltages();
    let (mut dv_pu, mut dang) = (0.0f64, 0.0f64);
    let rows = csv_rows("opendss_der.csv");
    assert_eq!(rows.len(), 41, "IEEE 13 has 41 nodes");
    for r in &rows {
        let node: u32 = r[1].parse().unwrap();
        let k = pf
            .node_index(&r[0], node)
            .unwrap_or_else(|| panic!("{}.{node}", r[0]));
        let vmag: f64 = r[2].parse().unwrap();
        let vang: f64 = r[3].parse().unwrap();
        let base = pf.nodes()[k].vbase_v;
        dv_pu = dv_pu.max((v[k].norm() - vmag).abs() / base);
        let d = (v[k].arg().to_degrees() - vang + 540.0).rem_euclid(360.0) - 180.0;
        dang = dang.max(d.abs());
    }
    let powers: HashMap<usize, Complex64> = pf.load_powers().into_iter().collect();
    let mut dpq = 0.0f64;
    for r in csv_rows("opendss_der_powers.csv") {
        let name = r[0].strip_prefix("load.").unwrap_or(&r[0]);
        let k = net.load_index(name).unwrap_or_else(|| panic!("{name}"));
        let want = Complex64::new(r[1].parse().unwrap(), r[2].parse().unwrap());
        // gfems reports power drawn (W); the reference delivered kW for sources, drawn
        // for loads.
        let sign = if r[0].starts_with("load.") { 1.0 } else { -1.0 };
        let got = powers[&k] * sign / 1e3;
        let d = (got - want).norm();
        assert!(d < 1e-4, "{}: gfems {got}, OpenDSS {want}", r[0]);
        dpq = dpq.max(d);
    }
    println!("DER feeder: {dv_pu:.2e} pu, {dang:.2e} deg, {dpq:.2e} kW/kvar");
    assert!(dv_pu < 1e-8, "{dv_pu:e} pu");
    assert!(dang < 2e-6, "{dang:e} deg");
    // The generator model 3 that holds its voltage: |V| at 652.1 is 0.99 of 2.4 kV.
    let k = pf.node_index("652", 1).unwrap();
    assert!(
        (v[k].norm() / 2400.0 - 0.99).abs() < 1e-9,
        "{}",
        v[k].norm()
    );
    // The shapes are kept with the loads, and the peak is what `UseActual` gave.
    let refs = net.shapes_of("ua").unwrap();
    assert_eq!(refs.yearly.as_deref(), Some("ua"));
    assert_eq!(net.shapes_of("ub").unwrap().daily.as_deref(), Some("ua"));
    let shape = net.load_shape("ua").unwrap();
    assert_eq!(shape.max_p_and_q(), (180.0, 60.0));
    assert_eq!(shape.mult_at_hour(2.0), (180.0, 60.0));
}

/// A PVSystem on a two-bus line, analytic: the injected power is
/// `irradiance * Pmpp * eff(panel / kVA)` whatever the voltage within [vminpu, vmaxpu];
/// with `LimitCurrent=yes` below `vminpu` the current magnitude stays at
/// `|S| / (vminpu * Vbase)`, so the power is `|V| / (vminpu Vbase)` times the rating.
#[test]
fn pvsystem_on_a_two_bus_line() {
    let text = |pv: &str| {
        format!(
            "Clear\nNew Circuit.c basekv=12.47 pu=1.0 MVAsc3=1e6 MVAsc1=1e6\n\
             New Line.l1 bus1=sourcebus bus2=b r1=3 x1=6 r0=3 x0=6 c1=0 c0=0 length=1\n\
             New Load.ld bus1=b kv=12.47 kw=3000 kvar=1000 model=2\n\
             New XYCurve.eff npts=2 xarray=[0.2 1.0] yarray=[0.9 0.98]\n{pv}\n\
             Set VoltageBases=[12.47]\nCalcVoltageBases\nSet Tolerance=1e-12\nSolve\n"
        )
    };
    let solve = |pv: &str| {
        let s = plant::dss::read_str(&text(pv), Path::new("pv.dss")).unwrap();
        let mut pf = PowerFlow::new(&s.network).unwrap();
        pf.solve().unwrap();
        let k = pf.network().load_index("pvsystem.pv").unwrap();
        let p: HashMap<usize, Complex64> = pf.load_powers().into_iter().collect();
        let b = pf.node_index("b", 1).unwrap();
        (-p[&k], pf.voltages()[b].norm() / (12470.0 / 3f64.sqrt()))
    };
    // Panel 0.7 * 1000 = 700 kW; 700 / 800 kVA = 0.875 pu -> eff 0.9 + (0.675 / 0.8) 0.08
    // = 0.9675 -> 677.25 kW at any voltage in band (the solver's 1e-12 pu: 1e-3 VA).
    let (s, vpu) =
        solve("New PVSystem.pv bus1=b kv=12.47 pmpp=1000 kva=800 irradiance=0.7 effcurve=eff");
    assert!(vpu > 0.9 && vpu < 1.1, "{vpu}");
    assert!((s - Complex64::new(677.25e3, 0.0)).norm() < 1e-3, "{s}");
    // vminpu = 1.05 puts the bus (about 0.97 pu) in the limited region.
    let (s, vpu) = solve(
        "New PVSystem.pv bus1=b kv=12.47 pmpp=500 kva=600 kvar=200 vminpu=1.05 limitcurrent=yes",
    );
    assert!(vpu < 1.05, "{vpu}");
    let want = Complex64::new(500e3, 200e3) * (vpu / 1.05);
    // Exact but for the solver tolerance (1e-12 pu): 1e-8 relative.
    assert!((s - want).norm() < 1e-8 * want.norm(), "{s} vs {want}");
}

/// `LoadShape::mult_at_hour` against OpenDSS 0.14.5's daily mode: a model-2 load
/// (`kW=100 kvar=100`) on a stiff source took these multipliers at these hours (OpenDSS
/// had stepped 1 s past each hour set; the load's power divided by 100, 4 decimals, with
/// a voltage drop below 1e-3 of the multiplier). Fixed 0.5 h interval `[1 2 3 4]`, Q
/// `[5 6 7 8]`; hours `[0 1 3 6]` with `[1 2 3 4]` (interpolated, wrapped past 6 h).
#[test]
fn load_shape_lookup_is_opendss_s() {
    use plant::network::LoadShape;
    let fixed = LoadShape {
        name: "f".into(),
        interval_h: Some(0.5),
        hours: vec![],
        p_mult: vec![1.0, 2.0, 3.0, 4.0],
        q_mult: Some(vec![5.0, 6.0, 7.0, 8.0]),
        use_actual: false,
    };
    let hourly = LoadShape {
        name: "h".into(),
        interval_h: None,
        hours: vec![0.0, 1.0, 3.0, 6.0],
        p_mult: vec![1.0, 2.0, 3.0, 4.0],
        q_mult: None,
        use_actual: false,
    };
    let s = 1.0 / 3600.0;
    // (hour, fixed P, fixed Q, hourly P) as OpenDSS gave them.
    let cases = [
        (0.0, 4.0, 8.0, 1.0),
        (0.2, 4.0, 8.0, 1.2),
        (0.25, 1.0, 5.0, 1.25),
        (0.5, 1.0, 5.0, 1.5),
        (1.0, 2.0, 6.0, 2.0),
        (1.74, 3.0, 7.0, 2.37),
        (1.76, 4.0, 8.0, 2.38),
        (2.3, 1.0, 5.0, 2.65),
        (5.9, 4.0, 8.0, 3.9667),
        (6.0, 4.0, 8.0, 1.0),
        (7.5, 3.0, 7.0, 2.25),
        (13.0, 2.0, 6.0, 2.0),
    ];
    for (h, fp, fq, hp) in cases {
        assert_eq!(fixed.mult_at_hour(h + s), (fp, fq), "fixed at {h}");
        let (p, q) = hourly.mult_at_hour(h + s);
        // OpenDSS's figure carries its 1e-3 voltage drop and 4 decimals; the
        // interpolation itself is exact: 1e-3.
        assert!((p - hp).abs() < 1e-3 && p == q, "hourly at {h}: {p}");
    }
}
