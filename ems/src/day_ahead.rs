//! Day-ahead planning with the plant in the loop.
//!
//! 1. The scenario's feeder is islanded and the BESS plant attached ([`plant::bess`]); the
//!    load groups' nominal per-phase demand comes from the feeder's loads, the demand per
//!    interval from the load profile, the PV available from the PV profile.
//! 2. The unbalance limit: `puf` takes the PUF limit of the plant's PUF-VUF sweep on the
//!    feeder at the scenario's VUF limit (or the scenario's own `ems.puf_limit`), on the
//!    basis `ems.puf_basis` names. The default, `meter`, is the BESS phase powers at the
//!    PCC: the problem's own phase powers once the plant's losses are fed back. On `load`
//!    or `inverter` the plant's difference between the meter and that basis per interval
//!    and phase (the grounding transformer's, or minus the output transformer's, phase
//!    powers) is fed back with the losses, and the PUF is constrained on the difference;
//!    `sequence` bounds `||(V2, V0)|| <= VUF_max V1` through the plant's sequence model,
//!    linearised at each interval's operating point.
//! 3. The dispatch problem ([`crate::problem`]) is solved; then every interval's planned
//!    operating point (groups shed, PV curtailed) is solved in the plant's power flow, and
//!    the per-phase losses `loss_k = P_bess,k - (served_k - PV_used / 3)` and the feeder's
//!    own reactive balance `Q_feeder,k = Q_bess,k - served Q_k` (capacitors, line charging,
//!    voltage-dependent loads) are fed back into the problem, which is solved again, until
//!    the plan's BESS P and Q agree with the plant's within 0.5 % of the per-phase rating
//!    (or `ems.coupling_passes` is reached). Each pass also hands the problem the first-order
//!    slopes of those losses and vars in every decision at the plant's point
//!    (`DispatchProblem::loss_slope`, from the plant's sensitivities), and a proximal term
//!    about that point ([`PROXIMAL_WEIGHT`]), so that the passes converge as Newton's
//!    method does and do not swap between equally valued groups. The passes before the
//!    plan is near the plant are solved to a looser tolerance ([`FAR_TOL`]); the block
//!    groups are rounded once it is near ([`NEAR`]), and the rounded plan is the one the
//!    plant confirms. `plan.json` lists every pass (`plant_coupling.per_pass`).
//! 4. With `ems.voltage_in_plan` (the default) the node voltages near a limit enter as
//!    rows linearised at each interval's plant solution ([`VoltagePlan`]), with the BESS
//!    set point a decision, and the passes go on until the plant agrees within
//!    [`VOLTAGE_AGREEMENT_PU`] (at most `ems.voltage_passes`).
//! 5. The unbalance limit is held with the margin of the profiles' own within-interval
//!    load rise ([`crate::variation`]): the limit divided by `1 + r_L`; an interval
//!    whose plant VUF still comes out above it has its own limit tightened by the ratio
//!    (`DispatchProblem::puf_scale`, or the cone's bound) for the next pass.
//! 6. [`confirm`] checks the final plan on the plant: VUF, node voltages, loading, SOC.
//!
//! The result carries, per interval, the plant's own BESS P and Q, PUF, VUF and node
//! voltage range at the planned operating point.
//!
//! ```no_run
//! use ems::{day_ahead, scenario::Scenario};
//! let s = Scenario::from_file("scenarios/ieee123-yyg-gt.toml".as_ref()).unwrap();
//! let d = day_ahead::plan(&s, "profiles/load_ckt24_summer_peak_day.csv".as_ref(),
//!     "profiles/pv_tmy3_greensboro_clear_summer.csv".as_ref(), None).unwrap();
//! println!("shed {:.0} kWh", d.plan.totals.shed_kwh);
//! ```

