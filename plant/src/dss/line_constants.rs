//! Overhead-line impedances from conductor data and positions, as OpenDSS's
//! `LineConstants` computes them (WireData, LineGeometry, LineSpacing + wires).
//!
//! Conductor `i` sits at `(x_i, y_i)` (y: height above ground), with GMR `g_i`, radius
//! `r_i`, and resistances `R_dc,i`, `R_ac,i`, all in SI. With `w = 2 pi f` and OpenDSS's
//! constants (`mu0 = 12.56637e-7 H/m`, `e0 = 8.854e-12 F/m`, `2 pi = 6.283185307`, kept
//! as OpenDSS writes them so that the figures are its own), the series impedance per
//! metre is
//!
//! ```text
//!   Z_ii = Z_int,i + j w mu0/(2 pi) ln(1/g_i)   + Z_e(i, i)
//!   Z_ij =           j w mu0/(2 pi) ln(1/D_ij)  + Z_e(i, j)
//! ```
//!
//! (at power frequencies, 40 to 1000 Hz, the GMR carries the internal inductance and
//! `Z_int` is its real part only; outside, the radius is used and `Z_int` is complete).
//! The earth-return term `Z_e` is one of OpenDSS's three earth models:
//!
//! - **Carson** (OpenDSS's "Carson", the simplified form):
//!   `Z_e = w mu0/8 + j w mu0/(2 pi) ln(658.5 sqrt(rho/f))` for every pair;
//!   `Z_int = R_ac + j w mu0/(8 pi)`.
//! - **FullCarson**: Carson's series to the fourth order in `m = 2.8099e-3 D sqrt(f/rho)`
//!   (Tleis's notation; `D` the distance to the image, `theta` its angle), and
//!   `Z_int = R_ac + j w mu0/(8 pi)`.
//! - **Deri** (OpenDSS's default): the complex-depth image method,
//!   `Z_e(i, j) = j w mu0/(2 pi) ln sqrt((y_i + y_j + 2/m_e)^2 + (x_i - x_j)^2)`,
//!   `Z_e(i, i) = j w mu0/(2 pi) ln(2 (y_i + 1/m_e))`, `m_e = sqrt(j w mu0 / rho)`, and the
//!   skin-effect internal impedance of a round conductor,
//!   `Z_int = (1 + j) I0(a)/I1(a) sqrt(R_dc f mu0)/2`, `a = (1 + j) sqrt(f mu0 / R_dc)`
//!   (`I0/I1 = 1` for `|a| > 35`).
//!
//! The shunt admittance per metre is `Y_c = P'^-1` with
//! `P'_ii = -j ln(2 y_i / r_c,i) / (2 pi e0 w)`, `P'_ij = -j ln(D'_ij / D_ij) / (2 pi e0 w)`
//! (`D'` to the image of the other conductor, `r_c` the capacitance radius, by default the
//! radius): `Y_c = j w C` with `C` Maxwell's nodal capacitance.
//!
//! **Cables** (CNData, TSData; OpenDSS's `CNLineConstants`, `TSLineConstants`): the phase
//! conductors (the first `nphases`) are cables, any further ones bare neutrals. Each
//! cable's shield becomes a conductor of its own at the cable's position, eliminated by
//! Kron's reduction whatever `reduce` says:
//!
//! - concentric neutral of `k` strands on the circle of radius
//!   `R = (D_cable - d_strand) / 2`: resistance `R_strand / k`, GMR
//!   `(GMR_strand k R^(k-1))^(1/k)`, distance `R` to its own core and
//!   `(D^k - R^k)^(1/k)` to the other conductors (`D` the centre distance);
//! - tape shield: resistance `0.3183 rho_TS / (D_shield t sqrt(50 / (100 - lap)))`
//!   (`rho_TS = 2.3718e-8 ohm m`, copper), GMR and distance to its own core
//!   `(D_shield - t) / 2`, the centre distance to the others;
//!
//! with the earth terms of the cable's position (heights may be negative: below ground).
//! The shunt admittance is the insulation's alone, per phase:
//! `Y_c,ii = j w 2 pi e0 eps_r / ln(R_out / R_in)`, `R_out = D_ins / 2`,
//! `R_in = R_out - t_ins`, no mutual terms, none for bare neutrals.
//!
//! Reducing to the phases (`reduce=yes`, or a geometry with fewer phases than conductors)
//! is Kron's: the neutrals, the last conductors, are eliminated one at a time from the
//! bottom, `Z' = Z_pp - Z_pn Z_nn^-1 Z_np` (grounded at both ends); `Y_c` keeps its
//! phase block, which is already nodal.

