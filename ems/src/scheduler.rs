//! The real-time scheduler as a state machine of requests and answers: what `gfems run`'s
//! closed loop and `gfems serve` both drive, so that both give the same dispatches.
//!
//! A [`DispatchRequest`] carries the present interval as it is measured (its start time,
//! the demand per load group, the PV available, the regulators' taps) and, from the
//! second interval on, the measurement of the interval dispatched before
//! ([`MeasuredIn`]: SOC, BESS P and Q per phase, optionally the VUF and the extremes). The
//! [`Operator`] checks it (time order, plausibility, the same bounds as the profile
//! files), applies the measurement ([`RealTime::observe`]) and dispatches the interval
//! ([`RealTime::dispatch`]); a request it refuses leaves its state as it was.
//!
//! [`Scheduler`] is that interface: the [`Operator`] implements it in process, and a
//! remote (HTTP) scheduler can stand in for it in the closed loop
//! ([`crate::verify::ClosedLoop::with_scheduler`]), which then replays a day against a
//! service.

use crate::day_ahead::DayAhead;
use crate::groups::{self, GroupNominal};
use crate::profile::ProfileKind;
use crate::real_time::{Actual, Dispatch, Measured, RealTime, RealTimeError, RealTimeState};
use crate::scenario::Scenario;
use crate::variation::Variation;

/// Errors of a dispatch request; the HTTP service maps each kind to its status code.
#[derive(Debug, thiserror::Error)]
pub enum SchedulerError {
    /// A value outside what a plant can measure (HTTP 422), naming the field.
    #[error("{field}: {message}")]
    Implausible {
        /// The request's field (JSON path).
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A request for an interval other than the next (HTTP 409).
    #[error("time: {time} is out of order: the next interval to dispatch starts at {expected}")]
    OutOfOrder {
        /// The request's time.
        time: String,
        /// The next interval's start.
        expected: String,
    },
    /// The scheduler failed (HTTP 500).
    #[error(transparent)]
    RealTime(#[from] Box<RealTimeError>),
    /// The remote scheduler failed (transport or an answer that is not a dispatch).
    #[error("remote scheduler: {0}")]
    Remote(String),
}

/// One load group's demand in the present interval (interval mean).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupLoad {
    /// The group's name (as in the scenario and plan.json).
    pub name: String,
    /// Active demand per phase, kW.
    pub p_kw: [f64; 3],
    /// Reactive demand per phase, kvar.
    pub q_kvar: [f64; 3],
}

/// The whole feeder's demand per phase in the present interval (interval mean); the
/// scheduler shares it among the groups in proportion to their nominal kW (kvar) on
/// that phase.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseLoad {
    /// Active demand per phase, kW.
    pub p_kw: [f64; 3],
    /// Reactive demand per phase, kvar.
    pub q_kvar: [f64; 3],
}

/// The measurement of the interval dispatched before (interval means unless named).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasuredIn {
    /// Stored energy at the interval's end, kWh.
    pub soc_kwh: f64,
    /// Mean BESS active power per phase, kW (positive = discharging).
    pub bess_p_kw: [f64; 3],
    /// Mean BESS reactive power per phase, kvar.
    pub bess_q_kvar: [f64; 3],
    /// BESS active power per phase at the interval's end, kW; default: the mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bess_p_last_kw: Option<[f64; 3]>,
    /// Largest PCC VUF over the interval, %; default: none measured (0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vuf_max_pct: Option<f64>,
    /// Largest per-phase BESS |S| over the interval, kVA; default: that of the means.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s_max_kva: Option<f64>,
    /// Lowest SOC over the interval, %; default: the SOC at its end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_min_pct: Option<f64>,
    /// Highest SOC over the interval, %; default: the SOC at its end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_max_pct: Option<f64>,
    /// Node voltages the controller measured (interval means), each checked and kept in
    /// the journal with the request; the scheduler does not plan on them (its voltage
    /// rows are re-linearised on its own plant model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node_voltages: Option<Vec<NodeVoltage>>,
}

/// One measured node voltage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeVoltage {
    /// The node, `bus.phase` as in the plan's voltage rows (`65.1`).
    pub node: String,
    /// Magnitude, pu of the node's line-to-neutral base.
    pub vm_pu: f64,
}

