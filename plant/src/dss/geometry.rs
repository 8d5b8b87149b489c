//! Conductor data and line geometries: `WireData`, `LineGeometry`, `LineSpacing`, and
//! what a line takes from them (`geometry=`, `spacing=` with `wires=`). The impedances
//! themselves are computed by [`super::line_constants`] when the network is built.
//!
//! OpenDSS's side effects are kept: a wire given only `Rac` has `Rdc = Rac / 1.02` (and
//! the reverse), only a GMR has the radius `GMR / 0.7788` (and the reverse), the
//! capacitance radius defaults to the radius, GMR and radius units default to each
//! other; a geometry conductor's units are the last `units=` given (initially feet); a
//! spacing line is reduced to its phases when it has more conductors than phases.

use super::elements::{PropErr, MAX_PHASES};
use super::lex::{self, Token, Units};
use super::line_constants::{Cable, Conductor, Shield};

type PResult = Result<(), PropErr>;

fn f(t: &Token) -> Result<f64, PropErr> {
    lex::scalar(&t.value, t.grouped).map_err(PropErr::Bad)
}

fn units(t: &Token) -> Result<Units, PropErr> {
    Units::parse(&t.value).map_err(PropErr::Bad)
}

fn count(t: &Token, lo: usize, hi: usize) -> Result<usize, PropErr> {
    match lex::int(&t.value) {
        Ok(v) if v >= lo as i64 && v <= hi as i64 => Ok(v as usize),
        _ => Err(PropErr::Bad(format!(
            "must be an integer from {lo} to {hi}"
        ))),
    }
}

/// Property names of `WireData` (OpenDSS order).
pub(crate) const WIREDATA_PROPS: &[&str] = &[
    "rdc",
    "rac",
    "runits",
    "gmrac",
    "gmrunits",
    "radius",
    "radunits",
    "normamps",
    "emergamps",
    "diam",
    "seasons",
    "ratings",
    "capradius",
    "like",
];

/// Property names of `CNData` (OpenDSS order: the strands, the cable, the core).
pub(crate) const CNDATA_PROPS: &[&str] = &[
    "k",
    "diastrand",
    "gmrstrand",
    "rstrand",
    "epsr",
    "inslayer",
    "diains",
    "diacable",
    "rdc",
    "rac",
    "runits",
    "gmrac",
    "gmrunits",
    "radius",
    "radunits",
    "normamps",
    "emergamps",
    "diam",
    "seasons",
    "ratings",
    "capradius",
    "like",
];

/// Property names of `TSData` (OpenDSS order: the tape, the cable, the core).
pub(crate) const TSDATA_PROPS: &[&str] = &[
    "diashield",
    "tapelayer",
    "tapelap",
    "epsr",
    "inslayer",
    "diains",
    "diacable",
    "rdc",
    "rac",
    "runits",
    "gmrac",
    "gmrunits",
    "radius",
    "radunits",
    "normamps",
    "emergamps",
    "diam",
    "seasons",
    "ratings",
    "capradius",
    "like",
];

/// Property names of `LineGeometry` (OpenDSS order).
pub(crate) const GEOMETRY_PROPS: &[&str] = &[
    "nconds",
    "nphases",
    "cond",
    "wire",
    "x",
    "h",
    "units",
    "normamps",
    "emergamps",
    "reduce",
    "spacing",
    "wires",
    "cncable",
    "tscable",
    "cncables",
    "tscables",
    "seasons",
    "ratings",
    "linetype",
    "like",
];

/// Property names of `LineSpacing` (OpenDSS order).
pub(crate) const SPACING_PROPS: &[&str] = &["nconds", "nphases", "x", "h", "units", "like"];

/// What a conductor data object is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum WireKind {
    /// `WireData`.
    Bare,
    /// `CNData`: strands (count, diameter, GMR, resistance), as given.
    Concentric {
        k: i64,
        dia_strand: f64,
        gmr_strand: f64,
        r_strand: f64,
    },
    /// `TSData`: shield diameter, tape thickness, overlap %, as given.
    Tape {
        dia_shield: f64,
        tape_layer: f64,
        tape_lap: f64,
    },
}

/// A `WireData`, `CNData` or `TSData` as edited; negative values are "not given" as in
/// OpenDSS. A cable's lengths (strand and shield sizes, insulation, cable diameter) are in
/// the radius units, a strand's GMR in the GMR units, its resistance in the resistance
/// units, as OpenDSS takes them.
#[derive(Debug, Clone)]
pub(crate) struct WireSt {
    rdc: f64,
    rac: f64,
    r_units: Units,
    gmr: f64,
    gmr_units: Units,
    radius: f64,
    radius_units: Units,
    cap_radius: f64,
    kind: WireKind,
    eps_r: f64,
    ins_layer: f64,
    dia_ins: f64,
    dia_cable: f64,
}