use crate::linalg::CMat;
use num_complex::Complex64;
use std::f64::consts::PI;

/// OpenDSS's `mu0`, H/m.
const MU0: f64 = 12.56637e-7;
/// OpenDSS's `e0`, F/m.
const E0: f64 = 8.854e-12;
/// OpenDSS's `TwoPi` (truncated as OpenDSS writes it: its figures use this value).
#[allow(clippy::approx_constant)]
const TWO_PI: f64 = 6.283185307;

/// Earth-return model (OpenDSS `Set EarthModel`, Line `earthmodel=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EarthModel {
    /// OpenDSS's "Carson": the simplified Carson equations.
    Carson,
    /// Carson's series to the fourth order.
    FullCarson,
    /// Deri's complex depth, with skin effect (OpenDSS's default).
    Deri,
}

impl EarthModel {
    /// OpenDSS looks at the first letter: `c`arson, `f`ullcarson, `d`eri.
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim().to_ascii_lowercase().as_bytes().first() {
            Some(b'c') => Some(EarthModel::Carson),
            Some(b'f') => Some(EarthModel::FullCarson),
            Some(b'd') => Some(EarthModel::Deri),
            _ => None,
        }
    }
}

/// A cable's shield.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shield {
    /// Concentric neutral strands (CNData).
    Concentric {
        /// Number of strands.
        strands: u32,
        /// Strand diameter, m.
        strand_dia_m: f64,
        /// Strand GMR, m.
        strand_gmr_m: f64,
        /// Strand resistance, ohm/m.
        strand_r_ohm_per_m: f64,
        /// Diameter over the strands (over the cable), m.
        cable_dia_m: f64,
    },
    /// Copper tape (TSData).
    Tape {
        /// Diameter of the shield, m.
        shield_dia_m: f64,
        /// Tape thickness, m.
        tape_layer_m: f64,
        /// Tape overlap, percent.
        lap_pct: f64,
    },
}

/// What makes a conductor a cable: its shield and its insulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cable {
    /// The shield.
    pub shield: Shield,
    /// Relative permittivity of the insulation.
    pub eps_r: f64,
    /// Insulation thickness, m.
    pub ins_layer_m: f64,
    /// Diameter over the insulation, m.
    pub dia_ins_m: f64,
}

/// OpenDSS's resistivity of a copper tape shield, ohm m.
const RHO_TS: f64 = 2.3718e-8;
/// OpenDSS's factor in the tape-shield resistance (1/pi to 4 figures, as OpenDSS writes
/// it: its figures use this value).
#[allow(clippy::approx_constant)]
const TS_FACTOR: f64 = 0.3183;

/// One conductor, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conductor {
    /// Horizontal position, m.
    pub x_m: f64,
    /// Height above ground, m.
    pub y_m: f64,
    /// Geometric mean radius, m.
    pub gmr_m: f64,
    /// Outer radius, m.
    pub radius_m: f64,
    /// Radius for the capacitance, m.
    pub cap_radius_m: f64,
    /// DC resistance, ohm/m.
    pub rdc_ohm_per_m: f64,
    /// AC resistance at the power frequency, ohm/m.
    pub rac_ohm_per_m: f64,
    /// The cable data when the conductor is a cable's core.
    pub cable: Option<Cable>,
}

