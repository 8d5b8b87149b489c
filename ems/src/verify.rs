//! Closed-loop verification of a day: the real-time scheduler ([`crate::real_time`])
//! dispatches each interval, the plant runs the interval, and every limit is checked on
//! what the plant measured.
//!
//! Each dispatch interval t:
//!
//! 1. the scheduler dispatches t from the **actual** interval-mean demand and PV and the
//!    SOC measured so far;
//! 2. the dispatch is applied to the plant: each shed group's member loads are scaled by
//!    `1 - shed fraction` (its breakers), and the PV plant gets an active-power set point
//!    (available minus curtailed; output = min(available, set point) at every step);
//! 3. at the dispatch step (the interval's boundary) an EMT window of `ems.emt_window_s`
//!    runs if an [`EmtWindow`] is given (the default [`PhasorOnly`] runs none);
//! 4. the plant steps through the interval in the phasor model every `ems.plant_step_s`
//!    with the actual profiles averaged over each step (exact means of the
//!    piecewise-linear samples, so the steps of an interval average to its interval
//!    mean); at every step it measures the PCC VUF (paper definition), the node voltage
//!    range over every feeder phase node, the BESS |S| per phase, the frequency (phasor:
//!    the set point, which the secondary control restores; EMT windows say otherwise),
//!    and the SOC, integrated from the plant's BESS power with the charge and discharge
//!    efficiencies;
//! 5. every limit exceeded at a step is a [`Violation`] with its time, kind, value, limit
//!    and cause: `vuf` (VUF above `ems.vuf_limit_pct`), `voltage` (a node outside
//!    `ems.v_min_pu..ems.v_max_pu`, ANSI C84.1 range A by default), `loading` (the inverter's
//!    current above its continuous limit once the short-time allowance is used up, or
//!    current-limited; an EMT window's |S| above the short-time rating), `soc` (outside the SOC limits), `frequency` (outside
//!    `ems.f_min_hz..ems.f_max_hz`);
//! 6. the scheduler observes the measurement ([`crate::real_time::Measured`]).
//!
//! Each interval starts the plant's power flow from its state solved before the day
//! (voltages and regulator taps; the regulators then act at every step as OpenDSS's
//! snapshot does), so an interval's results depend only on the dispatch state
//! ([`crate::real_time::RealTimeState`]) and the profiles; [`ClosedLoop::restore`]
//! continues a day exactly.

use crate::day_ahead::{self, DayAhead, DayAheadError, PlanningPlant};
use crate::groups::{self, GroupDemand, GroupError};
use crate::hardware::{Charge, Event, Hardware, HardwareSettings, HardwareState, StepIn};
use crate::profile::{self, ProfileError, ProfileKind, Resampled};
use crate::real_time::{Dispatch, Measured, RealTimeError, RealTimeState};
use crate::scenario::Scenario;
use crate::scheduler::{DispatchRequest, GroupLoad, Operator, Scheduler, SchedulerError};
use crate::variation::Variation;
use num_complex::Complex64;
use std::path::Path;
use std::time::Instant;

/// Errors of the closed loop; each names the interval and time or the file.
#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    /// An actual profile is unreadable or does not cover the window.
    #[error(transparent)]
    Profile(#[from] Box<ProfileError>),
    /// Groups do not fit the actual profile.
    #[error(transparent)]
    Groups(#[from] Box<GroupError>),
    /// The feeder, the plant or the day-ahead plan could not be built.
    #[error(transparent)]
    DayAhead(#[from] Box<DayAheadError>),
    /// The real-time scheduler failed.
    #[error(transparent)]
    RealTime(#[from] Box<RealTimeError>),
    /// The scheduler refused a request or failed.
    #[error("closed loop, interval {interval}: {source}")]
    Scheduler {
        /// Interval index.
        interval: usize,
        /// Cause.
        #[source]
        source: Box<SchedulerError>,
    },
    /// The plant failed at a step.
    #[error("closed loop, interval {interval}, step at {time}: plant: {message}")]
    Plant {
        /// Interval index.
        interval: usize,
        /// Step time (local ISO 8601).
        time: String,
        /// Cause.
        message: String,
    },
    /// The EMT window failed.
    #[error("closed loop, interval {interval}, EMT window at {time}: {message}")]
    Emt {
        /// Interval index.
        interval: usize,
        /// Window start (local ISO 8601).
        time: String,
        /// Cause.
        message: String,
    },
    /// Forecast and actual profiles that do not fit together.
    #[error("closed loop: {0}")]
    Input(String),
}

/// What a violation is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ViolationKind {
    /// PCC VUF above its limit.
    Vuf,
    /// A node voltage outside its range.
    Voltage,
    /// A BESS phase above its rating.
    Loading,
    /// SOC outside its limits.
    Soc,
    /// Frequency outside its band.
    Frequency,
}

impl ViolationKind {
    /// All kinds, in report order.
    pub const ALL: [ViolationKind; 5] = [
        ViolationKind::Vuf,
        ViolationKind::Voltage,
        ViolationKind::Loading,
        ViolationKind::Soc,
        ViolationKind::Frequency,
    ];

    /// Name as in reports.
    pub fn name(self) -> &'static str {
        match self {
            ViolationKind::Vuf => "vuf",
            ViolationKind::Voltage => "voltage",
            ViolationKind::Loading => "loading",
            ViolationKind::Soc => "soc",
            ViolationKind::Frequency => "frequency",
        }
    }
}

/// One limit exceeded at one plant step or EMT window.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Violation {
    /// When (step start, or the EMT window's start; local ISO 8601).
    pub time: String,
    /// Dispatch interval.
    pub interval: usize,
    /// Kind.
    pub kind: ViolationKind,
    /// Measured value (unit in `unit`).
    pub value: f64,
    /// The limit it exceeded.
    pub limit: f64,
    /// Unit of value and limit.
    pub unit: String,
    /// Where and why (node, phase, operating point; `EMT` for a transient).
    pub cause: String,
}