use crate::groups::{self, GroupDemand, LoadGroup, Phase, ShedMode};
use crate::problem::{
    self, Bess, DispatchProblem, Plan, Ramp, RatingModel, SequenceCone, SolveOptions, TerminalSoc,
    VoltageRow, VsetRange, Weights,
};
use crate::profile::{self, ProfileKind, Resampled, Window};
use crate::scenario::{LimitModel, Scenario};
use crate::variation::Variation;
use crate::voltage::VoltageLimits;
use num_complex::Complex64;
use plant::bess::{self, BessHandles};
use plant::network::Network;
use plant::phasor::PowerFlow;
use plant::unbalance::{self, PlantCase, SequenceModel, SweepSettings};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of day-ahead planning.
#[derive(Debug, thiserror::Error)]
pub enum DayAheadError {
    /// A profile is unreadable or invalid.
    #[error(transparent)]
    Profile(#[from] Box<profile::ProfileError>),
    /// Group definitions do not fit the feeder.
    #[error(transparent)]
    Groups(#[from] Box<groups::GroupError>),
    /// The feeder or the plant could not be built.
    #[error(transparent)]
    Limits(#[from] Box<crate::limits::LimitsError>),
    /// The plant failed at an operating point.
    #[error("plant at interval {interval}: {message}")]
    Plant {
        /// Interval index.
        interval: usize,
        /// Cause.
        message: String,
    },
    /// The problem could not be built or solved.
    #[error(transparent)]
    Problem(#[from] Box<problem::ProblemError>),
    /// The profiles do not cover the window or disagree in length.
    #[error("{0}")]
    Window(String),
}

/// The plant's view of one planned interval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PlantInterval {
    /// BESS active power per phase at the PCC, kW.
    pub p_kw: [f64; 3],
    /// BESS reactive power per phase at the PCC, kvar.
    pub q_kvar: [f64; 3],
    /// PUF of the BESS phase powers at the PCC (the meter basis).
    pub puf: f64,
    /// Net demand per phase at the PCC (loads + losses - PV), kW: the load basis.
    pub p_load_kw: [f64; 3],
    /// The inverter's phase powers, kW: the inverter basis.
    pub p_inverter_kw: [f64; 3],
    /// PUF on the load basis.
    pub puf_load: f64,
    /// PUF on the inverter basis.
    pub puf_inverter: f64,
    /// VUF at the PCC, % (paper definition).
    pub vuf_pct: f64,
    /// Lowest phase-node voltage of the feeder, pu.
    pub v_min_pu: f64,
    /// Highest phase-node voltage of the feeder, pu.
    pub v_max_pu: f64,
    /// Positive-sequence PCC voltage, pu.
    pub v1_pu: f64,
}

/// A day-ahead plan with its plant check.
#[derive(Debug, Clone)]
pub struct DayAhead {
    /// The problem as last solved (with the plant's losses and feeder vars).
    pub problem: DispatchProblem,
    /// The plan.
    pub plan: Plan,
    /// The plant at each planned interval.
    pub plant: Vec<PlantInterval>,
    /// Group names in problem order.
    pub group_names: Vec<String>,
    /// Interval start times (local).
    pub times: Vec<chrono::NaiveDateTime>,
    /// PUF limit enforced (puf model), or the VUF limit's PUF equivalent for reports.
    pub puf_limit: Option<f64>,
    /// VUF limit, %.
    pub vuf_limit_pct: f64,
    /// Limit model.
    pub limit: LimitModel,
    /// Plant-coupling passes made.
    pub passes: usize,
    /// Each pass: what was solved, how far the plant put it, how long it took.
    pub pass_log: Vec<PassLog>,
    /// Largest |P_plan - P_plant| over intervals and phases after the last pass, kW.
    pub coupling_error_kw: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// How the plan's node voltages agree with the plant's (last pass).
    pub voltage_fit: VoltageFit,
    /// Every limit the plant checks on the plan, and whether it confirms it.
    pub confirmation: Confirmation,
    /// The forecast profiles' within-interval variation the plan's margins cover.
    pub variation: Variation,
    /// The VUF the plan holds each interval to, %: the limit times the unbalance factor
    /// `1 / (1 + r_L)` and the interval's tightening from the plant's check.
    pub vuf_plan_pct: Vec<f64>,
}

/// One plant-coupling pass of the day-ahead plan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PassLog {
    /// Its plan has the block groups rounded (a candidate for the last pass).
    pub rounded: bool,
    /// clarabel's tolerance on it.
    pub solver_tol: f64,
    /// Wall time of its solves (with assembly and the plan's check), s.
    pub solve_s: f64,
    /// Its solves, and their interior-point iterations in all.
    pub solves: usize,
    pub solver_iterations: u32,
    /// Wall time of the plant at every interval (and its sensitivities), s.
    pub plant_s: f64,
    /// Largest |P_plan - P_plant| and |Q_plan - Q_plant| per phase, kW and kvar.
    pub p_error_kw: f64,
    pub q_error_kvar: f64,
    /// Largest |plan's linear model - plant| and excess beyond a limit of a
    /// constrained node voltage, pu.
    pub v_disagreement_pu: f64,
    pub v_excess_pu: f64,
    /// Largest plant VUF less the plan's VUF limit (the limit less the margin),
    /// percentage points (negative: every interval within), and the intervals above it.
    pub vuf_over_pct: f64,
    pub vuf_intervals_above: usize,
}

/// The groups of a scenario on its feeder: the scenario's own, the IEEE 123 default when
/// it fits, else one continuous group per phase (every load by its main phase).
pub fn groups_for(s: &Scenario, feeder: &Network) -> Vec<LoadGroup> {
    if let Some(g) = &s.ems.groups {
        return g.clone();
    }
    let ieee = groups::ieee123_default_groups();
    if groups::nominal_per_phase(feeder, &ieee).is_ok() {
        return ieee;
    }
    let mut by_phase: [Vec<String>; 3] = Default::default();
    for l in feeder.loads.iter().filter(|l| l.enabled) {
        let sh = groups::load_phase_shares(l).unwrap_or([1.0 / 3.0; 3]);
        let k = (0..3).max_by(|&a, &b| sh[a].total_cmp(&sh[b])).unwrap_or(0);
        by_phase[k].push(l.name.clone());
    }
    by_phase
        .into_iter()
        .enumerate()
        .filter(|(_, v)| !v.is_empty())
        .map(|(k, loads)| LoadGroup {
            name: format!("phase_{}", Phase::ALL[k].letter()),
            loads,
            phases: None,
            priority: 5.0,
            critical: false,
            shed: ShedMode::Continuous { max_fraction: 1.0 },
        })
        .collect()
}

/// The dispatch window of a scenario on the profile's date.
pub fn window_for(s: &Scenario, p: &profile::Profile) -> Result<Window, DayAheadError> {
    let date = p.default_window().start.date();
    let t = |hm: &str| {
        chrono::NaiveTime::parse_from_str(hm, "%H:%M")
            .map_err(|e| DayAheadError::Window(format!("window time {hm}: {e}")))
    };
    Ok(Window::new(
        date.and_time(t(&s.ems.window_start)?),
        date.and_time(t(&s.ems.window_end)?),
    ))
}

/// The phase nodes (1-3) of every bus with an enabled load (not the sequence model's
/// probes) and of the PCC bus `pcc_bus`, the plant's own buses (`bess_*`, `gt_*`)
/// excluded: [`PlanningPlant::service_nodes`].
fn service_nodes(pf: &PowerFlow, pcc_bus: &str) -> Vec<usize> {
    let mut buses: std::collections::HashSet<String> = pf
        .network()
        .loads
        .iter()
        .filter(|l| l.enabled && !l.name.starts_with("probe_"))
        .map(|l| l.bus1.bus.to_ascii_lowercase())
        .collect();
    buses.insert(pcc_bus.to_ascii_lowercase());
    pf.nodes()
        .iter()
        .enumerate()
        .filter(|(_, n)| {
            (1..=3).contains(&n.node)
                && buses.contains(&n.bus)
                && !n.bus.starts_with("bess_")
                && !n.bus.starts_with("gt_")
        })
        .map(|(i, _)| i)
        .collect()
}

/// The plant for planning: the islanded feeder with the BESS plant, compiled.
#[derive(Debug, Clone)]
pub struct PlanningPlant {
    /// Compiled power flow.
    pub pf: PowerFlow,
    /// BESS handles.
    pub handles: BessHandles,
    /// Per group (problem order): the member loads' indices and rated (W, var).
    pub members: Vec<Vec<(usize, f64, f64)>>,
    /// Rated power per phase of the BESS, kVA.
    pub s_phase_kva: f64,
    /// Zero-power probe loads at the PCC (sequence-model linearisation).
    pub probes: [usize; 3],
    /// The BESS set point the source's EMF is defined at, pu.
    pub v_setpoint0_pu: f64,
    /// The nodes whose voltages count (ANSI C84.1 applies at the points of service):
    /// every phase node (1-3) of a bus with a load, and of the PCC; not the plant's own
    /// buses (BESS, grounding transformer), nor nodes without load, as a regulator's
    /// input on a long feeder. Indices into `pf.nodes()`, in order.
    pub service_nodes: Vec<usize>,
}

impl PlanningPlant {
    /// Builds the plant for the groups.
    pub fn new(
        s: &Scenario,
        feeder: &Network,
        groups: &[LoadGroup],
    ) -> Result<Self, DayAheadError> {
        let mut net = feeder.clone();
        let spec = s.plant_spec();
        let handles = bess::attach(&mut net, &spec).map_err(|e| DayAheadError::Plant {
            interval: 0,
            message: e.to_string(),
        })?;
        let first = net.loads.len();
        for (k, tag) in ["a", "b", "c"].iter().enumerate() {
            net.loads.push(unbalance::probe_load(
                &format!("probe_{tag}"),
                &handles.pcc_bus,
                k as u32 + 1,
                spec.transformer.v_hv_v / 1000.0,
            ));
        }
        let members = groups
            .iter()
            .map(|g| {
                g.loads
                    .iter()
                    .filter_map(|name| {
                        let lower = name.to_ascii_lowercase();
                        net.loads
                            .iter()
                            .position(|l| l.name == lower)
                            .map(|i| (i, net.loads[i].p_w, net.loads[i].q_var))
                    })
                    .collect()
            })
            .collect();
        let mut pf = PowerFlow::new(&net).map_err(|e| DayAheadError::Plant {
            interval: 0,
            message: e.to_string(),
        })?;
        pf.set_max_iterations(100);
        let service_nodes = service_nodes(&pf, &handles.pcc_bus);
        Ok(Self {
            pf,
            handles,
            members,
            s_phase_kva: s.bess.rating_kva / 3.0,
            probes: [first, first + 1, first + 2],
            v_setpoint0_pu: s.bess.v_setpoint_pu,
            service_nodes,
        })
    }

    /// Lowest and highest voltage over [`PlanningPlant::service_nodes`] at the present
    /// solution: (index into `pf.nodes()`, pu) each; `None` without any.
    pub fn service_extremes(&self) -> Option<((usize, f64), (usize, f64))> {
        let (nodes, v) = (self.pf.nodes(), self.pf.voltages());
        let mut it = self
            .service_nodes
            .iter()
            .map(|&i| (i, v[i].norm() / nodes[i].vbase_v));
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), x| {
            (
                if x.1 < lo.1 { x } else { lo },
                if x.1 > hi.1 { x } else { hi },
            )
        }))
    }

    /// Sets the BESS voltage set point (pu of the inverter base) for the next solves.
    pub fn set_v_setpoint(&mut self, v_pu: f64) {
        self.pf
            .set_source_scale(self.handles.vsource, v_pu / self.v_setpoint0_pu);
    }

    /// The BESS voltage set point in force, pu.
    pub fn v_setpoint(&self) -> f64 {
        self.pf.source_scale(self.handles.vsource) * self.v_setpoint0_pu
    }

    /// Solves the plant at an operating point: load multiplier `m` on every member's
    /// rating, each group's shed fraction, PV output (kW, total).
    pub fn solve(
        &mut self,
        interval: usize,
        m: &[f64],
        shed: &[f64],
        pv_kw: f64,
    ) -> Result<PlantInterval, DayAheadError> {
        for (g, mem) in self.members.iter().enumerate() {
            let f = m[g] * (1.0 - shed[g]);
            for &(i, p, q) in mem {
                self.pf.set_load_power(i, p * f, q * f);
            }
        }
        if let Some(pv) = self.handles.pv {
            self.pf
                .set_inverter_power(pv, Complex64::new(pv_kw * 1e3, 0.0));
        }
        self.pf.solve().map_err(|e| DayAheadError::Plant {
            interval,
            message: e.to_string(),
        })?;
        let st = bess::measure(&self.pf, &self.handles).map_err(|e| DayAheadError::Plant {
            interval,
            message: e.to_string(),
        })?;
        let ((_, lo), (_, hi)) = self
            .service_extremes()
            .unwrap_or(((0, f64::INFINITY), (0, f64::NEG_INFINITY)));
        Ok(PlantInterval {
            p_kw: st.p_w.map(|x| x / 1e3),
            q_kvar: st.q_var.map(|x| x / 1e3),
            puf: st.puf,
            p_load_kw: st.p_load_w.map(|x| x / 1e3),
            p_inverter_kw: st.p_inverter_w.map(|x| x / 1e3),
            puf_load: st.puf_load,
            puf_inverter: st.puf_inverter,
            vuf_pct: st.vuf * 100.0,
            v_min_pu: lo,
            v_max_pu: hi,
            v1_pu: st.v1_pu,
        })
    }
}

