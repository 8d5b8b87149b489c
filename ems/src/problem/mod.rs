//! The day-ahead dispatch problem: PV curtailment, load shedding per group and BESS power
//! per phase over the planning window, as an LP/QP/SOCP solved with clarabel.
//!
//! The solver core sees plain data only ([`DispatchProblem`]): per-interval demand per
//! group and phase, PV available, losses and the feeder's own reactive balance per phase
//! (from the plant, default 0), the BESS parameters and the limits. Nothing here depends on
//! the plant model.
//!
//! # Formulation
//!
//! Intervals t = 0..T-1 of length dt (h), phases k in {a, b, c}, groups g. Data: demand
//! `D^P[g,t,k]` (kW), `D^Q[g,t,k]` (kvar), PV available `PV[t]` (kW, balanced: PV/3 per
//! phase), losses `L[t,k]` (kW), the feeder's reactive consumption `Qf[t,k]` (kvar; line
//! reactive losses minus capacitors and line charging), BESS rating S (kVA), capacity E
//! (kWh), efficiencies eta_c, eta_d. Variables:
//!
//! | variable | meaning | bounds |
//! |---|---|---|
//! | `c[t]` | PV curtailed, kW | `0..=PV[t]` |
//! | `x[g,t]` | fraction of group g shed | 0..=max_fraction (critical: fixed 0; block groups: relaxed, then rounded and fixed) |
//! | `P[t,k]`, `Q[t,k]` | BESS output per phase (positive = to the feeder) | free |
//! | `ch[t]`, `dis[t]` | charge and discharge power, kW | >= 0 |
//! | `e[t]`, t = 1..T | stored energy at the end of interval t-1, kWh | E soc_min .. E soc_max |
//!
//! ```text
//! minimise  sum_t dt [ sum_g w_g x[g,t] sum_k D^P[g,t,k] + w_c c[t] + w_cd (ch[t] + dis[t]) ]
//!           + ramp( P[t,k] - P[t-1,k] )                       (L1: w_r |.|, or quadratic: w_r (.)^2)
//! subject to, for every t and k:
//!   P[t,k] = sum_g (1 - x[g,t]) D^P[g,t,k] - (PV[t] - c[t]) / 3 + L[t,k]      (P balance)
//!   Q[t,k] = sum_g (1 - x[g,t]) D^Q[g,t,k] + Qf[t,k]                           (Q balance)
//!   P[t,a] + P[t,b] + P[t,c] = dis[t] - ch[t]                                  (DC side)
//!   e[t+1] = e[t] + dt (eta_c ch[t] - dis[t] / eta_d),  e[0] = E soc_initial    (SOC dynamics)
//!   E soc_min <= e[t] <= E soc_max;  e[T] >= E soc_final (or = , or free)      (SOC)
//!   || (P[t,k], Q[t,k]) ||_2 <= S / 3                                           (rating, cone)
//!     or  cos(th_i) P + sin(th_i) Q <= (S/3) cos(pi/n),  th_i = (2i+1) pi / n    (rating, inscribed n-gon)
//!   -PUF_max S/3 <= P[t,k] - (P[t,a] + P[t,b] + P[t,c]) / 3 <= PUF_max S/3      (PUF, linear)
//!   || M_t [P[t,.]; Q[t,.]] + m_t ||_2 <= bound_t                                (sequence-model cone, optional)
//! ```
//!
//! The n-gon is inscribed in the rating circle, so a polygon plan never exceeds the
//! rating; it gives away at most a fraction 1 - cos(pi/n) of it (1.9 % at n = 16, 0.48 %
//! at n = 32). With the polygon, the PUF limit and the L1 ramp the problem is an LP (the
//! linear variant that `bench/highs_lp.py` checks against HiGHS).
//!
//! Everything is scaled internally to per unit of the per-phase rating S/3 (energy in
//! pu-h), so that the interior-point iterations see O(1) numbers.
//!
//! # Simultaneous charge and discharge
//!
//! The throughput term `w_cd (ch + dis)` makes it suboptimal. Reducing a simultaneous
//! pair by (d_c, d_d) with d_d = eta_c eta_d d_c keeps the SOC trajectory, frees
//! d_c (1 - eta_c eta_d) of net power that curtailment (or less shedding) absorbs, and
//! changes the cost by `dt d_c [w_c (1 - eta_c eta_d) - w_cd (1 + eta_c eta_d)]`, which is
//! negative when `w_cd > w_c (1 - eta_c eta_d) / (1 + eta_c eta_d)`; [`Weights::default`]
//! satisfies it for efficiencies down to 0.82 each (and [`DispatchProblem::validate`]
//! rejects weights that do not). `w_cd < w_c` keeps storing surplus PV cheaper than
//! curtailing it. The returned plan takes `ch`, `dis` from the net DC power, and reports
//! the solver's largest `min(ch, dis)` in [`Plan::max_simultaneous_kw`] (the tests show it
//! is below 1e-6 of the rating).
//!
//! # Discrete blocks
//!
//! Groups with [`ShedMode::Blocks`] are first relaxed to a continuous fraction. Then, in
//! descending priority (the most valuable groups first, so the cheaper groups absorb the
//! rounding), the block groups of each priority level have their fractions rounded to
//! the nearest admissible level (a sum of blocks; ties to the lower), fixed, and the
//! problem re-solved (one re-solve per priority level); if the re-solve is infeasible the
//! level's groups are rounded up instead. [`Plan::rounding`] reports the objective gap to the
//! relaxed optimum.
//!
//! # When the day cannot be served
//!
//! A problem that clarabel reports primal infeasible (or that fails to converge) is solved
//! again with non-negative slack variables on the SOC bounds, the terminal SOC, the PUF
//! limit, the rating and the sequence cone, each penalised at `slack_per_kwh` (per kWh of
//! SOC, per kVAh of rating excess, per pu-h of PUF or sequence excess times the per-phase
//! rating). A second solve then caps every slack at what the first needed and optimises
//! the original objective alone, so that the plan is accurate at its own scale
//! (lexicographic: least penalised slack first). The plan is returned with
//! [`PlanStatus::WithSlack`] and its [`Plan::violations`] name each interval, constraint
//! and amount (from the independent checker [`check_plan`]). Every clarabel status is
//! mapped explicitly (see [`DispatchProblem::solve_with`]).
//!
//! # Layout
//!
//! Data, then assembly, then solve, then an independent check:
//! this file holds the problem's data and the plan it returns; `validate` checks the data
//! and gives the accessors that assembly and checking share; `assemble` turns the data
//! into clarabel's conic program; `solve` runs clarabel's stages (relaxed, block rounding,
//! slack on failure) and reads the plan back ([`Resolver`] re-solves with the structure
//! kept); `check` is [`check_plan`], which recomputes every constraint from the plan
//! without the solver.
//!
//! # Example
//!
//! ```
//! use ems::groups::ShedMode;
//! use ems::problem::{Bess, DispatchProblem, GroupSeries, TerminalSoc};
//! let t = 12; // one-hour intervals
//! let group = |name: &str, kw: f64, priority: f64| GroupSeries {
//!     name: name.into(),
//!     priority,
//!     critical: false,
//!     shed: ShedMode::Continuous { max_fraction: 1.0 },
//!     p_kw: vec![[kw / 3.0; 3]; t],
//!     q_kvar: vec![[0.0; 3]; t],
//! };
//! let mut bess = Bess::new(2000.0, 4000.0);
//! bess.soc_initial_pct = 50.0;
//! bess.terminal = TerminalSoc::AtLeast { soc_pct: 50.0 };
//! let p = DispatchProblem::new(
//!     3600.0,
//!     vec![group("low", 300.0, 1.0), group("high", 300.0, 10.0)],
//!     vec![600.0; t],
//!     bess,
//! );
//! let plan = p.solve().unwrap();
//! assert!(plan.totals.shed_kwh < 1e-3 && plan.totals.curtailed_kwh < 1e-3);
//! assert!(ems::problem::check_plan(&p, &plan, 1e-6).violations.is_empty());
//! ```

