//! Real-time dispatch: a receding horizon re-planned at every dispatch interval.
//!
//! At interval t the scheduler solves the dispatch problem ([`crate::problem`]) over the
//! intervals `t .. t + H` (H = `ems.horizon_s`, clipped at the window's end) with
//!
//! - the **actual** demand and PV available of interval t (the present is measured) and
//!   the day-ahead **forecasts** for the later intervals, with the day-ahead plan's losses
//!   and feeder vars at the forecast operating points;
//! - the **SOC measured** on the plant as the initial SOC;
//! - the **day-ahead SOC as guidance**: a soft lower target at the horizon's end equal to
//!   the day-ahead SOC there, each kWh short priced at the day-ahead plan's marginal value
//!   of stored energy at that time ([`crate::problem::Plan::soc_value_per_kwh`]), but at
//!   least at the cheapest shedding a stored kWh can displace later (the lowest priority
//!   of a sheddable group times the discharge efficiency: a forecast that expects surplus
//!   PV values energy at nothing, and may be wrong), or at `ems.soc_value_per_kwh`; a
//!   horizon that reaches the window's end takes the scenario's terminal requirement
//!   instead.
//!
//! So that planning-model errors do not repeat, three corrections come from measurement:
//!
//! 1. *Plant coupling of the present interval*: the planned operating point of interval t
//!    (actual demand, groups shed, PV used) is solved in the scheduler's plant model and
//!    its per-phase losses and feeder vars are fed back, with the sequence cone
//!    re-linearised there (`sequence` limit; every cone acts on the model's point, the
//!    plan's powers less the bias), until the plan's BESS powers agree with the
//!    model's within `COUPLING_TOL` of the phase rating (at most `ems.coupling_passes`
//!    solves).
//! 2. *Bias*: after the interval the plant's measured mean BESS P and Q per phase minus
//!    the model's prediction at the interval-mean operating point (what one power flow at
//!    the interval mean cannot see: the variation inside the interval, PV held under its
//!    set point, the transients) updates a per-phase bias with gain `ems.bias_gain`; the
//!    bias is added to the losses (vars) of every interval of the following horizons.
//! 3. *Margins*: the unbalance limit starts at the limit times the profiles' unbalance
//!    factor `1 / (1 + r_L)` ([`crate::variation`]: the steps' unbalanced load rises
//!    above its interval mean); when the plant measured a VUF above the
//!    limit in an interval, the
//!    unbalance limit of all following plans (the PUF limit, or the cone's bound) is
//!    scaled by `limit / measured` (with 1 % to spare); likewise the rating when a
//!    phase's |S| exceeded S/3 (by what the plan did not foresee), and the SOC bounds
//!    move inwards by an overshoot the plan did not foresee. The unbalance and SOC
//!    margins stay (the model's VUF error is systematic); the rating margin, set by PV
//!    falling inside an interval, relaxes by [`MARGIN_RELAX`] after each interval within
//!    the rating.
//!
//! *Forecast error* ([`ForecastTrack`]): the later intervals of a horizon plan on the
//! forecasts scaled by the error measured so far where it is on the unsafe side (less PV,
//! more demand), fading with lead time, and the soft SOC target at the horizon's end adds
//! the energy the rest of the window lacks at the same ratios.
//!
//! *Reserve* ([`crate::problem::Reserve`]): every interval of a horizon keeps per-phase
//! headroom, within the inverter's short-time rating, for the load rising by `r_L` and the
//! PV falling by `r_G` inside it, and the SOC limits move inwards by the profiles' SOC
//! dip and rise, so that what changes before the next dispatch stays within what the
//! hardware carries.
//!
//! Discrete block groups keep a minimum on and off time: after a change of level the level
//! is held (through [`DispatchProblem::shed_fixed`]) for `ems.block_min_off_s` when more
//! was shed, `ems.block_min_on_s` when load was reconnected.
//!
//! The horizon is re-solved with one clarabel solver whose data are updated in place
//! ([`crate::problem::Resolver`]); its shape changes only when a hold starts or ends and in
//! the last H intervals of the day, where it is rebuilt.
//!
//! Everything the next interval depends on is in [`RealTimeState`] (serde), and each
//! dispatch starts the plant model from the same solved state (voltages, regulator taps),
//! so a run restored from a saved
//! state continues exactly as the uninterrupted run.

use crate::day_ahead::{self, DayAhead, DayAheadError, PlanningPlant, PlantInterval};
use crate::groups::{LoadGroup, ShedMode};
use crate::problem::{
    DispatchProblem, GroupSeries, PlanStatus, ProblemError, Reserve, Resolver, SequenceCone,
    SocTarget, SolveOptions, TerminalSoc,
};
use crate::scenario::{LimitModel, Scenario};
use crate::variation::Variation;
use plant::network::Network;
use plant::unbalance;
use std::time::Instant;

pub use crate::day_ahead::COUPLING_TOL;

/// After an interval within the rating, the rating margin relaxes by this fraction
/// towards none (a margin learnt from a one-off PV dip fades within about an hour at
/// 5-minute intervals; a systematic error keeps re-setting it).
pub const MARGIN_RELAX: f64 = 0.1;

/// Errors of the real-time scheduler; each names the interval and its start time.
#[derive(Debug, thiserror::Error)]
pub enum RealTimeError {
    /// The plant model failed at the planned operating point.
    #[error("real time, interval {interval} ({time}): plant model: {message}")]
    Plant {
        /// Interval index in the window.
        interval: usize,
        /// Interval start (local ISO 8601).
        time: String,
        /// Cause.
        message: String,
    },
    /// The dispatch problem could not be solved.
    #[error("real time, interval {interval} ({time}): {source}")]
    Problem {
        /// Interval index in the window.
        interval: usize,
        /// Interval start (local ISO 8601).
        time: String,
        /// Cause.
        #[source]
        source: Box<ProblemError>,
    },
    /// Inputs that do not fit the day-ahead plan.
    #[error("real time, interval {interval}: {message}")]
    Input {
        /// Interval index in the window.
        interval: usize,
        /// What is wrong.
        message: String,
    },
}

