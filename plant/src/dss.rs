//! Reader for the subset of the OpenDSS script language that real distribution feeders
//! use, producing a [`Network`] in SI units.
//!
//! What it reads:
//!
//! - **Syntax**: `!` and `//` comments (also after tokens), `/* ... */` block comments,
//!   CRLF line ends; case-insensitive commands, classes and properties (abbreviations as
//!   OpenDSS allows them); values plain, quoted (`"..."`, `'...'`) or bracketed (`[...]`,
//!   `(...)`, `{...}`); matrices by rows separated by `|`, lower triangle or full;
//!   positional properties in OpenDSS's property order.
//! - **Commands**: `Clear`; `New <class>.<name>` (or `New object=<class>.<name>`), `Edit`,
//!   `~` / `More` / `M` continuations and `Select`; the short form
//!   `<class>.<name>.<property>=<value> [more properties]`; `like=`; `Redirect` and
//!   `Compile` (relative to the including file; `Compile` also changes the working
//!   directory for what follows, as in OpenDSS) and `cd`; `Set` (DefaultBaseFrequency,
//!   VoltageBases, ControlMode, MaxControlIter, MaxIterations, Tolerance, LoadMult,
//!   Mode=snapshot, DataPath, and presentation options ignored with a warning);
//!   `CalcVoltageBases`, `SetkVBase`, `Solve` (counted), `Open`/`Close` of line
//!   terminals, `Enable`/`Disable`, `BusCoords`/`LatLongCoords`; report and plot commands
//!   (`Show`, `Export`, `Plot`, ...) are skipped with a warning.
//! - **Classes**: `Circuit` (its source `Vsource.source`), `Vsource`, `LineCode` (also
//!   `kron=y`), `Line` (switches included; impedances from a line code, sequence values,
//!   matrices, or conductor data: `WireData` with `LineGeometry`, or `LineSpacing` with
//!   `wires=`, by OpenDSS's Carson/FullCarson/Deri line constants, see
//!   [`line_constants`]), `Reactor` (series, or shunt to ground), `Load` (models 1 to 8;
//!   kW/kvar/kVA/pf, connected kVA with allocation factor, kWh with Cfactor),
//!   `Capacitor`, `Transformer` (also from an `XfmrCode`), `RegControl`, `CapControl`,
//!   `Generator` (models 1 to 5 and 7, as a load of negative power), `PVSystem` and
//!   `Storage` in their snapshot forms (irradiance, Pmpp, efficiency and
//!   power-temperature `XYcurve`s, cut-out, pf/kvar with their limits and priorities,
//!   charging/discharging/idling), `LoadShape` (kept in the network with the elements
//!   that name it in `daily=`/`yearly=`/`duty=`, values in line or from
//!   `mult=(file=...)`; `UseActual=yes` sets a load's kW and kvar as OpenDSS does).
//!   `CNData` and `TSData` cables (in a `LineGeometry`, or `cncables=`/`tscables=` of a
//!   line on a `LineSpacing`, bare neutrals beside them) by OpenDSS's cable constants.
//!   `Fuse`, `Recloser` and `Relay` are read and reported, not acting; `EnergyMeter`, `Monitor`,
//!   `GrowthShape`, `TCC_Curve`, `Spectrum`, `TShape` and `PriceShape` are accepted and
//!   ignored with a warning (no effect on a snapshot power flow).
//! - **More commands**: `BatchEdit <class>.<pattern>` (a small regular expression on
//!   names), `ClearAll`, `Set EarthModel`, `Set MinIterations` (read, reported).
//!
//! Anything else — an unknown command, class or property, a value that does not parse,
//! a malformed bus, a missing file or line code, a feature the network model cannot
//! represent — is a [`DssError`] naming the file and line. The reader never panics.
//!
//! Properties take effect in the order given, with OpenDSS's side effects (`switch=yes`
//! resets the impedances, `linecode=` sets phases and units, the last of `kW`, `kvar`,
//! `kVA` decides how a load's power is defined, ...); quantities derived from several
//! properties (bus nodes, impedance matrices in ohm per metre, source impedances from
//! short-circuit levels) are computed at the end of the script.
//!
//! ```
//! use plant::dss;
//! use std::path::Path;
//! let script = dss::read_str(
//!     "New Circuit.demo basekv=12.47 bus1=src
//!      New LineCode.lc nphases=1 r1=0.3 x1=0.6 units=km
//!      New Line.l1 src.1 n1.1 lc 2 units=km   ! positional: bus1 bus2 linecode length
//!      New Load.ld bus1=n1.1 phases=1 kV=7.2 kW=100 pf=0.95",
//!     Path::new("demo.dss"),
//! )
//! .unwrap();
//! let net = &script.network;
//! assert_eq!(net.lines[0].length_m, 2000.0);
//! assert!((net.lines[0].r_ohm_per_m.get(0, 0) - 0.3e-3).abs() < 1e-15);
//! assert_eq!(net.loads[0].bus1.nodes, vec![1, 0]);
//! assert!((net.loads[0].q_var - 100e3 * (1.0f64 / 0.95 / 0.95 - 1.0).sqrt()).abs() < 1e-6);
//! ```