use crate::groups::{Phase, ShedMode};
use std::fmt;

mod assemble;
mod check;
mod solve;
mod validate;

pub use check::{check_plan, FeasibilityReport};
pub use solve::{objective_of, puf_of, Relaxed, Resolver};

/// A group's data as the problem sees it: weights, shed mode and demand per interval.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroupSeries {
    /// Group name.
    pub name: String,
    /// Cost per kWh shed (higher = shed later).
    pub priority: f64,
    /// Never shed.
    pub critical: bool,
    /// Continuous fraction or discrete blocks.
    pub shed: ShedMode,
    /// Demand per interval, kW on phases a, b, c.
    pub p_kw: Vec<[f64; 3]>,
    /// Demand per interval, kvar on phases a, b, c.
    pub q_kvar: Vec<[f64; 3]>,
}

impl From<&crate::groups::GroupDemand> for GroupSeries {
    fn from(d: &crate::groups::GroupDemand) -> Self {
        Self {
            name: d.group.name.clone(),
            priority: d.group.priority,
            critical: d.group.critical,
            shed: d.group.shed.clone(),
            p_kw: d.p_kw.clone(),
            q_kvar: d.q_kvar.clone(),
        }
    }
}

/// Terminal state-of-charge requirement.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum TerminalSoc {
    /// No requirement beyond the SOC bounds.
    Free,
    /// End the window with at least this SOC, %.
    AtLeast {
        /// Minimum final SOC, %.
        soc_pct: f64,
    },
    /// End the window at exactly this SOC, %.
    Exactly {
        /// Final SOC, %.
        soc_pct: f64,
    },
}

