//! The closed loop's EMT window ([`ems::emt_window::BessEmtWindow`]) on the islanded
//! IEEE 123 feeder, Y-Yg + GT, for the paper's 2 MVA / 480 V BESS and a 1 MVA / 400 V one:
//!
//! - the window's controls are the scenario's: gains on the scenario's own BESS base, its
//!   notch Q and computational delay, built by the function `gfems simulate` uses;
//! - a window with no dispatch change measures the phasor operating point it starts from
//!   (VUF, PCC phase voltages, BESS |S| per phase, frequency);
//! - a window that sheds a group whole opens its loads' breakers and ends near the phasor
//!   solution without them.

use ems::day_ahead::PlanningPlant;
use ems::emt_window::{emt_plant_options, BessEmtWindow};
use ems::scenario::Scenario;
use ems::verify::{EmtRecord, EmtRequest, EmtWindow};
use plant::emt::bess::InnerLoop;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `scenarios/ieee123-yyg-gt.toml` with `[bess]` and `[transformer]` lines replaced.
fn scenario(rating_kva: f64, kv: f64, extra_control: &str) -> Scenario {
    let path = repo().join("scenarios/ieee123-yyg-gt.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace(
            "rating_kva = 2000.0",
            &format!("rating_kva = {rating_kva:.1}"),
        )
        .replace("inverter_kv = 0.48", &format!("inverter_kv = {kv}"))
        .replace("kv_lv = 0.48", &format!("kv_lv = {kv}"));
    let text = format!("{text}\n[bess.control]\n{extra_control}\n");
    Scenario::from_toml_str(&text, &path).unwrap()
}

/// The plant at a light operating point: every group at `mult` of its rating, the PV at
/// `pv_kw`.
fn plant(s: &Scenario, mult: f64, pv_kw: f64) -> PlanningPlant {
    let feeder = ems::limits::islanded_feeder(s).unwrap();
    let groups = ems::groups::ieee123_default_groups();
    let mut p = PlanningPlant::new(s, &feeder, &groups).unwrap();
    let n = groups.len();
    p.solve(0, &vec![mult; n], &vec![0.0; n], pv_kw).unwrap();
    p
}

/// Each load's present set point (no dispatch change).
fn loads_now(p: &PlanningPlant) -> Vec<(usize, f64, f64)> {
    p.members
        .iter()
        .flatten()
        .map(|&(i, _, _)| {
            let l = &p.pf.network().loads[i];
            (i, l.p_w, l.q_var)
        })
        .collect()
}

fn run(
    s: &Scenario,
    p: &PlanningPlant,
    loads_after: Vec<(usize, f64, f64)>,
    pv_w: f64,
) -> EmtRecord {
    let mut w = BessEmtWindow::new(s);
    let req = EmtRequest {
        interval: 0,
        time: "2026-06-01T07:00:00",
        duration_s: 0.25,
        plant: p,
        loads_after,
        pv_after_w: pv_w,
    };
    let r = w.run(&req).unwrap().expect("an EMT record");
    assert_eq!(w.windows, 1);
    assert!((w.simulated_s - 0.25).abs() < 1e-12);
    r
}

