//! Closed-loop stability checks of the inverter controllers on the EMT plant: the
//! averaged inverter with its filter inductance feeding resistors, alpha-beta PR current
//! control (paper gains, per unit on the BESS base) and the cascaded PR voltage and
//! current loops with the filter capacitor. Controllers run at 100 us (every second EMT
//! step of 50 us) with one sample of computational delay: the command computed from the
//! samples at t_k is applied from t_k + T_s.

use plant::emt::control::{BessBase, Pr, DEFAULT_SAMPLE_S};
use plant::emt::elements::{Capacitor, Resistor};
use plant::emt::inverter::{AveragedInverter, InverterParams};
use plant::emt::{Circuit, ComponentId, Simulation};
use plant::sequence::{clarke, inverse_clarke};
use std::f64::consts::PI;

const DT: f64 = 50e-6;
const TS: f64 = DEFAULT_SAMPLE_S;

struct Plant {
    sim: Simulation,
    inv: ComponentId,
    cap_nodes: [usize; 3],
}

/// Inverter -> (optional Cf, wye, star grounded) -> wye resistors of `r_pu` to ground.
fn plant(r_pu: f64, with_cf: bool) -> Plant {
    let base = BessBase::default();
    let mut c = Circuit::new();
    let t = [c.node("inv", 1), c.node("inv", 2), c.node("inv", 3)];
    let inv = AveragedInverter::new("bess", &mut c, t, &InverterParams::default()).unwrap();
    let inv = c.add(inv);
    for (k, &n) in t.iter().enumerate() {
        c.add(Resistor::new(&format!("r{k}"), n, 0, r_pu * base.z_base()).unwrap());
        if with_cf {
            c.add(Capacitor::new(&format!("cf{k}"), n, 0, 5000e-6).unwrap());
        }
    }
    Plant {
        sim: Simulation::new(c, DT).unwrap(),
        inv,
        cap_nodes: t,
    }
}

/// Balanced 60 Hz alpha-beta reference of amplitude `amp` at time `t`.
fn reference(amp: f64, t: f64) -> [f64; 2] {
    let th = 2.0 * PI * 60.0 * t;
    [amp * th.cos(), amp * th.sin()]
}

/// Settling time: the last instant after `t_step` at which `|e|` exceeds `band`, minus
/// `t_step`.
fn settling(trace: &[(f64, f64)], t_step: f64, band: f64) -> f64 {
    trace
        .iter()
        .filter(|(t, e)| *t >= t_step && *e > band)
        .map(|(t, _)| t - t_step)
        .fold(0.0, f64::max)
}

/// Alpha-beta PR current loop (kpi = 4, kri = 200 pu) on Lf = 350 uH feeding 1 pu
/// resistors: a 0.1 pu step of the current reference amplitude (0.5 -> 0.6 pu) settles,
/// the tracking error decays to < 0.1 % of the step, and the loop does not ring.
#[test]
fn pr_current_loop_settles_after_a_reference_step() {
    let base = BessBase::default();
    let ib = base.i_base();
    let mut p = plant(1.0, false);
    let mut pr = [
        base.current_pr(4.0, 200.0, 60.0, TS),
        base.current_pr(4.0, 200.0, 60.0, TS),
    ];
    let t_step = 0.3;
    let mut pending = [0.0; 3];
    let mut trace = Vec::new();
    let mut k = 0u64;
    while p.sim.time() < 0.8 {
        if k & 1 == 0 {
            let t = p.sim.time();
            p.sim
                .component_mut::<AveragedInverter>(p.inv)
                .unwrap()
                .set_command(pending);
            let i = p
                .sim
                .component::<AveragedInverter>(p.inv)
                .unwrap()
                .currents();
            let iab = clarke(i);
            let amp = if t < t_step { 0.5 } else { 0.6 } * ib;
            let r = reference(amp, t);
            let e = [r[0] - iab[0], r[1] - iab[1]];
            trace.push((t, (e[0] * e[0] + e[1] * e[1]).sqrt() / ib));
            let v = [pr[0].step(e[0]), pr[1].step(e[1])];
            pending = inverse_clarke([v[0], v[1], 0.0]);
        }
        p.sim.step().unwrap();
        k += 1;
    }
    let ts = settling(&trace, t_step, 0.02 * 0.1);
    let final_err = trace
        .iter()
        .filter(|(t, _)| *t > 0.7)
        .map(|x| x.1)
        .fold(0.0, f64::max);
    let first_peak = trace
        .iter()
        .filter(|(t, _)| *t >= t_step)
        .map(|x| x.1)
        .fold(0.0, f64::max);
    println!(
        "PR current loop: 2 % settling {:.1} ms, peak error {:.3} pu, final error {:.1e} pu",
        ts * 1e3,
        first_peak,
        final_err
    );
    assert!(ts > 0.0 && ts < 0.3, "settling {ts} s");
    assert!(final_err < 1e-3 * 0.1);
    assert!(
        first_peak <= 0.1 + 1e-3,
        "the error never exceeds the step: {first_peak}"
    );
}

