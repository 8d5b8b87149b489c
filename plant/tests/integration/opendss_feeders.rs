//! OpenDSS's public test feeders, read as published and solved, against OpenDSS's own
//! solutions (DSS C-API 0.14.5; see `data/feeders/README.md` or `../shared/feeders`).
//!
//! Two comparisons per feeder:
//!
//! - `fixed_taps.dss` (taps and capacitor states fixed at OpenDSS's final ones, controls
//!   off, tolerance 1e-10) against `opendss_fixed_taps.csv`: the network model alone.
//!   Every node's magnitude is compared in volts, divided by OpenDSS's line-to-neutral
//!   base for that node (so that a different choice of base cannot hide or make an
//!   error), angles in degrees, losses and source power against `opendss_summary.json`.
//! - the master as given (controls acting, OpenDSS's tolerance 1e-4) against
//!   `opendss_as_given.csv`: the same final tap on every regulator and every node close.
//!
//! The small feeders are copied in `tests/data/feeders`; the large ones are read from
//! `../shared/feeders` beside the repository when it is there and skipped with a message
//! when it is not.
//!
//! Tolerances (derived from the measured errors, see each feeder's entry):
//!
//! - Fixed taps: the reference CSV prints `vmag_v` with 6 decimals (1e-6 V, 4e-10 pu of
//!   2.4 kV) and angles with 6 decimals (1e-6 deg); both solutions are converged to
//!   1e-10. Measured on the small feeders: at most 5.4e-9 pu (IEEE 37, 775.1), 6e-7 deg,
//!   losses and source power within 9e-9 relative. Bounds: 2e-8 pu, 2e-6 deg, 5e-8
//!   relative.
//! - As given, OpenDSS stops when no node magnitude moved by more than 1e-4 pu in the last
//!   iteration, so its own solution is off the converged one by a fraction of that (gfems
//!   converges to 1e-6): measured 2e-6 to 1.2e-5 pu on the IEEE 13/34/37 feeders and 3e-5
//!   to 8.1e-5 pu on the heavily loaded 4-bus cases (YY), up to 5.6e-3 deg and 6.9e-4
//!   relative in losses (4-bus open-wye/open-delta, where OpenDSS stops after few
//!   iterations at 0.79 pu); on the large feeders 1.4e-8 (LV) to 1.4e-6 pu (ckt24).
//!   Bounds: 2e-4 pu (the figure, OpenDSS's own tolerance), 1e-2 deg, 2e-3
//!   relative. IEEE 8500 has its own (`AS_GIVEN_8500`).

use num_complex::Complex64;
use plant::phasor::PowerFlow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where a feeder's folder is: in the project (small ones) or beside the repository.
fn feeder_dir(name: &str, local: bool) -> Option<PathBuf> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = if local {
        manifest.join("tests/data/feeders").join(name)
    } else {
        manifest.join("../../shared/feeders").join(name)
    };
    dir.is_dir().then_some(dir)
}

/// One row of an OpenDSS voltage CSV.
#[derive(Debug, Clone, Copy)]
struct RefNode {
    vmag_v: f64,
    vang_deg: f64,
    kv_base_ln: f64,
}

fn read_reference(path: &Path) -> HashMap<(String, u32), RefNode> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("bus,phase,vmag_pu,vang_deg,vmag_v,kv_base_ln")
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |s: &str| s.parse::<f64>().unwrap_or(f64::NAN);
            (
                (f[0].to_string(), f[1].parse().unwrap()),
                RefNode {
                    vang_deg: num(f[3]),
                    vmag_v: num(f[4]),
                    kv_base_ln: num(f[5]),
                },
            )
        })
        .collect()
}

/// What was measured against one reference.
#[derive(Debug)]
struct Errors {
    /// Largest |dV| over the nodes, pu of OpenDSS's base, and where.
    dv_pu: (f64, String),
    /// Largest angle error, degrees, and where.
    dang_deg: (f64, String),
    /// Relative errors of the losses (kW, kvar) and of the source power (kW, kvar).
    losses_rel: (f64, f64),
    source_rel: (f64, f64),
    /// Buses whose line-to-neutral voltage base differs from OpenDSS's.
    bases_differing: std::collections::BTreeSet<String>,
}