/// The battery energy storage system.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bess {
    /// Inverter apparent-power rating (all three phases), kVA.
    pub s_kva: f64,
    /// Usable energy capacity, kWh.
    pub e_kwh: f64,
    /// Lowest SOC, % of capacity.
    pub soc_min_pct: f64,
    /// Highest SOC, % of capacity.
    pub soc_max_pct: f64,
    /// SOC at the start of the window, % (0..=100; may lie outside the SOC bounds, which
    /// hold from the first interval's end).
    pub soc_initial_pct: f64,
    /// Requirement at the end of the window.
    pub terminal: TerminalSoc,
    /// Charging efficiency (AC to stored), 0..=1.
    pub eta_charge: f64,
    /// Discharging efficiency (stored to AC), 0..=1.
    pub eta_discharge: f64,
}

impl Bess {
    /// A BESS of `s_kva` and `e_kwh` with SOC 10-90 %, starting at 50 %, free terminal SOC,
    /// efficiencies 0.95.
    pub fn new(s_kva: f64, e_kwh: f64) -> Self {
        Self {
            s_kva,
            e_kwh,
            soc_min_pct: 10.0,
            soc_max_pct: 90.0,
            soc_initial_pct: 50.0,
            terminal: TerminalSoc::Free,
            eta_charge: 0.95,
            eta_discharge: 0.95,
        }
    }

    /// Per-phase rating S/3, kVA.
    pub fn phase_rating_kva(&self) -> f64 {
        self.s_kva / 3.0
    }
}

/// How the per-phase apparent-power limit is written.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum RatingModel {
    /// Second-order cone `||(P, Q)|| <= S/3` (exact).
    Cone,
    /// Inscribed regular polygon with `sides` sides (linear; conservative by at most
    /// 1 - cos(pi/sides) of the rating).
    Polygon {
        /// Number of sides, >= 4.
        sides: usize,
    },
}

/// Sequence-model unbalance limit for one interval: `||rows u + offset||_2 <= bound`
/// with `u = [P_a, P_b, P_c, Q_a, Q_b, Q_c]` of the BESS in kW/kvar. The plant supplies
/// the matrices (e.g. the real and imaginary parts of V2 and V0 linearised around the
/// operating point); the units of `offset` and `bound` are the output's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequenceCone {
    /// What the output is (for reports), e.g. `vuf_pct`.
    pub name: String,
    /// Output rows, each over `[P_a, P_b, P_c, Q_a, Q_b, Q_c]` (per kW or kvar).
    pub rows: Vec<[f64; 6]>,
    /// Constant part of each output.
    pub offset: Vec<f64>,
    /// Limit on the Euclidean norm of the outputs.
    pub bound: f64,
}

/// A node voltage magnitude linearised at an operating point (from the plant's
/// sensitivities, [`crate::voltage`]): with shed fractions `x`, curtailment `c` (kW) and
/// BESS set point `v` (pu),
///
/// ```text
///   V(x, c, v) = v0 + sum_g d_shed[g] (x[g] - x0[g]) + d_curtail (c - c0) + d_vset (v - vset0)
///   lo_pu <= V            (side lower or both)
///            V <= hi_pu   (side upper or both)
/// ```
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VoltageRow {
    /// Node, `bus.node`.
    pub node: String,
    /// Magnitude at the linearisation point, pu.
    pub v0_pu: f64,
    /// Shed fractions there, per group.
    pub x0: Vec<f64>,
    /// d V / d x per group, pu.
    pub d_shed: Vec<f64>,
    /// Curtailment there, kW.
    pub c0_kw: f64,
    /// d V / d c, pu per kW.
    pub d_curtail: f64,
    /// BESS set point there, pu.
    pub vset0_pu: f64,
    /// d V / d v, pu per pu.
    pub d_vset: f64,
    /// Lower limit, pu.
    pub lo_pu: f64,
    /// Upper limit, pu.
    pub hi_pu: f64,
    /// A soft band inside the limits, pu: `V` within `lo_pu + margin_pu ..
    /// hi_pu - margin_pu` unless that costs more than [`VOLTAGE_MARGIN_PER_PU_H`] per
    /// pu-hour of shortfall (so a margin that cannot be kept does not make the plan
    /// infeasible).
    #[serde(default)]
    pub margin_pu: f64,
    /// Which of the limits the row holds: a node near one limit only needs that one (the
    /// plant's check of the next pass finds it if the plan moves it to the other).
    #[serde(default)]
    pub side: RowSide,
}

