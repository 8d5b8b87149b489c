//! The grid-forming battery plant in the phasor model: BESS, output transformer,
//! grounding transformer and PV, attached to an islanded feeder.
//!
//! In steady state the BESS is an ideal balanced voltage at the inverter terminals (the
//! filter capacitor): the alpha-beta PR voltage loop has infinite gain at +w0 and -w0, so
//! no negative sequence survives there, and a three-wire inverter carries no zero
//! sequence. It is modelled as a three-phase source whose three phases share a floating
//! star point (so no zero-sequence current can flow through it), with its
//! positive-sequence magnitude at the set point that secondary control restores. The LC
//! filter sits behind that controlled voltage and does not appear in steady state.
//!
//! The output transformer is a T model built from network elements, so that its vector
//! group and zero-sequence paths come from winding connections, not special cases:
//!
//! ```text
//!  inverter ──[ winding 1 (Y / Yg / Delta) : winding 2 (Yg / Delta), Z_l1 = r1 + j x1 ]──
//!      mid ──[ Z_l2 = r2 + j x2 per phase ]── PCC
//!       |
//!   magnetising shunt: Y1 = 1/Rm + 1/(j Xm); Y0 = Y1 (single-phase bank, five-limb core)
//!   or 1 / Z_m0 (three-limb core: the zero-sequence flux returns through air and tank),
//!   no zero-sequence path on a delta side
//! ```
//!
//! so that, seen from the PCC with the inverter an ideal source, `Z1 = Z2 = Z_l2 +
//! (Z_l1 || Z_m)`, and `Z0 = Z_l2 + Z_m0` for Y-Yg (the paper's eq. 7), `Z0 = Z_l2 + (Z_l1
//! || Z_m0)` for Delta-Yg (eq. 8). A grounding transformer at the PCC adds its
//! zero-sequence impedance in parallel (eq. 9): a Yg-Delta unit is a real two-winding
//! transformer with a floating delta (zero-sequence current circulates in the delta;
//! positive sequence finds no path), a zigzag unit a zero-sequence-only shunt.
//!
//! ```
//! use plant::bess::{BessPlantSpec, attach};
//! use plant::network::Network;
//! let mut net = Network::new("island");
//! let spec = BessPlantSpec::reference("149");
//! let h = attach(&mut net, &spec).unwrap();
//! assert_eq!(h.pcc_bus, "149");
//! ```

use crate::linalg::RMat;
use crate::network::{
    Connection, CurrentInverter, Line, Network, SequenceShunt, Terminal, Transformer, Vsource,
    Winding,
};
use crate::phasor::PowerFlow;
use crate::sequence::{self, Sequence};
use num_complex::Complex64;

/// Errors building the battery plant.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BessError {
    /// A parameter is out of its physical range.
    #[error("{parameter}: {reason}")]
    Parameter {
        /// Parameter name as in the scenario (`transformer.x1_pu`, ...).
        parameter: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// The BESS measurement element is missing from the solution.
    #[error("the BESS transformer element `{0}` is not in the solved circuit")]
    NotInSolution(String),
}

/// Output transformer winding connections, inverter side first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VectorGroup {
    /// Ungrounded wye (inverter) / grounded wye (PCC).
    YYg,
    /// Delta (inverter) / grounded wye (PCC).
    DeltaYg,
    /// Grounded wye / grounded wye.
    YgYg,
    /// Grounded wye (inverter) / delta (PCC).
    YgDelta,
}

impl VectorGroup {
    /// Name as written in scenarios and tables.
    pub fn label(self) -> &'static str {
        match self {
            VectorGroup::YYg => "Y-Yg",
            VectorGroup::DeltaYg => "Delta-Yg",
            VectorGroup::YgYg => "Yg-Yg",
            VectorGroup::YgDelta => "Yg-Delta",
        }
    }
}

/// Magnetic core construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoreType {
    /// Three single-phase units: zero-sequence flux has an iron path, `Z_m0 = Z_m`.
    SinglePhaseBank,
    /// Three-limb core: zero-sequence flux returns through air and tank, `Z_m0` is its
    /// own (much lower) parameter.
    ThreeLimb,
    /// Five-limb core: the outer limbs carry zero-sequence flux, `Z_m0 ~ Z_m`.
    FiveLimb,
}