fn compare(
    pf: &PowerFlow,
    refs: &HashMap<(String, u32), RefNode>,
    summary: &serde_json::Value,
) -> Errors {
    let mut dv = (0.0f64, String::new());
    let mut da = (0.0f64, String::new());
    let mut bases = std::collections::BTreeSet::new();
    for ((bus, node), r) in refs {
        let k = pf
            .node_index(bus, *node)
            .unwrap_or_else(|| panic!("node {bus}.{node} of OpenDSS's solution is missing"));
        let v = pf.voltages()[k];
        // A node OpenDSS gives no base (isolated) is compared against 1 kV.
        let base_v = if r.kv_base_ln.is_finite() && r.kv_base_ln > 0.0 {
            r.kv_base_ln * 1e3
        } else {
            1e3
        };
        if r.kv_base_ln.is_finite() {
            let mine = pf.nodes()[k].vbase_v / 1e3;
            if (mine - r.kv_base_ln).abs() > 1e-4 * r.kv_base_ln {
                bases.insert(bus.clone());
            }
        }
        let e = (v.norm() - r.vmag_v).abs() / base_v;
        if e > dv.0 {
            dv = (e, format!("{bus}.{node}"));
        }
        if r.vmag_v > 1e-3 * base_v {
            let d = (v.arg().to_degrees() - r.vang_deg + 180.0).rem_euclid(360.0) - 180.0;
            if d.abs() > da.0 {
                da = (d.abs(), format!("{bus}.{node}"));
            }
        }
    }
    let rel = |got: f64, want: f64| (got - want).abs() / want.abs().max(1e-9);
    let losses = pf.series_losses() / 1e3;
    let source: Complex64 = pf.source_powers().iter().flatten().sum::<Complex64>() / 1e3;
    let g = |k: &str| summary[k].as_f64().unwrap();
    Errors {
        dv_pu: dv,
        dang_deg: da,
        losses_rel: (
            rel(losses.re, g("losses_kw")),
            rel(losses.im, g("losses_kvar")),
        ),
        source_rel: (
            rel(source.re, g("source_kw")),
            rel(source.im, g("source_kvar")),
        ),
        bases_differing: bases,
    }
}

/// Tolerances of one comparison.
#[derive(Debug, Clone, Copy)]
struct Tol {
    dv_pu: f64,
    dang_deg: f64,
    power_rel: f64,
    /// Buses allowed a voltage base other than OpenDSS's (0 but for known cases).
    bases_differing: usize,
}

/// Fixed-tap tolerances of the small feeders (see the module documentation).
const FIXED: Tol = Tol {
    dv_pu: 2e-8,
    dang_deg: 2e-6,
    power_rel: 5e-8,
    bases_differing: 0,
};

/// As-given tolerances (see the module documentation).
const AS_GIVEN: Tol = Tol {
    dv_pu: 2e-4,
    dang_deg: 1e-2,
    power_rel: 2e-3,
    bases_differing: 0,
};

/// Solves a master; `max_iter` (OpenDSS's retry with MaxIterations=100 and
/// MaxControlIter=100 where 15 iterations did not converge, see the summary) overrides
/// the script's limits.
fn solve(path: &Path, max_iter: Option<usize>) -> PowerFlow {
    let script = plant::dss::read_file(path).unwrap_or_else(|e| panic!("{e}"));
    let mut net = script.network;
    if let Some(n) = max_iter {
        net.options.max_iter = n;
        net.options.max_control_iter = n;
    }
    let mut pf = PowerFlow::new(&net).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    pf.solve().unwrap_or_else(|e| panic!("{path:?}: {e}"));
    pf
}

