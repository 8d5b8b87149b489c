//! Inverter-based elements in their snapshot forms (PVSystem, Storage), the curves they
//! use (XYcurve) and load shapes (LoadShape).
//!
//! Both inverters enter the network as loads of negative power named `pvsystem.<name>` /
//! `storage.<name>`, like generators: model 1 constant P and Q within `[vminpu, vmaxpu]`
//! ([`LoadModel::GeneratorPq`]), model 2 constant impedance, and with `LimitCurrent=yes`
//! (PVSystem) the current-limited source [`LoadModel::LimitedCurrent`]. Their power is
//! OpenDSS 0.14.5's (DSS C-API), each rule checked against it with dss-python:
//!
//! - PVSystem panel power `irradiance * Pmpp * P-TCurve(temperature)`; inverter output
//!   `min(panel * EffCurve(panel / kVA), Pmpp * %Pmpp / 100)` while the inverter is on;
//!   it starts on and switches off when the panel power is below `%cutout` of kVA (the
//!   snapshot never reaches `%cutin`, which only turns an inverter back on).
//! - Storage output by state: discharging `kWrated * min(%discharge, %kWrated) / 100`,
//!   charging `-kWrated * %charge / 100`, idling `-kWrated * %IdlingkW / 100`. `kW=`
//!   sets the state (positive: discharging, negative: charging) and the percentage; a
//!   state that the stored energy does not allow (discharging at or below `%reserve`,
//!   charging when full) is idling, as OpenDSS decides when the state is set.
//! - Reactive power: `kvar=` or `pf=` (the last given), `kvar = kW * sqrt(1/pf^2 - 1)`
//!   with the sign of pf, limited to `kvarMax` when positive and `kvarMaxAbs` when
//!   negative; none below `%PminNoVars` (of Pmpp / kWrated); none while a PVSystem's
//!   inverter is off if `VarFollowInverter=yes`.
//! - kVA limit: reactive power first (default: kW backs off to `sqrt(kVA^2 - kvar^2)`),
//!   `WattPriority=yes` (kvar backs off; kW at most kVA), `PFPriority=yes` (both scale,
//!   pf kept).

use super::elements::{PResult, PropErr, MAX_PHASES};
use super::lex::{self, BusSpec, Token};
use crate::network::{Connection, Load, LoadModel, LoadShape, LoadShapeRefs};

fn f(t: &Token) -> Result<f64, PropErr> {
    lex::scalar(&t.value, t.grouped).map_err(PropErr::Bad)
}

fn flag(t: &Token) -> Result<bool, PropErr> {
    lex::boolean(&t.value).map_err(PropErr::Bad)
}

fn pf_value(t: &Token) -> Result<f64, PropErr> {
    let v = f(t)?;
    if v == 0.0 || v.abs() > 1.0 {
        return Err(PropErr::Bad(
            "a power factor must be in [-1, 1], non-zero".into(),
        ));
    }
    Ok(v)
}

/// Conductors of a shunt element's terminal: phases and neutral for wye, the phases
/// for delta (2 for a 1-phase delta element).
fn nconds(conn: Connection, phases: usize) -> usize {
    match (conn, phases) {
        (Connection::Wye, n) => n + 1,
        (Connection::Delta, 1) => 2,
        (Connection::Delta, n) => n,
    }
}

/// Properties that have no effect on a snapshot solution; a non-default value of one in
/// `refused` is an error instead.
fn check_harmless(prop: &str, t: &Token, what: &str) -> PResult {
    let v = t.value.trim().to_ascii_lowercase();
    let refused = match prop {
        "balanced" => lex::boolean(&v).unwrap_or(true),
        "usermodel" | "dynadll" | "dynamiceq" => !v.is_empty(),
        "controlmode" => !v.starts_with("gfl"),
        "model" => !matches!(v.as_str(), "1" | "2"),
        "dispmode" => !v.starts_with("def"),
        "%cutin" | "%cutout" | "%pminkvarmax" => lex::num(&v).map(|x| x != 0.0).unwrap_or(true),
        _ => false,
    };
    if refused {
        return Err(PropErr::Unsupported(format!("{what} `{prop}={v}`")));
    }
    Ok(())
}

/// An `XYcurve`: piecewise-linear `y(x)`, extrapolated from its end segments.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct XyCurveSt {
    npts: usize,
    x: Vec<f64>,
    y: Vec<f64>,
}

/// `XYcurve` properties in OpenDSS order.
pub(crate) const XYCURVE_PROPS: &[&str] = &[
    "npts", "points", "yarray", "xarray", "csvfile", "sngfile", "dblfile", "x", "y", "xshift",
    "yshift", "xscale", "yscale", "like",
];

