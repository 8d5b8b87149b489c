//! Element classes: their property lists (in OpenDSS order, for positional values and
//! abbreviations), the raw state a script edits, the side effects OpenDSS gives each
//! property, and the conversion of the final state to [`crate::network`] structs.
//!
//! Properties are applied as they are read, in order, so that later properties and
//! `Edit`s override earlier ones exactly as in OpenDSS; quantities derived from several
//! properties (bus nodes from phases and connection, impedance matrices from sequence
//! values, source impedances from short-circuit levels) are computed in `finish`, at the
//! end of the script.

use super::der::{
    PvSt, ShapeSt, StorageSt, XyCurveSt, LOADSHAPE_PROPS, PVSYSTEM_PROPS, STORAGE_PROPS,
    XYCURVE_PROPS,
};
use super::geometry::{
    spacing_conductors, GeometrySt, LineConductors, SpacingSt, WireSi, WireSt, CNDATA_PROPS,
    GEOMETRY_PROPS, SPACING_PROPS, TSDATA_PROPS, WIREDATA_PROPS,
};
use super::lex::{self, BusSpec, Token, Units};
use super::line_constants::{kron_eliminate, line_impedances, EarthModel};
use crate::linalg::RMat;
use crate::network::{
    CapControl, CapControlKind, Capacitor, Connection, Line, Load, LoadModel, LoadShapeRefs,
    MonitoredPhase, RegControl, Transformer, Vsource, Winding,
};
use num_complex::Complex64;
use std::f64::consts::PI;

/// Most phases (and conductors) an element may have; bounds matrix sizes on bad input.
pub(crate) const MAX_PHASES: usize = 64;
/// Most windings of a transformer.
const MAX_WINDINGS: usize = 64;
/// Most steps of a capacitor bank.
const MAX_STEPS: usize = 1000;

/// Why a property value was refused.
#[derive(Debug)]
pub(crate) enum PropErr {
    /// The value does not parse or is out of range.
    Bad(String),
    /// The value is a malformed bus specification.
    Bus(String),
    /// The value asks for something this reader does not model.
    Unsupported(String),
}

pub(crate) type PResult = Result<(), PropErr>;

fn f(t: &Token) -> Result<f64, PropErr> {
    lex::scalar(&t.value, t.grouped).map_err(PropErr::Bad)
}

fn positive(t: &Token) -> Result<f64, PropErr> {
    let v = f(t)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(PropErr::Bad("must be positive".into()))
    }
}

fn count(t: &Token, lo: usize, hi: usize) -> Result<usize, PropErr> {
    let v = lex::int(&t.value).map_err(PropErr::Bad)?;
    if v >= lo as i64 && v <= hi as i64 {
        Ok(v as usize)
    } else {
        Err(PropErr::Bad(format!(
            "must be an integer from {lo} to {hi}"
        )))
    }
}

fn flag(t: &Token) -> Result<bool, PropErr> {
    lex::boolean(&t.value).map_err(PropErr::Bad)
}

fn busv(t: &Token) -> Result<BusSpec, PropErr> {
    lex::bus(&t.value).map_err(PropErr::Bus)
}

fn units(t: &Token) -> Result<Units, PropErr> {
    Units::parse(&t.value).map_err(PropErr::Bad)
}

/// `wye`/`y`/`ln` or `delta`/`d`/`ll` (OpenDSS looks at the first letters only).
fn conn_of(s: &str) -> Result<Connection, PropErr> {
    let s = s.trim().to_ascii_lowercase();
    match s.as_bytes() {
        [b'y' | b'w', ..] | [b'l', b'n', ..] => Ok(Connection::Wye),
        [b'd', ..] | [b'l', b'l', ..] => Ok(Connection::Delta),
        _ => Err(PropErr::Bad("expected wye (y, ln) or delta (d, ll)".into())),
    }
}

fn conn(t: &Token) -> Result<Connection, PropErr> {
    conn_of(&t.value)
}

/// Susceptance in microsiemens per unit length to capacitance in nF per unit length.
fn b_to_nf(b_us: f64, freq: f64) -> f64 {
    b_us * 1e3 / (2.0 * PI * freq)
}

/// The element classes the reader knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum Class {
    /// `LineCode`.
    LineCode,
    /// `Line`.
    Line,
    /// `Load`.
    Load,
    /// `Capacitor`.
    Capacitor,
    /// `Transformer`.
    Transformer,
    /// `RegControl`.
    RegControl,
    /// `CapControl`.
    CapControl,
    /// `Generator` (snapshot: constant P and Q, or constant impedance).
    Generator,
    /// `Vsource` (and the circuit's own source).
    Vsource,
    /// `XfmrCode`: transformer data for transformers to refer to.
    XfmrCode,
    /// `Reactor`: a series or shunt R-L.
    Reactor,
    /// `WireData`.
    WireData,
    /// `LineGeometry`.
    LineGeometry,
    /// `LineSpacing`.
    LineSpacing,
    /// `CNData`: a concentric-neutral cable.
    CnData,
    /// `TSData`: a tape-shielded cable.
    TsData,
    /// `PVSystem` (snapshot: a constant-power or current-limited source).
    PvSystem,
    /// `Storage` (snapshot: a constant-power source or sink by its state).
    Storage,
    /// `XYcurve` (PVSystem efficiency and power-temperature curves).
    XyCurve,
    /// `LoadShape`: kept in the network for time series; `UseActual` acts in snapshot.
    LoadShape,
    /// A class accepted and ignored (no effect on a snapshot): its display name.
    Ignored(&'static str),
}

const IGNORED: &[(&str, &str)] = &[
    ("energymeter", "EnergyMeter"),
    ("monitor", "Monitor"),
    ("growthshape", "GrowthShape"),
    ("tcc_curve", "TCC_Curve"),
    ("spectrum", "Spectrum"),
    ("tshape", "TShape"),
    ("priceshape", "PriceShape"),
    ("fuse", "Fuse"),
    ("recloser", "Recloser"),
    ("relay", "Relay"),
];

const LINECODE_PROPS: &[&str] = &[
    "nphases",
    "r1",
    "x1",
    "r0",
    "x0",
    "c1",
    "c0",
    "units",
    "rmatrix",
    "xmatrix",
    "cmatrix",
    "basefreq",
    "normamps",
    "emergamps",
    "faultrate",
    "pctperm",
    "repair",
    "kron",
    "rg",
    "xg",
    "rho",
    "neutral",
    "b1",
    "b0",
    "seasons",
    "ratings",
    "linetype",
    "like",
];

const LINE_PROPS: &[&str] = &[
    "bus1",
    "bus2",
    "linecode",
    "length",
    "phases",
    "r1",
    "x1",
    "r0",
    "x0",
    "c1",
    "c0",
    "rmatrix",
    "xmatrix",
    "cmatrix",
    "switch",
    "rg",
    "xg",
    "rho",
    "geometry",
    "units",
    "spacing",
    "wires",
    "earthmodel",
    "cncables",
    "tscables",
    "b1",
    "b0",
    "seasons",
    "ratings",
    "linetype",
    "normamps",
    "emergamps",
    "faultrate",
    "pctperm",
    "repair",
    "basefreq",
    "enabled",
    "like",
];

const LOAD_PROPS: &[&str] = &[
    "phases",
    "bus1",
    "kv",
    "kw",
    "pf",
    "model",
    "yearly",
    "daily",
    "duty",
    "growth",
    "conn",
    "kvar",
    "rneut",
    "xneut",
    "status",
    "class",
    "vminpu",
    "vmaxpu",
    "vminnorm",
    "vminemerg",
    "xfkva",
    "allocationfactor",
    "kva",
    "%mean",
    "%stddev",
    "cvrwatts",
    "cvrvars",
    "kwh",
    "kwhdays",
    "cfactor",
    "cvrcurve",
    "numcust",
    "zipv",
    "%seriesrl",
    "relweight",
    "vlowpu",
    "puxharm",
    "xrharm",
    "spectrum",
    "basefreq",
    "enabled",
    "like",
];

const CAPACITOR_PROPS: &[&str] = &[
    "bus1",
    "bus2",
    "phases",
    "kvar",
    "kv",
    "conn",
    "cmatrix",
    "cuf",
    "r",
    "xl",
    "harm",
    "numsteps",
    "states",
    "normamps",
    "emergamps",
    "faultrate",
    "pctperm",
    "repair",
    "basefreq",
    "enabled",
    "like",
];

const TRANSFORMER_PROPS: &[&str] = &[
    "phases",
    "windings",
    "wdg",
    "bus",
    "conn",
    "kv",
    "kva",
    "tap",
    "%r",
    "rneut",
    "xneut",
    "buses",
    "conns",
    "kvs",
    "kvas",
    "taps",
    "xhl",
    "xht",
    "xlt",
    "xscarray",
    "thermal",
    "n",
    "m",
    "flrise",
    "hsrise",
    "%loadloss",
    "%noloadloss",
    "normhkva",
    "emerghkva",
    "sub",
    "maxtap",
    "mintap",
    "numtaps",
    "subname",
    "%imag",
    "ppm_antifloat",
    "%rs",
    "bank",
    "xfmrcode",
    "xrconst",
    "x12",
    "x13",
    "x23",
    "leadlag",
    "wdgcurrents",
    "core",
    "rdcohms",
    "seasons",
    "ratings",
    "normamps",
    "emergamps",
    "faultrate",
    "pctperm",
    "repair",
    "basefreq",
    "enabled",
    "like",
];

const XFMRCODE_PROPS: &[&str] = &[
    "phases",
    "windings",
    "wdg",
    "conn",
    "kv",
    "kva",
    "tap",
    "%r",
    "rneut",
    "xneut",
    "conns",
    "kvs",
    "kvas",
    "taps",
    "xhl",
    "xht",
    "xlt",
    "xscarray",
    "thermal",
    "n",
    "m",
    "flrise",
    "hsrise",
    "%loadloss",
    "%noloadloss",
    "normhkva",
    "emerghkva",
    "maxtap",
    "mintap",
    "numtaps",
    "%imag",
    "ppm_antifloat",
    "%rs",
    "x12",
    "x13",
    "x23",
    "rdcohms",
    "seasons",
    "ratings",
    "like",
];

const REACTOR_PROPS: &[&str] = &[
    "bus1",
    "bus2",
    "phases",
    "kvar",
    "kv",
    "conn",
    "rmatrix",
    "xmatrix",
    "parallel",
    "r",
    "x",
    "rp",
    "z1",
    "z2",
    "z0",
    "z",
    "rcurve",
    "lcurve",
    "lmh",
    "normamps",
    "emergamps",
    "faultrate",
    "pctperm",
    "repair",
    "basefreq",
    "enabled",
    "like",
];

const REGCONTROL_PROPS: &[&str] = &[
    "transformer",
    "winding",
    "vreg",
    "band",
    "ptratio",
    "ctprim",
    "r",
    "x",
    "bus",
    "delay",
    "reversible",
    "revvreg",
    "revband",
    "revr",
    "revx",
    "tapdelay",
    "debugtrace",
    "maxtapchange",
    "inversetime",
    "tapwinding",
    "vlimit",
    "ptphase",
    "revthreshold",
    "revdelay",
    "revneutral",
    "eventlog",
    "remoteptratio",
    "tapnum",
    "reset",
    "ldc_z",
    "rev_z",
    "cogen",
    "basefreq",
    "enabled",
    "like",
];

const CAPCONTROL_PROPS: &[&str] = &[
    "element",
    "terminal",
    "capacitor",
    "type",
    "ptratio",
    "ctratio",
    "onsetting",
    "offsetting",
    "delay",
    "voltoverride",
    "vmax",
    "vmin",
    "delayoff",
    "deadtime",
    "ctphase",
    "ptphase",
    "vbus",
    "eventlog",
    "usermodel",
    "userdata",
    "pctminkvar",
    "reset",
    "basefreq",
    "enabled",
    "like",
];

const GENERATOR_PROPS: &[&str] = &[
    "phases",
    "bus1",
    "kv",
    "kw",
    "pf",
    "kvar",
    "model",
    "vminpu",
    "vmaxpu",
    "yearly",
    "daily",
    "duty",
    "dispmode",
    "dispvalue",
    "conn",
    "rneut",
    "xneut",
    "status",
    "class",
    "vpu",
    "maxkvar",
    "minkvar",
    "pvfactor",
    "forceon",
    "kva",
    "mva",
    "xd",
    "xdp",
    "xdpp",
    "h",
    "d",
    "usermodel",
    "userdata",
    "shaftmodel",
    "shaftdata",
    "dutystart",
    "debugtrace",
    "balanced",
    "xrdp",
    "usefuel",
    "fuelkwh",
    "%fuel",
    "%reserve",
    "refuel",
    "dynamiceq",
    "dynout",
    "spectrum",
    "basefreq",
    "enabled",
    "like",
];

