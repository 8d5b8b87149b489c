//! Unbalance analysis: PUF-VUF curves, power-unbalance limits and the sequence model.
//!
//! A PUF-VUF curve holds everything fixed but the unbalance of the BESS phase powers.
//! With `P_k` in pu of the per-phase rating `S/3`, average loading `m` and unbalance `d`:
//!
//! | pattern | (P_a, P_b, P_c) | PUF |
//! |---|---|---|
//! | one phase heavy | (m + 2d, m - d, m - d) | 2d |
//! | one phase light | (m - 2d, m + d, m + d) | 2d |
//! | two-phase | (m + d, m - d, m) | d |
//!
//! (negated when the BESS absorbs). Loads at power factor `pf` realise the pattern: lumped
//! at the PCC (one single-phase constant-PQ load per phase, `L_k = P_k + P_pv / 3` with the
//! balanced PV output `P_pv` just large enough that no load is negative), or the feeder's
//! own loads rescaled phase by phase to the same totals. Each point is solved and PUF and
//! VUF are measured at the PCC ([`crate::bess::measure`]), so losses and the feeder's own
//! coupling are in the curve.
//!
//! Each pattern is placed on every phase ([`placed_p_pu`]; the feeder is not symmetric
//! between them) and run at each PV level of the sweep; a curve ends where an inverter
//! phase current passes its rating (the phase cap). Every point is measured on the three
//! PUF bases ([`Basis`]: the loads' net demand, the meter, the inverter).
//!
//! The limit for a VUF limit `u` on a basis is the PUF on that basis at which a curve
//! first reaches `u` (linear interpolation between points); the worst case is the lowest
//! over the curves selected (patterns, placements, loadings, PV levels, power factors
//! and directions).
//!
//! Because `V2 = -Z2 I2` and `V0 = -Z0 I0` at the PCC, [`closed_form_limit`] predicts the
//! same limit from the sequence impedances alone (loads at rated voltage, a linear
//! network), an independent check of the full solution; and [`sequence_model`] exports the
//! Jacobian of (V2, V0) with respect to the BESS phase powers, with which an EMS can bound
//! VUF directly by a second-order cone.
//!
//! ```
//! use plant::unbalance::{target_p_pu, Direction, Pattern};
//! let p = target_p_pu(Pattern::OneHeavy, 0.5, 0.1, Direction::Supplying);
//! assert!((p[0] - 0.7).abs() < 1e-12 && (p[1] - 0.4).abs() < 1e-12);
//! ```

use crate::bess::{self, BessError, BessHandles, BessPlantSpec, GroundingKind, PccState};
use crate::network::{Connection, Load, LoadModel, Network, Terminal};
use crate::phasor::{PhasorError, PowerFlow};
use crate::sequence::{self, Sequence, A, A2};
use num_complex::Complex64;
use rayon::prelude::*;

/// Errors of the unbalance analysis.
#[derive(Debug, thiserror::Error)]
pub enum UnbalanceError {
    /// Building the plant failed.
    #[error(transparent)]
    Plant(#[from] BessError),
    /// A power flow failed at an operating point.
    #[error("{case}: {source}")]
    Solve {
        /// The operating point.
        case: String,
        /// The solver's error.
        source: PhasorError,
    },
    /// The feeder has no load on a phase, so it cannot be rescaled to a pattern.
    #[error("the feeder has no load on phase {0}: it cannot carry an unbalance pattern")]
    EmptyPhase(usize),
    /// The calibration target cannot be reached in the search range.
    #[error("calibration: no zero-sequence magnetising reactance in [{lo}, {hi}] pu gives PUF {target} at the VUF limit (limits {at_lo:.3} .. {at_hi:.3})")]
    Calibration {
        /// Lower end searched, pu.
        lo: f64,
        /// Upper end searched, pu.
        hi: f64,
        /// Target PUF.
        target: f64,
        /// Limit at `lo`.
        at_lo: f64,
        /// Limit at `hi`.
        at_hi: f64,
    },
}

/// Unbalance patterns of the BESS phase powers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Pattern {
    /// Phase a carries more than b and c.
    OneHeavy,
    /// Phase a carries less than b and c.
    OneLight,
    /// Phase a above, b below, c at the average.
    TwoPhase,
}

impl Pattern {
    /// All patterns.
    pub const ALL: [Pattern; 3] = [Pattern::OneHeavy, Pattern::OneLight, Pattern::TwoPhase];

    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            Pattern::OneHeavy => "one-heavy",
            Pattern::OneLight => "one-light",
            Pattern::TwoPhase => "two-phase",
        }
    }

    /// PUF of the pattern at unbalance `d`.
    pub fn puf(self, d: f64) -> f64 {
        match self {
            Pattern::OneHeavy | Pattern::OneLight => 2.0 * d,
            Pattern::TwoPhase => d,
        }
    }
}

/// Whether the BESS supplies or absorbs on average.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Direction {
    /// Discharging: average P > 0.
    Supplying,
    /// Charging: average P < 0 (PV surplus).
    Absorbing,
}

impl Direction {
    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            Direction::Supplying => "supplying",
            Direction::Absorbing => "absorbing",
        }
    }
}

/// Where the loads are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NetworkKind {
    /// One load per phase at the PCC, no feeder.
    Pcc,
    /// The feeder's own loads, rescaled per phase.
    Feeder,
}

impl NetworkKind {
    /// Name in tables.
    pub fn label(self) -> &'static str {
        match self {
            NetworkKind::Pcc => "pcc",
            NetworkKind::Feeder => "feeder",
        }
    }
}

/// Where the phase powers of a PUF are taken (DESIGN.md section 2). With a grounding
/// transformer they differ: its zero-sequence current moves power between phases; the
/// output transformer's zero-sequence path (grounded wye, three-limb core) does too.
///
/// The bases are linked per phase by the grounding transformer's and the output
/// transformer's own phase powers ([`PccState::p_gt_w`], `p_inverter_w - p_w`):
/// `P_load,k = P_meter,k - P_gt,k` and `P_inverter,k = P_meter,k + P_xfmr,k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Basis {
    /// Net demand per phase at the PCC: loads + feeder losses - PV (what an external
    /// EMS's balance equation has). Excludes the grounding transformer.
    Load,
    /// The output transformer's PCC-side terminals (the BESS meter): includes the
    /// grounding transformer's exchange, excludes the output transformer.
    Meter,
    /// The inverter's terminals, phase EMF against its floating star point: includes
    /// the output transformer's losses, magnetising and zero-sequence exchange.
    Inverter,
}