impl XyCurveSt {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        let nums = |t: &Token| lex::nums(&t.value).map_err(PropErr::Bad);
        match prop {
            "npts" => {
                self.npts = lex::int(&t.value)
                    .ok()
                    .filter(|&n| (0..=10_000_000).contains(&n))
                    .ok_or_else(|| PropErr::Bad("npts must be 0 to 1e7".into()))?
                    as usize
            }
            "points" => {
                let v = nums(t)?;
                self.x = v.iter().step_by(2).copied().collect();
                self.y = v.iter().skip(1).step_by(2).copied().collect();
            }
            "xarray" => self.x = nums(t)?,
            "yarray" => self.y = nums(t)?,
            "xshift" | "yshift" if f(t)? != 0.0 => {
                return Err(PropErr::Unsupported(format!(
                    "XYcurve `{prop}` other than 0"
                )))
            }
            "xscale" | "yscale" if f(t)? != 1.0 => {
                return Err(PropErr::Unsupported(format!(
                    "XYcurve `{prop}` other than 1"
                )))
            }
            "csvfile" | "sngfile" | "dblfile" => {
                return Err(PropErr::Unsupported(format!("XYcurve `{prop}`")))
            }
            _ => {}
        }
        Ok(())
    }

    /// The curve's points, checked: `(x, y)` with `npts` of them (all given if 0).
    pub fn points(&self) -> Result<(Vec<f64>, Vec<f64>), String> {
        let n = if self.npts > 0 {
            self.npts
        } else {
            self.x.len().min(self.y.len())
        };
        if n == 0 || self.x.len() < n || self.y.len() < n {
            return Err(format!(
                "the curve needs {n} x and y values; {} and {} given",
                self.x.len(),
                self.y.len()
            ));
        }
        let x = self.x[..n].to_vec();
        if x.windows(2).any(|w| w[1] <= w[0]) {
            return Err("x values must increase".into());
        }
        Ok((x, self.y[..n].to_vec()))
    }
}

/// OpenDSS's `GetYValue`: linear interpolation, and extrapolation from the first or last
/// segment outside the points; one point is a constant.
pub(crate) fn curve_y(x: &[f64], y: &[f64], at: f64) -> f64 {
    let n = x.len();
    if n == 1 {
        return y[0];
    }
    let k = match x.iter().position(|&xi| xi > at) {
        Some(0) => 1,
        Some(k) => k,
        None => n - 1,
    };
    y[k - 1] + (at - x[k - 1]) * (y[k] - y[k - 1]) / (x[k] - x[k - 1])
}

/// A curve a PVSystem refers to (looked up when the property is read, as OpenDSS does).
pub(crate) type Curve = Option<(Vec<f64>, Vec<f64>)>;

/// The reactive-power settings shared by PVSystem and Storage.
#[derive(Debug, Clone)]
struct VarSettings {
    pf: f64,
    /// kvar requested; used when `pf_given` is false.
    kvar: f64,
    pf_given: bool,
    kva: f64,
    kva_given: bool,
    kvar_max: f64,
    kvar_max_given: bool,
    kvar_max_abs: f64,
    kvar_max_abs_given: bool,
    watt_priority: bool,
    pf_priority: bool,
    pmin_novars_pct: f64,
    var_follow_inverter: bool,
}

impl VarSettings {
    fn new(kva: f64) -> Self {
        Self {
            pf: 1.0,
            kvar: 0.0,
            pf_given: true,
            kva,
            kva_given: false,
            kvar_max: kva,
            kvar_max_given: false,
            kvar_max_abs: kva,
            kvar_max_abs_given: false,
            watt_priority: false,
            pf_priority: false,
            pmin_novars_pct: 0.0,
            var_follow_inverter: false,
        }
    }

    /// Sets the rating; the kvar limits follow it unless given.
    fn set_kva(&mut self, kva: f64) {
        self.kva = kva;
        if !self.kvar_max_given {
            self.kvar_max = kva;
        }
        if !self.kvar_max_abs_given {
            self.kvar_max_abs = kva;
        }
    }