/// The BESS output transformer. Per-unit values on `rating_va` and each winding's own
/// rated voltage.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputTransformer {
    /// Winding connections.
    pub vector_group: VectorGroup,
    /// Rating, VA.
    pub rating_va: f64,
    /// Inverter-side rated voltage, line-line, V.
    pub v_lv_v: f64,
    /// PCC-side rated voltage, line-line, V.
    pub v_hv_v: f64,
    /// Inverter-side winding resistance, pu.
    pub r1_pu: f64,
    /// Inverter-side leakage reactance, pu.
    pub x1_pu: f64,
    /// PCC-side winding resistance, pu.
    pub r2_pu: f64,
    /// PCC-side leakage reactance, pu.
    pub x2_pu: f64,
    /// Magnetising (core-loss) resistance, pu, in parallel with `xm_pu`.
    pub rm_pu: f64,
    /// Magnetising reactance, pu.
    pub xm_pu: f64,
    /// Core construction.
    pub core: CoreType,
    /// Zero-sequence magnetising impedance of a three-limb core, pu (on `rating_va` at
    /// `v_hv_v`); used only with [`CoreType::ThreeLimb`].
    pub zm0_pu: Complex64,
}

/// Grounding-transformer construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroundingKind {
    /// Zigzag: a zero-sequence-only path (modelled as its sequence shunt).
    Zigzag,
    /// Grounded wye with an unloaded delta winding (a two-winding transformer).
    YgDelta,
}

/// A grounding transformer at the PCC.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundingTransformer {
    /// Construction.
    pub kind: GroundingKind,
    /// Rating, VA.
    pub rating_va: f64,
    /// Zero-sequence impedance per phase, pu on `rating_va` and the PCC voltage.
    pub z0_pu: Complex64,
}

/// The battery inverter as a steady-state source.
#[derive(Debug, Clone, PartialEq)]
pub struct Bess {
    /// Apparent-power rating, VA (the PUF base: P_rated_phase = rating / 3).
    pub rating_va: f64,
    /// Positive-sequence voltage set point at the inverter terminals, pu of the
    /// transformer's inverter-side rating.
    pub v_setpoint_pu: f64,
}

/// A grid-following PV plant.
#[derive(Debug, Clone, PartialEq)]
pub struct PvPlant {
    /// Rating, VA.
    pub rating_va: f64,
    /// Bus it connects to (three phases).
    pub bus: String,
    /// Power factor of its output (1.0 = unity; positive: it also delivers vars, negative:
    /// it absorbs them).
    pub power_factor: f64,
}

/// Everything that is attached to the islanded feeder.
#[derive(Debug, Clone, PartialEq)]
pub struct BessPlantSpec {
    /// The battery inverter.
    pub bess: Bess,
    /// The output transformer.
    pub transformer: OutputTransformer,
    /// Optional grounding transformer at the PCC.
    pub grounding: Option<GroundingTransformer>,
    /// Optional PV plant.
    pub pv: Option<PvPlant>,
    /// PCC bus name (the transformer's PCC side lands here).
    pub pcc_bus: String,
}

/// The three-limb zero-sequence magnetising reactance, pu on the output transformer's
/// rating, calibrated on the paper's one published Y-Yg point (VUF 3 % at PUF 0.30 on the
/// calibration curve; README, "The paper's Fig. 5, reproduced").
pub const CALIBRATED_ZM0_X_PU: f64 = 0.4105;

impl BessPlantSpec {
    /// The reference paper's plant (docs/DESIGN.md section 1): 2 MVA BESS, 5 MVA 480 V /
    /// 4160 V Y-Yg three-limb transformer (r = 0.0012 pu, x = 0.03 pu per winding, Rm = Xm
    /// = 200 pu), no grounding transformer, a 5 MVA PV plant at the PCC. The three-limb
    /// zero-sequence magnetising impedance is [`CALIBRATED_ZM0_X_PU`] (`gfems calibrate`:
    /// Y-Yg reaches VUF 3 % at PUF 0.30 on the calibration curve).
    pub fn reference(pcc_bus: &str) -> Self {
        Self {
            bess: Bess {
                rating_va: 2.0e6,
                v_setpoint_pu: 1.0,
            },
            transformer: OutputTransformer {
                vector_group: VectorGroup::YYg,
                rating_va: 5.0e6,
                v_lv_v: 480.0,
                v_hv_v: 4160.0,
                r1_pu: 0.0012,
                x1_pu: 0.03,
                r2_pu: 0.0012,
                x2_pu: 0.03,
                rm_pu: 200.0,
                xm_pu: 200.0,
                core: CoreType::ThreeLimb,
                zm0_pu: Complex64::new(0.0, CALIBRATED_ZM0_X_PU),
            },
            grounding: None,
            pv: Some(PvPlant {
                rating_va: 5.0e6,
                bus: pcc_bus.to_string(),
                power_factor: 1.0,
            }),
            pcc_bus: pcc_bus.to_string(),
        }
    }

