//! The command interpreter: runs a script line by line, keeps the element store, the
//! active element, the working directory for `Redirect`/`Compile`, the options, and at
//! the end builds the [`Network`].

use super::elements::{self, find_prop, Class, Finished, State};
use super::geometry;
use super::lex::{self, Token};
use super::line_constants::EarthModel;
use super::{DssError, DssScript, DssWarning};
use crate::network::{ControlMode, LoadShapeRefs, Network, Options};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Deepest `Redirect`/`Compile` nesting accepted.
const MAX_DEPTH: usize = 64;

/// OpenDSS's default candidate voltage bases of a new circuit, kV.
const DEFAULT_VOLTAGE_BASES: [f64; 7] = [0.208, 0.48, 12.47, 24.9, 34.5, 115.0, 230.0];

/// Commands that only report, plot or export: skipped with a warning.
const OUTPUT_ONLY: &[&str] = &[
    "show",
    "export",
    "plot",
    "visualize",
    "summary",
    "sample",
    "interpolate",
    "dump",
    "totals",
    "help",
    "?",
    "makebuslist",
    "reprocessbuses",
    "addbusmarker",
    "clearbusmarkers",
    "reset",
    "fileedit",
    "formedit",
    "closedi",
    "voltages",
    "currents",
    "powers",
    "seqvoltages",
    "seqcurrents",
    "seqpowers",
    "losses",
    "phaselosses",
    "cktlosses",
    "capacity",
    "classes",
    "userclasses",
    "zsc",
    "zsc10",
    "zscrefresh",
    "ysc",
    "puvoltages",
    "varvalues",
    "varnames",
    "vdiff",
    "about",
    "nodelist",
    "get",
    "uuids",
    "cleanup",
    "panel",
    "top",
    "di_plot",
    "comparecases",
    "yearlycurves",
    "nodediff",
    "obfuscate",
    "guids",
    "quit",
    "exit",
    "buildy",
    "init",
];

/// `Set` options this reader honours, then the ones it accepts and ignores (OpenDSS
/// order is not needed: abbreviations take the first match in this list).
const SET_OPTIONS: &[&str] = &[
    "defaultbasefrequency",
    "voltagebases",
    "controlmode",
    "maxcontroliter",
    "maxiterations",
    "maxiter",
    "tolerance",
    "loadmult",
    "mode",
    "frequency",
    "datapath",
    "loadmodel",
    "cktmodel",
    "algorithm",
    "earthmodel",
    "miniterations",
    "hour",
    "sec",
    "time",
];

/// `Set` options with no effect on a snapshot solution: accepted with a warning.
const SET_IGNORED: &[&str] = &[
    "casename",
    "editor",
    "markswitches",
    "markcapacitors",
    "markregulators",
    "marktransformers",
    "markpvsystems",
    "markstorage",
    "markfuses",
    "markreclosers",
    "markrelays",
    "showexport",
    "normvminpu",
    "normvmaxpu",
    "emergvminpu",
    "emergvmaxpu",
    "demandinterval",
    "overloadreport",
    "voltexceptionreport",
    "keeplist",
    "ueweight",
    "lossweight",
    "ueregs",
    "lossregs",
    "trapezoidal",
    "number",
    "stepsize",
    "year",
    "loadshapeclass",
    "defaultdaily",
    "defaultyearly",
    "genmult",
    "allowduplicates",
    "zonelock",
    "log",
    "tracecontrol",
    "nodewidth",
    "switchmarkercode",
    "random",
    "genkw",
    "genpf",
    "capkvar",
    "pricesignal",
    "pricecurve",
    "allocationfactors",
    "cfactors",
    "sampleenergymeters",
];

/// Where a command was read.
#[derive(Debug, Clone)]
pub(crate) struct Loc {
    pub file: PathBuf,
    pub line: usize,
}

/// One element of the store.
struct Elem {
    class: Class,
    name: String,
    loc: Loc,
    state: State,
}

/// Interpreter state.
pub(crate) struct Reader {
    top: PathBuf,
    circuit: Option<String>,
    options: Options,
    default_base_freq: f64,
    elems: Vec<Elem>,
    index: HashMap<(Class, String), usize>,
    active: Option<usize>,
    active_class: Option<Class>,
    bus_kv_base: HashMap<String, f64>,
    bus_coords: HashMap<String, (f64, f64)>,
    /// `Set EarthModel`: the earth model new lines get.
    earth_model: EarthModel,
    /// The earth model of each line geometry, fixed at its first use by a line.
    geometry_earth: std::cell::RefCell<HashMap<String, EarthModel>>,
    calc_vbases: bool,
    solves: usize,
    warnings: Vec<DssWarning>,
    cwd: PathBuf,
    depth: usize,
}

fn lower(s: &str) -> String {
    s.trim().to_ascii_lowercase()
}

/// A bad property value of `element` at `loc`.
fn bad_value(
    loc: &Loc,
    element: &str,
    prop: &'static str,
    tok: &Token,
    reason: String,
) -> DssError {
    DssError::BadValue {
        file: loc.file.clone(),
        line: loc.line,
        element: element.to_string(),
        property: prop,
        value: excerpt(&tok.value).into(),
        reason,
    }
}

/// A short excerpt of a line for error messages.
fn excerpt(s: &str) -> String {
    let t: String = s.chars().take(60).collect();
    if t.len() < s.len() {
        format!("{t}...")
    } else {
        t
    }
}

impl Reader {
    /// A reader whose relative paths start from `cwd`; `top` names the script.
    pub fn new(top: &Path, cwd: &Path) -> Self {
        Self {
            top: top.to_path_buf(),
            circuit: None,
            options: Options::default(),
            default_base_freq: 60.0,
            elems: Vec::new(),
            index: HashMap::new(),
            active: None,
            active_class: None,
            bus_kv_base: HashMap::new(),
            bus_coords: HashMap::new(),
            earth_model: EarthModel::Deri,
            geometry_earth: Default::default(),
            calc_vbases: false,
            solves: 0,
            warnings: Vec::new(),
            cwd: cwd.to_path_buf(),
            depth: 0,
        }
    }