const VSOURCE_PROPS: &[&str] = &[
    "bus1",
    "basekv",
    "pu",
    "angle",
    "frequency",
    "phases",
    "mvasc3",
    "mvasc1",
    "x1r1",
    "x0r0",
    "isc3",
    "isc1",
    "r1",
    "x1",
    "r0",
    "x0",
    "scantype",
    "sequence",
    "bus2",
    "z1",
    "z0",
    "z2",
    "puz1",
    "puz0",
    "puz2",
    "basemva",
    "yearly",
    "daily",
    "duty",
    "model",
    "puzideal",
    "spectrum",
    "basefreq",
    "enabled",
    "like",
];

impl Class {
    /// The class called `s` (lower case), if known. `circuit` is handled by the reader.
    pub fn parse(s: &str) -> Option<Class> {
        Some(match s {
            "linecode" => Class::LineCode,
            "line" => Class::Line,
            "load" => Class::Load,
            "capacitor" => Class::Capacitor,
            "transformer" => Class::Transformer,
            "regcontrol" => Class::RegControl,
            "capcontrol" => Class::CapControl,
            "generator" => Class::Generator,
            "vsource" => Class::Vsource,
            "wiredata" => Class::WireData,
            "xfmrcode" => Class::XfmrCode,
            "reactor" => Class::Reactor,
            "linegeometry" => Class::LineGeometry,
            "linespacing" => Class::LineSpacing,
            "cndata" => Class::CnData,
            "tsdata" => Class::TsData,
            "pvsystem" => Class::PvSystem,
            "storage" => Class::Storage,
            "xycurve" => Class::XyCurve,
            "loadshape" => Class::LoadShape,
            _ => {
                return IGNORED
                    .iter()
                    .find(|(k, _)| *k == s)
                    .map(|(_, n)| Class::Ignored(n))
            }
        })
    }

    /// Display name, as OpenDSS spells it.
    pub fn name(self) -> &'static str {
        match self {
            Class::LineCode => "LineCode",
            Class::Line => "Line",
            Class::Load => "Load",
            Class::Capacitor => "Capacitor",
            Class::Transformer => "Transformer",
            Class::RegControl => "RegControl",
            Class::CapControl => "CapControl",
            Class::Generator => "Generator",
            Class::Vsource => "Vsource",
            Class::WireData => "WireData",
            Class::XfmrCode => "XfmrCode",
            Class::Reactor => "Reactor",
            Class::LineGeometry => "LineGeometry",
            Class::LineSpacing => "LineSpacing",
            Class::CnData => "CNData",
            Class::TsData => "TSData",
            Class::PvSystem => "PVSystem",
            Class::Storage => "Storage",
            Class::XyCurve => "XYcurve",
            Class::LoadShape => "LoadShape",
            Class::Ignored(n) => n,
        }
    }

    /// Property names in OpenDSS order (lower case).
    pub fn props(self) -> &'static [&'static str] {
        match self {
            Class::LineCode => LINECODE_PROPS,
            Class::Line => LINE_PROPS,
            Class::Load => LOAD_PROPS,
            Class::Capacitor => CAPACITOR_PROPS,
            Class::Transformer => TRANSFORMER_PROPS,
            Class::RegControl => REGCONTROL_PROPS,
            Class::CapControl => CAPCONTROL_PROPS,
            Class::Generator => GENERATOR_PROPS,
            Class::Vsource => VSOURCE_PROPS,
            Class::WireData => WIREDATA_PROPS,
            Class::XfmrCode => XFMRCODE_PROPS,
            Class::Reactor => REACTOR_PROPS,
            Class::LineGeometry => GEOMETRY_PROPS,
            Class::LineSpacing => SPACING_PROPS,
            Class::CnData => CNDATA_PROPS,
            Class::TsData => TSDATA_PROPS,
            Class::PvSystem => PVSYSTEM_PROPS,
            Class::Storage => STORAGE_PROPS,
            Class::XyCurve => XYCURVE_PROPS,
            Class::LoadShape => LOADSHAPE_PROPS,
            Class::Ignored(_) => &[],
        }
    }

    /// True for circuit elements (they need an active circuit); false for general
    /// objects such as line codes and load shapes.
    pub fn needs_circuit(self) -> bool {
        !matches!(
            self,
            Class::LineCode
                | Class::XfmrCode
                | Class::WireData
                | Class::LineGeometry
                | Class::LineSpacing
                | Class::CnData
                | Class::TsData
                | Class::LoadShape
                | Class::XyCurve
                | Class::Ignored("GrowthShape")
                | Class::Ignored("TCC_Curve")
                | Class::Ignored("Spectrum")
                | Class::Ignored("TShape")
                | Class::Ignored("PriceShape")
        )
    }
}

/// The index of property `name` (lower case) in `props`: an exact match, or else the
/// first property the name abbreviates (OpenDSS accepts unambiguous-prefix abbreviations
/// and takes the first in property order).
pub(crate) fn find_prop(props: &[&str], name: &str) -> Option<usize> {
    if name.is_empty() {
        return None;
    }
    props
        .iter()
        .position(|p| *p == name)
        .or_else(|| props.iter().position(|p| p.starts_with(name)))
}

/// Sequence impedances and capacitances per unit length: ohm and nF.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Seq {
    r1: f64,
    x1: f64,
    r0: f64,
    x0: f64,
    c1: f64,
    c0: f64,
}

impl Default for Seq {
    /// OpenDSS's default line (336 MCM ACSR, per kft).
    fn default() -> Self {
        Seq {
            r1: 0.058,
            x1: 0.1206,
            r0: 0.1784,
            x0: 0.4047,
            c1: 3.4,
            c0: 1.6,
        }
    }
}

impl Seq {
    /// A 1-phase line has no separate zero sequence: OpenDSS uses the positive one.
    fn one_phase(self) -> Seq {
        Seq {
            r0: self.r1,
            x0: self.x1,
            c0: self.c1,
            ..self
        }
    }

    /// Phase matrices of a transposed element: self (2 Z1 + Z0) / 3, mutual (Z0 - Z1) / 3.
    fn mats(self, n: usize) -> Mats {
        let sm = |a1: f64, a0: f64| RMat::self_mutual(n, (2.0 * a1 + a0) / 3.0, (a0 - a1) / 3.0);
        Mats {
            r: sm(self.r1, self.r0),
            x: sm(self.x1, self.x0),
            c: sm(self.c1, self.c0),
        }
    }
}

/// Phase matrices per unit length: R and X in ohm, C in nF.
#[derive(Debug, Clone)]
pub(crate) struct Mats {
    r: RMat,
    x: RMat,
    c: RMat,
}

/// A line code: impedances per unit length for lines to refer to.
#[derive(Debug, Clone)]
pub(crate) struct LineCodeSt {
    nphases: usize,
    seq: Seq,
    /// `Some` once a matrix was given (matrix model); `None`: built from `seq`.
    mats: Option<Mats>,
    units: Units,
    base_freq: f64,
    /// Conductor eliminated by `kron=y`, 1-based (default: the last).
    neutral: Option<usize>,
}

impl LineCodeSt {
    fn new(base_freq: f64) -> Self {
        Self {
            nphases: 3,
            seq: Seq::default(),
            mats: None,
            units: Units::None,
            base_freq,
            neutral: None,
        }
    }

    /// `kron=y` (OpenDSS's `DoKronReduction`): eliminates the neutral conductor, grounded
    /// at both ends, from the impedance matrix, `Z' = Z_pp - Z_pn Z_nn^-1 Z_np`, and from
    /// the potential coefficients `P = C^-1` (its charge is free, its voltage zero), so
    /// that `C' = (P')^-1`; the code then has one phase less.
    fn kron_reduce(&mut self) -> PResult {
        let n = self.nphases;
        if n < 2 {
            return Ok(());
        }
        let k = self.neutral.unwrap_or(n).min(n) - 1;
        let m = self.mats_mut().clone();
        let z = crate::linalg::CMat::from_parts(&m.r, &m.x);
        let zr = kron_eliminate(&z, k)
            .ok_or_else(|| PropErr::Bad("Kron reduction: zero impedance on the neutral".into()))?;
        let c = crate::linalg::CMat::from_parts(&m.c, &RMat::zeros(n));
        let cr = c
            .inverse()
            .and_then(|p| kron_eliminate(&p, k))
            .and_then(|p| p.inverse())
            .ok_or_else(|| PropErr::Bad("Kron reduction: singular capacitance matrix".into()))?;
        let part = |f: &dyn Fn(Complex64) -> f64, a: &crate::linalg::CMat| {
            let mut out = RMat::zeros(n - 1);
            for i in 0..n - 1 {
                for j in 0..n - 1 {
                    out.set(i, j, f(a.get(i, j)));
                }
            }
            out
        };
        self.mats = Some(Mats {
            r: part(&|v| v.re, &zr),
            x: part(&|v| v.im, &zr),
            c: part(&|v| v.re, &cr),
        });
        self.nphases = n - 1;
        self.neutral = None;
        Ok(())
    }

    fn mats_mut(&mut self) -> &mut Mats {
        let (seq, n) = (self.seq, self.nphases);
        self.mats.get_or_insert_with(|| seq.mats(n))
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "nphases" => {
                let n = count(t, 1, MAX_PHASES)?;
                if n != self.nphases {
                    self.nphases = n;
                    self.mats = None;
                }
            }
            "r1" | "x1" | "r0" | "x0" | "c1" | "c0" | "b1" | "b0" => {
                let v = f(t)?;
                let s = &mut self.seq;
                match prop {
                    "r1" => s.r1 = v,
                    "x1" => s.x1 = v,
                    "r0" => s.r0 = v,
                    "x0" => s.x0 = v,
                    "c1" => s.c1 = v,
                    "c0" => s.c0 = v,
                    "b1" => s.c1 = b_to_nf(v, self.base_freq),
                    _ => s.c0 = b_to_nf(v, self.base_freq),
                }
                self.mats = None;
            }
            "units" => self.units = units(t)?,
            "rmatrix" | "xmatrix" | "cmatrix" => {
                let m = lex::matrix(&t.value, self.nphases).map_err(PropErr::Bad)?;
                let mats = self.mats_mut();
                match prop {
                    "rmatrix" => mats.r = m,
                    "xmatrix" => mats.x = m,
                    _ => mats.c = m,
                }
            }
            "basefreq" => self.base_freq = positive(t)?,
            "neutral" => self.neutral = Some(count(t, 1, self.nphases)?),
            "kron" if flag(t)? => self.kron_reduce()?,
            // Ratings, reliability and earth-return data: no effect on a snapshot at the
            // base frequency.
            _ => {}
        }
        Ok(())
    }
}

/// A line or switch.
#[derive(Debug, Clone)]
pub(crate) struct LineSt {
    bus1: Option<BusSpec>,
    bus2: Option<BusSpec>,
    phases: usize,
    phases_given: bool,
    seq: Seq,
    mats: Option<Mats>,
    length: f64,
    length_units: Units,
    /// OpenDSS's `FUnitsConvert`: total impedance = per-length value * length / this.
    units_convert: f64,
    /// Line code name and its units, while the impedances come from it.
    linecode: Option<(String, Units)>,
    sym_changed: bool,
    cap_specified: bool,
    is_switch: bool,
    base_freq: f64,
    enabled: bool,
    pub(crate) closed: [bool; 2],
    /// Conductors from `geometry=`, while the impedances come from them.
    geometry: Option<LineConductors>,
    /// `spacing=` and `wires=`, while the impedances come from them.
    spacing: Option<SpacingSt>,
    wires: Option<Vec<WireSi>>,
    /// `cncables=`/`tscables=` of a spacing line: the phase cables (`wires=` then gives
    /// the bare neutrals after them).
    cables: Option<Vec<WireSi>>,
    /// Earth model: the default in force when the line was created, or `earthmodel=`.
    pub(crate) earth_model: EarthModel,
    /// A geometry line's earth model: the geometry's, not the line's (`earthmodel=`
    /// has no effect on it in OpenDSS).
    geometry_earth: Option<EarthModel>,
    /// Earth resistivity for spacing lines, ohm-m (geometry lines use 100, as OpenDSS).
    rho_ohm_m: f64,
}

impl LineSt {
    fn new(base_freq: f64) -> Self {
        Self {
            bus1: None,
            bus2: None,
            phases: 3,
            phases_given: false,
            seq: Seq::default(),
            mats: None,
            length: 1.0,
            length_units: Units::None,
            units_convert: 1.0,
            linecode: None,
            sym_changed: false,
            cap_specified: false,
            is_switch: false,
            base_freq,
            enabled: true,
            closed: [true, true],
            geometry: None,
            spacing: None,
            wires: None,
            cables: None,
            earth_model: EarthModel::Deri,
            geometry_earth: None,
            rho_ohm_m: 100.0,
        }
    }