/// How an interval's losses (`loss_kw`) and feeder reactive power (`q_feeder_kvar`) move
/// with the decisions about the point they were taken at, from the plant's first-order
/// response (the BESS's power at its meter less what the problem's balance already
/// counts: the served demand and the PV):
///
/// ```text
/// loss_k(x, c, v) = loss_k + sum_g dp_shed[g][k] (x_g - x0_g) + dp_curtail[k] (c - c0)
///                 + dp_vset[k] (v - vset0)
/// ```
///
/// and the same for Q. With it the plan and the plant converge in a Newton-like way
/// instead of by repeated substitution of the losses.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossSlope {
    /// Shed fractions at the point, per group.
    pub x0: Vec<f64>,
    /// Curtailment at the point, kW.
    pub c0_kw: f64,
    /// BESS set point at the point, pu.
    pub vset0_pu: f64,
    /// Per group, per phase: d loss / d x, kW per unit fraction.
    pub dp_shed_kw: Vec<[f64; 3]>,
    /// Per group, per phase: d q_feeder / d x, kvar per unit fraction.
    pub dq_shed_kvar: Vec<[f64; 3]>,
    /// Per phase: d loss / d c, kW per kW.
    pub dp_curtail: [f64; 3],
    /// Per phase: d q_feeder / d c, kvar per kW.
    pub dq_curtail: [f64; 3],
    /// Per phase: d loss / d v, kW per pu.
    pub dp_vset_kw: [f64; 3],
    /// Per phase: d q_feeder / d v, kvar per pu.
    pub dq_vset_kvar: [f64; 3],
}

impl LossSlope {
    /// The change of (loss kW, feeder kvar) on phase `k` at shed fractions `x` (per
    /// group), curtailment `c_kw` and set point `vset_pu`.
    pub fn delta(&self, k: usize, x: &dyn Fn(usize) -> f64, c_kw: f64, vset_pu: f64) -> (f64, f64) {
        let mut p = self.dp_curtail[k] * (c_kw - self.c0_kw)
            + self.dp_vset_kw[k] * (vset_pu - self.vset0_pu);
        let mut q = self.dq_curtail[k] * (c_kw - self.c0_kw)
            + self.dq_vset_kvar[k] * (vset_pu - self.vset0_pu);
        for (g, x0) in self.x0.iter().enumerate() {
            let d = x(g) - x0;
            p += self.dp_shed_kw[g][k] * d;
            q += self.dq_shed_kvar[g][k] * d;
        }
        (p, q)
    }
}

/// The limits a [`VoltageRow`] holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowSide {
    /// Both `lo_pu` and `hi_pu`.
    #[default]
    Both,
    /// `lo_pu` only.
    Lower,
    /// `hi_pu` only.
    Upper,
}

impl RowSide {
    /// Whether the row holds the lower limit.
    pub fn lower(self) -> bool {
        self != RowSide::Upper
    }

    /// Whether the row holds the upper limit.
    pub fn upper(self) -> bool {
        self != RowSide::Lower
    }

    /// Whether the row holds the upper (`true`) or the lower limit.
    pub fn holds(self, upper: bool) -> bool {
        if upper {
            self.upper()
        } else {
            self.lower()
        }
    }

    /// The side that holds both this one's limits and `other`'s.
    pub fn union(self, other: RowSide) -> RowSide {
        if self == other {
            self
        } else {
            RowSide::Both
        }
    }
}

/// Price of falling into a voltage row's soft margin, objective units per pu and hour
/// (0.001 pu for an hour weighs about as much as shedding 2 MW at priority 3 for it:
/// the margin gives way only where no shedding or set point can keep it).
pub const VOLTAGE_MARGIN_PER_PU_H: f64 = 1.0e4;

impl VoltageRow {
    /// How far the linear model's voltage `v` is beyond the limits the row holds, pu
    /// (negative: inside).
    pub fn excess_pu(&self, v: f64) -> f64 {
        let lo = if self.side.lower() {
            self.lo_pu - v
        } else {
            f64::NEG_INFINITY
        };
        let hi = if self.side.upper() {
            v - self.hi_pu
        } else {
            f64::NEG_INFINITY
        };
        lo.max(hi)
    }

    /// The linear model's voltage at a decision, pu.
    pub fn predict(&self, x: &[f64], c_kw: f64, vset_pu: f64) -> f64 {
        let mut v = self.v0_pu
            + self.d_curtail * (c_kw - self.c0_kw)
            + self.d_vset * (vset_pu - self.vset0_pu);
        for (g, d) in self.d_shed.iter().enumerate() {
            v += d * (x.get(g).copied().unwrap_or(0.0) - self.x0.get(g).copied().unwrap_or(0.0));
        }
        v
    }
}

/// The BESS voltage set point (positive-sequence at the inverter terminals) as a decision
/// per interval, within `[min_pu, max_pu]`, each interval costing
/// `per_pu2 (v - nominal_pu)^2` (a small price, so that it leaves the nominal only to keep
/// node voltages within their limits).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VsetRange {
    /// Lowest set point, pu.
    pub min_pu: f64,
    /// Highest set point, pu.
    pub max_pu: f64,
    /// Nominal set point, pu.
    pub nominal_pu: f64,
    /// Cost per pu^2 of departure per interval.
    pub per_pu2: f64,
}

