//! Three-phase unbalanced power flow by fixed-point current injection.
//!
//! The network is compiled into the nodal admittance matrix `Y` of every phase, neutral
//! and internal node (ground eliminated), stamped from the element primitives of
//! [`yprim`]: lines, transformers, capacitors, source impedances, and every load's
//! admittance at rated voltage. The loads' departure from that admittance is an injected
//! current, so the solution is the fixed point of
//!
//! ```text
//!     Y V(k+1) = I_source - sum_loads ( I_load(V(k)) - Y_load V(k) )
//! ```
//!
//! with `Y` factored once ([`crate::sparse`]). The iteration stops when no node voltage
//! moves by more than the tolerance (pu of its base). This is OpenDSS's own "normal"
//! solution, and it converges in a few iterations on distribution feeders from a
//! no-load (flat) start; in a time series each solve starts from the last one.
//!
//! Regulator controls ([`crate::network::RegControl`]) act in a static control loop as in
//! OpenDSS: after each converged solution every out-of-band regulator asks for a tap
//! change, the pending requests with the shortest delay are carried out, and the feeder
//! is solved again, until every regulated voltage is in band.
//!
//! ```no_run
//! use plant::{dss, phasor::PowerFlow};
//! let script = dss::read_file("scenarios/ieee123/IEEE123Master.dss".as_ref()).unwrap();
//! let mut pf = PowerFlow::new(&script.network).unwrap();
//! let report = pf.solve().unwrap();
//! println!("{} iterations, losses {:.1} kW", report.iterations, pf.losses().re / 1e3);
//! ```

mod capcontrol;
pub mod yprim;

use capcontrol::{compile_cap_controls, CapAction, CapState, CompiledCapControl};

use crate::linalg::CMat;
use crate::network::{Connection, ControlMode, LoadModel, Network};
use crate::sparse::{Lu, SparseError, Symbolic, Triplets};
use num_complex::Complex64;
use std::collections::HashMap;
use std::sync::Arc;

/// OpenDSS's default convergence tolerance, pu: the iteration limit applies to it.
pub const OPENDSS_DEFAULT_TOLERANCE_PU: f64 = 1e-4;

/// A solution within [`OPENDSS_DEFAULT_TOLERANCE_PU`] after `MaxIterations` iterations
/// may take this many times `MaxIterations` in all to reach a tighter tolerance.
pub const EXTRA_ITERATIONS_FACTOR: usize = 10;

/// Errors of the phasor solution. Each names the element or node concerned.
#[derive(Debug, thiserror::Error)]
pub enum PhasorError {
    /// The circuit has no enabled voltage source.
    #[error("the circuit has no enabled voltage source")]
    NoSource,
    /// An element's primitive matrix could not be built.
    #[error("{element}: {reason}")]
    BadElement {
        /// Element, as `Class.name`.
        element: String,
        /// What is wrong.
        reason: String,
    },
    /// A conductor count does not match the element's definition.
    #[error("{element}: terminal {terminal} has {got} conductors, {want} expected")]
    Conductors {
        /// Element, as `Class.name`.
        element: String,
        /// Terminal number, 1-based.
        terminal: usize,
        /// Conductors given.
        got: usize,
        /// Conductors needed.
        want: usize,
    },
    /// A regulator control names a transformer that does not exist.
    #[error("RegControl.{regcontrol}: transformer `{transformer}` does not exist (or winding {winding} is out of range)")]
    UnknownTransformer {
        /// Control name.
        regcontrol: String,
        /// Transformer it names.
        transformer: String,
        /// Winding it names.
        winding: usize,
    },
    /// The nodal matrix is singular at a node (floating or isolated).
    #[error("the nodal admittance matrix is singular at node {node}: it is isolated or floating")]
    Singular {
        /// Node, as `bus.phase`.
        node: String,
    },
    /// The power flow did not converge.
    #[error("power flow did not converge in {iterations} iterations: largest voltage change {change_pu:e} pu at node {node}")]
    NotConverged {
        /// Iterations made.
        iterations: usize,
        /// Node with the largest change in the last iteration, `bus.phase`.
        node: String,
        /// That change, pu of the node's voltage base.
        change_pu: f64,
    },
}

/// One node of the compiled system.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeInfo {
    /// Bus name, lower case.
    pub bus: String,
    /// Node number at the bus (1, 2, 3 phases; 4... neutrals; internal nodes > 1000).
    pub node: u32,
    /// Line-to-neutral voltage base, V.
    pub vbase_v: f64,
}

/// Element kinds that are stamped into `Y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementKind {
    /// A voltage source.
    Vsource,
    /// A line or switch.
    Line,
    /// A transformer.
    Transformer,
    /// A capacitor.
    Capacitor,
    /// A sequence-admittance shunt.
    Shunt,
}

/// A compiled element: its primitive, and for each conductor the system node (None:
/// ground or an open conductor).
#[derive(Debug, Clone)]
pub struct CompiledElement {
    /// Kind.
    pub kind: ElementKind,
    /// Index into the network's list of that kind.
    pub index: usize,
    /// `Class.name`.
    pub name: String,
    /// Primitive admittance over the connected conductors, S.
    pub y: CMat,
    /// System node of each conductor of `y`.
    pub nodes: Vec<Option<usize>>,
    /// Number of conductors of each terminal (in `y`'s order).
    pub terminal_sizes: Vec<usize>,
    /// Norton current injected into each conductor (sources only), A.
    pub injection: Vec<Complex64>,
}

/// One load branch (a wye phase or a delta leg).
#[derive(Debug, Clone, Copy)]
struct LoadBranch {
    load: usize,
    hi: Option<usize>,
    lo: Option<usize>,
    /// Rated power of the branch, VA (P + jQ).
    s_va: Complex64,
    vbase_v: f64,
    model: LoadModel,
    vmin: f64,
    vmax: f64,
    vlow: f64,
    /// Admittance stamped into Y for this branch, S.
    y_stamped: Complex64,
    /// False for generators, PVSystems and storage: the load multiplier does not scale
    /// them (OpenDSS's `LoadMult` applies to loads only).
    scaled: bool,
}

impl LoadBranch {
    /// Rated power at load multiplier `mult`: P scaled, Q too except for models 6 and 7.
    #[inline]
    fn s_at(&self, mult: f64) -> Complex64 {
        if !self.scaled {
            self.s_va
        } else if self.model.q_is_fixed() {
            Complex64::new(self.s_va.re * mult, self.s_va.im)
        } else {
            self.s_va * mult
        }
    }

    /// Current drawn by the branch at branch voltage `v`, with multiplier `mult`.
    #[inline]
    fn current(&self, v: Complex64, mult: f64) -> Complex64 {
        load_current(
            self.model,
            self.s_at(mult),
            self.vbase_v,
            self.vmin,
            self.vmax,
            self.vlow,
            v,
        )
    }
}