/// A wire in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WireSi {
    gmr_m: f64,
    radius_m: f64,
    cap_radius_m: f64,
    rdc_ohm_per_m: f64,
    rac_ohm_per_m: f64,
    cable: Option<Cable>,
}

impl WireSt {
    pub fn new() -> Self {
        Self {
            rdc: -1.0,
            rac: -1.0,
            r_units: Units::None,
            gmr: -1.0,
            gmr_units: Units::None,
            radius: -1.0,
            radius_units: Units::None,
            cap_radius: -1.0,
            kind: WireKind::Bare,
            eps_r: 2.3,
            ins_layer: -1.0,
            dia_ins: -1.0,
            dia_cable: -1.0,
        }
    }

    /// A `CNData` with OpenDSS's defaults (2 strands, sizes not given).
    pub fn new_cn() -> Self {
        Self {
            kind: WireKind::Concentric {
                k: 2,
                dia_strand: -1.0,
                gmr_strand: -1.0,
                r_strand: -1.0,
            },
            ..Self::new()
        }
    }

    /// A `TSData` with OpenDSS's defaults (20 % tape overlap, sizes not given).
    pub fn new_ts() -> Self {
        Self {
            kind: WireKind::Tape {
                dia_shield: -1.0,
                tape_layer: -1.0,
                tape_lap: 20.0,
            },
            ..Self::new()
        }
    }

    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match (&mut self.kind, prop) {
            (WireKind::Concentric { k, .. }, "k") => {
                *k = lex::int(&t.value).map_err(PropErr::Bad)?;
                if *k < 2 {
                    return Err(PropErr::Bad("at least 2 strands".into()));
                }
                return Ok(());
            }
            (
                WireKind::Concentric {
                    dia_strand,
                    gmr_strand,
                    ..
                },
                "diastrand",
            ) => {
                *dia_strand = f(t)?;
                if *gmr_strand <= 0.0 {
                    *gmr_strand = 0.7788 * 0.5 * *dia_strand;
                }
                return Ok(());
            }
            (WireKind::Concentric { gmr_strand, .. }, "gmrstrand") => {
                *gmr_strand = f(t)?;
                return Ok(());
            }
            (WireKind::Concentric { r_strand, .. }, "rstrand") => {
                *r_strand = f(t)?;
                return Ok(());
            }
            (WireKind::Tape { dia_shield, .. }, "diashield") => {
                *dia_shield = f(t)?;
                return Ok(());
            }
            (WireKind::Tape { tape_layer, .. }, "tapelayer") => {
                *tape_layer = f(t)?;
                return Ok(());
            }
            (WireKind::Tape { tape_lap, .. }, "tapelap") => {
                *tape_lap = f(t)?;
                return Ok(());
            }
            (_, "epsr") => {
                self.eps_r = f(t)?;
                return Ok(());
            }
            (_, "inslayer") => {
                self.ins_layer = f(t)?;
                return Ok(());
            }
            (_, "diains") => {
                self.dia_ins = f(t)?;
                return Ok(());
            }
            (_, "diacable") => {
                self.dia_cable = f(t)?;
                return Ok(());
            }
            _ => {}
        }
        match prop {
            "rdc" => {
                self.rdc = f(t)?;
                if self.rac < 0.0 {
                    self.rac = 1.02 * self.rdc;
                }
            }
            "rac" => {
                self.rac = f(t)?;
                if self.rdc < 0.0 {
                    self.rdc = self.rac / 1.02;
                }
            }
            "runits" => self.r_units = units(t)?,
            "gmrac" => {
                self.gmr = f(t)?;
                if self.gmr <= 0.0 {
                    return Err(PropErr::Bad("GMR must be positive".into()));
                }
                if self.radius < 0.0 {
                    self.radius = self.gmr / 0.7788;
                }
            }
            "gmrunits" => {
                self.gmr_units = units(t)?;
                if self.radius_units == Units::None {
                    self.radius_units = self.gmr_units;
                }
            }
            "radius" | "diam" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("must be positive".into()));
                }
                self.radius = if prop == "diam" { v / 2.0 } else { v };
                if self.gmr < 0.0 {
                    self.gmr = 0.7788 * self.radius;
                }
                if self.cap_radius < 0.0 {
                    self.cap_radius = self.radius;
                }
            }
            "radunits" => {
                self.radius_units = units(t)?;
                if self.gmr_units == Units::None {
                    self.gmr_units = self.radius_units;
                }
            }
            "capradius" => {
                self.cap_radius = f(t)?;
                if self.cap_radius == 0.0 {
                    return Err(PropErr::Bad("must not be zero".into()));
                }
            }
            // Ratings: no effect on a power flow.
            _ => {}
        }
        Ok(())
    }

    /// The wire in SI units; an error when its resistance or size was never given.
    pub fn si(&self) -> Result<WireSi, String> {
        if self.rac < 0.0 || self.rdc < 0.0 {
            return Err("no resistance given (Rac or Rdc)".into());
        }
        if self.gmr <= 0.0 || self.radius <= 0.0 {
            return Err("no size given (GMRac, radius or diam)".into());
        }
        let per_m = self.r_units.metres();
        let cap = if self.cap_radius > 0.0 {
            self.cap_radius
        } else {
            self.radius
        };
        let len = self.radius_units.metres();
        let shield = match self.kind {
            WireKind::Bare => None,
            WireKind::Concentric {
                k,
                dia_strand,
                gmr_strand,
                r_strand,
            } => Some(Shield::Concentric {
                strands: u32::try_from(k).map_err(|_| "k must be positive")?,
                strand_dia_m: dia_strand * len,
                strand_gmr_m: gmr_strand * self.gmr_units.metres(),
                strand_r_ohm_per_m: r_strand / per_m,
                cable_dia_m: self.dia_cable * len,
            }),
            WireKind::Tape {
                dia_shield,
                tape_layer,
                tape_lap,
            } => Some(Shield::Tape {
                shield_dia_m: dia_shield * len,
                tape_layer_m: tape_layer * len,
                lap_pct: tape_lap,
            }),
        };
        Ok(WireSi {
            gmr_m: self.gmr * self.gmr_units.metres(),
            radius_m: self.radius * len,
            cap_radius_m: cap * len,
            rdc_ohm_per_m: self.rdc / per_m,
            rac_ohm_per_m: self.rac / per_m,
            cable: shield.map(|shield| Cable {
                shield,
                eps_r: self.eps_r,
                ins_layer_m: self.ins_layer * len,
                dia_ins_m: self.dia_ins * len,
            }),
        })
    }
}