/// Series impedance (ohm/m) and shunt admittance `j w C` (S/m) of a set of conductors,
/// reduced to the first `nphases` when `reduce` is set. Errors name the problem.
pub fn line_impedances(
    conds: &[Conductor],
    nphases: usize,
    reduce: bool,
    f_hz: f64,
    rho_ohm_m: f64,
    model: EarthModel,
) -> Result<(CMat, CMat), String> {
    let n = conds.len();
    if n == 0 {
        return Err("no conductors".into());
    }
    if conds.iter().any(|c| c.cable.is_some()) {
        return cable_impedances(conds, nphases, reduce, f_hz, rho_ohm_m, model);
    }
    for (i, c) in conds.iter().enumerate() {
        if c.y_m <= 0.0 || c.y_m.is_nan() {
            return Err(format!("conductor {} height must be > 0", i + 1));
        }
        if c.gmr_m.is_nan() || c.radius_m.is_nan() || c.gmr_m <= 0.0 || c.radius_m <= 0.0 {
            return Err(format!(
                "conductor {}: GMR and radius must be positive",
                i + 1
            ));
        }
        if model == EarthModel::Deri && (c.rdc_ohm_per_m <= 0.0 || c.rdc_ohm_per_m.is_nan()) {
            return Err(format!(
                "conductor {}: the Deri earth model needs a positive Rdc",
                i + 1
            ));
        }
        for (j, d) in conds.iter().enumerate().skip(i + 1) {
            if (c.x_m - d.x_m).hypot(c.y_m - d.y_m) < c.radius_m + d.radius_m {
                return Err(format!(
                    "conductors {} and {} occupy the same space",
                    i + 1,
                    j + 1
                ));
            }
        }
    }
    if f_hz.is_nan() || rho_ohm_m.is_nan() || f_hz <= 0.0 || rho_ohm_m <= 0.0 {
        return Err("frequency and earth resistivity must be positive".into());
    }
    let w = TWO_PI * f_hz;
    let mut z = CMat::zeros(n);
    conductor_z(conds, f_hz, rho_ohm_m, model, &mut z);
    let pfactor = -1.0 / TWO_PI / E0 / w;
    let mut p = CMat::zeros(n);
    for i in 0..n {
        let c = &conds[i];
        let rc = if c.cap_radius_m > 0.0 {
            c.cap_radius_m
        } else {
            c.radius_m
        };
        p.set(i, i, Complex64::new(0.0, pfactor * (2.0 * c.y_m / rc).ln()));
        for j in 0..i {
            let d = &conds[j];
            let dij = (c.x_m - d.x_m).hypot(c.y_m - d.y_m);
            let dijp = (c.x_m - d.x_m).hypot(c.y_m + d.y_m);
            let v = Complex64::new(0.0, pfactor * (dijp / dij).ln());
            p.set(i, j, v);
            p.set(j, i, v);
        }
    }
    let yc = p.inverse().ok_or("singular potential-coefficient matrix")?;
    if !reduce || nphases == 0 || nphases >= n {
        return Ok((z, yc));
    }
    let mut zr = z;
    while zr.n() > nphases {
        zr = kron_last(&zr).ok_or("singular neutral impedance in the Kron reduction")?;
    }
    let mut ycr = CMat::zeros(nphases);
    for i in 0..nphases {
        for j in 0..nphases {
            ycr.set(i, j, yc.get(i, j));
        }
    }
    Ok((zr, ycr))
}

