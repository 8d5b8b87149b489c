//! The paper's control-comparison test (its Fig. 4): the BESS phase currents step at
//! `t_step` from one unbalanced pattern to another, made by stepping the loads and the PV
//! at the PCC, and the PCC voltages are recorded as RMS and sequence quantities over a
//! sliding cycle.
//!
//! # Operating points
//!
//! A pattern is given as signed BESS phase currents `i_k` in pu of the rated phase
//! current `I_b = (S/3) / V_b` at the PCC (`V_b` the PCC phase base): the in-phase
//! current `P_k / (|V_k| I_b)` of the phasor solution, negative when the BESS absorbs on
//! that phase (the paper's "(0.1, 0.6, 0.3) pu ... -0.4 pu: absorbing"). With the
//! grounding transformer carrying part of the loads' zero sequence, the BESS phase
//! currents are not the loads', so [`realise_currents`] iterates: the PCC loads (one
//! constant-power load per phase) are corrected by the current error until the phasor
//! solution's BESS currents match to 1e-6 pu, and when a load would go negative the PV
//! (balanced) takes the difference. [`step_to`] does the same from a solved point by
//! changing the PCC loads and the PV only: the step the EMT then applies. Its solutions
//! keep the regulators' taps where the first solution put them (no control action), as
//! the EMT has them (fixed taps).
//!
//! # Metrics ([`StepMetrics`])
//!
//! From the sliding-cycle PCC phasors ([`super::meter`], the window one cycle of the
//! BESS's droop frequency, the island's), after the step at `t_step`:
//!
//! - `v2_overshoot_pct = (max V2 - V2_final) / V2_final x 100` (0 if V2 never exceeds
//!   its final value), `V2_final` the mean of the last 100 ms of the run;
//! - `v2_settling_ms`: the last time after the step at which `|V2 - V2_final|` exceeds
//!   2 % of `V2_final`;
//! - `vpcc_rms_max_pu`: the largest phase RMS (fundamental, sliding cycle) after the
//!   step, pu of the PCC phase base;
//! - `vpcc_settling_ms`: the last time after the step at which some phase RMS is more
//!   than [`RunConfig::vpcc_band_pu`] (default 0.005 pu) from its final value;
//! - `steps`, `wall_s` and `realtime_factor` (simulated over wall time).

use super::bess::BessEmtPlant;
use super::meter::CycleMeter;
use super::EmtError;
use crate::bess::{self, PccState};
use crate::sequence::fortescue;
use crate::unbalance::{PlantCase, UnbalanceError};
use num_complex::Complex64;
use std::time::Instant;

/// The paper's pattern before the step, pu of the rated phase current.
pub const PAPER_BEFORE_PU: [f64; 3] = [0.1, 0.6, 0.3];
/// The paper's pattern after the step (negative: the BESS absorbs).
pub const PAPER_AFTER_PU: [f64; 3] = [-0.4, 0.2, -0.1];

/// Rated phase current of the BESS at the PCC, A, and the PCC phase base, V.
pub fn current_base(case: &PlantCase, state: &PccState) -> (f64, f64) {
    let vb = state.v_seq.positive.norm() / state.v1_pu;
    (case.s_phase_va() / vb, vb)
}

/// Signed in-phase BESS currents `P_k / (|V_k| I_b)`, pu.
pub fn in_phase_currents_pu(case: &PlantCase, state: &PccState) -> [f64; 3] {
    let (ib, _) = current_base(case, state);
    [0, 1, 2].map(|k| state.p_w[k] / (state.v_pcc_v[k].norm() * ib))
}