/// OpenDSS's load law: the current drawn by one load branch of rated power `s_va` (VA,
/// at the branch base `vbase_v`, V, the load multiplier applied) at branch voltage `v`
/// (RMS phasor, V). With `Y = conj(S) / Vb^2`:
///
/// - below `vlow` (pu): `I = Y V` for every model;
/// - within `[vmin, vmax]` the model's law: 1 `conj(S/V)`; 2 `Y V`; 3 `conj(P/V) + j Im(Y) V`;
///   4 `conj(P r^a / V) + conj(j Q r^b / V)` with `r = |V|/Vb`; 5 `conj(S / (Vb V/|V|))`;
///   6 `conj(S/V)`; 7 `conj(P/V) + j Im(Y) V`; 8 the ZIPV sum of a Z, an I and a P part,
///   each split into P and Q fractions;
/// - above `vmax` the admittance that draws the rating at `vmax` (`Y / vmax^2`; model 5
///   `Y / vmax`; 6 and 7 keep their fixed reactive part);
/// - between `vlow` and `vmin` the current magnitude runs linearly from `Y Vlow` at `vlow`
///   to the model's current at `vmin` (`Y Vb vmin / vmin^2`, model 5 `Y Vb`), as
///   OpenDSS's `InterpolateY95_YLow`; models 6 and 7 use `Re(Y)/vmin^2 + j Im(Y)`.
///
/// A Generator (model 1, [`LoadModel::GeneratorPq`]) has no `vlow` region: `Y / vmin^2`
/// below `vmin`. A Generator model 3 ([`LoadModel::GeneratorPv`]) is `conj(S/V)` at every
/// voltage (its Q is set by the solver). A current-limited source
/// ([`LoadModel::LimitedCurrent`]) is `conj(S/V)` down to `vmin` and
/// `conj(S / (vmin Vb V/|V|))` below it (`conj(S)` in place of `S` for Generator model 7). Model 8 multiplies all but the lowest region by the drop-out factor
/// `(1 + tanh(500 (|V|/Vb - v_drop))) / 2` when `v_drop > 0`. The phasor solver and the
/// EMT's controlled loads both use this one law.
#[inline]
pub fn load_current(
    model: LoadModel,
    s_va: Complex64,
    vbase_v: f64,
    vmin: f64,
    vmax: f64,
    vlow: f64,
    v: Complex64,
) -> Complex64 {
    let vb = vbase_v;
    let nsq = v.norm_sqr();
    // sqrt of the squared norm: `norm()` goes through `hypot`, several times slower.
    let vmag = nsq.sqrt();
    // The common case first: constant power within [vmin, vmax] (above vlow),
    // `conj(S / V) = conj(S) V / |V|^2`, before any of the admittances below.
    if matches!(model, LoadModel::ConstantPq | LoadModel::GeneratorPq)
        && vmag > vmin * vb
        && vmag <= vmax * vb
        && (vmag > vlow * vb || model == LoadModel::GeneratorPq)
    {
        return s_va.conj() * v * (1.0 / nsq);
    }
    let yeq = s_va.conj() / (vb * vb);
    if vmag <= vlow * vb && model != LoadModel::GeneratorPq {
        return yeq * v;
    }
    let j = Complex64::new(0.0, 1.0);
    // Admittance between vlow and vmin, interpolating the current magnitude from Y vlow Vb
    // to `i_min` (the model's current at vmin).
    let interp = |i_min: Complex64| {
        let i_low = yeq * (vlow * vb);
        let slope = (i_min - i_low) / ((vmin - vlow) * vb);
        (i_low + slope * (vmag - vlow * vb)) / vmag
    };
    let y95 = if vmin != 0.0 {
        yeq / (vmin * vmin)
    } else {
        Complex64::new(0.0, 0.0)
    };
    let y105 = if vmax != 0.0 {
        yeq / (vmax * vmax)
    } else {
        yeq
    };
    let y105_i = if vmax != 0.0 { yeq / vmax } else { yeq };
    let y_interp_pq = || interp(y95 * (vmin * vb));
    let y_interp_i = || interp(yeq * vb);
    let below = vmag <= vmin * vb;
    let above = vmag > vmax * vb;
    match model {
        LoadModel::ConstantZ => yeq * v,
        LoadModel::ConstantPq | LoadModel::MotorPConstQz | LoadModel::Cvr { .. } if below => {
            y_interp_pq() * v
        }
        LoadModel::ConstantPq | LoadModel::MotorPConstQz | LoadModel::Cvr { .. } if above => {
            y105 * v
        }
        LoadModel::ConstantPq => (s_va / v).conj(),
        LoadModel::MotorPConstQz => (Complex64::new(s_va.re, 0.0) / v).conj() + j * yeq.im * v,
        LoadModel::Cvr { watts, vars } => {
            let r = vmag / vb;
            let pf = if watts != 1.0 { r.powf(watts) } else { r };
            let ip = if pf > 0.0 {
                (Complex64::new(s_va.re * pf, 0.0) / v).conj()
            } else {
                Complex64::new(0.0, 0.0)
            };
            let iq = if vars == 2.0 {
                j * yeq.im * v
            } else {
                let qf = if vars == 3.0 { r * r * r } else { r.powf(vars) };
                (Complex64::new(0.0, s_va.im * qf) / v).conj()
            };
            ip + iq
        }
        LoadModel::ConstantI if below => y_interp_i() * v,
        LoadModel::ConstantI if above => y105_i * v,
        LoadModel::ConstantI => (s_va / (v / vmag * vb)).conj(),
        LoadModel::FixedQ | LoadModel::FixedQz if below => Complex64::new(y95.re, yeq.im) * v,
        LoadModel::FixedQ | LoadModel::FixedQz if above => Complex64::new(y105.re, yeq.im) * v,
        LoadModel::FixedQ => (s_va / v).conj(),
        LoadModel::FixedQz => (Complex64::new(s_va.re, 0.0) / v).conj() + j * yeq.im * v,
        LoadModel::GeneratorPq if below => y95 * v,
        LoadModel::GeneratorPq if above => y105 * v,
        LoadModel::GeneratorPq => (s_va / v).conj(),
        LoadModel::GeneratorPv { .. } | LoadModel::LimitedCurrent { .. } if vmag == 0.0 => {
            Complex64::new(0.0, 0.0)
        }
        LoadModel::GeneratorPv { .. } => (s_va / v).conj(),
        LoadModel::LimitedCurrent { flip_q } if vmag < vmin * vb => {
            let s = if flip_q { s_va.conj() } else { s_va };
            (s / (v / vmag * (vmin * vb))).conj()
        }
        LoadModel::LimitedCurrent { .. } => (s_va / v).conj(),
        LoadModel::Zipv(z) => {
            let part = |y: Complex64, fp: f64, fq: f64| Complex64::new(y.re * fp, y.im * fq);
            let i = if below {
                (part(yeq, z[0], z[3])
                    + part(y_interp_i(), z[1], z[4])
                    + part(y_interp_pq(), z[2], z[5]))
                    * v
            } else if above {
                (part(yeq, z[0], z[3]) + part(y105_i, z[1], z[4]) + part(y105, z[2], z[5])) * v
            } else {
                part(yeq, z[0], z[3]) * v
                    + (Complex64::new(s_va.re * z[1], s_va.im * z[4]) / (v / vmag * vb)).conj()
                    + (Complex64::new(s_va.re * z[2], s_va.im * z[5]) / v).conj()
            };
            if z[6] > 0.0 {
                let x = 500.0 * (vmag / vb - z[6]);
                i * (0.5 * (1.0 + x.tanh()))
            } else {
                i
            }
        }
    }
}

/// A grid-following inverter bound to its nodes.
#[derive(Debug, Clone, Copy)]
struct CompiledInverter {
    index: usize,
    nodes: [Option<usize>; 3],
    /// Power delivered, VA.
    s_va: Complex64,
}

impl CompiledInverter {
    /// Phase currents injected for phase voltages `v`: balanced, positive sequence,
    /// `I1 = conj(S / (3 V1))`.
    #[inline]
    fn currents(&self, v: [Complex64; 3]) -> [Complex64; 3] {
        let a = crate::sequence::A;
        let a2 = crate::sequence::A2;
        let v1 = (v[0] + a * v[1] + a2 * v[2]) / 3.0;
        if v1.norm_sqr() == 0.0 {
            return [Complex64::new(0.0, 0.0); 3];
        }
        let i1 = (self.s_va / (v1 * 3.0)).conj();
        [i1, a2 * i1, a * i1]
    }
}

/// A Generator model 3 (constant P and |V|) bound to its load branches.
#[derive(Debug, Clone, Copy)]
struct PvControl {
    /// Its branches: `branches[first..first + count]`.
    first: usize,
    count: usize,
    /// Target of the branch-voltage magnitude average, V.
    target_v: f64,
    /// Reactive power limits per branch, var delivered (OpenDSS's `varMax`, `varMin`).
    qmax: f64,
    qmin: f64,
}

/// A regulator control bound to its compiled transformer.
#[derive(Debug, Clone)]
struct CompiledReg {
    reg: usize,
    /// Index into `PowerFlow::elements`.
    element: usize,
    /// Index into the network's transformers.
    transformer: usize,
    /// Winding, 0-based.
    winding: usize,
    /// Conductor (in the element's primitive) of the monitored winding's high side and
    /// low side.
    hi: usize,
    lo: usize,
    /// Remote sensing: the regulated bus's node(s) (the second for a delta winding).
    remote: Option<(usize, Option<usize>)>,
}

/// The outcome of [`PowerFlow::solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct SolveReport {
    /// Power-flow iterations over all control iterations.
    pub iterations: usize,
    /// Control iterations (solutions followed by a control check).
    pub control_iterations: usize,
    /// True when every regulator ended in band (or controls are off).
    pub controls_settled: bool,
}

/// A regulator's state after a solution.
#[derive(Debug, Clone, PartialEq)]
pub struct RegulatorState {
    /// RegControl name.
    pub name: String,
    /// Transformer name.
    pub transformer: String,
    /// Tap of the controlled winding, pu.
    pub tap_pu: f64,
    /// Tap position in steps from 1.0 pu.
    pub step: i32,
    /// Compensated voltage on the PT secondary, V.
    pub v_compensated_v: f64,
}

/// The compiled network, its factored admittance matrix and its present solution.
#[derive(Debug, Clone)]
pub struct PowerFlow {
    net: Network,
    nodes: Vec<NodeInfo>,
    elements: Vec<CompiledElement>,
    branches: Vec<LoadBranch>,
    /// Per load of the network's list, the indices of its branches.
    load_branches: Vec<Vec<usize>>,
    inverters: Vec<CompiledInverter>,
    pv_controls: Vec<PvControl>,
    regs: Vec<CompiledReg>,
    caps: Vec<CompiledCapControl>,
    source_current: Vec<Complex64>,
    sym: Arc<Symbolic>,
    lu: Lu<Complex64>,
    scatter: Vec<u32>,
    triplets: Triplets<Complex64>,
    /// Present node voltages, V.
    v: Vec<Complex64>,
    /// Present load multiplier.
    load_mult: f64,
    /// Load multiplier whose admittance is stamped in Y.
    stamped_mult: f64,
    tolerance_pu: f64,
    max_iter: usize,
    work: Vec<Complex64>,
    rhs: Vec<Complex64>,
    /// 1 / vbase^2 per node, 1/V^2.
    inv_vbase_sq: Vec<f64>,
    /// Nodes with no path to a source (behind open switches, or missing nodes): held at
    /// 0 V by a conductance to ground.
    dead: Vec<usize>,
    /// Load data changed since `Y` was last stamped.
    y_dirty: bool,
    /// Per element: the Norton currents of a source at its EMF as defined (scaled by
    /// [`PowerFlow::set_source_scale`]); empty for other elements.
    injection_rated: Vec<Vec<Complex64>>,
}