/// Settings of the receding horizon (from the scenario's `[ems]` section).
#[derive(Debug, Clone, PartialEq)]
pub struct RealTimeSettings {
    /// Horizon, intervals (at least 1).
    pub horizon_intervals: usize,
    /// Price per kWh short of the day-ahead SOC at the horizon's end; `None` = the
    /// day-ahead marginal value of stored energy there.
    pub soc_value_per_kwh: Option<f64>,
    /// Intervals a reconnected block stays on.
    pub min_on_intervals: usize,
    /// Intervals a shed block stays off.
    pub min_off_intervals: usize,
    /// Weight of the newest measurement in the bias, 0..=1.
    pub bias_gain: f64,
    /// Solves at most per interval (plant coupling of the present interval).
    pub coupling_passes: usize,
    /// VUF limit, % (the cone's bound and the margin's reference).
    pub vuf_limit_pct: f64,
    /// Solves at most per interval with node voltages in the dispatch.
    pub voltage_passes: usize,
    /// Weight kept by the forecast track per interval, `exp(-interval / memory)`; 0:
    /// the forecasts are taken as they are ([`ForecastTrack`]).
    pub forecast_decay: f64,
    /// Per interval of lead time, the part of the measured error a later interval keeps,
    /// `exp(-interval / ems.forecast_persistence_s)`.
    pub forecast_fade: f64,
}

impl RealTimeSettings {
    /// The settings of a scenario.
    pub fn from_scenario(s: &Scenario) -> Self {
        let e = &s.ems;
        let n = |secs: f64| (secs / e.interval_s - 1e-9).ceil().max(0.0) as usize;
        Self {
            horizon_intervals: n(e.horizon_s).max(1),
            soc_value_per_kwh: e.soc_value_per_kwh,
            min_on_intervals: n(e.block_min_on_s),
            min_off_intervals: n(e.block_min_off_s),
            bias_gain: e.bias_gain,
            coupling_passes: e.coupling_passes,
            vuf_limit_pct: e.vuf_limit_pct,
            voltage_passes: e.voltage_passes,
            forecast_decay: if e.forecast_memory_s > 0.0 {
                (-e.interval_s / e.forecast_memory_s).exp()
            } else {
                0.0
            },
            forecast_fade: (-e.interval_s / e.forecast_persistence_s).exp(),
        }
    }
}

/// The forecasts' error as the dispatches measured it.
///
/// Each dispatch knows the actual PV available and demand of its interval and what the
/// day-ahead forecast said of it. The track keeps exponentially weighted sums of both
/// (weight `d = exp(-interval / ems.forecast_memory_s)` on the past), and the horizon
/// plans on the forecasts scaled by the measured ratios where they are worse than the
/// forecast:
///
/// ```text
///     rho_pv   = min(1, sum d^k PV_actual / sum d^k PV_forecast)
///     rho_load = max(1, sum d^k L_actual  / sum d^k L_forecast)
/// ```
///
/// at lead time `tau` after the present interval the departure from 1 fades as
/// `exp(-tau / ems.forecast_persistence_s)` (cloud regimes last hours, not days),
/// so a forecast that has been optimistic leads to earlier, smaller shedding while the
/// battery still holds energy, and one that has been pessimistic changes nothing (the
/// plan keeps the forecast as its worst case). The soft SOC target at the horizon's end
/// carries the energy the rest of the window lacks at the same ratios
/// ([`RealTime`]'s module doc).
///
/// ```
/// use ems::real_time::ForecastTrack;
/// let mut f = ForecastTrack::default();
/// for _ in 0..12 {
///     f.record(0.92, 700.0, 1000.0, 2000.0, 2000.0);
/// }
/// assert!((f.pv_factor(100.0) - 0.7).abs() < 1e-12);
/// assert_eq!(f.load_factor(100.0), 1.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ForecastTrack {
    /// Weighted sum of the actual PV available, kW.
    pub pv_actual_kw: f64,
    /// Weighted sum of the forecast PV available, kW.
    pub pv_forecast_kw: f64,
    /// Weighted sum of the actual demand, kW.
    pub load_actual_kw: f64,
    /// Weighted sum of the forecast demand, kW.
    pub load_forecast_kw: f64,
}

impl ForecastTrack {
    /// Adds an interval's actual and forecast PV available and demand (kW), the past
    /// weighted by `decay`.
    pub fn record(
        &mut self,
        decay: f64,
        pv_actual: f64,
        pv_forecast: f64,
        l_actual: f64,
        l_forecast: f64,
    ) {
        self.pv_actual_kw = decay * self.pv_actual_kw + pv_actual;
        self.pv_forecast_kw = decay * self.pv_forecast_kw + pv_forecast;
        self.load_actual_kw = decay * self.load_actual_kw + l_actual;
        self.load_forecast_kw = decay * self.load_forecast_kw + l_forecast;
    }

    /// The factor on the PV forecast, `min(1, actual / forecast)`; 1 while the weighted
    /// forecast is below `min_kw` (too little PV seen to judge).
    pub fn pv_factor(&self, min_kw: f64) -> f64 {
        if self.pv_forecast_kw >= min_kw.max(f64::MIN_POSITIVE) {
            (self.pv_actual_kw / self.pv_forecast_kw).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }

    /// The factor on the demand forecast, `max(1, actual / forecast)` (at most 2); 1
    /// while the weighted forecast is below `min_kw`.
    pub fn load_factor(&self, min_kw: f64) -> f64 {
        if self.load_forecast_kw >= min_kw.max(f64::MIN_POSITIVE) {
            (self.load_actual_kw / self.load_forecast_kw).clamp(1.0, 2.0)
        } else {
            1.0
        }
    }
}

/// A block group's held level.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hold {
    /// Shed fraction in force.
    pub level: f64,
    /// The level is fixed for the intervals before this one.
    pub until: usize,
}