/// The cable form of [`line_impedances`] (see the module documentation): conductors
/// `0..nphases` are cables, the rest bare neutrals.
fn cable_impedances(
    conds: &[Conductor],
    nphases: usize,
    reduce: bool,
    f_hz: f64,
    rho_ohm_m: f64,
    model: EarthModel,
) -> Result<(CMat, CMat), String> {
    let n = conds.len();
    let np = nphases.min(n);
    let cables: Vec<Cable> = conds[..np]
        .iter()
        .enumerate()
        .map(|(i, c)| {
            c.cable.ok_or_else(|| {
                format!(
                    "conductor {} is a phase but not a cable (cables and bare wires mixed: the phases must be the cables)",
                    i + 1
                )
            })
        })
        .collect::<Result<_, _>>()?;
    if conds[np..].iter().any(|c| c.cable.is_some()) {
        return Err("a cable after the phases (only bare neutrals may follow the cables)".into());
    }
    let bad = |x: f64| !(x.is_finite() && x > 0.0);
    for (i, c) in conds.iter().enumerate() {
        if bad(c.gmr_m) || bad(c.radius_m) {
            return Err(format!(
                "conductor {}: GMR and radius must be positive",
                i + 1
            ));
        }
        if c.y_m.is_nan() || c.x_m.is_nan() {
            return Err(format!("conductor {}: position is not a number", i + 1));
        }
        if model == EarthModel::Deri && bad(c.rdc_ohm_per_m) {
            return Err(format!(
                "conductor {}: the Deri earth model needs a positive Rdc",
                i + 1
            ));
        }
    }
    for (i, cb) in cables.iter().enumerate() {
        let what = |m: &str| format!("cable {}: {m}", i + 1);
        if bad(cb.eps_r) || bad(cb.ins_layer_m) || bad(cb.dia_ins_m) {
            return Err(what("EpsR, InsLayer and DiaIns must be positive"));
        }
        if cb.ins_layer_m >= cb.dia_ins_m / 2.0 {
            return Err(what("the insulation is thicker than its radius"));
        }
        match cb.shield {
            Shield::Concentric {
                strands,
                strand_dia_m,
                strand_gmr_m,
                strand_r_ohm_per_m,
                cable_dia_m,
            } => {
                if strands < 2 || bad(strand_dia_m) || bad(strand_gmr_m) || bad(strand_r_ohm_per_m)
                {
                    return Err(what(
                        "a concentric neutral needs k >= 2 strands and a positive DiaStrand, GmrStrand and Rstrand",
                    ));
                }
                if bad(cable_dia_m - strand_dia_m) {
                    return Err(what("DiaCable must exceed DiaStrand"));
                }
            }
            Shield::Tape {
                shield_dia_m,
                tape_layer_m,
                lap_pct,
            } => {
                if bad(shield_dia_m) || bad(tape_layer_m) || !(0.0..100.0).contains(&lap_pct) {
                    return Err(what(
                        "a tape shield needs a positive DiaShield and TapeLayer and a TapeLap in [0, 100)",
                    ));
                }
                if tape_layer_m >= shield_dia_m {
                    return Err(what("TapeLayer must be below DiaShield"));
                }
            }
        }
    }
    if f_hz.is_nan() || rho_ohm_m.is_nan() || f_hz <= 0.0 || rho_ohm_m <= 0.0 {
        return Err("frequency and earth resistivity must be positive".into());
    }
    let w = TWO_PI * f_hz;
    let lfactor = Complex64::new(0.0, w * MU0 / TWO_PI);
    let me = Complex64::new(0.0, w * MU0 / rho_ohm_m).sqrt();
    let ze = |i: usize, j: usize| z_earth(conds, i, j, f_hz, w, rho_ohm_m, me, model);
    let dist =
        |i: usize, j: usize| (conds[i].x_m - conds[j].x_m).hypot(conds[i].y_m - conds[j].y_m);
    // Shield i: (resistance, GMR, distance to its own core, and to conductor j != i).
    let shield = |i: usize| -> (f64, f64, f64) {
        match cables[i].shield {
            Shield::Concentric {
                strands,
                strand_dia_m,
                strand_gmr_m,
                strand_r_ohm_per_m,
                cable_dia_m,
            } => {
                let k = strands as f64;
                let rad = 0.5 * (cable_dia_m - strand_dia_m);
                let gmr = (strand_gmr_m * k * rad.powf(k - 1.0)).powf(1.0 / k);
                (strand_r_ohm_per_m / k, gmr, rad)
            }
            Shield::Tape {
                shield_dia_m,
                tape_layer_m,
                lap_pct,
            } => {
                let r = TS_FACTOR * RHO_TS
                    / (shield_dia_m * tape_layer_m * (50.0 / (100.0 - lap_pct)).sqrt());
                let gmr = 0.5 * (shield_dia_m - tape_layer_m);
                (r, gmr, gmr)
            }
        }
    };
    let shield_to = |i: usize, j: usize| -> f64 {
        let d = dist(i, j);
        match cables[i].shield {
            Shield::Concentric {
                strands,
                strand_dia_m,
                cable_dia_m,
                ..
            } => {
                let k = strands as f64;
                let rad = 0.5 * (cable_dia_m - strand_dia_m);
                (d.powf(k) - rad.powf(k)).powf(1.0 / k)
            }
            Shield::Tape { .. } => d,
        }
    };
    let mut z = CMat::zeros(n + np);
    conductor_z(conds, f_hz, rho_ohm_m, model, &mut z);
    for i in 0..np {
        let (r, gmr, own) = shield(i);
        let si = n + i;
        z.set(
            si,
            si,
            Complex64::new(r, 0.0) + lfactor * (1.0 / gmr).ln() + ze(i, i),
        );
        for j in 0..i {
            let v = lfactor * (1.0 / dist(i, j)).ln() + ze(i, j);
            z.set(si, n + j, v);
            z.set(n + j, si, v);
        }
        for j in 0..n {
            let d = if i == j { own } else { shield_to(i, j) };
            if !(d.is_finite() && d > 0.0) {
                return Err(format!(
                    "cable {} and conductor {} occupy the same space",
                    i + 1,
                    j + 1
                ));
            }
            let v = lfactor * (1.0 / d).ln() + ze(i, j);
            z.set(si, j, v);
            z.set(j, si, v);
        }
    }
    while z.n() > n {
        z = kron_last(&z).ok_or("singular shield impedance in the Kron reduction")?;
    }
    let keep = if reduce && nphases > 0 && nphases < n {
        nphases
    } else {
        n
    };
    while z.n() > keep {
        z = kron_last(&z).ok_or("singular neutral impedance in the Kron reduction")?;
    }
    let mut yc = CMat::zeros(keep);
    for (i, cb) in cables.iter().enumerate().take(keep) {
        let r_out = 0.5 * cb.dia_ins_m;
        let r_in = r_out - cb.ins_layer_m;
        let y = TWO_PI * E0 * cb.eps_r * w / (r_out / r_in).ln();
        yc.set(i, i, Complex64::new(0.0, y));
    }
    Ok((z, yc))
}