mod der;
mod elements;
mod geometry;
mod lex;
pub mod line_constants;
mod reader;

use crate::network::Network;
use std::fmt;
use std::path::{Path, PathBuf};

/// A script read into a network, with the warnings met on the way.
#[derive(Debug, Clone)]
pub struct DssScript {
    /// The circuit the script defines.
    pub network: Network,
    /// Things accepted but not modelled, or skipped (in reading order).
    pub warnings: Vec<DssWarning>,
}

/// Something the reader accepted without modelling it, or skipped; displays as
/// `file:line: message`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DssWarning {
    /// File of the command.
    pub file: PathBuf,
    /// Line of the command, 1-based.
    pub line: usize,
    /// What was ignored and why.
    pub message: String,
}

impl fmt::Display for DssWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", at(&self.file, self.line), self.message)
    }
}

/// `file:line`, or just `file` for line 0 (the file as a whole).
fn at(file: &Path, line: usize) -> String {
    if line == 0 {
        file.display().to_string()
    } else {
        format!("{}:{line}", file.display())
    }
}

/// Why a script could not be read. Every variant names the file and the 1-based line
/// (0: the file as a whole) and the offending token, property or element.
#[derive(thiserror::Error, Debug)]
pub enum DssError {
    /// A file (the script, a `Redirect`/`Compile` target, a coordinates file) could not
    /// be read; `file:line` is the command that asked for it.
    #[error("{}: cannot read `{}`: {reason}", at(file, *line), path.display())]
    File {
        /// Including file (or the file itself for the top-level script).
        file: PathBuf,
        /// Line of the command.
        line: usize,
        /// The path that could not be read.
        path: PathBuf,
        /// The system's reason.
        reason: String,
    },
    /// `Redirect`/`Compile` nested too deeply (a file including itself).
    #[error("{}: `{}` nested too deeply (a file redirecting to itself?)", at(file, *line), path.display())]
    TooDeep {
        /// Including file.
        file: PathBuf,
        /// Line of the command.
        line: usize,
        /// The file that would be read once more.
        path: PathBuf,
    },
    /// A line that cannot be split into parameters, or a command missing an argument.
    #[error("{}: syntax error at `{token}`: {message}", at(file, *line))]
    Syntax {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// The offending text.
        token: String,
        /// What is wrong.
        message: String,
    },
    /// A command this reader does not know.
    #[error("{}: unknown command `{command}`", at(file, *line))]
    UnknownCommand {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// The command as written.
        command: String,
    },
    /// An element class this reader does not know or support.
    #[error("{}: unknown or unsupported element class `{class}`", at(file, *line))]
    UnknownClass {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// The class as written (lower case).
        class: String,
    },
    /// A property the element's class (or `Set`) does not have.
    #[error("{}: unknown property `{property}` for {element}", at(file, *line))]
    UnknownProperty {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// Element, as `Class.name` (or the command).
        element: String,
        /// The property as written.
        property: String,
    },
    /// A reference to an element that was not defined (`Edit`, `like=`, `Open`, ...).
    #[error("{}: `{element}` is not defined", at(file, *line))]
    UnknownElement {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// Element, as `Class.name`.
        element: String,
    },
    /// A property value that does not parse or is out of range.
    #[error("{}: bad value `{value}` for {element}.{property}: {reason}", at(file, *line))]
    BadValue {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// Element, as `Class.name` (or the command).
        element: String,
        /// Property (canonical lower-case name).
        property: &'static str,
        /// The value as written (shortened if long).
        value: Box<str>,
        /// What is wrong with it.
        reason: String,
    },
    /// A malformed bus specification.
    #[error("{}: bad bus `{spec}` for {element}.{property}: {reason}", at(file, *line))]
    BadBus {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// Element, as `Class.name`.
        element: String,
        /// Property (bus1, bus2, bus, buses).
        property: &'static str,
        /// The specification as written.
        spec: Box<str>,
        /// What is wrong with it.
        reason: String,
    },
    /// A line referring to a line code that is not defined (at that point).
    #[error("{}: {element}: line code `{linecode}` is not defined", at(file, *line))]
    MissingLineCode {
        /// File of the line's `linecode=`.
        file: PathBuf,
        /// Line of the line's `linecode=`.
        line: usize,
        /// The line, as `Line.name`.
        element: String,
        /// The missing code (lower case).
        linecode: String,
    },
    /// Something valid in OpenDSS that this reader or the network model does not
    /// represent.
    #[error("{}: {element}: unsupported: {what}", at(file, *line))]
    Unsupported {
        /// File.
        file: PathBuf,
        /// Line.
        line: usize,
        /// Element (`Class.name`) or command.
        element: String,
        /// What is not supported.
        what: String,
    },
    /// An element whose final state is inconsistent (no bus, unknown transformer, ...);
    /// the line is where the element was defined.
    #[error("{}: {element}: {message}", at(file, *line))]
    Invalid {
        /// File where the element was defined.
        file: PathBuf,
        /// Line where the element was defined.
        line: usize,
        /// Element, as `Class.name`.
        element: String,
        /// What is wrong.
        message: String,
    },
    /// A circuit element or option before any `New Circuit`, or a script without one.
    #[error("{}: `{token}` needs a circuit (New Circuit.<name> first)", at(file, *line))]
    NoCircuit {
        /// File.
        file: PathBuf,
        /// Line (0: end of script).
        line: usize,
        /// The command.
        token: String,
    },
}

