//! EMT engine against closed-form circuit responses: R-L and R-L-C steps, R-L sinusoidal
//! steady state, energy balance, breaker interruption, and the ideal source's current.

#![allow(clippy::needless_range_loop)]

use crate::common;

use common::fundamental;
use num_complex::Complex64;
use plant::emt::elements::{
    Breaker, Capacitor, IdealVoltageSource, Inductor, Interruption, Resistor, RlBranch,
    TheveninSource, Waveform,
};
use plant::emt::{Circuit, Simulation};
use plant::linalg::RMat;
use std::f64::consts::PI;

const DT: f64 = 50e-6;

/// R-L switched onto a DC step at t = 0: i(t) = V/R (1 - e^{-t R/L}).
///
/// The trapezoidal rule's error on e^{-t/tau} is O((h/tau)^2) globally: the amplification
/// factor (1 - a)/(1 + a), a = h/(2 tau), differs from e^{-2a} by (2a)^3/12 per step, and
/// summed over the transient this gives a peak error of about (h/tau)^2 / 12 * e^{-1} of the
/// final value. The two backward-Euler half steps that start the step (critical damping
/// adjustment) add a first-order error of about (h/2)^2/(2 tau^2) per half step. For
/// tau = 1 ms and h = 50 us both are below 1e-3 of the final value (measured: printed), so
/// 0.1 % is a tolerance the method really meets, with margin.
#[test]
fn rl_step_response() {
    let (v, r, l) = (100.0, 10.0, 10e-3);
    let tau = l / r;
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    c.add(
        TheveninSource::new(
            "src",
            &[0],
            &[a],
            vec![Waveform::Step {
                value: v,
                t_on: 0.0,
            }],
            &[r],
            &[0.0],
        )
        .unwrap(),
    );
    let id = c.add(Inductor::new("l", a, 0, l).unwrap());
    let mut sim = Simulation::new(c, DT).unwrap();
    let mut worst = 0.0f64;
    while sim.time() < 10.0 * tau {
        sim.step().unwrap();
        let t = sim.time();
        let exact = v / r * (1.0 - (-t / tau).exp());
        let i = sim.component::<Inductor>(id).unwrap().current();
        worst = worst.max((i - exact).abs());
    }
    let rel = worst / (v / r);
    println!("R-L step: max error {:.3e} of the final current", rel);
    assert!(rel < 1e-3, "max error {rel:e} of final");
    assert_eq!(sim.damped_step_count(), 1);
}

/// Series R-L-C switched onto a DC step: underdamped, the capacitor voltage is
/// `V (1 - e^{-a t} (cos wd t + a/wd sin wd t))`, the current
/// `V/(wd L) e^{-a t} sin wd t`, with `a = R/2L`, `wd = sqrt(1/LC - a^2)`.
///
/// The trapezoidal rule keeps the amplitude of an undamped oscillation exactly but warps
/// its frequency: the discrete oscillation runs at `(2/h) atan(w h/2)`, a relative phase
/// lag of `(w h)^2/12` per radian. Over `w t` radians the error is about
/// `(w h)^2/12 * w t` of the peak: 2.1e-4 * 40 = 0.8 % after 40 ms at w h = 0.05. The
/// tolerance is that bound (plus the start-up term) at each instant.
#[test]
fn rlc_step_response() {
    let (v, r, l, cap) = (100.0, 2.0, 10e-3, 100e-6);
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    let b = c.node("b", 1);
    c.add(
        TheveninSource::new(
            "src",
            &[0],
            &[a],
            vec![Waveform::Step {
                value: v,
                t_on: 0.0,
            }],
            &[r],
            &[0.0],
        )
        .unwrap(),
    );
    let li = c.add(Inductor::new("l", a, b, l).unwrap());
    let ci = c.add(Capacitor::new("c", b, 0, cap).unwrap());
    let mut sim = Simulation::new(c, DT).unwrap();
    let al = r / (2.0 * l);
    let w0 = 1.0 / (l * cap).sqrt();
    let wd = (w0 * w0 - al * al).sqrt();
    let i_peak = v / (wd * l);
    let mut worst_i = 0.0f64;
    let mut worst_v = 0.0f64;
    let mut worst_ratio = 0.0f64;
    while sim.time() < 40e-3 {
        sim.step().unwrap();
        let t = sim.time();
        let e = (-al * t).exp();
        let vc = v * (1.0 - e * ((wd * t).cos() + al / wd * (wd * t).sin()));
        let il = v / (wd * l) * e * (wd * t).sin();
        let gi = sim.component::<Inductor>(li).unwrap().current();
        let gv = sim.component::<Capacitor>(ci).unwrap().voltage();
        let bound = (w0 * DT).powi(2) / 12.0 * (w0 * t) * 1.2 + 1e-3;
        worst_i = worst_i.max((gi - il).abs() / i_peak);
        worst_v = worst_v.max((gv - vc).abs() / v);
        worst_ratio = worst_ratio
            .max((gi - il).abs() / i_peak / bound)
            .max((gv - vc).abs() / v / bound);
    }
    println!(
        "R-L-C step: max current error {:.3e} of peak, voltage {:.3e} of V; worst error/bound {:.2}",
        worst_i, worst_v, worst_ratio
    );
    assert!(worst_ratio < 1.0, "error exceeds the trapezoidal bound");
    // Over the 40 ms the bound grows to about 1.3e-3 (measured 7.8e-4 on both).
    assert!(worst_i < 1.5e-3 && worst_v < 1.5e-3);
}