/// Conductor positions (LineSpacing, or the positions of a LineGeometry).
#[derive(Debug, Clone)]
pub(crate) struct SpacingSt {
    nphases: usize,
    x: Vec<f64>,
    h: Vec<f64>,
    units: Vec<Units>,
}

impl SpacingSt {
    pub fn new() -> Self {
        Self {
            nphases: 3,
            x: vec![0.0; 3],
            h: vec![0.0; 3],
            units: vec![Units::Ft; 3],
        }
    }

    fn resize(&mut self, n: usize) {
        self.x = vec![0.0; n];
        self.h = vec![0.0; n];
        self.units = vec![Units::Ft; n];
    }

    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "nconds" => self.resize(count(t, 1, MAX_PHASES)?),
            "nphases" => self.nphases = count(t, 1, MAX_PHASES)?,
            "x" | "h" => {
                let v = lex::nums(&t.value).map_err(PropErr::Bad)?;
                let n = self.x.len();
                if v.len() > n {
                    return Err(PropErr::Bad(format!(
                        "{} values for {n} conductors",
                        v.len()
                    )));
                }
                let dst = if prop == "x" {
                    &mut self.x
                } else {
                    &mut self.h
                };
                dst[..v.len()].copy_from_slice(&v);
            }
            "units" => {
                let u = units(t)?;
                self.units.iter_mut().for_each(|x| *x = u);
            }
            _ => {}
        }
        Ok(())
    }

    /// Position of conductor `i` in metres.
    fn position_m(&self, i: usize) -> (f64, f64) {
        let k = self.units[i].metres();
        (self.x[i] * k, self.h[i] * k)
    }
}

/// A `LineGeometry` as edited: positions, wires and the reduction flag.
#[derive(Debug, Clone)]
pub(crate) struct GeometrySt {
    pos: SpacingSt,
    active: usize,
    last_unit: Units,
    wires: Vec<Option<WireSi>>,
    reduce: bool,
}