impl PowerFlow {
    /// Compiles `net`, computes the voltage bases (series-only no-load solution, nearest of
    /// `VoltageBases`) and factors `Y`. The voltages start at the no-load solution.
    pub fn new(net: &Network) -> Result<Self, PhasorError> {
        let net = net.clone();
        if !net.vsources.iter().any(|v| v.enabled) {
            return Err(PhasorError::NoSource);
        }
        let mut index: HashMap<(String, u32), usize> = HashMap::new();
        let mut nodes: Vec<NodeInfo> = Vec::new();
        let mut node_of = |bus: &str, node: u32, nodes: &mut Vec<NodeInfo>| -> Option<usize> {
            if node == 0 {
                return None;
            }
            let key = (bus.to_string(), node);
            Some(*index.entry(key).or_insert_with(|| {
                nodes.push(NodeInfo {
                    bus: bus.to_string(),
                    node,
                    vbase_v: 0.0,
                });
                nodes.len() - 1
            }))
        };
        let freq = net.options.base_frequency_hz;
        let mut elements = Vec::new();
        let mut source_current = Vec::new();
        for (i, vs) in net.vsources.iter().enumerate().filter(|(_, v)| v.enabled) {
            let name = format!("Vsource.{}", vs.name);
            check_conductors(&name, 1, vs.bus1.nodes.len(), vs.phases)?;
            check_conductors(&name, 2, vs.bus2.nodes.len(), vs.phases)?;
            let (y, inj) = yprim::vsource(vs).ok_or_else(|| PhasorError::BadElement {
                element: name.clone(),
                reason: "singular source impedance".into(),
            })?;
            let mut cn = Vec::new();
            for t in [&vs.bus1, &vs.bus2] {
                for &n in &t.nodes {
                    cn.push(node_of(&t.bus, n, &mut nodes));
                }
            }
            elements.push(CompiledElement {
                kind: ElementKind::Vsource,
                index: i,
                name,
                y,
                nodes: cn,
                terminal_sizes: vec![vs.phases, vs.phases],
                injection: inj,
            });
        }
        for (i, tr) in net
            .transformers
            .iter()
            .enumerate()
            .filter(|(_, t)| t.enabled)
        {
            let name = format!("Transformer.{}", tr.name);
            let y = yprim::transformer(tr).ok_or_else(|| PhasorError::BadElement {
                element: name.clone(),
                reason: "zero rating or singular short-circuit impedances".into(),
            })?;
            let mut cn = Vec::new();
            let mut sizes = Vec::new();
            for (w, wdg) in tr.windings.iter().enumerate() {
                let want = yprim::winding_conductors(wdg, tr.phases);
                let nodes_w = pad_nodes(&wdg.terminal.nodes, want);
                check_conductors(&name, w + 1, nodes_w.len(), want)?;
                for &n in &nodes_w {
                    cn.push(node_of(&wdg.terminal.bus, n, &mut nodes));
                }
                sizes.push(want);
            }
            let inj = vec![Complex64::new(0.0, 0.0); y.n()];
            elements.push(CompiledElement {
                kind: ElementKind::Transformer,
                index: i,
                name,
                y,
                nodes: cn,
                terminal_sizes: sizes,
                injection: inj,
            });
        }
        for (i, ln) in net.lines.iter().enumerate().filter(|(_, l)| l.enabled) {
            if !ln.closed[0] && !ln.closed[1] {
                continue;
            }
            let name = format!("Line.{}", ln.name);
            check_conductors(&name, 1, ln.bus1.nodes.len(), ln.phases)?;
            check_conductors(&name, 2, ln.bus2.nodes.len(), ln.phases)?;
            let y = yprim::line(ln, freq).ok_or_else(|| PhasorError::BadElement {
                element: name.clone(),
                reason: "singular or non-finite series impedance".into(),
            })?;
            let n = ln.phases;
            let open: Vec<bool> = (0..2 * n).map(|c| !ln.closed[c / n]).collect();
            let mut cn = Vec::new();
            let mut sizes = Vec::new();
            for (t, term) in [&ln.bus1, &ln.bus2].into_iter().enumerate() {
                if ln.closed[t] {
                    for &nd in &term.nodes {
                        cn.push(node_of(&term.bus, nd, &mut nodes));
                    }
                    sizes.push(n);
                }
            }
            let y = if open.iter().any(|&o| o) {
                yprim::kron_reduce(&y, &open).ok_or_else(|| PhasorError::BadElement {
                    element: name.clone(),
                    reason: "open terminal cannot be reduced".into(),
                })?
            } else {
                y
            };
            let inj = vec![Complex64::new(0.0, 0.0); y.n()];
            elements.push(CompiledElement {
                kind: ElementKind::Line,
                index: i,
                name,
                y,
                nodes: cn,
                terminal_sizes: sizes,
                injection: inj,
            });
        }
        for (i, cap) in net.capacitors.iter().enumerate().filter(|(_, c)| c.enabled) {
            let name = format!("Capacitor.{}", cap.name);
            check_conductors(&name, 1, cap.bus1.nodes.len(), cap.phases)?;
            check_conductors(&name, 2, cap.bus2.nodes.len(), cap.phases)?;
            let y = yprim::capacitor(cap, freq);
            let mut cn = Vec::new();
            for t in [&cap.bus1, &cap.bus2] {
                for &n in &t.nodes {
                    cn.push(node_of(&t.bus, n, &mut nodes));
                }
            }
            let inj = vec![Complex64::new(0.0, 0.0); y.n()];
            elements.push(CompiledElement {
                kind: ElementKind::Capacitor,
                index: i,
                name,
                y,
                nodes: cn,
                terminal_sizes: vec![cap.phases, cap.phases],
                injection: inj,
            });
        }
        for (i, sh) in net.shunts.iter().enumerate().filter(|(_, s)| s.enabled) {
            let name = format!("SequenceShunt.{}", sh.name);
            check_conductors(&name, 1, sh.bus1.nodes.len(), 3)?;
            let y = yprim::sequence_shunt(sh.y1_s, sh.y0_s);
            let cn = sh
                .bus1
                .nodes
                .iter()
                .map(|&n| node_of(&sh.bus1.bus, n, &mut nodes))
                .collect();
            elements.push(CompiledElement {
                kind: ElementKind::Shunt,
                index: i,
                name,
                y,
                nodes: cn,
                terminal_sizes: vec![3],
                injection: vec![Complex64::new(0.0, 0.0); 3],
            });
        }
        let mut inverters = Vec::new();
        for (i, inv) in net.inverters.iter().enumerate().filter(|(_, v)| v.enabled) {
            let name = format!("CurrentInverter.{}", inv.name);
            check_conductors(&name, 1, inv.bus1.nodes.len(), 3)?;
            let cn: Vec<Option<usize>> = inv
                .bus1
                .nodes
                .iter()
                .map(|&n| node_of(&inv.bus1.bus, n, &mut nodes))
                .collect();
            inverters.push(CompiledInverter {
                index: i,
                nodes: [cn[0], cn[1], cn[2]],
                s_va: Complex64::new(inv.p_w, inv.q_var),
            });
        }
        let mut branches = Vec::new();
        let mut pv_controls = Vec::new();
        for (i, ld) in net.loads.iter().enumerate().filter(|(_, l)| l.enabled) {
            let name = format!("Load.{}", ld.name);
            let ph = ld.phases;
            let want = match (ld.conn, ph) {
                (Connection::Wye, _) => ph + 1,
                (Connection::Delta, 1) => 2,
                (Connection::Delta, _) => ph,
            };
            let nl = pad_nodes(&ld.bus1.nodes, want);
            check_conductors(&name, 1, nl.len(), want)?;
            let cn: Vec<Option<usize>> = nl
                .iter()
                .map(|&n| node_of(&ld.bus1.bus, n, &mut nodes))
                .collect();
            let vb = ld.branch_vbase_v();
            if vb.is_nan() || vb <= 0.0 {
                return Err(PhasorError::BadElement {
                    element: name,
                    reason: "rated kV must be positive".into(),
                });
            }
            let s = Complex64::new(ld.p_w, ld.q_var) / ph as f64;
            let scaled = !["generator.", "pvsystem.", "storage."]
                .iter()
                .any(|k| ld.name.starts_with(k));
            if let LoadModel::GeneratorPv {
                vpu,
                qmax_var,
                qmin_var,
            } = ld.model
            {
                // OpenDSS averages a delta element's line-line magnitudes divided by
                // sqrt 3 and compares them with `Vpu kV / sqrt 3`, or with `Vpu kV` for
                // one phase (so a 1-phase delta generator holds sqrt 3 Vpu kV).
                let quirk = if ld.conn == Connection::Delta && ph == 1 {
                    3f64.sqrt()
                } else {
                    1.0
                };
                pv_controls.push(PvControl {
                    first: branches.len(),
                    count: ph,
                    target_v: vpu * vb * quirk,
                    qmax: qmax_var / ph as f64,
                    qmin: qmin_var / ph as f64,
                });
            }
            for p in 0..ph {
                let (hi, lo) = match (ld.conn, ph) {
                    (Connection::Wye, _) => (cn[p], cn[ph]),
                    (Connection::Delta, 1) => (cn[0], cn[1]),
                    (Connection::Delta, _) => (cn[p], cn[(p + 1) % ph]),
                };
                branches.push(LoadBranch {
                    load: i,
                    hi,
                    lo,
                    s_va: s,
                    vbase_v: vb,
                    model: ld.model,
                    vmin: ld.vminpu,
                    vmax: ld.vmaxpu,
                    vlow: ld.vlowpu,
                    y_stamped: Complex64::new(0.0, 0.0),
                    scaled,
                });
            }
        }
        let mut regs = Vec::new();
        for (r, rc) in net
            .reg_controls
            .iter()
            .enumerate()
            .filter(|(_, r)| r.enabled)
        {
            let unknown = || PhasorError::UnknownTransformer {
                regcontrol: rc.name.clone(),
                transformer: rc.transformer.clone(),
                winding: rc.winding,
            };
            let ti = net
                .transformers
                .iter()
                .position(|t| t.name == rc.transformer)
                .ok_or_else(unknown)?;
            let tr = &net.transformers[ti];
            if !tr.enabled {
                // A control of a transformer that is out of service does nothing.
                continue;
            }
            if rc.winding == 0 || rc.winding > tr.windings.len() {
                return Err(unknown());
            }
            let w = rc.winding - 1;
            let e = elements
                .iter()
                .position(|e| e.kind == ElementKind::Transformer && e.index == ti)
                .ok_or_else(unknown)?;
            let offset: usize = tr.windings[..w]
                .iter()
                .map(|wd| yprim::winding_conductors(wd, tr.phases))
                .sum();
            let p = rc.pt_phase.clamp(1, tr.phases) - 1;
            let dir = yprim::delta_direction(tr);
            let (hi, lo) = yprim::winding_element_conductors(&tr.windings[w], tr.phases, p, dir);
            let remote = match &rc.remote_bus {
                None => None,
                Some(t) => {
                    let find = |n: u32| index.get(&(t.bus.clone(), n)).copied();
                    let missing = || PhasorError::BadElement {
                        element: format!("RegControl.{}", rc.name),
                        reason: format!("regulated bus `{}` (bus=) has no such node", t.bus),
                    };
                    let first = find(t.nodes[0]).ok_or_else(missing)?;
                    let second = match tr.windings[w].conn {
                        Connection::Delta => Some(find(t.nodes[1]).ok_or_else(missing)?),
                        Connection::Wye => None,
                    };
                    Some((first, second))
                }
            };
            regs.push(CompiledReg {
                reg: r,
                element: e,
                transformer: ti,
                winding: w,
                hi: offset + hi,
                lo: offset + lo,
                remote,
            });
        }
        let caps = compile_cap_controls(&net, &elements)?;
        let n = nodes.len();
        let mut src = vec![Complex64::new(0.0, 0.0); n];
        for e in &elements {
            for (c, node) in e.nodes.iter().enumerate() {
                if let Some(k) = node {
                    src[*k] += e.injection[c];
                }
            }
        }
        source_current.extend(src);
        // Symbolic analysis over the full pattern (elements and loads).
        let mut pattern = Triplets::<Complex64>::new(n);
        stamp_elements(&mut pattern, &elements);
        for b in &branches {
            stamp_pair(&mut pattern, b.hi, b.lo, Complex64::new(1.0, 0.0));
        }
        for i in 0..n {
            pattern.push(i, i, Complex64::new(0.0, 0.0));
        }
        let sym = Symbolic::analyse(n, pattern.pattern());
        let dead = dead_nodes(n, &elements, &branches);
        // No-load solution for the voltage bases.
        let mut noload = Triplets::new(n);
        stamp_elements(&mut noload, &elements);
        stamp_dead(&mut noload, &dead);
        let lu0 = Lu::factor(&sym, &noload).map_err(|e| singular(e, &nodes))?;
        let mut v0 = source_current.clone();
        lu0.solve_in_place(&mut v0);
        // The bases come from the series-only no-load solution, as OpenDSS's
        // CalcVoltageBases (no capacitors, line charging or magnetising branches); where
        // that system is singular, from the full no-load solution.
        let v_series = series_only_noload(&net, &elements, &sym, &dead, &source_current);
        assign_bases(&net, &mut nodes, v_series.as_deref().unwrap_or(&v0));
        let load_mult = net.options.load_mult;
        let tolerance_pu = net.options.tolerance_pu;
        let max_iter = net.options.max_iter.max(1);
        let mut pf = PowerFlow {
            net,
            nodes,
            elements,
            branches,
            inverters,
            pv_controls,
            regs,
            caps,
            source_current,
            sym: Arc::clone(&sym),
            lu: lu0,
            scatter: Vec::new(),
            triplets: Triplets::new(n),
            v: v0,
            load_mult,
            stamped_mult: load_mult,
            tolerance_pu,
            max_iter,
            work: vec![Complex64::new(0.0, 0.0); n],
            rhs: vec![Complex64::new(0.0, 0.0); n],
            inv_vbase_sq: Vec::new(),
            y_dirty: false,
            injection_rated: Vec::new(),
            dead,
            load_branches: Vec::new(),
        };
        pf.load_branches = vec![Vec::new(); pf.net.loads.len()];
        for (i, b) in pf.branches.iter().enumerate() {
            if let Some(l) = pf.load_branches.get_mut(b.load) {
                l.push(i);
            }
        }
        pf.injection_rated = pf
            .elements
            .iter()
            .map(|e| {
                if e.kind == ElementKind::Vsource {
                    e.injection.clone()
                } else {
                    Vec::new()
                }
            })
            .collect();
        pf.inv_vbase_sq = pf
            .nodes
            .iter()
            .map(|nd| 1.0 / (nd.vbase_v * nd.vbase_v))
            .collect();
        pf.refactor()?;
        Ok(pf)
    }