    /// Checks physical ranges; the error names the parameter.
    pub fn validate(&self) -> Result<(), BessError> {
        let pos = |v: f64, parameter: &'static str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(BessError::Parameter {
                    parameter,
                    reason: format!("must be positive and finite, got {v}"),
                })
            }
        };
        let nonneg = |v: f64, parameter: &'static str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(BessError::Parameter {
                    parameter,
                    reason: format!("must be zero or positive, got {v}"),
                })
            }
        };
        let t = &self.transformer;
        pos(self.bess.rating_va, "bess.rating_kva")?;
        pos(self.bess.v_setpoint_pu, "bess.v_setpoint_pu")?;
        pos(t.rating_va, "transformer.kva")?;
        pos(t.v_lv_v, "transformer.kv_lv")?;
        pos(t.v_hv_v, "transformer.kv_hv")?;
        nonneg(t.r1_pu, "transformer.r1_pu")?;
        nonneg(t.r2_pu, "transformer.r2_pu")?;
        nonneg(t.x1_pu, "transformer.x1_pu")?;
        nonneg(t.x2_pu, "transformer.x2_pu")?;
        pos(t.rm_pu, "transformer.rm_pu")?;
        pos(t.xm_pu, "transformer.xm_pu")?;
        if t.x1_pu + t.r1_pu <= 0.0 {
            return Err(BessError::Parameter {
                parameter: "transformer.x1_pu",
                reason: "the inverter-side winding needs a non-zero impedance".into(),
            });
        }
        if t.core == CoreType::ThreeLimb {
            nonneg(t.zm0_pu.re, "transformer.zm0_r_pu")?;
            nonneg(t.zm0_pu.im, "transformer.zm0_x_pu")?;
            if t.zm0_pu.norm() == 0.0 {
                return Err(BessError::Parameter {
                    parameter: "transformer.zm0_x_pu",
                    reason: "a three-limb core needs a non-zero zero-sequence impedance".into(),
                });
            }
        }
        if let Some(g) = &self.grounding {
            pos(g.rating_va, "grounding.kva")?;
            nonneg(g.z0_pu.re, "grounding.z0_r_pu")?;
            nonneg(g.z0_pu.im, "grounding.z0_x_pu")?;
            if g.z0_pu.norm() == 0.0 {
                return Err(BessError::Parameter {
                    parameter: "grounding.z0_x_pu",
                    reason: "must not be zero".into(),
                });
            }
        }
        if let Some(pv) = &self.pv {
            pos(pv.rating_va, "pv.kva")?;
            if !(pv.power_factor.abs() > 0.0 && pv.power_factor.abs() <= 1.0) {
                return Err(BessError::Parameter {
                    parameter: "pv.power_factor",
                    reason: format!("must be in (0, 1], got {}", pv.power_factor),
                });
            }
        }
        Ok(())
    }
}

/// Where the plant's parts are in the network, for measurement and control.
#[derive(Debug, Clone, PartialEq)]
pub struct BessHandles {
    /// Index of the BESS source in `Network::vsources`.
    pub vsource: usize,
    /// Name of the PCC-side series element whose PCC terminal is the BESS metering point.
    pub meter_line: String,
    /// Index of the PV inverter in `Network::inverters`, if any.
    pub pv: Option<usize>,
    /// PCC bus.
    pub pcc_bus: String,
    /// BESS rating, VA (PUF base).
    pub rating_va: f64,
    /// `Class.name` of the grounding transformer, if any.
    pub grounding: Option<String>,
}

/// Names of the elements the plant adds.
pub mod names {
    /// Inverter-terminal bus.
    pub const INVERTER_BUS: &str = "bess_inv";
    /// Transformer T-model midpoint bus.
    pub const MID_BUS: &str = "bess_mid";
    /// The BESS source.
    pub const SOURCE: &str = "bess";
    /// The transformer's inverter-side part.
    pub const TRANSFORMER: &str = "bess_xfmr";
    /// The transformer's PCC-side leakage (metering point).
    pub const METER: &str = "bess_xfmr_l2";
    /// The magnetising branch.
    pub const MAGNETISING: &str = "bess_xfmr_core";
    /// The grounding transformer.
    pub const GROUNDING: &str = "gt";
    /// The PV plant.
    pub const PV: &str = "pv";
}