impl DssError {
    /// The file the error is in.
    pub fn file(&self) -> &Path {
        match self {
            DssError::File { file, .. }
            | DssError::TooDeep { file, .. }
            | DssError::Syntax { file, .. }
            | DssError::UnknownCommand { file, .. }
            | DssError::UnknownClass { file, .. }
            | DssError::UnknownProperty { file, .. }
            | DssError::UnknownElement { file, .. }
            | DssError::BadValue { file, .. }
            | DssError::BadBus { file, .. }
            | DssError::MissingLineCode { file, .. }
            | DssError::Unsupported { file, .. }
            | DssError::Invalid { file, .. }
            | DssError::NoCircuit { file, .. } => file,
        }
    }

    /// The 1-based line the error is on (0: the file as a whole).
    pub fn line(&self) -> usize {
        match self {
            DssError::File { line, .. }
            | DssError::TooDeep { line, .. }
            | DssError::Syntax { line, .. }
            | DssError::UnknownCommand { line, .. }
            | DssError::UnknownClass { line, .. }
            | DssError::UnknownProperty { line, .. }
            | DssError::UnknownElement { line, .. }
            | DssError::BadValue { line, .. }
            | DssError::BadBus { line, .. }
            | DssError::MissingLineCode { line, .. }
            | DssError::Unsupported { line, .. }
            | DssError::Invalid { line, .. }
            | DssError::NoCircuit { line, .. } => *line,
        }
    }
}

/// Reads an OpenDSS script file (and every file it redirects to).
pub fn read_file(path: &Path) -> Result<DssScript, DssError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut r = reader::Reader::new(path, dir);
    r.run_file(path, None)?;
    r.finish()
}

/// Reads script text. `origin` names it in messages and anchors relative paths: it is
/// taken as the script's file name (its directory is the working directory), or as the
/// working directory itself when it is an existing directory.
pub fn read_str(text: &str, origin: &Path) -> Result<DssScript, DssError> {
    let dir = if origin.is_dir() {
        origin
    } else {
        match origin.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        }
    };
    let mut r = reader::Reader::new(origin, dir);
    r.run_text(text, origin)?;
    r.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(s: &str) -> Result<DssScript, DssError> {
        read_str(s, Path::new("t.dss"))
    }

    #[test]
    fn dss_minimal_circuit_defaults() {
        let s = read("new circuit.c").unwrap();
        let n = &s.network;
        assert_eq!(n.name, "c");
        assert_eq!(n.vsources.len(), 1);
        let v = &n.vsources[0];
        assert_eq!(v.name, "source");
        assert_eq!(v.bus1.bus, "sourcebus");
        assert_eq!(v.bus1.nodes, vec![1, 2, 3]);
        assert_eq!(v.base_kv, 115.0);
        assert_eq!(n.options.voltage_bases_kv.len(), 7);
    }

    #[test]
    fn dss_error_display_and_accessors() {
        let e = read("new circuit.c\nnew load.s1a bus1=x kvx=1").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.dss:2: unknown property `kvx` for Load.s1a"
        );
        assert_eq!((e.file(), e.line()), (Path::new("t.dss"), 2));
        let e = read("").unwrap_err();
        assert!(matches!(e, DssError::NoCircuit { line: 0, .. }));
        assert_eq!(e.line(), 0);
        let w = DssWarning {
            file: "a.dss".into(),
            line: 3,
            message: "m".into(),
        };
        assert_eq!(w.to_string(), "a.dss:3: m");
    }

    #[test]
    fn dss_set_options() {
        let s = read(
            "set defaultbasefrequency=50\nnew circuit.c\nset controlmode=off maxcontroliter=30 maxiter=40 tol=1e-6 loadmult=0.5 mode=snap\nsolve\nsolve mode=snapshot\ncalcv",
        )
        .unwrap();
        let o = &s.network.options;
        assert_eq!(o.base_frequency_hz, 50.0);
        assert_eq!(o.control_mode, crate::network::ControlMode::Off);
        assert_eq!((o.max_control_iter, o.max_iter), (30, 40));
        assert_eq!((o.tolerance_pu, o.load_mult), (1e-6, 0.5));
        assert_eq!(s.network.solve_requests, 2);
        assert!(s.network.calc_voltage_bases);
        assert_eq!(s.network.vsources[0].frequency_hz, 50.0);
        for bad in [
            "set controlmode=time",
            "set mode=daily",
            "set maxiter=0",
            "set bogus=1",
        ] {
            let e = read(&format!("new circuit.c\n{bad}")).unwrap_err();
            assert_eq!(e.line(), 2, "{bad}: {e}");
        }
        assert!(matches!(
            read("set voltagebases=[1]").unwrap_err(),
            DssError::NoCircuit { line: 1, .. }
        ));
    }
}