impl Basis {
    /// All bases, the default for other EMSs first.
    pub const ALL: [Basis; 3] = [Basis::Load, Basis::Meter, Basis::Inverter];

    /// Name in columns and fields (`puf_load`, `puf_meter`, `puf_inverter`).
    pub fn label(self) -> &'static str {
        match self {
            Basis::Load => "puf_load",
            Basis::Meter => "puf_meter",
            Basis::Inverter => "puf_inverter",
        }
    }

    /// Short name (`load`, `meter`, `inverter`), as in `--basis` and scenarios.
    pub fn short(self) -> &'static str {
        match self {
            Basis::Load => "load",
            Basis::Meter => "meter",
            Basis::Inverter => "inverter",
        }
    }

    /// Parses a short name or label.
    pub fn parse(s: &str) -> Option<Basis> {
        Basis::ALL
            .into_iter()
            .find(|b| s.eq_ignore_ascii_case(b.short()) || s.eq_ignore_ascii_case(b.label()))
    }

    /// The PUF of a measured state on this basis, ratio.
    pub fn puf(self, s: &PccState) -> f64 {
        match self {
            Basis::Load => s.puf_load,
            Basis::Meter => s.puf,
            Basis::Inverter => s.puf_inverter,
        }
    }

    /// The phase powers of a measured state on this basis, W.
    pub fn p_w(self, s: &PccState) -> [f64; 3] {
        match self {
            Basis::Load => s.p_load_w,
            Basis::Meter => s.p_w,
            Basis::Inverter => s.p_inverter_w,
        }
    }
}

/// BESS phase powers of a pattern, pu of the per-phase rating.
pub fn target_p_pu(pattern: Pattern, loading: f64, d: f64, dir: Direction) -> [f64; 3] {
    let m = loading;
    let p = match pattern {
        Pattern::OneHeavy => [m + 2.0 * d, m - d, m - d],
        Pattern::OneLight => [m - 2.0 * d, m + d, m + d],
        Pattern::TwoPhase => [m + d, m - d, m],
    };
    match dir {
        Direction::Supplying => p,
        Direction::Absorbing => p.map(|x| -x),
    }
}

/// The BESS phase powers of a pattern placed on the phases by `rotation`: 0 as in
/// [`target_p_pu`] (phase a heavy, light, or a up and b down); 1 and 2 move phase a's
/// role to b and c; for the two-phase pattern 3, 4 and 5 are 0, 1 and 2 with the two
/// phases' roles swapped.
pub fn placed_p_pu(
    pattern: Pattern,
    rotation: u8,
    loading: f64,
    d: f64,
    dir: Direction,
) -> [f64; 3] {
    let mut base = target_p_pu(pattern, loading, d, dir);
    if rotation >= 3 {
        base.swap(0, 1);
    }
    let r = (rotation % 3) as usize;
    let mut p = [0.0; 3];
    for k in 0..3 {
        p[(k + r) % 3] = base[k];
    }
    p
}

impl Pattern {
    /// The placements of the pattern on the phases ([`placed_p_pu`]).
    pub fn rotations(self) -> &'static [u8] {
        match self {
            Pattern::OneHeavy | Pattern::OneLight => &[0, 1, 2],
            Pattern::TwoPhase => &[0, 1, 2, 3, 4, 5],
        }
    }

    /// Name of a placement: `one-heavy(b)`, `two-phase(+c-a)`.
    pub fn placement_label(self, rotation: u8) -> String {
        let ph = |k: u8| ["a", "b", "c"][(k % 3) as usize];
        let r = rotation % 3;
        match self {
            Pattern::OneHeavy | Pattern::OneLight => format!("{}({})", self.label(), ph(r)),
            Pattern::TwoPhase if rotation < 3 => format!("two-phase(+{}-{})", ph(r), ph(r + 1)),
            Pattern::TwoPhase => format!("two-phase(+{}-{})", ph(r + 1), ph(r)),
        }
    }
}

/// What to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepSettings {
    /// Average loadings, pu of the per-phase rating.
    pub loadings: Vec<f64>,
    /// Load power factors (lagging).
    pub power_factors: Vec<f64>,
    /// Directions.
    pub directions: Vec<Direction>,
    /// Patterns.
    pub patterns: Vec<Pattern>,
    /// PV output beyond the least that keeps every load non-negative, pu of the BESS
    /// per-phase rating per phase: each level is its own curve (the loads grow with it,
    /// the net demand does not).
    pub pv_extra_pu: Vec<f64>,
    /// Every placement of each pattern on the phases ([`Pattern::rotations`]); false:
    /// phase a's placement only. The feeder is not symmetric between its phases.
    pub all_placements: bool,
    /// PUF step between points.
    pub puf_step: f64,
    /// Largest |P_k| a pattern asks for, pu of the per-phase rating.
    pub p_phase_max_pu: f64,
    /// The phase cap: a curve ends before the first point at which an inverter phase
    /// current exceeds this, pu of the rated phase current. On Y-Yg and Delta-Yg the
    /// inverter does not carry the zero sequence, so a pattern can run past 1 pu of
    /// PCC phase power within the rating.
    pub i_inverter_max_pu: f64,
    /// A curve stops after the first point whose VUF exceeds this (ratio): far beyond
    /// any limit of interest the plant is outside its operating range.
    pub vuf_stop: f64,
}

impl Default for SweepSettings {
    fn default() -> Self {
        Self {
            loadings: vec![0.2, 0.4, 0.5, 0.6, 0.8],
            power_factors: vec![1.0, 0.9, 0.8],
            directions: vec![Direction::Supplying, Direction::Absorbing],
            patterns: Pattern::ALL.to_vec(),
            pv_extra_pu: vec![0.0, 1.0],
            all_placements: true,
            puf_step: 0.025,
            p_phase_max_pu: 2.0,
            i_inverter_max_pu: 1.0,
            vuf_stop: 0.035,
        }
    }
}

/// One curve's identity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurveKey {
    /// Pattern.
    pub pattern: Pattern,
    /// Its placement on the phases ([`placed_p_pu`]).
    pub rotation: u8,
    /// Average loading, pu.
    pub loading: f64,
    /// PV beyond the least, pu of S/3 per phase.
    pub pv_extra_pu: f64,
    /// Load power factor.
    pub pf: f64,
    /// Direction.
    pub direction: Direction,
    /// Network.
    pub network: NetworkKind,
}