/// The conductors' own series impedances, self and mutual, into the leading `n x n`
/// block of `z` (module documentation): at power frequency (40 to 1000 Hz) the GMR
/// carries the internal inductance.
fn conductor_z(conds: &[Conductor], f_hz: f64, rho: f64, model: EarthModel, z: &mut CMat) {
    let w = TWO_PI * f_hz;
    let lfactor = Complex64::new(0.0, w * MU0 / TWO_PI);
    let power_freq = f_hz > 40.0 && f_hz < 1000.0;
    let me = Complex64::new(0.0, w * MU0 / rho).sqrt();
    for i in 0..conds.len() {
        let mut zi = z_internal(&conds[i], f_hz, w, model);
        let zspacing = if power_freq {
            zi.im = 0.0;
            lfactor * (1.0 / conds[i].gmr_m).ln()
        } else {
            lfactor * (1.0 / conds[i].radius_m).ln()
        };
        z.set(
            i,
            i,
            zi + zspacing + z_earth(conds, i, i, f_hz, w, rho, me, model),
        );
        for j in 0..i {
            let dij = (conds[i].x_m - conds[j].x_m).hypot(conds[i].y_m - conds[j].y_m);
            let v = lfactor * (1.0 / dij).ln() + z_earth(conds, i, j, f_hz, w, rho, me, model);
            z.set(i, j, v);
            z.set(j, i, v);
        }
    }
}