fn winding(
    bus: &str,
    conn: Connection,
    grounded: bool,
    v_ll_v: f64,
    kva: f64,
    r_pct: f64,
) -> Winding {
    let nodes = match (conn, grounded) {
        (Connection::Wye, true) => vec![1, 2, 3, 0],
        // An ungrounded star point gets a node of its own.
        (Connection::Wye, false) => vec![1, 2, 3, 5],
        (Connection::Delta, _) => vec![1, 2, 3],
    };
    Winding {
        terminal: Terminal::new(bus, nodes),
        conn,
        kv: v_ll_v / 1000.0,
        kva,
        r_pct,
        tap_pu: 1.0,
        min_tap_pu: 0.9,
        max_tap_pu: 1.1,
        num_taps: 32,
        rneut_ohm: -1.0,
        xneut_ohm: 0.0,
    }
}

/// Adds the BESS source, output transformer, grounding transformer and PV to `net`. The
/// feeder must already be islanded (its own sources disabled).
pub fn attach(net: &mut Network, spec: &BessPlantSpec) -> Result<BessHandles, BessError> {
    spec.validate()?;
    let t = &spec.transformer;
    let pcc = spec.pcc_bus.to_ascii_lowercase();
    // The plant brings its own voltage levels; per-unit results need them as bases.
    for kv in [t.v_lv_v / 1000.0, t.v_hv_v / 1000.0] {
        let bases = &mut net.options.voltage_bases_kv;
        if !bases.iter().any(|b| (b - kv).abs() < 1e-9 * kv.max(1.0)) {
            bases.push(kv);
        }
    }
    let f = net.options.base_frequency_hz;
    // The inverter: balanced EMFs against a floating star point (three-wire).
    let zsrc = Complex64::new(1e-7, 1e-6);
    net.vsources.push(Vsource {
        name: names::SOURCE.into(),
        phases: 3,
        bus1: Terminal::new(names::INVERTER_BUS, vec![1, 2, 3]),
        bus2: Terminal::new(names::INVERTER_BUS, vec![4, 4, 4]),
        base_kv: t.v_lv_v / 1000.0,
        pu: spec.bess.v_setpoint_pu,
        angle_rad: 0.0,
        frequency_hz: f,
        z1_ohm: zsrc,
        z0_ohm: zsrc,
        enabled: true,
    });
    let vsource = net.vsources.len() - 1;
    let (c1, g1, c2) = match t.vector_group {
        VectorGroup::YYg => (Connection::Wye, false, Connection::Wye),
        VectorGroup::DeltaYg => (Connection::Delta, false, Connection::Wye),
        VectorGroup::YgYg => (Connection::Wye, true, Connection::Wye),
        VectorGroup::YgDelta => (Connection::Wye, true, Connection::Delta),
    };
    let kva = t.rating_va / 1000.0;
    net.transformers.push(Transformer {
        name: names::TRANSFORMER.into(),
        phases: 3,
        windings: vec![
            winding(names::INVERTER_BUS, c1, g1, t.v_lv_v, kva, t.r1_pu * 100.0),
            winding(names::MID_BUS, c2, true, t.v_hv_v, kva, 0.0),
        ],
        xsc_pct: vec![t.x1_pu * 100.0],
        noload_loss_pct: 0.0,
        imag_pct: 0.0,
        ppm_antifloat: 1.0,
        bank: None,
        enabled: true,
    });
    let zbase_hv = t.v_hv_v * t.v_hv_v / t.rating_va;
    let ym1_pu = Complex64::new(1.0 / t.rm_pu, -1.0 / t.xm_pu);
    let ym0_pu = match (c2, t.core) {
        // A delta side has no zero-sequence path to ground.
        (Connection::Delta, _) => Complex64::new(0.0, 0.0),
        (_, CoreType::ThreeLimb) => t.zm0_pu.inv(),
        (_, CoreType::SinglePhaseBank | CoreType::FiveLimb) => ym1_pu,
    };
    net.shunts.push(SequenceShunt {
        name: names::MAGNETISING.into(),
        bus1: Terminal::new(names::MID_BUS, vec![1, 2, 3]),
        y1_s: ym1_pu / zbase_hv,
        y0_s: ym0_pu / zbase_hv,
        enabled: true,
    });
    net.lines.push(Line {
        name: names::METER.into(),
        phases: 3,
        bus1: Terminal::new(names::MID_BUS, vec![1, 2, 3]),
        bus2: Terminal::new(&pcc, vec![1, 2, 3]),
        length_m: 1.0,
        r_ohm_per_m: RMat::self_mutual(3, t.r2_pu * zbase_hv, 0.0),
        x_ohm_per_m: RMat::self_mutual(3, t.x2_pu * zbase_hv, 0.0),
        x_frequency_hz: f,
        c_f_per_m: RMat::zeros(3),
        linecode: None,
        is_switch: false,
        closed: [true, true],
        enabled: true,
    });
    if let Some(g) = &spec.grounding {
        let zb = t.v_hv_v * t.v_hv_v / g.rating_va;
        match g.kind {
            GroundingKind::Zigzag => net.shunts.push(SequenceShunt {
                name: names::GROUNDING.into(),
                bus1: Terminal::new(&pcc, vec![1, 2, 3]),
                y1_s: Complex64::new(0.0, 0.0),
                y0_s: (g.z0_pu * zb).inv(),
                enabled: true,
            }),
            GroundingKind::YgDelta => {
                let kva = g.rating_va / 1000.0;
                let delta_bus = format!("{}_delta", names::GROUNDING);
                net.transformers.push(Transformer {
                    name: names::GROUNDING.into(),
                    phases: 3,
                    windings: vec![
                        winding(
                            &pcc,
                            Connection::Wye,
                            true,
                            t.v_hv_v,
                            kva,
                            g.z0_pu.re * 50.0,
                        ),
                        winding(
                            &delta_bus,
                            Connection::Delta,
                            false,
                            t.v_hv_v,
                            kva,
                            g.z0_pu.re * 50.0,
                        ),
                    ],
                    xsc_pct: vec![g.z0_pu.im * 100.0],
                    noload_loss_pct: 0.0,
                    imag_pct: 0.0,
                    ppm_antifloat: 1.0,
                    bank: None,
                    enabled: true,
                });
            }
        }
    }
    let pv = spec.pv.as_ref().map(|p| {
        net.inverters.push(CurrentInverter {
            name: names::PV.into(),
            bus1: Terminal::new(&p.bus, vec![1, 2, 3]),
            p_w: 0.0,
            q_var: 0.0,
            rating_va: p.rating_va,
            enabled: true,
        });
        net.inverters.len() - 1
    });
    Ok(BessHandles {
        vsource,
        meter_line: format!("Line.{}", names::METER),
        pv,
        pcc_bus: pcc,
        rating_va: spec.bess.rating_va,
        grounding: spec.grounding.as_ref().map(|g| match g.kind {
            GroundingKind::Zigzag => format!("SequenceShunt.{}", names::GROUNDING),
            GroundingKind::YgDelta => format!("Transformer.{}", names::GROUNDING),
        }),
    })
}