impl MeasuredIn {
    /// Everything the closed loop measured, as it goes on the wire.
    pub fn of(m: &Measured) -> Self {
        Self {
            soc_kwh: m.soc_kwh,
            bess_p_kw: m.p_mean_kw,
            bess_q_kvar: m.q_mean_kvar,
            bess_p_last_kw: Some(m.p_last_kw),
            vuf_max_pct: Some(m.vuf_max_pct),
            s_max_kva: Some(m.s_max_kva),
            soc_min_pct: Some(m.soc_min_pct),
            soc_max_pct: Some(m.soc_max_pct),
            node_voltages: None,
        }
    }

    /// The scheduler's measurement, with the defaults filled in.
    pub fn measured(&self, e_kwh: f64) -> Measured {
        let soc_pct = 100.0 * self.soc_kwh / e_kwh;
        Measured {
            soc_kwh: self.soc_kwh,
            p_mean_kw: self.bess_p_kw,
            q_mean_kvar: self.bess_q_kvar,
            p_last_kw: self.bess_p_last_kw.unwrap_or(self.bess_p_kw),
            vuf_max_pct: self.vuf_max_pct.unwrap_or(0.0),
            s_max_kva: self.s_max_kva.unwrap_or_else(|| {
                (0..3)
                    .map(|k| self.bess_p_kw[k].hypot(self.bess_q_kvar[k]))
                    .fold(0.0, f64::max)
            }),
            soc_min_pct: self.soc_min_pct.unwrap_or(soc_pct),
            soc_max_pct: self.soc_max_pct.unwrap_or(soc_pct),
        }
    }
}

/// A dispatch request: the present interval as measured, and the measurement of the one
/// before.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DispatchRequest {
    /// Start of the interval to dispatch (local ISO 8601, `2019-07-24T07:05:00`).
    pub time: String,
    /// The measurement of the interval dispatched before (required from the second
    /// interval on, unless the scheduler was told already: [`Scheduler::observe`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous: Option<MeasuredIn>,
    /// Demand per load group, every group of the plan in its order (or none, and
    /// `load_per_phase`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<GroupLoad>,
    /// The feeder's demand per phase, instead of `groups`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_per_phase: Option<PhaseLoad>,
    /// PV available (interval mean, three phases), kW.
    pub pv_avail_kw: f64,
    /// Regulator tap positions as measured (the order of the plant's regulators);
    /// default: the last measured, else the taps solved before the day.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regulator_taps: Option<Vec<f64>>,
}

/// A real-time scheduler: in process ([`Operator`]) or remote.
pub trait Scheduler {
    /// Dispatches the interval of `req`.
    fn dispatch(&mut self, req: &DispatchRequest) -> Result<Dispatch, SchedulerError>;
    /// Takes the measurement of the interval dispatched last (a remote scheduler sends it
    /// with the next request).
    fn observe(&mut self, m: &Measured) -> Result<(), SchedulerError>;
    /// The state the next dispatch depends on, where the scheduler holds it here.
    fn state(&self) -> Option<&RealTimeState>;
    /// Continues from a saved state.
    fn restore(&mut self, state: RealTimeState) -> Result<(), SchedulerError>;
}

/// Everything an [`Operator`] continues from (serde).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OperatorState {
    /// The receding horizon's state.
    pub real_time: RealTimeState,
    /// The regulator taps measured last.
    pub regulator_taps: Option<Vec<f64>>,
}

/// The real-time scheduler behind [`DispatchRequest`]s (module doc).
#[derive(Debug)]
pub struct Operator {
    rt: RealTime,
    nominal: Vec<GroupNominal>,
    pv_kva: f64,
    s_phase_kva: f64,
    taps: usize,
}

fn implausible(field: impl Into<String>, message: impl Into<String>) -> SchedulerError {
    SchedulerError::Implausible {
        field: field.into(),
        message: message.into(),
    }
}

/// Checks a finite number within `lo..=hi`.
fn within(field: &str, x: f64, lo: f64, hi: f64, unit: &str) -> Result<(), SchedulerError> {
    if !x.is_finite() || x < lo || x > hi {
        // (+ 0.0: no `-0` in the message)
        return Err(implausible(
            field,
            format!("{x} {unit} is outside {}..{} {unit}", lo + 0.0, hi + 0.0),
        ));
    }
    Ok(())
}