    /// Re-assembles `Y` from the element primitives and the loads at the present load
    /// multiplier and refactors it numerically (the symbolic analysis is kept).
    fn refactor(&mut self) -> Result<(), PhasorError> {
        self.y_dirty = false;
        let mult = self.load_mult;
        for b in &mut self.branches {
            b.y_stamped = b.s_at(mult).conj() / (b.vbase_v * b.vbase_v);
        }
        self.stamped_mult = mult;
        self.triplets.clear();
        stamp_elements(&mut self.triplets, &self.elements);
        for b in &self.branches {
            stamp_pair(&mut self.triplets, b.hi, b.lo, b.y_stamped);
        }
        stamp_dead(&mut self.triplets, &self.dead);
        if self.scatter.len() != self.triplets.entries().len() {
            self.scatter = self
                .sym
                .scatter_map(&self.triplets)
                .map_err(|e| singular(e, &self.nodes))?;
        }
        self.lu
            .refactor_mapped(&self.triplets, &self.scatter)
            .map_err(|e| singular(e, &self.nodes))
    }

    /// Sets the multiplier on every load's rated P and Q (time series). `Y` is not
    /// refactored: the change enters through the load currents.
    pub fn set_load_mult(&mut self, mult: f64) {
        self.load_mult = mult;
    }

    /// Sets the rated power of load `index` (index in the network's list), W and var.
    /// `Y` is refactored at the next [`PowerFlow::solve`] so that the new rated admittance
    /// is in it; [`PowerFlow::solve_power_flow`] alone converges on the old one.
    pub fn set_load_power(&mut self, index: usize, p_w: f64, q_var: f64) {
        let Some(ld) = self.net.loads.get_mut(index) else {
            return;
        };
        ld.p_w = p_w;
        ld.q_var = q_var;
        let s = Complex64::new(p_w, q_var) / ld.phases as f64;
        for &i in &self.load_branches[index] {
            self.branches[i].s_va = s;
        }
        self.y_dirty = true;
    }

    /// Sets the power of load `index` like [`PowerFlow::set_load_power`], but keeps the
    /// factored `Y`: the departure from the admittance stamped in it enters through the
    /// load's injected current (as a load multiplier's does), so the fixed point is the
    /// same and only the contraction per iteration differs. For small changes about a
    /// factored operating point (sensitivity probes), this saves a refactorisation per
    /// solve; setting the stamped power back leaves `Y` exact again.
    pub fn perturb_load_power(&mut self, index: usize, p_w: f64, q_var: f64) {
        let dirty = self.y_dirty;
        self.set_load_power(index, p_w, q_var);
        self.y_dirty = dirty;
    }

    /// Present load multiplier.
    pub fn load_mult(&self) -> f64 {
        self.load_mult
    }

    /// Sets the convergence tolerance, pu of the node voltage bases.
    pub fn set_tolerance_pu(&mut self, tol: f64) {
        self.tolerance_pu = tol;
    }

    /// Sets the most iterations per solution.
    pub fn set_max_iterations(&mut self, n: usize) {
        self.max_iter = n.max(1);
    }

    /// The currents load `index` (index in the network's list) draws from its nodes at
    /// the present voltages, A: `(node, I)` with `I` out of the network at that node
    /// (a wye phase draws `I` from its phase node and returns it at its neutral).
    pub fn load_node_currents(&self, index: usize) -> Vec<(usize, Complex64)> {
        let mut out: Vec<(usize, Complex64)> = Vec::new();
        let Some(mine) = self.load_branches.get(index) else {
            return out;
        };
        for b in mine.iter().map(|&i| &self.branches[i]) {
            let vb = self.node_v(b.hi) - self.node_v(b.lo);
            let i = b.current(vb, self.load_mult);
            if let Some(k) = b.hi {
                out.push((k, i));
            }
            if let Some(k) = b.lo {
                out.push((k, -i));
            }
        }
        out
    }

    /// The Norton currents source `vsource` injects at its nodes at its present scale, A:
    /// `linear_response` of them is the change of every voltage per unit change of the
    /// source's EMF scale.
    pub fn source_injection(&self, vsource: usize) -> Vec<(usize, Complex64)> {
        let mut out = Vec::new();
        for e in self
            .elements
            .iter()
            .filter(|e| e.kind == ElementKind::Vsource && e.index == vsource)
        {
            for (c, node) in e.nodes.iter().enumerate() {
                if let Some(k) = node {
                    out.push((*k, e.injection[c]));
                }
            }
        }
        out
    }

    /// Scales the EMF of source `vsource` (index in the network's list of sources) to
    /// `scale` times its defined value (magnitude only; angles unchanged). A
    /// current-limited grid-forming inverter is modelled in steady state this way: its
    /// voltage reference falls until its largest phase current is at the limit. The
    /// source currents are summed anew in element order, so the result depends only on
    /// the scales set, not on the order they were set in.
    pub fn set_source_scale(&mut self, vsource: usize, scale: f64) {
        for (e, rated) in self.elements.iter_mut().zip(&self.injection_rated) {
            if e.kind == ElementKind::Vsource && e.index == vsource {
                for (i, r) in e.injection.iter_mut().zip(rated) {
                    *i = r * scale;
                }
            }
        }
        self.source_current
            .iter_mut()
            .for_each(|c| *c = Complex64::new(0.0, 0.0));
        for e in &self.elements {
            for (c, node) in e.nodes.iter().enumerate() {
                if let Some(k) = node {
                    self.source_current[*k] += e.injection[c];
                }
            }
        }
    }