/// Disables the listed elements (`Class.name`); the error names the first that does not
/// exist.
pub fn island(net: &mut Network, disable: &[String]) -> Result<(), BessError> {
    for e in disable {
        if !net.disable(e) {
            return Err(BessError::Parameter {
                parameter: "feeder.disable",
                reason: format!("no element `{e}` in the feeder"),
            });
        }
    }
    Ok(())
}

/// The BESS as measured at the PCC after a solution.
#[derive(Debug, Clone, PartialEq)]
pub struct PccState {
    /// PCC phase-to-ground voltages, V.
    pub v_pcc_v: [Complex64; 3],
    /// BESS phase currents into the PCC, A.
    pub i_bess_a: [Complex64; 3],
    /// BESS active power per phase delivered into the PCC, W (positive = discharging).
    pub p_w: [f64; 3],
    /// BESS reactive power per phase, var.
    pub q_var: [f64; 3],
    /// Sequence components of the PCC voltage, V.
    pub v_seq: Sequence,
    /// Sequence components of the BESS current, A.
    pub i_seq: Sequence,
    /// VUF as the paper defines it (sqrt(|V2|^2+|V0|^2)/|V1|), ratio.
    pub vuf: f64,
    /// IEC VUF |V2|/|V1|, ratio.
    pub vuf_iec: f64,
    /// PUF of the BESS phase powers at the meter (the output transformer's PCC-side
    /// terminals, `p_w`) on its rating, ratio: the `meter` basis.
    pub puf: f64,
    /// Net demand per phase at the PCC, W: loads + feeder losses - PV, i.e. the meter's
    /// phase powers less the grounding transformer's (`p_w - p_gt_w`): the `load` basis.
    pub p_load_w: [f64; 3],
    /// Active power the grounding transformer takes from each PCC phase, W (sums to its
    /// losses; zero without one).
    pub p_gt_w: [f64; 3],
    /// The inverter's phase powers at its terminals, W: each phase's EMF against the
    /// inverter's floating star point (a three-wire inverter has no zero-sequence
    /// voltage), times its phase current. `p_inverter_w - p_w` is what the output
    /// transformer takes from each phase (its losses and magnetising, and the power its
    /// zero-sequence path moves between phases).
    pub p_inverter_w: [f64; 3],
    /// PUF of `p_load_w`, ratio: the `load` basis.
    pub puf_load: f64,
    /// PUF of `p_inverter_w`, ratio: the `inverter` basis.
    pub puf_inverter: f64,
    /// Positive-sequence PCC voltage, pu of the PCC's line-to-neutral base.
    pub v1_pu: f64,
}

