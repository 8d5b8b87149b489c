//! The network data model: what a feeder *is*, in SI units, before any matrix is built.
//!
//! Every element connects to buses through [`Terminal`]s. A terminal lists, conductor by
//! conductor, the bus node it lands on; node `0` is the ground (the reference). This is
//! OpenDSS's convention and it is what makes zero-sequence paths come out of the data:
//! a grounded-wye winding is a winding whose neutral conductor lands on node 0, an
//! ungrounded wye one whose neutral lands on a node of its own, a delta winding has no
//! neutral conductor at all. The solver ([`crate::phasor`]) compiles this model into a
//! nodal admittance matrix and never looks at connection names.
//!
//! Units: ohm, siemens, farad, metre, volt, ampere, watt, var, hertz, radian. Per-unit
//! values carry `_pu` or `_pct` in their name together with the base they refer to.
//!
//! ```
//! use plant::network::{Network, Terminal};
//! let t = Terminal::new("650", vec![1, 2, 3]);
//! assert_eq!(t.bus, "650");
//! let net = Network::new("empty");
//! assert!(net.lines.is_empty());
//! ```

use crate::linalg::RMat;
use num_complex::Complex64;
use std::collections::HashMap;

/// Where an element's conductors land: a bus and, per conductor, a node number of that
/// bus (1, 2, 3, ... for phases and neutrals; 0 = ground).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Terminal {
    /// Bus name, lower case.
    pub bus: String,
    /// Node of `bus` for each conductor, in conductor order; 0 is ground.
    pub nodes: Vec<u32>,
}

impl Terminal {
    /// A terminal on `bus` (lower-cased) with the given conductor-to-node map.
    pub fn new(bus: &str, nodes: Vec<u32>) -> Self {
        Self {
            bus: bus.to_ascii_lowercase(),
            nodes,
        }
    }
}

/// Winding or load connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Connection {
    /// Star: each phase between its conductor and the neutral conductor.
    Wye,
    /// Delta: phase k between conductor k and conductor k+1 (cyclic); for a 1-phase
    /// element, between its two conductors.
    Delta,
}

/// A series R-L with shunt C, per phase matrices per metre (OpenDSS Line).
#[derive(Debug, Clone)]
pub struct Line {
    /// Element name, lower case (without the `line.` prefix).
    pub name: String,
    /// Number of phase conductors.
    pub phases: usize,
    /// Sending end; `nodes.len() == phases`.
    pub bus1: Terminal,
    /// Receiving end; `nodes.len() == phases`.
    pub bus2: Terminal,
    /// Length in metres.
    pub length_m: f64,
    /// Series resistance matrix, ohm per metre.
    pub r_ohm_per_m: RMat,
    /// Series reactance matrix, ohm per metre, at `x_frequency_hz`.
    pub x_ohm_per_m: RMat,
    /// Frequency at which `x_ohm_per_m` was given, Hz.
    pub x_frequency_hz: f64,
    /// Shunt capacitance matrix (nodal form, Maxwell's), farad per metre; half of it sits
    /// at each end of the pi section.
    pub c_f_per_m: RMat,
    /// Name of the line code it came from, if any.
    pub linecode: Option<String>,
    /// Declared as a switch (`switch=yes`).
    pub is_switch: bool,
    /// Terminal 1 and terminal 2 closed (`Open`/`Close` commands act on these).
    pub closed: [bool; 2],
    /// False when the element is disabled (`enabled=no`); a disabled element is not in
    /// the circuit at all.
    pub enabled: bool,
}