/// One solved operating point.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    /// Which curve.
    pub key: CurveKey,
    /// Unbalance parameter `d`.
    pub d: f64,
    /// PUF the pattern asked for.
    pub target_puf: f64,
    /// PCC measurement.
    pub state: PccState,
    /// Largest inverter phase current, pu of the rated phase current.
    pub i_inverter_max_pu: f64,
}

impl CurvePoint {
    /// |V2| / |V1|.
    pub fn v2_ratio(&self) -> f64 {
        self.state.v_seq.negative.norm() / self.state.v_seq.positive.norm()
    }

    /// |V0| / |V1|.
    pub fn v0_ratio(&self) -> f64 {
        self.state.v_seq.zero.norm() / self.state.v_seq.positive.norm()
    }
}

/// A plant ready to sweep: the compiled power flow and where its parts are.
#[derive(Debug, Clone)]
pub struct PlantCase {
    /// Compiled network.
    pub pf: PowerFlow,
    /// Plant handles.
    pub handles: BessHandles,
    /// Lumped or feeder.
    pub network: NetworkKind,
    /// Loads at the PCC, one per phase (indices in the network's loads): the lumped
    /// loads, or zero-power probes on the feeder.
    pub pcc_loads: [usize; 3],
    /// Per feeder load: (index, share of its power on each phase, rated power W).
    feeder_loads: Vec<(usize, [f64; 3], f64)>,
    /// Feeder's rated power per phase, W.
    feeder_phase_w: [f64; 3],
    /// Rated per-phase apparent power of the BESS, VA.
    s_phase_va: f64,
    /// Rated inverter phase current, A RMS.
    i_rated_a: f64,
}

fn pcc_load(name: &str, bus: &str, phase: u32, kv_ll: f64) -> Load {
    Load {
        name: name.into(),
        phases: 1,
        bus1: Terminal::new(bus, vec![phase, 0]),
        conn: Connection::Wye,
        kv: kv_ll / 3f64.sqrt(),
        p_w: 0.0,
        q_var: 0.0,
        model: LoadModel::ConstantPq,
        // Sweep loads stay constant-power over the whole range of interest.
        vminpu: 0.5,
        vmaxpu: 1.5,
        vlowpu: 0.25,
        enabled: true,
    }
}

/// A single-phase constant-power probe load of zero power at `bus` on `phase`, for
/// [`sequence_model_at`].
pub fn probe_load(name: &str, bus: &str, phase: u32, kv_ll: f64) -> Load {
    pcc_load(name, bus, phase, kv_ll)
}

/// Phase shares of a load's power (wye 1-phase: its phase; delta 1-phase: half to each
/// of its two phases; 3-phase: a third each).
pub fn phase_shares(l: &Load) -> [f64; 3] {
    let mut s = [0.0; 3];
    let phase_nodes: Vec<usize> = l
        .bus1
        .nodes
        .iter()
        .filter(|&&n| (1..=3).contains(&n))
        .map(|&n| n as usize - 1)
        .collect();
    match (l.conn, l.phases) {
        (Connection::Wye, 1) | (Connection::Delta, 1) => {
            let used: Vec<usize> = match l.conn {
                Connection::Wye => phase_nodes.into_iter().take(1).collect(),
                Connection::Delta => phase_nodes.into_iter().take(2).collect(),
            };
            for &k in &used {
                s[k] += 1.0 / used.len() as f64;
            }
        }
        _ => {
            let n = phase_nodes.len().max(1) as f64;
            for &k in &phase_nodes {
                s[k] += 1.0 / n;
            }
        }
    }
    s
}

impl PlantCase {
    /// The plant with one load per phase lumped at the PCC and nothing else.
    pub fn lumped(spec: &BessPlantSpec, frequency_hz: f64) -> Result<Self, UnbalanceError> {
        let mut net = Network::new("lumped");
        net.options.base_frequency_hz = frequency_hz;
        Self::build(net, spec, NetworkKind::Pcc)
    }

    /// The plant on an islanded feeder (its own sources already disabled).
    pub fn feeder(islanded: &Network, spec: &BessPlantSpec) -> Result<Self, UnbalanceError> {
        Self::build(islanded.clone(), spec, NetworkKind::Feeder)
    }

    fn build(
        mut net: Network,
        spec: &BessPlantSpec,
        kind: NetworkKind,
    ) -> Result<Self, UnbalanceError> {
        let feeder_loads: Vec<(usize, [f64; 3], f64)> = net
            .loads
            .iter()
            .enumerate()
            .filter(|(_, l)| l.enabled)
            .map(|(i, l)| (i, phase_shares(l), l.p_w))
            .collect();
        let mut feeder_phase_w = [0.0; 3];
        for &(_, sh, w) in &feeder_loads {
            for k in 0..3 {
                feeder_phase_w[k] += w * sh[k];
            }
        }
        let h = bess::attach(&mut net, spec)?;
        let first = net.loads.len();
        for (k, tag) in ["a", "b", "c"].iter().enumerate() {
            net.loads.push(pcc_load(
                &format!("pcc_{tag}"),
                &h.pcc_bus,
                k as u32 + 1,
                spec.transformer.v_hv_v / 1000.0,
            ));
        }
        // Probes and lumped loads need a power to be compiled; they start at zero.
        let mut pf = PowerFlow::new(&net).map_err(|source| UnbalanceError::Solve {
            case: "compiling the plant".into(),
            source,
        })?;
        // Heavily unbalanced points with a large PV injection contract more slowly than a
        // feeder at nominal load; allow more iterations than OpenDSS's 15.
        pf.set_max_iterations(100);
        if kind == NetworkKind::Feeder {
            if let Some(k) = feeder_phase_w.iter().position(|&w| w <= 0.0) {
                return Err(UnbalanceError::EmptyPhase(k + 1));
            }
        }
        Ok(Self {
            pf,
            s_phase_va: h.rating_va / 3.0,
            i_rated_a: bess::rated_phase_current_a(spec),
            handles: h,
            network: kind,
            pcc_loads: [first, first + 1, first + 2],
            feeder_loads: if kind == NetworkKind::Feeder {
                feeder_loads
            } else {
                Vec::new()
            },
            feeder_phase_w,
        })
    }