/// Everything the next dispatch depends on (saved in the run's journal).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RealTimeState {
    /// The next interval to dispatch.
    pub next_interval: usize,
    /// Stored energy measured on the plant, kWh.
    pub soc_kwh: f64,
    /// Measured-minus-model BESS active power per phase carried forward, kW.
    pub p_bias_kw: [f64; 3],
    /// Measured-minus-model BESS reactive power per phase carried forward, kvar.
    pub q_bias_kvar: [f64; 3],
    /// Scale on the unbalance limit (PUF limit or cone bound), <= 1.
    pub unbalance_scale: f64,
    /// Scale on the rating, <= 1.
    pub rating_scale: f64,
    /// SOC bounds moved inwards by, % (low, high).
    pub soc_margin_pct: [f64; 2],
    /// BESS per-phase P measured in the last interval (ramp reference), kW.
    pub last_p_kw: Option<[f64; 3]>,
    /// Per group: the level applied last and how long it is held.
    pub holds: Vec<Hold>,
    /// PV set point in force (the last dispatch's), kW; `None` before the first.
    pub pv_setpoint_kw: Option<f64>,
    /// The model's prediction of the interval dispatched and not yet observed (what
    /// [`RealTime::observe`] compares the measurement with); `None` once observed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pending: Option<Pending>,
    /// The forecasts' measured error up to the last dispatch.
    #[serde(default)]
    pub forecast: ForecastTrack,
}

/// The present interval as it actually is.
#[derive(Debug, Clone, PartialEq)]
pub struct Actual {
    /// Per group: demand per phase, kW (interval mean).
    pub p_kw: Vec<[f64; 3]>,
    /// Per group: reactive demand per phase, kvar.
    pub q_kvar: Vec<[f64; 3]>,
    /// Per group: demand over nominal (the plant's load multiplier).
    pub multipliers: Vec<f64>,
    /// PV available, kW (three phases).
    pub pv_avail_kw: f64,
}

/// What the plant measured over an interval (the scheduler's feedback).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Measured {
    /// Stored energy at the interval's end, kWh.
    pub soc_kwh: f64,
    /// Mean BESS active power per phase, kW.
    pub p_mean_kw: [f64; 3],
    /// Mean BESS reactive power per phase, kvar.
    pub q_mean_kvar: [f64; 3],
    /// BESS active power per phase at the interval's last step, kW.
    pub p_last_kw: [f64; 3],
    /// Largest VUF over the interval's steps (and EMT window), %.
    pub vuf_max_pct: f64,
    /// Largest per-phase |S| over the interval, kVA.
    pub s_max_kva: f64,
    /// Lowest SOC over the interval, %.
    pub soc_min_pct: f64,
    /// Highest SOC over the interval, %.
    pub soc_max_pct: f64,
}

/// The scheduler's plant model at a planned operating point (as
/// [`PlantInterval`], serialisable both ways).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Predicted {
    /// BESS active power per phase, kW.
    pub p_kw: [f64; 3],
    /// BESS reactive power per phase, kvar.
    pub q_kvar: [f64; 3],
    /// PUF.
    pub puf: f64,
    /// PCC VUF, %.
    pub vuf_pct: f64,
    /// Lowest node voltage, pu.
    pub v_min_pu: f64,
    /// Highest node voltage, pu.
    pub v_max_pu: f64,
}

impl From<&PlantInterval> for Predicted {
    fn from(p: &PlantInterval) -> Self {
        Self {
            p_kw: p.p_kw,
            q_kvar: p.q_kvar,
            puf: p.puf,
            vuf_pct: p.vuf_pct,
            v_min_pu: p.v_min_pu,
            v_max_pu: p.v_max_pu,
        }
    }
}

/// The dispatch of one interval.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Dispatch {
    /// Interval index.
    pub interval: usize,
    /// Shed fraction per group (problem order).
    pub shed_fraction: Vec<f64>,
    /// Demand shed per phase, kW.
    pub shed_kw: [f64; 3],
    /// PV curtailed, kW (of the interval's mean available).
    pub curtail_kw: f64,
    /// PV available (actual interval mean), kW.
    pub pv_avail_kw: f64,
    /// PV active-power set point (cap), kW: available minus curtailed, or the rating
    /// when nothing is curtailed.
    pub pv_setpoint_kw: f64,
    /// BESS voltage set point, pu (the scenario's unless node voltages are in the plan).
    pub v_setpoint_pu: f64,
    /// The plan's BESS P per phase, kW.
    pub plan_p_kw: [f64; 3],
    /// The plan's BESS Q per phase, kvar.
    pub plan_q_kvar: [f64; 3],
    /// The plan's SOC at the interval's end, %.
    pub plan_soc_end_pct: f64,
    /// The plant model at the planned operating point (interval means).
    pub predicted: Predicted,
    /// Predicted BESS P per phase including the bias, kW.
    pub predicted_p_kw: [f64; 3],
    /// Plan status (`WithSlack`: some limit could only be met with slack).
    pub status: PlanStatus,
    /// The plan's slack, if any (constraint, interval of the horizon, amount).
    pub plan_violations: Vec<String>,
    /// Solves made (coupling passes).
    pub solves: usize,
    /// Horizon length, intervals.
    pub horizon: usize,
    /// Soft SOC target at the horizon's end, % (none at the window's end).
    pub soc_target_pct: Option<f64>,
    /// Its price, per kWh.
    pub soc_target_per_kwh: Option<f64>,
    /// PUF limit enforced (puf model, after margins).
    pub puf_limit: Option<f64>,
    /// Wall time of the dispatch, s.
    pub wall_s: f64,
    /// The plan's binding constraints in the dispatched interval, with the solver's
    /// multipliers.
    #[serde(default)]
    pub binding: Vec<crate::problem::Binding>,
}

