//! Capacitor controls (OpenDSS CapControl) in the static control loop.
//!
//! After each converged solution a control reads its monitored terminal: the current of
//! its CT phase over the CT ratio (type current), the voltage of its PT phase over the PT
//! ratio (type voltage; line-line for a delta bank), the reactive power into the terminal
//! in kvar (type kvar), or its power factor on OpenDSS's 0..2 scale (type pf, leading
//! above 1). A bank that is closed switches a step off below the OFF setting (type
//! voltage: above it) and, with steps left, one more on above the ON setting (voltage:
//! below it); an open bank closes above ON (voltage: below). With `VoltOverride` the
//! voltage over the PT ratio closes an open bank below `Vmin` and opens a closed one
//! above `Vmax` first. A switching is queued at its delay (`Delay` on, `DelayOFF` off; a
//! close within `DeadTime` of an opening waits `DeadTime + Delay`) and acts with the
//! regulators' actions of the same smallest delay (see [`super::PowerFlow::solve`]); a
//! control whose condition has gone leaves the queue.

use super::{yprim, CompiledElement, ElementKind, PhasorError, PowerFlow};
use crate::linalg::CMat;
use crate::network::{CapControl, CapControlKind, Capacitor, Connection, MonitoredPhase, Network};
use num_complex::Complex64;

/// A capacitor control bound to its capacitor and monitored element.
#[derive(Debug, Clone)]
pub(crate) struct CompiledCapControl {
    /// Index into the network's capacitor controls.
    pub ctrl: usize,
    /// Index into the network's capacitors.
    pub cap: usize,
    /// Index of the capacitor in `PowerFlow::elements`.
    pub cap_element: usize,
    /// Index of the monitored element in `PowerFlow::elements`.
    monitored: usize,
    /// First conductor of the monitored terminal in the element's primitive.
    offset: usize,
    /// Conductors of the monitored terminal.
    nconds: usize,
}

impl CompiledCapControl {
    /// The capacitor's primitive with its steps in service (none when opened).
    pub fn capacitor_y(&self, cap: &Capacitor, closed: bool, freq_hz: f64) -> CMat {
        let mut c = cap.clone();
        if !closed {
            c.q_var = 0.0;
        }
        yprim::capacitor(&c, freq_hz)
    }
}

/// Binds every enabled control whose capacitor is in service.
pub(crate) fn compile_cap_controls(
    net: &Network,
    elements: &[CompiledElement],
) -> Result<Vec<CompiledCapControl>, PhasorError> {
    let mut out = Vec::new();
    for (ctrl, cc) in net
        .cap_controls
        .iter()
        .enumerate()
        .filter(|(_, c)| c.enabled)
    {
        let bad = |reason: String| PhasorError::BadElement {
            element: format!("CapControl.{}", cc.name),
            reason,
        };
        let Some(cap) = net.capacitors.iter().position(|c| c.name == cc.capacitor) else {
            return Err(bad(format!("capacitor `{}` does not exist", cc.capacitor)));
        };
        let Some(cap_element) = elements
            .iter()
            .position(|e| e.kind == ElementKind::Capacitor && e.index == cap)
        else {
            continue; // the capacitor is out of service
        };
        let want = cc.element.to_ascii_lowercase();
        let want_line = format!("line.{want}");
        let Some(monitored) = elements.iter().position(|e| {
            let n = e.name.to_ascii_lowercase();
            n == want || (want.starts_with("reactor.") && n == want_line)
        }) else {
            return Err(bad(format!(
                "monitored element `{}` is not in the circuit",
                cc.element
            )));
        };
        let e = &elements[monitored];
        let t = cc.terminal;
        if t == 0 || t > e.terminal_sizes.len() {
            return Err(bad(format!(
                "terminal {t} of {} (it has {})",
                e.name,
                e.terminal_sizes.len()
            )));
        }
        let offset = e.terminal_sizes[..t - 1].iter().sum();
        out.push(CompiledCapControl {
            ctrl,
            cap,
            cap_element,
            monitored,
            offset,
            nconds: e.terminal_sizes[t - 1],
        });
    }
    Ok(out)
}

/// What a control wants to do with its bank.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum CapAction {
    None,
    Open,
    Close,
}

/// A control's state through one static solution.
#[derive(Debug, Clone)]
pub(crate) struct CapState {
    /// The bank's terminal is closed (OpenDSS's present state).
    pub closed: bool,
    /// Time of the last opening, s (static: the solution stays at t = 0).
    last_open_s: f64,
    /// Delay at which the queued action is due (None: not queued).
    pub queued: Option<f64>,
    pending: CapAction,
}

impl CapState {
    pub fn new(cc: &CapControl) -> Self {
        Self {
            closed: true,
            last_open_s: -cc.dead_time_s,
            queued: None,
            pending: CapAction::None,
        }
    }