/// Corrects the PCC loads and the PV of an already solved `case` until the BESS's
/// in-phase currents are `target_pu` (see the module docs); loads at power factor `pf`.
pub fn step_to(
    case: &mut PlantCase,
    target_pu: [f64; 3],
    pf: f64,
) -> Result<PccState, UnbalanceError> {
    let tan = (1.0 - pf * pf).max(0.0).sqrt() / pf;
    let mut state = bess::measure(&case.pf, &case.handles)?;
    for _ in 0..50 {
        let got = in_phase_currents_pu(case, &state);
        let (ib, _) = current_base(case, &state);
        let err: Vec<f64> = (0..3).map(|k| target_pu[k] - got[k]).collect();
        if err.iter().all(|e| e.abs() < 1e-6) {
            break;
        }
        let mut loads: Vec<f64> = (0..3)
            .map(|k| {
                let l = &case.pf.network().loads[case.pcc_loads[k]];
                l.p_w + err[k] * state.v_pcc_v[k].norm() * ib
            })
            .collect();
        let low = loads.iter().cloned().fold(f64::INFINITY, f64::min);
        if low < 0.0 {
            let pv = case.handles.pv.ok_or_else(|| UnbalanceError::Solve {
                case: format!("BESS currents {target_pu:?} pu need a PV plant to absorb"),
                source: crate::phasor::PhasorError::NoSource,
            })?;
            loads.iter_mut().for_each(|l| *l -= low);
            let s = case.pf.network().inverters[pv].p_w;
            case.pf
                .set_inverter_power(pv, Complex64::new(s - 3.0 * low, 0.0));
        }
        for k in 0..3 {
            case.pf
                .set_load_power(case.pcc_loads[k], loads[k], loads[k] * tan);
        }
        case.pf
            .solve_power_flow()
            .map_err(|source| UnbalanceError::Solve {
                case: format!("BESS currents {target_pu:?} pu"),
                source,
            })?;
        state = bess::measure(&case.pf, &case.handles)?;
    }
    Ok(state)
}

/// Sets loads and PV so that the BESS delivers the in-phase currents `target_pu`:
/// [`PlantCase::solve_point`] with the currents as powers, then [`step_to`].
pub fn realise_currents(
    case: &mut PlantCase,
    target_pu: [f64; 3],
    pf: f64,
) -> Result<PccState, UnbalanceError> {
    case.solve_point(target_pu, pf)?;
    step_to(case, target_pu, pf)
}

/// The set points and breaker operations that take the EMT plant from one operating
/// point to another.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadStep {
    /// (load index in the network, W, var) after the step.
    pub loads: Vec<(usize, f64, f64)>,
    /// PV output after the step, VA (if the plant has a PV).
    pub pv: Option<Complex64>,
    /// Loads whose breakers open (each pole at its next current zero), network names.
    pub open_loads: Vec<String>,
    /// The PV's breaker opens.
    pub open_pv: bool,
}

impl LoadStep {
    /// The PCC loads and PV of `after` (solved by [`step_to`] from the same plant).
    pub fn from_case(after: &PlantCase) -> Self {
        let net = after.pf.network();
        Self {
            loads: after
                .pcc_loads
                .iter()
                .map(|&i| (i, net.loads[i].p_w, net.loads[i].q_var))
                .collect(),
            pv: after
                .handles
                .pv
                .map(|i| Complex64::new(net.inverters[i].p_w, net.inverters[i].q_var)),
            ..Self::default()
        }
    }

    /// Breaker operations only: the loads `open_loads` (network names) and, with
    /// `open_pv`, the PV are disconnected.
    pub fn trip(open_loads: Vec<String>, open_pv: bool) -> Self {
        Self {
            open_loads,
            open_pv,
            ..Self::default()
        }
    }