/// The model's prediction of the dispatched interval: BESS P (kW) and Q (kvar) per phase
/// without the bias, and the plan's SOC at its start and end (%).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pending {
    /// BESS active power per phase, kW (the model's, without the bias).
    pub p_kw: [f64; 3],
    /// BESS reactive power per phase, kvar.
    pub q_kvar: [f64; 3],
    /// The plan's SOC at the interval's start and end, %.
    pub soc_pct: [f64; 2],
}

/// The real-time scheduler (module doc).
#[derive(Debug)]
pub struct RealTime {
    settings: RealTimeSettings,
    da: DayAhead,
    model: PlanningPlant,
    /// The plant as solved at construction (voltages, regulator taps): every interval
    /// starts from it, so that an interval depends on nothing the power flow carried.
    model0: PlanningPlant,
    resolver: Resolver,
    state: RealTimeState,
    limit: LimitModel,
    /// Least value of a stored kWh: the cheapest shedding it can displace later (lowest
    /// priority of a sheddable group times the discharge efficiency).
    value_floor: f64,
    times: Vec<String>,
    /// Regulator taps measured on the plant (SCADA), for the model of the next dispatch;
    /// `None`: the taps solved before the day.
    taps: Option<Vec<f64>>,
    /// Node voltages in the dispatch (`ems.voltage_in_plan`).
    vplan: Option<day_ahead::VoltagePlan>,
    /// The set point nominal, pu.
    v_nominal_pu: f64,
    /// The profiles' within-interval variation the plans cover.
    variation: Variation,
    /// The inverter's short-time rating per phase, kVA (the reserve's limit).
    s_short_phase_kva: f64,
    /// The PV plant's rating, kW (0 without one).
    pv_rating_kw: f64,
}

impl RealTime {
    /// A scheduler for the day of `da` on the scenario's plant, starting at interval 0
    /// with the scenario's initial SOC.
    pub fn new(
        s: &Scenario,
        feeder: &Network,
        groups: &[LoadGroup],
        da: DayAhead,
    ) -> Result<Self, DayAheadError> {
        let mut model = PlanningPlant::new(s, feeder, groups)?;
        model.pf.solve().map_err(|e| DayAheadError::Plant {
            interval: 0,
            message: e.to_string(),
        })?;
        let model0 = model.clone();
        let pv_rating_kw = model
            .handles
            .pv
            .map_or(0.0, |i| model.pf.network().inverters[i].rating_va / 1e3);
        let vplan = day_ahead::VoltagePlan::of(s, &model);
        let b = &da.problem.bess;
        let state = RealTimeState {
            next_interval: 0,
            soc_kwh: b.e_kwh * b.soc_initial_pct / 100.0,
            p_bias_kw: [0.0; 3],
            q_bias_kvar: [0.0; 3],
            unbalance_scale: 1.0,
            rating_scale: 1.0,
            soc_margin_pct: [0.0; 2],
            last_p_kw: da.problem.initial_p_kw,
            holds: vec![
                Hold {
                    level: 0.0,
                    until: 0
                };
                da.problem.groups.len()
            ],
            pv_setpoint_kw: None,
            pending: None,
            forecast: ForecastTrack::default(),
        };
        let times = da
            .times
            .iter()
            .map(|t| t.format("%Y-%m-%dT%H:%M:%S").to_string())
            .collect();
        let value_floor = da
            .problem
            .groups
            .iter()
            .filter(|g| !g.critical && g.shed.max_fraction() > 0.0)
            .map(|g| g.priority)
            .fold(f64::INFINITY, f64::min);
        let value_floor = if value_floor.is_finite() {
            value_floor * da.problem.bess.eta_discharge
        } else {
            0.0
        };
        Ok(Self {
            pv_rating_kw,
            value_floor,
            settings: RealTimeSettings::from_scenario(s),
            limit: da.limit,
            da,
            model,
            model0,
            resolver: Resolver::new(SolveOptions {
                round_first: Some(1),
                ..SolveOptions::default()
            }),
            state,
            times,
            taps: None,
            vplan,
            v_nominal_pu: s.bess.v_setpoint_pu,
            variation: Variation::none(),
            s_short_phase_kva: s.bess.rating_kva / 3.0 * s.bess.overload_current_pu
                / s.bess.current_limit_pu,
        })
    }

    /// Plans from now on cover the within-interval variation `v` (margins and reserve,
    /// module doc); before the first dispatch it also sets the starting unbalance margin.
    pub fn set_variation(&mut self, v: Variation) {
        if self.state.next_interval == 0 {
            self.state.unbalance_scale = v.unbalance_factor();
        }
        self.variation = v;
    }

    /// The within-interval variation the plans cover.
    pub fn variation(&self) -> &Variation {
        &self.variation
    }

    /// The regulators' taps as measured on the plant, for the model of the next
    /// dispatch (the order of `PowerFlow::tap_positions`).
    pub fn set_measured_taps(&mut self, taps: &[f64]) {
        self.taps = Some(taps.to_vec());
    }

    /// The day-ahead plan the scheduler is guided by.
    pub fn day_ahead(&self) -> &DayAhead {
        &self.da
    }

    /// The settings.
    pub fn settings(&self) -> &RealTimeSettings {
        &self.settings
    }