    /// Impedances given on the line itself: lengths are then in the impedances' unit.
    fn reset_length_units(&mut self) {
        self.units_convert = 1.0;
        self.length_units = Units::None;
        self.drop_conductors();
    }

    /// The impedances no longer come from conductor data.
    fn drop_conductors(&mut self) {
        self.geometry = None;
        self.spacing = None;
        self.wires = None;
    }

    /// `geometry=`: the line's impedances come from these conductors; its phases are
    /// the geometry's (its conductors, or its phases when reduced).
    pub(crate) fn set_geometry(&mut self, g: LineConductors, earth: EarthModel) {
        self.geometry_earth = Some(earth);
        self.phases = g.line_phases();
        self.mats = None;
        self.linecode = None;
        self.units_convert = 1.0;
        self.spacing = None;
        self.wires = None;
        self.cables = None;
        self.geometry = Some(g);
    }

    /// `spacing=`: positions of the conductors; the line has the spacing's phases.
    pub(crate) fn set_spacing(&mut self, s: SpacingSt) {
        self.phases = s.nphases();
        self.mats = None;
        self.linecode = None;
        self.units_convert = 1.0;
        self.geometry = None;
        self.spacing = Some(s);
    }

    /// `wires=`: the wires of a spacing line, in conductor order (after the cables when
    /// `cncables=`/`tscables=` gave them).
    pub(crate) fn set_wires(&mut self, w: Vec<WireSi>) {
        self.geometry = None;
        self.wires = Some(w);
    }

    /// `cncables=`/`tscables=`: the phase cables of a spacing line.
    pub(crate) fn set_cables(&mut self, w: Vec<WireSi>) {
        self.geometry = None;
        self.cables = Some(w);
    }

    fn effective_seq(&self) -> Seq {
        if self.phases == 1 {
            self.seq.one_phase()
        } else {
            self.seq
        }
    }

    /// `linecode=`: copies the code's impedances, phases and units (OpenDSS's
    /// `FetchLineCode`).
    pub(crate) fn fetch_linecode(
        &mut self,
        name: &str,
        code: &LineCodeSt,
        warns: &mut Vec<String>,
    ) {
        self.base_freq = code.base_freq;
        match &code.mats {
            None => {
                self.seq = code.seq;
                self.mats = None;
            }
            Some(m) => self.mats = Some(m.clone()),
        }
        if self.phases != code.nphases {
            if self.phases_given {
                warns.push(format!(
                    "line code `{name}` has {} phases; the line's phases={} is replaced",
                    code.nphases, self.phases
                ));
            }
            self.phases = code.nphases;
        }
        self.linecode = Some((name.to_string(), code.units));
        self.units_convert = lex::convert(code.units, self.length_units);
        self.sym_changed = false;
        self.drop_conductors();
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "bus1" => self.bus1 = Some(busv(t)?),
            "bus2" => self.bus2 = Some(busv(t)?),
            "length" => self.length = f(t)?,
            "phases" => {
                let n = count(t, 1, MAX_PHASES)?;
                if n != self.phases {
                    if self.mats.is_some() {
                        return Err(PropErr::Bad(format!(
                            "cannot change the phases of a line given by {}x{} matrices",
                            self.phases, self.phases
                        )));
                    }
                    self.phases = n;
                }
                self.phases_given = true;
            }
            "r1" | "x1" | "r0" | "x0" | "c1" | "c0" | "b1" | "b0" => {
                let v = f(t)?;
                let freq = self.base_freq;
                let s = &mut self.seq;
                match prop {
                    "r1" => s.r1 = v,
                    "x1" => s.x1 = v,
                    "r0" => s.r0 = v,
                    "x0" => s.x0 = v,
                    "c1" => s.c1 = v,
                    "c0" => s.c0 = v,
                    "b1" => s.c1 = b_to_nf(v, freq),
                    _ => s.c0 = b_to_nf(v, freq),
                }
                if matches!(prop, "c1" | "c0" | "b1" | "b0") {
                    self.cap_specified = true;
                }
                self.linecode = None;
                self.mats = None;
                self.sym_changed = true;
                self.reset_length_units();
            }
            "rmatrix" | "xmatrix" | "cmatrix" => {
                let m = lex::matrix(&t.value, self.phases).map_err(PropErr::Bad)?;
                if self.mats.is_none() {
                    self.mats = Some(self.effective_seq().mats(self.phases));
                }
                if let Some(mats) = self.mats.as_mut() {
                    match prop {
                        "rmatrix" => mats.r = m,
                        "xmatrix" => mats.x = m,
                        _ => mats.c = m,
                    }
                }
                if prop == "cmatrix" {
                    self.cap_specified = true;
                }
                self.linecode = None;
                self.reset_length_units();
            }
            "switch" => {
                self.is_switch = flag(t)?;
                if self.is_switch {
                    self.seq = Seq {
                        r1: 1.0,
                        x1: 1.0,
                        r0: 1.0,
                        x0: 1.0,
                        c1: 1.1,
                        c0: 1.0,
                    };
                    self.mats = None;
                    self.linecode = None;
                    self.length = 0.001;
                    self.sym_changed = true;
                    self.reset_length_units();
                }
            }
            "units" => {
                let u = units(t)?;
                let prev = self.length_units;
                self.length_units = u;
                self.units_convert = match &self.linecode {
                    Some((_, cu)) => lex::convert(*cu, u),
                    None => self.units_convert * lex::convert(prev, u),
                };
            }
            "earthmodel" => {
                self.earth_model = EarthModel::parse(&t.value)
                    .ok_or_else(|| PropErr::Bad("expected carson, fullcarson or deri".into()))?;
            }
            "rho" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("must be positive".into()));
                }
                self.rho_ohm_m = v;
            }
            "basefreq" => self.base_freq = positive(t)?,
            "enabled" => self.enabled = flag(t)?,
            // rg xg linetype seasons ratings normamps emergamps faultrate pctperm repair:
            // no effect at the base frequency.
            _ => {}
        }
        Ok(())
    }

    /// Per-metre R, X (at the base frequency) and C from the line's conductors, when its
    /// impedances come from a geometry or a spacing.
    fn conductor_mats(&self) -> Result<Option<(RMat, RMat, RMat)>, String> {
        let all: Option<Vec<WireSi>> = match (&self.cables, &self.wires) {
            (Some(c), w) => Some(c.iter().chain(w.iter().flatten()).copied().collect()),
            (None, w) => w.clone(),
        };
        let (lc, rho) = match (&self.geometry, &self.spacing, &all) {
            (Some(g), _, _) => (g.clone(), 100.0),
            (None, Some(s), Some(w)) => (spacing_conductors(s, w)?, self.rho_ohm_m),
            (None, Some(_), None) => return Err("spacing= without wires=".into()),
            _ => return Ok(None),
        };
        if lc.line_phases() != self.phases {
            return Err(format!(
                "the conductor data gives {} phases, the line has phases={}",
                lc.line_phases(),
                self.phases
            ));
        }
        let f = self.base_freq;
        let earth = match (&self.geometry, self.geometry_earth) {
            (Some(_), Some(e)) => e,
            _ => self.earth_model,
        };
        let (z, yc) = line_impedances(&lc.conds, lc.nphases, lc.reduce, f, rho, earth)?;
        let n = z.n();
        let (mut r, mut x, mut c) = (RMat::zeros(n), RMat::zeros(n), RMat::zeros(n));
        for i in 0..n {
            for j in 0..n {
                r.set(i, j, z.get(i, j).re);
                x.set(i, j, z.get(i, j).im);
                c.set(i, j, yc.get(i, j).im / (2.0 * PI * f));
            }
        }
        Ok(Some((r, x, c)))
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Line, String> {
        let n = self.phases;
        let (b1, b2) = match (&self.bus1, &self.bus2) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err("bus1 and bus2 are required".into()),
        };
        if let Some((r, x, c)) = self.conductor_mats()? {
            let (t1, x1) = b1.terminal(n, n);
            let (t2, x2) = b2.terminal(n, n);
            if x1 || x2 {
                warns.push(
                    "more nodes than conductors in a bus specification; extra nodes ignored".into(),
                );
            }
            return Ok(Line {
                name: name.to_string(),
                phases: n,
                bus1: t1,
                bus2: t2,
                length_m: self.length * self.length_units.metres(),
                r_ohm_per_m: r,
                x_ohm_per_m: x,
                x_frequency_hz: self.base_freq,
                c_f_per_m: c,
                linecode: None,
                is_switch: self.is_switch,
                closed: self.closed,
                enabled: self.enabled,
            });
        }
        let mats = match &self.mats {
            Some(m) => {
                if m.r.n() != n {
                    return Err(format!(
                        "{}x{} impedance matrices for {n} phases",
                        m.r.n(),
                        m.r.n()
                    ));
                }
                m.clone()
            }
            None => {
                let mut s = self.effective_seq();
                if self.sym_changed && !self.cap_specified {
                    // OpenDSS's default capacitances are per kft: follow the line's units.
                    let k = lex::convert(Units::Kft, self.length_units);
                    s.c1 /= k;
                    s.c0 /= k;
                }
                s.mats(n)
            }
        };
        let unit_m = if self.length_units != Units::None {
            self.length_units.metres()
        } else {
            match &self.linecode {
                Some((_, cu)) => cu.metres(),
                None => 1.0,
            }
        };
        let scale = 1.0 / (self.units_convert * unit_m);
        let (t1, x1) = b1.terminal(n, n);
        let (t2, x2) = b2.terminal(n, n);
        if x1 || x2 {
            warns.push(
                "more nodes than conductors in a bus specification; extra nodes ignored".into(),
            );
        }
        let line = Line {
            name: name.to_string(),
            phases: n,
            bus1: t1,
            bus2: t2,
            length_m: self.length * unit_m,
            r_ohm_per_m: mats.r.scaled(scale),
            x_ohm_per_m: mats.x.scaled(scale),
            x_frequency_hz: self.base_freq,
            c_f_per_m: mats.c.scaled(1e-9 * scale),
            linecode: self.linecode.as_ref().map(|(c, _)| c.clone()),
            is_switch: self.is_switch,
            closed: self.closed,
            enabled: self.enabled,
        };
        if !(line.length_m.is_finite()
            && line.r_ohm_per_m.is_finite()
            && line.x_ohm_per_m.is_finite()
            && line.c_f_per_m.is_finite())
        {
            return Err("impedances are not finite".into());
        }
        Ok(line)
    }
}

/// A reactor: phase impedance `R + jX` (ohm) in series between bus1 and bus2, or from
/// bus1 to ground when bus2 is not given (a shunt reactor, a neutral resistor). `kvar`
/// and `kV` give `X = kV^2 1000 / kvar` (total kvar, line-line kV; 1-phase: across the
/// unit); `LmH` gives `X = 2 pi f L`. It enters the network as a line of that impedance
/// over a length of 1 m and no capacitance, named `reactor.<name>`.
#[derive(Debug, Clone)]
pub(crate) struct ReactorSt {
    bus1: Option<BusSpec>,
    bus2: Option<BusSpec>,
    phases: usize,
    kvar: f64,
    kv: f64,
    r: f64,
    x: f64,
    /// `kvar` or `LmH` was given after `X` (X follows from them).
    x_from_kvar: bool,
    lmh: Option<f64>,
    base_freq: f64,
    enabled: bool,
}