    /// Sets the loads and PV so that the BESS phase powers are `p_pu` (pu of the
    /// per-phase rating, before losses) at load power factor `pf`, with the PV just large
    /// enough that no load is negative; solves and measures.
    pub fn solve_point(&mut self, p_pu: [f64; 3], pf: f64) -> Result<PccState, UnbalanceError> {
        let pv_pu = p_pu.iter().fold(0.0f64, |a, &p| a.max(-p));
        self.solve_point_pv(p_pu, pf, pv_pu)
    }

    /// [`Self::solve_point`] with the balanced PV output `pv_pu` per phase (pu of the
    /// BESS per-phase rating; raised to the smallest that keeps every load
    /// non-negative): the loads are `p_pu + pv_pu` at power factor `pf`.
    pub fn solve_point_pv(
        &mut self,
        p_pu: [f64; 3],
        pf: f64,
        pv_pu: f64,
    ) -> Result<PccState, UnbalanceError> {
        let pv_pu = p_pu.iter().fold(pv_pu.max(0.0), |a, &p| a.max(-p));
        let loads: [f64; 3] = p_pu.map(|p| p + pv_pu);
        let tan = (1.0 - pf * pf).max(0.0).sqrt() / pf;
        let sph = self.s_phase_va;
        match self.network {
            NetworkKind::Pcc => {
                for k in 0..3 {
                    let w = loads[k] * sph;
                    self.pf.set_load_power(self.pcc_loads[k], w, w * tan);
                }
            }
            NetworkKind::Feeder => {
                let f: [f64; 3] = [0, 1, 2].map(|k| loads[k] * sph / self.feeder_phase_w[k]);
                for &(i, sh, nominal) in &self.feeder_loads {
                    let factor: f64 = (0..3).map(|k| sh[k] * f[k]).sum();
                    let w = nominal * factor;
                    self.pf.set_load_power(i, w, w * tan);
                }
            }
        }
        if let Some(pv) = self.handles.pv {
            self.pf
                .set_inverter_power(pv, Complex64::new(3.0 * pv_pu * sph, 0.0));
        }
        self.pf.solve().map_err(|source| UnbalanceError::Solve {
            case: format!("BESS at {p_pu:?} pu, pf {pf}, PV {pv_pu} pu per phase"),
            source,
        })?;
        Ok(bess::measure(&self.pf, &self.handles)?)
    }

    /// Rated per-phase apparent power of the BESS, VA.
    pub fn s_phase_va(&self) -> f64 {
        self.s_phase_va
    }

    /// Largest inverter phase current of the present solution, pu of the rated phase
    /// current.
    pub fn inverter_current_max_pu(&self) -> Result<f64, UnbalanceError> {
        let i = bess::inverter_currents_a(&self.pf, &self.handles)?;
        Ok(i.iter().map(|x| x.norm()).fold(0.0, f64::max) / self.i_rated_a)
    }
}

/// Sweeps every curve of `settings` on `case`; curves run in parallel, points of a curve
/// in order of increasing unbalance (each warm-started from the last). Points whose
/// target would exceed the phase rating are not run.
pub fn sweep(
    case: &PlantCase,
    settings: &SweepSettings,
) -> Result<Vec<CurvePoint>, UnbalanceError> {
    let mut keys = Vec::new();
    // The lumped plant is symmetric under a rotation of the phases, and its PV and loads
    // meet at one bus: there, only the placements a rotation does not reach, and the
    // least PV.
    let lumped = case.network == NetworkKind::Pcc;
    let pv_levels = if lumped {
        &settings.pv_extra_pu[..settings.pv_extra_pu.len().min(1)]
    } else {
        &settings.pv_extra_pu[..]
    };
    for &pattern in &settings.patterns {
        let rotations: &[u8] = match (settings.all_placements, lumped, pattern) {
            (false, _, _) => &[0],
            (true, true, Pattern::TwoPhase) => &[0, 3],
            (true, true, _) => &[0],
            (true, false, _) => pattern.rotations(),
        };
        for &rotation in rotations {
            for &loading in &settings.loadings {
                for &pf in &settings.power_factors {
                    for &direction in &settings.directions {
                        for &pv_extra_pu in pv_levels {
                            keys.push(CurveKey {
                                pattern,
                                rotation,
                                loading,
                                pv_extra_pu,
                                pf,
                                direction,
                                network: case.network,
                            });
                        }
                    }
                }
            }
        }
    }
    let curves: Result<Vec<Vec<CurvePoint>>, UnbalanceError> = keys
        .par_iter()
        .map(|key| {
            let mut c = case.clone();
            let mut out = Vec::new();
            for step in 0.. {
                let target_puf = step as f64 * settings.puf_step;
                let d = match key.pattern {
                    Pattern::OneHeavy | Pattern::OneLight => target_puf / 2.0,
                    Pattern::TwoPhase => target_puf,
                };
                let p = placed_p_pu(key.pattern, key.rotation, key.loading, d, key.direction);
                if p.iter().any(|x| x.abs() > settings.p_phase_max_pu + 1e-12) {
                    break;
                }
                let pv = p.iter().fold(0.0f64, |a, &x| a.max(-x)) + key.pv_extra_pu;
                let state = c.solve_point_pv(p, key.pf, pv)?;
                let i_max = c.inverter_current_max_pu()?;
                if i_max > settings.i_inverter_max_pu + 1e-9 {
                    break;
                }
                let stop = state.vuf > settings.vuf_stop;
                out.push(CurvePoint {
                    key: *key,
                    d,
                    target_puf,
                    state,
                    i_inverter_max_pu: i_max,
                });
                if stop {
                    break;
                }
            }
            Ok(out)
        })
        .collect();
    Ok(curves?.into_iter().flatten().collect())
}

/// Ranges of random operating points (for checking a limit table on points it was not
/// drawn from): the loads rescaled per phase at a common power factor, any unbalance
/// direction, any PV level.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomPoints {
    /// Candidates drawn.
    pub count: usize,
    /// Seed of the generator (SplitMix64, one stream per candidate).
    pub seed: u64,
    /// Average |P_k| of the BESS, pu of the per-phase rating (uniform).
    pub loading_pu: (f64, f64),
    /// Load power factor, lagging (uniform).
    pub power_factor: (f64, f64),
    /// Largest PUF asked for (uniform from 0), before losses.
    pub puf_max: f64,
    /// PV output beyond the least that keeps every load non-negative, pu of the BESS
    /// per-phase rating per phase (uniform).
    pub pv_extra_pu: (f64, f64),
    /// Candidates whose inverter phase current exceeds this, pu of rated, are outside
    /// the rating and dropped.
    pub i_inverter_max_pu: f64,
}