/// Ramp penalty on the BESS per-phase active power between consecutive intervals.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Ramp {
    /// No penalty.
    None,
    /// `per_kw * |P[t,k] - P[t-1,k]|` (keeps the problem an LP).
    L1 {
        /// Cost per kW of change.
        per_kw: f64,
    },
    /// `per_kw2 * (P[t,k] - P[t-1,k])^2` (a QP).
    Quadratic {
        /// Cost per kW^2 of change.
        per_kw2: f64,
    },
}

/// Objective weights.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Weights {
    /// Cost per kWh of PV curtailed.
    pub curtail_per_kwh: f64,
    /// Cost per kWh of battery throughput (charge + discharge); prevents simultaneous
    /// charge and discharge (module doc).
    pub throughput_per_kwh: f64,
    /// Ramp penalty.
    pub ramp: Ramp,
    /// Penalty per kWh (energy rows) or per pu-h of the per-phase rating (power rows) of
    /// slack in the best-effort re-solve; `None` = 1000 x the largest other weight.
    pub slack_per_kwh: Option<f64>,
}

impl Default for Weights {
    /// Curtailment 0.1 /kWh, throughput 0.02 /kWh, L1 ramp 1e-4 /kW, automatic slack
    /// penalty; shed priorities are expected to be >= 1 /kWh.
    fn default() -> Self {
        Self {
            curtail_per_kwh: 0.1,
            throughput_per_kwh: 0.02,
            ramp: Ramp::L1 { per_kw: 1e-4 },
            slack_per_kwh: None,
        }
    }
}

/// A complete day-ahead dispatch problem (plain data; see the module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DispatchProblem {
    /// Dispatch interval, s.
    pub dt_s: f64,
    /// Label of interval 0's start (ISO 8601 local time), for reports.
    #[serde(default)]
    pub start: Option<String>,
    /// Load groups with their demand.
    pub groups: Vec<GroupSeries>,
    /// PV available per interval, kW (three phases together).
    pub pv_avail_kw: Vec<f64>,
    /// Network losses per interval and phase, kW (supplied by the BESS); empty = 0.
    #[serde(default)]
    pub loss_kw: Vec<[f64; 3]>,
    /// The feeder's own reactive consumption per interval and phase, kvar; empty = 0.
    #[serde(default)]
    pub q_feeder_kvar: Vec<[f64; 3]>,
    /// Per interval, how `loss_kw` and `q_feeder_kvar` move with the decisions about
    /// the point they were taken at (the plant's sensitivities); empty, or `None` for an
    /// interval: constant.
    #[serde(default)]
    pub loss_slope: Vec<Option<LossSlope>>,
    /// Weight `rho` of a proximal term about each interval's loss-slope point `x0`:
    /// `rho/2 sum_g v[g,t] (x[g,t] - x0[g,t])^2`, with `v[g,t]` the objective's own cost of
    /// shedding group `g` whole in interval `t`; 0 = none. It damps the plant coupling's
    /// passes (the linearisation holds near its point; groups of one priority are
    /// otherwise interchangeable and the plan jumps between them) and leaves a fixed
    /// point, where `x = x0`, where it is: there the term and its gradient vanish.
    #[serde(default)]
    pub proximal_weight: f64,
    /// The battery.
    pub bess: Bess,
    /// Rating constraint form.
    pub rating: RatingModel,
    /// PUF limit (paper definition, on the BESS per-phase P less `puf_offset_kw`), or
    /// none.
    pub puf_max: Option<f64>,
    /// Per interval, a factor (0..=1) on the PUF limit (the plant's VUF check tightens an
    /// interval whose VUF came out above its limit); empty = 1.
    #[serde(default)]
    pub puf_scale: Vec<f64>,
    /// Per interval and phase, what the PUF's basis leaves out of the BESS phase powers
    /// `p_kw`, kW: the PUF is taken of `p_kw - puf_offset_kw` (the meter basis: empty;
    /// the load basis: the grounding transformer's phase powers; the inverter basis:
    /// minus the output transformer's). Empty = 0.
    #[serde(default)]
    pub puf_offset_kw: Vec<[f64; 3]>,
    /// Sequence-model cones: empty = none, one = every interval, T = one per interval.
    #[serde(default)]
    pub sequence: Vec<SequenceCone>,
    /// Objective weights.
    pub weights: Weights,
    /// BESS per-phase P in the interval before the window (ramp reference), kW.
    #[serde(default)]
    pub initial_p_kw: Option<[f64; 3]>,
    /// Shed fractions fixed from outside, `shed_fixed[group][interval]` (`None` = free);
    /// empty = none. The real-time scheduler holds discrete blocks with it for their
    /// minimum on and off times.
    #[serde(default)]
    pub shed_fixed: Vec<Vec<Option<f64>>>,
    /// Soft lower target on the SOC at the end of the window (no constraint: a cost per
    /// kWh short), e.g. the day-ahead SOC as the real-time horizon's guidance.
    #[serde(default)]
    pub soc_target: Option<SocTarget>,
    /// Node voltages per interval (`voltage[t]`; an interval past the list's end has
    /// none).
    #[serde(default)]
    pub voltage: Vec<Vec<VoltageRow>>,
    /// The BESS voltage set point as a decision; `None`: fixed at the rows' `vset0_pu`.
    #[serde(default)]
    pub vset: Option<VsetRange>,
    /// Per-phase headroom for what can change before the next dispatch; `None`: none.
    #[serde(default)]
    pub reserve: Option<Reserve>,
}