/// The plant at one step (means over the step).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    /// Step start (local ISO 8601).
    pub time: String,
    /// Demand of all groups, kW.
    pub demand_kw: f64,
    /// Demand served (not shed), kW.
    pub served_kw: f64,
    /// PV available, kW.
    pub pv_avail_kw: f64,
    /// PV output, kW.
    pub pv_kw: f64,
    /// BESS active power per phase at the PCC, kW (positive = discharging).
    pub p_kw: [f64; 3],
    /// BESS reactive power per phase, kvar.
    pub q_kvar: [f64; 3],
    /// Largest per-phase |S|, kVA.
    pub s_max_kva: f64,
    /// PUF of the BESS phase powers.
    pub puf: f64,
    /// PCC VUF, % (paper definition).
    pub vuf_pct: f64,
    /// PCC VUF, % (IEC |V2|/|V1|).
    pub vuf_iec_pct: f64,
    /// PCC phase voltage magnitudes, pu.
    pub v_pcc_pu: [f64; 3],
    /// Lowest feeder phase-node voltage, pu.
    pub v_min_pu: f64,
    /// Where (bus.node).
    pub v_min_node: String,
    /// Highest feeder phase-node voltage, pu.
    pub v_max_pu: f64,
    /// Where (bus.node).
    pub v_max_node: String,
    /// Frequency at the step's end, Hz (0 when dark).
    pub f_hz: f64,
    /// Lowest frequency in the step, Hz (a UFLS stage's threshold when one tripped).
    pub f_min_hz: f64,
    /// Highest frequency in the step, Hz.
    pub f_max_hz: f64,
    /// SOC at the step's end, %.
    pub soc_pct: f64,
    /// Demand the dispatch served that protection tripped (UFLS), kW.
    pub unplanned_shed_kw: f64,
    /// PV the dispatch allowed that frequency-watt or a PV trip took, kW.
    pub unplanned_curtail_kw: f64,
    /// Demand unserved because of a blackout, kW.
    pub blackout_kw: f64,
    /// Seconds of the step the island was dark.
    pub dark_s: f64,
    /// Largest inverter phase current, pu of the rated current.
    pub i_max_pu: f64,
    /// Lowest inverter EMF scale (1: not current-limited).
    pub emf_scale: f64,
    /// The inverter's short-time overload allowance left at the step's end, s.
    #[serde(default)]
    pub overload_left_s: f64,
}

/// What an EMT window measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EmtRecord {
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Lowest frequency, Hz.
    pub f_min_hz: f64,
    /// Highest frequency, Hz.
    pub f_max_hz: f64,
    /// Largest PCC VUF (cycle-by-cycle phasors), %.
    pub vuf_max_pct: f64,
    /// Lowest PCC phase voltage (cycle RMS), pu.
    pub v_pcc_min_pu: f64,
    /// Highest PCC phase voltage (cycle RMS), pu.
    pub v_pcc_max_pu: f64,
    /// Largest per-phase BESS |S| (cycle phasors), kVA.
    pub s_max_kva: f64,
    /// What ran (model name).
    pub model: String,
}

/// One dispatch interval of the closed loop.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IntervalRecord {
    /// Interval index.
    pub interval: usize,
    /// Interval start (local ISO 8601).
    pub time: String,
    /// The dispatch.
    pub dispatch: Dispatch,
    /// The plant steps.
    pub steps: Vec<StepRecord>,
    /// The EMT window at the dispatch step, if one ran.
    pub emt: Option<EmtRecord>,
    /// What the scheduler was told.
    pub measured: Measured,
    /// Limits exceeded.
    pub violations: Vec<Violation>,
    /// The scheduler's state after the interval (none from a remote scheduler).
    pub state: Option<RealTimeState>,
    /// The hardware's state after the interval (SOC, breakers, taps, allowance).
    pub hardware: HardwareState,
    /// Protective actions, limits reached and blackouts that started in the interval.
    pub events: Vec<Event>,
    /// Energy the interval charged to events that started before it.
    pub charges: Vec<Charge>,
    /// Wall time of the interval (dispatch, EMT, steps), s.
    pub wall_s: f64,
}