/// One random operating point, solved.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomPoint {
    /// BESS phase powers asked for, pu of S/3 (before losses).
    pub p_pu: [f64; 3],
    /// Load power factor.
    pub pf: f64,
    /// PV output per phase, pu of S/3.
    pub pv_pu: f64,
    /// The measurement.
    pub state: PccState,
    /// Largest inverter phase current, pu of rated.
    pub i_inverter_max_pu: f64,
}

fn splitmix(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// The candidate `i` of `r`: (phase powers pu, pf, PV pu), from its own stream.
pub fn random_candidate(r: &RandomPoints, i: usize) -> ([f64; 3], f64, f64) {
    let mut st = r.seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    let mut u = |(a, b): (f64, f64)| a + (b - a) * splitmix(&mut st);
    let m = u(r.loading_pu);
    let pf = u(r.power_factor);
    let pv = u(r.pv_extra_pu);
    let theta = u((0.0, std::f64::consts::TAU));
    let puf = u((0.0, r.puf_max));
    let sign = if u((0.0, 1.0)) < 0.5 { 1.0 } else { -1.0 };
    // A deviation in the plane sum = 0, in any direction, scaled to the PUF drawn.
    let c: [f64; 3] = [0, 1, 2].map(|k| (theta - k as f64 * std::f64::consts::TAU / 3.0).cos());
    let cmax = c.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let p = c.map(|x| sign * (m + puf * x / cmax));
    (p, pf, pv)
}

/// Solves the candidates of `r` on `case` in parallel (chunks of candidates on their
/// own copy of the case) and keeps those within the inverter's current rating.
pub fn random_points(
    case: &PlantCase,
    r: &RandomPoints,
) -> Result<Vec<RandomPoint>, UnbalanceError> {
    let chunk = 64;
    let starts: Vec<usize> = (0..r.count).step_by(chunk).collect();
    let parts: Result<Vec<Vec<RandomPoint>>, UnbalanceError> = starts
        .par_iter()
        .map(|&s0| {
            let mut c = case.clone();
            let mut out = Vec::new();
            for i in s0..(s0 + chunk).min(r.count) {
                let (p, pf, pv) = random_candidate(r, i);
                let state = c.solve_point_pv(p, pf, pv)?;
                let i_max = c.inverter_current_max_pu()?;
                if i_max <= r.i_inverter_max_pu {
                    out.push(RandomPoint {
                        p_pu: p,
                        pf,
                        pv_pu: pv,
                        state,
                        i_inverter_max_pu: i_max,
                    });
                }
            }
            Ok(out)
        })
        .collect();
    Ok(parts?.into_iter().flatten().collect())
}

/// The PUF on `basis` at which VUF first reaches `vuf_limit` along one curve (points in
/// order of increasing unbalance), by linear interpolation; `None` when it never does.
pub fn crossing(points: &[&CurvePoint], vuf_limit: f64, basis: Basis) -> Option<f64> {
    let first = points.first()?;
    if first.state.vuf >= vuf_limit {
        return Some(basis.puf(&first.state));
    }
    points.windows(2).find_map(|w| {
        let (a, b) = (&w[0].state, &w[1].state);
        (a.vuf < vuf_limit && b.vuf >= vuf_limit).then(|| {
            let f = (vuf_limit - a.vuf) / (b.vuf - a.vuf);
            let (pa, pb) = (basis.puf(a), basis.puf(b));
            pa + f * (pb - pa)
        })
    })
}

/// The curves of a sweep that end at the phase cap (or the pattern's largest phase
/// power) before reaching `vuf_limit`: (curve, PUF of its last point on `basis`,
/// largest inverter current there, pu).
pub fn cap_ends(points: &[CurvePoint], vuf_limit: f64, basis: Basis) -> Vec<(CurveKey, f64, f64)> {
    let mut out: Vec<(CurveKey, f64, f64)> = Vec::new();
    for (k, pts) in curves(points) {
        if crossing(&pts, vuf_limit, basis).is_none() {
            if let Some(last) = pts.last() {
                out.push((k, basis.puf(&last.state), last.i_inverter_max_pu));
            }
        }
    }
    out
}

/// The points of each curve, in order of first appearance (a sweep writes a curve's
/// points together; scattered points of one curve are gathered).
pub fn curves(points: &[CurvePoint]) -> Vec<(CurveKey, Vec<&CurvePoint>)> {
    let mut out: Vec<(CurveKey, Vec<&CurvePoint>)> = Vec::new();
    for p in points {
        match out.last_mut() {
            Some((k, v)) if *k == p.key => v.push(p),
            _ => match out.iter_mut().find(|(k, _)| *k == p.key) {
                Some((_, v)) => v.push(p),
                None => out.push((p.key, vec![p])),
            },
        }
    }
    out
}

/// A power-unbalance limit.
#[derive(Debug, Clone, PartialEq)]
pub struct PufLimit {
    /// The largest PUF that keeps VUF within the limit; where no swept curve reaches the
    /// VUF limit this is the largest PUF swept and `binding` is false.
    pub puf: f64,
    /// True when some curve reaches the VUF limit.
    pub binding: bool,
    /// The curve that sets it.
    pub worst: Option<CurveKey>,
}

/// Limits on `basis` over the given points' curves that pass `select`, for one VUF
/// limit: (worst over all patterns, per pattern).
pub fn limits(
    points: &[CurvePoint],
    vuf_limit: f64,
    basis: Basis,
    select: &dyn Fn(&CurveKey) -> bool,
) -> (PufLimit, Vec<(Pattern, PufLimit)>) {
    let max_puf = points
        .iter()
        .filter(|p| select(&p.key))
        .map(|p| basis.puf(&p.state))
        .fold(0.0, f64::max);
    let per_curve: Vec<(CurveKey, Option<f64>)> = curves(points)
        .into_iter()
        .filter(|(k, _)| select(k))
        .map(|(k, pts)| (k, crossing(&pts, vuf_limit, basis)))
        .collect();
    let fold = |filter: &dyn Fn(&CurveKey) -> bool| -> PufLimit {
        let mut best = PufLimit {
            puf: max_puf,
            binding: false,
            worst: None,
        };
        for (k, c) in &per_curve {
            if let (true, Some(v)) = (filter(k), c) {
                if !best.binding || *v < best.puf {
                    best = PufLimit {
                        puf: *v,
                        binding: true,
                        worst: Some(*k),
                    };
                }
            }
        }
        best
    };
    let worst = fold(&|_| true);
    let per = Pattern::ALL
        .iter()
        .map(|&pat| (pat, fold(&|k: &CurveKey| k.pattern == pat)))
        .collect();
    (worst, per)
}

/// Sequence impedances of a plant seen from its PCC, ohm: (Z1, Z2, Z0) of the BESS side
/// alone and the grounding transformer's zero-sequence impedance (if any).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceImpedances {
    /// BESS positive-sequence impedance, ohm.
    pub z1_ohm: Complex64,
    /// BESS negative-sequence impedance, ohm.
    pub z2_ohm: Complex64,
    /// BESS zero-sequence impedance, ohm.
    pub z0_ohm: Complex64,
    /// Grounding transformer zero-sequence impedance, ohm.
    pub z0_gt_ohm: Option<Complex64>,
}

