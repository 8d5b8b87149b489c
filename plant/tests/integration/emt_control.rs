//! Closed-loop checks of the inverter controllers on the EMT plant: the averaged inverter
//! with its filter inductance feeding resistors, alpha-beta PR current control and the
//! cascaded PR voltage and current loops with the filter capacitor, and the dual dq PI
//! current loops with their 120 Hz notches. The controllers are the production ones:
//! built by [`BessControl`]'s constructors from the paper's gains on the BESS base, as
//! the grid-forming BESS of `gfems simulate` and the closed loop builds them (its
//! options come from `ems::emt_window::emt_plant_options`), and they run at its 100 us
//! sample time (every second EMT step of 50 us) with its computational-delay setting
//! (default: the command applied in the sample it is computed).
//!
//! Settling bounds. The runs are deterministic, so a bound guards the loop's dynamics:
//! each is the measured time plus 25 % (a legitimate change of discretisation moves it by
//! a few samples; a change of gain scaling by a factor of two moves it by tens of
//! percent), with the analytic slow pole that sets it given at each test.

use plant::emt::bess::BessControl;
use plant::emt::control::{BessBase, Pr};
use plant::emt::elements::{Capacitor, Resistor};
use plant::emt::inverter::{AveragedInverter, InverterParams};
use plant::emt::{Circuit, ComponentId, Simulation};
use plant::sequence::{clarke, inverse_clarke};
use std::f64::consts::PI;

const DT: f64 = 50e-6;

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
    let ctl = BessControl::default();
    let mut pr = [ctl.current_pr(), ctl.current_pr()];
    let t_step = 0.3;
    let mut pending = [0.0; 3];
    let mut trace = Vec::new();
    let mut k = 0u64;
    while p.sim.time() < 0.8 {
        if k & 1 == 0 {
            let t = p.sim.time();
            if ctl.computation_delay {
                p.sim
                    .component_mut::<AveragedInverter>(p.inv)
                    .unwrap()
                    .set_command(pending);
            }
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
            if !ctl.computation_delay {
                p.sim
                    .component_mut::<AveragedInverter>(p.inv)
                    .unwrap()
                    .set_command(pending);
            }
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
    // In the rotating frame the PR is a PI (kp = kpi Z_b, ki = kri/2 Z_b) on R + s L:
    // L s^2 + (R + kp) s + ki = 0 has a slow pole near ki / (R + kp) = 20 /s (tau = 49 ms)
    // whose residue in the error is 0.19 of the step, so the 2 % band is reached after
    // about tau ln(0.19 / 0.02) = 110 ms (the w L cross-coupling, neglected there, slows
    // it). Measured 139 ms: bound 110 ms below, measured + 25 % above.
    assert!(ts > 0.110 && ts < 0.175, "settling {ts} s");
    // What is left of the slow mode 0.4 s after the step: 0.019 pu e^{-0.4 / 0.049} =
    // 5e-6 pu without the cross-coupling; measured 1.3e-5: bound 4x that.
    assert!(final_err < 5e-5, "{final_err}");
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
    let ctl = BessControl::default();
    let mut prv: [Pr; 2] = [ctl.voltage_pr(), ctl.voltage_pr()];
    let mut pri = [ctl.current_pr(), ctl.current_pr()];
    let t_step = 0.4;
    let mut pending = [0.0; 3];
    let mut trace = Vec::new();
    let mut k = 0u64;
    let mut vmax = 0.0f64;
    while p.sim.time() < 1.0 {
        if k & 1 == 0 {
            let t = p.sim.time();
            if ctl.computation_delay {
                p.sim
                    .component_mut::<AveragedInverter>(p.inv)
                    .unwrap()
                    .set_command(pending);
            }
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
            if !ctl.computation_delay {
                p.sim
                    .component_mut::<AveragedInverter>(p.inv)
                    .unwrap()
                    .set_command(pending);
            }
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
    // The voltage loop's resonant gain (krv = 1000 pu, 500 pu in the rotating frame) is
    // five times the current loop's: measured 16.2 ms, bound + 25 %.
    assert!(ts > 0.0 && ts < 0.020, "settling {ts} s");
    // Measured 6.8e-9 pu half a second after the step: bound 1e-7 (15x: the loops
    // leave only rounding there).
    assert!(final_err < 1e-7, "{final_err}");
}

/// Dual-sequence dq PI current control (paper scheme (b)) on Lf feeding unbalanced
/// resistors (1.0, 1.5, 0.8 pu): PI in the dq+ frame (angle theta) and in the dq- frame
/// (angle -theta), notch filters at 120 Hz on the four measured dq currents, gains
/// kp = kpi = 4 pu and ki = kri/2 = 100 pu (docs/DESIGN.md section 1: an ideal resonant term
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
        let ctl = BessControl {
            notch_q: q,
            ..BessControl::default()
        };
        let mut pis: Vec<Pi> = (0..4).map(|_| ctl.current_pi()).collect();
        let mut notches: Vec<Notch> = (0..4).map(|_| ctl.notch()).collect();
        let t_step = 0.3;
        let mut pending = [0.0; 3];
        let mut trace = Vec::new();
        let mut k = 0u64;
        while sim.time() < 1.0 {
            if k & 1 == 0 {
                let tn = sim.time();
                if ctl.computation_delay {
                    sim.component_mut::<AveragedInverter>(inv)
                        .unwrap()
                        .set_command(pending);
                }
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
                if !ctl.computation_delay {
                    sim.component_mut::<AveragedInverter>(inv)
                        .unwrap()
                        .set_command(pending);
                }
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
        // The same PI as the PR current loop's rotating-frame equivalent: the same slow
        // pole (110 ms to the band without the notches); the notch's phase lag adds little
        // up to Q = 2 (145 ms measured) and more at Q = 5 (169 ms). Bound: measured + 25 %.
        let measured = if q > 3.0 { 0.169 } else { 0.145 };
        assert!(
            ts > 0.110 && ts < 1.25 * measured,
            "Q = {q}: settling {ts} s"
        );
        // The slow mode 0.6 s after the step: 0.019 pu e^{-0.6 / 0.049} = 1e-7 pu; measured
        // 3-6e-7 (the notches' own transient): bound 2e-6.
        assert!(final_err < 2e-6, "Q = {q}: final error {final_err}");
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