/// Per-phase headroom a plan keeps for the load rising and the PV falling inside an
/// interval (see [`crate::variation`]): at the reserve's operating point
///
/// ```text
/// P'[t,k] = P[t,k] + r_L sum_g (1 - x[g,t]) D^P[g,t,k] + r_G (PV[t] - c[t]) / 3
/// Q'[t,k] = Q[t,k] + r_L sum_g (1 - x[g,t]) D^Q[g,t,k]
/// || (P'[t,k], Q'[t,k]) ||_2 <= S'/3          (in the rating's form: cone or n-gon)
/// ```
///
/// for the first `intervals` intervals, where `S'` is the inverter's short-time rating:
/// the continuous rating holds the plan, the short-time rating what changes inside it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Reserve {
    /// Relative load rise `r_L`.
    pub load_rise: f64,
    /// Relative PV drop `r_G`.
    pub pv_drop: f64,
    /// Per-phase rating the reserve's operating point stays within, `S'/3`, kVA.
    pub s_phase_kva: f64,
    /// Intervals it applies to, from the first.
    pub intervals: usize,
}

/// A soft lower target on the stored energy at the end of the window: each kWh short of
/// `soc_pct` costs `per_kwh` in the objective.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SocTarget {
    /// Target SOC, % of capacity.
    pub soc_pct: f64,
    /// Cost per kWh short of the target (>= 0).
    pub per_kwh: f64,
}

/// Constraint families, as named in reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConstraintKind {
    /// Active-power balance of a phase.
    BalanceP,
    /// Reactive-power balance of a phase.
    BalanceQ,
    /// Sum of the phase powers = discharge - charge.
    DcSide,
    /// SOC dynamics.
    SocDynamics,
    /// Lower SOC bound.
    SocMin,
    /// Upper SOC bound.
    SocMax,
    /// Terminal SOC requirement.
    TerminalSoc,
    /// Per-phase apparent-power rating.
    Rating,
    /// Per-phase headroom within the short-time rating ([`Reserve`]).
    Reserve,
    /// PUF limit.
    Puf,
    /// Sequence-model cone.
    Sequence,
    /// A node voltage within its limits (linearised).
    Voltage,
    /// Curtailment within 0..PV available.
    Curtailment,
    /// Shed fraction within its bounds (critical groups: 0).
    Shed,
    /// Block group shed at an admissible level.
    BlockLevel,
    /// Charge and discharge power non-negative.
    ChargeSign,
    /// Charging and discharging in the same interval.
    SimultaneousChargeDischarge,
}

impl ConstraintKind {
    /// Report name (snake case).
    pub fn name(self) -> &'static str {
        match self {
            ConstraintKind::BalanceP => "balance_p",
            ConstraintKind::BalanceQ => "balance_q",
            ConstraintKind::DcSide => "dc_side",
            ConstraintKind::SocDynamics => "soc_dynamics",
            ConstraintKind::SocMin => "soc_min",
            ConstraintKind::SocMax => "soc_max",
            ConstraintKind::TerminalSoc => "terminal_soc",
            ConstraintKind::Rating => "rating",
            ConstraintKind::Reserve => "reserve",
            ConstraintKind::Puf => "puf",
            ConstraintKind::Sequence => "sequence",
            ConstraintKind::Voltage => "voltage",
            ConstraintKind::Curtailment => "curtailment",
            ConstraintKind::Shed => "shed",
            ConstraintKind::BlockLevel => "block_level",
            ConstraintKind::ChargeSign => "charge_sign",
            ConstraintKind::SimultaneousChargeDischarge => "simultaneous_charge_discharge",
        }
    }

    /// Unit of a violation amount of this kind.
    pub fn unit(self) -> &'static str {
        match self {
            ConstraintKind::BalanceP
            | ConstraintKind::DcSide
            | ConstraintKind::Curtailment
            | ConstraintKind::ChargeSign
            | ConstraintKind::SimultaneousChargeDischarge => "kW",
            ConstraintKind::BalanceQ => "kvar",
            ConstraintKind::SocDynamics
            | ConstraintKind::SocMin
            | ConstraintKind::SocMax
            | ConstraintKind::TerminalSoc => "kWh",
            ConstraintKind::Rating | ConstraintKind::Reserve => "kVA",
            ConstraintKind::Puf | ConstraintKind::Voltage => "pu",
            ConstraintKind::Sequence => "bound units",
            ConstraintKind::Shed | ConstraintKind::BlockLevel => "fraction",
        }
    }
}