    /// The state (what the next dispatch depends on).
    pub fn state(&self) -> &RealTimeState {
        &self.state
    }

    /// Continues from a saved state (after an observed interval, or after a dispatch
    /// whose measurement is still to come: [`RealTimeState::pending`]).
    pub fn restore(&mut self, state: RealTimeState) {
        self.state = state;
    }

    /// Interval start times of the window (local ISO 8601).
    pub fn times(&self) -> &[String] {
        &self.times
    }

    /// The regulator taps last measured ([`RealTime::set_measured_taps`]).
    pub fn measured_taps(&self) -> Option<&[f64]> {
        self.taps.as_deref()
    }

    /// Regulators of the plant model (the length of a tap list).
    pub fn regulator_count(&self) -> usize {
        self.model0.pf.tap_positions().len()
    }

    /// Forgets the measured taps (the model starts from the taps solved before the day).
    pub fn clear_measured_taps(&mut self) {
        self.taps = None;
    }

    /// Solver counters: (data updated in place, solver rebuilt, full solves).
    pub fn solver_counts(&self) -> (usize, usize, usize) {
        (
            self.resolver.updated,
            self.resolver.rebuilt,
            self.resolver.full,
        )
    }

    /// The factors on the PV and demand forecasts of a horizon's later intervals
    /// ([`ForecastTrack`]): judged once the weighted forecast PV reaches 5 % of the PV
    /// rating (demand: 1 % of the first interval's), 1 with `ems.forecast_memory_s = 0`.
    pub fn forecast_factors(&self, track: &ForecastTrack) -> (f64, f64) {
        if self.settings.forecast_decay <= 0.0 {
            return (1.0, 1.0);
        }
        let da = &self.da.problem;
        let load_kw: f64 = da
            .groups
            .iter()
            .map(|g| g.p_kw.first().map_or(0.0, |p| p.iter().sum::<f64>()))
            .sum();
        (
            track.pv_factor(0.05 * self.pv_rating_kw),
            track.load_factor(0.01 * load_kw),
        )
    }

    fn time(&self, t: usize) -> String {
        self.times.get(t).cloned().unwrap_or_default()
    }