/// Rated phase current of the BESS inverter at its terminals, A RMS:
/// `I_rated = S_rated / (sqrt(3) V_LL)` (2 MVA at 480 V: 2405.6 A).
pub fn rated_phase_current_a(spec: &BessPlantSpec) -> f64 {
    spec.bess.rating_va / (3f64.sqrt() * spec.transformer.v_lv_v)
}

/// The BESS source in the compiled circuit.
fn inverter_element<'a>(
    pf: &'a PowerFlow,
    h: &BessHandles,
) -> Result<&'a crate::phasor::CompiledElement, BessError> {
    let name = format!("Vsource.{}", names::SOURCE);
    pf.elements()
        .iter()
        .find(|e| e.name == name && e.index == h.vsource)
        .ok_or(BessError::NotInSolution(name))
}

/// The inverter's phase currents at its terminals (the filter capacitor side of the
/// output transformer), A RMS phasors, positive out of the inverter. This is the current
/// its protection limits: on a Y-Yg or Delta-Yg unit it differs from the PCC current
/// by the transformer's zero-sequence and magnetising currents.
pub fn inverter_currents_a(pf: &PowerFlow, h: &BessHandles) -> Result<[Complex64; 3], BessError> {
    let e = inverter_element(pf, h)?;
    let i = pf.element_currents(e);
    // Current into the source's bus1 conductor is the current the inverter absorbs.
    Ok([-i[0], -i[1], -i[2]])
}

/// The BESS's power at its meter, linearised at the present solution of a power flow:
/// [`MeterResponse::power`] gives the first-order change of the complex power per phase
/// at the PCC (the quantity [`measure`] gives as `p_w + j q_var`, VA) for a change `dv`
/// of the node voltages (V, in the order of [`PowerFlow::nodes`], e.g. from
/// [`PowerFlow::incremental_response`]): with `I` the BESS current out of the metering
/// element into the PCC, `dS_k = dV_k conj(I_k) + V_k conj(dI_k)`, `dI = -Y_e dV_e`.
/// The element and its present currents are found once, for any number of `dv`.
pub struct MeterResponse<'a> {
    element: &'a crate::phasor::CompiledElement,
    /// The element's present conductor currents and voltages.
    i: Vec<Complex64>,
    v: Vec<Complex64>,
}

impl<'a> MeterResponse<'a> {
    /// The meter of `h` at the present solution of `pf`.
    pub fn new(pf: &'a PowerFlow, h: &BessHandles) -> Result<Self, BessError> {
        let element = meter_element(pf, h)?;
        let v = pf.voltages();
        Ok(Self {
            element,
            i: pf.element_currents(element),
            v: element
                .nodes
                .iter()
                .map(|k| k.map_or(Complex64::new(0.0, 0.0), |k| v[k]))
                .collect(),
        })
    }