/// OpenDSS load models (`model=`), with OpenDSS's numbers. Within `[vminpu, vmaxpu]`
/// each holds its law; outside it every model falls back to impedances as
/// [`crate::phasor::load_current`] describes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoadModel {
    /// Model 1: constant P and Q.
    ConstantPq,
    /// Model 2: constant impedance.
    ConstantZ,
    /// Model 3: constant P, quadratic Q (Q as an impedance, a motor).
    MotorPConstQz,
    /// Model 4 (CVR): `P = P0 (V/V0)^watts`, `Q = Q0 (V/V0)^vars` (OpenDSS's `CVRwatts`,
    /// `CVRvars`, defaults 1 and 2).
    Cvr {
        /// Exponent of P.
        watts: f64,
        /// Exponent of Q.
        vars: f64,
    },
    /// Model 5: constant current magnitude, at the power factor angle from the voltage.
    ConstantI,
    /// Model 6: constant P, Q fixed at its rated value (not scaled by the load
    /// multiplier).
    FixedQ,
    /// Model 7: constant P, Q as the fixed reactance that draws the rated Q at rated
    /// voltage (not scaled by the load multiplier).
    FixedQz,
    /// A Generator's model 1 (OpenDSS `DoConstantPQGen`): constant P and Q within
    /// `[vminpu, vmaxpu]`, the admittance drawing the rating at `vminpu` below it and at
    /// `vmaxpu` above it (no `vlowpu` region). Its power is negative (delivered).
    GeneratorPq,
    /// Model 8 (ZIPV): fractions of P as constant Z, I, P (`[0..3]`), of Q as constant Z,
    /// I, Q (`[3..6]`), and the drop-out voltage, pu (`[6]`, 0: none).
    Zipv([f64; 7]),
    /// A current-limited source (OpenDSS's Generator model 7, and PVSystem with
    /// `LimitCurrent=yes`): constant P and Q down to `vminpu`; below it the current keeps
    /// the magnitude it has at `vminpu` and its angle to the voltage. No `vmaxpu` region.
    /// `flip_q`: Generator model 7 reverses the sign of Q in the limited region, as
    /// OpenDSS 0.14.5 does (measured there: 500 kW + 100 kvar delivers
    /// 460.6 kW - 92.1 kvar at 0.921 pu with `vminpu=1`).
    LimitedCurrent {
        /// Generator model 7's sign of Q below `vminpu`.
        flip_q: bool,
    },
    /// Generator model 3: constant P and constant voltage magnitude, the reactive power
    /// moved each iteration to bring the branch-voltage average to `vpu` (of the branch
    /// base) within `[qmin_var, qmax_var]` (totals over the phases, delivered; OpenDSS's
    /// `Minkvar`/`Maxkvar`). The power is always `conj(S/V)` (no `vminpu`/`vmaxpu`
    /// regions), and `q_var` of the load holds the present reactive power (negative =
    /// delivered).
    GeneratorPv {
        /// Voltage set point, pu of the branch base.
        vpu: f64,
        /// Most reactive power delivered, var (total).
        qmax_var: f64,
        /// Least reactive power delivered, var (total).
        qmin_var: f64,
    },
}

impl LoadModel {
    /// True for models 6 and 7, whose Q is not scaled by the load multiplier.
    pub fn q_is_fixed(self) -> bool {
        matches!(self, LoadModel::FixedQ | LoadModel::FixedQz)
    }
}

/// A load (OpenDSS Load). Powers are totals over the load's phases at rated voltage.
#[derive(Debug, Clone)]
pub struct Load {
    /// Element name, lower case.
    pub name: String,
    /// Number of phases (branches).
    pub phases: usize,
    /// Wye: conductors are the phases then the neutral (`nodes.len() == phases + 1`);
    /// Delta: conductors are the phases (`phases` conductors for 3 phases, 2 for 1 phase).
    pub bus1: Terminal,
    /// Connection of the load branches.
    pub conn: Connection,
    /// Rated voltage as OpenDSS gives it, kV: line-line for 2- and 3-phase loads, the
    /// voltage across the branch for 1-phase loads.
    pub kv: f64,
    /// Total active power at rated voltage, W.
    pub p_w: f64,
    /// Total reactive power at rated voltage, var.
    pub q_var: f64,
    /// Voltage dependence.
    pub model: LoadModel,
    /// Below this branch voltage (pu of the branch base) the load becomes constant Z.
    pub vminpu: f64,
    /// Above this branch voltage (pu of the branch base) the load becomes constant Z.
    pub vmaxpu: f64,
    /// Below this (pu) OpenDSS uses the plain rated-voltage impedance.
    pub vlowpu: f64,
    /// Element enabled.
    pub enabled: bool,
}

