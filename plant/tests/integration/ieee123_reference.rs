//! IEEE 123-bus feeder against OpenDSS's own solutions (scenarios/ieee123/reference_*),
//! node by node, with a tolerance per quantity.

use num_complex::Complex64;
use plant::phasor::PowerFlow;
use std::collections::HashMap;
use std::path::PathBuf;

fn feeder(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123")
        .join(name)
}

/// (bus, phase) -> (vmag_pu, vang_deg)
fn reference(name: &str) -> HashMap<(String, u32), (f64, f64)> {
    let text = std::fs::read_to_string(feeder(name)).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.trim().split(',').collect();
            (
                (f[0].to_string(), f[1].parse().unwrap()),
                (f[2].parse().unwrap(), f[3].parse().unwrap()),
            )
        })
        .collect()
}

fn solve(script: &str) -> PowerFlow {
    let s = plant::dss::read_file(&feeder(script)).unwrap();
    let mut pf = PowerFlow::new(&s.network).unwrap();
    pf.solve().unwrap();
    assert_power_balance(&pf);
    pf
}

/// Source power = load + losses (lines, transformers, capacitors) to 1e-6 relative.
fn assert_power_balance(pf: &PowerFlow) {
    let src: Complex64 = pf.source_powers().iter().flatten().sum();
    let load = pf.total_load_power();
    let losses = pf.losses();
    let mismatch = (src - load - losses).norm() / src.norm();
    assert!(
        mismatch < 1e-6,
        "power balance: source {src}, load {load}, losses {losses}, mismatch {mismatch:e}"
    );
}

fn angle_diff_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Compares every reference node; returns (worst magnitude error pu, where; worst angle
/// error deg, where).
fn compare(
    pf: &PowerFlow,
    refs: &HashMap<(String, u32), (f64, f64)>,
) -> ((f64, String), (f64, String)) {
    let mut worst_m = (0.0, String::new());
    let mut worst_a = (0.0, String::new());
    for ((bus, ph), (vm, va)) in refs {
        let k = pf
            .node_index(bus, *ph)
            .unwrap_or_else(|| panic!("node {bus}.{ph} missing from the solution"));
        let v = pf.voltages()[k];
        let vpu = v.norm() / pf.nodes()[k].vbase_v;
        let dm = (vpu - vm).abs();
        let da = angle_diff_deg(v.arg().to_degrees(), *va);
        if dm > worst_m.0 {
            worst_m = (dm, format!("{bus}.{ph}"));
        }
        if da > worst_a.0 {
            worst_a = (da, format!("{bus}.{ph}"));
        }
    }
    (worst_m, worst_a)
}

#[test]
fn fixed_taps_match_opendss_node_by_node() {
    let pf = solve("run_fixedtaps.dss");
    let refs = reference("reference_opendss_snapshot_fixedtaps.csv");
    assert_eq!(refs.len(), 278);
    let ((dm, wm), (da, wa)) = compare(&pf, &refs);
    eprintln!("fixed taps: worst |dV| {dm:.2e} pu at {wm}, worst angle {da:.4} deg at {wa}");
    // Measured 3.8e-6 pu and 0.0002 deg. What separates the two solutions: the CSV's
    // rounding (6 decimals of pu, 4 of a degree: 5e-7 pu, 5e-5 deg), this solver's
    // tolerance (1e-6 pu on the last update) and OpenDSS's (its default 1e-4 pu on the
    // last update, of which the contracting fixed point leaves a few percent). Bounds 4x
    // and 5x the measured.
    assert!(dm < 1.5e-5, "magnitude off by {dm:e} pu at {wm}");
    assert!(da < 1e-3, "angle off by {da} deg at {wa}");
    // OpenDSS: total losses 95.283 kW / 190.985 kvar; source 3621.586 kW / 1323.898 kvar;
    // per phase 1464.415 / 963.757 / 1193.414 kW. Measured 95.280 kW, 190.979 kvar (3e-5
    // relative) and phase powers within 0.031 kW: the voltages' 4e-6 pu difference
    // carried into P = V I. Bounds: 2e-4 relative and 0.1 kW.
    let losses = pf.series_losses();
    eprintln!(
        "fixed taps: losses {:.3} kW / {:.3} kvar, source {:.3?} kW",
        losses.re / 1e3,
        losses.im / 1e3,
        pf.source_powers()[0]
            .iter()
            .map(|s| s.re / 1e3)
            .collect::<Vec<_>>()
    );
    assert!(
        (losses.re / 1e3 - 95.28263669834854).abs() / 95.283 < 2e-4,
        "{losses}"
    );
    assert!(
        (losses.im / 1e3 - 190.98483650725217).abs() / 190.985 < 2e-4,
        "{losses}"
    );
    let src = &pf.source_powers()[0];
    for (k, want) in [1464.4154499726264, 963.7565250907627, 1193.4136333830227]
        .iter()
        .enumerate()
    {
        assert!(
            (src[k].re / 1e3 - want).abs() < 0.1,
            "phase {k}: {}",
            src[k]
        );
    }
}

#[test]
fn regulators_settle_on_opendss_taps() {
    let pf = solve("run_regcontrol.dss");
    let taps: HashMap<String, i32> = pf
        .regulators()
        .into_iter()
        .map(|r| (r.transformer, r.step))
        .collect();
    for (name, want) in [
        ("reg1a", 6),
        ("reg2a", 0),
        ("reg3a", 2),
        ("reg3c", 0),
        ("reg4a", 8),
        ("reg4b", 2),
        ("reg4c", 5),
    ] {
        assert_eq!(taps[name], want, "{name}: taps {taps:?}");
    }
    let refs = reference("reference_opendss_snapshot.csv");
    let ((dm, wm), (da, wa)) = compare(&pf, &refs);
    eprintln!("regulators: worst |dV| {dm:.2e} pu at {wm}, worst angle {da:.4} deg at {wa}");
    // Measured 1.0e-5 pu and 0.0006 deg: the same sources as with fixed taps, and the
    // regulators' voltages sensed at the last control iteration. Bounds 4x.
    assert!(dm < 4e-5, "magnitude off by {dm:e} pu at {wm}");
    assert!(da < 2.5e-3, "angle off by {da} deg at {wa}");
}

/// Warm-started time series: every step converges and balances.
#[test]
fn time_series_warm_start_balances_every_step() {
    let s = plant::dss::read_file(&feeder("run_fixedtaps.dss")).unwrap();
    let mut pf = PowerFlow::new(&s.network).unwrap();
    pf.solve().unwrap();
    let mut iters = 0;
    for k in 0..50 {
        pf.set_load_mult(0.5 + 0.01 * k as f64);
        iters += pf.solve_power_flow().unwrap();
        assert_power_balance(&pf);
    }
    // Cold starts take 6 iterations at 1e-6 pu; warm starts must take fewer.
    assert!(iters <= 50 * 5, "{iters} iterations for 50 steps");
}