/// An EMT window request at a dispatch step: the phasor plant solved at the operating
/// point before the step, and the operating point after it.
pub struct EmtRequest<'a> {
    /// Interval index.
    pub interval: usize,
    /// Window start (local ISO 8601).
    pub time: &'a str,
    /// Window length, s.
    pub duration_s: f64,
    /// The plant, solved at the last step of the previous interval (the initial state).
    pub plant: &'a PlanningPlant,
    /// After the step: each feeder load's (index, W, var).
    pub loads_after: Vec<(usize, f64, f64)>,
    /// After the step: PV output, W.
    pub pv_after_w: f64,
}

/// A transient simulation of the dispatch step (plugged into the closed loop).
pub trait EmtWindow {
    /// Simulates the window; `None` when this implementation runs no EMT.
    fn run(&mut self, req: &EmtRequest<'_>) -> Result<Option<EmtRecord>, String>;
}

/// No EMT: the closed loop is phasor only (frequency at its set point).
#[derive(Debug, Default, Clone, Copy)]
pub struct PhasorOnly;

impl EmtWindow for PhasorOnly {
    fn run(&mut self, _req: &EmtRequest<'_>) -> Result<Option<EmtRecord>, String> {
        Ok(None)
    }
}

/// Limits and steps of the closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifySettings {
    /// Plant steps per dispatch interval.
    pub steps_per_interval: usize,
    /// Plant step, s.
    pub step_s: f64,
    /// EMT window, s (0 = none).
    pub emt_window_s: f64,
    /// VUF limit, %.
    pub vuf_limit_pct: f64,
    /// Node voltage range, pu.
    pub v_range_pu: (f64, f64),
    /// Frequency band, Hz.
    pub f_range_hz: (f64, f64),
    /// Frequency in the phasor steps (the secondary control's set point), Hz.
    pub f_nominal_hz: f64,
    /// SOC limits, %.
    pub soc_range_pct: (f64, f64),
    /// Per-phase rating, kVA.
    pub s_phase_kva: f64,
    /// The inverter's continuous current limit, pu of its rated current.
    pub i_continuous_pu: f64,
    /// Its short-time limit, pu (while the overload allowance lasts).
    pub i_short_time_pu: f64,
    /// Capacity, kWh.
    pub e_kwh: f64,
    /// Charging efficiency.
    pub eta_charge: f64,
    /// Discharging efficiency.
    pub eta_discharge: f64,
}

impl VerifySettings {
    /// The settings of a scenario.
    pub fn from_scenario(s: &Scenario) -> Self {
        let e = &s.ems;
        let b = &s.bess;
        Self {
            steps_per_interval: (e.interval_s / e.plant_step_s).round() as usize,
            step_s: e.plant_step_s,
            emt_window_s: e.emt_window_s,
            vuf_limit_pct: e.vuf_limit_pct,
            v_range_pu: (e.v_min_pu, e.v_max_pu),
            f_range_hz: (e.f_min_hz, e.f_max_hz),
            f_nominal_hz: b.f_setpoint_hz,
            soc_range_pct: (b.soc_min_pct, b.soc_max_pct),
            s_phase_kva: b.rating_kva / 3.0,
            i_continuous_pu: b.current_limit_pu,
            i_short_time_pu: b.overload_current_pu,
            e_kwh: b.energy_kwh,
            eta_charge: b.charge_efficiency,
            eta_discharge: b.discharge_efficiency,
        }
    }
}

/// The actual inputs of one plant step.
#[derive(Debug, Clone)]
struct StepInput {
    time: String,
    multipliers: Vec<f64>,
    /// Per group: demand (all phases), kW.
    group_kw: Vec<f64>,
    pv_avail_kw: f64,
}

impl StepInput {
    /// The hardware's view of this step under dispatch `d`.
    fn with<'a>(&'a self, step_s: f64, d: &'a Dispatch) -> StepIn<'a> {
        StepIn {
            time: &self.time,
            step_s,
            multipliers: &self.multipliers,
            group_kw: &self.group_kw,
            pv_avail_kw: self.pv_avail_kw,
            pv_setpoint_kw: d.pv_setpoint_kw,
            shed: &d.shed_fraction,
            v_setpoint_pu: d.v_setpoint_pu,
        }
    }
}

/// The actual day the plant runs on: per interval the scheduler's request (demand per
/// group, PV available), per plant step the plant's inputs.
#[derive(Debug, Clone)]
pub struct ActualDay {
    requests: Vec<DispatchRequest>,
    steps: Vec<StepInput>,
    times: Vec<String>,
    step_s: f64,
    steps_per_interval: usize,
}