/// Eliminates the last row and column.
fn kron_last(z: &CMat) -> Option<CMat> {
    kron_eliminate(z, z.n() - 1)
}

/// Eliminates row and column `k` (a conductor grounded at both ends, or with no
/// charge for a potential-coefficient matrix): `A'_ij = A_ij - A_ik A_kj / A_kk`.
pub(crate) fn kron_eliminate(a: &CMat, k: usize) -> Option<CMat> {
    let n = a.n();
    let akk = a.get(k, k);
    if akk.norm() == 0.0 {
        return None;
    }
    let keep: Vec<usize> = (0..n).filter(|&i| i != k).collect();
    let mut out = CMat::zeros(n - 1);
    for (ii, &i) in keep.iter().enumerate() {
        for (jj, &j) in keep.iter().enumerate() {
            out.set(ii, jj, a.get(i, j) - a.get(i, k) * a.get(k, j) / akk);
        }
    }
    Some(out)
}

/// Internal impedance of a conductor, ohm/m.
fn z_internal(c: &Conductor, f_hz: f64, w: f64, model: EarthModel) -> Complex64 {
    match model {
        EarthModel::Carson | EarthModel::FullCarson => {
            Complex64::new(c.rac_ohm_per_m, w * MU0 / (8.0 * PI))
        }
        EarthModel::Deri => {
            let one_j = Complex64::new(1.0, 1.0);
            let alpha = one_j * (f_hz * MU0 / c.rdc_ohm_per_m).sqrt();
            let ratio = if alpha.norm() > 35.0 {
                Complex64::new(1.0, 0.0)
            } else {
                bessel_i0(alpha) / bessel_i1(alpha)
            };
            one_j * ratio * ((c.rdc_ohm_per_m * f_hz * MU0).sqrt() / 2.0)
        }
    }
}

/// Earth-return impedance of the pair (i, j), ohm/m.
#[allow(clippy::too_many_arguments)]
fn z_earth(
    conds: &[Conductor],
    i: usize,
    j: usize,
    f_hz: f64,
    w: f64,
    rho: f64,
    me: Complex64,
    model: EarthModel,
) -> Complex64 {
    let (yi, yj) = (conds[i].y_m.abs(), conds[j].y_m.abs());
    let dx = conds[i].x_m - conds[j].x_m;
    match model {
        EarthModel::Carson => Complex64::new(
            w * MU0 / 8.0,
            (w * MU0 / TWO_PI) * (658.5 * (rho / f_hz).sqrt()).ln(),
        ),
        EarthModel::FullCarson => {
            let b1 = 1.0 / (3.0 * 2f64.sqrt());
            let b2 = 1.0 / 16.0;
            let b3 = b1 / 3.0 / 5.0;
            let b4 = b2 / 4.0 / 6.0;
            let d2 = b2 * PI / 4.0;
            let d4 = b4 * PI / 4.0;
            let c2: f64 = 1.3659315;
            let c4: f64 = c2 + 1.0 / 4.0 + 1.0 / 6.0;
            let (dij, th) = if i == j {
                (2.0 * yi, 0.0)
            } else {
                let d = (yi + yj).hypot(dx);
                (d, ((yi + yj) / d).acos())
            };
            let m = 2.8099e-3 * dij * (f_hz / rho).sqrt();
            let re = PI / 8.0 - b1 * m * th.cos()
                + b2 * m * m * ((c2.exp() / m).ln() * (2.0 * th).cos() + th * (2.0 * th).sin())
                + b3 * m.powi(3) * (3.0 * th).cos()
                - d4 * m.powi(4) * (4.0 * th).cos();
            let im = 0.5 * (1.85138 / m).ln() + b1 * m * th.cos() - d2 * m * m * (2.0 * th).cos()
                + b3 * m.powi(3) * (3.0 * th).cos()
                - b4 * m.powi(4) * ((c4.exp() / m).ln() * (4.0 * th).cos() + th * (4.0 * th).sin())
                + 0.5 * dij.ln();
            Complex64::new(re, im) * (w * MU0 / PI)
        }
        EarthModel::Deri => {
            let k = Complex64::new(0.0, w * MU0 / TWO_PI);
            if i != j {
                let h = Complex64::new(yi + yj, 0.0) + me.inv() * 2.0;
                k * (h * h + dx * dx).sqrt().ln()
            } else {
                let h = Complex64::new(yi, 0.0) + me.inv();
                k * (h * 2.0).ln()
            }
        }
    }
}