/// Sinusoidal steady state of a series R-L behind an ideal source, started from zero:
/// after the DC offset has decayed (20 time constants) the fundamental of the current
/// equals V/(R + j w L) within 0.1 % in magnitude and 0.1 degree in phase. The
/// trapezoidal inductor's impedance is `j (2/h) tan(w h/2) L`, 3e-5 off `j w L` at 60 Hz.
#[test]
fn rl_sinusoidal_steady_state() {
    let (vrms, r, l, f) = (120.0, 1.0, 10e-3, 60.0);
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    let b = c.node("b", 1);
    let e = Complex64::from_polar(vrms, 0.3);
    c.add(
        IdealVoltageSource::new(
            "v",
            &[a],
            vec![Waveform::Sinusoid {
                rms: e,
                frequency_hz: f,
            }],
        )
        .unwrap(),
    );
    c.add(Resistor::new("r", a, b, r).unwrap());
    let li = c.add(Inductor::new("l", b, 0, l).unwrap());
    let vs = c.n_components() - 3;
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.run_until(20.0 * l / r).unwrap();
    let (mut xs, mut ts, mut isrc) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..1000 {
        sim.step().unwrap();
        xs.push(sim.component::<Inductor>(li).unwrap().current());
        isrc.push(
            sim.component::<IdealVoltageSource>(plant::emt::ComponentId(vs))
                .unwrap()
                .currents()[0],
        );
        ts.push(sim.time());
    }
    let got = fundamental(&xs, &ts, f);
    let want = e / Complex64::new(r, 2.0 * PI * f * l);
    let mag = (got.norm() - want.norm()).abs() / want.norm();
    let ang = (got / want).arg().to_degrees().abs();
    println!("R-L steady state: |I| error {mag:.2e}, phase error {ang:.2e} deg");
    // The trapezoid's warping: X = w L becomes (2/h) tan(w h / 2) L, relative (w h)^2 / 12
    // = 3.0e-5 at 60 Hz and 50 us, so |I| moves by at most that (measured 2.8e-5) and its
    // angle by R X / |Z|^2 x 3e-5 rad <= 1.5e-5 rad = 8.6e-4 deg (measured 4.2e-4 deg).
    // Bounds 1e-4 and 2e-3 deg.
    assert!(mag < 1e-4 && ang < 2e-3, "{mag:e}, {ang:e} deg");
    // The ideal source's current (recovered from its replaced row) is the same current.
    let gs = fundamental(&isrc, &ts, f);
    assert!((gs - got).norm() / got.norm() < 1e-9, "{gs} vs {got}");
}