impl ActualDay {
    /// Reads the actual load and PV profiles (per unit) over the scenario's window.
    pub fn read(s: &Scenario, actual_load: &Path, actual_pv: &Path) -> Result<Self, VerifyError> {
        let settings = VerifySettings::from_scenario(s);
        let feeder = crate::limits::islanded_feeder(s)
            .map_err(|e| Box::new(DayAheadError::from(Box::new(e))))?;
        let groups = day_ahead::groups_for(s, &feeder);
        let nominal_g = groups::nominal_per_phase(&feeder, &groups).map_err(Box::new)?;
        let nominal: Vec<[f64; 3]> = nominal_g.iter().map(|g| g.p_kw).collect();
        let dt = s.ems.interval_s;
        let dts = (dt, settings.step_s);
        let (load_i, load_s) = read(actual_load, ProfileKind::LoadPerUnit, s, dts)?;
        let (pv_i, pv_s) = read(actual_pv, ProfileKind::PvPerUnit, s, dts)?;
        let n = load_i.len();
        if pv_i.len() != n {
            return Err(VerifyError::Input(format!(
                "the actual load {} gives {n} intervals and the PV {} gives {}",
                load_i.file.display(),
                pv_i.file.display(),
                pv_i.len(),
            )));
        }
        let ns = settings.steps_per_interval;
        if load_s.len() < n * ns || pv_s.len() < n * ns {
            return Err(VerifyError::Input(format!(
                "{} steps of {} s needed, the actual profiles give {} and {}",
                n * ns,
                settings.step_s,
                load_s.len(),
                pv_s.len()
            )));
        }
        let pv_kva = s.pv.as_ref().map_or(0.0, |p| p.kva);
        let d_i = groups::demand_from_profile(&nominal_g, &load_i).map_err(Box::new)?;
        let pv_avail_i = pv_i.pv_available_kw(pv_kva).unwrap_or_else(|| vec![0.0; n]);
        let times: Vec<String> = (0..n).map(|t| iso(load_i.interval_start(t))).collect();
        let requests = (0..n)
            .map(|t| DispatchRequest {
                time: times[t].clone(),
                previous: None,
                groups: d_i
                    .iter()
                    .map(|g| GroupLoad {
                        name: g.group.name.clone(),
                        p_kw: g.p_kw[t],
                        q_kvar: g.q_kvar[t],
                    })
                    .collect(),
                load_per_phase: None,
                pv_avail_kw: pv_avail_i[t],
                regulator_taps: None,
            })
            .collect();
        let d_s = groups::demand_from_profile(&nominal_g, &load_s).map_err(Box::new)?;
        let pv_avail_s = pv_s
            .pv_available_kw(pv_kva)
            .unwrap_or_else(|| vec![0.0; pv_s.len()]);
        let steps: Vec<StepInput> = (0..n * ns)
            .map(|j| StepInput {
                time: iso(load_s.interval_start(j)),
                multipliers: multipliers(&d_s, &nominal, j),
                group_kw: d_s.iter().map(|g| g.p_kw[j].iter().sum()).collect(),
                pv_avail_kw: pv_avail_s[j],
            })
            .collect();
        Ok(Self {
            requests,
            steps,
            times,
            step_s: settings.step_s,
            steps_per_interval: ns,
        })
    }

    /// Intervals in the window.
    pub fn intervals(&self) -> usize {
        self.requests.len()
    }

    /// The scheduler's request of interval `t` (without the measurement before it and
    /// the taps, which the closed loop adds).
    pub fn request(&self, t: usize) -> &DispatchRequest {
        &self.requests[t]
    }

    /// The day's own within-interval variation (steps against interval means) at the
    /// scenario's quantile: what the real-time plans cover.
    pub fn variation(&self, s: &Scenario) -> Variation {
        let load_kw: Vec<f64> = self.steps.iter().map(|x| x.group_kw.iter().sum()).collect();
        let pv_kw: Vec<f64> = self.steps.iter().map(|x| x.pv_avail_kw).collect();
        Variation::of_steps(
            &load_kw,
            &pv_kw,
            self.steps_per_interval,
            self.step_s,
            s.ems.reserve_quantile,
            (s.bess.charge_efficiency, s.bess.discharge_efficiency),
        )
    }
}

/// The closed loop of a day (module doc), with the in-process scheduler ([`Operator`]) or
/// another [`Scheduler`] standing in for it.
pub struct ClosedLoop<S: Scheduler = Operator> {
    sched: S,
    /// The next interval to run.
    next: usize,
    /// The shed fractions and the PV set point in force (the last dispatch's).
    last_shed: Vec<f64>,
    last_pv_setpoint_kw: Option<f64>,
    plant: PlanningPlant,
    /// The plant as solved at construction (voltages, regulator taps): every interval
    /// starts from it, so that an interval depends on nothing the power flow carried.
    plant0: PlanningPlant,
    settings: VerifySettings,
    day: ActualDay,
    emt: Box<dyn EmtWindow>,
    hw: Hardware,
}

impl<S: Scheduler> std::fmt::Debug for ClosedLoop<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosedLoop")
            .field("intervals", &self.day.intervals())
            .field("next", &self.next)
            .finish()
    }
}

fn multipliers(demand: &[GroupDemand], nominal: &[[f64; 3]], t: usize) -> Vec<f64> {
    demand
        .iter()
        .zip(nominal)
        .map(|(d, n)| {
            let tot: f64 = n.iter().sum();
            if tot > 0.0 {
                d.p_kw[t].iter().sum::<f64>() / tot
            } else {
                0.0
            }
        })
        .collect()
}