/// Modified Bessel function of the first kind, order 0, by its power series
/// `sum_k (z^2/4)^k / (k!)^2`, to terms below 1e-10 in magnitude.
fn bessel_i0(z: Complex64) -> Complex64 {
    let q = z * z * 0.25;
    let mut term = Complex64::new(1.0, 0.0);
    let mut sum = term;
    for k in 1..1000 {
        term = term * q / ((k * k) as f64);
        sum += term;
        if term.norm_sqr() < 1e-20 {
            break;
        }
    }
    sum
}

/// Modified Bessel function of the first kind, order 1:
/// `(z/2) sum_k (z^2/4)^k / (k! (k+1)!)`.
fn bessel_i1(z: Complex64) -> Complex64 {
    let q = z * z * 0.25;
    let mut term = z * 0.5;
    let mut sum = term;
    for k in 1..1000 {
        term = term * q / ((k * (k + 1)) as f64);
        sum += term;
        if term.norm_sqr() < 1e-20 {
            break;
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wire(x_m: f64, y_m: f64) -> Conductor {
        Conductor {
            x_m,
            y_m,
            gmr_m: 0.0244 * 0.3048,
            radius_m: 0.721 / 2.0 * 0.0254,
            cap_radius_m: 0.721 / 2.0 * 0.0254,
            rdc_ohm_per_m: 0.306 / 1609.344 / 1.02,
            rac_ohm_per_m: 0.306 / 1609.344,
            cable: None,
        }
    }

    #[test]
    fn carson_self_and_mutual_match_the_textbook_per_mile_figures() {
        // Kersting's 336,400 26/7 ACSR at 28 ft, 100 ohm-m, 60 Hz: z_ii = 0.0953 +
        // 0.306 + j 0.12134 (ln(1/GMR) + 7.93402) ohm/mile (Kersting's Carson form is
        // OpenDSS's "Carson").
        let c = [wire(0.0, 28.0 * 0.3048), wire(2.5 * 0.3048, 28.0 * 0.3048)];
        let (z, _) = line_impedances(&c, 2, false, 60.0, 100.0, EarthModel::Carson).unwrap();
        let per_mile = |v: Complex64| v * 1609.344;
        let zs = per_mile(z.get(0, 0));
        assert!((zs.re - (0.306 + 0.09530)).abs() < 2e-4, "{zs}");
        let want_x = 0.12134 * ((1.0 / 0.0244f64).ln() + 7.93402);
        assert!((zs.im - want_x).abs() < 2e-3, "{zs} vs {want_x}");
        let zm = per_mile(z.get(0, 1));
        let want_xm = 0.12134 * ((1.0 / 2.5f64).ln() + 7.93402);
        assert!((zm.im - want_xm).abs() < 2e-3, "{zm} vs {want_xm}");
        assert!((zm.re - 0.09530).abs() < 2e-4);
    }

    #[test]
    fn deri_and_full_carson_are_close_to_carson_at_power_frequency() {
        let c = [
            wire(-1.2, 8.5),
            wire(0.0, 8.5),
            wire(1.2, 8.5),
            wire(0.0, 7.3),
        ];
        let (zc, ycc) = line_impedances(&c, 3, true, 60.0, 100.0, EarthModel::Carson).unwrap();
        for m in [EarthModel::FullCarson, EarthModel::Deri] {
            let (z, yc) = line_impedances(&c, 3, true, 60.0, 100.0, m).unwrap();
            assert_eq!(z.n(), 3);
            for i in 0..3 {
                for j in 0..3 {
                    let d = (z.get(i, j) - zc.get(i, j)).norm() / zc.get(i, j).norm();
                    assert!(d < 0.02, "{m:?} ({i},{j}): {d}");
                    assert_eq!(yc.get(i, j), ycc.get(i, j));
                }
            }
        }
    }

    #[test]
    fn kron_reduction_grounds_the_neutral() {
        let c = [wire(0.0, 9.0), wire(0.0, 7.0)];
        let (z, yc) = line_impedances(&c, 2, false, 60.0, 100.0, EarthModel::Carson).unwrap();
        let (zr, ycr) = line_impedances(&c, 1, true, 60.0, 100.0, EarthModel::Carson).unwrap();
        let want = z.get(0, 0) - z.get(0, 1) * z.get(1, 0) / z.get(1, 1);
        assert!((zr.get(0, 0) - want).norm() < 1e-15);
        assert_eq!(ycr.get(0, 0), yc.get(0, 0));
        // C is positive on the diagonal and negative off it (nodal form).
        assert!(yc.get(0, 0).im > 0.0 && yc.get(0, 1).im < 0.0);
    }

    #[test]
    fn deri_internal_impedance_has_the_skin_effect_of_a_round_conductor() {
        // 336 ACSR-like, R_dc = 0.3 ohm/mile at 60 Hz: |a| = 0.90, and the series
        // (1 + j) I0(a)/I1(a) sqrt(R_dc f mu0)/2 (evaluated independently to 60 terms)
        // gives R = 1.0033990 R_dc, X = 1.8817527e-5 ohm/m.
        let c = wire(0.0, 9.0);
        let zi = z_internal(&c, 60.0, TWO_PI * 60.0, EarthModel::Deri);
        assert!(
            (zi.re / c.rdc_ohm_per_m - 1.003_399_022).abs() < 1e-8,
            "{zi}"
        );
        assert!((zi.im - 1.881_752_725e-5).abs() < 1e-13, "{zi}");
        // Thin skin limit: I0(z)/I1(z) -> 2/z, so R -> R_dc.
        let thin = Conductor {
            rdc_ohm_per_m: c.rdc_ohm_per_m * 1e4,
            ..c
        };
        let zt = z_internal(&thin, 60.0, TWO_PI * 60.0, EarthModel::Deri);
        assert!((zt.re / thin.rdc_ohm_per_m - 1.0).abs() < 1e-9, "{zt}");
        let z = Complex64::new(0.3, 0.3);
        assert!((bessel_i0(z) - Complex64::new(1.0, 0.045)).norm() < 1e-3);
    }

    #[test]
    fn bad_conductor_data_is_an_error() {
        let mut c = [wire(0.0, 9.0), wire(0.0, 9.0)];
        assert!(line_impedances(&c, 2, false, 60.0, 100.0, EarthModel::Deri).is_err());
        c[1].y_m = -1.0;
        assert!(line_impedances(&c, 2, false, 60.0, 100.0, EarthModel::Deri).is_err());
        assert!(line_impedances(&[], 1, false, 60.0, 100.0, EarthModel::Deri).is_err());
    }
}