/// The window's options are the scenario's, on its own base: 1 MVA / 400 V gives the SI
/// gains of that base (Z_base = 0.16 ohm, not the 2 MVA / 480 V 0.1152 ohm), and the
/// scenario's notch Q and computational delay reach the controls.
#[test]
fn window_controls_follow_the_scenario_base_notch_and_delay() {
    let s = scenario(1000.0, 0.4, "notch_q = 1.5\ncomputation_delay = true");
    let w = BessEmtWindow::new(&s);
    let c = &w.options().control;
    assert_eq!(c.base.s_va, 1.0e6);
    assert_eq!(c.base.v_ll_v, 400.0);
    // Z_base = V_ll^2 / S = 0.16 ohm exactly.
    assert!(
        (c.base.z_base() - 0.16).abs() < 1e-15,
        "{}",
        c.base.z_base()
    );
    assert_eq!(c.notch_q, 1.5);
    assert!(c.computation_delay);
    assert_eq!(c.scheme, InnerLoop::AlphaBetaPr);
    // The dq current PI: kp = kpi Z_base = 4 x 0.16 ohm; the window and simulate share it.
    let rrf = emt_plant_options(&s, InnerLoop::DualDqPi).control;
    let pi = rrf.current_pi();
    // kp + ki / (j w): the real part is kp, the imaginary part -ki / w with ki = kri/2 Z_base.
    let h = pi.continuous_response(60.0);
    let w = 2.0 * std::f64::consts::PI * 60.0;
    assert!((h.re - 4.0 * 0.16).abs() < 1e-12, "kp {}", h.re);
    assert!((-h.im * w - 100.0 * 0.16).abs() < 1e-9, "ki {}", -h.im * w);
    assert_eq!(rrf.notch_q, 1.5);
    let d = emt_plant_options(&scenario(2000.0, 0.48, ""), InnerLoop::AlphaBetaPr).control;
    assert!((d.base.z_base() - 0.1152).abs() < 1e-15);
    assert_eq!(d.notch_q, plant::emt::bess::DEFAULT_NOTCH_Q);
    assert!(!d.computation_delay);
    // The paper's scenario gives exactly `BessControl::default()`, on which the
    // controller tests (`plant/tests/integration/emt_control.rs`) build their loops: they test the
    // controls `gfems simulate` and the closed loop run.
    assert_eq!(d, plant::emt::bess::BessControl::default());
}

/// A window with nothing changing stays at the phasor operating point it starts from, for
/// both ratings. Measured: VUF 1.2e-5 pp, PCC voltages 1e-6 pu, |S| 1.5e-5 relative,
/// frequency 1.4e-4 Hz. Bounds, a few times that: the EMT starts from the phasor solution
/// within 3e-5 of the peak (`plant/tests/integration/emt_bess.rs`, the trapezoid's warping of
/// `w L` by `(w h)^2 / 12` = 3e-5 at 50 us) and the window's figures are extremes of
/// sliding-cycle phasors over it, so 1e-5 pu on the voltages, 1e-4 pp on VUF (V2 and V0
/// are 1-3 % of V1), 1e-4 relative on |S|; the frequency is the droop's, which moves with
/// the filtered power's small initial transient: 5e-4 Hz.
#[test]
fn window_without_a_change_measures_its_phasor_operating_point() {
    for (kva, kv) in [(2000.0, 0.48), (1000.0, 0.4)] {
        let s = scenario(kva, kv, "");
        // A quarter of the feeder's load (about 0.9 MW) less 200 kW of PV.
        let p = plant(&s, 0.25, 200.0);
        let st = plant::bess::measure(&p.pf, &p.handles).unwrap();
        let vbase =
            p.pf.node_index(&p.handles.pcc_bus, 1)
                .map(|k| p.pf.nodes()[k].vbase_v)
                .unwrap();
        let v: Vec<f64> = st.v_pcc_v.iter().map(|x| x.norm() / vbase).collect();
        let s_kva = (0..3)
            .map(|k| (st.p_w[k].hypot(st.q_var[k])) / 1e3)
            .fold(0.0, f64::max);
        let r = run(&s, &p, loads_now(&p), 200e3);
        println!(
            "{kva} kVA / {kv} kV: VUF {:.4} % (phasor {:.4} %), V {:.5}..{:.5} pu (phasor {:.5}..{:.5}), |S| {:.1} kVA (phasor {:.1}), f {:.5}..{:.5} Hz, {}",
            r.vuf_max_pct,
            100.0 * st.vuf,
            r.v_pcc_min_pu,
            r.v_pcc_max_pu,
            v.iter().cloned().fold(f64::INFINITY, f64::min),
            v.iter().cloned().fold(0.0, f64::max),
            r.s_max_kva,
            s_kva,
            r.f_min_hz,
            r.f_max_hz,
            r.model
        );
        let vmin = v.iter().cloned().fold(f64::INFINITY, f64::min);
        let vmax = v.iter().cloned().fold(0.0, f64::max);
        println!(
            "  errors: VUF {:.1e} pp, V min {:.1e} pu, V max {:.1e} pu, |S| {:.1e} relative, f {:.1e} Hz",
            (r.vuf_max_pct - 100.0 * st.vuf).abs(),
            (r.v_pcc_min_pu - vmin).abs(),
            (r.v_pcc_max_pu - vmax).abs(),
            (r.s_max_kva - s_kva).abs() / s_kva,
            (r.f_min_hz - 60.0).abs().max((r.f_max_hz - 60.0).abs())
        );
        assert!((r.vuf_max_pct - 100.0 * st.vuf).abs() < 1e-4, "{kva}: VUF");
        assert!((r.v_pcc_min_pu - vmin).abs() < 1e-5, "{kva}: V min");
        assert!((r.v_pcc_max_pu - vmax).abs() < 1e-5, "{kva}: V max");
        assert!((r.s_max_kva - s_kva).abs() < 1e-4 * s_kva, "{kva}: |S|");
        assert!((r.f_min_hz - 60.0).abs() < 5e-4 && (r.f_max_hz - 60.0).abs() < 5e-4);
    }
}