impl Load {
    /// Voltage base of one load branch, V (OpenDSS's `VBase`).
    pub fn branch_vbase_v(&self) -> f64 {
        match (self.conn, self.phases) {
            (Connection::Wye, 1) => self.kv * 1000.0,
            (Connection::Wye, _) => self.kv * 1000.0 / 3f64.sqrt(),
            (Connection::Delta, _) => self.kv * 1000.0,
        }
    }
}

/// A shunt capacitor bank (OpenDSS Capacitor), all steps in service.
#[derive(Debug, Clone)]
pub struct Capacitor {
    /// Element name, lower case.
    pub name: String,
    /// Number of phases.
    pub phases: usize,
    /// Phase conductors, `phases` of them.
    pub bus1: Terminal,
    /// The other side of each phase capacitor (wye: by default ground, node 0 for every
    /// conductor); unused for delta.
    pub bus2: Terminal,
    /// Wye (each phase bus1 -> bus2) or Delta (between bus1 phases).
    pub conn: Connection,
    /// Rated reactive power of the bank, total over phases and steps, var.
    pub q_var: f64,
    /// Rated voltage, kV: line-line for 2- and 3-phase banks, across the unit for 1-phase.
    pub kv: f64,
    /// Rated reactive power of each step, total over phases, var (`q_var` is the sum of
    /// the steps in service).
    pub step_q_var: Vec<f64>,
    /// Steps in service.
    pub states: Vec<bool>,
    /// Element enabled.
    pub enabled: bool,
}

impl Capacitor {
    /// Sets the steps in service and `q_var` with them.
    pub fn set_states(&mut self, states: &[bool]) {
        self.states = states.to_vec();
        self.q_var = self
            .step_q_var
            .iter()
            .zip(&self.states)
            .filter(|(_, &on)| on)
            .map(|(q, _)| q)
            .sum();
    }

    /// Capacitance of one phase unit, F, at `frequency_hz`.
    pub fn phase_capacitance_f(&self, frequency_hz: f64) -> f64 {
        let v = match (self.conn, self.phases) {
            (Connection::Wye, 1) => self.kv * 1000.0,
            (Connection::Wye, _) => self.kv * 1000.0 / 3f64.sqrt(),
            (Connection::Delta, _) => self.kv * 1000.0,
        };
        let q_phase = self.q_var / self.phases as f64;
        q_phase / (2.0 * std::f64::consts::PI * frequency_hz * v * v)
    }
}

/// One winding of a transformer.
#[derive(Debug, Clone)]
pub struct Winding {
    /// Conductors: the phases, then for a wye winding its neutral
    /// (`nodes.len() == phases + 1` for wye, `phases` for delta).
    pub terminal: Terminal,
    /// Connection of this winding.
    pub conn: Connection,
    /// Rated voltage, kV: line-line for 2- and 3-phase transformers, the winding voltage
    /// for 1-phase ones.
    pub kv: f64,
    /// Rated power, kVA (winding 1's is the base of the leakage reactances).
    pub kva: f64,
    /// Winding resistance, percent on the winding's own kVA and kV.
    pub r_pct: f64,
    /// Present tap, pu of `kv`.
    pub tap_pu: f64,
    /// Lowest tap, pu.
    pub min_tap_pu: f64,
    /// Highest tap, pu.
    pub max_tap_pu: f64,
    /// Number of tap steps between `min_tap_pu` and `max_tap_pu`.
    pub num_taps: u32,
    /// Neutral resistance to ground, ohm; negative: the neutral conductor is connected as
    /// its bus spec says (solidly, or not at all).
    pub rneut_ohm: f64,
    /// Neutral reactance to ground, ohm (used only with `rneut_ohm >= 0`).
    pub xneut_ohm: f64,
}