/// Checks phase k of a demand against its nominal (kW, kvar): the bound of the per-unit
/// load profiles (at most 3 times nominal), with their message.
fn check_load(
    at: &str,
    k: usize,
    load: &PhaseLoad,
    nominal_kw: f64,
    nominal_kvar: f64,
) -> Result<(), SchedulerError> {
    let (max_load, why) = ProfileKind::LoadPerUnit.plausible_max().expect("bounded");
    let f = format!("{at}.p_kw[{k}]");
    if let Err(SchedulerError::Implausible { message, .. }) =
        within(&f, load.p_kw[k], 0.0, max_load * nominal_kw, "kW")
    {
        return Err(implausible(f, format!("{message}: {why}")));
    }
    let qhi = max_load * nominal_kvar.abs().max(nominal_kw);
    within(
        &format!("{at}.q_kvar[{k}]"),
        load.q_kvar[k],
        -qhi,
        qhi,
        "kvar",
    )
}

impl Operator {
    /// The scheduler of the day planned in `da`, covering the within-interval variation
    /// `variation` (margins and reserve: [`RealTime::set_variation`]).
    pub fn new(s: &Scenario, da: DayAhead, variation: Variation) -> Result<Self, SchedulerError> {
        let as_rt = |message: String| {
            SchedulerError::RealTime(Box::new(RealTimeError::Input {
                interval: 0,
                message,
            }))
        };
        let feeder = crate::limits::islanded_feeder(s).map_err(|e| as_rt(e.to_string()))?;
        let groups = crate::day_ahead::groups_for(s, &feeder);
        let nominal =
            groups::nominal_per_phase(&feeder, &groups).map_err(|e| as_rt(e.to_string()))?;
        let mut rt = RealTime::new(s, &feeder, &groups, da).map_err(|e| as_rt(e.to_string()))?;
        rt.set_variation(variation);
        let taps = rt.regulator_count();
        Ok(Self {
            rt,
            nominal,
            pv_kva: s.pv.as_ref().map_or(0.0, |p| p.kva),
            s_phase_kva: s.bess.rating_kva / 3.0,
            taps,
        })
    }

    /// The receding horizon.
    pub fn real_time(&self) -> &RealTime {
        &self.rt
    }

    /// Everything the next request depends on.
    pub fn snapshot(&self) -> OperatorState {
        OperatorState {
            real_time: self.rt.state().clone(),
            regulator_taps: self.rt.measured_taps().map(<[f64]>::to_vec),
        }
    }

    /// Continues from a snapshot.
    pub fn resume(&mut self, st: OperatorState) {
        self.rt.restore(st.real_time);
        match &st.regulator_taps {
            Some(t) => self.rt.set_measured_taps(t),
            None => self.rt.clear_measured_taps(),
        }
    }

    /// The interval index of a request's time.
    pub fn interval_of(&self, time: &str) -> Result<usize, SchedulerError> {
        let times = self.rt.times();
        times.iter().position(|t| t == time).ok_or_else(|| {
            implausible(
                "time",
                format!(
                    "`{time}` is not an interval start of the plan's window ({}..{}, every {} s, local ISO 8601 without offset)",
                    times.first().map_or("", String::as_str),
                    times.last().map_or("", String::as_str),
                    self.rt.day_ahead().problem.dt_s
                ),
            )
        })
    }

    /// The start of the next interval to dispatch (`None`: the day is done).
    pub fn next_time(&self) -> Option<&str> {
        let st = self.rt.state();
        let next = st.next_interval + usize::from(st.pending.is_some());
        self.rt.times().get(next).map(String::as_str)
    }