    /// The phasor solution the trip settles on: `case` with the tripped loads (and the
    /// PV) out of service, solved with its regulators' taps held.
    pub fn tripped_case(&self, case: &PlantCase) -> Result<(PlantCase, PccState), EmtError> {
        let mut after = case.clone();
        let net = after.pf.network();
        let off = self
            .open_loads
            .iter()
            .map(|name| {
                net.load_index(name)
                    .ok_or_else(|| EmtError::bad(name, "no such load in service"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        for i in off {
            after.pf.set_load_power(i, 0.0, 0.0);
        }
        if self.open_pv {
            let pv = after
                .handles
                .pv
                .ok_or_else(|| EmtError::bad(crate::bess::names::PV, "the plant has no PV"))?;
            after.pf.set_inverter_power(pv, Complex64::new(0.0, 0.0));
        }
        after
            .pf
            .solve_power_flow()
            .map_err(|e| EmtError::bad("trip", format!("phasor solution after it: {e}")))?;
        let state = bess::measure(&after.pf, &after.handles)
            .map_err(|e| EmtError::bad("trip", e.to_string()))?;
        Ok((after, state))
    }

    /// Applies the set points to the EMT plant (they act from the next step, through the
    /// loads' and the PV's time constants).
    pub fn apply(&self, emt: &mut BessEmtPlant) -> Result<(), EmtError> {
        for &(i, p, q) in &self.loads {
            emt.set_load_power(i, p, q)?;
        }
        if let Some(s) = self.pv {
            emt.set_pv_power(s)?;
        }
        if !self.open_loads.is_empty() {
            emt.open_loads(&self.open_loads)?;
        }
        if self.open_pv {
            emt.open_pv()?;
        }
        Ok(())
    }
}

/// What to run and record.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Simulated time, s (from the start of the simulation).
    pub duration_s: f64,
    /// Time of the step, s.
    pub t_step_s: f64,
    /// Record every `decimate`-th EMT step.
    pub decimate: usize,
    /// PCC phase voltage base, V.
    pub v_base_v: f64,
    /// BESS rated phase current (RMS), A.
    pub i_base_a: f64,
    /// Band of the PCC voltage settling time, pu.
    pub vpcc_band_pu: f64,
}

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// PCC phase-to-ground voltages, V.
    pub v_pcc: [f64; 3],
    /// BESS phase currents into the PCC, A.
    pub i_bess: [f64; 3],
    /// PCC phase RMS (fundamental, sliding cycle), pu.
    pub v_rms_pu: [f64; 3],
    /// BESS phase current RMS (fundamental, sliding cycle), pu of the rated current.
    pub i_rms_pu: [f64; 3],
    /// Positive-, negative-, zero-sequence PCC voltage, pu.
    pub v1_pu: f64,
    /// Negative sequence, pu.
    pub v2_pu: f64,
    /// Zero sequence, pu.
    pub v0_pu: f64,
    /// VUF (paper), %.
    pub vuf_pct: f64,
    /// BESS droop frequency, Hz.
    pub f_hz: f64,
}

/// Metrics of one run (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepMetrics {
    /// V2 before the step (mean of the last 100 ms), pu.
    pub v2_initial_pu: f64,
    /// V2 at the end (mean of the last 100 ms), pu.
    pub v2_final_pu: f64,
    /// Largest V2 after the step, pu.
    pub v2_peak_pu: f64,
    /// Overshoot of V2 over its final value, %.
    pub v2_overshoot_pct: f64,
    /// Settling of V2 to within 2 % of its final value, ms after the step.
    pub v2_settling_ms: f64,
    /// Largest phase RMS after the step, pu.
    pub vpcc_rms_max_pu: f64,
    /// Smallest phase RMS after the step, pu.
    pub vpcc_rms_min_pu: f64,
    /// Settling of every phase RMS to within the band of its final value, ms.
    pub vpcc_settling_ms: f64,
    /// The band, pu.
    pub vpcc_band_pu: f64,
    /// Final V1, V2, V0 (pu) and VUF (%), means of the last 100 ms.
    pub final_seq: [f64; 4],
    /// The same before the step.
    pub initial_seq: [f64; 4],
    /// EMT steps taken.
    pub steps: u64,
    /// Wall time of the stepping, s.
    pub wall_s: f64,
    /// Simulated time over wall time.
    pub realtime_factor: f64,
}

/// Runs `emt` (already at its starting state) to `cfg.duration_s`, applying `step` at
/// `cfg.t_step_s`; records every `cfg.decimate`-th step and computes the metrics.
/// `progress` is called about every 10 % of the run with the simulated time.
pub fn run(
    emt: &mut BessEmtPlant,
    step: &LoadStep,
    cfg: &RunConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<(Vec<Sample>, StepMetrics), EmtError> {
    if !(cfg.duration_s > cfg.t_step_s && cfg.t_step_s > 0.0 && cfg.decimate > 0) {
        return Err(EmtError::bad(
            "load step",
            "need 0 < t_step < duration and decimate > 0",
        ));
    }
    let f0 = emt.bess().control().f0_hz;
    let dt = emt.sim.dt();
    let mut mv = CycleMeter::new(3, f0, dt);
    let mut mi = CycleMeter::new(3, f0, dt);
    let mut out = Vec::new();
    let mut stepped = false;
    let t_start = emt.sim.time();
    let s0 = emt.sim.steps();
    let wall = Instant::now();
    let mut next_report = t_start;
    let report_every = 0.1 * (cfg.duration_s - t_start);
    let mut k = 0usize;
    while emt.sim.time() < cfg.duration_s - 0.5 * dt {
        if !stepped && emt.sim.time() >= cfg.t_step_s - 0.5 * dt {
            step.apply(emt)?;
            stepped = true;
        }
        emt.step()?;
        let t = emt.sim.time();
        let v = emt.pcc_voltages();
        let i = emt.bess_currents();
        mv.push(t, &v);
        mi.push(t, &i);
        k += 1;
        if k >= cfg.decimate {
            k = 0;
        }
        if k == 0 && mv.ready() && mi.ready() {
            let vb = cfg.v_base_v;
            let f = emt.bess().last_sample().omega / (2.0 * std::f64::consts::PI);
            mv.set_frequency(f);
            mi.set_frequency(f);
            let mut vp = [Complex64::new(0.0, 0.0); 3];
            let mut ip = [Complex64::new(0.0, 0.0); 3];
            mv.phasors(&mut vp);
            mi.phasors(&mut ip);
            let sv = fortescue(vp);
            let (v1, v2, v0) = (
                sv.positive.norm() / vb,
                sv.negative.norm() / vb,
                sv.zero.norm() / vb,
            );
            out.push(Sample {
                t,
                v_pcc: v,
                i_bess: i,
                v_rms_pu: vp.map(|x| x.norm() / vb),
                i_rms_pu: ip.map(|x| x.norm() / cfg.i_base_a),
                v1_pu: v1,
                v2_pu: v2,
                v0_pu: v0,
                vuf_pct: 100.0 * (v2 * v2 + v0 * v0).sqrt() / v1,
                f_hz: f,
            });
        }
        if t >= next_report {
            progress(t);
            next_report += report_every;
        }
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let steps = emt.sim.steps() - s0;
    let sim_s = emt.sim.time() - t_start;
    let m = metrics(&out, cfg, steps, wall_s, sim_s);
    Ok((out, m))
}

fn mean_over(samples: &[Sample], from: f64, to: f64, f: impl Fn(&Sample) -> f64) -> f64 {
    let xs: Vec<f64> = samples
        .iter()
        .filter(|s| s.t > from && s.t <= to)
        .map(f)
        .collect();
    xs.iter().sum::<f64>() / xs.len().max(1) as f64
}

fn metrics(s: &[Sample], cfg: &RunConfig, steps: u64, wall_s: f64, sim_s: f64) -> StepMetrics {
    let ts = cfg.t_step_s;
    let end = cfg.duration_s;
    let win = 0.1f64.min(0.5 * (end - ts)).min(0.5 * ts);
    let seq = |from: f64, to: f64| {
        [
            mean_over(s, from, to, |x| x.v1_pu),
            mean_over(s, from, to, |x| x.v2_pu),
            mean_over(s, from, to, |x| x.v0_pu),
            mean_over(s, from, to, |x| x.vuf_pct),
        ]
    };
    let initial_seq = seq(ts - win, ts);
    let final_seq = seq(end - win, end);
    let v2f = final_seq[1];
    let after: Vec<&Sample> = s.iter().filter(|x| x.t > ts).collect();
    let v2_peak = after.iter().map(|x| x.v2_pu).fold(0.0, f64::max);
    let v2_settle = after
        .iter()
        .filter(|x| (x.v2_pu - v2f).abs() > 0.02 * v2f)
        .map(|x| x.t - ts)
        .fold(0.0, f64::max);
    let vfin: [f64; 3] = [0, 1, 2].map(|p| mean_over(s, end - win, end, |x| x.v_rms_pu[p]));
    let vmax = after
        .iter()
        .flat_map(|x| x.v_rms_pu)
        .fold(f64::NEG_INFINITY, f64::max);
    let vmin = after
        .iter()
        .flat_map(|x| x.v_rms_pu)
        .fold(f64::INFINITY, f64::min);
    let vsettle = after
        .iter()
        .filter(|x| (0..3).any(|p| (x.v_rms_pu[p] - vfin[p]).abs() > cfg.vpcc_band_pu))
        .map(|x| x.t - ts)
        .fold(0.0, f64::max);
    StepMetrics {
        v2_initial_pu: initial_seq[1],
        v2_final_pu: v2f,
        v2_peak_pu: v2_peak,
        v2_overshoot_pct: (100.0 * (v2_peak - v2f) / v2f).max(0.0),
        v2_settling_ms: 1e3 * v2_settle,
        vpcc_rms_max_pu: vmax,
        vpcc_rms_min_pu: vmin,
        vpcc_settling_ms: 1e3 * vsettle,
        vpcc_band_pu: cfg.vpcc_band_pu,
        final_seq,
        initial_seq,
        steps,
        wall_s,
        realtime_factor: if wall_s > 0.0 {
            sim_s / wall_s
        } else {
            f64::INFINITY
        },
    }
}