impl Winding {
    /// Size of one tap step, pu.
    pub fn tap_step_pu(&self) -> f64 {
        if self.num_taps == 0 {
            0.0
        } else {
            (self.max_tap_pu - self.min_tap_pu) / self.num_taps as f64
        }
    }
}

/// A 1-, 2- or 3-phase transformer of two or more windings (OpenDSS Transformer).
#[derive(Debug, Clone)]
pub struct Transformer {
    /// Element name, lower case.
    pub name: String,
    /// Number of phases.
    pub phases: usize,
    /// Windings, winding 1 first.
    pub windings: Vec<Winding>,
    /// Short-circuit reactances in percent on winding 1's kVA, in OpenDSS's `XscArray`
    /// order: (1-2, 1-3, ..., 1-n, 2-3, ..., 2-n, ...). For two windings: `[XHL]`; for three:
    /// [XHL, XHT, XLT].
    pub xsc_pct: Vec<f64>,
    /// No-load (core) losses, percent of winding 1's kVA.
    pub noload_loss_pct: f64,
    /// Magnetising current, percent of winding 1's rated current.
    pub imag_pct: f64,
    /// OpenDSS's anti-floating admittance, parts per million of each diagonal susceptance.
    pub ppm_antifloat: f64,
    /// Name of the bank it belongs to (reporting only).
    pub bank: Option<String>,
    /// Element enabled.
    pub enabled: bool,
}

/// A tap-changer control (OpenDSS RegControl). Voltages are on the PT secondary.
#[derive(Debug, Clone)]
pub struct RegControl {
    /// Element name, lower case.
    pub name: String,
    /// Controlled transformer, lower case.
    pub transformer: String,
    /// Controlled (and monitored) winding, 1-based as in OpenDSS.
    pub winding: usize,
    /// Voltage set point on the PT secondary, V.
    pub vreg_v: f64,
    /// Total bandwidth on the PT secondary, V (in band when |v - vreg| <= band / 2).
    pub band_v: f64,
    /// PT ratio (primary V over secondary V).
    pub pt_ratio: f64,
    /// CT primary rating, A (line-drop compensator current base).
    pub ct_primary_a: f64,
    /// Line-drop compensator resistance, V at rated CT current.
    pub r_ldc_v: f64,
    /// Line-drop compensator reactance, V at rated CT current.
    pub x_ldc_v: f64,
    /// Phase of the winding whose voltage and current are monitored, 1-based.
    pub pt_phase: usize,
    /// Time delay before a tap change, s (orders control actions in a static solution).
    pub delay_s: f64,
    /// Most tap steps in one control action.
    pub max_tap_change: u32,
    /// Remote sensing (`bus=`): the regulated bus and its node(s); the control voltage is
    /// then that node's voltage to ground (a wye winding) or between its two nodes (a
    /// delta winding) over `remote_pt_ratio`, without line-drop compensation.
    pub remote_bus: Option<Terminal>,
    /// PT ratio of the remote sensing (OpenDSS's `RemotePTRatio`, by default `PTratio`).
    pub remote_pt_ratio: f64,
    /// Element enabled.
    pub enabled: bool,
}

/// What a capacitor control measures (OpenDSS CapControl `type`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CapControlKind {
    /// Current of the monitored phase over the CT ratio, A.
    Current,
    /// Voltage of the monitored phase over the PT ratio, V.
    Voltage,
    /// Reactive power into the monitored terminal, kvar.
    Kvar,
    /// Power factor of the monitored terminal on OpenDSS's 0..2 scale (leading above 1).
    PowerFactor,
    /// Time of day (`type=time`): the bank is in from `on_setting` to `off_setting`, hours
    /// (across midnight when `on_setting > off_setting`), at the solution's
    /// [`Options::hour_h`].
    Time,
}