    /// The EMF scale of source `vsource` (1 unless [`PowerFlow::set_source_scale`]
    /// changed it).
    pub fn source_scale(&self, vsource: usize) -> f64 {
        self.elements
            .iter()
            .zip(&self.injection_rated)
            .find(|(e, _)| e.kind == ElementKind::Vsource && e.index == vsource)
            .and_then(|(e, r)| {
                let (k, big) = r
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.norm_sqr().total_cmp(&b.1.norm_sqr()))?;
                (big.norm_sqr() > 0.0).then(|| (e.injection[k] / big).re)
            })
            .unwrap_or(1.0)
    }

    /// Sets the control mode (`Off`: taps stay where they are; `Static`: regulators act at
    /// every [`PowerFlow::solve`] as OpenDSS's snapshot does).
    pub fn set_control_mode(&mut self, mode: crate::network::ControlMode) {
        self.net.options.control_mode = mode;
    }

    /// Tap (pu) of every controlled regulator's winding, in the order of
    /// [`PowerFlow::regulators`].
    pub fn tap_positions(&self) -> Vec<f64> {
        self.regs
            .iter()
            .map(|cr| self.net.transformers[cr.transformer].windings[cr.winding].tap_pu)
            .collect()
    }

    /// Sets the regulators' taps (pu, the order of [`PowerFlow::tap_positions`]), each
    /// clamped to its winding's range, and refactors `Y` once. A list of another length
    /// is an error.
    pub fn set_tap_positions(&mut self, taps: &[f64]) -> Result<(), PhasorError> {
        if taps.len() != self.regs.len() {
            return Err(PhasorError::BadElement {
                element: "RegControl".into(),
                reason: format!(
                    "{} tap positions given for {} regulators",
                    taps.len(),
                    self.regs.len()
                ),
            });
        }
        let mut changed = false;
        for (cr, &tap) in self.regs.clone().iter().zip(taps) {
            let tr = &mut self.net.transformers[cr.transformer];
            let w = &mut tr.windings[cr.winding];
            let new = tap.clamp(w.min_tap_pu, w.max_tap_pu);
            if new == w.tap_pu {
                continue;
            }
            w.tap_pu = new;
            let y = yprim::transformer(tr).ok_or_else(|| PhasorError::BadElement {
                element: format!("Transformer.{}", tr.name),
                reason: "singular after tap change".into(),
            })?;
            self.elements[cr.element].y = y;
            changed = true;
        }
        if changed {
            self.refactor()?;
        }
        Ok(())
    }

    /// Solves the power flow from the present voltages, without controls. Returns the
    /// number of iterations.
    ///
    /// Convergence: the largest change of any node voltage (complex, pu of its base)
    /// between two iterations is at most the tolerance. That is at least as strict as
    /// OpenDSS's test on magnitudes. The iteration limit is OpenDSS's `MaxIterations` to
    /// reach OpenDSS's own default tolerance (1e-4 pu): a solution that is within 1e-4 by
    /// then but not yet within gfems's tighter tolerance (1e-6 unless the script sets one)
    /// is given up to [`EXTRA_ITERATIONS_FACTOR`] times `MaxIterations` in all to finish,
    /// so gfems converges wherever OpenDSS does (the 4-bus transformer cases at 0.79 pu
    /// need 16 to 31 iterations for 1e-6).
    pub fn solve_power_flow(&mut self) -> Result<usize, PhasorError> {
        let n = self.nodes.len();
        let mult = self.load_mult;
        let mut worst = (0usize, f64::INFINITY);
        let budget = self.max_iter.saturating_mul(EXTRA_ITERATIONS_FACTOR);
        let dqdv = self.pv_sensitivities();
        // `rhs` starts each iteration as the source currents: here, then in the pass that
        // compares the new voltages with the old (one pass over the nodes, no copy).
        self.rhs.copy_from_slice(&self.source_current);
        for it in 1..=budget {
            if it > self.max_iter && worst.1 > OPENDSS_DEFAULT_TOLERANCE_PU {
                break;
            }
            self.update_pv_controls(&dqdv);
            for b in &self.branches {
                let vh = b.hi.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
                let vl = b.lo.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
                let vb = vh - vl;
                let comp = b.current(vb, mult) - b.y_stamped * vb;
                if let Some(k) = b.hi {
                    self.rhs[k] -= comp;
                }
                if let Some(k) = b.lo {
                    self.rhs[k] += comp;
                }
            }
            for inv in &self.inverters {
                let vn = inv
                    .nodes
                    .map(|k| k.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]));
                for (c, i) in inv.currents(vn).into_iter().enumerate() {
                    if let Some(k) = inv.nodes[c] {
                        self.rhs[k] += i;
                    }
                }
            }
            self.lu.solve_with_work(&mut self.rhs, &mut self.work);
            // Largest change in pu, compared squared (no square root per node); the new
            // voltages replace the old and `rhs` is reset for the next iteration.
            let mut worst_sq = (0usize, 0.0f64);
            let (v, rhs) = (&mut self.v[..n], &mut self.rhs[..n]);
            let (src, inv) = (&self.source_current[..n], &self.inv_vbase_sq[..n]);
            for i in 0..n {
                let new = rhs[i];
                let d = (new - v[i]).norm_sqr() * inv[i];
                if d > worst_sq.1 || d.is_nan() {
                    worst_sq = (i, d);
                }
                v[i] = new;
                rhs[i] = src[i];
            }
            worst = (worst_sq.0, worst_sq.1.sqrt());
            if !worst.1.is_finite() {
                break;
            }
            if worst.1 <= self.tolerance_pu {
                return Ok(it);
            }
        }
        let node = &self.nodes[worst.0];
        Err(PhasorError::NotConverged {
            iterations: if worst.1 > OPENDSS_DEFAULT_TOLERANCE_PU {
                self.max_iter
            } else {
                budget
            },
            node: format!("{}.{}", node.bus, node.node),
            change_pu: worst.1,
        })
    }

    /// Branch voltage of load branch `b` at the present voltages.
    #[inline]
    fn branch_v(&self, b: &LoadBranch) -> Complex64 {
        b.hi.map_or(Complex64::new(0.0, 0.0), |k| self.v[k])
            - b.lo.map_or(Complex64::new(0.0, 0.0), |k| self.v[k])
    }

    /// For each Generator model 3, the change of reactive power (var per branch) per volt
    /// of its branch-voltage average, from the factored `Y` at the present voltages: one
    /// var more on each branch injects `conj(j / V)`, and `Y` gives the voltage change.
    /// (OpenDSS measures the same slope with a bumped solution and takes a tenth of it per
    /// iteration; the converged solution is the same: the average at its target, or Q at
    /// a limit.)
    fn pv_sensitivities(&mut self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.pv_controls.len());
        for c in self.pv_controls.clone() {
            let brs = &self.branches[c.first..c.first + c.count];
            let mut rhs = vec![Complex64::new(0.0, 0.0); self.nodes.len()];
            let vb: Vec<Complex64> = brs.iter().map(|b| self.branch_v(b)).collect();
            for (b, v) in brs.iter().zip(&vb) {
                if v.norm_sqr() == 0.0 {
                    continue;
                }
                let di = (Complex64::new(0.0, 1.0) / v).conj();
                if let Some(k) = b.hi {
                    rhs[k] += di;
                }
                if let Some(k) = b.lo {
                    rhs[k] -= di;
                }
            }
            self.lu.solve_with_work(&mut rhs, &mut self.work);
            let node = |k: Option<usize>| k.map_or(Complex64::new(0.0, 0.0), |k| rhs[k]);
            let mut dv = 0.0;
            for (b, v) in brs.iter().zip(&vb) {
                let d = node(b.hi) - node(b.lo);
                let m = v.norm();
                if m > 0.0 {
                    dv += (d * v.conj()).re / m;
                }
            }
            dv /= c.count as f64;
            out.push(if dv > 0.0 && dv.is_finite() {
                1.0 / dv
            } else {
                0.0
            });
        }
        out
    }

    /// Moves each Generator model 3's reactive power towards its voltage target (see
    /// [`PowerFlow::pv_sensitivities`]), within its limits as OpenDSS tests them (above
    /// the maximum: the maximum; else below the minimum: the minimum).
    fn update_pv_controls(&mut self, dqdv: &[f64]) {
        for (c, &slope) in self.pv_controls.iter().zip(dqdv) {
            let brs = &self.branches[c.first..c.first + c.count];
            let mut avg = 0.0;
            for b in brs {
                let vh = b.hi.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
                let vl = b.lo.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
                avg += (vh - vl).norm();
            }
            avg /= c.count as f64;
            // Delivered vars per branch (the branch power is a load's: negative).
            let mut q = -brs[0].s_va.im + slope * (c.target_v - avg);
            if q > c.qmax {
                q = c.qmax;
            } else if q < c.qmin {
                q = c.qmin;
            }
            for b in &mut self.branches[c.first..c.first + c.count] {
                b.s_va.im = -q;
            }
        }
    }

    /// Reactive power each Generator model 3 delivers now, var (total), with the index of
    /// its load in the network's list.
    pub fn pv_generator_vars(&self) -> Vec<(usize, f64)> {
        self.pv_controls
            .iter()
            .map(|c| {
                let b = &self.branches[c.first];
                (b.load, -b.s_va.im * c.count as f64)
            })
            .collect()
    }

    /// Solves as OpenDSS's snapshot does: power flow, then (unless `ControlMode=OFF`)
    /// the static control loop, until no control action is pending or the
    /// control-iteration limit is reached.
    ///
    /// The loop is OpenDSS's: after each converged solution every regulator is sampled in
    /// the order of definition. An out-of-band regulator computes its pending change
    /// `round(dV_pu / step) * step`, with `dV_pu = (Vreg - V_compensated) * PT ratio /
    /// V_winding_base`, and, if it is not yet queued and its tap can move that way, queues
    /// an action at its delay; a regulator back in band leaves the queue. Then the queued
    /// actions with the smallest delay act: each moves its tap by `trunc(0.7 |N|)` steps
    /// of its latest pending change `N` (at least one, at most `MaxTapChange`), within the
    /// tap limits, and the circuit is solved again. `MaxTapChange=0` freezes the tap.
    pub fn solve(&mut self) -> Result<SolveReport, PhasorError> {
        if (self.stamped_mult - self.load_mult).abs() > 0.0 || self.y_dirty {
            self.refactor()?;
        }
        let mut report = SolveReport {
            iterations: 0,
            control_iterations: 0,
            controls_settled: true,
        };
        let max_ctrl = self.net.options.max_control_iter.max(1);
        let controls_on = self.net.options.control_mode != ControlMode::Off;
        // The control queue: per regulator, the delay at which its action is due (None:
        // not queued), and its latest pending change in tap steps.
        let mut queued: Vec<Option<f64>> = vec![None; self.regs.len()];
        let mut pending: Vec<i64> = vec![0; self.regs.len()];
        let mut cap_state: Vec<CapState> = self
            .caps
            .iter()
            .map(|c| CapState::new(&self.net.cap_controls[c.ctrl]))
            .collect();
        loop {
            report.control_iterations += 1;
            report.iterations += self.solve_power_flow()?;
            if !controls_on || (self.regs.is_empty() && self.caps.is_empty()) {
                return Ok(report);
            }
            self.sample_regulators(&mut queued, &mut pending);
            for (c, st) in self.caps.iter().zip(cap_state.iter_mut()) {
                st.sample(c, &self.net, self);
            }
            let due = queued
                .iter()
                .flatten()
                .chain(cap_state.iter().filter_map(|c| c.queued.as_ref()))
                .copied()
                .reduce(f64::min);
            let Some(due) = due else {
                return Ok(report);
            };
            if report.control_iterations >= max_ctrl {
                report.controls_settled = false;
                return Ok(report);
            }
            let mut caps_changed = false;
            for (i, st) in cap_state.iter_mut().enumerate() {
                if st.queued.is_some_and(|t| t <= due) {
                    let cc = self.caps[i].clone();
                    let cap = &mut self.net.capacitors[cc.cap];
                    if st.act(cap) != CapAction::None {
                        let freq = self.net.options.base_frequency_hz;
                        self.elements[cc.cap_element].y = cc.capacitor_y(cap, st.closed, freq);
                        caps_changed = true;
                    }
                }
            }
            if caps_changed {
                self.refactor()?;
            }
            for r in 0..self.regs.len() {
                if queued[r].is_some_and(|t| t <= due) {
                    queued[r] = None;
                    if pending[r] != 0 {
                        let cr = &self.regs[r];
                        let rc = &self.net.reg_controls[cr.reg];
                        let step = self.net.transformers[cr.transformer].windings[cr.winding]
                            .tap_step_pu();
                        let steps = at_least_one_tap(pending[r], step, rc.max_tap_change);
                        self.change_tap(r, steps)?;
                    }
                }
            }
        }
    }

    /// OpenDSS's RegControl `Sample`: updates each regulator's pending change (tap steps)
    /// and its place in the control queue (see [`PowerFlow::solve`]).
    fn sample_regulators(&self, queued: &mut [Option<f64>], pending: &mut [i64]) {
        for (r, cr) in self.regs.iter().enumerate() {
            let rc = &self.net.reg_controls[cr.reg];
            if rc.max_tap_change == 0 {
                pending[r] = 0;
                continue;
            }
            let vc = self.compensated_voltage(cr);
            let err_v = rc.vreg_v - vc;
            if err_v.abs() <= rc.band_v / 2.0 {
                pending[r] = 0;
                queued[r] = None;
                continue;
            }
            let tr = &self.net.transformers[cr.transformer];
            let wdg = &tr.windings[cr.winding];
            let step = wdg.tap_step_pu();
            if step <= 0.0 {
                pending[r] = 0;
                continue;
            }
            let boost_pu = err_v * rc.pt_ratio / yprim::winding_voltage_v(wdg, tr.phases);
            pending[r] = (boost_pu / step).round() as i64;
            let can_move = match pending[r].signum() {
                1 => wdg.tap_pu < wdg.max_tap_pu,
                -1 => wdg.tap_pu > wdg.min_tap_pu,
                _ => false,
            };
            if queued[r].is_none() && can_move {
                queued[r] = Some(rc.delay_s);
            }
        }
    }

    /// Applies `steps` tap steps to regulator `r`'s winding within its limits; returns
    /// false when the tap could not move.
    fn change_tap(&mut self, r: usize, steps: i32) -> Result<bool, PhasorError> {
        let cr = self.regs[r].clone();
        let tr = &mut self.net.transformers[cr.transformer];
        let wdg = &mut tr.windings[cr.winding];
        let step = wdg.tap_step_pu();
        let new = (wdg.tap_pu + steps as f64 * step).clamp(wdg.min_tap_pu, wdg.max_tap_pu);
        if (new - wdg.tap_pu).abs() < step * 1e-6 {
            return Ok(false);
        }
        wdg.tap_pu = new;
        let name = format!("Transformer.{}", tr.name);
        let y = yprim::transformer(tr).ok_or(PhasorError::BadElement {
            element: name,
            reason: "singular after tap change".into(),
        })?;
        self.elements[cr.element].y = y;
        self.refactor()?;
        Ok(true)
    }

    /// Line-drop-compensated voltage of a regulator on its PT secondary, V.
    fn compensated_voltage(&self, cr: &CompiledReg) -> f64 {
        let rc = &self.net.reg_controls[cr.reg];
        if let Some((a, b)) = cr.remote {
            let v = self.v[a] - b.map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
            return v.norm() / rc.remote_pt_ratio;
        }
        let e = &self.elements[cr.element];
        let vnode = |c: usize| e.nodes[c].map_or(Complex64::new(0.0, 0.0), |k| self.v[k]);
        let vw = vnode(cr.hi) - vnode(cr.lo);
        // Current into the element at the monitored conductor; the load current leaves.
        let i_in: Complex64 = (0..e.y.n()).map(|c| e.y.get(cr.hi, c) * vnode(c)).sum();
        let i_line = -i_in;
        let vpt = vw / rc.pt_ratio;
        let z = Complex64::new(rc.r_ldc_v, rc.x_ldc_v);
        (vpt - z * i_line / rc.ct_primary_a).norm()
    }

    /// State of every regulator after the last solution.
    pub fn regulators(&self) -> Vec<RegulatorState> {
        self.regs
            .iter()
            .map(|cr| {
                let rc = &self.net.reg_controls[cr.reg];
                let tr = &self.net.transformers[cr.transformer];
                let w = &tr.windings[cr.winding];
                let step = w.tap_step_pu();
                RegulatorState {
                    name: rc.name.clone(),
                    transformer: tr.name.clone(),
                    tap_pu: w.tap_pu,
                    step: if step > 0.0 {
                        ((w.tap_pu - 1.0) / step).round() as i32
                    } else {
                        0
                    },
                    v_compensated_v: self.compensated_voltage(cr),
                }
            })
            .collect()
    }

    /// Nodes with no path to any source (behind an open switch, or a node no element
    /// but a dead one reaches): OpenDSS solves them at 0 V, and so does gfems.
    pub fn dead_nodes(&self) -> Vec<&NodeInfo> {
        self.dead.iter().map(|&k| &self.nodes[k]).collect()
    }

    /// Steps in service of every controlled capacitor after the last solution (all false
    /// when its control opened it), by capacitor name.
    pub fn controlled_capacitor_states(&self) -> Vec<(String, Vec<bool>)> {
        self.caps
            .iter()
            .map(|c| {
                let cap = &self.net.capacitors[c.cap];
                (cap.name.clone(), cap.states.clone())
            })
            .collect()
    }

    /// Node voltages caused by the current injections alone (node index, A):
    /// `V = Y^-1 I`, with `Y` as stamped (sources as their internal impedance, loads at
    /// their rated-voltage admittance, grid-following inverters as open circuits). The
    /// Thevenin impedances of the network at any set of nodes come from this.
    pub fn linear_response(&self, injections: &[(usize, Complex64)]) -> Vec<Complex64> {
        let mut x = vec![Complex64::new(0.0, 0.0); self.nodes.len()];
        for &(k, i) in injections {
            x[k] += i;
        }
        self.lu.solve_in_place(&mut x);
        x
    }

    /// The first-order change of the solved node voltages for current injections
    /// `injections` (node index, A), with every load and grid-following inverter
    /// following its own law: the solution `dV` of
    ///
    /// `Y dV = dI - sum_b (J_b - y_b) dV_b + sum_inv J_inv dV`,
    ///
    /// with `J` each load branch's (and inverter's) directional derivative of its current
    /// at the present voltages and `y_b` its admittance stamped in `Y`. It starts from
    /// [`PowerFlow::linear_response`] (`J = y`) and takes `refinements` fixed-point steps,
    /// each one solve with the factored `Y` (the same contraction as the power flow's own
    /// iteration: a constant-power load's `J` differs from its stamped `y` by about
    /// `2 y`, so one step takes most of the difference). The derivative of a law that is
    /// not analytic in `V` (constant power: `conj(S/V)`) is taken along `dV` itself by a
    /// difference of 1e-6 of the branch voltage.
    ///
    /// One set of injections: [`PowerFlow::incremental_responses`] with one.
    pub fn incremental_response(
        &self,
        injections: &[(usize, Complex64)],
        refinements: usize,
    ) -> Vec<Complex64> {
        self.incremental_responses(&[injections], refinements)
            .pop()
            .unwrap_or_default()
    }

    /// [`PowerFlow::incremental_response`] of several sets of injections at once (one
    /// `dV` per set, in order): the loads' present currents are evaluated once for all
    /// of them, and each substitution reads the factors once for all
    /// ([`crate::sparse::Lu::solve_many`]). Each set's `dV` is the one it has alone.
    pub fn incremental_responses(
        &self,
        sets: &[&[(usize, Complex64)]],
        refinements: usize,
    ) -> Vec<Vec<Complex64>> {
        let n = self.nodes.len();
        let k = sets.len();
        let zero = Complex64::new(0.0, 0.0);
        // Node-major, the sets interleaved: node i of set r at [i k + r].
        let mut base = vec![zero; n * k];
        for (r, inj) in sets.iter().enumerate() {
            for &(i, c) in inj.iter() {
                base[i * k + r] += c;
            }
        }
        let mut dv = base.clone();
        self.lu.solve_many(&mut dv, k);
        let mult = self.load_mult;
        let at = |i: Option<usize>, x: &[Complex64]| i.map_or(zero, |i| x[i]);
        let at_r = |i: Option<usize>, x: &[Complex64], r: usize| i.map_or(zero, |i| x[i * k + r]);
        // Each load branch's voltage, the step scale of its difference and its current
        // at the present solution; each inverter's likewise.
        let loads: Vec<(Complex64, f64, Complex64)> = if refinements > 0 {
            self.branches
                .iter()
                .map(|b| {
                    let vb = at(b.hi, &self.v) - at(b.lo, &self.v);
                    (
                        vb,
                        1e-6 * vb.norm_sqr().sqrt().max(1.0),
                        b.current(vb, mult),
                    )
                })
                .collect()
        } else {
            Vec::new()
        };
        let invs: Vec<([Complex64; 3], f64, [Complex64; 3])> = if refinements > 0 {
            self.inverters
                .iter()
                .map(|inv| {
                    let vn = inv.nodes.map(|i| at(i, &self.v));
                    let vmag = vn.iter().map(|x| x.norm_sqr().sqrt()).fold(1.0, f64::max);
                    (vn, 1e-6 * vmag, inv.currents(vn))
                })
                .collect()
        } else {
            Vec::new()
        };
        for _ in 0..refinements {
            let mut rhs = base.clone();
            for (b, &(vb, step, i0)) in self.branches.iter().zip(&loads) {
                for r in 0..k {
                    let d = at_r(b.hi, &dv, r) - at_r(b.lo, &dv, r);
                    let dn = d.norm_sqr().sqrt();
                    if dn == 0.0 {
                        continue;
                    }
                    let h = step / dn;
                    let j = (b.current(vb + d * h, mult) - i0) / h;
                    let comp = j - b.y_stamped * d;
                    if let Some(i) = b.hi {
                        rhs[i * k + r] -= comp;
                    }
                    if let Some(i) = b.lo {
                        rhs[i * k + r] += comp;
                    }
                }
            }
            for (inv, (vn, step, i0)) in self.inverters.iter().zip(&invs) {
                for r in 0..k {
                    let dn = inv.nodes.map(|i| at_r(i, &dv, r));
                    let size: f64 = dn.iter().map(|x| x.norm_sqr().sqrt()).fold(0.0, f64::max);
                    if size == 0.0 {
                        continue;
                    }
                    let h = step / size;
                    let moved = [0, 1, 2].map(|c| vn[c] + dn[c] * h);
                    let i1 = inv.currents(moved);
                    for c in 0..3 {
                        if let Some(i) = inv.nodes[c] {
                            rhs[i * k + r] += (i1[c] - i0[c]) / h;
                        }
                    }
                }
            }
            self.lu.solve_many(&mut rhs, k);
            dv = rhs;
        }
        (0..k)
            .map(|r| (0..n).map(|i| dv[i * k + r]).collect())
            .collect()
    }

    /// Stored off-diagonal entries of L (fill-in included).
    pub fn lu_nnz(&self) -> usize {
        self.sym.nnz_l()
    }

    /// The nodes, in system order.
    pub fn nodes(&self) -> &[NodeInfo] {
        &self.nodes
    }

    /// Present node voltages, V, in the order of [`PowerFlow::nodes`].
    pub fn voltages(&self) -> &[Complex64] {
        &self.v
    }

    /// Replaces the present voltages (warm start from a stored state).
    pub fn set_voltages(&mut self, v: &[Complex64]) {
        self.v.copy_from_slice(v);
    }

    /// Index of node `bus.node`, if it exists.
    pub fn node_index(&self, bus: &str, node: u32) -> Option<usize> {
        let bus = bus.to_ascii_lowercase();
        self.nodes
            .iter()
            .position(|n| n.bus == bus && n.node == node)
    }

    /// The network as solved (taps as moved by the controls).
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Compiled elements (sources, lines, transformers, capacitors).
    pub fn elements(&self) -> &[CompiledElement] {
        &self.elements
    }

    fn node_v(&self, k: Option<usize>) -> Complex64 {
        k.map_or(Complex64::new(0.0, 0.0), |k| self.v[k])
    }

    /// Currents into each conductor of a compiled element, A (sources: net of their
    /// Norton current, i.e. positive when the source absorbs).
    pub fn element_currents(&self, e: &CompiledElement) -> Vec<Complex64> {
        let vc: Vec<Complex64> = e.nodes.iter().map(|&k| self.node_v(k)).collect();
        let mut i = e.y.mul_vec(&vc);
        for (c, ic) in i.iter_mut().enumerate() {
            *ic -= e.injection[c];
        }
        i
    }

    /// Complex power into each conductor of a compiled element, VA.
    pub fn element_powers(&self, e: &CompiledElement) -> Vec<Complex64> {
        let i = self.element_currents(e);
        e.nodes
            .iter()
            .zip(&i)
            .map(|(&k, ic)| self.node_v(k) * ic.conj())
            .collect()
    }

    /// Total losses of the power-delivery elements (lines, transformers, capacitors),
    /// VA.
    pub fn losses(&self) -> Complex64 {
        self.elements
            .iter()
            .filter(|e| e.kind != ElementKind::Vsource)
            .map(|e| self.element_powers(e).iter().sum::<Complex64>())
            .sum()
    }

    /// Losses of lines and transformers only (capacitors excluded), VA.
    pub fn series_losses(&self) -> Complex64 {
        self.elements
            .iter()
            .filter(|e| matches!(e.kind, ElementKind::Line | ElementKind::Transformer))
            .map(|e| self.element_powers(e).iter().sum::<Complex64>())
            .sum()
    }

    /// Power delivered by each source at its bus1 terminal, per phase, VA.
    pub fn source_powers(&self) -> Vec<Vec<Complex64>> {
        self.elements
            .iter()
            .filter(|e| e.kind == ElementKind::Vsource)
            .map(|e| {
                let s = self.element_powers(e);
                let n = e.terminal_sizes[0];
                (0..n)
                    .map(|p| -(s[p] + s[n + p]))
                    .collect::<Vec<Complex64>>()
            })
            .collect()
    }

    /// Power drawn by each enabled load at the present voltages, VA, by load index.
    pub fn load_powers(&self) -> Vec<(usize, Complex64)> {
        let mut out: Vec<(usize, Complex64)> = Vec::new();
        for b in &self.branches {
            let vb = self.node_v(b.hi) - self.node_v(b.lo);
            let s = vb * b.current(vb, self.load_mult).conj();
            match out.last_mut() {
                Some((l, acc)) if *l == b.load => *acc += s,
                _ => out.push((b.load, s)),
            }
        }
        out
    }

    /// Power delivered by each enabled grid-following inverter, per phase, VA, with its
    /// index in the network's list.
    pub fn inverter_powers(&self) -> Vec<(usize, [Complex64; 3])> {
        self.inverters
            .iter()
            .map(|inv| {
                let vn = inv.nodes.map(|k| self.node_v(k));
                let i = inv.currents(vn);
                (inv.index, [0, 1, 2].map(|p| vn[p] * i[p].conj()))
            })
            .collect()
    }

    /// Sets the power output of inverter `index` (index in the network's list), VA.
    /// Takes effect at the next solution; `Y` is unchanged.
    pub fn set_inverter_power(&mut self, index: usize, s_va: Complex64) {
        for inv in self.inverters.iter_mut().filter(|i| i.index == index) {
            inv.s_va = s_va;
        }
        if let Some(n) = self.net.inverters.get_mut(index) {
            n.p_w = s_va.re;
            n.q_var = s_va.im;
        }
    }

    /// Total load power, VA.
    pub fn total_load_power(&self) -> Complex64 {
        self.load_powers().iter().map(|(_, s)| s).sum()
    }

    /// Largest nodal current mismatch `|Y V - I(V)|` over the nodes, A, with the loads'
    /// currents taken at the present voltages (the power-flow residual).
    pub fn current_mismatch_a(&self) -> f64 {
        let n = self.nodes.len();
        let mut r = vec![Complex64::new(0.0, 0.0); n];
        for e in &self.elements {
            let i = self.element_currents(e);
            for (c, &k) in e.nodes.iter().enumerate() {
                if let Some(k) = k {
                    r[k] += i[c];
                }
            }
        }
        for b in &self.branches {
            let vb = self.node_v(b.hi) - self.node_v(b.lo);
            let i = b.current(vb, self.load_mult);
            if let Some(k) = b.hi {
                r[k] += i;
            }
            if let Some(k) = b.lo {
                r[k] -= i;
            }
        }
        for inv in &self.inverters {
            let i = inv.currents(inv.nodes.map(|k| self.node_v(k)));
            for (c, ic) in i.iter().enumerate() {
                if let Some(k) = inv.nodes[c] {
                    r[k] -= ic;
                }
            }
        }
        r.iter().map(|c| c.norm()).fold(0.0, f64::max)
    }
}