    /// Applies one of the shared properties; false if `prop` is not one of them.
    fn apply(&mut self, prop: &str, t: &Token) -> Result<bool, PropErr> {
        match prop {
            "pf" => {
                self.pf = pf_value(t)?;
                self.pf_given = true;
            }
            "kvar" => {
                self.kvar = f(t)?;
                self.pf_given = false;
            }
            "kva" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("kVA must be positive".into()));
                }
                self.kva_given = true;
                self.set_kva(v);
            }
            "kvarmax" | "kvarlimit" => {
                self.kvar_max = f(t)?.abs();
                self.kvar_max_given = true;
                if !self.kvar_max_abs_given {
                    self.kvar_max_abs = self.kvar_max;
                }
            }
            "kvarmaxabs" => {
                self.kvar_max_abs = f(t)?.abs();
                self.kvar_max_abs_given = true;
            }
            "wattpriority" => self.watt_priority = flag(t)?,
            "pfpriority" => self.pf_priority = flag(t)?,
            "%pminnovars" => self.pmin_novars_pct = f(t)?,
            "varfollowinverter" => self.var_follow_inverter = flag(t)?,
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The inverter's output, kW and kvar (delivered), for active power `kw` (signed:
    /// negative while charging), the inverter on or off, and `p_ref_kw` the base of
    /// `%PminNoVars`.
    fn output(&self, kw: f64, inverter_on: bool, p_ref_kw: f64) -> (f64, f64) {
        let mut p = kw;
        let mut q = if self.pf_given {
            if self.pf == 1.0 {
                0.0
            } else {
                p * (1.0 / (self.pf * self.pf) - 1.0).sqrt() * self.pf.signum()
            }
        } else {
            self.kvar
        };
        q = self.limit_q(q);
        if self.pmin_novars_pct > 0.0 && p.abs() < self.pmin_novars_pct / 100.0 * p_ref_kw {
            q = 0.0;
        }
        if !inverter_on && self.var_follow_inverter {
            q = 0.0;
        }
        let s = self.kva;
        if p.hypot(q) > s {
            if self.pf_priority && self.pf_given {
                let pf = self.pf.abs();
                p = s * pf * p.signum();
                q = s * (1.0 - pf * pf).sqrt() * q.signum();
            } else if self.watt_priority {
                if p.abs() > s {
                    p = s * p.signum();
                    q = 0.0;
                } else {
                    q = (s * s - p * p).sqrt() * q.signum();
                }
            } else if q.abs() > s {
                q = s * q.signum();
                p = 0.0;
            } else {
                p = (s * s - q * q).sqrt() * p.signum();
            }
        }
        (p, q)
    }

    fn limit_q(&self, q: f64) -> f64 {
        if q > self.kvar_max {
            self.kvar_max
        } else if q < -self.kvar_max_abs {
            -self.kvar_max_abs
        } else {
            q
        }
    }
}

/// The parts of a PVSystem or Storage that make it a network load.
#[derive(Debug, Clone)]
struct Common {
    bus1: Option<BusSpec>,
    phases: usize,
    conn: Connection,
    kv: f64,
    model: u8,
    limit_current: bool,
    vminpu: f64,
    vmaxpu: f64,
    enabled: bool,
    shapes: LoadShapeRefs,
}

impl Common {
    fn new() -> Self {
        Self {
            bus1: None,
            phases: 3,
            conn: Connection::Wye,
            kv: 12.47,
            model: 1,
            limit_current: false,
            vminpu: 0.9,
            vmaxpu: 1.1,
            enabled: true,
            shapes: LoadShapeRefs::default(),
        }
    }

    fn apply(&mut self, prop: &str, t: &Token, what: &str) -> Result<bool, PropErr> {
        match prop {
            "phases" => {
                self.phases = lex::int(&t.value)
                    .ok()
                    .filter(|&n| n >= 1 && n <= MAX_PHASES as i64)
                    .ok_or_else(|| PropErr::Bad(format!("phases must be 1 to {MAX_PHASES}")))?
                    as usize
            }
            "bus1" => self.bus1 = Some(lex::bus(&t.value).map_err(PropErr::Bus)?),
            "kv" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("must be positive".into()));
                }
                self.kv = v;
            }
            "conn" => {
                let v = t.value.trim().to_ascii_lowercase();
                self.conn = match v.as_bytes() {
                    [b'y' | b'w', ..] | [b'l', b'n', ..] => Connection::Wye,
                    [b'd', ..] | [b'l', b'l', ..] => Connection::Delta,
                    _ => return Err(PropErr::Bad("expected wye or delta".into())),
                }
            }
            "model" => {
                check_harmless(prop, t, what)?;
                self.model = if t.value.trim() == "2" { 2 } else { 1 };
            }
            "limitcurrent" => self.limit_current = flag(t)?,
            "vminpu" => self.vminpu = f(t)?,
            "vmaxpu" => self.vmaxpu = f(t)?,
            "enabled" => self.enabled = flag(t)?,
            _ => return Ok(false),
        }
        Ok(true)
    }

    /// The network load delivering `kw` and `kvar`, named `prefix.name`.
    fn load(
        &self,
        prefix: &str,
        name: &str,
        kw: f64,
        kvar: f64,
        limited: bool,
        warns: &mut Vec<String>,
    ) -> Result<Load, String> {
        let b = self.bus1.as_ref().ok_or("bus1 is required")?;
        let (t, extra) = b.terminal(nconds(self.conn, self.phases), self.phases);
        if extra {
            warns.push("more nodes than conductors in bus1; extra nodes ignored".into());
        }
        if !(kw.is_finite() && kvar.is_finite()) {
            return Err("kW/kvar are not finite".into());
        }
        Ok(Load {
            name: format!("{prefix}.{name}"),
            phases: self.phases,
            bus1: t,
            conn: self.conn,
            kv: self.kv,
            p_w: -kw * 1e3,
            q_var: -kvar * 1e3,
            model: match (self.model, limited) {
                (2, _) => LoadModel::ConstantZ,
                (_, true) => LoadModel::LimitedCurrent { flip_q: false },
                _ => LoadModel::GeneratorPq,
            },
            vminpu: self.vminpu,
            vmaxpu: self.vmaxpu,
            vlowpu: 0.0,
            enabled: self.enabled,
        })
    }
}