impl PlantInterval {
    /// The phase powers on a basis, kW.
    pub fn p_basis_kw(&self, basis: crate::scenario::PufBasis) -> [f64; 3] {
        match basis {
            crate::scenario::PufBasis::Load => self.p_load_kw,
            crate::scenario::PufBasis::Meter => self.p_kw,
            crate::scenario::PufBasis::Inverter => self.p_inverter_kw,
        }
    }

    /// The PUF on a basis.
    pub fn puf_on(&self, basis: crate::scenario::PufBasis) -> f64 {
        match basis {
            crate::scenario::PufBasis::Load => self.puf_load,
            crate::scenario::PufBasis::Meter => self.puf,
            crate::scenario::PufBasis::Inverter => self.puf_inverter,
        }
    }
}

/// The PUF limit of the scenario on its `ems.puf_basis`: its own `ems.puf_limit`, or the
/// worst case of the plant's sweep on the feeder at its VUF limit on that basis (every
/// direction and power-factor band, as `gfems table`'s `any` row over the whole range),
/// computed once per plant and program build ([`crate::cache`]).
pub fn puf_limit(s: &Scenario, feeder: &Network) -> Result<f64, DayAheadError> {
    if let Some(p) = s.ems.puf_limit {
        return Ok(p);
    }
    let spec = s.plant_spec();
    let wrap = |e: unbalance::UnbalanceError| DayAheadError::Plant {
        interval: 0,
        message: e.to_string(),
    };
    let settings = SweepSettings::default();
    let basis = s.ems.puf_basis.plant();
    let vuf_limit = s.ems.vuf_limit_pct / 100.0;
    // Everything the limit depends on, in full (the feeder's maps in key order).
    let mut net = feeder.clone();
    let mut maps = format!("{:?}", sorted(std::mem::take(&mut net.bus_kv_base)));
    maps += &format!("{:?}", sorted(std::mem::take(&mut net.load_shape_refs)));
    net.bus_coords.clear();
    let key = format!("{spec:?}|{net:?}|{maps}|{settings:?}|{basis:?}|{vuf_limit:e}");
    crate::cache::Cache::user().f64_or("puf-limit", &key, &mut || {
        let case = PlantCase::feeder(feeder, &spec).map_err(wrap)?;
        let pts = unbalance::sweep(&case, &settings).map_err(wrap)?;
        Ok(unbalance::limits(&pts, vuf_limit, basis, &|_| true).0.puf)
    })
}