/// OpenDSS's `AtLeastOneTap` (static control mode): 70 % of the pending change in tap
/// steps, truncated, but at least one step and at most `max_change`, in its direction.
/// Computed in floating point as OpenDSS does, `trunc(0.7 |N step| / step)` with the
/// pending change in pu, so that the rounding of e.g. 0.7 * 10 steps is OpenDSS's.
fn at_least_one_tap(pending_steps: i64, step_pu: f64, max_change: u32) -> i32 {
    let change_pu = pending_steps as f64 * step_pu;
    let n = (0.7 * change_pu.abs() / step_pu)
        .trunc()
        .clamp(1.0, f64::from(max_change.max(1)));
    let n = n as i32;
    if pending_steps > 0 {
        n
    } else {
        -n
    }
}

/// Pads a node list to `want` conductors with OpenDSS's defaults (more phases would be
/// numbered on; the rest, neutrals, go to ground).
fn pad_nodes(given: &[u32], want: usize) -> Vec<u32> {
    let mut v = given.to_vec();
    while v.len() < want {
        v.push(0);
    }
    v
}

fn check_conductors(
    element: &str,
    terminal: usize,
    got: usize,
    want: usize,
) -> Result<(), PhasorError> {
    if got == want {
        Ok(())
    } else {
        Err(PhasorError::Conductors {
            element: element.to_string(),
            terminal,
            got,
            want,
        })
    }
}