    /// The change of the BESS's power per phase for the node-voltage change `dv`, VA.
    pub fn power(&self, dv: &[Complex64]) -> [Complex64; 3] {
        let zero = Complex64::new(0.0, 0.0);
        let e = self.element;
        let dv_e: Vec<Complex64> = e.nodes.iter().map(|k| k.map_or(zero, |k| dv[k])).collect();
        let di = e.y.mul_vec(&dv_e);
        [0, 1, 2].map(|k| {
            let c = 3 + k;
            dv_e[c] * (-self.i[c]).conj() + self.v[c] * (-di[c]).conj()
        })
    }

    /// The PCC's system nodes (the metering element's conductors 3..5).
    pub fn pcc_nodes(&self) -> [Option<usize>; 3] {
        let n = &self.element.nodes;
        [n[3], n[4], n[5]]
    }
}

/// The metering element in the compiled circuit: its conductors 3..5 are the PCC side.
fn meter_element<'a>(
    pf: &'a PowerFlow,
    h: &BessHandles,
) -> Result<&'a crate::phasor::CompiledElement, BessError> {
    pf.elements()
        .iter()
        .find(|e| e.name == h.meter_line)
        .ok_or_else(|| BessError::NotInSolution(h.meter_line.clone()))
}

/// Measures the BESS at the PCC.
pub fn measure(pf: &PowerFlow, h: &BessHandles) -> Result<PccState, BessError> {
    let e = meter_element(pf, h)?;
    let i = pf.element_currents(e);
    let v = pf.voltages();
    let node = |c: usize| e.nodes[c].map_or(Complex64::new(0.0, 0.0), |k| v[k]);
    let v_pcc = [node(3), node(4), node(5)];
    // Current into the element at its PCC terminal is the BESS current leaving the PCC.
    let i_bess = [-i[3], -i[4], -i[5]];
    let s: [Complex64; 3] = [0, 1, 2].map(|k| v_pcc[k] * i_bess[k].conj());
    let p = s.map(|x| x.re);
    let q = s.map(|x| x.im);
    let v_seq = sequence::fortescue(v_pcc);
    let i_seq = sequence::fortescue(i_bess);
    let vuf = v_seq.vuf_paper().unwrap_or(f64::INFINITY);
    let vuf_iec = v_seq.vuf_iec().unwrap_or(f64::INFINITY);
    let puf = sequence::puf(p, h.rating_va).unwrap_or(0.0);
    let vbase = e.nodes[3]
        .map(|k| pf.nodes()[k].vbase_v)
        .unwrap_or(f64::NAN);
    let pcc_nodes = [e.nodes[3], e.nodes[4], e.nodes[5]];
    let mut p_gt = [0.0; 3];
    if let Some(name) = &h.grounding {
        let g = pf
            .elements()
            .iter()
            .find(|x| &x.name == name)
            .ok_or_else(|| BessError::NotInSolution(name.clone()))?;
        let s = pf.element_powers(g);
        for (c, node) in g.nodes.iter().enumerate() {
            if let Some(k) = pcc_nodes.iter().position(|n| n.is_some() && n == node) {
                p_gt[k] += s[c].re;
            }
        }
    }
    let p_load: [f64; 3] = [0, 1, 2].map(|k| p[k] - p_gt[k]);
    let p_inv = inverter_phase_powers_w(pf, h)?;
    Ok(PccState {
        v_pcc_v: v_pcc,
        i_bess_a: i_bess,
        p_w: p,
        q_var: q,
        v_seq,
        i_seq,
        vuf,
        vuf_iec,
        puf,
        p_load_w: p_load,
        p_gt_w: p_gt,
        p_inverter_w: p_inv,
        puf_load: sequence::puf(p_load, h.rating_va).unwrap_or(0.0),
        puf_inverter: sequence::puf(p_inv, h.rating_va).unwrap_or(0.0),
        v1_pu: v_seq.positive.norm() / vbase,
    })
}

/// The inverter's phase powers, W: `Re((V_k - V_n) conj(I_k))` with `V_n` the source's
/// floating star point and `I_k` the phase current out of the inverter.
pub fn inverter_phase_powers_w(pf: &PowerFlow, h: &BessHandles) -> Result<[f64; 3], BessError> {
    let e = inverter_element(pf, h)?;
    let i = pf.element_currents(e);
    let v = pf.voltages();
    let node = |c: usize| {
        e.nodes
            .get(c)
            .copied()
            .flatten()
            .map_or(Complex64::new(0.0, 0.0), |k| v[k])
    };
    let star = node(3);
    Ok([0, 1, 2].map(|k| ((node(k) - star) * (-i[k]).conj()).re))
}