/// `PVSystem` properties in OpenDSS 0.14.5 order (`kvarlimit`, the older name of
/// `kvarMax`, last).
pub(crate) const PVSYSTEM_PROPS: &[&str] = &[
    "phases",
    "bus1",
    "kv",
    "irradiance",
    "pmpp",
    "%pmpp",
    "temperature",
    "pf",
    "conn",
    "kvar",
    "kva",
    "%cutin",
    "%cutout",
    "effcurve",
    "p-tcurve",
    "%r",
    "%x",
    "model",
    "vminpu",
    "vmaxpu",
    "balanced",
    "limitcurrent",
    "yearly",
    "daily",
    "duty",
    "tyearly",
    "tdaily",
    "tduty",
    "class",
    "usermodel",
    "userdata",
    "debugtrace",
    "varfollowinverter",
    "dutystart",
    "wattpriority",
    "pfpriority",
    "%pminnovars",
    "%pminkvarmax",
    "kvarmax",
    "kvarmaxabs",
    "kvdc",
    "kp",
    "pitol",
    "safevoltage",
    "safemode",
    "dynamiceq",
    "dynout",
    "controlmode",
    "amplimit",
    "amplimitgain",
    "spectrum",
    "basefreq",
    "enabled",
    "like",
    "kvarlimit",
];

/// A PVSystem.
#[derive(Debug, Clone)]
pub(crate) struct PvSt {
    c: Common,
    vars: VarSettings,
    irradiance: f64,
    pmpp: f64,
    pu_pmpp: f64,
    temperature: f64,
    cutout_pct: f64,
    eff: Curve,
    p_t: Curve,
}

impl PvSt {
    pub fn new() -> Self {
        Self {
            c: Common::new(),
            vars: VarSettings::new(500.0),
            irradiance: 1.0,
            pmpp: 500.0,
            pu_pmpp: 1.0,
            temperature: 25.0,
            cutout_pct: 20.0,
            eff: None,
            p_t: None,
        }
    }

    pub fn set_enabled(&mut self, on: bool) {
        self.c.enabled = on;
    }

    pub fn shapes_mut(&mut self) -> &mut LoadShapeRefs {
        &mut self.c.shapes
    }

    pub fn shapes(&self) -> &LoadShapeRefs {
        &self.c.shapes
    }

    /// `EffCurve=` (`eff`) or `P-TCurve=`, already looked up.
    pub fn set_curve(&mut self, eff: bool, curve: Curve) {
        if eff {
            self.eff = curve;
        } else {
            self.p_t = curve;
        }
    }

    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        if self.c.apply(prop, t, "PVSystem")? || self.vars.apply(prop, t)? {
            return Ok(());
        }
        match prop {
            "irradiance" => self.irradiance = f(t)?,
            "pmpp" => self.pmpp = f(t)?,
            "%pmpp" => self.pu_pmpp = f(t)? / 100.0,
            "temperature" => self.temperature = f(t)?,
            "%cutin" => {
                f(t)?;
            }
            "%cutout" => self.cutout_pct = f(t)?,
            "balanced" | "usermodel" | "dynamiceq" | "controlmode" | "%pminkvarmax" => {
                check_harmless(prop, t, "PVSystem")?
            }
            // Shapes (no effect on a snapshot), Thevenin data (dynamics), DC side and
            // controller gains (dynamics), spectrum, registers.
            _ => {}
        }
        Ok(())
    }

    /// Panel power, inverter output and the inverter's state: (kW, kvar, on).
    pub fn output(&self) -> (f64, f64, bool) {
        let tf = self
            .p_t
            .as_ref()
            .map_or(1.0, |(x, y)| curve_y(x, y, self.temperature));
        let panel = self.irradiance * self.pmpp * tf;
        let on = panel >= self.cutout_pct * self.vars.kva / 100.0;
        let kw = if on {
            let eff = self
                .eff
                .as_ref()
                .map_or(1.0, |(x, y)| curve_y(x, y, panel / self.vars.kva));
            (panel * eff).min(self.pmpp * self.pu_pmpp)
        } else {
            0.0
        };
        let (p, q) = self.vars.output(kw, on, self.pmpp);
        (p, q, on)
    }

    pub fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Load, String> {
        let (kw, kvar, on) = self.output();
        if !on {
            warns.push(format!(
                "inverter off: panel power below %cutout ({} % of kVA)",
                self.cutout_pct
            ));
        }
        self.c
            .load("pvsystem", name, kw, kvar, self.c.limit_current, warns)
    }
}