fn check(name: &str, dir: &Path, master: &Path, csv: &str, section: &str, tol: Tol) {
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("opendss_summary.json")).unwrap())
            .unwrap();
    let retry = summary[section]["max_iterations"]
        .as_u64()
        .filter(|&n| n > 15)
        .map(|n| n as usize);
    let pf = solve(master, retry);
    let refs = read_reference(&dir.join(csv));
    let e = compare(&pf, &refs, &summary[section]);
    eprintln!("{name} {section}: {e:?}");
    assert!(e.dv_pu.0 <= tol.dv_pu, "{name} {section}: {e:?}");
    assert!(e.dang_deg.0 <= tol.dang_deg, "{name} {section}: {e:?}");
    assert!(
        e.bases_differing.len() <= tol.bases_differing,
        "{name} {section}: per-unit bases differ from OpenDSS's at {:?}",
        e.bases_differing
    );
    for r in [
        e.losses_rel.0,
        e.losses_rel.1,
        e.source_rel.0,
        e.source_rel.1,
    ] {
        assert!(r <= tol.power_rel, "{name} {section}: {e:?}");
    }
    // Same final tap on every regulator.
    let taps: HashMap<String, i32> = pf
        .regulators()
        .into_iter()
        .map(|r| (r.name, r.step))
        .collect();
    // Same final states of every controlled capacitor.
    let caps: HashMap<String, Vec<bool>> = pf.controlled_capacitor_states().into_iter().collect();
    if let Some(want) = summary[section]["controlled_capacitors"].as_object() {
        for (cap, states) in want {
            let want: Vec<bool> = states
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64() == Some(1))
                .collect();
            assert_eq!(
                caps.get(cap.as_str()),
                Some(&want),
                "{name} {section}: {cap}: {caps:?}"
            );
        }
    }
    if let Some(regs) = summary[section]["regcontrols"].as_object() {
        for (reg, r) in regs {
            let want = r["tap_number"].as_i64().unwrap() as i32;
            assert_eq!(
                taps.get(reg.as_str()),
                Some(&want),
                "{name} {section}: {reg}: {taps:?}"
            );
        }
    }
}

fn run(name: &str, master: &str, local: bool, fixed: Tol, given: Option<Tol>) {
    let Some(dir) = feeder_dir(name, local) else {
        eprintln!("SKIPPED {name}: ../shared/feeders/{name} is not beside the repository");
        return;
    };
    let fixed_taps = dir.join("fixed_taps.dss");
    check(
        name,
        &dir,
        &fixed_taps,
        "opendss_fixed_taps.csv",
        "fixed_taps",
        fixed,
    );
    if let Some(given) = given {
        check(
            name,
            &dir,
            &dir.join(master),
            "opendss_as_given.csv",
            "as_given",
            given,
        );
    }
}

#[test]
fn ieee13() {
    run("ieee13", "IEEE13Nodeckt.dss", true, FIXED, Some(AS_GIVEN));
}

#[test]
fn ieee34_mod1() {
    run("ieee34-mod1", "ieee34Mod1.dss", true, FIXED, Some(AS_GIVEN));
}

#[test]
fn ieee34_mod2() {
    run("ieee34-mod2", "ieee34Mod2.dss", true, FIXED, Some(AS_GIVEN));
}

#[test]
fn ieee37() {
    run("ieee37", "ieee37.dss", true, FIXED, Some(AS_GIVEN));
}