    /// OpenDSS's CapControl `Sample` at time 0.
    pub fn sample(&mut self, c: &CompiledCapControl, net: &Network, pf: &PowerFlow) {
        let cc = &net.cap_controls[c.ctrl];
        let cap = &net.capacitors[c.cap];
        let e = &pf.elements[c.monitored];
        let v: Vec<Complex64> = (0..c.nconds)
            .map(|k| pf.node_v(e.nodes[c.offset + k]))
            .collect();
        let nph = c.nconds.max(1);
        let last_in_service = cap.states.iter().rposition(|&s| s).map_or(0, |i| i + 1);
        let available = cap.states.len().saturating_sub(last_in_service) > 0;
        let mut switch = false;
        if cc.volt_override && cc.kind != CapControlKind::Voltage {
            let vt = control_voltage(cc, cap, &v, nph);
            if !self.closed && vt < cc.vmin_v {
                self.pending = CapAction::Close;
                switch = true;
            } else if self.closed && vt > cc.vmax_v {
                self.pending = CapAction::Open;
                switch = true;
            }
        }
        if !switch {
            // "Above ON closes, below OFF opens" for current, kvar; reversed for voltage.
            let (x, on_when_above) = match cc.kind {
                CapControlKind::Current => {
                    let i = pf.element_currents(e);
                    let mag = |k: usize| i[c.offset + k].norm();
                    (phase_value(cc.ct_phase, nph, mag) / cc.ct_ratio, true)
                }
                CapControlKind::Voltage => (control_voltage(cc, cap, &v, nph), false),
                CapControlKind::Kvar => (terminal_power(c, e, pf).im * 1e-3, true),
                CapControlKind::PowerFactor | CapControlKind::Time => (0.0, true),
            };
            let (close_ok, open_ok) = if cc.kind == CapControlKind::PowerFactor {
                let s = terminal_power(c, e, pf);
                let p = pf_1_to_2(s);
                let kvar = s.im * 1e-3;
                let total_kvar: f64 = cap.step_q_var.iter().sum::<f64>() * 1e-3;
                let min_open = total_kvar * cc.pct_min_kvar * 0.01;
                let min_step = total_kvar / cap.step_q_var.len().max(1) as f64 * 0.5;
                let need = if self.closed { min_step } else { min_open };
                (p < cc.on_setting && kvar > need, p > cc.off_setting)
            } else if cc.kind == CapControlKind::Time {
                // OpenDSS 0.14.5 (measured on IEEE 13): with ON before OFF the bank is in
                // within [ON, OFF) and out elsewhere; across midnight (ON after OFF) it
                // goes in from ON, out within [OFF, ON), and stays as it is before OFF.
                let h = net.options.hour_h.rem_euclid(24.0);
                let (on, off) = (cc.on_setting, cc.off_setting);
                if on <= off {
                    let inside = h >= on && h < off;
                    (inside, !inside)
                } else {
                    (h >= on, h >= off && h < on)
                }
            } else if on_when_above {
                (x > cc.on_setting, x < cc.off_setting)
            } else {
                (x < cc.on_setting, x > cc.off_setting)
            };
            self.pending = CapAction::None;
            if !self.closed {
                if close_ok {
                    self.pending = CapAction::Close;
                    switch = true;
                }
            } else if open_ok {
                self.pending = CapAction::Open;
                switch = true;
            } else if available && close_ok {
                self.pending = CapAction::Close;
                switch = true;
            }
        }
        if switch && self.queued.is_none() {
            let delay = if self.pending == CapAction::Close {
                if 0.0 - self.last_open_s < cc.dead_time_s {
                    cc.delay_on_s
                        .max(cc.dead_time_s + cc.delay_on_s - (0.0 - self.last_open_s))
                } else {
                    cc.delay_on_s
                }
            } else {
                cc.delay_off_s
            };
            self.queued = Some(delay);
        }
        if self.queued.is_some() && self.pending == CapAction::None {
            self.queued = None;
        }
    }

    /// OpenDSS's `DoPendingAction`: one step off (the bank opens with its last step) or
    /// one step on (closing an open bank). Returns what was done.
    pub fn act(&mut self, cap: &mut Capacitor) -> CapAction {
        self.queued = None;
        let mut states = cap.states.clone();
        let last = states.iter().rposition(|&s| s).map_or(0, |i| i + 1);
        let done = match self.pending {
            CapAction::Open if self.closed => {
                if last > 0 {
                    states[last - 1] = false;
                }
                if last <= 1 {
                    self.closed = false;
                    self.last_open_s = 0.0;
                }
                CapAction::Open
            }
            CapAction::Close => {
                self.closed = true;
                if last < states.len() {
                    states[last] = true;
                }
                CapAction::Close
            }
            _ => CapAction::None,
        };
        cap.set_states(&states);
        self.pending = CapAction::None;
        done
    }
}

/// Complex power into the monitored terminal, VA.
fn terminal_power(c: &CompiledCapControl, e: &CompiledElement, pf: &PowerFlow) -> Complex64 {
    let s = pf.element_powers(e);
    s[c.offset..c.offset + c.nconds].iter().sum()
}

/// OpenDSS's `PF1to2`: |P|/|S|, and 2 minus that when Q < 0 (leading).
fn pf_1_to_2(s: Complex64) -> f64 {
    let m = s.norm();
    let p = if m != 0.0 { s.re.abs() / m } else { 1.0 };
    if s.im < 0.0 {
        2.0 - p
    } else {
        p
    }
}

/// One phase's value, or the average, largest or smallest over `n` phases.
fn phase_value(ph: MonitoredPhase, n: usize, value: impl Fn(usize) -> f64) -> f64 {
    match ph {
        MonitoredPhase::Phase(p) => value((p - 1).min(n - 1)),
        MonitoredPhase::Average => (0..n).map(&value).sum::<f64>() / n as f64,
        MonitoredPhase::Max => (0..n).map(&value).fold(0.0, f64::max),
        MonitoredPhase::Min => (0..n).map(&value).fold(f64::INFINITY, f64::min),
    }
}

/// The control voltage over the PT ratio (line-line on a delta bank for one phase).
fn control_voltage(cc: &CapControl, cap: &Capacitor, v: &[Complex64], n: usize) -> f64 {
    let mag = |k: usize| v[k].norm();
    match cc.pt_phase {
        MonitoredPhase::Phase(p) if cap.conn == Connection::Delta && n > 1 => {
            let k = (p - 1).min(n - 1);
            (v[k] - v[(k + 1) % n]).norm() / cc.pt_ratio
        }
        ph => phase_value(ph, n, mag) / cc.pt_ratio,
    }
}