/// `Storage` properties in OpenDSS 0.14.5 order.
pub(crate) const STORAGE_PROPS: &[&str] = &[
    "phases",
    "bus1",
    "kv",
    "conn",
    "kw",
    "kvar",
    "pf",
    "kva",
    "%cutin",
    "%cutout",
    "effcurve",
    "varfollowinverter",
    "kvarmax",
    "kvarmaxabs",
    "wattpriority",
    "pfpriority",
    "%pminnovars",
    "%pminkvarmax",
    "kwrated",
    "%kwrated",
    "kwhrated",
    "kwhstored",
    "%stored",
    "%reserve",
    "state",
    "%discharge",
    "%charge",
    "%effcharge",
    "%effdischarge",
    "%idlingkw",
    "%idlingkvar",
    "%r",
    "%x",
    "model",
    "vminpu",
    "vmaxpu",
    "balanced",
    "limitcurrent",
    "yearly",
    "daily",
    "duty",
    "dispmode",
    "dischargetrigger",
    "chargetrigger",
    "timechargetrig",
    "class",
    "dynadll",
    "dynadata",
    "usermodel",
    "userdata",
    "debugtrace",
    "kvdc",
    "kp",
    "pitol",
    "safevoltage",
    "safemode",
    "dynamiceq",
    "dynout",
    "controlmode",
    "amplimit",
    "amplimitgain",
    "spectrum",
    "basefreq",
    "enabled",
    "like",
    "kvarlimit",
];

/// What a storage element does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StorageState {
    Idling,
    Charging,
    Discharging,
}

/// A Storage element.
#[derive(Debug, Clone)]
pub(crate) struct StorageSt {
    c: Common,
    vars: VarSettings,
    kw_rated: f64,
    pct_kw_rated: f64,
    kwh_rated: f64,
    stored_pct: f64,
    reserve_pct: f64,
    state: StorageState,
    discharge_pct: f64,
    charge_pct: f64,
    idling_pct: f64,
}

impl StorageSt {
    pub fn new() -> Self {
        Self {
            c: Common::new(),
            vars: VarSettings::new(25.0),
            kw_rated: 25.0,
            pct_kw_rated: 100.0,
            kwh_rated: 50.0,
            stored_pct: 100.0,
            reserve_pct: 20.0,
            state: StorageState::Idling,
            discharge_pct: 100.0,
            charge_pct: 100.0,
            idling_pct: 1.0,
        }
    }

    pub fn set_enabled(&mut self, on: bool) {
        self.c.enabled = on;
    }

    pub fn shapes_mut(&mut self) -> &mut LoadShapeRefs {
        &mut self.c.shapes
    }

    pub fn shapes(&self) -> &LoadShapeRefs {
        &self.c.shapes
    }

    /// OpenDSS's check when a state is set: no discharging at or below the reserve, no
    /// charging when full.
    fn set_state(&mut self, s: StorageState) {
        self.state = match s {
            StorageState::Discharging if self.stored_pct <= self.reserve_pct => {
                StorageState::Idling
            }
            StorageState::Charging if self.stored_pct >= 100.0 => StorageState::Idling,
            s => s,
        };
    }

    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        if self.c.apply(prop, t, "Storage")? || self.vars.apply(prop, t)? {
            return Ok(());
        }
        let pct = |t: &Token| -> Result<f64, PropErr> {
            let v = f(t)?;
            if v < 0.0 {
                return Err(PropErr::Bad("a percentage must not be negative".into()));
            }
            Ok(v)
        };
        match prop {
            "kw" => {
                let kw = f(t)?;
                if self.kw_rated > 0.0 && kw > 0.0 {
                    self.discharge_pct = kw / self.kw_rated * 100.0;
                    self.set_state(StorageState::Discharging);
                } else if self.kw_rated > 0.0 && kw < 0.0 {
                    self.charge_pct = -kw / self.kw_rated * 100.0;
                    self.set_state(StorageState::Charging);
                } else {
                    self.set_state(StorageState::Idling);
                }
            }
            "kwrated" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("kWrated must be positive".into()));
                }
                self.kw_rated = v;
                if !self.vars.kva_given {
                    self.vars.kva = v;
                }
            }
            "%kwrated" => self.pct_kw_rated = pct(t)?,
            "kwhrated" => {
                let v = f(t)?;
                if v <= 0.0 {
                    return Err(PropErr::Bad("kWhrated must be positive".into()));
                }
                self.kwh_rated = v;
                self.stored_pct = 100.0;
            }
            "kwhstored" => self.stored_pct = f(t)? / self.kwh_rated * 100.0,
            "%stored" => self.stored_pct = pct(t)?,
            "%reserve" => self.reserve_pct = pct(t)?,
            "state" => {
                let v = t.value.trim().to_ascii_lowercase();
                let s = match v.as_bytes() {
                    [b'c', ..] => StorageState::Charging,
                    [b'd', ..] => StorageState::Discharging,
                    [b'i', ..] => StorageState::Idling,
                    _ => {
                        return Err(PropErr::Bad(
                            "expected charging, discharging or idling".into(),
                        ))
                    }
                };
                self.set_state(s);
            }
            "%discharge" => self.discharge_pct = pct(t)?,
            "%charge" => self.charge_pct = pct(t)?,
            "%idlingkw" => self.idling_pct = pct(t)?,
            "%effcharge" | "%effdischarge" | "%idlingkvar" => {
                f(t)?;
            }
            "effcurve" if !t.value.trim().is_empty() => {
                return Err(PropErr::Unsupported("Storage `effcurve`".into()))
            }
            "balanced" | "usermodel" | "dynadll" | "dynamiceq" | "controlmode" | "dispmode"
            | "%cutin" | "%cutout" | "%pminkvarmax" => check_harmless(prop, t, "Storage")?,
            _ => {}
        }
        Ok(())
    }

    /// Output (kW, kvar), delivered.
    pub fn output(&self) -> (f64, f64) {
        let r = self.kw_rated;
        let kw = match self.state {
            StorageState::Discharging => {
                r * self.discharge_pct.min(self.pct_kw_rated).min(100.0) / 100.0
            }
            StorageState::Charging => {
                -r * self.charge_pct.min(self.pct_kw_rated).min(100.0) / 100.0
            }
            StorageState::Idling => -r * self.idling_pct / 100.0,
        };
        self.vars.output(kw, true, r)
    }

    pub fn finish(&self, name: &str, warns: &mut Vec<String>) -> Result<Load, String> {
        let (kw, kvar) = self.output();
        if self.c.limit_current {
            warns.push(
                "LimitCurrent=yes has no effect on a Storage snapshot in OpenDSS 0.14.5; ignored"
                    .into(),
            );
        }
        self.c.load("storage", name, kw, kvar, false, warns)
    }
}