/// Which phase (or combination) a capacitor control reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MonitoredPhase {
    /// One phase, 1-based.
    Phase(usize),
    /// The average of the phases.
    Average,
    /// The largest.
    Max,
    /// The smallest.
    Min,
}

/// A capacitor control (OpenDSS CapControl) acting in the static control loop.
#[derive(Debug, Clone)]
pub struct CapControl {
    /// Element name, lower case.
    pub name: String,
    /// Controlled capacitor, lower case.
    pub capacitor: String,
    /// Monitored element, `class.name`, lower case.
    pub element: String,
    /// Monitored terminal, 1-based.
    pub terminal: usize,
    /// Control type.
    pub kind: CapControlKind,
    /// PT ratio (voltages are divided by it).
    pub pt_ratio: f64,
    /// CT ratio (currents are divided by it).
    pub ct_ratio: f64,
    /// Switch-on setting (A, V or kvar after the ratios; power factor on the 0..2 scale).
    pub on_setting: f64,
    /// Switch-off setting, same units.
    pub off_setting: f64,
    /// Delay before switching a step on, s.
    pub delay_on_s: f64,
    /// Delay before switching a step off, s.
    pub delay_off_s: f64,
    /// Dead time after an opening before a closing, s.
    pub dead_time_s: f64,
    /// Voltage override: close below `vmin_v`, open above `vmax_v` (after the PT ratio).
    pub volt_override: bool,
    /// Override low limit, V.
    pub vmin_v: f64,
    /// Override high limit, V.
    pub vmax_v: f64,
    /// Phase of the voltage.
    pub pt_phase: MonitoredPhase,
    /// Phase of the current.
    pub ct_phase: MonitoredPhase,
    /// PF control: least kvar, percent of the bank, to switch on.
    pub pct_min_kvar: f64,
    /// Element enabled.
    pub enabled: bool,
}

/// An ideal voltage source behind its sequence impedances (OpenDSS Vsource / Circuit).
#[derive(Debug, Clone)]
pub struct Vsource {
    /// Element name, lower case.
    pub name: String,
    /// Number of phases.
    pub phases: usize,
    /// Phase conductors.
    pub bus1: Terminal,
    /// Far side of the source (default: ground on every conductor).
    pub bus2: Terminal,
    /// Base voltage, line-line kV (phase voltage for 1-phase sources).
    pub base_kv: f64,
    /// Voltage magnitude in pu of `base_kv`.
    pub pu: f64,
    /// Angle of phase 1, rad.
    pub angle_rad: f64,
    /// Source frequency, Hz.
    pub frequency_hz: f64,
    /// Positive-sequence impedance, ohm.
    pub z1_ohm: Complex64,
    /// Zero-sequence impedance, ohm.
    pub z0_ohm: Complex64,
    /// Element enabled.
    pub enabled: bool,
}

/// A three-phase shunt to ground given by its sequence admittances (a grounding
/// transformer's zero-sequence path, a transformer's magnetising branch with a three-limb
/// core). The phase admittance matrix is `Y_s = (2 Y1 + Y0) / 3` on the diagonal and
/// `Y_m = (Y0 - Y1) / 3` off it; the element draws `I = Y V` from phase-to-ground voltages.
#[derive(Debug, Clone)]
pub struct SequenceShunt {
    /// Element name, lower case.
    pub name: String,
    /// The three phase conductors.
    pub bus1: Terminal,
    /// Positive- (and negative-) sequence admittance, S.
    pub y1_s: Complex64,
    /// Zero-sequence admittance, S.
    pub y0_s: Complex64,
    /// Element enabled.
    pub enabled: bool,
}