    /// The groups' demand of a request: as given, or its per-phase demand shared by the
    /// groups' nominal shares.
    fn group_loads<'a>(
        &self,
        req: &'a DispatchRequest,
    ) -> Result<std::borrow::Cow<'a, [GroupLoad]>, SchedulerError> {
        let Some(ph) = &req.load_per_phase else {
            return Ok(std::borrow::Cow::Borrowed(&req.groups));
        };
        if !req.groups.is_empty() {
            return Err(implausible(
                "load_per_phase",
                "give either `groups` or `load_per_phase`, not both",
            ));
        }
        let mut p_tot = [0.0; 3];
        let mut q_tot = [0.0; 3];
        for n in &self.nominal {
            for k in 0..3 {
                p_tot[k] += n.p_kw[k];
                q_tot[k] += n.q_kvar[k];
            }
        }
        for k in 0..3 {
            check_load("load_per_phase", k, ph, p_tot[k], q_tot[k])?;
        }
        let share = |x: f64, part: f64, tot: f64| if tot != 0.0 { x * part / tot } else { 0.0 };
        Ok(std::borrow::Cow::Owned(
            self.nominal
                .iter()
                .map(|n| GroupLoad {
                    name: n.group.name.clone(),
                    p_kw: [0, 1, 2].map(|k| share(ph.p_kw[k], n.p_kw[k], p_tot[k])),
                    q_kvar: [0, 1, 2].map(|k| share(ph.q_kvar[k], n.q_kvar[k], q_tot[k])),
                })
                .collect(),
        ))
    }

    fn check(&self, req: &DispatchRequest) -> Result<Actual, SchedulerError> {
        let da = self.rt.day_ahead();
        let groups = self.group_loads(req)?;
        if groups.len() != self.nominal.len() {
            return Err(implausible(
                "groups",
                format!(
                    "{} groups where the plan has {} ({})",
                    groups.len(),
                    self.nominal.len(),
                    da.group_names.join(", ")
                ),
            ));
        }
        let mut actual = Actual {
            p_kw: Vec::with_capacity(self.nominal.len()),
            q_kvar: Vec::with_capacity(self.nominal.len()),
            multipliers: Vec::with_capacity(self.nominal.len()),
            pv_avail_kw: req.pv_avail_kw,
        };
        for (i, (g, n)) in groups.iter().zip(&self.nominal).enumerate() {
            if g.name != n.group.name {
                return Err(implausible(
                    format!("groups[{i}].name"),
                    format!(
                        "`{}` where the plan's group {i} is `{}`",
                        g.name, n.group.name
                    ),
                ));
            }
            let at = format!("groups[{i}]");
            let load = PhaseLoad {
                p_kw: g.p_kw,
                q_kvar: g.q_kvar,
            };
            for k in 0..3 {
                check_load(&at, k, &load, n.p_kw[k], n.q_kvar[k])?;
            }
            let tot: f64 = n.p_kw.iter().sum();
            actual.multipliers.push(if tot > 0.0 {
                g.p_kw.iter().sum::<f64>() / tot
            } else {
                0.0
            });
            actual.p_kw.push(g.p_kw);
            actual.q_kvar.push(g.q_kvar);
        }
        let (max_pv, _) = ProfileKind::PvPerUnit.plausible_max().expect("bounded");
        within(
            "pv_avail_kw",
            req.pv_avail_kw,
            0.0,
            max_pv * self.pv_kva,
            "kW",
        )?;
        if let Some(t) = &req.regulator_taps {
            if t.len() != self.taps {
                return Err(implausible(
                    "regulator_taps",
                    format!(
                        "{} taps where the plant has {} regulators",
                        t.len(),
                        self.taps
                    ),
                ));
            }
            for (i, x) in t.iter().enumerate() {
                within(&format!("regulator_taps[{i}]"), *x, 0.5, 1.5, "pu")?;
            }
        }
        if let Some(m) = &req.previous {
            self.check_measured(m, "previous.")?;
        }
        Ok(actual)
    }

    fn check_measured(&self, m: &MeasuredIn, at: &str) -> Result<(), SchedulerError> {
        let e_kwh = self.rt.day_ahead().problem.bess.e_kwh;
        within(&format!("{at}soc_kwh"), m.soc_kwh, 0.0, e_kwh, "kWh")?;
        // The inverter's currents are limited: its phase powers stay within a few times
        // the phase rating.
        let s = 3.0 * self.s_phase_kva;
        for k in 0..3 {
            within(&format!("{at}bess_p_kw[{k}]"), m.bess_p_kw[k], -s, s, "kW")?;
            within(
                &format!("{at}bess_q_kvar[{k}]"),
                m.bess_q_kvar[k],
                -s,
                s,
                "kvar",
            )?;
            if let Some(p) = m.bess_p_last_kw {
                within(&format!("{at}bess_p_last_kw[{k}]"), p[k], -s, s, "kW")?;
            }
        }
        if let Some(v) = m.vuf_max_pct {
            within(&format!("{at}vuf_max_pct"), v, 0.0, 100.0, "%")?;
        }
        if let Some(v) = m.s_max_kva {
            within(&format!("{at}s_max_kva"), v, 0.0, s, "kVA")?;
        }
        for (name, v) in [
            ("soc_min_pct", m.soc_min_pct),
            ("soc_max_pct", m.soc_max_pct),
        ] {
            if let Some(v) = v {
                within(&format!("{at}{name}"), v, 0.0, 100.0, "%")?;
            }
        }
        for (i, v) in m.node_voltages.iter().flatten().enumerate() {
            if v.node.trim().is_empty() {
                return Err(implausible(
                    format!("{at}node_voltages[{i}].node"),
                    "names no node",
                ));
            }
            // Per unit of the line-to-neutral base: beyond 0..2 pu it is in volts or kV.
            if !v.vm_pu.is_finite() || !(0.0..=2.0).contains(&v.vm_pu) {
                return Err(implausible(
                    format!("{at}node_voltages[{i}].vm_pu"),
                    format!(
                        "{} pu is outside 0..2 pu: node voltages are per unit of the line-to-neutral base (this looks like V or kV)",
                        v.vm_pu
                    ),
                ));
            }
        }
        if let (Some(lo), Some(hi)) = (m.soc_min_pct, m.soc_max_pct) {
            if lo > hi {
                return Err(implausible(
                    format!("{at}soc_min_pct"),
                    format!("{lo} % is above soc_max_pct {hi} %"),
                ));
            }
        }
        Ok(())
    }
}