/// `LoadShape` properties in OpenDSS order.
pub(crate) const LOADSHAPE_PROPS: &[&str] = &[
    "npts",
    "interval",
    "mult",
    "hour",
    "mean",
    "stddev",
    "csvfile",
    "sngfile",
    "dblfile",
    "action",
    "qmult",
    "useactual",
    "pmax",
    "qmax",
    "sinterval",
    "minterval",
    "pbase",
    "qbase",
    "pmult",
    "pqcsvfile",
    "memorymapping",
    "interpolation",
    "like",
];

/// A load shape being read. The values of `mult`, `qmult` and `hour` come from the reader
/// (they may be files).
#[derive(Debug, Clone)]
pub(crate) struct ShapeSt {
    npts: Option<usize>,
    interval_h: f64,
    pub hours: Vec<f64>,
    pub p: Vec<f64>,
    pub q: Option<Vec<f64>>,
    use_actual: bool,
    pmax: Option<f64>,
    qmax: Option<f64>,
}

impl ShapeSt {
    pub fn new() -> Self {
        Self {
            npts: None,
            interval_h: 1.0,
            hours: Vec::new(),
            p: Vec::new(),
            q: None,
            use_actual: false,
            pmax: None,
            qmax: None,
        }
    }

    /// Properties other than the arrays (which the reader sets).
    pub fn apply(&mut self, prop: &str, t: &Token) -> PResult {
        match prop {
            "npts" => {
                self.npts = Some(
                    lex::int(&t.value)
                        .ok()
                        .filter(|&n| (0..=100_000_000).contains(&n))
                        .ok_or_else(|| PropErr::Bad("npts must be 0 to 1e8".into()))?
                        as usize,
                )
            }
            "interval" => self.interval_h = f(t)?,
            "sinterval" => self.interval_h = f(t)? / 3600.0,
            "minterval" => self.interval_h = f(t)? / 60.0,
            "useactual" => self.use_actual = flag(t)?,
            "pmax" => self.pmax = Some(f(t)?),
            "qmax" => self.qmax = Some(f(t)?),
            "action" => {
                let v = t.value.trim().to_ascii_lowercase();
                if v.starts_with('n') {
                    self.normalize();
                }
            }
            "interpolation" if !t.value.trim().to_ascii_lowercase().starts_with("avg") => {
                return Err(PropErr::Unsupported(format!(
                    "LoadShape `interpolation={}`",
                    t.value.trim()
                )))
            }
            "pbase" | "qbase" if f(t)? != 0.0 => {
                return Err(PropErr::Unsupported(format!("LoadShape `{prop}`")))
            }
            _ => {}
        }
        Ok(())
    }

    /// `Action=Normalize`: divides P (and Q) by their largest magnitude; `UseActual`
    /// is then off, as in OpenDSS.
    fn normalize(&mut self) {
        fn norm(v: &mut [f64]) {
            let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let m = if m == 0.0 { 1.0 } else { m };
            v.iter_mut().for_each(|x| *x /= m);
        }
        norm(&mut self.p);
        if let Some(q) = &mut self.q {
            norm(q);
        }
        self.use_actual = false;
    }

    /// The points the shape has: `npts` if given (the arrays cut to it), else the
    /// length of `mult`.
    fn n(&self) -> usize {
        self.npts.unwrap_or(self.p.len()).min(self.p.len())
    }

    /// True with `UseActual=yes` and points to take a peak from.
    pub fn use_actual(&self) -> bool {
        self.use_actual && self.n() > 0
    }