/// Energy balance over a cycle of a passive R-L-C network fed by a Thevenin source
/// (coupled R-L branch, shunt capacitors, resistor), from zero state. With `x̄` the
/// average of a quantity at the two ends of a step, the trapezoidal companions satisfy
/// exactly `L (i1^2 - i0^2)/2 = h (v̄ ī - R ī^2)` and `C (v1^2 - v0^2)/2 = h v̄ ī`, and
/// KCL holds at both ends, so over any interval
/// `sum h ē ī (source EMF) = sum h R ī^2 (every resistance) + ΔE_stored` to rounding.
/// The test demands 1e-6 relative (a sign or history error shows up at O(1)); a plain
/// trapezoidal quadrature of e(t) i(t) agrees only to O((w h)^2) and is checked to 1e-3.
#[test]
fn energy_balance_over_a_cycle() {
    let f = 60.0;
    let mut c = Circuit::new();
    let a = [c.node("a", 1), c.node("a", 2)];
    let b = [c.node("b", 1), c.node("b", 2)];
    let waves = vec![
        Waveform::Sinusoid {
            rms: Complex64::new(230.0, 0.0),
            frequency_hz: f,
        },
        Waveform::Sinusoid {
            rms: Complex64::from_polar(200.0, -2.0),
            frequency_hz: f,
        },
    ];
    let rs = [0.5, 0.7];
    let src =
        c.add(TheveninSource::new("src", &[0, 0], &a, waves.clone(), &rs, &[1e-3, 2e-3]).unwrap());
    let rm = RMat::from_rows(&[vec![2.0, 0.3], vec![0.3, 1.5]]).unwrap();
    let lm = RMat::from_rows(&[vec![5e-3, 1e-3], vec![1e-3, 4e-3]]).unwrap();
    let br = c.add(RlBranch::new("ab", &a, &b, &rm, &lm).unwrap());
    c.add(Capacitor::new("ca", a[0], a[1], 50e-6).unwrap());
    c.add(Capacitor::new("cb", b[0], 0, 200e-6).unwrap());
    c.add(Capacitor::new("cb2", b[1], 0, 100e-6).unwrap());
    let rl = [10.0, 7.0];
    c.add(Resistor::new("rb1", b[0], 0, rl[0]).unwrap());
    c.add(Resistor::new("rb2", b[1], b[0], rl[1]).unwrap());
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.run_until(0.0337).unwrap();
    let e0 = sim.stored_energy();
    let snap = |sim: &Simulation| {
        let is = sim
            .component::<TheveninSource>(src)
            .unwrap()
            .currents()
            .to_vec();
        let ib = sim.component::<RlBranch>(br).unwrap().currents().to_vec();
        let t = sim.time();
        let e: Vec<f64> = waves.iter().map(|w| w.value(t)).collect();
        (e, is, ib, sim.voltages().to_vec())
    };
    let mut prev = snap(&sim);
    let (mut e_src, mut e_quad, mut losses) = (0.0, 0.0, 0.0);
    let n = 1000; // three cycles
    for _ in 0..n {
        sim.step().unwrap();
        let now = snap(&sim);
        let avg = |x: &[f64], y: &[f64], k: usize| 0.5 * (x[k] + y[k]);
        for k in 0..2 {
            let eb = avg(&prev.0, &now.0, k);
            let ib = avg(&prev.1, &now.1, k);
            e_src += DT * eb * ib;
            e_quad += DT * 0.5 * (prev.0[k] * prev.1[k] + now.0[k] * now.1[k]);
            losses += DT * rs[k] * ib * ib;
        }
        let i0 = avg(&prev.2, &now.2, 0);
        let i1 = avg(&prev.2, &now.2, 1);
        losses += DT
            * (i0 * (rm.get(0, 0) * i0 + rm.get(0, 1) * i1)
                + i1 * (rm.get(1, 0) * i0 + rm.get(1, 1) * i1));
        let vb0 = avg(&prev.3, &now.3, b[0]);
        let vb1 = avg(&prev.3, &now.3, b[1]);
        losses += DT * (vb0 * vb0 / rl[0] + (vb1 - vb0) * (vb1 - vb0) / rl[1]);
        prev = now;
    }
    let de = sim.stored_energy() - e0;
    let imbalance = (e_src - losses - de) / e_src;
    println!(
        "energy over 3 cycles: source {e_src:.6} J, losses {losses:.6} J, stored change {de:.3e} J, imbalance {imbalance:.2e}; plain quadrature differs by {:.2e}",
        (e_quad - e_src) / e_src
    );
    // The trapezoidal companion models conserve energy exactly in exact arithmetic; over
    // ~1000 steps the rounding is n eps ~ 2e-13 (measured 3.5e-14): bound 1e-11.
    assert!(imbalance.abs() < 1e-11, "{imbalance:e}");
    // The plain quadrature of v i differs by its own O(h^2) error (measured 8.9e-5).
    assert!(((e_quad - e_src) / e_src).abs() < 3e-4);
    assert!(de.abs() > 0.0);
}