/// A grid-following inverter (PV plant) that injects balanced, positive-sequence currents
/// synchronised to the positive-sequence voltage at its terminals (a PLL-based current
/// controller): `I1 = conj((P + jQ) / (3 V1))`, `I_a = I1`, `I_b = a^2 I1`, `I_c = a I1`.
/// Its per-phase powers are equal only when the terminal voltage is balanced.
#[derive(Debug, Clone)]
pub struct CurrentInverter {
    /// Element name, lower case.
    pub name: String,
    /// The three phase conductors (phases a, b, c in order).
    pub bus1: Terminal,
    /// Active power delivered, W (total of the three phases).
    pub p_w: f64,
    /// Reactive power delivered, var (total; positive = capacitive, supplying).
    pub q_var: f64,
    /// Apparent-power rating, VA.
    pub rating_va: f64,
    /// Element enabled.
    pub enabled: bool,
}

/// How controls act in a solution (OpenDSS `Set ControlMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlMode {
    /// Control actions executed in order of their delays until none is pending.
    Static,
    /// Like static, but all time is event driven (treated as static in a snapshot).
    Event,
    /// No control action: taps stay where they are.
    Off,
}

/// Solution options (OpenDSS `Set`).
#[derive(Debug, Clone)]
pub struct Options {
    /// System frequency, Hz.
    pub base_frequency_hz: f64,
    /// Candidate line-line voltage bases, kV (`Set VoltageBases`).
    pub voltage_bases_kv: Vec<f64>,
    /// Control mode.
    pub control_mode: ControlMode,
    /// Most control iterations in one solve.
    pub max_control_iter: usize,
    /// Most power-flow iterations in one solve.
    pub max_iter: usize,
    /// Convergence tolerance: the largest change of any node voltage between two
    /// iterations, pu of the node's voltage base. gfems defaults to 1e-6, tighter than
    /// OpenDSS's 1e-4, so that source power equals load plus losses to 1e-6 relative
    /// (at 1e-4 the IEEE 123 balance closes only to 1.5e-5); `Set Tolerance=` overrides.
    pub tolerance_pu: f64,
    /// Multiplier on every load's P and Q.
    pub load_mult: f64,
    /// Solution time of day, hours (`Set Hour`, `Sec`, `Time`; 0 by default). A snapshot
    /// applies no load shape; time-of-day capacitor controls compare it.
    pub hour_h: f64,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            base_frequency_hz: 60.0,
            voltage_bases_kv: Vec::new(),
            control_mode: ControlMode::Static,
            max_control_iter: 10,
            max_iter: 15,
            tolerance_pu: 1e-6,
            load_mult: 1.0,
            hour_h: 0.0,
        }
    }
}

/// A whole circuit: elements and options, as read from a script.
#[derive(Debug, Clone)]
pub struct Network {
    /// Circuit name, lower case.
    pub name: String,
    /// Solution options.
    pub options: Options,
    /// Sources; the first is the circuit's own (`New Circuit`).
    pub vsources: Vec<Vsource>,
    /// Lines and switches.
    pub lines: Vec<Line>,
    /// Loads.
    pub loads: Vec<Load>,
    /// Capacitors.
    pub capacitors: Vec<Capacitor>,
    /// Transformers (including regulator transformers).
    pub transformers: Vec<Transformer>,
    /// Tap-changer controls.
    pub reg_controls: Vec<RegControl>,
    /// Capacitor controls.
    pub cap_controls: Vec<CapControl>,
    /// Sequence-admittance shunts (grounding transformers, magnetising branches).
    pub shunts: Vec<SequenceShunt>,
    /// Grid-following inverters (balanced current injections).
    pub inverters: Vec<CurrentInverter>,
    /// Explicit line-line voltage bases by bus, kV (`SetkVBase`), overriding
    /// `CalcVoltageBases`.
    pub bus_kv_base: HashMap<String, f64>,
    /// Bus coordinates, if a `BusCoords` file was read: (x, y) in the file's units.
    pub bus_coords: HashMap<String, (f64, f64)>,
    /// Load shapes (`LoadShape`), in order of definition.
    pub load_shapes: Vec<LoadShape>,
    /// The shapes each load, generator, PVSystem and storage element refers to, by its
    /// name in [`Network::loads`].
    pub load_shape_refs: HashMap<String, LoadShapeRefs>,
    /// True when the script asked for `CalcVoltageBases`.
    pub calc_voltage_bases: bool,
    /// Number of `Solve` commands the script gave.
    pub solve_requests: usize,
}