/// A profile over the scenario's window at the dispatch interval and at the plant step
/// (the file read once).
fn read(
    path: &Path,
    kind: ProfileKind,
    s: &Scenario,
    (dt, step_s): (f64, f64),
) -> Result<(Resampled, Resampled), VerifyError> {
    let p = profile::read_profile(path, kind).map_err(Box::new)?;
    let w = day_ahead::window_for(s, &p).map_err(Box::new)?;
    Ok((
        p.resample(&w, dt).map_err(Box::new)?,
        p.resample(&w, step_s).map_err(Box::new)?,
    ))
}

fn iso(t: chrono::NaiveDateTime) -> String {
    t.format("%Y-%m-%dT%H:%M:%S").to_string()
}

impl ClosedLoop<Operator> {
    /// The closed loop of the day planned in `da` on the scenario's plant, driven by the
    /// actual load and PV profiles (per unit, on their own date's window), with the
    /// in-process scheduler covering the actual profiles' within-interval variation.
    pub fn new(
        s: &Scenario,
        da: DayAhead,
        actual_load: &Path,
        actual_pv: &Path,
        emt: Box<dyn EmtWindow>,
    ) -> Result<Self, VerifyError> {
        let day = ActualDay::read(s, actual_load, actual_pv)?;
        let n = da.problem.intervals();
        if day.intervals() != n {
            return Err(VerifyError::Input(format!(
                "the day-ahead plan has {n} intervals, the actual profiles {} ({} and {})",
                day.intervals(),
                actual_load.display(),
                actual_pv.display()
            )));
        }
        let variation = day.variation(s);
        let op = Operator::new(s, da, variation).map_err(|e| VerifyError::Scheduler {
            interval: 0,
            source: Box::new(e),
        })?;
        Self::with_scheduler(s, day, op, emt)
    }

    /// The in-process scheduler.
    pub fn operator(&self) -> &Operator {
        &self.sched
    }
}

impl<S: Scheduler> ClosedLoop<S> {
    /// The closed loop of the actual day `day` on the scenario's plant, dispatched by
    /// `sched`.
    pub fn with_scheduler(
        s: &Scenario,
        day: ActualDay,
        sched: S,
        emt: Box<dyn EmtWindow>,
    ) -> Result<Self, VerifyError> {
        let settings = VerifySettings::from_scenario(s);
        let feeder = crate::limits::islanded_feeder(s)
            .map_err(|e| Box::new(DayAheadError::from(Box::new(e))))?;
        let groups = day_ahead::groups_for(s, &feeder);
        let mut plant = PlanningPlant::new(s, &feeder, &groups).map_err(Box::new)?;
        plant.pf.solve().map_err(|e| VerifyError::Plant {
            interval: 0,
            time: String::new(),
            message: e.to_string(),
        })?;
        let plant0 = plant.clone();
        let hw_settings = HardwareSettings::new(s, &groups).map_err(VerifyError::Input)?;
        let soc0_kwh = s.bess.energy_kwh * s.bess.soc_initial_pct / 100.0;
        let hw = Hardware::new(hw_settings, soc0_kwh, &plant);
        Ok(Self {
            hw,
            sched,
            next: 0,
            last_shed: vec![0.0; groups.len()],
            last_pv_setpoint_kw: None,
            plant,
            plant0,
            settings,
            day,
            emt,
        })
    }

    /// Intervals in the window.
    pub fn intervals(&self) -> usize {
        self.day.intervals()
    }

    /// The next interval to run.
    pub fn next_interval(&self) -> usize {
        self.next
    }

    /// The settings.
    pub fn settings(&self) -> &VerifySettings {
        &self.settings
    }

    /// The scheduler.
    pub fn scheduler(&self) -> &S {
        &self.sched
    }

    /// Interval start times (local ISO 8601).
    pub fn times(&self) -> &[String] {
        &self.day.times
    }

    /// Continues from the state saved after an interval (the scheduler's and the
    /// hardware's).
    pub fn restore(
        &mut self,
        state: RealTimeState,
        hardware: HardwareState,
    ) -> Result<(), VerifyError> {
        self.next = state.next_interval;
        self.last_shed = state.holds.iter().map(|h| h.level).collect();
        self.last_pv_setpoint_kw = state.pv_setpoint_kw;
        self.sched
            .restore(state)
            .map_err(|e| VerifyError::Scheduler {
                interval: self.next,
                source: Box::new(e),
            })?;
        self.hw.state = hardware;
        Ok(())
    }

    /// The hardware (its settings and present state).
    pub fn hardware(&self) -> &Hardware {
        &self.hw
    }

    /// Applies an operating point to the plant's loads and PV (no solve).
    fn apply(&mut self, m: &[f64], shed: &[f64], pv_kw: f64) {
        for (g, mem) in self.plant.members.iter().enumerate() {
            let f = m[g] * (1.0 - shed[g]);
            for &(i, p, q) in mem {
                self.plant.pf.set_load_power(i, p * f, q * f);
            }
        }
        if let Some(pv) = self.plant.handles.pv {
            self.plant
                .pf
                .set_inverter_power(pv, Complex64::new(pv_kw * 1e3, 0.0));
        }
    }