/// A breaker interrupting an R-L load fed at 60 Hz at its current zero: the command comes
/// at t = 0.1 s, the pole opens within half a cycle plus a step, the current is then below
/// 1e-6 of its peak (the open resistance's leakage) and nothing is NaN. Reclosing brings
/// the steady state back.
#[test]
fn breaker_interrupts_inductive_current_at_zero() {
    let (f, vrms, r, l) = (60.0, 240.0, 2.0, 20e-3);
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    let b = c.node("b", 1);
    let m = c.node("m", 1);
    c.add(
        TheveninSource::new(
            "src",
            &[0],
            &[a],
            vec![Waveform::Sinusoid {
                rms: Complex64::new(vrms, 0.0),
                frequency_hz: f,
            }],
            &[0.01],
            &[0.0],
        )
        .unwrap(),
    );
    let bk = c.add(Breaker::new("bk", &[a], &[b], true, Interruption::CurrentZero).unwrap());
    c.add(Resistor::new("r", b, m, r).unwrap());
    let li = c.add(Inductor::new("l", m, 0, l).unwrap());
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.run_until(0.1).unwrap();
    sim.component_mut::<Breaker>(bk).unwrap().command(false);
    let i_peak = vrms * 2f64.sqrt() / Complex64::new(r, 2.0 * PI * f * l).norm();
    let t_cmd = sim.time();
    let mut t_open = None;
    let mut worst_after = 0.0f64;
    while sim.time() < 0.2 {
        sim.step().unwrap();
        let open = !sim.component::<Breaker>(bk).unwrap().closed()[0];
        if open && t_open.is_none() {
            t_open = Some(sim.time());
        }
        if let Some(to) = t_open {
            if sim.time() > to + 2.0 * DT {
                let i = sim.component::<Inductor>(li).unwrap().current();
                worst_after = worst_after.max(i.abs() / i_peak);
            }
        }
        assert!(sim.voltages().iter().all(|v| v.is_finite()));
    }
    let t_open = t_open.expect("the breaker opened");
    println!(
        "breaker: opened {:.2} ms after the command, residual current {:.2e} of peak",
        (t_open - t_cmd) * 1e3,
        worst_after
    );
    assert!(t_open - t_cmd <= 0.5 / f + 2.0 * DT);
    assert!(worst_after < 1e-6);
    // Reclose: back to the steady-state amplitude after the transient.
    sim.component_mut::<Breaker>(bk).unwrap().command(true);
    sim.run_until(0.5).unwrap();
    let mut peak = 0.0f64;
    for _ in 0..400 {
        sim.step().unwrap();
        peak = peak.max(sim.component::<Inductor>(li).unwrap().current().abs());
    }
    assert!((peak - i_peak).abs() / i_peak < 2e-3, "{peak} vs {i_peak}");
    assert_eq!(sim.damped_step_count(), 2);
}

/// Chopping a DC inductor current (immediate interruption): the critical damping
/// adjustment brings the inductor current to zero at once (down to the open resistance's
/// leakage, 100 V / 1 Gohm) instead of leaving the trapezoidal rule's +-i0 chatter; the
/// L di/dt spike happens inside the damped half steps and nothing is NaN.
#[test]
fn breaker_chops_dc_inductor_current_without_chatter() {
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    let b = c.node("b", 1);
    c.add(
        TheveninSource::new(
            "src",
            &[0],
            &[a],
            vec![Waveform::Constant(100.0)],
            &[1.0],
            &[0.0],
        )
        .unwrap(),
    );
    let bk = c.add(Breaker::new("bk", &[a], &[b], true, Interruption::Immediate).unwrap());
    let li = c.add(Inductor::new("l", b, 0, 1e-3).unwrap());
    let mut sim = Simulation::new(c, DT).unwrap();
    sim.run_until(0.05).unwrap();
    let i0 = sim.component::<Inductor>(li).unwrap().current();
    assert!((i0 - 100.0).abs() < 1e-2, "{i0}");
    sim.component_mut::<Breaker>(bk).unwrap().command(false);
    let mut worst = 0.0f64;
    let mut vmax = 0.0f64;
    for k in 0..200 {
        sim.step().unwrap();
        let i = sim.component::<Inductor>(li).unwrap().current();
        vmax = vmax.max(sim.voltage(b).abs());
        if k >= 1 {
            worst = worst.max(i.abs());
        }
    }
    println!("chopping: residual inductor current {worst:.2e} A of {i0:.1} A, spike {vmax:.3e} V");
    assert!(worst < 1e-6 * i0);
    assert!(vmax.is_finite());
}

/// Errors name what is wrong: a node reached only by a current source is singular and
/// named; a negative resistance names its component.
#[test]
fn errors_name_the_node_and_the_component() {
    use plant::emt::elements::CurrentSource;
    use plant::emt::EmtError;
    let mut c = Circuit::new();
    let a = c.node("a", 1);
    let f = c.node("float", 2);
    c.add(Resistor::new("r", a, 0, 1.0).unwrap());
    c.add(CurrentSource::controlled("i", &[0], &[f]).unwrap());
    match Simulation::new(c, DT) {
        Err(EmtError::Singular { node }) => assert_eq!(node, "float.2"),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a floating node was accepted"),
    }
    match Resistor::new("load7", 1, 0, -2.0) {
        Err(e) => assert!(e.to_string().starts_with("load7: "), "{e}"),
        Ok(_) => panic!("negative resistance accepted"),
    }
}