impl Scheduler for Operator {
    /// Checks the request (a refused request changes nothing), applies its measurement
    /// of the interval before, dispatches its interval.
    fn dispatch(&mut self, req: &DispatchRequest) -> Result<Dispatch, SchedulerError> {
        let t = self.interval_of(&req.time)?;
        let awaiting = self.rt.state().pending.is_some();
        let expected = self.next_time().unwrap_or("none (the day is done)");
        if Some(req.time.as_str()) != self.next_time() {
            return Err(SchedulerError::OutOfOrder {
                time: req.time.clone(),
                expected: expected.to_string(),
            });
        }
        let actual = self.check(req)?;
        match (&req.previous, awaiting) {
            (None, true) => {
                return Err(implausible(
                    "previous",
                    format!(
                        "the measurement of the interval before ({}) is required",
                        self.rt.times()[t - 1]
                    ),
                ))
            }
            (Some(_), false) => {
                return Err(implausible(
                    "previous",
                    "no dispatched interval is waiting for its measurement",
                ))
            }
            _ => {}
        }
        let before = self.snapshot();
        if let Some(m) = &req.previous {
            let e_kwh = self.rt.day_ahead().problem.bess.e_kwh;
            self.rt.observe(&m.measured(e_kwh));
        }
        if let Some(taps) = &req.regulator_taps {
            self.rt.set_measured_taps(taps);
        }
        self.rt.dispatch(&actual).map_err(|e| {
            self.resume(before);
            SchedulerError::RealTime(Box::new(e))
        })
    }

    fn observe(&mut self, m: &Measured) -> Result<(), SchedulerError> {
        if self.rt.state().pending.is_none() {
            return Err(implausible(
                "previous",
                "no dispatched interval is waiting for its measurement",
            ));
        }
        self.rt.observe(m);
        Ok(())
    }

    fn state(&self) -> Option<&RealTimeState> {
        Some(self.rt.state())
    }

    fn restore(&mut self, state: RealTimeState) -> Result<(), SchedulerError> {
        self.rt.restore(state);
        Ok(())
    }
}

/// A scheduler that takes each interval's measurement with the next request, as a
/// service does: [`Scheduler::observe`] keeps the measurement and [`Scheduler::dispatch`]
/// sends it as the request's `previous` to `inner`. Every request sent is kept in
/// [`Deferred::sent`] (the day's request stream, to replay).
#[derive(Debug)]
pub struct Deferred<S> {
    /// The scheduler the requests go to.
    pub inner: S,
    pending: Option<MeasuredIn>,
    /// Every request sent, in order.
    pub sent: Vec<DispatchRequest>,
}

impl<S: Scheduler> Deferred<S> {
    /// Requests to `inner`.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            pending: None,
            sent: Vec::new(),
        }
    }
}

impl<S: Scheduler> Scheduler for Deferred<S> {
    fn dispatch(&mut self, req: &DispatchRequest) -> Result<Dispatch, SchedulerError> {
        let mut r = req.clone();
        if r.previous.is_none() {
            r.previous = self.pending.take();
        }
        let d = self.inner.dispatch(&r)?;
        self.sent.push(r);
        Ok(d)
    }

    fn observe(&mut self, m: &Measured) -> Result<(), SchedulerError> {
        self.pending = Some(MeasuredIn::of(m));
        Ok(())
    }

    fn state(&self) -> Option<&RealTimeState> {
        None
    }

    fn restore(&mut self, _state: RealTimeState) -> Result<(), SchedulerError> {
        Err(SchedulerError::Remote(
            "a deferred scheduler keeps its state where its requests go".into(),
        ))
    }
}