impl ReactorSt {
    fn new(base_freq: f64) -> Self {
        Self {
            bus1: None,
            bus2: None,
            phases: 3,
            kvar: 100.0,
            kv: 12.47,
            r: 0.0,
            x: 12.47 * 12.47 * 1000.0 / 100.0,
            x_from_kvar: true,
            lmh: None,
            base_freq,
            enabled: true,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "bus1" => self.bus1 = Some(busv(t)?),
            "bus2" => self.bus2 = Some(busv(t)?),
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "kvar" => {
                self.kvar = positive(t)?;
                self.x_from_kvar = true;
                self.lmh = None;
            }
            "kv" => self.kv = positive(t)?,
            "r" => self.r = f(t)?,
            "x" => {
                self.x = f(t)?;
                self.x_from_kvar = false;
                self.lmh = None;
            }
            "lmh" => {
                self.lmh = Some(positive(t)?);
                self.x_from_kvar = false;
            }
            "conn" if conn(t)? == Connection::Delta => {
                return Err(PropErr::Unsupported("a delta-connected reactor".into()))
            }
            "parallel" if flag(t)? => {
                return Err(PropErr::Unsupported("a parallel R-X reactor".into()))
            }
            "rp" if f(t)? != 0.0 => {
                return Err(PropErr::Unsupported(
                    "a reactor's parallel resistance Rp".into(),
                ))
            }
            "rmatrix" | "xmatrix" | "z1" | "z2" | "z0" | "z" | "rcurve" | "lcurve" => {
                return Err(PropErr::Unsupported(format!(
                    "reactor `{prop}` (give R and X, kvar or LmH)"
                )))
            }
            "basefreq" => self.base_freq = positive(t)?,
            "enabled" => self.enabled = flag(t)?,
            // conn=wye, ratings, reliability.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Line, String> {
        let n = self.phases;
        let b1 = self.bus1.as_ref().ok_or("bus1 is required")?;
        let x = match self.lmh {
            Some(l) => 2.0 * PI * self.base_freq * l * 1e-3,
            None if self.x_from_kvar => self.kv * self.kv * 1000.0 / self.kvar,
            None => self.x,
        };
        let (t1, x1) = b1.terminal(n, n);
        let (t2, x2) = match &self.bus2 {
            Some(b) => b.terminal(n, n),
            None => (b1.grounded(n), false),
        };
        if x1 || x2 {
            warns.push(
                "more nodes than conductors in a bus specification; extra nodes ignored".into(),
            );
        }
        if self.r == 0.0 && x == 0.0 {
            return Err("zero impedance (R = X = 0)".into());
        }
        let diag = |v: f64| RMat::self_mutual(n, v, 0.0);
        Ok(Line {
            name: format!("reactor.{name}"),
            phases: n,
            bus1: t1,
            bus2: t2,
            length_m: 1.0,
            r_ohm_per_m: diag(self.r),
            x_ohm_per_m: diag(x),
            x_frequency_hz: self.base_freq,
            c_f_per_m: RMat::zeros(n),
            linecode: None,
            is_switch: false,
            closed: [true, true],
            enabled: self.enabled,
        })
    }
}

/// A generator in its snapshot forms, as OpenDSS 0.14.5 computes them (each checked there
/// with dss-python). It enters the network as a load of negative power named
/// `generator.<name>`, with OpenDSS's generator `vminpu`/`vmaxpu` defaults 0.9 and 1.1:
///
/// - model 1 constant P and Q ([`LoadModel::GeneratorPq`]), 2 constant impedance;
/// - model 3 constant P and |V| (`Vpu`) with Q within `[Minkvar, Maxkvar]`
///   ([`LoadModel::GeneratorPv`]);
/// - model 4 constant P with fixed Q, 5 constant P with Q as a fixed reactance (load
///   models 6 and 7 without their `vlowpu` region);
/// - model 7 current-limited constant P and Q ([`LoadModel::LimitedCurrent`]).
///
/// Q is held as a power factor, as OpenDSS holds it: `kvar=` sets
/// `pf = kW / hypot(kW, kvar)` with the sign of kvar, and a later `kW=` keeps that pf.
/// `kW=`, `pf=` and `kvar=` also reset `Maxkvar = 2 kvar` and `Minkvar = -Maxkvar`.
#[derive(Debug, Clone)]
pub(crate) struct GenSt {
    bus1: Option<BusSpec>,
    phases: usize,
    conn: Connection,
    kv: f64,
    kw: f64,
    pf: f64,
    /// kvar given with kW = 0 (no power factor to hold it).
    kvar_alone: Option<f64>,
    model: u8,
    vminpu: f64,
    vmaxpu: f64,
    vpu: f64,
    kvar_max: f64,
    kvar_min: f64,
    enabled: bool,
    pub(crate) shapes: LoadShapeRefs,
}

impl GenSt {
    fn new() -> Self {
        let mut g = Self {
            bus1: None,
            phases: 3,
            conn: Connection::Wye,
            kv: 12.47,
            kw: 1000.0,
            pf: 0.88,
            kvar_alone: None,
            model: 1,
            vminpu: 0.9,
            vmaxpu: 1.1,
            vpu: 1.0,
            kvar_max: 0.0,
            kvar_min: 0.0,
            enabled: true,
            shapes: LoadShapeRefs::default(),
        };
        g.sync_kvar_limits();
        g
    }

    /// Present kvar (delivered).
    fn kvar(&self) -> f64 {
        self.kvar_alone
            .unwrap_or_else(|| LoadSt::kvar_of(self.kw, self.pf))
    }

    /// OpenDSS's `SyncUpPowerQuantities`: `Maxkvar = 2 kvar` (signed), `Minkvar = -Maxkvar`.
    fn sync_kvar_limits(&mut self) {
        self.kvar_max = 2.0 * self.kvar();
        self.kvar_min = -self.kvar_max;
    }

    fn apply(&mut self, prop: &str, t: &Token, warns: &mut Vec<String>) -> PResult {
        match prop {
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "bus1" => self.bus1 = Some(busv(t)?),
            "kv" => self.kv = positive(t)?,
            "kw" => {
                self.kw = f(t)?;
                if self.kw != 0.0 {
                    self.kvar_alone = None;
                }
                self.sync_kvar_limits();
            }
            "pf" => {
                let v = f(t)?;
                if v == 0.0 || v.abs() > 1.0 {
                    return Err(PropErr::Bad(
                        "a power factor must be in [-1, 1], non-zero".into(),
                    ));
                }
                self.pf = v;
                self.kvar_alone = None;
                self.sync_kvar_limits();
            }
            "kvar" => {
                let q = f(t)?;
                let s = self.kw.hypot(q);
                if self.kw == 0.0 {
                    self.kvar_alone = Some(q);
                } else {
                    self.kvar_alone = None;
                    self.pf = if s > 0.0 { self.kw.abs() / s } else { 1.0 };
                    if q < 0.0 {
                        self.pf = -self.pf;
                    }
                }
                self.sync_kvar_limits();
            }
            "model" => {
                self.model = match lex::int(&t.value).map_err(PropErr::Bad)? {
                    m @ (1..=5 | 7) => m as u8,
                    6 => {
                        return Err(PropErr::Unsupported(
                            "generator model 6 (a user-written model)".into(),
                        ))
                    }
                    _ => return Err(PropErr::Bad("generator models are 1 to 7".into())),
                }
            }
            "vminpu" => self.vminpu = f(t)?,
            "vmaxpu" => self.vmaxpu = f(t)?,
            "vpu" => self.vpu = positive(t)?,
            "maxkvar" => self.kvar_max = f(t)?,
            "minkvar" => self.kvar_min = f(t)?,
            "conn" => self.conn = conn(t)?,
            "status" | "dispmode" | "forceon" | "usermodel" | "shaftmodel" | "dynamiceq"
            | "balanced" => {
                let v = t.value.trim().to_ascii_lowercase();
                let harmless = match prop {
                    "status" => v.starts_with('v'),
                    "dispmode" => v.starts_with('d'),
                    "forceon" | "balanced" => !lex::boolean(&v).unwrap_or(true),
                    _ => v.is_empty(),
                };
                if !harmless {
                    return Err(PropErr::Unsupported(format!("generator `{prop}={v}`")));
                }
            }
            "usefuel" if lex::boolean(&t.value).unwrap_or(false) => {
                warns.push("UseFuel=yes has no effect on a snapshot; ignored".into());
            }
            "enabled" => self.enabled = flag(t)?,
            // Shapes (recorded by the reader), ratings, machine and fuel data: no effect
            // on a snapshot.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Load, String> {
        let b = self.bus1.as_ref().ok_or("bus1 is required")?;
        let nconds = match (self.conn, self.phases) {
            (Connection::Wye, n) => n + 1,
            (Connection::Delta, 1) => 2,
            (Connection::Delta, n) => n,
        };
        let (t, extra) = b.terminal(nconds, self.phases);
        if extra {
            warns.push("more nodes than conductors in bus1; extra nodes ignored".into());
        }
        let kvar = self.kvar();
        if !(self.kw.is_finite() && kvar.is_finite()) {
            return Err("kW/kvar are not finite".into());
        }
        Ok(Load {
            name: format!("generator.{name}"),
            phases: self.phases,
            bus1: t,
            conn: self.conn,
            kv: self.kv,
            p_w: -self.kw * 1e3,
            q_var: -kvar * 1e3,
            model: match self.model {
                1 => LoadModel::GeneratorPq,
                2 => LoadModel::ConstantZ,
                3 => LoadModel::GeneratorPv {
                    vpu: self.vpu,
                    qmax_var: self.kvar_max * 1e3,
                    qmin_var: self.kvar_min * 1e3,
                },
                4 => LoadModel::FixedQ,
                5 => LoadModel::FixedQz,
                _ => LoadModel::LimitedCurrent { flip_q: true },
            },
            vminpu: self.vminpu,
            vmaxpu: self.vmaxpu,
            vlowpu: 0.0,
            enabled: self.enabled,
        })
    }
}

/// Which pair of load quantities defines the power (the last of kW, kvar, kVA given).
#[derive(Debug, Clone, Copy, PartialEq)]
enum LoadSpec {
    KwPf,
    KwKvar,
    KvaPf,
    /// `xfkVA` (connected kVA) times `allocationfactor` at `pf`.
    ConnectedKvaPf,
    /// `kWh / (kWhdays 24)` times `Cfactor` at `pf`.
    KwhPf,
}

/// A load.
#[derive(Debug, Clone)]
pub(crate) struct LoadSt {
    bus1: Option<BusSpec>,
    phases: usize,
    conn: Connection,
    kv: f64,
    kw: f64,
    kvar: f64,
    kva: f64,
    pf: f64,
    spec: LoadSpec,
    connected_kva: f64,
    allocation_factor: f64,
    kwh: f64,
    kwh_days: f64,
    cfactor: f64,
    /// OpenDSS's model number, 1 to 8.
    model: u8,
    cvr_watts: f64,
    cvr_vars: f64,
    zipv: Option<[f64; 7]>,
    vminpu: f64,
    vmaxpu: f64,
    vlowpu: f64,
    rneut: f64,
    pub(crate) fixed: bool,
    enabled: bool,
    pub(crate) shapes: LoadShapeRefs,
}

impl LoadSt {
    fn new() -> Self {
        let mut s = Self {
            bus1: None,
            phases: 3,
            conn: Connection::Wye,
            kv: 12.47,
            kw: 10.0,
            kvar: 5.0,
            kva: 10.0 / 0.88,
            pf: 0.88,
            spec: LoadSpec::KwPf,
            connected_kva: 0.0,
            allocation_factor: 0.5,
            kwh: 0.0,
            kwh_days: 30.0,
            cfactor: 4.0,
            model: 1,
            cvr_watts: 1.0,
            cvr_vars: 2.0,
            zipv: None,
            vminpu: 0.95,
            vmaxpu: 1.05,
            vlowpu: 0.5,
            rneut: -1.0,
            fixed: false,
            enabled: true,
            shapes: LoadShapeRefs::default(),
        };
        s.end_edit();
        s
    }

    /// OpenDSS's `SetkWkvar`, called when the load is given a shape with `UseActual=yes`:
    /// kW is the shape's peak; kvar the shape's Q at that point when the load is specified
    /// by kW and kvar, else it follows the load's power factor (both measured in
    /// OpenDSS 0.14.5: `kw=100 kvar=10 yearly=s` gives 80 kW, 20 kvar for
    /// `mult=[50 80 20] qmult=[10 20 30]`; `kw=100 pf=0.8` gives 80 kW, 60 kvar).
    pub(crate) fn set_from_shape(&mut self, p_kw: f64, q_kvar: f64) {
        self.kw = p_kw;
        if self.spec == LoadSpec::KwKvar {
            self.kvar = q_kvar;
        } else {
            self.spec = LoadSpec::KwPf;
        }
    }

    fn kvar_of(kw: f64, pf: f64) -> f64 {
        let q = kw * (1.0 / (pf * pf) - 1.0).max(0.0).sqrt();
        if pf < 0.0 {
            -q
        } else {
            q
        }
    }