    /// The horizon problem of interval t (before the plant coupling of interval t).
    fn horizon_problem(&self, t: usize, actual: &Actual, track: &ForecastTrack) -> DispatchProblem {
        let da = &self.da.problem;
        let n = da.intervals();
        let end = (t + self.settings.horizon_intervals).min(n);
        let st = &self.state;
        // The forecasts of the later intervals at the error measured so far.
        let (rho_pv, rho_load) = self.forecast_factors(track);
        // The measured error fades with the lead time (`ems.forecast_persistence_s`).
        let d = self.settings.forecast_fade;
        let at_lead = |rho: f64, lead: usize| 1.0 + (rho - 1.0) * d.powi(lead as i32);
        let scaled = |x: &[[f64; 3]], rho: f64| -> Vec<[f64; 3]> {
            x.iter()
                .enumerate()
                .map(|(i, v)| v.map(|y| y * at_lead(rho, i + 1)))
                .collect()
        };
        let groups: Vec<GroupSeries> = da
            .groups
            .iter()
            .enumerate()
            .map(|(g, grp)| {
                let mut p_kw = vec![actual.p_kw[g]];
                p_kw.extend(scaled(&grp.p_kw[t + 1..end], rho_load));
                let mut q_kvar = vec![actual.q_kvar[g]];
                q_kvar.extend(scaled(&grp.q_kvar[t + 1..end], rho_load));
                GroupSeries {
                    name: grp.name.clone(),
                    priority: grp.priority,
                    critical: grp.critical,
                    shed: grp.shed.clone(),
                    p_kw,
                    q_kvar,
                }
            })
            .collect();
        let mut pv = vec![actual.pv_avail_kw];
        pv.extend(
            da.pv_avail_kw[t + 1..end]
                .iter()
                .enumerate()
                .map(|(i, p)| p * at_lead(rho_pv, i + 1)),
        );
        let mut pr = DispatchProblem::new(da.dt_s, groups, pv, da.bess.clone());
        pr.start = Some(self.time(t));
        pr.rating = da.rating;
        pr.weights = da.weights;
        pr.initial_p_kw = st.last_p_kw;
        pr.loss_kw = (t..end)
            .map(|i| [0, 1, 2].map(|k| da.loss(i, k) + st.p_bias_kw[k]))
            .collect();
        pr.q_feeder_kvar = (t..end)
            .map(|i| [0, 1, 2].map(|k| da.q_feeder(i, k) + st.q_bias_kvar[k]))
            .collect();
        // Battery: measured SOC, margins, rating scale.
        // (A measured SOC outside the bounds is brought back within them by the end of
        // the first interval, or the plan says by how much it cannot be.)
        let b = &mut pr.bess;
        let soc0 = 100.0 * st.soc_kwh / b.e_kwh;
        // Margins: the profiles' SOC dip and rise inside an interval, and the energy the
        // plant coupling's tolerance leaves open over one interval (COUPLING_TOL of the
        // phase rating on each phase).
        let v = &self.variation;
        let coupling_kwh = COUPLING_TOL * da.bess.s_kva * da.dt_h();
        let lo = b.soc_min_pct
            + st.soc_margin_pct[0]
            + 100.0 * (v.soc_dip_kwh + coupling_kwh / b.eta_discharge) / b.e_kwh;
        let hi = b.soc_max_pct
            - st.soc_margin_pct[1]
            - 100.0 * (v.soc_rise_kwh + coupling_kwh * b.eta_charge) / b.e_kwh;
        if lo < hi {
            b.soc_min_pct = lo;
            b.soc_max_pct = hi;
        }
        b.soc_initial_pct = soc0.clamp(0.0, 100.0);
        b.s_kva = da.bess.s_kva * st.rating_scale;
        b.terminal = if end == n {
            match da.bess.terminal {
                TerminalSoc::AtLeast { soc_pct } => TerminalSoc::AtLeast {
                    soc_pct: soc_pct.clamp(b.soc_min_pct, b.soc_max_pct),
                },
                other => other,
            }
        } else {
            TerminalSoc::Free
        };
        if v.load_rise > 0.0 || v.pv_drop > 0.0 {
            pr.reserve = Some(Reserve {
                load_rise: v.load_rise,
                pv_drop: v.pv_drop,
                s_phase_kva: self.s_short_phase_kva * st.rating_scale,
                intervals: end - t,
            });
        }
        // PUF limit: the same absolute power unbalance on the scaled rating.
        // (The day-ahead limits carry the forecast's unbalance factor; the state's scale
        // replaces it with the actual profiles' and what the plant measured.)
        let f_da = self.da.variation.unbalance_factor();
        pr.puf_max = self
            .da
            .puf_limit
            .filter(|_| da.puf_max.is_some())
            .map(|p| p * st.unbalance_scale / st.rating_scale);
        pr.puf_scale = da
            .puf_scale
            .get(t..end)
            .map(<[_]>::to_vec)
            .unwrap_or_default();
        // The PUF basis's offsets from the meter, as the day-ahead plan found them.
        pr.puf_offset_kw = da
            .puf_offset_kw
            .get(t..end)
            .map(<[_]>::to_vec)
            .unwrap_or_default();
        if !da.sequence.is_empty() {
            pr.sequence = (t..end)
                .map(|i| {
                    let mut c = da.sequence_at(i).expect("cones").clone();
                    c.bound *= st.unbalance_scale / f_da;
                    shift_by_bias(&mut c, &st.p_bias_kw, &st.q_bias_kvar);
                    c
                })
                .collect();
        }
        // Day-ahead SOC as guidance at the horizon's end.
        if end < n {
            let price = self
                .settings
                .soc_value_per_kwh
                .unwrap_or_else(|| self.da.plan.soc_value_per_kwh[end].max(self.value_floor));
            // The rest of the window at the measured ratios lacks the PV the day-ahead
            // plan used (curtailed PV first makes up for the drop) and the demand above
            // the forecast it served: the target carries that energy too, within the
            // SOC bounds.
            let plan = &self.da.plan;
            let lack_kw: f64 = (end..n)
                .map(|k| {
                    let used = da.pv_avail_kw[k] - plan.curtail_kw[k];
                    let (rho_pv, rho_load) = (at_lead(rho_pv, k - t), at_lead(rho_load, k - t));
                    let pv_lack = ((1.0 - rho_pv) * da.pv_avail_kw[k]).min(used).max(0.0);
                    let shed: Vec<f64> = plan.shed_fraction.iter().map(|g| g[k]).collect();
                    let served: f64 = da.served(k, &shed).0.iter().sum();
                    pv_lack + (rho_load - 1.0) * served
                })
                .sum();
            let lack_pct = 100.0 * lack_kw * da.dt_h() / (da.bess.eta_discharge * da.bess.e_kwh);
            pr.soc_target = Some(SocTarget {
                soc_pct: (plan.soc_pct[end] + lack_pct).min(pr.bess.soc_max_pct),
                per_kwh: price,
            });
        }
        // Held block levels.
        let h = end - t;
        if st.holds.iter().any(|x| x.until > t) {
            pr.shed_fixed = st
                .holds
                .iter()
                .map(|x| {
                    (0..h)
                        .map(|i| (t + i < x.until).then_some(x.level))
                        .collect()
                })
                .collect();
        }
        pr
    }