/// Cascaded alpha-beta PR voltage (kpv = 2, krv = 1000 pu) and current (kpi = 4,
/// kri = 200 pu) loops on the LC filter (350 uH, 5000 uF) feeding 1 pu resistors: a
/// step of the voltage reference amplitude from 0.9 to 1.0 pu settles and the error
/// decays. Reports the settling time to 2 % of the step.
#[test]
fn pr_voltage_and_current_loops_settle_after_a_reference_step() {
    let base = BessBase::default();
    let vb = base.v_base();
    let mut p = plant(1.0, true);
    let mut prv: [Pr; 2] = [
        base.voltage_pr(2.0, 1000.0, 60.0, TS),
        base.voltage_pr(2.0, 1000.0, 60.0, TS),
    ];
    let mut pri = [
        base.current_pr(4.0, 200.0, 60.0, TS),
        base.current_pr(4.0, 200.0, 60.0, TS),
    ];
    let t_step = 0.4;
    let mut pending = [0.0; 3];
    let mut trace = Vec::new();
    let mut k = 0u64;
    let mut vmax = 0.0f64;
    while p.sim.time() < 1.0 {
        if k & 1 == 0 {
            let t = p.sim.time();
            p.sim
                .component_mut::<AveragedInverter>(p.inv)
                .unwrap()
                .set_command(pending);
            let inv = p.sim.component::<AveragedInverter>(p.inv).unwrap();
            let il = clarke(inv.currents());
            let vo = clarke(inv.terminal_voltages(p.sim.voltages()));
            let amp = if t < t_step { 0.9 } else { 1.0 } * vb;
            let r = reference(amp, t);
            let ev = [r[0] - vo[0], r[1] - vo[1]];
            let err = (ev[0] * ev[0] + ev[1] * ev[1]).sqrt() / vb;
            trace.push((t, err));
            if t > 0.2 {
                vmax = vmax.max((vo[0] * vo[0] + vo[1] * vo[1]).sqrt() / vb);
            }
            let iref = [prv[0].step(ev[0]), prv[1].step(ev[1])];
            let ei = [iref[0] - il[0], iref[1] - il[1]];
            let v = [pri[0].step(ei[0]), pri[1].step(ei[1])];
            pending = inverse_clarke([v[0], v[1], 0.0]);
        }
        p.sim.step().unwrap();
        k += 1;
    }
    let _ = p.cap_nodes;
    let ts = settling(&trace, t_step, 0.02 * 0.1);
    let final_err = trace
        .iter()
        .filter(|(t, _)| *t > 0.9)
        .map(|x| x.1)
        .fold(0.0, f64::max);
    println!(
        "PR voltage + current loops: 2 % settling {:.1} ms, final error {:.1e} pu, max |v| {:.3} pu",
        ts * 1e3,
        final_err,
        vmax
    );
    assert!(ts < 0.5, "settling {ts} s");
    assert!(final_err < 1e-3 * 0.1);
}