    /// OpenDSS's `RecalcElementData` at the end of each edit.
    fn end_edit(&mut self) {
        match self.spec {
            LoadSpec::KwPf => {
                self.kvar = Self::kvar_of(self.kw, self.pf);
                self.kva = self.kw.hypot(self.kvar);
            }
            LoadSpec::KwKvar => {
                self.kva = self.kw.hypot(self.kvar);
                if self.kva > 0.0 {
                    self.pf = self.kw / self.kva;
                    if self.kvar != 0.0 {
                        self.pf *= (self.kw * self.kvar).signum();
                    }
                }
            }
            LoadSpec::KvaPf => {
                self.kw = self.kva * self.pf.abs();
                self.kvar = Self::kvar_of(self.kw, self.pf);
            }
            // OpenDSS's `ComputeAllocatedLoad`.
            // OpenDSS's `ComputeAllocatedLoad`; without a connected kVA (xfkVA=0) the
            // load keeps its kW, and its kvar follows the power factor.
            LoadSpec::ConnectedKvaPf => {
                if self.connected_kva > 0.0 {
                    self.kw = self.connected_kva * self.allocation_factor * self.pf.abs();
                }
                self.kvar = Self::kvar_of(self.kw, self.pf);
            }
            LoadSpec::KwhPf => {
                if self.kwh_days > 0.0 {
                    self.kw = self.kwh / (self.kwh_days * 24.0) * self.cfactor;
                }
                self.kvar = Self::kvar_of(self.kw, self.pf);
            }
        }
    }