fn stamp_pair(t: &mut Triplets<Complex64>, a: Option<usize>, b: Option<usize>, y: Complex64) {
    if let Some(a) = a {
        t.push(a, a, y);
    }
    if let Some(b) = b {
        t.push(b, b, y);
    }
    if let (Some(a), Some(b)) = (a, b) {
        t.push(a, b, -y);
        t.push(b, a, -y);
    }
}

/// The no-load solution of the series parts only: lines without their capacitance,
/// transformers without their magnetising branch, no capacitors or shunts (OpenDSS's
/// `SolveZeroLoadSnapShot` for `CalcVoltageBases`). Nodes that only shunt elements
/// reached are held by 1e-12 S to ground. `None` when it cannot be solved.
fn series_only_noload(
    net: &Network,
    elements: &[CompiledElement],
    sym: &Arc<Symbolic>,
    dead: &[usize],
    source_current: &[Complex64],
) -> Option<Vec<Complex64>> {
    let freq = net.options.base_frequency_hz;
    let mut series: Vec<CompiledElement> = Vec::with_capacity(elements.len());
    for e in elements {
        let y = match e.kind {
            ElementKind::Capacitor | ElementKind::Shunt => continue,
            ElementKind::Vsource => e.y.clone(),
            ElementKind::Transformer => {
                let mut t = net.transformers[e.index].clone();
                t.noload_loss_pct = 0.0;
                t.imag_pct = 0.0;
                yprim::transformer(&t)?
            }
            ElementKind::Line => {
                let mut l = net.lines[e.index].clone();
                l.c_f_per_m = crate::linalg::RMat::zeros(l.phases);
                let y = yprim::line(&l, freq)?;
                let n = l.phases;
                let open: Vec<bool> = (0..2 * n).map(|c| !l.closed[c / n]).collect();
                if open.iter().any(|&o| o) {
                    yprim::kron_reduce(&y, &open)?
                } else {
                    y
                }
            }
        };
        series.push(CompiledElement { y, ..e.clone() });
    }
    let n = source_current.len();
    let mut t = Triplets::new(n);
    stamp_elements(&mut t, &series);
    stamp_dead(&mut t, dead);
    for k in 0..n {
        t.push(k, k, Complex64::new(1e-12, 0.0));
    }
    let lu = Lu::factor(sym, &t).ok()?;
    let mut v = source_current.to_vec();
    lu.solve_in_place(&mut v);
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// Nodes not connected, through any element or load, to a source's nodes.
fn dead_nodes(n: usize, elements: &[CompiledElement], branches: &[LoadBranch]) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let join = |a: usize, b: usize, p: &mut Vec<usize>| {
        let (ra, rb) = (root(p, a), root(p, b));
        if ra != rb {
            p[ra] = rb;
        }
    };
    for e in elements {
        let mut it = e.nodes.iter().flatten();
        if let Some(&first) = it.next() {
            for &k in it {
                join(first, k, &mut parent);
            }
        }
    }
    for b in branches {
        if let (Some(h), Some(l)) = (b.hi, b.lo) {
            join(h, l, &mut parent);
        }
    }
    let mut live = vec![false; n];
    for e in elements.iter().filter(|e| e.kind == ElementKind::Vsource) {
        for &k in e.nodes.iter().flatten() {
            let r = root(&mut parent, k);
            live[r] = true;
        }
    }
    (0..n).filter(|&k| !live[root(&mut parent, k)]).collect()
}