    /// Runs the next interval: dispatch, EMT window, plant steps, checks.
    pub fn run_interval(&mut self) -> Result<IntervalRecord, VerifyError> {
        let wall = Instant::now();
        let t = self.next;
        let n = self.intervals();
        if t >= n {
            return Err(VerifyError::Input(format!(
                "the day is done ({n} intervals)"
            )));
        }
        let ns = self.settings.steps_per_interval;
        let time = self.day.times[t].clone();
        // The operating point in force before the dispatch step.
        let prev_shed: Vec<f64> = self.hw.effective_shed(&self.last_shed);
        let prev_setpoint = self.last_pv_setpoint_kw;
        let sched_err = |e| VerifyError::Scheduler {
            interval: t,
            source: Box::new(e),
        };
        let mut req = self.day.requests[t].clone();
        req.regulator_taps = Some(self.hw.state.taps.clone());
        let d = self.sched.dispatch(&req).map_err(sched_err)?;
        self.last_shed.clone_from(&d.shed_fraction);
        self.last_pv_setpoint_kw = Some(d.pv_setpoint_kw);
        let mut violations = Vec::new();
        let mut events: Vec<Event> = Vec::new();
        let mut energy: Vec<(usize, f64)> = Vec::new();
        // The dispatch: black start and reclosing where the dispatch restores margin.
        let plant_err = |time: &str, message: String| VerifyError::Plant {
            interval: t,
            time: time.to_string(),
            message,
        };
        {
            let first = self.day.steps[t * ns].with(self.settings.step_s, &d);
            self.hw
                .begin_interval(&mut self.plant, &self.plant0, t, &first, &mut events)
                .map_err(|m| plant_err(&time, m))?;
        }
        // EMT window at the dispatch step, from the previous operating point.
        let emt = if self.settings.emt_window_s > 0.0 && !self.hw.state.dark {
            let shed_after = self.hw.effective_shed(&d.shed_fraction);
            let r = self.run_emt(t, &time, &d, &shed_after, &prev_shed, prev_setpoint)?;
            // The steps start again from the interval's own plant state.
            self.plant.clone_from(&self.plant0);
            self.plant
                .pf
                .set_tap_positions(&self.hw.state.taps)
                .map_err(|e| plant_err(&time, e.to_string()))?;
            r
        } else {
            None
        };
        if let Some(e) = &emt {
            self.check_emt(t, &time, e, &mut violations);
        }
        // Plant steps.
        let mut steps = Vec::with_capacity(ns);
        let (mut soc_lo, mut soc_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for j in 0..ns {
            let inp = &self.day.steps[t * ns + j];
            let si = inp.with(self.settings.step_s, &d);
            let out = self
                .hw
                .step(&mut self.plant, t, &si, &mut events, &mut energy)
                .map_err(|m| plant_err(&inp.time, m))?;
            soc_lo = soc_lo.min(out.soc_pct);
            soc_hi = soc_hi.max(out.soc_pct);
            let dark = out.worst.is_none();
            let w = out.worst.clone();
            let rec = StepRecord {
                time: inp.time.clone(),
                demand_kw: inp.group_kw.iter().sum(),
                served_kw: out.served_kw,
                pv_avail_kw: inp.pv_avail_kw,
                pv_kw: out.pv_kw,
                p_kw: out.p_kw,
                q_kvar: out.q_kvar,
                s_max_kva: w.as_ref().map_or(0.0, |w| {
                    (0..3)
                        .map(|k| w.p_kw[k].hypot(w.q_kvar[k]))
                        .fold(0.0, f64::max)
                }),
                puf: w.as_ref().map_or(0.0, |w| w.puf),
                vuf_pct: w.as_ref().map_or(0.0, |w| w.vuf_pct),
                vuf_iec_pct: w.as_ref().map_or(0.0, |w| w.vuf_iec_pct),
                v_pcc_pu: w.as_ref().map_or([0.0; 3], |w| w.v_pcc_pu),
                v_min_pu: w.as_ref().map_or(0.0, |w| w.v_lo.1),
                v_min_node: w.as_ref().map_or(String::new(), |w| w.v_lo.0.clone()),
                v_max_pu: w.as_ref().map_or(0.0, |w| w.v_hi.1),
                v_max_node: w.as_ref().map_or(String::new(), |w| w.v_hi.0.clone()),
                f_hz: out.f_hz,
                f_min_hz: out.f_min_hz,
                f_max_hz: out.f_max_hz,
                soc_pct: out.soc_pct,
                unplanned_shed_kw: out.unplanned_shed_kw,
                unplanned_curtail_kw: out.unplanned_curtail_kw,
                blackout_kw: out.blackout_kw,
                dark_s: out.dark_s,
                i_max_pu: out.i_max_pu,
                emf_scale: out.emf_scale,
                overload_left_s: self.hw.state.overload.remaining_s,
            };
            if !dark {
                self.check_step(t, &rec, &mut violations);
            }
            steps.push(rec);
        }
        self.hw.end_interval(&self.plant);
        // Energy to this interval's events, and charges to earlier ones.
        let mut charges: Vec<Charge> = Vec::new();
        for (id, kwh) in energy {
            if let Some(e) = events.iter_mut().find(|e| e.id == id) {
                e.energy_kwh += kwh;
            } else if let Some(c) = charges.iter_mut().find(|c| c.event == id) {
                c.energy_kwh += kwh;
            } else {
                charges.push(Charge {
                    event: id,
                    energy_kwh: kwh,
                });
            }
        }
        let mean = |f: &dyn Fn(&StepRecord) -> f64| -> f64 {
            steps.iter().map(f).sum::<f64>() / steps.len() as f64
        };
        let last = steps.last().expect("at least one step");
        let mut vuf_max = steps.iter().map(|s| s.vuf_pct).fold(0.0, f64::max);
        let mut s_max = steps.iter().map(|s| s.s_max_kva).fold(0.0, f64::max);
        if let Some(e) = &emt {
            vuf_max = vuf_max.max(e.vuf_max_pct);
            s_max = s_max.max(e.s_max_kva);
        }
        let measured = Measured {
            soc_kwh: self.hw.state.soc_kwh,
            p_mean_kw: [0, 1, 2].map(|k| mean(&|s| s.p_kw[k])),
            q_mean_kvar: [0, 1, 2].map(|k| mean(&|s| s.q_kvar[k])),
            p_last_kw: last.p_kw,
            vuf_max_pct: vuf_max,
            s_max_kva: s_max,
            soc_min_pct: soc_lo,
            soc_max_pct: soc_hi,
        };
        self.sched.observe(&measured).map_err(sched_err)?;
        self.next += 1;
        Ok(IntervalRecord {
            interval: t,
            time,
            dispatch: d,
            steps,
            emt,
            measured,
            violations,
            state: self.sched.state().cloned(),
            hardware: self.hw.state.clone(),
            events,
            charges,
            wall_s: wall.elapsed().as_secs_f64(),
        })
    }

    fn run_emt(
        &mut self,
        t: usize,
        time: &str,
        d: &Dispatch,
        shed_after: &[f64],
        prev_shed: &[f64],
        prev_setpoint_kw: Option<f64>,
    ) -> Result<Option<EmtRecord>, VerifyError> {
        let ns = self.settings.steps_per_interval;
        // The operating point before the step: the previous interval's last step with
        // its dispatch (the first interval starts from its own first step, undispatched).
        let j_prev = (t * ns).saturating_sub(1);
        let sp = prev_setpoint_kw.unwrap_or(f64::INFINITY);
        let pv_prev = self.day.steps[j_prev].pv_avail_kw.min(sp).max(0.0);
        let m_prev = self.day.steps[j_prev].multipliers.clone();
        self.plant.clone_from(&self.plant0);
        self.plant
            .pf
            .set_tap_positions(&self.hw.state.taps)
            .map_err(|e| VerifyError::Emt {
                interval: t,
                time: time.to_string(),
                message: e.to_string(),
            })?;
        self.apply(&m_prev, prev_shed, pv_prev);
        self.plant.pf.solve().map_err(|e| VerifyError::Emt {
            interval: t,
            time: time.to_string(),
            message: e.to_string(),
        })?;
        let inp = &self.day.steps[t * ns];
        let loads_after = self
            .plant
            .members
            .iter()
            .enumerate()
            .flat_map(|(g, mem)| {
                let f = inp.multipliers[g] * (1.0 - shed_after[g]);
                mem.iter().map(move |&(i, p, q)| (i, p * f, q * f))
            })
            .collect();
        let pv_after_w = if self.hw.state.pv_wait_s > 0.0 {
            0.0
        } else {
            inp.pv_avail_kw.min(d.pv_setpoint_kw).max(0.0) * 1e3
        };
        let req = EmtRequest {
            interval: t,
            time,
            duration_s: self.settings.emt_window_s,
            plant: &self.plant,
            loads_after,
            pv_after_w,
        };
        self.emt.run(&req).map_err(|message| VerifyError::Emt {
            interval: t,
            time: time.to_string(),
            message,
        })
    }

    fn check_step(&self, t: usize, r: &StepRecord, out: &mut Vec<Violation>) {
        let s = &self.settings;
        let mut v = |kind, value: f64, limit: f64, unit: &str, cause: String| {
            out.push(Violation {
                time: r.time.clone(),
                interval: t,
                kind,
                value,
                limit,
                unit: unit.into(),
                cause,
            })
        };
        if r.vuf_pct > s.vuf_limit_pct {
            v(
                ViolationKind::Vuf,
                r.vuf_pct,
                s.vuf_limit_pct,
                "%",
                format!(
                    "PCC VUF at PUF {:.3}, BESS P {:.0}/{:.0}/{:.0} kW, Q {:.0}/{:.0}/{:.0} kvar",
                    r.puf, r.p_kw[0], r.p_kw[1], r.p_kw[2], r.q_kvar[0], r.q_kvar[1], r.q_kvar[2]
                ),
            );
        }
        if r.v_min_pu < s.v_range_pu.0 {
            v(
                ViolationKind::Voltage,
                r.v_min_pu,
                s.v_range_pu.0,
                "pu",
                format!("node {} below range", r.v_min_node),
            );
        }
        if r.v_max_pu > s.v_range_pu.1 {
            v(
                ViolationKind::Voltage,
                r.v_max_pu,
                s.v_range_pu.1,
                "pu",
                format!("node {} above range", r.v_max_node),
            );
        }
        // Loading: the inverter's current above its continuous limit is a violation only
        // beyond what its short-time overload allows (the allowance ran out, or the
        // current limit had to act); within the allowance it is an `overload` event.
        let beyond = r.i_max_pu > s.i_continuous_pu * (1.0 + 1e-9)
            && (r.overload_left_s <= 0.0 || r.emf_scale < 1.0 - 1e-9);
        if beyond {
            let k = (0..3)
                .max_by(|&a, &b| {
                    r.p_kw[a]
                        .hypot(r.q_kvar[a])
                        .total_cmp(&r.p_kw[b].hypot(r.q_kvar[b]))
                })
                .unwrap_or(0);
            let why = if r.emf_scale < 1.0 - 1e-9 {
                "current-limited"
            } else {
                "overload allowance used up"
            };
            v(
                ViolationKind::Loading,
                r.i_max_pu,
                s.i_continuous_pu,
                "pu",
                format!(
                    "inverter current {why}: BESS phase {} at {:.0} kW, {:.0} kvar",
                    ['a', 'b', 'c'][k],
                    r.p_kw[k],
                    r.q_kvar[k]
                ),
            );
        }
        if r.soc_pct < s.soc_range_pct.0 {
            v(
                ViolationKind::Soc,
                r.soc_pct,
                s.soc_range_pct.0,
                "%",
                "SOC below its minimum".into(),
            );
        }
        if r.soc_pct > s.soc_range_pct.1 {
            v(
                ViolationKind::Soc,
                r.soc_pct,
                s.soc_range_pct.1,
                "%",
                "SOC above its maximum".into(),
            );
        }
        if r.f_hz < s.f_range_hz.0 || r.f_hz > s.f_range_hz.1 {
            let lim = if r.f_hz < s.f_range_hz.0 {
                s.f_range_hz.0
            } else {
                s.f_range_hz.1
            };
            v(
                ViolationKind::Frequency,
                r.f_hz,
                lim,
                "Hz",
                "phasor step".into(),
            );
        }
    }

    fn check_emt(&self, t: usize, time: &str, e: &EmtRecord, out: &mut Vec<Violation>) {
        let s = &self.settings;
        let mut v = |kind, value: f64, limit: f64, unit: &str, what: &str| {
            out.push(Violation {
                time: time.to_string(),
                interval: t,
                kind,
                value,
                limit,
                unit: unit.into(),
                cause: format!("EMT window ({}, {} s): {what}", e.model, e.duration_s),
            })
        };
        if e.f_min_hz < s.f_range_hz.0 {
            v(
                ViolationKind::Frequency,
                e.f_min_hz,
                s.f_range_hz.0,
                "Hz",
                "frequency dip",
            );
        }
        if e.f_max_hz > s.f_range_hz.1 {
            v(
                ViolationKind::Frequency,
                e.f_max_hz,
                s.f_range_hz.1,
                "Hz",
                "frequency rise",
            );
        }
        if e.vuf_max_pct > s.vuf_limit_pct {
            v(
                ViolationKind::Vuf,
                e.vuf_max_pct,
                s.vuf_limit_pct,
                "%",
                "transient PCC VUF",
            );
        }
        if e.v_pcc_min_pu < s.v_range_pu.0 {
            v(
                ViolationKind::Voltage,
                e.v_pcc_min_pu,
                s.v_range_pu.0,
                "pu",
                "PCC voltage dip",
            );
        }
        if e.v_pcc_max_pu > s.v_range_pu.1 {
            v(
                ViolationKind::Voltage,
                e.v_pcc_max_pu,
                s.v_range_pu.1,
                "pu",
                "PCC overvoltage",
            );
        }
        // A window lasts well under the short-time allowance: its transient loading is a
        // violation above the short-time limit (at 1 pu voltage, kVA in proportion).
        if e.s_max_kva > s.s_phase_kva * s.i_short_time_pu {
            v(
                ViolationKind::Loading,
                e.s_max_kva,
                s.s_phase_kva * s.i_short_time_pu,
                "kVA",
                "BESS phase above its short-time rating",
            );
        }
    }
}

/// Lowest and highest voltage (bus.node, pu) over the nodes whose voltages count
/// ([`PlanningPlant::service_nodes`]: the load buses and the PCC).
pub(crate) fn node_extremes(p: &PlanningPlant) -> ((String, f64), (String, f64)) {
    let name = |i: usize| {
        let n = &p.pf.nodes()[i];
        format!("{}.{}", n.bus, n.node)
    };
    match p.service_extremes() {
        Some(((lo, v_lo), (hi, v_hi))) => ((name(lo), v_lo), (name(hi), v_hi)),
        None => (
            (String::new(), f64::INFINITY),
            (String::new(), f64::NEG_INFINITY),
        ),
    }
}