/// Dual-sequence dq PI current control (paper scheme (b)) on Lf feeding unbalanced
/// resistors (1.0, 1.5, 0.8 pu): PI in the dq+ frame (angle theta) and in the dq- frame
/// (angle -theta), notch filters at 120 Hz on the four measured dq currents, gains
/// kp = kpi = 4 pu and ki = kri/2 = 100 pu (DESIGN section 1: an ideal resonant term
/// kr s/(s^2 + w0^2) in alpha-beta is a PI with ki = kr/2 in the rotating frame). A 0.1 pu
/// step of the positive-sequence d reference must settle for every notch quality factor
/// tried; the settling times are printed (they move with Q, see the report).
#[test]
fn dq_pi_current_loop_with_notches_settles() {
    use plant::emt::control::{Notch, Pi};
    use plant::sequence::{inverse_park, park};
    let base = BessBase::default();
    let ib = base.i_base();
    let zb = base.z_base();
    let mut results = Vec::new();
    for q in [0.5, std::f64::consts::FRAC_1_SQRT_2, 1.0, 2.0, 5.0] {
        let mut c = Circuit::new();
        let t = [c.node("inv", 1), c.node("inv", 2), c.node("inv", 3)];
        let inv = AveragedInverter::new("bess", &mut c, t, &InverterParams::default()).unwrap();
        let inv = c.add(inv);
        for (k, (&n, r)) in t.iter().zip([1.0, 1.5, 0.8]).enumerate() {
            c.add(Resistor::new(&format!("r{k}"), n, 0, r * zb).unwrap());
        }
        let mut sim = Simulation::new(c, DT).unwrap();
        let mut pis: Vec<Pi> = (0..4).map(|_| Pi::new(4.0 * zb, 100.0 * zb, TS)).collect();
        let mut notches: Vec<Notch> = (0..4).map(|_| Notch::new(120.0, q, TS)).collect();
        let t_step = 0.3;
        let mut pending = [0.0; 3];
        let mut trace = Vec::new();
        let mut k = 0u64;
        while sim.time() < 1.0 {
            if k & 1 == 0 {
                let tn = sim.time();
                sim.component_mut::<AveragedInverter>(inv)
                    .unwrap()
                    .set_command(pending);
                let i = clarke(sim.component::<AveragedInverter>(inv).unwrap().currents());
                let th = 2.0 * PI * 60.0 * tn;
                let amp = if tn < t_step { 0.5 } else { 0.6 } * ib;
                let r = reference(amp, tn);
                let e = [r[0] - i[0], r[1] - i[1]];
                trace.push((tn, (e[0] * e[0] + e[1] * e[1]).sqrt() / ib));
                let pos = park([i[0], i[1]], th);
                let neg = park([i[0], i[1]], -th);
                let meas = [pos[0], pos[1], neg[0], neg[1]];
                let refs = [amp, 0.0, 0.0, 0.0];
                let mut u = [0.0; 4];
                for j in 0..4 {
                    let f = notches[j].step(meas[j]);
                    u[j] = pis[j].step(refs[j] - f);
                }
                let vp = inverse_park([u[0], u[1]], th);
                let vn = inverse_park([u[2], u[3]], -th);
                pending = inverse_clarke([vp[0] + vn[0], vp[1] + vn[1], 0.0]);
            }
            sim.step().unwrap();
            k += 1;
        }
        let ts = settling(&trace, t_step, 0.02 * 0.1);
        let final_err = trace
            .iter()
            .filter(|(t, _)| *t > 0.9)
            .map(|x| x.1)
            .fold(0.0, f64::max);
        let peak = trace
            .iter()
            .filter(|(t, _)| *t >= t_step)
            .map(|x| x.1)
            .fold(0.0, f64::max);
        results.push((q, ts, peak, final_err));
        assert!(ts < 0.6, "Q = {q}: settling {ts} s");
        assert!(final_err < 2e-3 * 0.1, "Q = {q}: final error {final_err}");
    }
    for (q, ts, peak, fe) in &results {
        println!(
            "dq PI + notch, Q = {q:.3}: 2 % settling {:.1} ms, peak error {:.3} pu, final error {:.1e} pu",
            ts * 1e3,
            peak,
            fe
        );
    }
}