    /// The network's shape. Warns when fewer values than `npts` were given.
    pub fn finish(&self, name: &str, warns: &mut Vec<String>) -> LoadShape {
        let n = self.n();
        if let Some(np) = self.npts {
            if np > self.p.len() {
                warns.push(format!(
                    "npts={np} but {} values of mult; the shape has {}",
                    self.p.len(),
                    self.p.len()
                ));
            }
        }
        let interval = (self.interval_h > 0.0).then_some(self.interval_h);
        let cut = |v: &Vec<f64>| v[..n.min(v.len())].to_vec();
        LoadShape {
            name: name.to_string(),
            interval_h: interval,
            hours: if interval.is_none() {
                cut(&self.hours)
            } else {
                Vec::new()
            },
            p_mult: cut(&self.p),
            q_mult: self.q.as_ref().map(cut),
            use_actual: self.use_actual,
        }
    }

    /// OpenDSS's `MaxP`, `MaxQ` (see [`LoadShape::max_p_and_q`]), or `Pmax`/`Qmax` given.
    pub fn max_p_and_q(&self, name: &str) -> (f64, f64) {
        let (p, q) = self.finish(name, &mut Vec::new()).max_p_and_q();
        (self.pmax.unwrap_or(p), self.qmax.unwrap_or(q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Properties set, in order.
    type Props = &'static [(&'static str, &'static str)];

    /// The PVSystem rules against OpenDSS 0.14.5 (dss-python 0.15.7), each case solved
    /// there on a stiff source (1e6 MVA, so the element sees 1.0 pu) and read off as the
    /// element's total power, printed to 4 decimals: the figures below are those prints.
    /// EffCurve `[.1 .2 .4 1] -> [.86 .9 .93 .97]`, P-TCurve `[0 25 75 100] -> [1.2 1 .8 .6]`.
    #[test]
    fn pvsystem_output_is_opendss_s() {
        let eff = Some((vec![0.1, 0.2, 0.4, 1.0], vec![0.86, 0.9, 0.93, 0.97]));
        let pt = Some((vec![0.0, 25.0, 75.0, 100.0], vec![1.2, 1.0, 0.8, 0.6]));
        let cases: &[(Props, bool, bool, f64, f64)] = &[
            (&[], false, false, 500.0, 0.0),
            (
                &[("pmpp", "100"), ("kva", "120"), ("irradiance", "0.5")],
                true,
                false,
                46.5556,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "120"),
                    ("irradiance", "0.9"),
                    ("temperature", "50"),
                ],
                true,
                true,
                76.8150,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "120"),
                    ("irradiance", "0.06"),
                    ("%cutout", "1"),
                ],
                true,
                false,
                5.04,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "120"),
                    ("irradiance", "0.9"),
                    ("temperature", "110"),
                ],
                false,
                true,
                46.8,
                0.0,
            ),
            (
                &[("pmpp", "100"), ("kva", "120"), ("irradiance", "0.1")],
                false,
                false,
                0.0,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "120"),
                    ("irradiance", "0.1"),
                    ("kvar", "30"),
                ],
                false,
                false,
                0.0,
                30.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "120"),
                    ("irradiance", "0.1"),
                    ("kvar", "30"),
                    ("varfollowinverter", "yes"),
                ],
                false,
                false,
                0.0,
                0.0,
            ),
            (
                &[("pmpp", "100"), ("kva", "120"), ("%pmpp", "60")],
                false,
                false,
                60.0,
                0.0,
            ),
            (&[("pmpp", "100"), ("kva", "90")], false, false, 90.0, 0.0),
            (
                &[("pmpp", "100"), ("kva", "110"), ("kvar", "60")],
                false,
                false,
                92.1954,
                60.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("kvar", "60"),
                    ("wattpriority", "yes"),
                ],
                false,
                false,
                100.0,
                45.8258,
            ),
            (
                &[("pmpp", "100"), ("kva", "110"), ("pf", "0.9")],
                false,
                false,
                98.7640,
                48.4322,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("pf", "0.9"),
                    ("pfpriority", "yes"),
                ],
                false,
                false,
                99.0,
                47.9479,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("pf", "-0.9"),
                    ("kvarmax", "20"),
                    ("kvarmaxabs", "30"),
                ],
                false,
                false,
                100.0,
                -30.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("kvar", "-50"),
                    ("kvarmax", "20"),
                ],
                false,
                false,
                100.0,
                -20.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("kvar", "50"),
                    ("kvarmax", "20"),
                ],
                false,
                false,
                100.0,
                20.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "90"),
                    ("kvar", "-50"),
                    ("kvarmaxabs", "30"),
                    ("wattpriority", "yes"),
                ],
                false,
                false,
                90.0,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("irradiance", "0.3"),
                    ("kvar", "50"),
                    ("%pminnovars", "40"),
                ],
                false,
                false,
                30.0,
                0.0,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("kvar", "20"),
                    ("pf", "0.95"),
                ],
                false,
                false,
                100.0,
                32.8684,
            ),
            (
                &[
                    ("pmpp", "100"),
                    ("kva", "110"),
                    ("pf", "0.95"),
                    ("kvar", "20"),
                ],
                false,
                false,
                100.0,
                20.0,
            ),
        ];
        for (props, with_eff, with_pt, p_want, q_want) in cases {
            let mut s = PvSt::new();
            for (k, v) in props.iter() {
                s.apply(k, &Token::positional(v)).unwrap();
            }
            if *with_eff {
                s.set_curve(true, eff.clone());
            }
            if *with_pt {
                s.set_curve(false, pt.clone());
            }
            let (p, q, _) = s.output();
            // OpenDSS's figures are printed to 4 decimals: 5e-5 kW is their rounding.
            assert!(
                (p - p_want).abs() < 5e-5 && (q - q_want).abs() < 5e-5,
                "{props:?}: {p} {q}"
            );
        }
    }

    /// Storage rules against OpenDSS 0.14.5, as above.
    #[test]
    fn storage_output_is_opendss_s() {
        let base = [("kwrated", "100"), ("kva", "120")];
        let cases: &[(Props, f64, f64)] = &[
            (&[("state", "discharging")], 100.0, 0.0),
            (&[("kw", "50")], 50.0, 0.0),
            (&[("kw", "-50")], -1.0, 0.0),
            (&[("state", "charging")], -1.0, 0.0),
            (&[("%stored", "50"), ("state", "charging")], -100.0, 0.0),
            (&[("%stored", "50"), ("kw", "-50")], -50.0, 0.0),
            (
                &[("%stored", "50"), ("state", "charging"), ("pf", "0.9")],
                -100.0,
                -48.4322,
            ),
            (
                &[("%stored", "50"), ("state", "charging"), ("kvar", "-90")],
                -79.3725,
                -90.0,
            ),
            (&[("%stored", "50"), ("kw", "-150")], -100.0, 0.0),
            (&[("state", "discharging"), ("%discharge", "40")], 40.0, 0.0),
            (&[("state", "discharging"), ("pf", "0.9")], 100.0, 48.4322),
            (&[("state", "discharging"), ("kvar", "80")], 89.4427, 80.0),
            (
                &[
                    ("state", "discharging"),
                    ("kvar", "80"),
                    ("wattpriority", "yes"),
                ],
                100.0,
                66.3325,
            ),
            (&[("state", "idling"), ("kvar", "30")], -1.0, 30.0),
            (&[("state", "idling"), ("pf", "0.9")], -1.0, -0.4843),
            (
                &[
                    ("%stored", "20"),
                    ("%reserve", "20"),
                    ("state", "discharging"),
                ],
                -1.0,
                0.0,
            ),
            (&[("state", "discharging"), ("%stored", "10")], 100.0, 0.0),
            (
                &[("state", "discharging"), ("kvarmax", "20"), ("kvar", "50")],
                100.0,
                20.0,
            ),
            (
                &[
                    ("kva", "80"),
                    ("state", "discharging"),
                    ("pf", "0.9"),
                    ("pfpriority", "yes"),
                ],
                72.0,
                34.8712,
            ),
            (&[("state", "discharging"), ("kvar", "200")], 0.0, 120.0),
            (&[("%kwrated", "50"), ("state", "discharging")], 50.0, 0.0),
            (&[("kwhrated", "200"), ("state", "charging")], -1.0, 0.0),
            (
                &[
                    ("state", "discharging"),
                    ("%pminnovars", "60"),
                    ("%discharge", "50"),
                    ("kvar", "20"),
                ],
                50.0,
                0.0,
            ),
        ];
        for (props, p_want, q_want) in cases {
            let mut s = StorageSt::new();
            for (k, v) in base.iter().chain(props.iter()) {
                s.apply(k, &Token::positional(v)).unwrap();
            }
            let (p, q) = s.output();
            assert!(
                (p - p_want).abs() < 5e-5 && (q - q_want).abs() < 5e-5,
                "{props:?}: {p} {q}"
            );
        }
        // `kW=10` at the default 25 kW rating, then `kWrated=5`: OpenDSS reports 2 kW (the
        // percentage is kept) and kVA 5 (it follows kWrated unless given).
        let mut s = StorageSt::new();
        for (k, v) in [("kw", "10"), ("kwrated", "5")] {
            s.apply(k, &Token::positional(v)).unwrap();
        }
        assert_eq!(s.output(), (2.0, 0.0));
        assert_eq!(s.vars.kva, 5.0);
    }

    #[test]
    fn curves_interpolate_and_extrapolate() {
        let (x, y) = (vec![0.1, 0.2, 0.4, 1.0], vec![0.86, 0.9, 0.93, 0.97]);
        assert!((curve_y(&x, &y, 0.05) - 0.84).abs() < 1e-12);
        assert!((curve_y(&x, &y, 0.3) - 0.915).abs() < 1e-12);
        assert!((curve_y(&x, &y, 1.3) - 0.99).abs() < 1e-12);
        assert_eq!(curve_y(&[1.0], &[0.5], 7.0), 0.5);
    }
}