    fn warn(&mut self, loc: &Loc, message: impl Into<String>) {
        self.warnings.push(DssWarning {
            file: loc.file.clone(),
            line: loc.line,
            message: message.into(),
        });
    }

    fn syntax(loc: &Loc, token: &str, message: impl Into<String>) -> DssError {
        DssError::Syntax {
            file: loc.file.clone(),
            line: loc.line,
            token: excerpt(token),
            message: message.into(),
        }
    }

    fn no_circuit(loc: &Loc, token: &str) -> DssError {
        DssError::NoCircuit {
            file: loc.file.clone(),
            line: loc.line,
            token: excerpt(token),
        }
    }

    /// Reads and runs a file; `from` is the `Redirect` that asked for it.
    pub fn run_file(&mut self, path: &Path, from: Option<&Loc>) -> Result<(), DssError> {
        let (file, line) = match from {
            Some(l) => (l.file.clone(), l.line),
            None => (path.to_path_buf(), 0),
        };
        if self.depth >= MAX_DEPTH {
            return Err(DssError::TooDeep {
                file,
                line,
                path: path.to_path_buf(),
            });
        }
        let bytes = std::fs::read(path).map_err(|e| DssError::File {
            file,
            line,
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let text = String::from_utf8_lossy(&bytes);
        self.depth += 1;
        let r = self.run_text(&text, path);
        self.depth -= 1;
        r
    }

    /// Runs script text read from `file`.
    pub fn run_text(&mut self, text: &str, file: &Path) -> Result<(), DssError> {
        for sl in lex::logical_lines(text) {
            let loc = Loc {
                file: file.to_path_buf(),
                line: sl.line,
            };
            self.command(&sl.text, &loc)?;
        }
        Ok(())
    }

    fn command(&mut self, text: &str, loc: &Loc) -> Result<(), DssError> {
        let tokens = |s: &str| lex::tokenize(s).map_err(|m| Self::syntax(loc, text, m));
        if let Some(rest) = text.strip_prefix('~') {
            let params = tokens(rest)?;
            return self.more(&params, loc, "~");
        }
        let toks = tokens(text)?;
        let Some(first) = toks.first() else {
            return Ok(());
        };
        let rest = &toks[1..];
        if let Some(name) = &first.name {
            if let Some((spec, prop)) = name.rsplit_once('.') {
                return self.short_form(spec, prop, first, rest, loc);
            }
            return Err(DssError::UnknownCommand {
                file: loc.file.clone(),
                line: loc.line,
                command: name.clone(),
            });
        }
        let cmd = lower(&first.value);
        match cmd.as_str() {
            "new" => self.new_cmd(rest, loc),
            "edit" => self.edit_cmd(rest, loc),
            "more" | "m" | "~" => self.more(rest, loc, &cmd),
            "select" => {
                let idx = self.target(rest, loc, "Select")?;
                self.active = Some(idx);
                self.active_class = Some(self.elems[idx].class);
                Ok(())
            }
            "redirect" => self.redirect(rest, loc, false),
            "compile" => self.redirect(rest, loc, true),
            "cd" => {
                let name = self.file_arg(rest, loc, "cd")?;
                let dir = self.resolve(&name, loc)?;
                if !dir.is_dir() {
                    return Err(DssError::File {
                        file: loc.file.clone(),
                        line: loc.line,
                        path: dir,
                        reason: "not a directory".into(),
                    });
                }
                self.cwd = dir;
                Ok(())
            }
            "set" => self.set_cmd(rest, loc),
            "clear" | "clearall" => {
                self.clear();
                Ok(())
            }
            "batchedit" => self.batch_edit(rest, loc),
            "calcvoltagebases" | "calcv" => {
                if self.circuit.is_none() {
                    return Err(Self::no_circuit(loc, text));
                }
                self.calc_vbases = true;
                Ok(())
            }
            "setkvbase" => self.setkvbase(rest, loc, text),
            "solve" => {
                if self.circuit.is_none() {
                    return Err(Self::no_circuit(loc, text));
                }
                self.set_cmd(rest, loc)?;
                self.solves += 1;
                Ok(())
            }
            "open" | "close" => self.open_close(rest, loc, cmd == "open"),
            "disable" | "enable" => {
                let idx = self.target(rest, loc, &cmd)?;
                self.elems[idx].state.set_enabled(cmd == "enable");
                Ok(())
            }
            "buscoords" | "latlongcoords" => self.bus_coords(rest, loc, cmd == "latlongcoords"),
            c if OUTPUT_ONLY.contains(&c) => {
                self.warn(loc, format!("output command `{}` skipped", first.value));
                Ok(())
            }
            _ => Err(DssError::UnknownCommand {
                file: loc.file.clone(),
                line: loc.line,
                command: first.value.clone(),
            }),
        }
    }

    /// `BatchEdit <class>.<pattern> properties`: edits every element of the class whose
    /// name matches the pattern (OpenDSS's regular expression, matched anywhere in the
    /// name, case-insensitive; `.` any character, `*` any repetition of the previous
    /// item, `^` and `$` anchors).
    fn batch_edit(&mut self, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        let first = params
            .first()
            .ok_or_else(|| Self::syntax(loc, "BatchEdit", "expected <class>.<pattern>"))?;
        let (c, pattern) = first
            .value
            .split_once('.')
            .ok_or_else(|| Self::syntax(loc, &first.value, "expected <class>.<pattern>"))?;
        let class = self.class_of(&lower(c), loc)?;
        let pattern = lower(pattern);
        let targets: Vec<usize> = self
            .elems
            .iter()
            .enumerate()
            .filter(|(_, e)| e.class == class && lex::pattern_matches(&pattern, &e.name))
            .map(|(i, _)| i)
            .collect();
        if targets.is_empty() {
            self.warn(
                loc,
                format!("BatchEdit {}: no element matches", first.value),
            );
        }
        for idx in targets {
            self.edit(idx, &params[1..], loc)?;
        }
        Ok(())
    }

    fn clear(&mut self) {
        let keep = Reader::new(&self.top, &self.cwd);
        let warnings = std::mem::take(&mut self.warnings);
        let (freq, depth) = (self.default_base_freq, self.depth);
        *self = keep;
        self.warnings = warnings;
        self.default_base_freq = freq;
        self.depth = depth;
    }

    /// `class.name` to a class and lower-case name; no class: the last class used.
    fn split_spec(&self, spec: &str, loc: &Loc) -> Result<(String, String), DssError> {
        let spec = spec.trim();
        let (c, n) = match spec.split_once('.') {
            Some((c, n)) => (lower(c), lower(n)),
            None => match self.active_class {
                Some(c) => (c.name().to_ascii_lowercase(), lower(spec)),
                None => {
                    return Err(Self::syntax(
                        loc,
                        spec,
                        "expected <class>.<name> (no class was used before)",
                    ))
                }
            },
        };
        if n.is_empty() || c.is_empty() {
            return Err(Self::syntax(loc, spec, "expected <class>.<name>"));
        }
        Ok((c, n))
    }

    fn class_of(&self, c: &str, loc: &Loc) -> Result<Class, DssError> {
        Class::parse(c).ok_or_else(|| DssError::UnknownClass {
            file: loc.file.clone(),
            line: loc.line,
            class: c.to_string(),
        })
    }

    /// The existing element named by `spec` (`circuit.x` is the circuit's source).
    fn find(&self, spec: &str, loc: &Loc) -> Result<usize, DssError> {
        let (c, n) = self.split_spec(spec, loc)?;
        let (class, name) = if c == "circuit" {
            (Class::Vsource, "source".to_string())
        } else {
            (self.class_of(&c, loc)?, n)
        };
        self.index
            .get(&(class, name.clone()))
            .copied()
            .ok_or_else(|| DssError::UnknownElement {
                file: loc.file.clone(),
                line: loc.line,
                element: format!("{}.{}", class.name(), name),
            })
    }

    /// The element named by the first parameter of a command.
    fn target(&self, params: &[Token], loc: &Loc, cmd: &str) -> Result<usize, DssError> {
        let first = params
            .first()
            .ok_or_else(|| Self::syntax(loc, cmd, "expected <class>.<name>"))?;
        self.find(&first.value, loc)
    }

    fn add(&mut self, class: Class, name: &str, loc: &Loc) -> usize {
        let mut state = State::new(class, self.default_base_freq);
        if let State::Line(l) = &mut state {
            l.earth_model = self.earth_model;
        }
        self.elems.push(Elem {
            class,
            name: name.to_string(),
            loc: loc.clone(),
            state,
        });
        let idx = self.elems.len() - 1;
        self.index.insert((class, name.to_string()), idx);
        idx
    }

    fn new_cmd(&mut self, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        let first = params
            .first()
            .ok_or_else(|| Self::syntax(loc, "New", "expected <class>.<name>"))?;
        if let Some(n) = &first.name {
            if lower(n) != "object" {
                return Err(Self::syntax(
                    loc,
                    n,
                    "expected <class>.<name> or object=<class>.<name>",
                ));
            }
        }
        let (c, name) = self.split_spec(&first.value, loc)?;
        let rest = &params[1..];
        if c == "circuit" {
            return self.new_circuit(&name, rest, loc);
        }
        let class = self.class_of(&c, loc)?;
        if class.needs_circuit() && self.circuit.is_none() {
            return Err(Self::no_circuit(loc, &format!("New {}", first.value)));
        }
        self.active_class = Some(class);
        let idx = match self.index.get(&(class, name.clone())) {
            Some(&i) => {
                self.warn(
                    loc,
                    format!(
                        "{}.{name} is defined again; the new properties edit it",
                        class.name()
                    ),
                );
                i
            }
            None => {
                if let Class::Ignored(n) = class {
                    self.warn(
                        loc,
                        match n {
                            "Fuse" | "Recloser" | "Relay" => format!(
                                "{n}.{name} read, not acting: protection does not operate in a power flow"
                            ),
                            _ => format!("{n}.{name} ignored: no effect on a snapshot power flow"),
                        },
                    );
                }
                self.add(class, &name, loc)
            }
        };
        self.active = Some(idx);
        self.edit(idx, rest, loc)
    }

    fn new_circuit(&mut self, name: &str, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        if self.circuit.is_some() {
            return Err(DssError::Unsupported {
                file: loc.file.clone(),
                line: loc.line,
                element: format!("Circuit.{name}"),
                what: "a second circuit in one script (use Clear first)".into(),
            });
        }
        self.circuit = Some(name.to_string());
        self.options = Options {
            base_frequency_hz: self.default_base_freq,
            voltage_bases_kv: DEFAULT_VOLTAGE_BASES.to_vec(),
            ..Options::default()
        };
        let idx = self.add(Class::Vsource, "source", loc);
        if let State::Vsource(v) = &mut self.elems[idx].state {
            v.bus1 = lex::bus("sourcebus").ok();
        }
        self.active = Some(idx);
        self.active_class = Some(Class::Vsource);
        self.edit(idx, params, loc)
    }

    fn edit_cmd(&mut self, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        let idx = self.target(params, loc, "Edit")?;
        self.active = Some(idx);
        self.active_class = Some(self.elems[idx].class);
        self.edit(idx, &params[1..], loc)
    }

    fn more(&mut self, params: &[Token], loc: &Loc, cmd: &str) -> Result<(), DssError> {
        let idx = self
            .active
            .ok_or_else(|| Self::syntax(loc, cmd, "no active element to continue"))?;
        self.edit(idx, params, loc)
    }

    fn short_form(
        &mut self,
        spec: &str,
        prop: &str,
        first: &Token,
        rest: &[Token],
        loc: &Loc,
    ) -> Result<(), DssError> {
        let idx = self.find(spec, loc)?;
        self.active = Some(idx);
        self.active_class = Some(self.elems[idx].class);
        let mut params = Vec::with_capacity(rest.len() + 1);
        params.push(Token {
            name: Some(prop.to_string()),
            value: first.value.clone(),
            grouped: first.grouped,
        });
        params.extend(rest.iter().cloned());
        self.edit(idx, &params, loc)
    }

    /// Applies properties to element `idx`, then OpenDSS's end-of-edit recalculation.
    fn edit(&mut self, idx: usize, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        if matches!(self.elems[idx].class, Class::Ignored(_)) {
            return Ok(());
        }
        let mut state = std::mem::replace(&mut self.elems[idx].state, State::Taken);
        let r = self.apply_all(idx, &mut state, params, loc);
        state.end_edit();
        self.elems[idx].state = state;
        r
    }

    fn apply_all(
        &mut self,
        idx: usize,
        state: &mut State,
        params: &[Token],
        loc: &Loc,
    ) -> Result<(), DssError> {
        let class = self.elems[idx].class;
        let element = format!("{}.{}", class.name(), self.elems[idx].name);
        let props = class.props();
        let mut next = 0;
        let mut warns = Vec::new();
        for tok in params {
            let pi = match &tok.name {
                Some(n) => {
                    find_prop(props, &lower(n)).ok_or_else(|| DssError::UnknownProperty {
                        file: loc.file.clone(),
                        line: loc.line,
                        element: element.clone(),
                        property: n.clone(),
                    })?
                }
                None if next < props.len() => next,
                None => {
                    return Err(Self::syntax(
                        loc,
                        &tok.value,
                        format!("more positional values than {element} has properties"),
                    ))
                }
            };
            next = pi + 1;
            let prop = props[pi];
            let bad = |reason: String| bad_value(loc, &element, prop, tok, reason);
            match prop {
                "like" => {
                    let other = lower(&tok.value);
                    let &o = self.index.get(&(class, other.clone())).ok_or_else(|| {
                        DssError::UnknownElement {
                            file: loc.file.clone(),
                            line: loc.line,
                            element: format!("{}.{other}", class.name()),
                        }
                    })?;
                    if o != idx {
                        *state = self.elems[o].state.clone();
                    }
                }
                "geometry" | "spacing" | "wires" | "wire" | "cncable" | "tscable" | "cncables"
                | "tscables"
                    if matches!(class, Class::Line | Class::LineGeometry) =>
                {
                    self.conductor_prop(state, prop, tok, loc, &element)?;
                }
                "xfmrcode" if class == Class::Transformer => {
                    let code = lower(&tok.value);
                    let found = match self.object_state(Class::XfmrCode, &code, loc)? {
                        State::Transformer(x) => x.clone(),
                        _ => return Err(bad("not an XfmrCode".into())),
                    };
                    if let State::Transformer(x) = state {
                        x.fetch_code(&found);
                    }
                }
                "daily" | "yearly" | "duty"
                    if matches!(
                        class,
                        Class::Load | Class::Generator | Class::PvSystem | Class::Storage
                    ) =>
                {
                    self.shape_ref(state, prop, &lower(&tok.value), &mut warns);
                }
                "effcurve" | "p-tcurve" if class == Class::PvSystem => {
                    let name = lower(&tok.value);
                    let curve = if name.is_empty() {
                        None
                    } else {
                        match self.object_state(Class::XyCurve, &name, loc)? {
                            State::XyCurve(c) => Some(
                                c.points()
                                    .map_err(|r| bad(format!("XYcurve.{name}: {r}")))?,
                            ),
                            _ => return Err(bad("not an XYcurve".into())),
                        }
                    };
                    if let State::Pv(pv) = state {
                        pv.set_curve(prop == "effcurve", curve);
                    }
                }
                "mult" | "pmult" | "qmult" | "hour" if class == Class::LoadShape => {
                    let v = self.shape_values(tok, loc, &element, prop)?;
                    if let State::Shape(sh) = state {
                        match prop {
                            "qmult" => sh.q = Some(v),
                            "hour" => sh.hours = v,
                            _ => sh.p = v,
                        }
                    }
                }
                "csvfile" | "sngfile" | "dblfile" | "pqcsvfile" if class == Class::LoadShape => {
                    return Err(DssError::Unsupported {
                        file: loc.file.clone(),
                        line: loc.line,
                        element: element.clone(),
                        what: format!("LoadShape `{prop}` (use mult=(file=...))"),
                    });
                }
                "linecode" if class == Class::Line => {
                    let code = lower(&tok.value);
                    if code.is_empty() {
                        return Err(bad("a line code name is required".into()));
                    }
                    let found = self
                        .index
                        .get(&(Class::LineCode, code.clone()))
                        .and_then(|&c| match &self.elems[c].state {
                            State::LineCode(s) => Some(s.clone()),
                            _ => None,
                        });
                    let Some(lc) = found else {
                        return Err(DssError::MissingLineCode {
                            file: loc.file.clone(),
                            line: loc.line,
                            element: element.clone(),
                            linecode: code,
                        });
                    };
                    if let State::Line(l) = state {
                        l.fetch_linecode(&code, &lc, &mut warns);
                    }
                }
                _ => state.apply(prop, tok, &mut warns).map_err(|e| match e {
                    elements::PropErr::Bad(r) => bad(r),
                    elements::PropErr::Bus(r) => DssError::BadBus {
                        file: loc.file.clone(),
                        line: loc.line,
                        element: element.clone(),
                        property: prop,
                        spec: excerpt(&tok.value).into(),
                        reason: r,
                    },
                    elements::PropErr::Unsupported(w) => DssError::Unsupported {
                        file: loc.file.clone(),
                        line: loc.line,
                        element: element.clone(),
                        what: w,
                    },
                })?,
            }
            for w in warns.drain(..) {
                self.warn(loc, format!("{element}: {w}"));
            }
        }
        Ok(())
    }

    /// `daily=`, `yearly=`, `duty=` of a load, generator, PVSystem or storage element: the
    /// name is kept with the element; a load given a shape with `UseActual=yes` takes the
    /// shape's peak kW (and kvar) now, as OpenDSS does when the property is set.
    fn shape_ref(&self, state: &mut State, prop: &str, name: &str, warns: &mut Vec<String>) {
        let refs = match state {
            State::Load(l) => &mut l.shapes,
            State::Generator(g) => &mut g.shapes,
            State::Pv(p) => p.shapes_mut(),
            State::Storage(s) => s.shapes_mut(),
            _ => return,
        };
        let slot = match prop {
            "daily" => &mut refs.daily,
            "yearly" => &mut refs.yearly,
            _ => &mut refs.duty,
        };
        if name.is_empty() {
            *slot = None;
            return;
        }
        *slot = Some(name.to_string());
        match self.index.get(&(Class::LoadShape, name.to_string())) {
            None => warns.push(format!("{prop} load shape `{name}` is not defined")),
            Some(&i) => {
                if let (State::Shape(sh), State::Load(l)) = (&self.elems[i].state, state) {
                    if sh.use_actual() {
                        let (p, q) = sh.max_p_and_q(name);
                        l.set_from_shape(p, q);
                    }
                }
            }
        }
    }

    /// The values of a load shape's `mult`, `qmult` or `hour`: an array, or
    /// `(file=name)` (one value a line, the first on the line), `(sngfile=name)` or
    /// `(dblfile=name)` (32- or 64-bit little-endian floats).
    fn shape_values(
        &mut self,
        tok: &Token,
        loc: &Loc,
        element: &str,
        prop: &'static str,
    ) -> Result<Vec<f64>, DssError> {
        let bad = |reason: String| bad_value(loc, element, prop, tok, reason);
        let v = tok.value.trim();
        let lv = v.to_ascii_lowercase();
        let kind = ["file", "sngfile", "dblfile"].into_iter().find_map(|k| {
            let rest = lv.strip_prefix(k)?.trim_start();
            rest.starts_with('=').then_some(k)
        });
        let Some(kind) = kind else {
            return lex::nums(v).map_err(bad);
        };
        let eq = v.find('=').unwrap_or(0);
        let fname = v[eq + 1..].trim().trim_matches(|c| c == '"' || c == '\'');
        let path = self.resolve(fname, loc)?;
        let io = |e: std::io::Error| DssError::File {
            file: loc.file.clone(),
            line: loc.line,
            path: path.clone(),
            reason: e.to_string(),
        };
        let bytes = std::fs::read(&path).map_err(io)?;
        let width = match kind {
            "sngfile" => 4,
            "dblfile" => 8,
            _ => 0,
        };
        if width > 0 {
            if bytes.len() % width != 0 {
                return Err(bad(format!(
                    "{}: {} bytes is not a whole number of {width}-byte values",
                    path.display(),
                    bytes.len()
                )));
            }
            return Ok(bytes
                .chunks_exact(width)
                .map(|c| match c.try_into() {
                    Ok(b4) if width == 4 => f32::from_le_bytes(b4) as f64,
                    _ => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
                })
                .collect());
        }
        let text = String::from_utf8_lossy(&bytes);
        let mut out = Vec::new();
        for (k, line) in text.lines().enumerate() {
            let Some(first) = line
                .split(|c: char| c.is_whitespace() || c == ',')
                .find(|w| !w.is_empty())
            else {
                continue;
            };
            let x = lex::num(first)
                .map_err(|r| bad(format!("{} line {}: `{first}`: {r}", path.display(), k + 1)))?;
            out.push(x);
        }
        Ok(out)
    }

    /// The state of the general object `class.name` (lower case) or an error naming it.
    fn object_state(&self, class: Class, name: &str, loc: &Loc) -> Result<&State, DssError> {
        self.index
            .get(&(class, name.to_string()))
            .map(|&i| &self.elems[i].state)
            .ok_or_else(|| DssError::UnknownElement {
                file: loc.file.clone(),
                line: loc.line,
                element: format!("{}.{name}", class.name()),
            })
    }

    /// `geometry=`, `spacing=`, `wires=` of a line and `wire=`, `wires=`, `spacing=` of a
    /// line geometry: the named objects are looked up now, as OpenDSS does.
    fn conductor_prop(
        &self,
        state: &mut State,
        prop: &'static str,
        tok: &Token,
        loc: &Loc,
        element: &str,
    ) -> Result<(), DssError> {
        let bad = |reason: String| bad_value(loc, element, prop, tok, reason);
        let names: Vec<String> = lex::items(&tok.value).iter().map(|n| lower(n)).collect();
        if names.is_empty() {
            return Err(bad("a name is required".into()));
        }
        let data_class = match prop {
            "cncable" | "cncables" => Class::CnData,
            "tscable" | "tscables" => Class::TsData,
            _ => Class::WireData,
        };
        let wires = || -> Result<Vec<geometry::WireSi>, DssError> {
            names
                .iter()
                .map(|n| match self.object_state(data_class, n, loc)? {
                    State::Wire(w) => w
                        .si()
                        .map_err(|r| bad(format!("{}.{n}: {r}", data_class.name()))),
                    _ => Err(bad(format!("`{n}` is not a {}", data_class.name()))),
                })
                .collect()
        };
        let spacing = || match self.object_state(Class::LineSpacing, &names[0], loc)? {
            State::Spacing(s) => Ok(s.as_ref().clone()),
            _ => Err(bad("not a LineSpacing".into())),
        };
        match (state, prop) {
            (State::Line(l), "geometry") => {
                let g = match self.object_state(Class::LineGeometry, &names[0], loc)? {
                    State::Geometry(g) => g
                        .line_conductors()
                        .map_err(|r| bad(format!("LineGeometry.{}: {r}", names[0])))?,
                    _ => return Err(bad("not a LineGeometry".into())),
                };
                // OpenDSS computes a geometry's impedances once, under the earth model in
                // force when a line first uses it, and a line's own `earthmodel=` does not
                // change them (both measured in OpenDSS 0.14.5).
                let earth = self
                    .geometry_earth
                    .borrow_mut()
                    .entry(names[0].clone())
                    .or_insert(self.earth_model)
                    .to_owned();
                l.set_geometry(g, earth);
            }
            (State::Line(l), "spacing") => l.set_spacing(spacing()?),
            (State::Line(l), "wires" | "wire") => l.set_wires(wires()?),
            (State::Line(l), "cncables" | "tscables") => l.set_cables(wires()?),
            (State::Geometry(g), "spacing") => g.set_spacing(&spacing()?),
            (
                State::Geometry(g),
                "wire" | "wires" | "cncable" | "tscable" | "cncables" | "tscables",
            ) => g
                .set_wires(&wires()?, prop.ends_with('s'))
                .map_err(|e| match e {
                    elements::PropErr::Bad(r)
                    | elements::PropErr::Bus(r)
                    | elements::PropErr::Unsupported(r) => bad(r),
                })?,
            _ => {}
        }
        Ok(())
    }

    /// The file name argument of `Redirect`, `Compile`, `BusCoords`, `cd`.
    fn file_arg(&self, params: &[Token], loc: &Loc, cmd: &str) -> Result<String, DssError> {
        match params.first() {
            Some(t) if !t.value.trim().is_empty() => Ok(t.value.trim().to_string()),
            _ => Err(Self::syntax(loc, cmd, "a file name is required")),
        }
    }

    /// A path relative to the working directory; Windows separators are accepted and a
    /// file differing only in letter case is found (scripts come from Windows).
    fn resolve(&mut self, name: &str, loc: &Loc) -> Result<PathBuf, DssError> {
        let name = if cfg!(windows) {
            name.to_string()
        } else {
            name.replace('\\', "/")
        };
        let p = Path::new(&name);
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.cwd.join(p)
        };
        if p.exists() {
            return Ok(p);
        }
        if let (Some(dir), Some(fname)) = (p.parent(), p.file_name()) {
            let want = fname.to_string_lossy().to_lowercase();
            if let Ok(rd) = std::fs::read_dir(dir) {
                for e in rd.flatten() {
                    if e.file_name().to_string_lossy().to_lowercase() == want {
                        let found = e.path();
                        self.warn(
                            loc,
                            format!("`{}` found as `{}`", p.display(), found.display()),
                        );
                        return Ok(found);
                    }
                }
            }
        }
        Err(DssError::File {
            file: loc.file.clone(),
            line: loc.line,
            path: p,
            reason: "no such file".into(),
        })
    }

    /// `Redirect` runs a file from its own directory and comes back; `Compile` stays in
    /// the compiled file's directory afterwards, as OpenDSS does.
    fn redirect(&mut self, params: &[Token], loc: &Loc, compile: bool) -> Result<(), DssError> {
        let name = self.file_arg(params, loc, if compile { "Compile" } else { "Redirect" })?;
        let path = self.resolve(&name, loc)?;
        let saved = self.cwd.clone();
        self.cwd = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let r = self.run_file(&path, Some(loc));
        if !compile {
            self.cwd = saved;
        }
        r
    }

    fn set_cmd(&mut self, params: &[Token], loc: &Loc) -> Result<(), DssError> {
        for tok in params {
            let Some(n) = &tok.name else {
                return Err(Self::syntax(loc, &tok.value, "Set expects name=value"));
            };
            let key = lower(n);
            let all = || SET_OPTIONS.iter().chain(SET_IGNORED.iter());
            let opt = all()
                .find(|o| **o == key)
                .or_else(|| all().find(|o| !key.is_empty() && o.starts_with(key.as_str())))
                .copied();
            let Some(opt) = opt else {
                return Err(DssError::UnknownProperty {
                    file: loc.file.clone(),
                    line: loc.line,
                    element: "Set".into(),
                    property: n.clone(),
                });
            };
            self.set_option(opt, tok, loc)?;
        }
        Ok(())
    }

    fn set_option(&mut self, opt: &'static str, tok: &Token, loc: &Loc) -> Result<(), DssError> {
        let bad = |reason: &str| DssError::BadValue {
            file: loc.file.clone(),
            line: loc.line,
            element: "Set".into(),
            property: opt,
            value: excerpt(&tok.value).into(),
            reason: reason.to_string(),
        };
        let unsupported = |what: String| DssError::Unsupported {
            file: loc.file.clone(),
            line: loc.line,
            element: format!("Set {opt}"),
            what,
        };
        let v = lower(&tok.value);
        let number = || lex::scalar(&tok.value, tok.grouped).map_err(|e| bad(&e));
        let count = || match lex::int(&tok.value) {
            Ok(i) if i >= 1 => Ok(i as usize),
            _ => Err(bad("must be a positive integer")),
        };
        if opt == "defaultbasefrequency" {
            let f = number()?;
            if f <= 0.0 {
                return Err(bad("must be positive"));
            }
            self.default_base_freq = f;
            if self.circuit.is_some() {
                self.options.base_frequency_hz = f;
            }
            return Ok(());
        }
        if SET_IGNORED.contains(&opt) || opt == "algorithm" {
            self.warn(
                loc,
                format!("Set {opt} ignored (no effect on a snapshot here)"),
            );
            return Ok(());
        }
        if opt == "miniterations" {
            // OpenDSS's least number of iterations (default 2): gfems always makes at least
            // one more iteration than needed to see the change fall below the tolerance.
            let n = count()?;
            self.warn(
                loc,
                format!(
                    "Set MinIterations={n}: gfems stops at the first iteration within tolerance"
                ),
            );
            return Ok(());
        }
        if opt == "earthmodel" {
            self.earth_model = EarthModel::parse(&tok.value)
                .ok_or_else(|| bad("expected carson, fullcarson or deri"))?;
            return Ok(());
        }
        if opt == "datapath" {
            let dir = self.resolve(&tok.value, loc)?;
            self.cwd = dir;
            return Ok(());
        }
        if self.circuit.is_none() {
            return Err(Self::no_circuit(loc, &format!("Set {opt}")));
        }
        let prefix_of = |word: &str| !v.is_empty() && word.starts_with(v.as_str());
        match opt {
            "voltagebases" => {
                let kv = lex::nums(&tok.value).map_err(|e| bad(&e))?;
                if kv.iter().any(|&k| k <= 0.0) {
                    return Err(bad("voltage bases must be positive"));
                }
                self.options.voltage_bases_kv = kv;
            }
            "controlmode" => {
                self.options.control_mode = if prefix_of("static") {
                    ControlMode::Static
                } else if prefix_of("event") {
                    ControlMode::Event
                } else if prefix_of("off") {
                    ControlMode::Off
                } else if prefix_of("time") || prefix_of("multirate") {
                    return Err(unsupported(format!("ControlMode={}", tok.value)));
                } else {
                    return Err(bad("expected static, event or off"));
                };
            }
            // OpenDSS's solution time: `Hour` the whole hours, `Sec` the seconds into the
            // hour, `Time=(h s)` both.
            "hour" | "sec" | "time" => {
                let vals = lex::nums(&tok.value).map_err(|e| bad(&e))?;
                let (h0, s0) = (
                    self.options.hour_h.trunc(),
                    self.options.hour_h.fract() * 3600.0,
                );
                let (h, s) = match (opt, vals.as_slice()) {
                    ("hour", [h]) => (h.trunc(), s0),
                    ("sec", [s]) => (h0, *s),
                    ("time", [h, s]) => (h.trunc(), *s),
                    _ => return Err(bad("expected a number (Time: hour and seconds)")),
                };
                self.options.hour_h = h + s / 3600.0;
            }
            "maxcontroliter" => self.options.max_control_iter = count()?,
            "maxiterations" | "maxiter" => self.options.max_iter = count()?,
            "tolerance" => {
                let t = number()?;
                if t <= 0.0 {
                    return Err(bad("must be positive"));
                }
                self.options.tolerance_pu = t;
            }
            "loadmult" => {
                let m = number()?;
                if m < 0.0 {
                    return Err(bad("must not be negative"));
                }
                self.options.load_mult = m;
            }
            "mode" if !(v.len() >= 4 && "snapshot".starts_with(v.as_str())) => {
                return Err(unsupported(format!(
                    "solution mode `{}` (only snapshot)",
                    tok.value
                )));
            }
            "frequency" => {
                let f = number()?;
                if (f - self.options.base_frequency_hz).abs() > 1e-9 {
                    return Err(unsupported(format!(
                        "solution frequency {f} Hz other than the base frequency"
                    )));
                }
            }
            "loadmodel" if !prefix_of("powerflow") => {
                return Err(unsupported(format!("LoadModel={}", tok.value)));
            }
            "cktmodel" if !prefix_of("multiphase") => {
                return Err(unsupported(format!("CktModel={}", tok.value)));
            }
            _ => {}
        }
        Ok(())
    }

    fn setkvbase(&mut self, params: &[Token], loc: &Loc, text: &str) -> Result<(), DssError> {
        if self.circuit.is_none() {
            return Err(Self::no_circuit(loc, text));
        }
        const P: &[&str] = &["bus", "kvll", "kvln"];
        let (mut bus, mut kv) = (None, None);
        let mut next = 0;
        for tok in params {
            let pi = match &tok.name {
                Some(n) => find_prop(P, &lower(n)).ok_or_else(|| DssError::UnknownProperty {
                    file: loc.file.clone(),
                    line: loc.line,
                    element: "SetkVBase".into(),
                    property: n.clone(),
                })?,
                None if next < P.len() => next,
                None => return Err(Self::syntax(loc, &tok.value, "too many values")),
            };
            next = pi + 1;
            let bad = |reason: String| DssError::BadValue {
                file: loc.file.clone(),
                line: loc.line,
                element: "SetkVBase".into(),
                property: P[pi],
                value: excerpt(&tok.value).into(),
                reason,
            };
            match pi {
                0 => bus = Some(lex::bus(&tok.value).map_err(bad)?.name),
                1 => kv = Some(lex::num(&tok.value).map_err(bad)?),
                _ => kv = Some(lex::num(&tok.value).map_err(bad)? * 3f64.sqrt()),
            }
        }
        match (bus, kv) {
            (Some(b), Some(k)) if k > 0.0 => {
                self.bus_kv_base.insert(b, k);
                Ok(())
            }
            _ => Err(Self::syntax(
                loc,
                text,
                "expected bus=<name> kVLL=<kV> (or kVLN=)",
            )),
        }
    }

    fn open_close(&mut self, params: &[Token], loc: &Loc, open: bool) -> Result<(), DssError> {
        let cmd = if open { "Open" } else { "Close" };
        let idx = self.target(params, loc, cmd)?;
        let (mut terminal, mut conductor) = (1i64, 0i64);
        const P: &[&str] = &["object", "terminal", "conductor"];
        let mut next = 1;
        for tok in &params[1..] {
            let pi = match &tok.name {
                Some(n) => find_prop(P, &lower(n)).ok_or_else(|| DssError::UnknownProperty {
                    file: loc.file.clone(),
                    line: loc.line,
                    element: cmd.into(),
                    property: n.clone(),
                })?,
                None if next < P.len() => next,
                None => return Err(Self::syntax(loc, &tok.value, "too many values")),
            };
            next = pi + 1;
            let v = lex::int(&tok.value).map_err(|r| DssError::BadValue {
                file: loc.file.clone(),
                line: loc.line,
                element: cmd.into(),
                property: P[pi],
                value: excerpt(&tok.value).into(),
                reason: r,
            });
            match pi {
                1 => terminal = v?,
                2 => conductor = v?,
                _ => return Err(Self::syntax(loc, &tok.value, "the element is given first")),
            }
        }
        let e = &mut self.elems[idx];
        let element = format!("{}.{}", e.class.name(), e.name);
        let unsupported = |what: &str| DssError::Unsupported {
            file: loc.file.clone(),
            line: loc.line,
            element: element.clone(),
            what: what.to_string(),
        };
        match &mut e.state {
            State::Line(l) => {
                if conductor != 0 {
                    return Err(unsupported("opening or closing a single conductor"));
                }
                if !(1..=2).contains(&terminal) {
                    return Err(DssError::BadValue {
                        file: loc.file.clone(),
                        line: loc.line,
                        element: element.clone(),
                        property: "terminal",
                        value: terminal.to_string().into(),
                        reason: "a line has terminals 1 and 2".into(),
                    });
                }
                l.closed[terminal as usize - 1] = !open;
                Ok(())
            }
            State::Ignored => Ok(()),
            _ => Err(unsupported("Open/Close of elements other than lines")),
        }
    }

    fn bus_coords(&mut self, params: &[Token], loc: &Loc, latlong: bool) -> Result<(), DssError> {
        let name = self.file_arg(params, loc, "BusCoords")?;
        let path = self.resolve(&name, loc)?;
        let bytes = std::fs::read(&path).map_err(|e| DssError::File {
            file: loc.file.clone(),
            line: loc.line,
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let text = String::from_utf8_lossy(&bytes);
        for sl in lex::logical_lines(&text) {
            let cl = Loc {
                file: path.clone(),
                line: sl.line,
            };
            let toks = lex::tokenize(&sl.text).map_err(|m| Self::syntax(&cl, &sl.text, m))?;
            if toks.len() < 3 {
                return Err(Self::syntax(&cl, &sl.text, "expected: bus, x, y"));
            }
            let coord = |t: &Token, what: &'static str| {
                lex::num(&t.value).map_err(|r| DssError::BadValue {
                    file: cl.file.clone(),
                    line: cl.line,
                    element: format!("bus {}", lower(&toks[0].value)),
                    property: what,
                    value: excerpt(&t.value).into(),
                    reason: r,
                })
            };
            let (a, b) = (coord(&toks[1], "x")?, coord(&toks[2], "y")?);
            let xy = if latlong { (b, a) } else { (a, b) };
            self.bus_coords.insert(lower(&toks[0].value), xy);
        }
        Ok(())
    }

    /// Builds the network from the final state of every element.
    pub fn finish(mut self) -> Result<DssScript, DssError> {
        let Some(name) = self.circuit.clone() else {
            return Err(DssError::NoCircuit {
                file: self.top.clone(),
                line: 0,
                token: "end of script".into(),
            });
        };
        let mut net = Network::new(&name);
        net.options = self.options.clone();
        let mut warns = Vec::new();
        let mut out_warns = Vec::new();
        let invalid = |e: &Elem, message: String| DssError::Invalid {
            file: e.loc.file.clone(),
            line: e.loc.line,
            element: format!("{}.{}", e.class.name(), e.name),
            message,
        };
        for e in self.elems.iter().filter(|e| e.class != Class::XfmrCode) {
            if let Some(r) = elements::finish(&e.state, &e.name, &mut warns) {
                match r.map_err(|m| invalid(e, m))? {
                    Finished::Line(l) => net.lines.push(l),
                    Finished::Load(l) => {
                        let refs = match &e.state {
                            State::Load(s) => Some(&s.shapes),
                            State::Generator(s) => Some(&s.shapes),
                            State::Pv(s) => Some(s.shapes()),
                            State::Storage(s) => Some(s.shapes()),
                            _ => None,
                        };
                        if let Some(r) = refs.filter(|r| **r != LoadShapeRefs::default()) {
                            net.load_shape_refs.insert(l.name.clone(), r.clone());
                        }
                        net.loads.push(l)
                    }
                    Finished::Capacitor(c) => net.capacitors.push(c),
                    Finished::Transformer(t) => net.transformers.push(t),
                    Finished::Vsource(v) => net.vsources.push(v),
                }
            }
            for w in warns.drain(..) {
                out_warns.push((e.loc.clone(), format!("{}.{}: {w}", e.class.name(), e.name)));
            }
        }
        for e in &self.elems {
            if let State::Shape(sh) = &e.state {
                net.load_shapes.push(sh.finish(&e.name, &mut warns));
                for w in warns.drain(..) {
                    out_warns.push((e.loc.clone(), format!("LoadShape.{}: {w}", e.name)));
                }
            }
        }
        for e in &self.elems {
            if let Some(r) = elements::finish_regcontrol(&e.state, &e.name, &mut net.transformers) {
                net.reg_controls.push(r.map_err(|m| invalid(e, m))?);
            }
        }
        for e in &self.elems {
            if let Some(r) = elements::finish_capcontrol(&e.state, &e.name) {
                let c = r.map_err(|m| invalid(e, m))?;
                if !net.capacitors.iter().any(|k| k.name == c.capacitor) {
                    return Err(invalid(
                        e,
                        format!("capacitor `{}` is not defined", c.capacitor),
                    ));
                }
                net.cap_controls.push(c);
            }
        }
        if net.options.load_mult != 1.0 {
            for e in &self.elems {
                if let State::Load(l) = &e.state {
                    if l.fixed {
                        out_warns.push((
                            e.loc.clone(),
                            format!(
                                "Load.{}: status=fixed/exempt is not kept in the network; LoadMult applies to it",
                                e.name
                            ),
                        ));
                    }
                }
            }
        }
        for (loc, m) in out_warns {
            self.warn(&loc, m);
        }
        net.bus_kv_base = std::mem::take(&mut self.bus_kv_base);
        net.bus_coords = std::mem::take(&mut self.bus_coords);
        net.calc_voltage_bases = self.calc_vbases;
        net.solve_requests = self.solves;
        Ok(DssScript {
            network: net,
            warnings: self.warnings,
        })
    }
}