/// Measures the BESS plant's sequence impedances at the PCC by injecting pure sequence
/// currents into the plant alone (no feeder, no grounding transformer), and adds the
/// grounding transformer's own.
pub fn sequence_impedances(
    spec: &BessPlantSpec,
    frequency_hz: f64,
) -> Result<SequenceImpedances, UnbalanceError> {
    let mut bare = spec.clone();
    bare.grounding = None;
    bare.pv = None;
    let case = PlantCase::lumped(&bare, frequency_hz)?;
    let pf = &case.pf;
    let k: Vec<usize> = (1..=3)
        .filter_map(|p| pf.node_index(&case.handles.pcc_bus, p))
        .collect();
    let one = Complex64::new(1.0, 0.0);
    let sets = [[one, A2, A], [one, A, A2], [one, one, one]];
    let mut z = [Complex64::new(0.0, 0.0); 3];
    for (s, set) in sets.iter().enumerate() {
        let inj: Vec<(usize, Complex64)> = (0..3).map(|p| (k[p], set[p])).collect();
        let v = pf.linear_response(&inj);
        let vs = sequence::fortescue([v[k[0]], v[k[1]], v[k[2]]]);
        z[s] = [vs.positive, vs.negative, vs.zero][s];
    }
    let z0_gt_ohm = spec.grounding.as_ref().map(|g| {
        let zb = spec.transformer.v_hv_v.powi(2) / g.rating_va;
        match g.kind {
            GroundingKind::Zigzag | GroundingKind::YgDelta => g.z0_pu * zb,
        }
    });
    Ok(SequenceImpedances {
        z1_ohm: z[0],
        z2_ohm: z[1],
        z0_ohm: z[2],
        z0_gt_ohm,
    })
}

/// Closed-form estimate of one curve's limit: loads at rated voltage draw fixed
/// currents; the PCC voltages are `V2 = -(Z2) I2`, `V0 = -(Z0 || Z0_gt) I0`,
/// `V1 = E - Z1 I1` with the BESS carrying the PV-net positive sequence and its share of
/// the zero sequence. Returns the PUF of the BESS phase powers at which VUF reaches
/// `vuf_limit`, or `None` within the phase rating.
pub fn closed_form_limit(
    z: &SequenceImpedances,
    spec: &BessPlantSpec,
    key: &CurveKey,
    vuf_limit: f64,
) -> Option<f64> {
    let s_ph = spec.bess.rating_va / 3.0;
    let v_ph = spec.transformer.v_hv_v / 3f64.sqrt();
    let zb = v_ph * v_ph / s_ph;
    let (z1, z2, z0b) = (z.z1_ohm / zb, z.z2_ohm / zb, z.z0_ohm / zb);
    let z0 = match z.z0_gt_ohm {
        Some(g) => {
            let g = g / zb;
            z0b * g / (z0b + g)
        }
        None => z0b,
    };
    let tan = (1.0 - key.pf * key.pf).max(0.0).sqrt() / key.pf;
    let e = spec.bess.v_setpoint_pu;
    let vnom = [Complex64::new(1.0, 0.0), A2, A];
    let step = 0.0005;
    let mut prev: Option<(f64, f64)> = None;
    for n in 0.. {
        let target = n as f64 * step;
        let d = match key.pattern {
            Pattern::OneHeavy | Pattern::OneLight => target / 2.0,
            Pattern::TwoPhase => target,
        };
        let p = target_p_pu(key.pattern, key.loading, d, key.direction);
        if p.iter().any(|x| x.abs() > 1.0 + 1e-12) {
            return None;
        }
        let pv = p.iter().fold(0.0f64, |a, &x| a.max(-x));
        let i_load: [Complex64; 3] = [0, 1, 2].map(|k| {
            let l = p[k] + pv;
            (Complex64::new(l, l * tan) / vnom[k]).conj()
        });
        let il = sequence::fortescue(i_load);
        let i_pv1 = (Complex64::new(3.0 * pv, 0.0) / 3.0).conj();
        let i1b = il.positive - i_pv1;
        let v0 = -z0 * il.zero;
        let v2 = -z2 * il.negative;
        let v1 = e - z1 * i1b;
        let i_bess = sequence::from_sequence(Sequence {
            zero: -v0 / z0b,
            positive: i1b,
            negative: il.negative,
        });
        let v = sequence::from_sequence(Sequence {
            zero: v0,
            positive: v1,
            negative: v2,
        });
        let pb: [f64; 3] = [0, 1, 2].map(|k| (v[k] * i_bess[k].conj()).re);
        let avg = (pb[0] + pb[1] + pb[2]) / 3.0;
        let puf = pb.iter().map(|x| (x - avg).abs()).fold(0.0, f64::max);
        let vuf = (v2.norm_sqr() + v0.norm_sqr()).sqrt() / v1.norm();
        if vuf >= vuf_limit {
            return Some(match prev {
                Some((pp, pv)) => pp + (vuf_limit - pv) / (vuf - pv) * (puf - pp),
                None => puf,
            });
        }
        prev = Some((puf, vuf));
    }
    None
}