/// A map's entries in key order.
fn sorted<V>(m: std::collections::HashMap<String, V>) -> Vec<(String, V)> {
    let mut v: Vec<(String, V)> = m.into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// A profile over the scenario's window, resampled to the dispatch interval `dt` and to
/// the plant step `step_s` (the file read once).
fn resample(
    p: &profile::Profile,
    s: &Scenario,
    dt: f64,
    step_s: f64,
) -> Result<(Resampled, Resampled), DayAheadError> {
    let w = window_for(s, p)?;
    Ok((
        p.resample(&w, dt).map_err(Box::new)?,
        p.resample(&w, step_s).map_err(Box::new)?,
    ))
}

/// The problem for a day from the scenario and resampled profiles (no plant coupling).
pub fn build_problem(
    s: &Scenario,
    feeder: &Network,
    groups: &[LoadGroup],
    load: &Resampled,
    pv: &Resampled,
) -> Result<(DispatchProblem, Vec<GroupDemand>), DayAheadError> {
    if load.len() != pv.len() {
        return Err(DayAheadError::Window(format!(
            "the load profile {} gives {} intervals and the PV profile {} gives {}",
            load.file.display(),
            load.len(),
            pv.file.display(),
            pv.len()
        )));
    }
    let nominal = groups::nominal_per_phase(feeder, groups).map_err(Box::new)?;
    let demand = groups::demand_from_profile(&nominal, load).map_err(Box::new)?;
    let pv_kw = pv
        .pv_available_kw(s.pv.as_ref().map_or(0.0, |p| p.kva))
        .unwrap_or_else(|| vec![0.0; load.len()]);
    let b = &s.bess;
    let mut bess = Bess::new(b.rating_kva, b.energy_kwh);
    bess.soc_min_pct = b.soc_min_pct;
    bess.soc_max_pct = b.soc_max_pct;
    bess.soc_initial_pct = b.soc_initial_pct;
    bess.eta_charge = b.charge_efficiency;
    bess.eta_discharge = b.discharge_efficiency;
    bess.terminal = match s.ems.terminal_soc_pct {
        Some(soc_pct) => TerminalSoc::AtLeast { soc_pct },
        None => TerminalSoc::Free,
    };
    let mut pr = DispatchProblem::from_demand(load.dt_s, &demand, pv_kw, bess);
    pr.start = Some(load.start.format("%Y-%m-%dT%H:%M:%S").to_string());
    pr.rating = match s.ems.rating_polygon_sides {
        0 => RatingModel::Cone,
        n => RatingModel::Polygon { sides: n },
    };
    pr.weights = Weights {
        curtail_per_kwh: s.ems.curtail_per_kwh,
        throughput_per_kwh: s.ems.throughput_per_kwh,
        ramp: if s.ems.ramp_per_kw > 0.0 {
            Ramp::L1 {
                per_kw: s.ems.ramp_per_kw,
            }
        } else {
            Ramp::None
        },
        slack_per_kwh: None,
    };
    Ok((pr, demand))
}

/// The multiplier of each group's nominal demand in interval t (demand / nominal).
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

/// Sequence cone of one interval from the sequence model at the plant's operating point.
pub fn sequence_cone(
    m: &unbalance::SequenceModel,
    s_phase_kva: f64,
    vuf_limit: f64,
) -> SequenceCone {
    let u0 = [
        m.p_w[0] / 1e3,
        m.p_w[1] / 1e3,
        m.p_w[2] / 1e3,
        m.q_var[0] / 1e3,
        m.q_var[1] / 1e3,
        m.q_var[2] / 1e3,
    ];
    let y0 = [m.v2_pu[0], m.v2_pu[1], m.v0_pu[0], m.v0_pu[1]];
    let rows: Vec<[f64; 6]> = m
        .jacobian
        .iter()
        .map(|r| r.map(|x| x / s_phase_kva))
        .collect();
    let offset: Vec<f64> = (0..4)
        .map(|i| y0[i] - (0..6).map(|j| rows[i][j] * u0[j]).sum::<f64>())
        .collect();
    SequenceCone {
        name: "v2_v0_pu".into(),
        rows,
        offset,
        bound: vuf_limit * m.v1_pu,
    }
}

/// Plans a day: reads the profiles, builds and solves the problem with the plant in the
/// loop (module doc). `limit` overrides the scenario's limit model.
pub fn plan(
    s: &Scenario,
    load_csv: &Path,
    pv_csv: &Path,
    limit: Option<LimitModel>,
) -> Result<DayAhead, DayAheadError> {
    let t0 = Instant::now();
    let load = profile::read_profile(load_csv, ProfileKind::LoadPerUnit).map_err(Box::new)?;
    let pv = profile::read_profile(pv_csv, ProfileKind::PvPerUnit).map_err(Box::new)?;
    let mut d = plan_profiles(s, &load, &pv, limit)?;
    d.wall_s = t0.elapsed().as_secs_f64();
    Ok(d)
}

/// Plans a day on profiles already read and checked (a per-unit load and a per-unit PV
/// profile: [`profile::parse_profile`]).
pub fn plan_profiles(
    s: &Scenario,
    load: &profile::Profile,
    pv: &profile::Profile,
    limit: Option<LimitModel>,
) -> Result<DayAhead, DayAheadError> {
    let t0 = Instant::now();
    let limit = limit.unwrap_or(s.ems.limit);
    let feeder = crate::limits::islanded_feeder(s).map_err(Box::new)?;
    let groups = groups_for(s, &feeder);
    let dt = s.ems.interval_s;
    let step_s = s.ems.plant_step_s.min(dt);
    let (load, load_s) = resample(load, s, dt, step_s)?;
    let (pv, pv_s) = resample(pv, s, dt, step_s)?;
    let (mut pr, demand) = build_problem(s, &feeder, &groups, &load, &pv)?;
    let nominal: Vec<[f64; 3]> = groups::nominal_per_phase(&feeder, &groups)
        .map_err(Box::new)?
        .iter()
        .map(|g| g.p_kw)
        .collect();
    // The margin for what varies inside an interval, from the profiles' own steps.
    let nominal_kw: f64 = nominal.iter().flatten().sum();
    let pv_kva = s.pv.as_ref().map_or(0.0, |p| p.kva);
    let variation = Variation::of_steps(
        &load_s
            .single()
            .iter()
            .map(|m| m * nominal_kw)
            .collect::<Vec<_>>(),
        &pv_s
            .pv_available_kw(pv_kva)
            .unwrap_or_else(|| vec![0.0; pv_s.len()]),
        (dt / step_s).round() as usize,
        step_s,
        s.ems.reserve_quantile,
        (s.bess.charge_efficiency, s.bess.discharge_efficiency),
    );
    let factor = variation.unbalance_factor();
    let vuf_limit = s.ems.vuf_limit_pct / 100.0;
    let vuf_plan_pct = s.ems.vuf_limit_pct * factor;
    let puf = match limit {
        LimitModel::Puf => Some(puf_limit(s, &feeder)?),
        LimitModel::Sequence => None,
    };
    pr.puf_max = puf.map(|p| p * factor);
    let mut plant = PlanningPlant::new(s, &feeder, &groups)?;
    let n = pr.intervals();
    let times: Vec<chrono::NaiveDateTime> = (0..n).map(|t| load.interval_start(t)).collect();
    let vplan = VoltagePlan::of(s, &plant);
    if let Some(v) = &vplan {
        pr.vset = Some(v.range);
    }
    let max_passes = s
        .ems
        .coupling_passes
        .max(vplan.as_ref().map_or(0, |_| s.ems.voltage_passes));
    let mut passes = 0;
    let blocks = pr.has_block_groups();
    let mut rounding = !blocks || max_passes <= 1;
    let mut relaxed: Option<problem::Relaxed> = None;
    // The last relaxed pass's plan, while no rounded pass has used it.
    let mut last_relaxed: Option<Plan> = None;
    // The last pass's plant point was far from its plan (or there was none yet).
    let mut far = true;
    let mut seq_models: Vec<Option<SequenceModel>> = vec![None; n];
    // Per interval, the factor on its unbalance limit that the plant's VUF check asked.
    let mut vuf_scale = vec![1.0; n];
    let mut taps: Vec<Vec<f64>> = Vec::with_capacity(n);
    let control0 = plant.pf.network().options.control_mode;
    let mut plan;
    let mut checks;
    let mut err_kw;
    let mut v_fit;
    // Each interval's plant solution of the last pass (the next pass starts from it).
    let mut v_last: Vec<Vec<Complex64>> = Vec::with_capacity(n);
    let mut pass_log = Vec::new();
    loop {
        passes += 1;
        let t_solve = Instant::now();
        // A pass far from the plant only sets the next linearisation point: a looser
        // tolerance. Block groups are rounded once the plan is near the plant: rounding
        // moves the point by a block at most, which this pass's check confirms.
        let tol = |tol: f64| if far { FAR_TOL } else { tol };
        let opts = |t: f64| SolveOptions {
            tol: tol(t),
            ..SolveOptions::default()
        };
        // The tolerance of the pass's last solve (the plan's).
        let solver_tol = tol(if rounding { ROUNDED_TOL } else { RELAXED_TOL });
        plan = match (rounding, relaxed.take()) {
            // The relaxed solve of this same problem, rounded (one re-solve).
            (true, Some(r)) => pr.round(r, &opts(ROUNDED_TOL)).map_err(Box::new)?,
            // Rounded in this pass: at the levels nearest the last relaxed plan (once, in
            // one solve), else relaxed and rounded.
            (true, None) if blocks => {
                let at_levels = match last_relaxed.take() {
                    Some(r) => pr
                        .solve_at_levels(&r, &opts(ROUNDED_TOL))
                        .map_err(Box::new)?,
                    None => None,
                };
                match at_levels {
                    Some(p) => p,
                    None => {
                        let r = pr.solve_relaxed(&opts(RELAXED_TOL)).map_err(Box::new)?;
                        pr.round(r, &opts(ROUNDED_TOL)).map_err(Box::new)?
                    }
                }
            }
            (true, None) => pr.solve_with(&opts(ROUNDED_TOL)).map_err(Box::new)?,
            (false, _) => {
                let r = pr.solve_relaxed(&opts(RELAXED_TOL)).map_err(Box::new)?;
                let p = r.plan().clone();
                relaxed = Some(r);
                last_relaxed = Some(p.clone());
                p
            }
        };
        let solve_s = t_solve.elapsed().as_secs_f64();
        let t_plant = Instant::now();
        // The plant at every interval of the plan. Once the regulators' taps are fixed
        // (node voltages in the plan, after the first pass) the intervals are independent,
        // each started from its own last solution: they run on every core, with the same
        // result on any number of them.
        let ctx = PassContext {
            s,
            pr: &pr,
            plan: &plan,
            demand: &demand,
            nominal: &nominal,
            vplan: vplan.as_ref(),
            taps: &taps,
            first: passes == 1,
            limit,
        };
        let independent = vplan.is_some() && passes > 1;
        let outs: Vec<IntervalPass> = if independent {
            let threads = std::thread::available_parallelism().map_or(1, |k| k.get().min(8));
            let chunk = n.div_ceil(threads).max(1);
            let parts: Vec<Result<Vec<IntervalPass>, DayAheadError>> = std::thread::scope(|sc| {
                let handles: Vec<_> = (0..n)
                    .step_by(chunk)
                    .map(|lo| {
                        let hi = (lo + chunk).min(n);
                        let mut own = plant.clone();
                        let (ctx, v_last, models) = (&ctx, &v_last, &seq_models);
                        sc.spawn(move || {
                            (lo..hi)
                                .map(|t| {
                                    own.pf.set_voltages(&v_last[t]);
                                    ctx.interval(&mut own, t, models[t].clone())
                                })
                                .collect()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a plant pass thread panicked"))
                    .collect()
            });
            let mut all = Vec::with_capacity(n);
            for p in parts {
                all.extend(p?);
            }
            all
        } else {
            (0..n)
                .map(|t| ctx.interval(&mut plant, t, seq_models[t].clone()))
                .collect::<Result<_, _>>()?
        };
        checks = Vec::with_capacity(n);
        let mut loss = Vec::with_capacity(n);
        let mut qf = Vec::with_capacity(n);
        let mut offsets = Vec::with_capacity(n);
        let mut cones = Vec::new();
        let mut vrows = Vec::with_capacity(n);
        let mut slopes = Vec::with_capacity(n);
        err_kw = 0.0f64;
        v_fit = VoltageFit::new();
        let mut err_kvar = 0.0f64;
        v_last.clear();
        for (t, o) in outs.into_iter().enumerate() {
            if let Some(tp) = o.taps {
                taps.push(tp);
            }
            if let Some(rows) = o.vrows {
                vrows.push(rows);
            }
            v_fit.merge(&o.fit);
            err_kw = err_kw.max(o.err_kw);
            err_kvar = err_kvar.max(o.err_kvar);
            if let Some(m) = &o.model {
                cones.push(sequence_cone(
                    m,
                    plant.s_phase_kva,
                    vuf_limit * factor * vuf_scale[t],
                ));
            }
            seq_models[t] = o.model;
            slopes.push(Some(o.slope));
            offsets.push(o.offset);
            loss.push(o.loss);
            qf.push(o.qf);
            checks.push(o.st);
            v_last.push(o.v);
        }
        // Converged when the plan's P and Q both agree with the plant's (and its node
        // voltages, when they are in the plan).
        // Every interval's plant VUF within the plan's limit (the limit less the margin);
        // an interval above it has the limit its plan holds tightened by the ratio, so
        // that the same plan-plant difference next pass lands on the plan's limit (the
        // check is against the plan's limit itself, not the tightened one: against that a
        // constant difference is chased pass after pass).
        let mut vuf_ok = true;
        let mut vuf_over = f64::NEG_INFINITY;
        let mut vuf_above = 0;
        for (t, st) in checks.iter().enumerate() {
            vuf_over = vuf_over.max(st.vuf_pct - vuf_plan_pct);
            if st.vuf_pct > vuf_plan_pct * (1.0 + 1e-3) {
                vuf_above += 1;
                vuf_ok = false;
                vuf_scale[t] = (vuf_scale[t] * 0.998 * vuf_plan_pct / st.vuf_pct).max(0.5);
            }
        }
        pass_log.push(PassLog {
            rounded: rounding,
            solver_tol,
            solve_s,
            solves: plan.solver.statuses.len(),
            solver_iterations: plan.solver.iterations,
            plant_s: t_plant.elapsed().as_secs_f64(),
            p_error_kw: err_kw,
            q_error_kvar: err_kvar,
            v_disagreement_pu: v_fit.disagreement_pu,
            v_excess_pu: v_fit.excess_pu,
            vuf_over_pct: vuf_over,
            vuf_intervals_above: vuf_above,
        });
        // Before the block groups are rounded, to half the tolerance: rounding moves the
        // point by a block, and the rounded plan is held to the whole.
        let full_tol = COUPLING_TOL * plant.s_phase_kva;
        let coupling_tol = full_tol * if rounding { 1.0 } else { 0.5 };
        let err = err_kw.max(err_kvar);
        let converged = err <= coupling_tol && v_fit.confirmed() && vuf_ok;
        if rounding && (converged || passes >= max_passes) {
            break;
        }
        if converged {
            // The problem stays as it is: the next pass rounds its relaxed solve.
            rounding = true;
            continue;
        }
        far = err > FAR * full_tol;
        // Near the plant the next pass is a rounded one ([`NEAR`]), and so is the last
        // pass allowed.
        let near = err <= NEAR * full_tol
            && v_fit.disagreement_pu <= VOLTAGE_AGREEMENT_PU
            && v_fit.excess_pu <= NEAR_EXCESS_PU
            && vuf_ok;
        rounding |= near || passes + 1 >= max_passes;
        relaxed = None;
        if limit == LimitModel::Puf {
            pr.puf_scale = vuf_scale.clone();
        }
        pr.loss_kw = loss;
        pr.q_feeder_kvar = qf;
        pr.loss_slope = slopes;
        pr.proximal_weight = PROXIMAL_WEIGHT;
        if s.ems.puf_basis != crate::scenario::PufBasis::Meter {
            pr.puf_offset_kw = offsets;
        }
        if limit == LimitModel::Sequence {
            pr.sequence = cones;
        }
        if vplan.is_some() {
            pr.voltage = vrows;
            plant.pf.set_control_mode(plant::network::ControlMode::Off);
        }
    }
    plant.pf.set_control_mode(control0);
    plant.set_v_setpoint(s.bess.v_setpoint_pu);
    let confirmation = confirm(s, &pr, &plan, &checks, &times, vplan.is_some());
    Ok(DayAhead {
        confirmation,
        problem: pr,
        plan,
        plant: checks,
        group_names: groups.iter().map(|g| g.name.clone()).collect(),
        times,
        puf_limit: puf,
        vuf_limit_pct: s.ems.vuf_limit_pct,
        limit,
        passes,
        pass_log,
        coupling_error_kw: err_kw,
        voltage_fit: v_fit,
        wall_s: t0.elapsed().as_secs_f64(),
        variation,
        vuf_plan_pct: vuf_scale.iter().map(|f| vuf_plan_pct * f).collect(),
    })
}

/// What one plant pass of the day-ahead loop reads (the plan of the pass and the data
/// it was solved on).
struct PassContext<'a> {
    s: &'a Scenario,
    pr: &'a DispatchProblem,
    plan: &'a Plan,
    demand: &'a [GroupDemand],
    nominal: &'a [[f64; 3]],
    vplan: Option<&'a VoltagePlan>,
    /// Each interval's regulator taps from the first pass (empty during it).
    taps: &'a [Vec<f64>],
    /// The first pass: the regulators act, and their taps are recorded.
    first: bool,
    limit: LimitModel,
}

/// One interval of a plant pass.
struct IntervalPass {
    st: PlantInterval,
    /// The regulators' taps (first pass).
    taps: Option<Vec<f64>>,
    /// The interval's voltage rows, re-linearised at the plant's point.
    vrows: Option<Vec<VoltageRow>>,
    fit: VoltageFit,
    /// Per phase: the plant's BESS P less the plan's net demand (losses), kW; Q, kvar.
    loss: [f64; 3],
    qf: [f64; 3],
    /// Largest plan-plant difference of the BESS P (kW) and Q (kvar) per phase.
    err_kw: f64,
    err_kvar: f64,
    /// The interval's sequence model (kept or taken anew).
    model: Option<SequenceModel>,
    /// The PUF basis's offsets from the meter, kW.
    offset: [f64; 3],
    /// The plant's solution.
    v: Vec<Complex64>,
    /// The losses' slope at the plant's point.
    slope: problem::LossSlope,
}

/// The slope of interval `t`'s losses and feeder Q (what the BESS's meter power differs
/// from the balance's served demand and PV by) at the plant's point `lin`, reached at
/// shed fractions `x0`, curtailment `c0_kw` and set point `vset0_pu`: the meter's
/// response to each decision less the balance's own (`-demand` per unit shed, `+1/3`
/// per kW curtailed).
fn loss_slope(
    pr: &DispatchProblem,
    t: usize,
    lin: &crate::voltage::Linearised,
    x0: &[f64],
    c0_kw: f64,
    vset0_pu: f64,
) -> problem::LossSlope {
    let kw = |s: &[Complex64; 3]| s.map(|x| x.re / 1e3);
    let kvar = |s: &[Complex64; 3]| s.map(|x| x.im / 1e3);
    let third = 1.0 / 3.0;
    // Shedding all of a group takes its demand off the balance: the meter's change
    // less that is the losses'.
    let (dp_shed_kw, dq_shed_kvar) = pr
        .groups
        .iter()
        .zip(&lin.ds_shed)
        .map(|(g, ds)| {
            let (p, q) = (kw(ds), kvar(ds));
            (
                [0, 1, 2].map(|k| p[k] + g.p_kw[t][k]),
                [0, 1, 2].map(|k| q[k] + g.q_kvar[t][k]),
            )
        })
        .unzip();
    problem::LossSlope {
        x0: x0.to_vec(),
        c0_kw,
        vset0_pu,
        dp_shed_kw,
        dq_shed_kvar,
        dp_curtail: kw(&lin.ds_curtail).map(|d| d - third),
        dq_curtail: kvar(&lin.ds_curtail),
        dp_vset_kw: kw(&lin.ds_vset),
        dq_vset_kvar: kvar(&lin.ds_vset),
    }
}

impl PassContext<'_> {
    /// Solves interval `t` of the plan on `plant` (from its present voltages), with the
    /// interval's sequence model of the last pass `model`.
    fn interval(
        &self,
        plant: &mut PlanningPlant,
        t: usize,
        model: Option<SequenceModel>,
    ) -> Result<IntervalPass, DayAheadError> {
        let (s, pr, plan) = (self.s, self.pr, self.plan);
        let m = multipliers(self.demand, self.nominal, t);
        let shed: Vec<f64> = plan.shed_fraction.iter().map(|g| g[t]).collect();
        let pv_used = pr.pv_avail_kw[t] - plan.curtail_kw[t];
        let vset_t = plan.vset_pu.get(t).copied().unwrap_or(s.bess.v_setpoint_pu);
        plant.set_v_setpoint(vset_t);
        // The regulators act on the first pass; later passes keep each interval's taps
        // from it, so that the voltage linearisation is of the network the plan sees
        // (the plan knows the regulators' positions).
        if self.vplan.is_some() && !self.first {
            plant
                .pf
                .set_tap_positions(&self.taps[t])
                .map_err(|e| DayAheadError::Plant {
                    interval: t,
                    message: e.to_string(),
                })?;
        }
        let st = plant.solve(t, &m, &shed, pv_used)?;
        let taps = self.first.then(|| plant.pf.tap_positions());
        let mut fit = VoltageFit::new();
        // The sensitivities at the plant's point: the voltage rows (when node voltages
        // are in the plan) and the losses' slope.
        let nodes = self.vplan.map_or(&[][..], |v| &v.nodes[..]);
        let lin = crate::voltage::linearise(plant, nodes, &m, &shed);
        let vrows = self.vplan.map(|v| {
            let old = pr.voltage.get(t).map_or(&[][..], |r| &r[..]);
            v.relinearise(&lin, old, &shed, plan.curtail_kw[t], vset_t, &mut fit)
        });
        let slope = loss_slope(pr, t, &lin, &shed, plan.curtail_kw[t], vset_t);
        let mut out = IntervalPass {
            st,
            taps,
            vrows,
            fit,
            loss: [0.0; 3],
            qf: [0.0; 3],
            err_kw: 0.0,
            err_kvar: 0.0,
            model: None,
            offset: [0.0; 3],
            v: Vec::new(),
            slope,
        };
        let st = &out.st;
        let (served, served_q) = pr.served(t, &shed);
        for k in 0..3 {
            out.loss[k] = st.p_kw[k] - (served[k] - pv_used / 3.0);
            out.qf[k] = st.q_kvar[k] - served_q[k];
            out.err_kw = out.err_kw.max((st.p_kw[k] - plan.p_kw[t][k]).abs());
            out.err_kvar = out.err_kvar.max((st.q_kvar[k] - plan.q_kvar[t][k]).abs());
        }
        if self.limit == LimitModel::Sequence {
            // The interval's model stands while the plant's point stays within
            // SEQUENCE_REUSE of where it was taken (the plant's VUF is checked at every
            // pass all the same).
            let d = SEQUENCE_REUSE * plant.s_phase_kva;
            let near = model.as_ref().is_some_and(|m: &SequenceModel| {
                (0..3).all(|k| {
                    (m.p_w[k] / 1e3 - st.p_kw[k]).abs() <= d
                        && (m.q_var[k] / 1e3 - st.q_kvar[k]).abs() <= d
                })
            });
            out.model = if near {
                model
            } else {
                Some(
                    unbalance::sequence_model_incremental(&plant.pf, &plant.handles, plant.probes)
                        .map_err(|e| DayAheadError::Plant {
                            interval: t,
                            message: e.to_string(),
                        })?,
                )
            };
        }
        let b = out.st.p_basis_kw(s.ems.puf_basis);
        out.offset = [0, 1, 2].map(|k| out.st.p_kw[k] - b[k]);
        out.v = plant.pf.voltages().to_vec();
        Ok(out)
    }
}

/// Default profile paths of a scenario (its `ems.load_profile`/`pv_profile`, else the
/// shipped summer day).
pub fn default_profiles(s: &Scenario) -> (PathBuf, PathBuf) {
    let load = s
        .ems
        .load_profile
        .as_ref()
        .map(|p| s.resolve(p))
        .unwrap_or_else(|| s.resolve(Path::new("../profiles/load_ckt24_summer_peak_day.csv")));
    let pv = s
        .ems
        .pv_profile
        .as_ref()
        .map(|p| s.resolve(p))
        .unwrap_or_else(|| s.resolve(Path::new("../profiles/pv_tmy3_greensboro_clear_summer.csv")));
    (load, pv)
}

/// Price per pu^2 of a BESS set point away from its nominal, per interval (objective
/// units). At 0.05 pu off nominal it is 0.025 for the interval and its margin 1 per pu:
/// 0.001 pu of node voltage by the set point then costs 0.001, by shedding (some 1e-4 pu
/// per kW at the far ends) about 0.8 (10 kW for an interval at priority 1), so the set
/// point moves before any load is shed and rests at nominal otherwise. It is large
/// enough for the solver to resolve: at 0.01 per pu^2 a whole day's set points weigh
/// less than its tolerance, and the interior-point iterations wander among set points of
/// equal cost (43 iterations a solve on the default day against 19).
pub const VSET_COST_PER_PU2: f64 = 10.0;

/// An interval's sequence model is taken again when the plant's BESS P or Q on a phase
/// has moved more than this from where it was taken, pu of the per-phase rating. On the
/// default day with `sequence` the plan's plant VUF differs from taking every model anew
/// by 2.8e-8 points at most, and its served energy not at all.
const SEQUENCE_REUSE: f64 = 1e-3;

/// The plan's per-phase P and Q agree with the plant's within this, pu of the per-phase
/// rating (the day-ahead passes, and the real-time coupling of the present interval).
pub const COUPLING_TOL: f64 = 0.005;

/// clarabel's tolerance on the relaxed passes before the plan and the plant agree: they
/// only set the next linearisation point, whose own error is 1e-3 pu and more.
pub const RELAXED_TOL: f64 = 1e-6;

/// clarabel's tolerance on a rounded pass, whose plan may be the last.
pub const ROUNDED_TOL: f64 = 1e-8;

/// A pass whose plant P or Q error is above `FAR` times [`COUPLING_TOL`] is far from
/// the plant: the next pass is solved to [`FAR_TOL`] (on the default day, the first
/// two, 47 and 8 kW apart, against the 3.3 kW tolerance).
pub const FAR: f64 = 4.0;

/// clarabel's tolerance on the first pass and on a pass after a far one: its plan only
/// sets the next linearisation point, some kW from where the plant will put it (on the
/// default day, 11 and 14 interior-point iterations against 15 and 19 at
/// [`RELAXED_TOL`]).
pub const FAR_TOL: f64 = 1e-4;

/// Within `NEAR` times [`COUPLING_TOL`] (and the voltages within
/// [`VOLTAGE_AGREEMENT_PU`] of the model and [`NEAR_EXCESS_PU`] of their limits, the VUF
/// within its limit), the next pass is a rounded one: it fixes the block groups at the
/// levels nearest this pass's relaxed plan and solves once
/// ([`DispatchProblem::solve_at_levels`]; relaxed and rounded if that does not apply).
/// A pass near the plant typically lands within the tolerance (on the default day
/// 3.7 kvar after the third pass, 0.4 kvar after the fourth; on the winter load and PV
/// 6.4 kW after the third, 0.5 kW after the fourth), so its plan is the last. Of 24
/// day-ahead plans (the three load and two clear-sky PV profiles, default and pf08c,
/// both limits) 21 end after four passes and 3 after five (at 1.5 times the tolerance,
/// 14 and 10).
pub const NEAR: f64 = 2.0;

/// The largest voltage excess beyond a limit of a pass near the plant, pu.
pub const NEAR_EXCESS_PU: f64 = 0.005;

/// Weight of the proximal term about each interval's linearisation point
/// ([`DispatchProblem::proximal_weight`]): a shed fraction moved by 0.1 costs 1/2000 of
/// its group's whole value, so a move worth 1 % of it goes a tenth of the way per pass.
/// On the default day with the passes solved to 1e-5, without it the plan swapped groups
/// of one priority pass after pass and ended 2.6 kW from the plant after 8 passes; with
/// it, 0.1 kW after 4.
pub const PROXIMAL_WEIGHT: f64 = 0.1;

/// Plan and plant agree on a constrained node within this, pu.
pub const VOLTAGE_AGREEMENT_PU: f64 = 0.002;

/// The voltage part of a plan: which nodes, which limits, the set point's range.
#[derive(Debug, Clone)]
pub struct VoltagePlan {
    /// Constrained nodes.
    pub nodes: Vec<(usize, String)>,
    /// Limits.
    pub limits: VoltageLimits,
    /// The set point as a decision.
    pub range: VsetRange,
    /// The limits the plant is checked against (range A), pu.
    pub range_a: (f64, f64),
}

/// How far the plant's node voltages are from the plan's model and from the limits.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct VoltageFit {
    /// Largest |plan's linear model - plant| on a constrained node, pu.
    pub disagreement_pu: f64,
    /// Largest excursion of a constrained node beyond its limit on the plant, pu.
    pub excess_pu: f64,
    /// Lowest constrained node voltage on the plant, pu.
    pub v_min_pu: f64,
    /// Highest constrained node voltage on the plant, pu.
    pub v_max_pu: f64,
    /// Rows in the plan (over all intervals).
    pub rows: usize,
}

impl VoltageFit {
    /// Nothing seen yet (the extremes start at the opposite infinities).
    pub fn new() -> Self {
        Self {
            v_min_pu: f64::INFINITY,
            v_max_pu: f64::NEG_INFINITY,
            ..Self::default()
        }
    }

    /// Takes in the fit of other intervals.
    pub fn merge(&mut self, o: &VoltageFit) {
        self.disagreement_pu = self.disagreement_pu.max(o.disagreement_pu);
        self.excess_pu = self.excess_pu.max(o.excess_pu);
        self.v_min_pu = self.v_min_pu.min(o.v_min_pu);
        self.v_max_pu = self.v_max_pu.max(o.v_max_pu);
        self.rows += o.rows;
    }

    /// True when the plant confirms the plan's voltages: within the limits (to 1e-4 pu)
    /// and within [`VOLTAGE_AGREEMENT_PU`] of the plan's model.
    pub fn confirmed(&self) -> bool {
        self.excess_pu <= 1e-4 && self.disagreement_pu <= VOLTAGE_AGREEMENT_PU
    }
}

impl VoltagePlan {
    /// The scenario's voltage plan on `plant`, or `None` when `ems.voltage_in_plan` is
    /// off.
    pub fn of(s: &Scenario, plant: &PlanningPlant) -> Option<Self> {
        s.ems.voltage_in_plan.then(|| Self {
            nodes: crate::voltage::constrained_nodes(plant),
            // The plan keeps the agreement tolerance inside the limits where it can (a
            // soft margin), so that a plant within it of the plan is within them.
            limits: VoltageLimits {
                lo_pu: s.ems.v_min_pu,
                hi_pu: s.ems.v_max_pu,
                screen_pu: s.ems.voltage_screen_pu,
                margin_pu: VOLTAGE_AGREEMENT_PU,
            },
            range_a: (s.ems.v_min_pu, s.ems.v_max_pu),
            range: VsetRange {
                min_pu: s.bess.v_setpoint_min_pu,
                max_pu: s.bess.v_setpoint_max_pu,
                nominal_pu: s.bess.v_setpoint_pu,
                per_pu2: VSET_COST_PER_PU2,
            },
        })
    }

    /// At the plant's linearisation `lin` of an interval planned with `old` rows at
    /// decision (`x`, `c_kw`, `vset_pu`): records the fit in `fit` and returns the new
    /// rows (every node near or beyond a limit, and every node already constrained).
    pub fn relinearise(
        &self,
        lin: &crate::voltage::Linearised,
        old: &[VoltageRow],
        x: &[f64],
        c_kw: f64,
        vset_pu: f64,
        fit: &mut VoltageFit,
    ) -> Vec<VoltageRow> {
        for &v in &lin.v_pu {
            fit.excess_pu = fit
                .excess_pu
                .max(self.range_a.0 - v)
                .max(v - self.range_a.1);
            fit.v_min_pu = fit.v_min_pu.min(v);
            fit.v_max_pu = fit.v_max_pu.max(v);
        }
        for r in old {
            if let Some(n) = lin.nodes.iter().position(|(_, name)| *name == r.node) {
                let pred = r.predict(x, c_kw, vset_pu);
                fit.disagreement_pu = fit.disagreement_pu.max((pred - lin.v_pu[n]).abs());
            }
        }
        let keep: Vec<String> = old.iter().map(|r| r.node.clone()).collect();
        let rows = crate::voltage::rows(
            lin,
            &self.limits,
            x,
            c_kw,
            vset_pu,
            self.range.nominal_pu,
            &keep,
        );
        fit.rows += rows.len();
        rows
    }
}

/// One limit the plant checks on a plan: its worst value, where and when, and the
/// margin left (negative: broken).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantCheck {
    /// What (`vuf`, `voltage_min`, `voltage_max`, `loading`, `soc_min`, `soc_max`).
    pub limit: String,
    /// The limit, in `unit`.
    pub limit_value: f64,
    /// The worst value the plant gives over the plan, in `unit`.
    pub worst: f64,
    /// Unit.
    pub unit: String,
    /// Interval of the worst value.
    pub interval: usize,
    /// Its start (local ISO 8601).
    pub time: String,
    /// Limit minus worst, signed so that a negative margin is a broken limit.
    pub margin: f64,
    /// Whether this limit counts for the plan's confirmation (node voltages only when
    /// they are in the plan, `ems.voltage_in_plan`).
    pub confirms: bool,
}

/// The plant's verdict on a plan.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Confirmation {
    /// Every counted limit holds on the plant (to the plant coupling's tolerance).
    pub confirmed: bool,
    /// Every limit checked.
    pub checks: Vec<PlantCheck>,
    /// Why not, one line per broken limit.
    pub reasons: Vec<String>,
}