    fn nconds(&self) -> usize {
        match (self.conn, self.phases) {
            (Connection::Wye, n) => n + 1,
            (Connection::Delta, 1) => 2,
            (Connection::Delta, n) => n,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token, _warns: &mut Vec<String>) -> PResult {
        match prop {
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "bus1" => self.bus1 = Some(busv(t)?),
            "kv" => self.kv = f(t)?,
            "kw" => {
                self.kw = f(t)?;
                self.spec = LoadSpec::KwPf;
            }
            "pf" => {
                let v = f(t)?;
                if v == 0.0 || v.abs() > 1.0 {
                    return Err(PropErr::Bad(
                        "a power factor must be in [-1, 1], non-zero".into(),
                    ));
                }
                self.pf = v;
            }
            "model" => {
                let m = lex::int(&t.value).map_err(PropErr::Bad)?;
                self.model = match u8::try_from(m) {
                    Ok(m @ 1..=8) => m,
                    _ => return Err(PropErr::Bad("load models are 1 to 8".into())),
                };
            }
            "cvrwatts" => self.cvr_watts = f(t)?,
            "cvrvars" => self.cvr_vars = f(t)?,
            "zipv" => {
                let v = lex::nums(&t.value).map_err(PropErr::Bad)?;
                let z: [f64; 7] = v
                    .try_into()
                    .map_err(|_| PropErr::Bad("ZIPV takes 7 values".into()))?;
                self.zipv = Some(z);
            }
            "conn" => self.conn = conn(t)?,
            "kvar" => {
                self.kvar = f(t)?;
                self.spec = LoadSpec::KwKvar;
            }
            "kva" => {
                self.kva = f(t)?;
                self.spec = LoadSpec::KvaPf;
            }
            "rneut" => self.rneut = f(t)?,
            "status" => {
                let s = t.value.trim().to_ascii_lowercase();
                self.fixed = match s.as_bytes().first() {
                    Some(b'f') | Some(b'e') => true,
                    Some(b'v') => false,
                    _ => return Err(PropErr::Bad("expected variable, fixed or exempt".into())),
                };
            }
            "vminpu" => self.vminpu = f(t)?,
            "vmaxpu" => self.vmaxpu = f(t)?,
            "vlowpu" => self.vlowpu = f(t)?,
            "xfkva" | "allocationfactor" => {
                let v = f(t)?;
                if prop == "xfkva" {
                    self.connected_kva = v;
                } else {
                    self.allocation_factor = v;
                }
                self.spec = LoadSpec::ConnectedKvaPf;
            }
            "kwh" | "kwhdays" | "cfactor" => {
                let v = f(t)?;
                match prop {
                    "kwh" => self.kwh = v,
                    "kwhdays" => self.kwh_days = v,
                    _ => self.cfactor = v,
                }
                self.spec = LoadSpec::KwhPf;
            }
            "enabled" => self.enabled = flag(t)?,
            // Shapes, classes, reliability, harmonics: no effect on a snapshot.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Load, String> {
        let b = self.bus1.as_ref().ok_or("bus1 is required")?;
        let (t, extra) = b.terminal(self.nconds(), self.phases);
        if extra {
            warns.push("more nodes than conductors in bus1; extra nodes ignored".into());
        }
        if self.rneut >= 0.0 && self.conn == Connection::Wye {
            warns.push("neutral impedance (rneut/xneut) of a wye load is not modelled".into());
        }
        let model = match self.model {
            1 => LoadModel::ConstantPq,
            2 => LoadModel::ConstantZ,
            3 => LoadModel::MotorPConstQz,
            4 => LoadModel::Cvr {
                watts: self.cvr_watts,
                vars: self.cvr_vars,
            },
            5 => LoadModel::ConstantI,
            6 => LoadModel::FixedQ,
            7 => LoadModel::FixedQz,
            _ => LoadModel::Zipv(self.zipv.ok_or("model 8 (ZIPV) needs zipv= (7 values)")?),
        };
        let l = Load {
            name: name.to_string(),
            phases: self.phases,
            bus1: t,
            conn: self.conn,
            kv: self.kv,
            p_w: self.kw * 1e3,
            q_var: self.kvar * 1e3,
            model,
            vminpu: self.vminpu,
            vmaxpu: self.vmaxpu,
            vlowpu: self.vlowpu,
            enabled: self.enabled,
        };
        if !(l.p_w.is_finite() && l.q_var.is_finite()) {
            return Err("kW/kvar are not finite".into());
        }
        Ok(l)
    }
}

/// A capacitor bank.
#[derive(Debug, Clone)]
pub(crate) struct CapSt {
    bus1: Option<BusSpec>,
    bus2: Option<BusSpec>,
    phases: usize,
    steps_kvar: Vec<f64>,
    states: Vec<bool>,
    kv: f64,
    conn: Connection,
    enabled: bool,
}

impl CapSt {
    fn new() -> Self {
        Self {
            bus1: None,
            bus2: None,
            phases: 3,
            steps_kvar: vec![1200.0],
            states: vec![true],
            kv: 12.47,
            conn: Connection::Wye,
            enabled: true,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "bus1" => self.bus1 = Some(busv(t)?),
            "bus2" => self.bus2 = Some(busv(t)?),
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "kvar" => {
                let v = lex::nums(&t.value).map_err(PropErr::Bad)?;
                let nsteps = self.steps_kvar.len();
                match v.len() {
                    0 => return Err(PropErr::Bad("a number is required".into())),
                    1 if nsteps > 1 => self.steps_kvar = vec![v[0] / nsteps as f64; nsteps],
                    k if k > MAX_STEPS => return Err(PropErr::Bad("too many steps".into())),
                    k => {
                        self.steps_kvar = v;
                        self.states.resize(k, true);
                    }
                }
            }
            "kv" => self.kv = f(t)?,
            "conn" => self.conn = conn(t)?,
            "numsteps" => {
                let n = count(t, 1, MAX_STEPS)?;
                if self.steps_kvar.len() == 1 {
                    let total = self.steps_kvar[0];
                    self.steps_kvar = vec![total / n as f64; n];
                } else {
                    self.steps_kvar.resize(n, 0.0);
                }
                self.states = vec![true; n];
            }
            "states" => {
                let v = lex::items(&t.value);
                if v.len() > self.steps_kvar.len() {
                    return Err(PropErr::Bad(format!(
                        "{} states for {} steps",
                        v.len(),
                        self.steps_kvar.len()
                    )));
                }
                for (k, s) in v.iter().enumerate() {
                    self.states[k] = lex::int(s).map_err(PropErr::Bad)? != 0;
                }
            }
            "cmatrix" | "cuf" => {
                return Err(PropErr::Unsupported(format!(
                    "capacitor given by `{prop}`; give kvar and kv"
                )))
            }
            "r" | "xl"
                if lex::nums(&t.value)
                    .map_err(PropErr::Bad)?
                    .iter()
                    .any(|&x| x != 0.0) =>
            {
                return Err(PropErr::Unsupported(format!(
                    "series reactor of a capacitor (`{prop}`)"
                )));
            }
            "enabled" => self.enabled = flag(t)?,
            // harm, ratings, reliability, basefreq.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Capacitor, String> {
        let b1 = self.bus1.as_ref().ok_or("bus1 is required")?;
        let n = self.phases;
        let (t1, extra) = b1.terminal(n, n);
        let t2 = match &self.bus2 {
            Some(b2) => b2.terminal(n, n).0,
            None => b1.grounded(n),
        };
        if extra {
            warns.push("more nodes than conductors in bus1; extra nodes ignored".into());
        }
        let kvar: f64 = self
            .steps_kvar
            .iter()
            .zip(&self.states)
            .filter(|(_, &on)| on)
            .map(|(k, _)| k)
            .sum();
        if !kvar.is_finite() {
            return Err("kvar is not finite".into());
        }
        Ok(Capacitor {
            name: name.to_string(),
            phases: n,
            bus1: t1,
            bus2: t2,
            conn: self.conn,
            q_var: kvar * 1e3,
            kv: self.kv,
            step_q_var: self.steps_kvar.iter().map(|k| k * 1e3).collect(),
            states: self.states.clone(),
            enabled: self.enabled,
        })
    }
}

/// A capacitor control as edited.
#[derive(Debug, Clone)]
pub(crate) struct CapCtrlSt {
    element: Option<String>,
    terminal: usize,
    capacitor: Option<String>,
    kind: CapControlKind,
    pt_ratio: f64,
    ct_ratio: f64,
    on: f64,
    off: f64,
    pf_on: f64,
    pf_off: f64,
    delay: f64,
    delay_off: f64,
    dead_time: f64,
    volt_override: bool,
    vmin: f64,
    vmax: f64,
    pt_phase: MonitoredPhase,
    ct_phase: MonitoredPhase,
    pct_min_kvar: f64,
    enabled: bool,
}

/// `1`, `2`, ... or `avg`, `max`, `min`.
fn monitored_phase(t: &Token) -> Result<MonitoredPhase, PropErr> {
    let s = t.value.trim().to_ascii_lowercase();
    Ok(match s.as_str() {
        "avg" | "average" => MonitoredPhase::Average,
        "max" | "maximum" => MonitoredPhase::Max,
        "min" | "minimum" => MonitoredPhase::Min,
        _ => MonitoredPhase::Phase(count(t, 1, MAX_PHASES)?),
    })
}

/// OpenDSS's power-factor settings: -1..1 to the 0..2 scale (leading above 1).
fn pf_scale(v: f64) -> Result<f64, PropErr> {
    if !(-1.0..=1.0).contains(&v) {
        return Err(PropErr::Bad(
            "a power factor setting must be in [-1, 1]".into(),
        ));
    }
    Ok(if v < 0.0 { 2.0 + v } else { v })
}

impl CapCtrlSt {
    fn new() -> Self {
        Self {
            element: None,
            terminal: 1,
            capacitor: None,
            kind: CapControlKind::Current,
            pt_ratio: 60.0,
            ct_ratio: 60.0,
            on: 300.0,
            off: 200.0,
            pf_on: 0.95,
            pf_off: 1.05,
            delay: 15.0,
            delay_off: 15.0,
            dead_time: 300.0,
            volt_override: false,
            vmin: 115.0,
            vmax: 126.0,
            pt_phase: MonitoredPhase::Phase(1),
            ct_phase: MonitoredPhase::Phase(1),
            pct_min_kvar: 50.0,
            enabled: true,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        let name = || t.value.trim().to_ascii_lowercase();
        match prop {
            "element" => self.element = Some(name()),
            "terminal" => self.terminal = count(t, 1, MAX_WINDINGS)?,
            "capacitor" => {
                let n = name();
                self.capacitor = Some(n.strip_prefix("capacitor.").unwrap_or(&n).to_string());
            }
            "type" => {
                let s = name();
                self.kind = match s.as_bytes().first() {
                    Some(b'c') => CapControlKind::Current,
                    Some(b'v') => CapControlKind::Voltage,
                    Some(b'k') => CapControlKind::Kvar,
                    Some(b'p') => {
                        self.pf_on = 0.95;
                        self.pf_off = 1.05;
                        CapControlKind::PowerFactor
                    }
                    Some(b't') => CapControlKind::Time,
                    _ => {
                        return Err(PropErr::Bad(
                            "expected current, voltage, kvar, pf or time".into(),
                        ))
                    }
                };
            }
            "ptratio" => self.pt_ratio = positive(t)?,
            "ctratio" => self.ct_ratio = positive(t)?,
            "onsetting" => {
                self.on = f(t)?;
                if self.kind == CapControlKind::PowerFactor {
                    self.pf_on = pf_scale(self.on)?;
                }
            }
            "offsetting" => {
                self.off = f(t)?;
                if self.kind == CapControlKind::PowerFactor {
                    self.pf_off = pf_scale(self.off)?;
                }
            }
            "delay" => self.delay = f(t)?,
            "delayoff" => self.delay_off = f(t)?,
            "deadtime" => self.dead_time = f(t)?,
            "voltoverride" => self.volt_override = flag(t)?,
            "vmax" => self.vmax = f(t)?,
            "vmin" => self.vmin = f(t)?,
            "ptphase" => self.pt_phase = monitored_phase(t)?,
            "ctphase" => self.ct_phase = monitored_phase(t)?,
            "vbus" => {
                return Err(PropErr::Unsupported(
                    "a voltage-override bus other than the monitored terminal (VBus)".into(),
                ))
            }
            "usermodel" | "userdata" => {
                return Err(PropErr::Unsupported(
                    "user-written capacitor control models".into(),
                ))
            }
            "pctminkvar" => self.pct_min_kvar = f(t)?,
            "enabled" => self.enabled = flag(t)?,
            // eventlog, reset, basefreq.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str) -> Result<CapControl, String> {
        let element = self
            .element
            .clone()
            .ok_or("no monitored element given (element=)")?;
        let capacitor = self
            .capacitor
            .clone()
            .ok_or("no capacitor given (capacitor=)")?;
        let pf = self.kind == CapControlKind::PowerFactor;
        Ok(CapControl {
            name: name.to_string(),
            capacitor,
            element,
            terminal: self.terminal,
            kind: self.kind,
            pt_ratio: self.pt_ratio,
            ct_ratio: self.ct_ratio,
            on_setting: if pf { self.pf_on } else { self.on },
            off_setting: if pf { self.pf_off } else { self.off },
            delay_on_s: self.delay,
            delay_off_s: self.delay_off,
            dead_time_s: self.dead_time,
            volt_override: self.volt_override,
            vmin_v: self.vmin,
            vmax_v: self.vmax,
            pt_phase: self.pt_phase,
            ct_phase: self.ct_phase,
            pct_min_kvar: self.pct_min_kvar,
            enabled: self.enabled,
        })
    }
}

/// One transformer winding as edited.
#[derive(Debug, Clone)]
struct WindingSt {
    bus: Option<BusSpec>,
    conn: Connection,
    kv: f64,
    kva: f64,
    r_pct: f64,
    tap: f64,
    min_tap: f64,
    max_tap: f64,
    num_taps: u32,
    rneut: f64,
    xneut: f64,
}

impl Default for WindingSt {
    fn default() -> Self {
        Self {
            bus: None,
            conn: Connection::Wye,
            kv: 12.47,
            kva: 1000.0,
            r_pct: 0.2,
            tap: 1.0,
            min_tap: 0.9,
            max_tap: 1.1,
            num_taps: 32,
            rneut: -1.0,
            xneut: 0.0,
        }
    }
}

/// A transformer.
#[derive(Debug, Clone)]
pub(crate) struct XfSt {
    phases: usize,
    windings: Vec<WindingSt>,
    active: usize,
    xhl: f64,
    xht: f64,
    xlt: f64,
    xhl_changed: bool,
    /// Short-circuit reactances, percent, OpenDSS `XscArray` order.
    xsc: Vec<f64>,
    noload_pct: f64,
    imag_pct: f64,
    ppm: f64,
    bank: Option<String>,
    enabled: bool,
}

impl XfSt {
    /// `XfmrCode=`: everything but the buses, the bank and the enabled flag comes from
    /// the code (OpenDSS's `FetchXfmrCode`).
    pub(crate) fn fetch_code(&mut self, code: &XfSt) {
        let buses: Vec<Option<BusSpec>> = self.windings.iter().map(|w| w.bus.clone()).collect();
        let (bank, enabled) = (self.bank.take(), self.enabled);
        *self = code.clone();
        for (w, b) in self.windings.iter_mut().zip(buses) {
            w.bus = b;
        }
        self.bank = bank;
        self.enabled = enabled;
        self.active = 0;
    }

    fn new() -> Self {
        Self {
            phases: 3,
            windings: vec![WindingSt::default(); 2],
            active: 0,
            xhl: 7.0,
            xht: 35.0,
            xlt: 30.0,
            xhl_changed: false,
            xsc: vec![7.0],
            noload_pct: 0.0,
            imag_pct: 0.0,
            ppm: 1.0,
            bank: None,
            enabled: true,
        }
    }

    fn w(&mut self) -> &mut WindingSt {
        let a = self.active.min(self.windings.len() - 1);
        &mut self.windings[a]
    }

    /// `windings=n`: OpenDSS recreates every winding with defaults and keeps the existing
    /// short-circuit reactances (new pairs get 30 %).
    fn set_windings(&mut self, n: usize) {
        self.windings = vec![WindingSt::default(); n];
        self.xsc.resize(n * (n - 1) / 2, 30.0);
        if self.active >= n {
            self.active = 0;
        }
    }

    /// A zero leakage reactance is replaced by OpenDSS's default.
    fn trap_zero(v: f64, default: f64, what: &str, warns: &mut Vec<String>) -> f64 {
        if v == 0.0 {
            warns.push(format!(
                "zero reactance {what}: OpenDSS uses {default} % instead"
            ));
            default
        } else {
            v
        }
    }

    /// Array properties: one value per winding, extra values ignored.
    fn per_winding<F>(&mut self, t: &Token, warns: &mut Vec<String>, mut set: F) -> PResult
    where
        F: FnMut(&mut WindingSt, &str) -> PResult,
    {
        let v = lex::items(&t.value);
        if v.len() > self.windings.len() {
            warns.push(format!(
                "{} values for {} windings; extra values ignored",
                v.len(),
                self.windings.len()
            ));
        }
        for (k, s) in v.iter().enumerate().take(self.windings.len()) {
            set(&mut self.windings[k], s)?;
            self.active = k;
        }
        Ok(())
    }

    fn apply(&mut self, prop: &str, t: &Token, warns: &mut Vec<String>) -> PResult {
        let nw = self.windings.len();
        let numf = |s: &str| lex::num(s).map_err(|e| PropErr::Bad(format!("`{s}`: {e}")));
        match prop {
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "windings" => {
                let n = count(t, 2, MAX_WINDINGS)?;
                self.set_windings(n);
            }
            "wdg" => self.active = count(t, 1, nw)? - 1,
            "bus" => self.w().bus = Some(busv(t)?),
            "conn" => self.w().conn = conn(t)?,
            "kv" => self.w().kv = f(t)?,
            "kva" => {
                let v = f(t)?;
                self.w().kva = v;
                if self.active == 0 {
                    for w in self.windings.iter_mut().skip(1) {
                        w.kva = v;
                    }
                } else if nw == 2 {
                    self.windings[0].kva = v;
                }
            }
            "tap" => self.w().tap = f(t)?,
            "%r" => self.w().r_pct = f(t)?,
            "rneut" => self.w().rneut = f(t)?,
            "xneut" => self.w().xneut = f(t)?,
            "buses" => self.per_winding(t, warns, |w, s| {
                w.bus = Some(lex::bus(s).map_err(|e| PropErr::Bus(format!("`{s}`: {e}")))?);
                Ok(())
            })?,
            "conns" => self.per_winding(t, warns, |w, s| {
                w.conn = conn_of(s)?;
                Ok(())
            })?,
            "kvs" => self.per_winding(t, warns, |w, s| {
                w.kv = numf(s)?;
                Ok(())
            })?,
            "kvas" => self.per_winding(t, warns, |w, s| {
                w.kva = numf(s)?;
                Ok(())
            })?,
            "taps" => self.per_winding(t, warns, |w, s| {
                w.tap = numf(s)?;
                Ok(())
            })?,
            "%rs" => self.per_winding(t, warns, |w, s| {
                w.r_pct = numf(s)?;
                Ok(())
            })?,
            "xhl" | "x12" => {
                self.xhl = Self::trap_zero(f(t)?, 7.0, "XHL", warns);
                self.xhl_changed = true;
            }
            "xht" | "x13" => {
                self.xht = Self::trap_zero(f(t)?, 35.0, "XHT", warns);
                self.xhl_changed = true;
            }
            "xlt" | "x23" => {
                self.xlt = Self::trap_zero(f(t)?, 30.0, "XLT", warns);
                self.xhl_changed = true;
            }
            "xscarray" => {
                let v = lex::nums(&t.value).map_err(PropErr::Bad)?;
                if v.len() > self.xsc.len() {
                    warns.push(format!(
                        "{} reactances for {} winding pairs; extra values ignored",
                        v.len(),
                        self.xsc.len()
                    ));
                }
                for (x, v) in self.xsc.iter_mut().zip(v) {
                    *x = v;
                }
            }
            "%loadloss" => {
                let v = f(t)?;
                self.windings[0].r_pct = v / 2.0;
                self.windings[1].r_pct = v / 2.0;
            }
            "%noloadloss" => self.noload_pct = f(t)?,
            "%imag" => self.imag_pct = f(t)?,
            "ppm_antifloat" => self.ppm = f(t)?,
            "maxtap" => self.w().max_tap = f(t)?,
            "mintap" => self.w().min_tap = f(t)?,
            "numtaps" => self.w().num_taps = count(t, 0, 100_000)? as u32,
            "bank" => {
                let b = t.value.trim().to_ascii_lowercase();
                self.bank = (!b.is_empty()).then_some(b);
            }
            // `xfmrcode=` is resolved by the reader (`XfSt::fetch_code`).
            "leadlag" => {
                let s = t.value.trim().to_ascii_lowercase();
                if s.is_empty() {
                    return Err(PropErr::Bad("expected lag (ansi) or lead (euro)".into()));
                } else if "lag".starts_with(&s) || "ansi".starts_with(&s) {
                } else if "lead".starts_with(&s) || "euro".starts_with(&s) {
                    return Err(PropErr::Unsupported("LeadLag=lead (HV leads LV)".into()));
                } else {
                    return Err(PropErr::Bad("expected lag (ansi) or lead (euro)".into()));
                }
            }
            "enabled" => self.enabled = flag(t)?,
            // Thermal, rating, substation, core and DC-resistance data: no effect on a
            // snapshot.
            _ => {}
        }
        Ok(())
    }

    /// OpenDSS's `RecalcElementData`: XHL/XHT/XLT go into the reactance array.
    fn end_edit(&mut self) {
        if self.xhl_changed {
            if self.windings.len() <= 3 {
                let vals = [self.xhl, self.xht, self.xlt];
                for (x, v) in self.xsc.iter_mut().zip(vals) {
                    *x = v;
                }
            }
            self.xhl_changed = false;
        }
    }

    fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Transformer, String> {
        let ph = self.phases;
        let mut windings = Vec::with_capacity(self.windings.len());
        for (k, w) in self.windings.iter().enumerate() {
            let b = w
                .bus
                .as_ref()
                .ok_or_else(|| format!("winding {} has no bus", k + 1))?;
            let nconds = match (w.conn, ph) {
                (Connection::Wye, _) | (Connection::Delta, 1) => ph + 1,
                (Connection::Delta, _) => ph,
            };
            let (term, extra) = b.terminal(nconds, ph);
            if extra && b.nodes.len() > ph + 1 {
                warns.push(format!(
                    "winding {}: more nodes than conductors; extra nodes ignored",
                    k + 1
                ));
            }
            windings.push(Winding {
                terminal: term,
                conn: w.conn,
                kv: w.kv,
                kva: w.kva,
                r_pct: w.r_pct,
                tap_pu: w.tap,
                min_tap_pu: w.min_tap,
                max_tap_pu: w.max_tap,
                num_taps: w.num_taps,
                rneut_ohm: w.rneut,
                xneut_ohm: w.xneut,
            });
        }
        Ok(Transformer {
            name: name.to_string(),
            phases: ph,
            windings,
            xsc_pct: self.xsc.clone(),
            noload_loss_pct: self.noload_pct,
            imag_pct: self.imag_pct,
            ppm_antifloat: self.ppm,
            bank: self.bank.clone(),
            enabled: self.enabled,
        })
    }
}

/// A regulator control.
#[derive(Debug, Clone)]
pub(crate) struct RegSt {
    transformer: Option<String>,
    winding: usize,
    vreg: f64,
    band: f64,
    ptratio: f64,
    ctprim: f64,
    r: f64,
    x: f64,
    ptphase: usize,
    delay: f64,
    maxtapchange: u32,
    tapwinding: Option<usize>,
    tapnum: Option<i64>,
    bus: Option<BusSpec>,
    remote_pt_ratio: Option<f64>,
    enabled: bool,
}

impl RegSt {
    fn new() -> Self {
        Self {
            transformer: None,
            winding: 1,
            vreg: 120.0,
            band: 3.0,
            ptratio: 60.0,
            ctprim: 300.0,
            r: 0.0,
            x: 0.0,
            ptphase: 1,
            delay: 15.0,
            maxtapchange: 16,
            tapwinding: None,
            tapnum: None,
            bus: None,
            remote_pt_ratio: None,
            enabled: true,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token, warns: &mut Vec<String>) -> PResult {
        match prop {
            "transformer" => {
                let n = t.value.trim().to_ascii_lowercase();
                let n = n.strip_prefix("transformer.").unwrap_or(&n).to_string();
                if n.is_empty() {
                    return Err(PropErr::Bad("a transformer name is required".into()));
                }
                self.transformer = Some(n);
            }
            "winding" => self.winding = count(t, 1, MAX_WINDINGS)?,
            "vreg" => self.vreg = f(t)?,
            "band" => self.band = f(t)?,
            "ptratio" => self.ptratio = positive(t)?,
            "ctprim" => self.ctprim = positive(t)?,
            "r" => self.r = f(t)?,
            "x" => self.x = f(t)?,
            "delay" => self.delay = f(t)?,
            "maxtapchange" => self.maxtapchange = count(t, 0, 100_000)? as u32,
            "ptphase" => {
                let s = t.value.trim().to_ascii_lowercase();
                if s == "max" || s == "min" {
                    return Err(PropErr::Unsupported(format!("PTphase={s}")));
                }
                self.ptphase = count(t, 1, MAX_PHASES)?;
            }
            "bus" => self.bus = Some(busv(t)?),
            "remoteptratio" => self.remote_pt_ratio = Some(positive(t)?),
            "tapwinding" => self.tapwinding = Some(count(t, 1, MAX_WINDINGS)?),
            "tapnum" => self.tapnum = Some(lex::int(&t.value).map_err(PropErr::Bad)?),
            "reversible" if flag(t)? => {
                warns.push("reversible operation is not modelled (forward settings only)".into())
            }
            "cogen" if flag(t)? => warns.push("cogen mode is not modelled".into()),
            "vlimit" if f(t)? > 0.0 => warns.push("vlimit is not modelled".into()),
            "ldc_z" | "rev_z" if f(t)? != 0.0 => {
                return Err(PropErr::Unsupported(format!(
                    "Z-compensation line-drop compensator (`{prop}`)"
                )));
            }
            "enabled" => self.enabled = flag(t)?,
            // rev*, tapdelay, debugtrace, inversetime, eventlog, reset,
            // basefreq: no effect on a static solution with forward power flow.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str, xfs: &mut [Transformer]) -> Result<RegControl, String> {
        let tn = self.transformer.as_ref().ok_or("no transformer given")?;
        let xf = xfs
            .iter_mut()
            .find(|x| &x.name == tn)
            .ok_or_else(|| format!("transformer `{tn}` is not defined"))?;
        if self.winding > xf.windings.len() {
            return Err(format!(
                "winding {} of a {}-winding transformer",
                self.winding,
                xf.windings.len()
            ));
        }
        if let Some(tw) = self.tapwinding {
            if tw != self.winding {
                return Err(format!(
                    "tap winding {tw} differs from the monitored winding {} (not supported)",
                    self.winding
                ));
            }
        }
        if self.ptphase > xf.phases {
            return Err(format!(
                "PTphase {} of a {}-phase transformer",
                self.ptphase, xf.phases
            ));
        }
        if let Some(n) = self.tapnum {
            let w = &mut xf.windings[self.winding - 1];
            let tap = 1.0 + n as f64 * w.tap_step_pu();
            w.tap_pu = tap.clamp(
                w.min_tap_pu.min(w.max_tap_pu),
                w.max_tap_pu.max(w.min_tap_pu),
            );
        }
        Ok(RegControl {
            name: name.to_string(),
            transformer: tn.clone(),
            winding: self.winding,
            vreg_v: self.vreg,
            band_v: self.band,
            pt_ratio: self.ptratio,
            ct_primary_a: self.ctprim,
            r_ldc_v: self.r,
            x_ldc_v: self.x,
            pt_phase: self.ptphase,
            delay_s: self.delay,
            max_tap_change: self.maxtapchange,
            remote_bus: self.bus.as_ref().map(|b| b.terminal(2, 2).0),
            remote_pt_ratio: self.remote_pt_ratio.unwrap_or(self.ptratio),
            enabled: self.enabled,
        })
    }
}

/// How a source's impedance was last specified.
#[derive(Debug, Clone, Copy, PartialEq)]
enum ZSpec {
    Mvasc,
    Isc,
    Ohms,
}

/// A voltage source.
#[derive(Debug, Clone)]
pub(crate) struct VsrcSt {
    pub(crate) bus1: Option<BusSpec>,
    bus2: Option<BusSpec>,
    basekv: f64,
    pu: f64,
    angle_deg: f64,
    freq: f64,
    phases: usize,
    mvasc3: f64,
    mvasc1: f64,
    x1r1: f64,
    x0r0: f64,
    isc3: f64,
    isc1: f64,
    r1: f64,
    x1: f64,
    r0: f64,
    x0: f64,
    z2: Option<(f64, f64)>,
    z0_given: bool,
    puz1: Option<(f64, f64)>,
    puz0: Option<(f64, f64)>,
    puz0_given: bool,
    base_mva: f64,
    zspec: ZSpec,
    enabled: bool,
}

fn pair(t: &Token) -> Result<(f64, f64), PropErr> {
    let v = lex::nums(&t.value).map_err(PropErr::Bad)?;
    match v.as_slice() {
        [r, x] => Ok((*r, *x)),
        [r] => Ok((*r, 0.0)),
        _ => Err(PropErr::Bad("expected [R X]".into())),
    }
}

/// The larger real root of a x^2 + b x + c (0 when there is none), as OpenDSS's
/// `QuadSolver`.
fn quad_root(a: f64, b: f64, c: f64) -> f64 {
    if a == 0.0 {
        return if b != 0.0 { -c / b } else { 0.0 };
    }
    let d = b * b - 4.0 * a * c;
    if d < 0.0 {
        return 0.0;
    }
    let s = d.sqrt();
    ((-b + s) / (2.0 * a)).max((-b - s) / (2.0 * a))
}

impl VsrcSt {
    pub(crate) fn new(base_freq: f64) -> Self {
        Self {
            bus1: None,
            bus2: None,
            basekv: 115.0,
            pu: 1.0,
            angle_deg: 0.0,
            freq: base_freq,
            phases: 3,
            mvasc3: 2000.0,
            mvasc1: 2100.0,
            x1r1: 4.0,
            x0r0: 3.0,
            isc3: 10000.0,
            isc1: 10540.0,
            r1: 1.65,
            x1: 6.6,
            r0: 1.9,
            x0: 5.7,
            z2: None,
            z0_given: false,
            puz1: None,
            puz0: None,
            puz0_given: false,
            base_mva: 100.0,
            zspec: ZSpec::Mvasc,
            enabled: true,
        }
    }

    fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "bus1" => self.bus1 = Some(busv(t)?),
            "bus2" => self.bus2 = Some(busv(t)?),
            "basekv" => self.basekv = positive(t)?,
            "pu" => self.pu = f(t)?,
            "angle" => self.angle_deg = f(t)?,
            "frequency" => self.freq = positive(t)?,
            "phases" => self.phases = count(t, 1, MAX_PHASES)?,
            "mvasc3" | "mvasc1" => {
                let v = positive(t)?;
                if prop == "mvasc3" {
                    self.mvasc3 = v;
                } else {
                    self.mvasc1 = v;
                }
                self.zspec = ZSpec::Mvasc;
            }
            "isc3" | "isc1" => {
                let v = positive(t)?;
                if prop == "isc3" {
                    self.isc3 = v;
                } else {
                    self.isc1 = v;
                }
                self.zspec = ZSpec::Isc;
            }
            "x1r1" => self.x1r1 = positive(t)?,
            "x0r0" => self.x0r0 = positive(t)?,
            "r1" | "x1" | "r0" | "x0" => {
                let v = f(t)?;
                match prop {
                    "r1" => self.r1 = v,
                    "x1" => self.x1 = v,
                    "r0" => self.r0 = v,
                    _ => self.x0 = v,
                }
                self.puz1 = None;
                self.zspec = ZSpec::Ohms;
            }
            "z1" => {
                let (r, x) = pair(t)?;
                self.r1 = r;
                self.x1 = x;
                if !self.z0_given {
                    self.r0 = r;
                    self.x0 = x;
                }
                self.puz1 = None;
                self.zspec = ZSpec::Ohms;
            }
            "z0" => {
                let (r, x) = pair(t)?;
                self.r0 = r;
                self.x0 = x;
                self.z0_given = true;
                self.puz1 = None;
                self.zspec = ZSpec::Ohms;
            }
            "z2" => {
                self.z2 = Some(pair(t)?);
                self.zspec = ZSpec::Ohms;
            }
            "puz1" => {
                let z = pair(t)?;
                self.puz1 = Some(z);
                if !self.puz0_given {
                    self.puz0 = Some(z);
                }
                self.zspec = ZSpec::Ohms;
            }
            "puz0" => {
                self.puz0 = Some(pair(t)?);
                self.puz0_given = true;
                self.zspec = ZSpec::Ohms;
            }
            "puz2" => {
                self.zspec = ZSpec::Ohms;
                self.z2 = Some(pair(t)?);
            }
            "basemva" => self.base_mva = positive(t)?,
            "sequence" => {
                let s = t.value.trim().to_ascii_lowercase();
                if !(s.starts_with("pos") || s == "1") {
                    return Err(PropErr::Unsupported(format!("source sequence `{s}`")));
                }
            }
            "model" => {
                let s = t.value.trim().to_ascii_lowercase();
                if !s.starts_with('t') {
                    return Err(PropErr::Unsupported(format!("source model `{s}`")));
                }
            }
            "enabled" => self.enabled = flag(t)?,
            // scantype, shapes, puzideal, spectrum, basefreq.
            _ => {}
        }
        Ok(())
    }

    fn finish(&self, name: &str) -> Result<Vsource, String> {
        let b1 = self.bus1.as_ref().ok_or("bus1 is required")?;
        let n = self.phases;
        let kv = self.basekv;
        let factor = if n == 1 { 1.0 } else { 3f64.sqrt() };
        let (mut r1, mut x1, mut r0, mut x0) = (self.r1, self.x1, self.r0, self.x0);
        match self.zspec {
            ZSpec::Mvasc | ZSpec::Isc => {
                let (mva3, mva1) = if self.zspec == ZSpec::Mvasc {
                    (self.mvasc3, self.mvasc1)
                } else {
                    (
                        3f64.sqrt() * kv * self.isc3 / 1000.0,
                        factor * kv * self.isc1 / 1000.0,
                    )
                };
                x1 = kv * kv / mva3 / (1.0 + 1.0 / (self.x1r1 * self.x1r1)).sqrt();
                r1 = x1 / self.x1r1;
                let isc1 = mva1 * 1000.0 / (factor * kv);
                let zs1 = 3.0 * kv * 1000.0 / factor / isc1;
                r0 = quad_root(
                    1.0 + self.x0r0 * self.x0r0,
                    4.0 * (r1 + x1 * self.x0r0),
                    4.0 * (r1 * r1 + x1 * x1) - zs1 * zs1,
                );
                x0 = r0 * self.x0r0;
            }
            ZSpec::Ohms => {
                if let Some((pr, px)) = self.puz1 {
                    let zb = kv * kv / self.base_mva;
                    r1 = pr * zb;
                    x1 = px * zb;
                    let (qr, qx) = self.puz0.unwrap_or((pr, px));
                    r0 = qr * zb;
                    x0 = qx * zb;
                }
                if let Some((r2, x2)) = self.z2 {
                    let (r2, x2) = if self.puz1.is_some() {
                        let zb = kv * kv / self.base_mva;
                        (r2 * zb, x2 * zb)
                    } else {
                        (r2, x2)
                    };
                    if (r2 - r1).abs() > 1e-12 * (1.0 + r1.abs())
                        || (x2 - x1).abs() > 1e-12 * (1.0 + x1.abs())
                    {
                        return Err(
                            "a negative-sequence impedance different from Z1 is not supported"
                                .into(),
                        );
                    }
                }
                if n == 1 {
                    r0 = r1;
                    x0 = x1;
                }
            }
        }
        let z1 = Complex64::new(r1, x1);
        let z0 = Complex64::new(r0, x0);
        if !(z1.is_finite() && z0.is_finite()) {
            return Err("source impedance is not finite".into());
        }
        let bus2 = match &self.bus2 {
            Some(b) => b.terminal(n, n).0,
            None => b1.grounded(n),
        };
        Ok(Vsource {
            name: name.to_string(),
            phases: n,
            bus1: b1.terminal(n, n).0,
            bus2,
            base_kv: kv,
            pu: self.pu,
            angle_rad: self.angle_deg.to_radians(),
            frequency_hz: self.freq,
            z1_ohm: z1,
            z0_ohm: z0,
            enabled: self.enabled,
        })
    }
}

/// The edited state of one element.
#[derive(Debug, Clone)]
pub(crate) enum State {
    LineCode(Box<LineCodeSt>),
    Line(Box<LineSt>),
    Load(Box<LoadSt>),
    Capacitor(Box<CapSt>),
    Transformer(Box<XfSt>),
    RegControl(Box<RegSt>),
    CapControl(Box<CapCtrlSt>),
    Generator(Box<GenSt>),
    Vsource(Box<VsrcSt>),
    Wire(Box<WireSt>),
    Reactor(Box<ReactorSt>),
    Geometry(Box<GeometrySt>),
    Spacing(Box<SpacingSt>),
    Pv(Box<PvSt>),
    Storage(Box<StorageSt>),
    XyCurve(Box<XyCurveSt>),
    Shape(Box<ShapeSt>),
    /// An element of an ignored class.
    Ignored,
    /// Placeholder while the element is being edited.
    Taken,
}

impl State {
    /// A new element of `class` with OpenDSS's defaults.
    pub fn new(class: Class, base_freq: f64) -> State {
        match class {
            Class::LineCode => State::LineCode(Box::new(LineCodeSt::new(base_freq))),
            Class::Line => State::Line(Box::new(LineSt::new(base_freq))),
            Class::Load => State::Load(Box::new(LoadSt::new())),
            Class::Capacitor => State::Capacitor(Box::new(CapSt::new())),
            Class::Transformer => State::Transformer(Box::new(XfSt::new())),
            Class::RegControl => State::RegControl(Box::new(RegSt::new())),
            Class::CapControl => State::CapControl(Box::new(CapCtrlSt::new())),
            Class::Generator => State::Generator(Box::new(GenSt::new())),
            Class::Vsource => State::Vsource(Box::new(VsrcSt::new(base_freq))),
            Class::WireData => State::Wire(Box::new(WireSt::new())),
            Class::XfmrCode => State::Transformer(Box::new(XfSt::new())),
            Class::Reactor => State::Reactor(Box::new(ReactorSt::new(base_freq))),
            Class::LineGeometry => State::Geometry(Box::new(GeometrySt::new())),
            Class::LineSpacing => State::Spacing(Box::new(SpacingSt::new())),
            Class::CnData => State::Wire(Box::new(WireSt::new_cn())),
            Class::TsData => State::Wire(Box::new(WireSt::new_ts())),
            Class::PvSystem => State::Pv(Box::new(PvSt::new())),
            Class::Storage => State::Storage(Box::new(StorageSt::new())),
            Class::XyCurve => State::XyCurve(Box::new(XyCurveSt::new())),
            Class::LoadShape => State::Shape(Box::new(ShapeSt::new())),
            Class::Ignored(_) => State::Ignored,
        }
    }

    /// Applies one property (not `like` and not a line's `linecode`, which need the other
    /// elements and are handled by the reader).
    pub fn apply(&mut self, prop: &str, t: &Token, warns: &mut Vec<String>) -> PResult {
        match self {
            State::LineCode(s) => s.apply(prop, t),
            State::Line(s) => s.apply(prop, t),
            State::Load(s) => s.apply(prop, t, warns),
            State::Capacitor(s) => s.apply(prop, t),
            State::Transformer(s) => s.apply(prop, t, warns),
            State::RegControl(s) => s.apply(prop, t, warns),
            State::CapControl(s) => s.apply(prop, t),
            State::Generator(s) => s.apply(prop, t, warns),
            State::Vsource(s) => s.apply(prop, t),
            State::Wire(s) => s.apply(prop, t),
            State::Reactor(s) => s.apply(prop, t),
            State::Geometry(s) => s.apply(prop, t),
            State::Spacing(s) => s.apply(prop, t),
            State::Pv(s) => s.apply(prop, t),
            State::Storage(s) => s.apply(prop, t),
            State::XyCurve(s) => s.apply(prop, t),
            State::Shape(s) => s.apply(prop, t),
            State::Ignored | State::Taken => Ok(()),
        }
    }

    /// Recomputes what OpenDSS recomputes at the end of every edit command.
    pub fn end_edit(&mut self) {
        match self {
            State::Load(s) => s.end_edit(),
            State::Transformer(s) => s.end_edit(),
            _ => {}
        }
    }

    /// `Enable` / `Disable`.
    pub fn set_enabled(&mut self, on: bool) {
        match self {
            State::Line(s) => s.enabled = on,
            State::Load(s) => s.enabled = on,
            State::Capacitor(s) => s.enabled = on,
            State::Transformer(s) => s.enabled = on,
            State::RegControl(s) => s.enabled = on,
            State::CapControl(s) => s.enabled = on,
            State::Generator(s) => s.enabled = on,
            State::Vsource(s) => s.enabled = on,
            State::Reactor(s) => s.enabled = on,
            State::Pv(s) => s.set_enabled(on),
            State::Storage(s) => s.set_enabled(on),
            State::LineCode(_)
            | State::XyCurve(_)
            | State::Shape(_)
            | State::Wire(_)
            | State::Geometry(_)
            | State::Spacing(_)
            | State::Ignored
            | State::Taken => {}
        }
    }
}

/// The network structs of a finished element.
pub(crate) enum Finished {
    Line(Line),
    Load(Load),
    Capacitor(Capacitor),
    Transformer(Transformer),
    Vsource(Vsource),
}

/// Converts a finished element (all but regulator controls, see [`finish_regcontrol`]).
pub(crate) fn finish(
    state: &State,
    name: &str,
    warns: &mut Vec<String>,
) -> Option<Result<Finished, String>> {
    Some(match state {
        State::Line(s) => s.finish(name, warns).map(Finished::Line),
        State::Load(s) => s.finish(name, warns).map(Finished::Load),
        State::Capacitor(s) => s.finish(name, warns).map(Finished::Capacitor),
        State::Transformer(s) => s.finish(name, warns).map(Finished::Transformer),
        State::Vsource(s) => s.finish(name).map(Finished::Vsource),
        State::Reactor(s) => s.finish(name, warns).map(Finished::Line),
        State::Generator(s) => s.finish(name, warns).map(Finished::Load),
        State::Pv(s) => s.finish(name, warns).map(Finished::Load),
        State::Storage(s) => s.finish(name, warns).map(Finished::Load),
        _ => return None,
    })
}

/// Converts a capacitor control (its capacitor and element are checked when compiled).
pub(crate) fn finish_capcontrol(state: &State, name: &str) -> Option<Result<CapControl, String>> {
    match state {
        State::CapControl(s) => Some(s.finish(name)),
        _ => None,
    }
}

/// Converts a regulator control; checks its transformer and applies `TapNum`.
pub(crate) fn finish_regcontrol(
    state: &State,
    name: &str,
    xfs: &mut [Transformer],
) -> Option<Result<RegControl, String>> {
    match state {
        State::RegControl(s) => Some(s.finish(name, xfs)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tok(v: &str) -> Token {
        Token::positional(v)
    }

    #[test]
    fn dss_prop_lookup_exact_then_prefix() {
        assert_eq!(find_prop(LOAD_PROPS, "kv"), Some(2));
        assert_eq!(find_prop(LOAD_PROPS, "kva"), Some(22));
        assert_eq!(
            TRANSFORMER_PROPS[find_prop(TRANSFORMER_PROPS, "ppm").unwrap()],
            "ppm_antifloat"
        );
        assert_eq!(find_prop(LOAD_PROPS, "kvx"), None);
        assert_eq!(find_prop(LOAD_PROPS, ""), None);
    }

    #[test]
    fn dss_load_power_spec_follows_opendss() {
        let mut w = Vec::new();
        let mut l = LoadSt::new();
        assert!((l.kvar - 10.0 * (1.0f64 / 0.88 / 0.88 - 1.0).sqrt()).abs() < 1e-12);
        // kW then kvar: kvar wins.
        l.apply("kw", &tok("40"), &mut w).unwrap();
        l.apply("kvar", &tok("20"), &mut w).unwrap();
        l.end_edit();
        assert_eq!((l.kw, l.kvar), (40.0, 20.0));
        // A later pf alone does not override kW/kvar (OpenDSS keeps the kW, kvar spec).
        l.apply("pf", &tok("0.9"), &mut w).unwrap();
        l.end_edit();
        assert_eq!(l.kvar, 20.0);
        // kW given again: kvar from pf.
        l.apply("pf", &tok("-0.8"), &mut w).unwrap();
        l.apply("kw", &tok("80"), &mut w).unwrap();
        l.end_edit();
        assert!((l.kvar + 60.0).abs() < 1e-9);
        // kVA with pf.
        l.apply("kva", &tok("100"), &mut w).unwrap();
        l.apply("pf", &tok("0.6"), &mut w).unwrap();
        l.end_edit();
        assert!((l.kw - 60.0).abs() < 1e-9 && (l.kvar - 80.0).abs() < 1e-9);
        assert!(matches!(
            l.apply("model", &tok("9"), &mut w),
            Err(PropErr::Bad(_))
        ));
        assert!(matches!(
            l.apply("pf", &tok("1.5"), &mut w),
            Err(PropErr::Bad(_))
        ));
    }

    #[test]
    fn dss_vsource_short_circuit_levels() {
        // OpenDSS defaults: 115 kV, 2000 MVA 3-phase, 2100 MVA 1-phase, X/R 4 and 3.
        let mut s = VsrcSt::new(60.0);
        s.apply("bus1", &tok("b")).unwrap();
        let v = s.finish("source").unwrap();
        let z1 = v.z1_ohm;
        assert!((z1.norm() - 115.0 * 115.0 / 2000.0).abs() < 1e-9);
        assert!((z1.im / z1.re - 4.0).abs() < 1e-9);
        // |2 Z1 + Z0| = 3 kV^2 / MVAsc1, Z0 at X/R 3.
        let zs = 2.0 * z1 + v.z0_ohm;
        assert!((zs.norm() - 3.0 * 115.0 * 115.0 / 2100.0).abs() < 1e-9);
        assert!((v.z0_ohm.im / v.z0_ohm.re - 3.0).abs() < 1e-9);
        assert_eq!(v.bus2.nodes, vec![0, 0, 0]);
        // Isc gives the same as the equivalent MVAsc.
        let mut i = VsrcSt::new(60.0);
        i.apply("bus1", &tok("b")).unwrap();
        i.apply("isc3", &tok(&(2000e3 / (3f64.sqrt() * 115.0)).to_string()))
            .unwrap();
        i.apply("isc1", &tok(&(2100e3 / (3f64.sqrt() * 115.0)).to_string()))
            .unwrap();
        let vi = i.finish("s").unwrap();
        assert!((vi.z1_ohm - z1).norm() < 1e-9 && (vi.z0_ohm - v.z0_ohm).norm() < 1e-9);
        // Ohms given after MVAsc win; per-unit impedances on basekV and baseMVA.
        s.apply("z1", &tok("0.1 1")).unwrap();
        let v = s.finish("source").unwrap();
        assert_eq!(v.z1_ohm, Complex64::new(0.1, 1.0));
        assert_eq!(v.z0_ohm, Complex64::new(0.1, 1.0));
        s.apply("puz1", &tok("0.01, 0.1")).unwrap();
        let v = s.finish("source").unwrap();
        assert!((v.z1_ohm - Complex64::new(1.3225, 13.225)).norm() < 1e-9);
    }

    #[test]
    fn dss_transformer_windings_and_reactances() {
        let mut w = Vec::new();
        let mut x = XfSt::new();
        x.apply("windings", &tok("3"), &mut w).unwrap();
        x.end_edit();
        // OpenDSS keeps XHL and gives the new pairs 30 % unless XHT/XLT are edited.
        assert_eq!(x.xsc, vec![7.0, 30.0, 30.0]);
        x.apply("xht", &tok("40"), &mut w).unwrap();
        x.end_edit();
        assert_eq!(x.xsc, vec![7.0, 40.0, 30.0]);
        x.apply("xhl", &tok("0"), &mut w).unwrap();
        assert_eq!(w.len(), 1);
        x.apply("kva", &tok("500"), &mut w).unwrap();
        assert!(x.windings.iter().all(|w| w.kva == 500.0));
        x.apply("%loadloss", &tok("1"), &mut w).unwrap();
        assert_eq!((x.windings[0].r_pct, x.windings[1].r_pct), (0.5, 0.5));
        assert!(x.apply("wdg", &tok("4"), &mut w).is_err());
    }
}