impl Network {
    /// An empty circuit with default options.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_ascii_lowercase(),
            options: Options::default(),
            vsources: Vec::new(),
            lines: Vec::new(),
            loads: Vec::new(),
            capacitors: Vec::new(),
            transformers: Vec::new(),
            reg_controls: Vec::new(),
            cap_controls: Vec::new(),
            shunts: Vec::new(),
            inverters: Vec::new(),
            bus_kv_base: HashMap::new(),
            bus_coords: HashMap::new(),
            load_shapes: Vec::new(),
            load_shape_refs: HashMap::new(),
            calc_voltage_bases: false,
            solve_requests: 0,
        }
    }

    /// The load shape called `name` (lower case), if any.
    pub fn load_shape(&self, name: &str) -> Option<&LoadShape> {
        self.load_shapes.iter().find(|s| s.name == name)
    }

    /// The shapes (`daily=`, `yearly=`, `duty=`) of the element called `load` in
    /// [`Network::loads`] (`671`, `generator.g1`, `pvsystem.pv1`, `storage.b1`), if it
    /// names any.
    pub fn shapes_of(&self, load: &str) -> Option<&LoadShapeRefs> {
        self.load_shape_refs.get(load)
    }

    /// The transformer called `name` (lower case), if any.
    pub fn transformer(&self, name: &str) -> Option<&Transformer> {
        self.transformers.iter().find(|t| t.name == name)
    }

    /// Index of the enabled load `name` or `Load.name` (case-insensitive), if any.
    pub fn load_index(&self, name: &str) -> Option<usize> {
        let lower = name.to_ascii_lowercase();
        let bare = lower.strip_prefix("load.").unwrap_or(&lower);
        self.loads
            .iter()
            .position(|l| l.enabled && l.name.eq_ignore_ascii_case(bare))
    }

    /// Disables the element `Class.name` (case-insensitive; classes Vsource, Line,
    /// Transformer, Load, Capacitor, RegControl). Returns false when there is no such
    /// element.
    pub fn disable(&mut self, element: &str) -> bool {
        let lower = element.to_ascii_lowercase();
        let Some((class, name)) = lower.split_once('.') else {
            return false;
        };
        let mut found = false;
        macro_rules! off {
            ($list:expr) => {
                for e in $list.iter_mut().filter(|e| e.name == name) {
                    e.enabled = false;
                    found = true;
                }
            };
        }
        match class {
            "vsource" | "circuit" => off!(self.vsources),
            "line" => off!(self.lines),
            "transformer" => off!(self.transformers),
            "load" => off!(self.loads),
            "capacitor" => off!(self.capacitors),
            "regcontrol" => off!(self.reg_controls),
            _ => {}
        }
        found
    }

    /// Mutable access to the transformer called `name` (lower case).
    pub fn transformer_mut(&mut self, name: &str) -> Option<&mut Transformer> {
        self.transformers.iter_mut().find(|t| t.name == name)
    }

    /// Total rated load, (W, var), before `load_mult`.
    pub fn total_load(&self) -> (f64, f64) {
        self.loads
            .iter()
            .filter(|l| l.enabled)
            .fold((0.0, 0.0), |(p, q), l| (p + l.p_w, q + l.q_var))
    }
}