/// The plant's check of a plan (module doc): VUF, node voltages, loading (|S| per phase
/// against S/3, to the coupling tolerance) and SOC, each at its worst interval.
pub fn confirm(
    s: &Scenario,
    pr: &DispatchProblem,
    plan: &Plan,
    plant: &[PlantInterval],
    times: &[chrono::NaiveDateTime],
    voltage_in_plan: bool,
) -> Confirmation {
    let time = |t: usize| {
        times
            .get(t)
            .map(|x| x.format("%Y-%m-%dT%H:%M:%S").to_string())
            .unwrap_or_default()
    };
    let s3 = pr.bess.phase_rating_kva();
    let worst_of = |f: &dyn Fn(usize) -> f64, max: bool| -> (usize, f64) {
        (0..plant.len()).map(|t| (t, f(t))).fold(
            (
                0,
                if max {
                    f64::NEG_INFINITY
                } else {
                    f64::INFINITY
                },
            ),
            |a, b| {
                if (max && b.1 > a.1) || (!max && b.1 < a.1) {
                    b
                } else {
                    a
                }
            },
        )
    };
    let mut checks = Vec::new();
    let mut add = |limit: &str,
                   lim: f64,
                   (t, w): (usize, f64),
                   unit: &str,
                   upper: bool,
                   tol: f64,
                   confirms: bool| {
        let margin = if upper { lim - w } else { w - lim };
        checks.push((
            PlantCheck {
                limit: limit.into(),
                limit_value: lim,
                worst: w,
                unit: unit.into(),
                interval: t,
                time: time(t),
                margin,
                confirms,
            },
            tol,
        ));
    };
    add(
        "vuf",
        s.ems.vuf_limit_pct,
        worst_of(&|t| plant[t].vuf_pct, true),
        "%",
        true,
        1e-6,
        true,
    );
    add(
        "voltage_min",
        s.ems.v_min_pu,
        worst_of(&|t| plant[t].v_min_pu, false),
        "pu",
        false,
        1e-4,
        voltage_in_plan,
    );
    add(
        "voltage_max",
        s.ems.v_max_pu,
        worst_of(&|t| plant[t].v_max_pu, true),
        "pu",
        true,
        1e-4,
        voltage_in_plan,
    );
    add(
        "loading",
        s3,
        worst_of(
            &|t| {
                (0..3)
                    .map(|k| plant[t].p_kw[k].hypot(plant[t].q_kvar[k]))
                    .fold(0.0, f64::max)
            },
            true,
        ),
        "kVA",
        true,
        // The plan's P and Q each agree with the plant's to the coupling tolerance of
        // the phase rating, so |S| to sqrt(2) times it.
        std::f64::consts::SQRT_2 * COUPLING_TOL * s3,
        true,
    );
    let soc = |t: usize| plan.soc_pct.get(t + 1).copied().unwrap_or(f64::NAN);
    add(
        "soc_min",
        pr.bess.soc_min_pct,
        worst_of(&soc, false),
        "%",
        false,
        1e-3,
        true,
    );
    add(
        "soc_max",
        pr.bess.soc_max_pct,
        worst_of(&soc, true),
        "%",
        true,
        1e-3,
        true,
    );
    let mut out = Confirmation {
        confirmed: true,
        ..Default::default()
    };
    for (c, tol) in checks {
        if c.margin < -tol {
            let line = format!(
                "{} {:.4} {} at {} (interval {}) beyond its limit {:.4}{}",
                c.limit,
                c.worst,
                c.unit,
                c.time,
                c.interval,
                c.limit_value,
                if c.confirms {
                    ""
                } else {
                    " (not planned: ems.voltage_in_plan is off)"
                }
            );
            if c.confirms {
                out.confirmed = false;
            }
            out.reasons.push(line);
        }
        out.checks.push(c);
    }
    out
}