/// The sequence model near an operating point: PCC (V2, V0) and their Jacobian with
/// respect to the BESS phase powers.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceModel {
    /// BESS active power per phase at the operating point, W.
    pub p_w: [f64; 3],
    /// BESS reactive power per phase at the operating point, var.
    pub q_var: [f64; 3],
    /// Positive-sequence PCC voltage, pu of the PCC line-to-neutral base.
    pub v1_pu: f64,
    /// Negative-sequence PCC voltage (re, im), pu of the PCC line-to-neutral base, phase a
    /// of V1 as reference.
    pub v2_pu: [f64; 2],
    /// Zero-sequence PCC voltage (re, im), pu, same reference.
    pub v0_pu: [f64; 2],
    /// d(Re V2, Im V2, Re V0, Im V0) / d(P_a, P_b, P_c, Q_a, Q_b, Q_c): voltages in pu of
    /// the PCC line-to-neutral base, powers in pu of the per-phase rating S/3.
    pub jacobian: [[f64; 6]; 4],
}

fn rotate_to_v1(s: &PccState, x: Complex64, vbase: f64) -> [f64; 2] {
    let r = s.v_seq.positive.conj() / s.v_seq.positive.norm();
    let y = x * r / vbase;
    [y.re, y.im]
}

/// Linearises (V2, V0) at the PCC about the operating point `p_pu` (pu of S/3, before
/// losses) at power factor `pf`: [`sequence_model_at`] on the case's own probes.
pub fn sequence_model(
    case: &PlantCase,
    p_pu: [f64; 3],
    pf: f64,
) -> Result<SequenceModel, UnbalanceError> {
    let mut c = case.clone();
    c.solve_point(p_pu, pf)?;
    let probes = c.pcc_loads;
    let handles = c.handles.clone();
    sequence_model_at(&mut c.pf, &handles, probes)
}

/// The Jacobian of (Re V2, Im V2, Re V0, Im V0) in the BESS phase powers from six probe
/// directions: `dx` the powers' change and `dy` the voltages' per direction (columns),
/// `J = dY dX^-1` (the 6x6 real inverse through the complex helper).
fn probe_jacobian(dx: &[[f64; 6]; 6], dy: &[[f64; 6]; 4]) -> Result<[[f64; 6]; 4], UnbalanceError> {
    let mut m = crate::linalg::CMat::zeros(6);
    for i in 0..6 {
        for j in 0..6 {
            m.set(i, j, Complex64::new(dx[i][j], 0.0));
        }
    }
    let inv = m.inverse().ok_or_else(|| UnbalanceError::Solve {
        case: "sequence-model probes are linearly dependent".into(),
        source: PhasorError::NoSource,
    })?;
    let mut jac = [[0.0; 6]; 4];
    for i in 0..4 {
        for j in 0..6 {
            jac[i][j] = (0..6).map(|k| dy[i][k] * inv.get(k, j).re).sum();
        }
    }
    Ok(jac)
}

/// Linearises (V2, V0) at the PCC about the present operating point of `pf` by central
/// differences of the BESS phase powers: the single-phase probe loads `probes` at the
/// PCC (one per phase) are moved by +-1 % of S/3 in P and in Q, and the resulting change
/// of the measured BESS powers is the independent variable. The probes are restored.
pub fn sequence_model_at(
    pf: &mut PowerFlow,
    handles: &BessHandles,
    probes: [usize; 3],
) -> Result<SequenceModel, UnbalanceError> {
    let solve = |pf: &mut PowerFlow, what: &str| {
        pf.solve().map_err(|source| UnbalanceError::Solve {
            case: what.into(),
            source,
        })
    };
    solve(pf, "sequence-model operating point")?;
    let base = bess::measure(pf, handles)?;
    let vbase = base.v_seq.positive.norm() / base.v1_pu;
    let sph = handles.rating_va / 3.0;
    let h = 0.01 * sph;
    let baseline: Vec<(f64, f64)> = probes
        .iter()
        .map(|&i| (pf.network().loads[i].p_w, pf.network().loads[i].q_var))
        .collect();
    let obs = |s: &PccState| -> ([f64; 6], [f64; 4]) {
        let x = [
            s.p_w[0] / sph,
            s.p_w[1] / sph,
            s.p_w[2] / sph,
            s.q_var[0] / sph,
            s.q_var[1] / sph,
            s.q_var[2] / sph,
        ];
        let v2 = rotate_to_v1(&base, s.v_seq.negative, vbase);
        let v0 = rotate_to_v1(&base, s.v_seq.zero, vbase);
        (x, [v2[0], v2[1], v0[0], v0[1]])
    };
    let start_v = pf.voltages().to_vec();
    let mut dx = [[0.0; 6]; 6];
    let mut dy = [[0.0; 6]; 4];
    for j in 0..6 {
        let (k, is_q) = (j % 3, j >= 3);
        let mut res = Vec::new();
        for sign in [1.0, -1.0] {
            let (p0, q0) = baseline[k];
            let (p, q) = if is_q {
                (p0, q0 + sign * h)
            } else {
                (p0 + sign * h, q0)
            };
            // A probe of 1 % of the phase rating about the factored point: `Y` stays.
            pf.perturb_load_power(probes[k], p, q);
            pf.set_voltages(&start_v);
            solve(pf, "sequence-model probe")?;
            res.push(obs(&bess::measure(pf, handles)?));
            pf.perturb_load_power(probes[k], p0, q0);
        }
        for i in 0..6 {
            dx[i][j] = res[0].0[i] - res[1].0[i];
        }
        for i in 0..4 {
            dy[i][j] = res[0].1[i] - res[1].1[i];
        }
    }
    pf.set_voltages(&start_v);
    solve(pf, "sequence-model operating point")?;
    let jac = probe_jacobian(&dx, &dy)?;
    let (_, y0) = obs(&base);
    Ok(SequenceModel {
        p_w: base.p_w,
        q_var: base.q_var,
        v1_pu: base.v1_pu,
        v2_pu: [y0[0], y0[1]],
        v0_pu: [y0[2], y0[3]],
        jacobian: jac,
    })
}

/// Fixed-point steps of [`PowerFlow::incremental_response`] in
/// [`sequence_model_incremental`]: on the default IEEE 123 plant its Jacobian then
/// differs from [`sequence_model_at`]'s central differences by less than 1e-3 of its
/// largest entry (`plant/tests`, `sequence_model_methods_agree`).
pub const SEQUENCE_REFINEMENTS: usize = 3;