/// A load shape (OpenDSS `LoadShape`): multipliers of P (and optionally Q) over time.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadShape {
    /// Name, lower case.
    pub name: String,
    /// Fixed interval between points, hours; `None` when the points carry their own
    /// times ([`LoadShape::hours`]).
    pub interval_h: Option<f64>,
    /// Times of the points, hours (only when `interval_h` is `None`).
    pub hours: Vec<f64>,
    /// P multipliers (or actual kW with `use_actual`).
    pub p_mult: Vec<f64>,
    /// Q multipliers (or actual kvar), if given.
    pub q_mult: Option<Vec<f64>>,
    /// `UseActual=yes`: the values are kW and kvar, not multipliers.
    pub use_actual: bool,
}

impl LoadShape {
    /// OpenDSS's `GetMultAtHour`: the P and Q values at `hour` (h). One point: that
    /// point. With a fixed interval: point `i = round(hour / interval)` (1-based),
    /// wrapped as OpenDSS wraps it (`i mod n`, and `0` is the last point, so hour 0 gives
    /// the last point). With explicit hours: `hour` wrapped past the last hour, the point
    /// within 1e-5 h of it, or the linear interpolation between the points around it.
    /// Without Q values Q follows P, or is 0 with `use_actual`.
    pub fn mult_at_hour(&self, hour: f64) -> (f64, f64) {
        let n = self.p_mult.len();
        if n == 0 {
            return (1.0, 1.0);
        }
        let q_of = |k: usize| match &self.q_mult {
            Some(q) => q.get(k).copied().unwrap_or(0.0),
            None if self.use_actual => 0.0,
            None => self.p_mult[k],
        };
        let at = |k: usize| (self.p_mult[k], q_of(k));
        if n == 1 {
            return at(0);
        }
        if let Some(dt) = self.interval_h.filter(|&d| d > 0.0) {
            let r = (hour / dt).round();
            let mut i = if r.is_finite() && r.abs() < 9.0e15 {
                r as i64
            } else {
                0
            };
            if i > n as i64 {
                i %= n as i64;
            }
            if i <= 0 {
                i = n as i64;
            }
            return at(i as usize - 1);
        }
        let h = &self.hours;
        if h.len() != n {
            return at(0);
        }
        let last = h[n - 1];
        let mut t = hour;
        if t > last && last > 0.0 {
            t -= (t / last).trunc() * last;
        }
        for k in 0..n {
            if (h[k] - t).abs() < 1e-5 {
                return at(k);
            }
            if h[k] > t {
                if k == 0 {
                    return at(0);
                }
                let f = (t - h[k - 1]) / (h[k] - h[k - 1]);
                let (p0, q0) = at(k - 1);
                let (p1, q1) = at(k);
                return (p0 + f * (p1 - p0), q0 + f * (q1 - q0));
            }
        }
        at(n - 2)
    }

    /// The P value of largest magnitude and the Q value at the same point (0 without Q
    /// values): OpenDSS's `MaxP` and `MaxQ`, the kW and kvar a load takes when it is
    /// given a shape with `UseActual=yes`.
    pub fn max_p_and_q(&self) -> (f64, f64) {
        let mut best: Option<(usize, f64)> = None;
        for (k, &p) in self.p_mult.iter().enumerate() {
            if best.is_none_or(|(_, b)| p.abs() > b.abs()) {
                best = Some((k, p));
            }
        }
        match best {
            None => (0.0, 0.0),
            Some((k, p)) => (
                p,
                self.q_mult
                    .as_ref()
                    .and_then(|q| q.get(k))
                    .copied()
                    .unwrap_or(0.0),
            ),
        }
    }
}

/// The load shapes one element refers to (names, lower case).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoadShapeRefs {
    /// `daily=`.
    pub daily: Option<String>,
    /// `yearly=`.
    pub yearly: Option<String>,
    /// `duty=`.
    pub duty: Option<String>,
}