#[test]
fn ieee4_oyod_unbal() {
    run(
        "ieee4-oyod-unbal",
        "4bus-OYOD-UnBal.dss",
        true,
        FIXED,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee4_yy_bal() {
    run(
        "ieee4-yy-bal",
        "4Bus-YY-Bal.DSS",
        true,
        FIXED,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee4_dy_bal() {
    run(
        "ieee4-dy-bal",
        "4Bus-DY-Bal.DSS",
        true,
        FIXED,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee4_grdyd_bal() {
    run(
        "ieee4-grdyd-bal",
        "4Bus-GrdYD-Bal.DSS",
        true,
        FIXED,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee4_yd_bal() {
    run(
        "ieee4-yd-bal",
        "4Bus-YD-Bal.DSS",
        true,
        FIXED,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee4_oyod_bal() {
    // OpenDSS gives the open-delta secondary buses n3 and n4 a 7.2 kV line-to-neutral
    // base (its series-only solution there floats); gfems gives them 2.4 kV.
    let known = |t: Tol| Tol {
        bases_differing: 2,
        ..t
    };
    run(
        "ieee4-oyod-bal",
        "4Bus-OYOD-Bal.DSS",
        true,
        known(FIXED),
        Some(known(AS_GIVEN)),
    );
}

/// Fixed-tap tolerances of the large feeders: measured 8.3e-9 pu (IEEE 8500), 4.2e-8 pu
/// (EPRI ckt24), 1.1e-7 pu (EPRI ckt5, lines by Deri's earth model) and up to 5e-6 deg;
/// losses and source power within 3e-6 relative (ckt24 losses). Bounds about 3 times
/// those.
const FIXED_LARGE: Tol = Tol {
    dv_pu: 4e-7,
    dang_deg: 2e-5,
    power_rel: 1e-5,
    bases_differing: 0,
};

/// As-given tolerances of IEEE 8500: same final taps and capacitor states as OpenDSS, but
/// OpenDSS's own answer is converged only to its 1e-4 stopping rule on an iteration that
/// contracts slowly there (40-45 iterations), so it is off its converged solution by a
/// few times 1e-4 (with taps fixed and 1e-10, the two agree to 4.4e-9 pu). Measured
/// 1.7e-4 pu, 7.7e-3 deg (balanced) and 2.5e-4 pu, 1.0e-2 deg (unbalanced), losses and
/// source power within 2.2e-4 relative. Bounds: 5e-4 pu, 2e-2 deg, 1e-3 relative; the
/// issue's 2e-4 is not met on the unbalanced case, by OpenDSS's stopping point.
const AS_GIVEN_8500: Tol = Tol {
    dv_pu: 5e-4,
    dang_deg: 2e-2,
    power_rel: 1e-3,
    bases_differing: 0,
};

#[test]
fn ieee8500() {
    run(
        "ieee8500",
        "Master.dss",
        false,
        FIXED_LARGE,
        Some(AS_GIVEN_8500),
    );
}

#[test]
fn ieee8500_unbal() {
    run(
        "ieee8500-unbal",
        "Master-unbal.dss",
        false,
        FIXED_LARGE,
        Some(AS_GIVEN_8500),
    );
}

#[test]
fn epri_ckt5() {
    run(
        "epri-ckt5",
        "Master_ckt5.dss",
        false,
        FIXED_LARGE,
        Some(AS_GIVEN),
    );
}

#[test]
fn epri_ckt24() {
    // No capacitor control: as given too (measured 1.4e-6 pu, 7.6e-5 deg).
    run(
        "epri-ckt24",
        "master_ckt24.dss",
        false,
        FIXED_LARGE,
        Some(AS_GIVEN),
    );
}

#[test]
fn ieee_lv_eu() {
    // BatchEdit of its load shapes; 50 Hz. No controls: as given too.
    run(
        "ieee-lv-eu",
        "Master.dss",
        false,
        FIXED_LARGE,
        Some(AS_GIVEN),
    );
}

/// CapControl on a small feeder: a voltage control closes one step per control
/// iteration while the bus is below its ON setting; a kvar control opens a bank that
/// pushes reactive power back up the line; a disabled control leaves its bank alone.
#[test]
fn capcontrol_steps_in_the_static_loop() {
    let script = |ctrl: &str, states: &str| {
        format!(
            "Clear\nNew Circuit.c basekv=12.47 pu=1.0 mvasc3=200000 mvasc1=200000\n\
             New Line.l1 bus1=sourcebus bus2=b r1=0.5 x1=1.5 r0=1 x0=3 c1=0 c0=0 length=3 units=km\n\
             New Load.ld bus1=b kv=12.47 kw=6000 kvar=3000\n\
             New Capacitor.cap bus1=b kv=12.47 numsteps=3 kvar=[600 600 600] states={states}\n\
             {ctrl}\nSet VoltageBases=[12.47]\nCalcVoltageBases\nSolve\n"
        )
    };
    let run = |text: &str| {
        let s = plant::dss::read_str(text, Path::new("cap.dss")).unwrap();
        let mut pf = PowerFlow::new(&s.network).unwrap();
        let r = pf.solve().unwrap();
        (pf.controlled_capacitor_states(), r.control_iterations)
    };
    // The bus sits at 6158 V (102.6 V on the 60:1 PT), 104.1, 105.5 and 107.0 V with one,
    // two and three steps in: all three close, one per control iteration.
    let (st, it) = run(&script(
        "New CapControl.cc capacitor=cap element=Capacitor.cap type=voltage ONsetting=118 OFFsetting=126",
        "[0 0 0]",
    ));
    assert_eq!(st, vec![("cap".to_string(), vec![true, true, true])]);
    assert_eq!(it, 4);
    // With ON at 103.5 V it stops after the first step.
    let (st, _) = run(&script(
        "New CapControl.cc capacitor=cap element=Capacitor.cap type=voltage ONsetting=103.5 OFFsetting=126",
        "[0 0 0]",
    ));
    assert_eq!(st[0].1.iter().filter(|&&s| s).count(), 1, "{st:?}");
    // kvar control on the line: a light load, the full bank pushes vars up the line
    // (Q into Line.l1's terminal 2 is positive), so steps come off while Q < OFF.
    let light = script(
        "New CapControl.cc capacitor=cap element=Line.l1 terminal=1 type=kvar ONsetting=900 OFFsetting=-200",
        "[1 1 1]",
    )
    .replace("kw=6000 kvar=3000", "kw=600 kvar=100");
    let (st, _) = run(&light);
    assert_eq!(st[0].1, vec![false, false, false], "{st:?}");
    // Disabled: nothing moves.
    let (st, it) = run(&script(
        "New CapControl.cc capacitor=cap element=Capacitor.cap type=voltage ONsetting=118 OFFsetting=126 enabled=no",
        "[0 0 0]",
    ));
    assert!(st.is_empty() && it == 1);
}

/// Dead parts: a load behind an open switch and a load on a node no line reaches are
/// solved at 0 V (as OpenDSS does) and reported, and the live part is untouched.
#[test]
fn dead_parts_are_at_zero_volts() {
    let text = "Clear\nNew Circuit.c basekv=12.47 pu=1.0\n\
        New Line.l1 bus1=sourcebus bus2=b length=1 units=km\n\
        New Line.sw bus1=b bus2=c switch=yes\n\
        New Line.l2 bus1=c bus2=d length=1 units=km\n\
        New Load.live bus1=b kv=12.47 kw=1000 kvar=300\n\
        New Load.behind bus1=d kv=12.47 kw=500 kvar=100\n\
        New Load.missing bus1=b.4 phases=1 kv=7.2 kw=10\n\
        Open Line.sw 1\n\
        Set VoltageBases=[12.47]\nCalcVoltageBases\nSolve\n";
    let s = plant::dss::read_str(text, Path::new("dead.dss")).unwrap();
    let mut pf = PowerFlow::new(&s.network).unwrap();
    pf.solve().unwrap();
    let dead: Vec<String> = pf
        .dead_nodes()
        .iter()
        .map(|n| format!("{}.{}", n.bus, n.node))
        .collect();
    for want in ["c.1", "d.3", "b.4"] {
        assert!(dead.contains(&want.to_string()), "{want} not in {dead:?}");
        let (bus, node) = want.split_once('.').unwrap();
        let k = pf.node_index(bus, node.parse().unwrap()).unwrap();
        assert_eq!(pf.voltages()[k].norm(), 0.0);
    }
    assert!(!dead
        .iter()
        .any(|d| d.starts_with("b.") && !d.ends_with(".4")));
    // The live load draws its power (model 1 at ~1 pu), the dead ones none.
    let p: HashMap<usize, Complex64> = pf.load_powers().into_iter().collect();
    let idx = |n: &str| pf.network().load_index(n).unwrap();
    assert!((p[&idx("live")].re - 1e6).abs() < 1.0);
    assert_eq!(p[&idx("behind")].norm(), 0.0);
    assert_eq!(p[&idx("missing")].norm(), 0.0);
}

/// A Generator (model 1) delivers its kW and kvar within its voltage band; models it
/// does not have here are refused, naming the element.
#[test]
fn generator_delivers_constant_power() {
    let text = |gen: &str| {
        format!(
            "Clear\nNew Circuit.c basekv=12.47 pu=1.0\n\
             New Line.l1 bus1=sourcebus bus2=b length=1 units=km\n\
             New Load.ld bus1=b kv=12.47 kw=1000 kvar=300\n{gen}\n\
             Set VoltageBases=[12.47]\nCalcVoltageBases\nSolve\n"
        )
    };
    let s = plant::dss::read_str(
        &text("New Generator.g bus1=b kv=12.47 kw=600 pf=0.95"),
        Path::new("gen.dss"),
    )
    .unwrap();
    let mut pf = PowerFlow::new(&s.network).unwrap();
    pf.solve().unwrap();
    let k = pf.network().load_index("generator.g").unwrap();
    let p: HashMap<usize, Complex64> = pf.load_powers().into_iter().collect();
    let q = 600e3 * (1.0f64 / 0.95 / 0.95 - 1.0).sqrt();
    assert!(
        (p[&k] - Complex64::new(-600e3, -q)).norm() < 1e-3,
        "{}",
        p[&k]
    );
    let source: Complex64 = pf.source_powers().iter().flatten().sum();
    let load = 1e6 - 600e3;
    assert!(source.re > load && source.re < load * 1.01, "{source}");
    let e = plant::dss::read_str(
        &text("New Generator.g bus1=b model=6"),
        Path::new("gen.dss"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("Generator.g") && e.contains("model 6"), "{e}");
}

/// RegControl remote sensing (`bus=`): sensing the regulator's own output node without
/// line-drop compensation settles on the taps of local sensing; sensing a node down the
/// feeder (671, below the line drop) needs more boost on the loaded phases; a bus that
/// does not exist is an error naming the control.
#[test]
fn regcontrol_remote_bus() {
    let dir = feeder_dir("ieee13", true).unwrap();
    let taps = |extra: &str| {
        let text = format!(
            "Redirect IEEE13Nodeckt.dss\n\
             RegControl.reg1.R=0 X=0\nRegControl.reg2.R=0 X=0\nRegControl.reg3.R=0 X=0\n{extra}\nSolve\n"
        );
        let s = plant::dss::read_str(&text, &dir).unwrap();
        let mut pf = PowerFlow::new(&s.network).unwrap();
        pf.solve().unwrap();
        pf.regulators()
            .into_iter()
            .map(|r| r.step)
            .collect::<Vec<i32>>()
    };
    let local = taps("");
    let own =
        taps("RegControl.reg1.bus=rg60.1\nRegControl.reg2.bus=rg60.2\nRegControl.reg3.bus=rg60.3");
    assert_eq!(local, own);
    let far =
        taps("RegControl.reg1.bus=671.1\nRegControl.reg2.bus=671.2\nRegControl.reg3.bus=671.3");
    // Phases 1 and 3 (heavily loaded) need more taps; phase 2 stays in band.
    assert!(
        far.iter().zip(&local).all(|(f, l)| f >= l),
        "{far:?} vs {local:?}"
    );
    assert!(
        far[0] > local[0] && far[2] > local[2],
        "{far:?} vs {local:?}"
    );
    let e = plant::dss::read_str(
        "Redirect IEEE13Nodeckt.dss\nRegControl.reg1.bus=nowhere.1\nSolve\n",
        &dir,
    )
    .map(|s| PowerFlow::new(&s.network).map(|_| ()));
    let msg = format!("{e:?}");
    assert!(
        msg.contains("RegControl.reg1") && msg.contains("nowhere"),
        "{msg}"
    );
}

/// CapControl `type=time` on IEEE 13's Cap1 against OpenDSS 0.14.5: each (solution time,
/// ON/OFF hours, initial state) gives the state OpenDSS ends with after one `Solve`.
#[test]
fn capcontrol_time_of_day() {
    let dir = feeder_dir("ieee13", true).unwrap();
    // (Set command, ON h, OFF h, final state from open, final state from closed)
    let cases = [
        ("", 8, 20, false, false),
        ("", 20, 8, false, true),
        ("Set Hour=12", 8, 20, true, true),
        ("Set Hour=12", 20, 8, false, false),
        ("Set Hour=22", 8, 20, false, false),
        ("Set Hour=22", 20, 8, true, true),
        ("Set Time=(7 3599)", 8, 20, false, false),
        ("Set Time=(7 3599)", 20, 8, false, true),
        ("Set Time=(7 3601)", 8, 20, true, true),
        ("Set Time=(7 3601)", 20, 8, false, false),
        ("Set Hour=20", 8, 20, false, false),
        ("Set Hour=20", 20, 8, true, true),
    ];
    for (set, on, off, from_open, from_closed) in cases {
        for (initial, want) in [(0, from_open), (1, from_closed)] {
            let text = format!(
                "Redirect IEEE13Nodeckt.dss\n\
                 New CapControl.cc capacitor=cap1 element=line.650632 type=time onsetting={on} offsetting={off} delay=1\n\
                 Edit Capacitor.cap1 states=[{initial}]\n{set}\nSolve\n"
            );
            let s = plant::dss::read_str(&text, &dir.join("time.dss")).unwrap();
            let mut pf = PowerFlow::new(&s.network).unwrap();
            pf.solve().unwrap();
            let states = pf.controlled_capacitor_states();
            let (_, st) = states.iter().find(|(n, _)| n == "cap1").unwrap();
            assert_eq!(st[0], want, "{set} ON {on} OFF {off} from {initial}");
        }
    }
}

/// The load shapes of the large feeders are kept with their loads, values as OpenDSS
/// holds them (read from dss-python on the same masters): ckt24's `LS_PhaseC`
/// (`mult=(file=...)`, `action=normalize`: 8760 hourly points, largest 1, point 1
/// 0.482689597, point 4001 0.610488315) and the LV feeder's `Shape_17` (1440 points a
/// minute apart, point 1 0.048, point 701 0.249, `UseActual` switched off by BatchEdit).
#[test]
fn large_feeders_keep_their_load_shapes() {
    let read = |folder: &str, master: &str| {
        let dir = feeder_dir(folder, false)?;
        Some(plant::dss::read_file(&dir.join(master)).unwrap().network)
    };
    let Some(ckt24) = read("epri-ckt24", "master_ckt24.dss") else {
        eprintln!("skipped: ../shared/feeders/epri-ckt24 not found");
        return;
    };
    let s = ckt24.load_shape("ls_phasec").unwrap();
    assert_eq!((s.p_mult.len(), s.interval_h), (8760, Some(1.0)));
    assert_eq!((s.p_mult[0], s.p_mult[4000]), (0.482689597, 0.610488315));
    assert_eq!(s.p_mult.iter().fold(0.0f64, |m, x| m.max(x.abs())), 1.0);
    assert!(!s.use_actual);
    let refs = ckt24.shapes_of("278071200").unwrap();
    assert_eq!(refs.yearly.as_deref(), Some("ls_phasec"));
    if let Some(lv) = read("ieee-lv-eu", "Master.dss") {
        let s = lv.load_shape("shape_17").unwrap();
        assert_eq!(s.p_mult.len(), 1440);
        assert!((s.interval_h.unwrap() - 1.0 / 60.0).abs() < 1e-15);
        assert_eq!((s.p_mult[0], s.p_mult[700]), (0.048, 0.249));
        assert!(!s.use_actual);
        // 55 defined (OpenDSS counts 56: its built-in `default` shape too).
        assert_eq!(lv.load_shapes.len(), 55);
    }
}