/// Holds dead nodes at 0 V: 1 S to ground (no current reaches them).
fn stamp_dead(t: &mut Triplets<Complex64>, dead: &[usize]) {
    for &k in dead {
        t.push(k, k, Complex64::new(1.0, 0.0));
    }
}

fn stamp_elements(t: &mut Triplets<Complex64>, elements: &[CompiledElement]) {
    for e in elements {
        for (r, nr) in e.nodes.iter().enumerate() {
            let Some(nr) = nr else { continue };
            for (c, nc) in e.nodes.iter().enumerate() {
                let Some(nc) = nc else { continue };
                t.push(*nr, *nc, e.y.get(r, c));
            }
        }
    }
}

fn singular(e: SparseError, nodes: &[NodeInfo]) -> PhasorError {
    match e {
        SparseError::ZeroPivot { index, .. } => PhasorError::Singular {
            node: format!("{}.{}", nodes[index].bus, nodes[index].node),
        },
        SparseError::NotInPattern { row, .. } | SparseError::NotFinite { row, .. } => {
            PhasorError::Singular {
                node: format!("{}.{}", nodes[row].bus, nodes[row].node),
            }
        }
    }
}

/// Voltage bases as OpenDSS's `CalcVoltageBases`: each bus's line-line voltage in the
/// series-only no-load solution (from its lowest-numbered node; OpenDSS takes the first
/// node defined, the same on every public test feeder but the 4-bus open-delta case) is
/// matched to the nearest of `VoltageBases`; a `SetkVBase`
/// value wins; with no bases given, the no-load voltage itself is the base.
fn assign_bases(net: &Network, nodes: &mut [NodeInfo], v0: &[Complex64]) {
    let mut first: HashMap<String, (u32, f64)> = HashMap::new();
    for (i, nd) in nodes.iter().enumerate() {
        if nd.node >= 10_000 {
            continue;
        }
        let e = first
            .entry(nd.bus.clone())
            .or_insert((nd.node, v0[i].norm()));
        if nd.node < e.0 {
            *e = (nd.node, v0[i].norm());
        }
    }
    let mut base_ll: HashMap<String, f64> = HashMap::new();
    for (bus, (_, vmag)) in &first {
        let kv = vmag * 3f64.sqrt() / 1000.0;
        let chosen = if let Some(&b) = net.bus_kv_base.get(bus) {
            b
        } else if net.options.voltage_bases_kv.is_empty() {
            kv
        } else {
            net.options
                .voltage_bases_kv
                .iter()
                .copied()
                .min_by(|a, b| (a - kv).abs().total_cmp(&(b - kv).abs()))
                .unwrap_or(kv)
        };
        base_ll.insert(bus.clone(), if chosen > 0.0 { chosen } else { 1.0 });
    }
    for nd in nodes.iter_mut() {
        let kv = base_ll.get(&nd.bus).copied().unwrap_or(1.0);
        nd.vbase_v = kv * 1000.0 / 3f64.sqrt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const VB: f64 = 2400.0;

    fn law(model: LoadModel, v: Complex64) -> Complex64 {
        load_current(model, Complex64::new(90e3, 40e3), VB, 0.95, 1.05, 0.5, v)
    }

    fn all_models() -> Vec<LoadModel> {
        vec![
            LoadModel::ConstantPq,
            LoadModel::ConstantZ,
            LoadModel::MotorPConstQz,
            LoadModel::Cvr {
                watts: 0.8,
                vars: 3.0,
            },
            LoadModel::ConstantI,
            LoadModel::FixedQ,
            LoadModel::FixedQz,
            LoadModel::Zipv([0.2, 0.3, 0.5, 0.1, 0.6, 0.3, 0.0]),
            LoadModel::GeneratorPq,
        ]
    }

    #[test]
    fn every_load_model_draws_its_rating_at_rated_voltage() {
        let v = Complex64::from_polar(VB, -0.4);
        let s_want = Complex64::new(90e3, 40e3);
        for m in all_models() {
            let s = v * law(m, v).conj();
            assert!((s - s_want).norm() < 1e-9 * s_want.norm(), "{m:?}: {s}");
        }
    }

    #[test]
    fn load_models_follow_their_voltage_exponents_in_band() {
        let r: f64 = 1.03;
        let v = Complex64::from_polar(VB * r, 0.2);
        let s = |m| v * law(m, v).conj();
        let pq = s(LoadModel::ConstantPq);
        assert!((pq - Complex64::new(90e3, 40e3)).norm() < 1e-6);
        let z = s(LoadModel::ConstantZ);
        assert!((z - Complex64::new(90e3, 40e3) * r * r).norm() < 1e-6);
        let i = s(LoadModel::ConstantI);
        assert!((i - Complex64::new(90e3, 40e3) * r).norm() < 1e-6);
        let m3 = s(LoadModel::MotorPConstQz);
        assert!((m3 - Complex64::new(90e3, 40e3 * r * r)).norm() < 1e-6);
        let cvr = s(LoadModel::Cvr {
            watts: 0.8,
            vars: 3.0,
        });
        assert!((cvr - Complex64::new(90e3 * r.powf(0.8), 40e3 * r.powi(3))).norm() < 1e-6);
        assert!((s(LoadModel::FixedQ) - pq).norm() < 1e-6);
        assert!((s(LoadModel::FixedQz) - m3).norm() < 1e-6);
        let zip = s(LoadModel::Zipv([0.2, 0.3, 0.5, 0.1, 0.6, 0.3, 0.0]));
        let p = 90e3 * (0.2 * r * r + 0.3 * r + 0.5);
        let q = 40e3 * (0.1 * r * r + 0.6 * r + 0.3);
        assert!((zip - Complex64::new(p, q)).norm() < 1e-6);
    }

    #[test]
    fn load_models_1_5_8_are_continuous_at_vmin_and_vmax() {
        for m in [
            LoadModel::ConstantPq,
            LoadModel::ConstantI,
            LoadModel::Zipv([0.2, 0.3, 0.5, 0.1, 0.6, 0.3, 0.0]),
        ] {
            for edge in [0.95, 1.05] {
                let lo = law(m, Complex64::new(VB * edge * (1.0 - 1e-9), 0.0));
                let hi = law(m, Complex64::new(VB * edge * (1.0 + 1e-9), 0.0));
                assert!((lo - hi).norm() < 1e-6 * lo.norm(), "{m:?} at {edge}");
            }
            // Below vlow: the rated-voltage admittance.
            let v = Complex64::new(0.3 * VB, 0.0);
            let y = Complex64::new(90e3, -40e3) / (VB * VB);
            assert!((law(m, v) - y * v).norm() < 1e-12);
        }
    }

    #[test]
    fn zipv_drop_out_halves_the_current_at_its_voltage() {
        let m = LoadModel::Zipv([0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.97]);
        let v = Complex64::new(0.97 * VB, 0.0);
        let full = law(LoadModel::ConstantPq, v);
        assert!((law(m, v) - full * 0.5).norm() < 1e-9 * full.norm());
    }

    #[test]
    fn at_least_one_tap_is_opendss_s() {
        let step = 0.00625;
        // trunc(0.7 N) in floating point: 0.7 * 10 steps gives 6 in OpenDSS.
        assert_eq!(at_least_one_tap(10, step, 16), 6);
        assert_eq!(at_least_one_tap(1, step, 16), 1);
        assert_eq!(at_least_one_tap(-1, step, 16), -1);
        assert_eq!(at_least_one_tap(-3, step, 16), -2);
        assert_eq!(at_least_one_tap(40, step, 16), 16);
        assert_eq!(at_least_one_tap(40, step, 1), 1);
    }
}