    /// Dispatches the next interval ([`RealTimeState::next_interval`]) from its actual
    /// demand and PV.
    pub fn dispatch(&mut self, actual: &Actual) -> Result<Dispatch, RealTimeError> {
        let wall = Instant::now();
        let t = self.state.next_interval;
        let n = self.da.problem.intervals();
        let groups = self.da.problem.groups.len();
        if t >= n {
            return Err(RealTimeError::Input {
                interval: t,
                message: format!("the window has {n} intervals"),
            });
        }
        if actual.p_kw.len() != groups
            || actual.q_kvar.len() != groups
            || actual.multipliers.len() != groups
        {
            return Err(RealTimeError::Input {
                interval: t,
                message: format!(
                    "actual demand for {} groups, the plan has {groups}",
                    actual.p_kw.len()
                ),
            });
        }
        let time = self.time(t);
        let plant_err = |e: DayAheadError| RealTimeError::Plant {
            interval: t,
            time: time.clone(),
            message: e.to_string(),
        };
        // The forecast track with this interval's actual against its forecast (kept in
        // the state once the dispatch stands).
        let mut track = self.state.forecast;
        let da = &self.da.problem;
        track.record(
            self.settings.forecast_decay,
            actual.pv_avail_kw,
            da.pv_avail_kw[t],
            actual.p_kw.iter().flatten().sum(),
            da.groups
                .iter()
                .map(|g| g.p_kw[t].iter().sum::<f64>())
                .sum(),
        );
        let mut pr = self.horizon_problem(t, actual, &track);
        if let Some(v) = &self.vplan {
            pr.vset = Some(v.range);
        }
        let s_phase = self.model.s_phase_kva;
        let vuf_limit = self.settings.vuf_limit_pct / 100.0;
        let bias_p = self.state.p_bias_kw;
        let mut solves = 0;
        let (plan, model_st) = loop {
            solves += 1;
            let plan = self
                .resolver
                .solve(&pr)
                .map_err(|e| RealTimeError::Problem {
                    interval: t,
                    time: time.clone(),
                    source: Box::new(e),
                })?;
            let shed: Vec<f64> = plan.shed_fraction.iter().map(|g| g[0]).collect();
            let pv_used = pr.pv_avail_kw[0] - plan.curtail_kw[0];
            self.model.clone_from(&self.model0);
            if let Some(taps) = &self.taps {
                self.model
                    .pf
                    .set_tap_positions(taps)
                    .map_err(|e| RealTimeError::Plant {
                        interval: t,
                        time: time.clone(),
                        message: e.to_string(),
                    })?;
            }
            let vset = plan.vset_pu.first().copied().unwrap_or(self.v_nominal_pu);
            self.model.set_v_setpoint(vset);
            let st = self
                .model
                .solve(t, &actual.multipliers, &shed, pv_used)
                .map_err(plant_err)?;
            // Node voltages of the present interval, re-linearised at the model's point.
            let mut v_fit = day_ahead::VoltageFit::new();
            let vrows = self.vplan.as_ref().map(|v| {
                let lin = crate::voltage::linearise(
                    &mut self.model,
                    &v.nodes,
                    &actual.multipliers,
                    &shed,
                );
                let old = pr.voltage.first().map_or(&[][..], |r| &r[..]);
                v.relinearise(&lin, old, &shed, plan.curtail_kw[0], vset, &mut v_fit)
            });
            // Nodes near a limit enter the plan at least once: the plant's check is of
            // the plan's point, the rows also hold the reserve's.
            let v_ok = match &vrows {
                None => true,
                Some(rows) => {
                    v_fit.confirmed()
                        && (rows.is_empty() || pr.voltage.first().is_some_and(|r| !r.is_empty()))
                }
            };
            let mut loss = [0.0; 3];
            let mut qf = [0.0; 3];
            let mut err = 0.0f64;
            let (served, served_q) = pr.served(0, &shed);
            for k in 0..3 {
                loss[k] = st.p_kw[k] - (served[k] - pv_used / 3.0) + bias_p[k];
                qf[k] = st.q_kvar[k] - served_q[k] + self.state.q_bias_kvar[k];
                err = err.max((st.p_kw[k] + bias_p[k] - plan.p_kw[0][k]).abs());
            }
            let cone = if self.limit == LimitModel::Sequence {
                let m = unbalance::sequence_model_at(
                    &mut self.model.pf,
                    &self.model.handles,
                    self.model.probes,
                )
                .map_err(|e| RealTimeError::Plant {
                    interval: t,
                    time: time.clone(),
                    message: e.to_string(),
                })?;
                let mut c: SequenceCone = day_ahead::sequence_cone(&m, s_phase, vuf_limit);
                c.bound *= self.state.unbalance_scale;
                Some(c)
            } else {
                None
            };
            // The model's operating point outside the cone linearised there needs one
            // more solve even when the powers agree.
            let cone_ok = cone
                .as_ref()
                .is_none_or(|c| cone_value(c, &st.p_kw, &st.q_kvar) <= c.bound * (1.0 + 1e-3));
            let cone = cone.map(|mut c| {
                shift_by_bias(&mut c, &self.state.p_bias_kw, &self.state.q_bias_kvar);
                c
            });
            let passes = if self.vplan.is_some() {
                self.settings
                    .coupling_passes
                    .max(self.settings.voltage_passes)
            } else {
                self.settings.coupling_passes
            };
            if (err <= COUPLING_TOL * s_phase && cone_ok && v_ok) || solves >= passes {
                break (plan, st);
            }
            if let Some(rows) = vrows {
                pr.voltage = vec![rows];
            }
            pr.loss_kw[0] = loss;
            pr.q_feeder_kvar[0] = qf;
            if let Some(c) = cone {
                if pr.sequence.is_empty() {
                    pr.sequence = vec![c; pr.intervals()];
                } else {
                    pr.sequence[0] = c;
                }
            }
        };
        let shed_fraction: Vec<f64> = plan.shed_fraction.iter().map(|g| g[0]).collect();
        // Holds of block groups.
        for (g, grp) in self.da.problem.groups.iter().enumerate() {
            let hold = &mut self.state.holds[g];
            let x = shed_fraction[g];
            if matches!(grp.shed, ShedMode::Blocks { .. }) && (x - hold.level).abs() > 1e-9 {
                let span = if x > hold.level {
                    self.settings.min_off_intervals
                } else {
                    self.settings.min_on_intervals
                };
                *hold = Hold {
                    level: x,
                    until: t + span,
                };
            } else {
                hold.level = x;
            }
        }
        let curtail = plan.curtail_kw[0];
        let pv_used = actual.pv_avail_kw - curtail;
        let pv_rating_kw = self.pv_rating_kw;
        // PV set point: what the plan uses when it curtails; otherwise as much more as
        // the BESS can absorb on its most loaded phase within its (scaled) rating, so
        // that PV rising inside the interval cannot overload the BESS.
        let pv_setpoint_kw = if curtail > 1e-6 {
            pv_used.max(0.0)
        } else {
            let s3 = self.da.problem.bess.phase_rating_kva() * self.state.rating_scale;
            let headroom = (0..3)
                .map(|k| {
                    let q = plan.q_kvar[0][k];
                    plan.p_kw[0][k] + (s3 * s3 - q * q).max(0.0).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
                .max(0.0);
            // Nor more than the battery can store before its SOC limit: the plan's SOC at
            // the interval's end leaves `room` to it.
            let b = &self.da.problem.bess;
            let room_kwh = (b.soc_max_pct - plan.soc_pct[1]).max(0.0) / 100.0 * b.e_kwh;
            let soc_room_kw = room_kwh / (b.eta_charge * self.da.problem.dt_h());
            (pv_used + (3.0 * headroom).min(soc_room_kw)).min(pv_rating_kw.max(pv_used))
        };
        self.state.pv_setpoint_kw = Some(pv_setpoint_kw);
        self.state.forecast = track;
        let predicted_p_kw = [0, 1, 2].map(|k| model_st.p_kw[k] + bias_p[k]);
        self.state.pending = Some(Pending {
            p_kw: model_st.p_kw,
            q_kvar: model_st.q_kvar,
            soc_pct: [plan.soc_pct[0], plan.soc_pct[1]],
        });
        Ok(Dispatch {
            interval: t,
            shed_fraction,
            shed_kw: plan.shed_kw[0],
            curtail_kw: curtail,
            pv_avail_kw: actual.pv_avail_kw,
            pv_setpoint_kw,
            v_setpoint_pu: plan.vset_pu.first().copied().unwrap_or(self.v_nominal_pu),
            plan_p_kw: plan.p_kw[0],
            plan_q_kvar: plan.q_kvar[0],
            plan_soc_end_pct: plan.soc_pct[1],
            predicted: Predicted::from(&model_st),
            predicted_p_kw,
            status: plan.status,
            plan_violations: plan.violations.iter().map(|v| v.to_string()).collect(),
            solves,
            horizon: pr.intervals(),
            soc_target_pct: pr.soc_target.map(|s| s.soc_pct),
            soc_target_per_kwh: pr.soc_target.map(|s| s.per_kwh),
            puf_limit: pr.puf_max,
            wall_s: wall.elapsed().as_secs_f64(),
            binding: plan
                .binding
                .iter()
                .filter(|b| b.first_interval == 0)
                .cloned()
                .collect(),
        })
    }

    /// Takes the plant's measurement of the dispatched interval: SOC, bias, margins; the
    /// next dispatch is of the following interval.
    pub fn observe(&mut self, m: &Measured) {
        let g = self.settings.bias_gain;
        let st = &mut self.state;
        let m_end = 100.0 * m.soc_kwh / self.da.problem.bess.e_kwh;
        let mut plan_soc = [m_end; 2];
        if let Some(Pending {
            p_kw: p,
            q_kvar: q,
            soc_pct,
        }) = st.pending.take()
        {
            plan_soc = soc_pct;
            for k in 0..3 {
                let ep = m.p_mean_kw[k] - p[k];
                let eq = m.q_mean_kvar[k] - q[k];
                st.p_bias_kw[k] += g * (ep - st.p_bias_kw[k]);
                st.q_bias_kvar[k] += g * (eq - st.q_bias_kvar[k]);
            }
        }
        let lim = self.settings.vuf_limit_pct;
        if m.vuf_max_pct > lim {
            st.unbalance_scale *= 0.99 * lim / m.vuf_max_pct;
        }
        // Rating: the plant exceeded S/3 by what the plan (at its scaled rating) did not
        // foresee; the next plans keep that much (plus 0.1 %) below S/3.
        // With a reserve the plans foresee the step loading up to the short-time rating.
        let v = &self.variation;
        let s_phase = if v.load_rise > 0.0 || v.pv_drop > 0.0 {
            self.s_short_phase_kva
        } else {
            self.da.problem.bess.phase_rating_kva()
        };
        if m.s_max_kva > s_phase {
            let unforeseen = m.s_max_kva - s_phase * st.rating_scale;
            st.rating_scale = st
                .rating_scale
                .min(1.0 - unforeseen / s_phase - 1e-3)
                .max(0.5);
        } else {
            st.rating_scale += MARGIN_RELAX * (1.0 - st.rating_scale);
        }
        let b = &self.da.problem.bess;
        // SOC: outside its limits by more than the plan foresaw (plan's end SOC minus
        // the plant's); the next plans keep that far inside.
        // The plan's SOC runs linearly from the start to its end within the interval.
        let (p_lo, p_hi) = (plan_soc[0].min(plan_soc[1]), plan_soc[0].max(plan_soc[1]));
        if m.soc_min_pct < b.soc_min_pct && p_lo > m.soc_min_pct {
            st.soc_margin_pct[0] = st.soc_margin_pct[0].max(p_lo - m.soc_min_pct + 1e-3);
        }
        if m.soc_max_pct > b.soc_max_pct && m.soc_max_pct > p_hi {
            st.soc_margin_pct[1] = st.soc_margin_pct[1].max(m.soc_max_pct - p_hi + 1e-3);
        }
        st.soc_kwh = m.soc_kwh;
        st.last_p_kw = Some(m.p_last_kw);
        st.next_interval += 1;
    }
}

/// A cone in terms of the model's operating point, moved to act on the plan's BESS
/// powers, which carry the measured bias the model does not see: `u_model = u_plan -
/// bias`.
fn shift_by_bias(c: &mut SequenceCone, p_bias_kw: &[f64; 3], q_bias_kvar: &[f64; 3]) {
    let b = [
        p_bias_kw[0],
        p_bias_kw[1],
        p_bias_kw[2],
        q_bias_kvar[0],
        q_bias_kvar[1],
        q_bias_kvar[2],
    ];
    for (row, off) in c.rows.iter().zip(c.offset.iter_mut()) {
        *off -= row.iter().zip(&b).map(|(r, x)| r * x).sum::<f64>();
    }
}

/// `||rows u + offset||` of a cone at the powers (kW, kvar).
fn cone_value(c: &SequenceCone, p: &[f64; 3], q: &[f64; 3]) -> f64 {
    let u = [p[0], p[1], p[2], q[0], q[1], q[2]];
    c.rows
        .iter()
        .zip(&c.offset)
        .map(|(r, o)| {
            let v: f64 = r.iter().zip(&u).map(|(a, b)| a * b).sum::<f64>() + o;
            v * v
        })
        .sum::<f64>()
        .sqrt()
}