/// Shedding the largest group whole at 1 MVA / 400 V: its loads' breakers open (within
/// half a cycle, before the window starts measuring), so the BESS's largest |S| over the
/// window lies between the phasor values after (less 0.5 %) and before the shed; the
/// VUF and the frequency move but stay bounded.
#[test]
fn window_shedding_a_group_opens_its_breakers_on_a_non_default_rating() {
    let s = scenario(1000.0, 0.4, "");
    let p = plant(&s, 0.25, 200.0);
    let before = plant::bess::measure(&p.pf, &p.handles).unwrap();
    let (g, _) = p
        .members
        .iter()
        .enumerate()
        .map(|(g, m)| (g, m.iter().map(|x| x.1).sum::<f64>()))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    let mut after_loads = loads_now(&p);
    let shed: Vec<usize> = p.members[g].iter().map(|x| x.0).collect();
    for x in after_loads.iter_mut() {
        if shed.contains(&x.0) {
            x.1 = 0.0;
            x.2 = 0.0;
        }
    }
    let r = run(&s, &p, after_loads, 200e3);
    let mut q = plant(&s, 0.25, 200.0);
    let n = q.members.len();
    let mut sh = vec![0.0; n];
    sh[g] = 1.0;
    q.solve(0, &vec![0.25; n], &sh, 200.0).unwrap();
    let after = plant::bess::measure(&q.pf, &q.handles).unwrap();
    let smax = |st: &plant::bess::PccState| {
        (0..3)
            .map(|k| st.p_w[k].hypot(st.q_var[k]) / 1e3)
            .fold(0.0, f64::max)
    };
    println!(
        "shed group {g} ({} loads): |S| max {:.1} kVA (phasor before {:.1}, after {:.1}), VUF max {:.4} % (before {:.4}, after {:.4}), {}",
        shed.len(),
        r.s_max_kva,
        smax(&before),
        smax(&after),
        r.vuf_max_pct,
        100.0 * before.vuf,
        100.0 * after.vuf,
        r.model
    );
    assert!(smax(&before) > smax(&after) * 1.05, "the shed must matter");
    // Measured after the first cycle, when the breakers (half a cycle at most) are open.
    assert!(r.s_max_kva >= smax(&after) * (1.0 - 5e-3) && r.s_max_kva < smax(&before));
    assert!(r.vuf_max_pct >= 100.0 * before.vuf.min(after.vuf) - 0.01);
    assert!((r.f_min_hz - 60.0).abs() < 0.05 && (r.f_max_hz - 60.0).abs() < 0.05);
}

/// The new keys are checked like the others: a notch Q of 0 names its key; an unknown key
/// under `[bess.control]` is refused.
#[test]
fn control_keys_are_checked() {
    let path = repo().join("scenarios/ieee123-yyg-gt.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = format!("{text}\n[bess.control]\nnotch_q = 0.0\n");
    let e = Scenario::from_toml_str(&bad, &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bess.control.notch_q"), "{e}");
    let unknown = format!("{text}\n[bess.control]\ncomputation_delays = true\n");
    assert!(Scenario::from_toml_str(&unknown, &path).is_err());
    let delay = Scenario::from_file(&repo().join("scenarios/ieee123-yyg-gt-delay.toml")).unwrap();
    assert!(delay.bess.control.computation_delay);
}