impl fmt::Display for ConstraintKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A constraint a plan does not meet, and by how much.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Violation {
    /// Interval index (for the terminal SOC: T-1, the last interval).
    pub interval: usize,
    /// Which constraint.
    pub constraint: ConstraintKind,
    /// Phase, for per-phase constraints.
    pub phase: Option<Phase>,
    /// Group index, for shed constraints.
    pub group: Option<usize>,
    /// Amount by which it is exceeded, in [`ConstraintKind::unit`].
    pub amount: f64,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "interval {}: {}", self.interval, self.constraint)?;
        if let Some(p) = self.phase {
            write!(f, " phase {}", p.letter())?;
        }
        if let Some(g) = self.group {
            write!(f, " group {g}")?;
        }
        write!(
            f,
            " exceeded by {:.6} {}",
            self.amount,
            self.constraint.unit()
        )
    }
}

/// A run of consecutive intervals in which a constraint is active with a positive
/// multiplier.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Binding {
    /// Which constraint.
    pub constraint: ConstraintKind,
    /// Phase, for per-phase constraints.
    pub phase: Option<Phase>,
    /// First interval of the run.
    pub first_interval: usize,
    /// Last interval of the run.
    pub last_interval: usize,
    /// Largest multiplier in the run: objective cost per unit (kW, kWh or pu) of the
    /// constraint's bound.
    pub max_dual: f64,
}

/// How the plan was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    /// Optimal for the problem as posed (after rounding, if any).
    Optimal,
    /// clarabel stopped at reduced accuracy (`AlmostSolved`); the checker's verdict is
    /// in [`Plan::violations`].
    ReducedAccuracy,
    /// The problem as posed is infeasible (or did not converge); this is the best plan
    /// with penalised slack, see [`Plan::violations`].
    WithSlack,
}

/// Solver statistics over all the solves of one plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolverSummary {
    /// clarabel status of each solve, in order, with its stage.
    pub statuses: Vec<(String, String)>,
    /// Interior-point iterations, summed.
    pub iterations: u32,
    /// Time inside clarabel (setup and solve), s, summed.
    pub solve_time_s: f64,
    /// Wall time including building the problems, s.
    pub wall_time_s: f64,
    /// Number of solves.
    pub solves: usize,
    /// Variables and constraint rows of the last problem.
    pub size: (usize, usize),
}

/// Objective broken down by term (physical units: cost = weight x kWh or kW).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ObjectiveTerms {
    /// Priority-weighted shed energy.
    pub shed: f64,
    /// Weighted curtailed energy.
    pub curtail: f64,
    /// Weighted throughput.
    pub throughput: f64,
    /// Ramp penalty.
    pub ramp: f64,
    /// Slack penalty (best-effort plans).
    pub slack: f64,
    /// Cost of the shortfall below the soft SOC target ([`DispatchProblem::soc_target`]).
    #[serde(default)]
    pub soc_target: f64,
}

impl ObjectiveTerms {
    /// Sum of the terms.
    pub fn total(&self) -> f64 {
        self.shed + self.curtail + self.throughput + self.ramp + self.slack + self.soc_target
    }
}

/// Energy totals over the window.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Totals {
    /// Demand, kWh.
    pub demand_kwh: f64,
    /// Served load, kWh.
    pub served_kwh: f64,
    /// Shed load, kWh.
    pub shed_kwh: f64,
    /// PV available, kWh.
    pub pv_avail_kwh: f64,
    /// PV curtailed, kWh.
    pub curtailed_kwh: f64,
    /// Energy charged (AC side), kWh.
    pub charged_kwh: f64,
    /// Energy discharged (AC side), kWh.
    pub discharged_kwh: f64,
}

/// Result of rounding block groups.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rounding {
    /// Objective of the relaxed problem (of a plan rounded at the levels of an earlier
    /// relaxed plan, [`DispatchProblem::solve_at_levels`], that plan's: the gap then also
    /// holds what the problem's own change moved, and may be a little below 0). The
    /// checker's findings on a plan solved without slack are not counted, here and in
    /// `rounded_objective`.
    pub relaxed_objective: f64,
    /// Objective after rounding and re-solving.
    pub rounded_objective: f64,
    /// `(rounded - relaxed) / max(|relaxed|, 1e-9)`.
    pub relative_gap: f64,
    /// Groups rounded up (ceil) because nearest rounding was infeasible.
    pub rounded_up: Vec<String>,
    /// The intervals rounded, from the first (`SolveOptions::round_first`); `None`: all.
    #[serde(default)]
    pub intervals: Option<usize>,
}