/// What a line takes from a geometry (or a spacing and its wires): conductors in SI, the
/// number of phases and whether the neutrals are reduced out.
#[derive(Debug, Clone)]
pub(crate) struct LineConductors {
    pub conds: Vec<Conductor>,
    pub nphases: usize,
    pub reduce: bool,
}

impl LineConductors {
    /// Phases of a line built on these conductors.
    pub fn line_phases(&self) -> usize {
        if self.reduce {
            self.nphases
        } else {
            self.conds.len()
        }
    }
}

fn conductors(pos: &SpacingSt, wires: &[Option<WireSi>]) -> Result<Vec<Conductor>, String> {
    (0..pos.x.len())
        .map(|i| {
            let w = wires
                .get(i)
                .copied()
                .flatten()
                .ok_or_else(|| format!("conductor {} has no wire", i + 1))?;
            let (x_m, y_m) = pos.position_m(i);
            Ok(Conductor {
                x_m,
                y_m,
                gmr_m: w.gmr_m,
                radius_m: w.radius_m,
                cap_radius_m: w.cap_radius_m,
                rdc_ohm_per_m: w.rdc_ohm_per_m,
                rac_ohm_per_m: w.rac_ohm_per_m,
                cable: w.cable,
            })
        })
        .collect()
}

impl GeometrySt {
    pub fn new() -> Self {
        Self {
            pos: SpacingSt::new(),
            active: 0,
            last_unit: Units::Ft,
            wires: vec![None; 3],
            reduce: false,
        }
    }

    /// Properties that need no other element (`wire`, `wires`, `spacing` are resolved by
    /// the reader and given through [`GeometrySt::set_wires`], [`GeometrySt::set_spacing`]).
    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        let n = self.pos.x.len();
        match prop {
            "nconds" => {
                let k = count(t, 1, MAX_PHASES)?;
                self.pos.resize(k);
                self.wires = vec![None; k];
                self.active = 0;
                self.last_unit = Units::Ft;
            }
            "nphases" => self.pos.nphases = count(t, 1, MAX_PHASES)?,
            "cond" => {
                self.active = count(t, 1, n)? - 1;
                self.pos.units[self.active] = self.last_unit;
            }
            "x" => self.pos.x[self.active] = f(t)?,
            "h" => self.pos.h[self.active] = f(t)?,
            "units" => {
                let u = units(t)?;
                self.pos.units[self.active] = u;
                self.last_unit = u;
            }
            "reduce" => self.reduce = lex::boolean(&t.value).map_err(PropErr::Bad)?,
            // Ratings and line type: no effect on a power flow.
            _ => {}
        }
        Ok(())
    }

    /// `wire=` (one wire, the active conductor) or `wires=` (all, from the first).
    pub fn set_wires(&mut self, wires: &[WireSi], all: bool) -> PResult {
        if all {
            if wires.len() > self.wires.len() {
                return Err(PropErr::Bad(format!(
                    "{} wires for {} conductors",
                    wires.len(),
                    self.wires.len()
                )));
            }
            for (i, w) in wires.iter().enumerate() {
                self.wires[i] = Some(*w);
            }
        } else if let Some(w) = wires.first() {
            self.wires[self.active] = Some(*w);
        }
        Ok(())
    }

    /// `spacing=`: positions, conductor and phase counts from a LineSpacing.
    pub fn set_spacing(&mut self, s: &SpacingSt) {
        let n = s.x.len();
        if n != self.wires.len() {
            self.wires.resize(n, None);
        }
        self.pos = s.clone();
    }

    /// The conductors for a line.
    pub fn line_conductors(&self) -> Result<LineConductors, String> {
        Ok(LineConductors {
            conds: conductors(&self.pos, &self.wires)?,
            nphases: self.pos.nphases,
            reduce: self.reduce,
        })
    }
}

/// The conductors of a spacing line (`spacing=` with `wires=`): reduced to the
/// spacing's phases when it has more conductors.
pub(crate) fn spacing_conductors(
    s: &SpacingSt,
    wires: &[WireSi],
) -> Result<LineConductors, String> {
    if wires.len() != s.x.len() {
        return Err(format!(
            "{} wires for a spacing of {} conductors",
            wires.len(),
            s.x.len()
        ));
    }
    let w: Vec<Option<WireSi>> = wires.iter().copied().map(Some).collect();
    Ok(LineConductors {
        conds: conductors(s, &w)?,
        nphases: s.nphases,
        reduce: s.x.len() > s.nphases,
    })
}

impl SpacingSt {
    /// Phases of a line on this spacing.
    pub fn nphases(&self) -> usize {
        self.nphases.min(self.x.len())
    }
}