/// The same linearisation as [`sequence_model_at`] at the present solution of `pf`,
/// without new power-flow solutions: each probe direction (1 W, or 1 var, more drawn at
/// a PCC phase node, `dI = conj(dS / V_k)`) goes through
/// [`PowerFlow::incremental_response`] (every load on its own voltage law), the BESS's
/// power change is [`bess::MeterResponse::power`] of the voltage change and the change
/// of (V2, V0) its Fortescue transform at the PCC. Six directions
/// ([`PowerFlow::incremental_responses`], one batch) of `1 + SEQUENCE_REFINEMENTS` solves
/// with the factored `Y` each, against the fourteen power-flow solutions of the central
/// differences. `pf` must hold a converged
/// solution.
pub fn sequence_model_incremental(
    pf: &PowerFlow,
    handles: &BessHandles,
    probes: [usize; 3],
) -> Result<SequenceModel, UnbalanceError> {
    let base = bess::measure(pf, handles)?;
    let vbase = base.v_seq.positive.norm() / base.v1_pu;
    let sph = handles.rating_va / 3.0;
    let meter = bess::MeterResponse::new(pf, handles)?;
    let zero = Complex64::new(0.0, 0.0);
    let pcc = meter.pcc_nodes();
    let v = pf.voltages();
    // The six probe directions' injections, then their responses in one batch.
    let mut sets: Vec<Vec<(usize, Complex64)>> = Vec::with_capacity(6);
    for j in 0..6 {
        let (k, is_q) = (j % 3, j >= 3);
        // The probe's own nodes (its phase node, and its neutral if it has one).
        let nodes = pf.load_node_currents(probes[k]);
        let Some(&(hi, _)) = nodes.first() else {
            return Err(UnbalanceError::Solve {
                case: format!("sequence-model probe {k} has no node"),
                source: PhasorError::NoSource,
            });
        };
        let lo = nodes.get(1).map(|&(n, _)| n);
        let vb = v[hi] - lo.map_or(zero, |n| v[n]);
        if vb.norm_sqr() == 0.0 {
            return Err(UnbalanceError::Solve {
                case: format!("sequence-model probe {k} has no voltage"),
                source: PhasorError::NoSource,
            });
        }
        let ds = if is_q {
            Complex64::new(0.0, sph)
        } else {
            Complex64::new(sph, 0.0)
        };
        let di = (ds / vb).conj();
        let mut inj = vec![(hi, -di)];
        if let Some(n) = lo {
            inj.push((n, di));
        }
        sets.push(inj);
    }
    let set_refs: Vec<&[(usize, Complex64)]> = sets.iter().map(|s| &s[..]).collect();
    let responses = pf.incremental_responses(&set_refs, SEQUENCE_REFINEMENTS);
    let mut dx = [[0.0; 6]; 6];
    let mut dy = [[0.0; 6]; 4];
    for (j, dv) in responses.iter().enumerate() {
        let s = meter.power(dv);
        let x = [
            s[0].re / sph,
            s[1].re / sph,
            s[2].re / sph,
            s[0].im / sph,
            s[1].im / sph,
            s[2].im / sph,
        ];
        let dseq = crate::sequence::fortescue(pcc.map(|n| n.map_or(zero, |n| dv[n])));
        let v2 = rotate_to_v1(&base, dseq.negative, vbase);
        let v0 = rotate_to_v1(&base, dseq.zero, vbase);
        let y = [v2[0], v2[1], v0[0], v0[1]];
        for i in 0..6 {
            dx[i][j] = x[i];
        }
        for i in 0..4 {
            dy[i][j] = y[i];
        }
    }
    let jac = probe_jacobian(&dx, &dy)?;
    let v2 = rotate_to_v1(&base, base.v_seq.negative, vbase);
    let v0 = rotate_to_v1(&base, base.v_seq.zero, vbase);
    Ok(SequenceModel {
        p_w: base.p_w,
        q_var: base.q_var,
        v1_pu: base.v1_pu,
        v2_pu: v2,
        v0_pu: v0,
        jacobian: jac,
    })
}

/// The calibration curve: loads lumped at the PCC, unity power factor, the BESS
/// supplying at half load; the limit on `basis` is the lowest over the three patterns.
pub fn calibration_limit(
    spec: &BessPlantSpec,
    frequency_hz: f64,
    vuf_limit: f64,
    basis: Basis,
) -> Result<f64, UnbalanceError> {
    let case = PlantCase::lumped(spec, frequency_hz)?;
    let settings = SweepSettings {
        loadings: vec![0.5],
        power_factors: vec![1.0],
        directions: vec![Direction::Supplying],
        patterns: Pattern::ALL.to_vec(),
        pv_extra_pu: vec![0.0],
        all_placements: false,
        puf_step: 0.02,
        p_phase_max_pu: 1.0,
        i_inverter_max_pu: f64::INFINITY,
        vuf_stop: 2.0 * vuf_limit,
    };
    let pts = sweep(&case, &settings)?;
    Ok(limits(&pts, vuf_limit, basis, &|_| true).0.puf)
}

/// Finds the three-limb zero-sequence magnetising reactance (pu on the transformer
/// rating, `Z_m0 = j x`) for which [`calibration_limit`] at `vuf_limit` equals
/// `target_puf`, by bisection on `[lo, hi]`.
pub fn calibrate_zm0(
    spec: &BessPlantSpec,
    frequency_hz: f64,
    vuf_limit: f64,
    target_puf: f64,
    (lo, hi): (f64, f64),
) -> Result<f64, UnbalanceError> {
    let at = |x: f64| -> Result<f64, UnbalanceError> {
        let mut s = spec.clone();
        s.transformer.core = crate::bess::CoreType::ThreeLimb;
        s.transformer.zm0_pu = Complex64::new(0.0, x);
        calibration_limit(&s, frequency_hz, vuf_limit, Basis::Meter)
    };
    let (mut a, mut b) = (lo, hi);
    let (fa, fb) = (at(a)?, at(b)?);
    // The limit falls as the zero-sequence impedance rises.
    if !(fa >= target_puf && fb <= target_puf) {
        return Err(UnbalanceError::Calibration {
            lo,
            hi,
            target: target_puf,
            at_lo: fa,
            at_hi: fb,
        });
    }
    for _ in 0..40 {
        let m = 0.5 * (a + b);
        if at(m)? > target_puf {
            a = m;
        } else {
            b = m;
        }
        if b - a < 1e-5 {
            break;
        }
    }
    Ok(0.5 * (a + b))
}