/// A dispatch plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plan {
    /// How it was obtained.
    pub status: PlanStatus,
    /// Solver statistics.
    pub solver: SolverSummary,
    /// Dispatch interval, s.
    pub dt_s: f64,
    /// PV curtailed per interval, kW.
    pub curtail_kw: Vec<f64>,
    /// Shed fraction per group (problem order) and interval.
    pub shed_fraction: Vec<Vec<f64>>,
    /// Load shed per interval and phase, kW (all groups).
    pub shed_kw: Vec<[f64; 3]>,
    /// BESS active power per interval and phase, kW (positive = discharging).
    pub p_kw: Vec<[f64; 3]>,
    /// BESS reactive power per interval and phase, kvar.
    pub q_kvar: Vec<[f64; 3]>,
    /// Charging power per interval, kW.
    pub charge_kw: Vec<f64>,
    /// Discharging power per interval, kW.
    pub discharge_kw: Vec<f64>,
    /// Stored energy at the interval boundaries (T + 1 values), kWh.
    pub soc_kwh: Vec<f64>,
    /// SOC at the interval boundaries (T + 1 values), %.
    pub soc_pct: Vec<f64>,
    /// PUF per interval (paper definition on the BESS per-phase P).
    pub puf: Vec<f64>,
    /// BESS voltage set point per interval, pu (empty: the problem has none).
    #[serde(default)]
    pub vset_pu: Vec<f64>,
    /// Objective by term.
    pub objective: ObjectiveTerms,
    /// Energy totals.
    pub totals: Totals,
    /// Block rounding, when the problem has block groups.
    pub rounding: Option<Rounding>,
    /// Constraints not met (non-empty only for [`PlanStatus::WithSlack`] or a
    /// reduced-accuracy solve), sorted by decreasing amount.
    pub violations: Vec<Violation>,
    /// Constraints active at the optimum, as runs of intervals.
    pub binding: Vec<Binding>,
    /// Largest `min(charge, discharge)` in the solver's raw solution, kW.
    pub max_simultaneous_kw: f64,
    /// Marginal value of one more kWh stored at the start of each interval (objective
    /// units per kWh, e.g. the priority of the load it would save from shedding): the
    /// multiplier of that interval's SOC-dynamics row.
    pub soc_value_per_kwh: Vec<f64>,
}

/// Why a problem could not be built or solved.
#[derive(Debug, thiserror::Error)]
pub enum ProblemError {
    /// Invalid input data.
    #[error("invalid problem: {field}: {reason}")]
    Invalid {
        /// The offending field (with index).
        field: String,
        /// Why.
        reason: String,
    },
    /// clarabel rejected the problem data or settings.
    #[error("clarabel setup failed at stage `{stage}`: {message}")]
    Setup {
        /// Stage (relaxed, rounding group, slack).
        stage: String,
        /// clarabel's message.
        message: String,
    },
    /// clarabel ended with a status that leaves no usable plan, even with slack.
    #[error("clarabel ended with {status} at stage `{stage}` after {iterations} iterations")]
    Solver {
        /// Stage.
        stage: String,
        /// clarabel status.
        status: String,
        /// Iterations.
        iterations: u32,
    },
    /// clarabel found the problem unbounded (dual infeasible): a modelling error, since
    /// every variable is bounded.
    #[error("dispatch problem reported unbounded ({status}) at stage `{stage}`")]
    Unbounded {
        /// Stage.
        stage: String,
        /// clarabel status.
        status: String,
    },
}

/// Solver options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// clarabel iteration limit per solve.
    pub max_iter: u32,
    /// clarabel time limit per solve, s.
    pub time_limit_s: f64,
    /// Round block groups (otherwise the relaxed plan is returned).
    pub round_blocks: bool,
    /// Round only the first this many intervals' block groups, in one re-solve with them
    /// fixed (a receding horizon dispatches its first interval only; the later ones are
    /// planned again); `None`: every interval, by priority level (module doc).
    pub round_first: Option<usize>,
    /// Re-solve with penalised slack when the problem is infeasible or fails.
    pub slack_on_failure: bool,
    /// clarabel feasibility and gap tolerance.
    pub tol: f64,
    /// Start with clarabel's iterative refinement on. Off by default: on the IEEE 123
    /// day it costs about 40 % of the solve time for the same optimum (to 1e-12); a solve
    /// that ends short of `Solved` is retried with it on anyway.
    pub iterative_refinement: bool,
    /// Print clarabel's log.
    pub verbose: bool,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            max_iter: 200,
            time_limit_s: f64::INFINITY,
            round_blocks: true,
            round_first: None,
            slack_on_failure: true,
            tol: 1e-8,
            iterative_refinement: false,
            verbose: false,
        }
    }
}
