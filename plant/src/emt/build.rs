//! Building an EMT circuit from a [`Network`], node for node as the phasor model does.
//!
//! Every element conductor lands on node `bus.k` (`k = 0`: ground), the same keys as
//! [`crate::phasor::PowerFlow::node_index`], so a power-flow solution maps onto the EMT
//! nodes by name ([`super::Simulation::phasor_voltages`]). Elements:
//!
//! - `Vsource`: a [`TheveninSource`] behind its sequence impedances, or an
//!   [`IdealVoltageSource`] when both impedances are zero;
//! - `Line`: a [`PiLine`] (a terminal that is open leaves its end on private nodes when the
//!   line has shunt capacitance, otherwise the line carries no current and is left out);
//!   the half shunt capacitances of all lines ending at a bus are summed into one
//!   [`ShuntCapacitance`] per bus (the same circuit with fewer components) unless
//!   [`NetworkOptions::per_line_shunts`]. Unless [`NetworkOptions::no_banks`], the series
//!   R-L of every closed line of up to three conductors goes into one [`RlBank`] and the
//!   shunts into one [`CBank`] (the same equations; one pass per step over contiguous
//!   arrays instead of a component per line); [`NetworkMap::lines`] then names the bank;
//! - `Transformer`: [`Transformer`] (taps as they stand: regulators at fixed taps);
//! - `Load`: constant-impedance loads (model 2) an [`ImpedanceLoad`] at rated voltage;
//!   constant-power and constant-current loads (models 1 and 5) controlled current
//!   sources that follow the phasor model's load law with a time constant, all in one
//!   [`PowerLoads`] bank ([`LoadRepresentation::Controlled`], the default), or their
//!   rated-voltage impedance ([`LoadRepresentation::Impedance`]);
//! - `Capacitor`: a [`ShuntCapacitor`];
//! - `SequenceShunt`: a [`SequenceShunt`] (conductance, inverse-inductance and
//!   capacitance matrices from its sequence admittances);
//! - `CurrentInverter`: a [`GridFollowingInverter`] (PLL-synchronised balanced current
//!   source).
//!
//! Loads and grid-following inverters have breakers (the controlled loads' per load in
//! the [`PowerLoads`] bank, [`ImpedanceLoad`] per load, [`GridFollowingInverter`] per
//! inverter: each pole interrupts at its current zero) unless
//! [`NetworkOptions::no_breakers`]; a breaker costs the engine nothing until it operates.
//!
//! Elements named in [`NetworkOptions::exclude`] (`Class.name`) are left out, e.g. the
//! phasor model's ideal BESS source that [`super::bess`] replaces by the inverter.
//!
//! ```
//! use plant::emt::{build::NetworkOptions, Circuit};
//! use plant::network::Network;
//! let mut c = Circuit::new();
//! let map = c.add_network(&Network::new("empty"), &NetworkOptions::default()).unwrap();
//! assert!(map.lines.is_empty());
//! ```

use super::bank::{CBank, RlBank};
use super::elements::{
    IdealVoltageSource, ImpedanceLoad, PiLine, ShuntCapacitance, ShuntCapacitor, TheveninSource,
    Waveform,
};
use super::grid_following::{GridFollowingInverter, GridFollowingParams};
use super::loads::{PowerLoadParams, PowerLoads};
use super::shunt::SequenceShunt;
use super::transformer::{Transformer, TransformerOptions};
use super::{Circuit, ComponentId, EmtError, GROUND};
use crate::linalg::RMat;
use crate::network::{Connection, LoadModel, Network};
use crate::phasor::yprim;
use std::collections::HashMap;

/// How voltage-dependent (constant-power, constant-current) loads are represented.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LoadRepresentation {
    /// Controlled current sources following the load law ([`PowerLoads`]).
    #[default]
    Controlled,
    /// Their impedance at rated voltage (exact only at rated voltage).
    Impedance,
}

/// Options for [`Circuit::add_network`].
#[derive(Debug, Clone, Default)]
pub struct NetworkOptions {
    /// Elements to leave out, `Class.name` (case-insensitive), e.g. `Vsource.bess`.
    pub exclude: Vec<String>,
    /// Representation of constant-power and constant-current loads.
    pub loads: LoadRepresentation,
    /// Dynamics of the controlled loads.
    pub power_loads: PowerLoadParams,
    /// Parameters of the grid-following inverters.
    pub grid_following: GridFollowingParams,
    /// Leave the network's voltage sources out (the caller adds its own).
    pub skip_vsources: bool,
    /// Load multiplier; `None`: the network's `load_mult`.
    pub load_mult: Option<f64>,
    /// Options for every transformer.
    pub transformer: TransformerOptions,
    /// Keep each line's shunt capacitance in its own pi section instead of summing the
    /// half-sections of all lines at a bus into one shunt per bus (the default; the same
    /// circuit, fewer components).
    pub per_line_shunts: bool,
    /// Keep every line (and line shunt) a component of its own instead of the banks.
    pub no_banks: bool,
    /// Build loads and grid-following inverters without breakers (they then never
    /// report discontinuities and cannot be tripped).
    pub no_breakers: bool,
}

/// Which component each network element became: (index in the network's list, id).
#[derive(Debug, Clone, Default)]
pub struct NetworkMap {
    /// Voltage sources.
    pub vsources: Vec<(usize, ComponentId)>,
    /// Lines and switches.
    pub lines: Vec<(usize, ComponentId)>,
    /// Transformers.
    pub transformers: Vec<(usize, ComponentId)>,
    /// Loads.
    pub loads: Vec<(usize, ComponentId)>,
    /// Capacitors.
    pub capacitors: Vec<(usize, ComponentId)>,
    /// Sequence shunts.
    pub shunts: Vec<(usize, ComponentId)>,
    /// Grid-following inverters.
    pub inverters: Vec<(usize, ComponentId)>,
    /// The bank of controlled loads (if any load is controlled); `loads` lists the
    /// controlled loads with this id too.
    pub power_loads: Option<ComponentId>,
    /// The per-bus sums of the lines' half shunt capacitances (unless
    /// [`NetworkOptions::per_line_shunts`]), or the one [`CBank`] holding them.
    pub line_shunts: Vec<ComponentId>,
}

/// Conductor nodes at a bus and (node, node, C) entries of the lines ending there.
type ShuntEntries = (Vec<usize>, Vec<(usize, usize, f64)>);

fn pad(given: &[u32], want: usize) -> Vec<u32> {
    let mut v = given.to_vec();
    while v.len() < want {
        v.push(0);
    }
    v
}

impl Circuit {
    /// Adds every enabled element of `net` (see the module docs).
    pub fn add_network(
        &mut self,
        net: &Network,
        opts: &NetworkOptions,
    ) -> Result<NetworkMap, EmtError> {
        let f = net.options.base_frequency_hz;
        let mult = opts.load_mult.unwrap_or(net.options.load_mult);
        let mut map = NetworkMap::default();
        let excluded: Vec<String> = opts
            .exclude
            .iter()
            .map(|e| e.to_ascii_lowercase())
            .collect();
        let keep = |class: &str, name: &str| {
            let full = format!("{class}.{name}").to_ascii_lowercase();
            !excluded.contains(&full)
        };
        let nodes_of = |c: &mut Circuit, bus: &str, ks: &[u32]| -> Vec<usize> {
            ks.iter().map(|&k| c.node(bus, k)).collect()
        };
        if !opts.skip_vsources {
            for (i, vs) in net
                .vsources
                .iter()
                .enumerate()
                .filter(|(_, v)| v.enabled && keep("vsource", &v.name))
            {
                let b1 = nodes_of(self, &vs.bus1.bus, &vs.bus1.nodes);
                let b2 = nodes_of(self, &vs.bus2.bus, &vs.bus2.nodes);
                let name = format!("Vsource.{}", vs.name);
                if b1.len() != vs.phases || b2.len() != vs.phases {
                    return Err(EmtError::bad(&name, "one node per phase on each terminal"));
                }
                let id = if vs.z1_ohm.norm() == 0.0 && vs.z0_ohm.norm() == 0.0 {
                    if b2.iter().any(|&n| n != GROUND) {
                        return Err(EmtError::BadTopology {
                            component: name,
                            reason: "an ideal source must have bus2 grounded".into(),
                        });
                    }
                    let waves = yprim::vsource_emf(vs)
                        .into_iter()
                        .map(|e| Waveform::Sinusoid {
                            rms: e,
                            frequency_hz: vs.frequency_hz,
                        })
                        .collect();
                    self.add(IdealVoltageSource::new(&name, &b1, waves)?)
                } else {
                    self.add(TheveninSource::from_vsource(vs, &b1, &b2)?)
                };
                map.vsources.push((i, id));
            }
        }
        for (i, t) in net
            .transformers
            .iter()
            .enumerate()
            .filter(|(_, t)| t.enabled && keep("transformer", &t.name))
        {
            let wn: Vec<Vec<usize>> = t
                .windings
                .iter()
                .map(|w| {
                    let want = yprim::winding_conductors(w, t.phases);
                    let ks = pad(&w.terminal.nodes, want);
                    nodes_of(self, &w.terminal.bus, &ks)
                })
                .collect();
            let tr = Transformer::from_transformer(t, &wn, f, &opts.transformer)?;
            map.transformers.push((i, self.add(tr)));
        }
        let mut shunts: HashMap<String, ShuntEntries> = HashMap::new();
        let mut rl_bank = RlBank::new("LineBank");
        let mut c_bank = CBank::new("LineShuntBank");
        let mut banked_lines = Vec::new();
        for (i, ln) in net
            .lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.enabled && keep("line", &l.name))
        {
            if !ln.closed[0] && !ln.closed[1] {
                continue;
            }
            let has_c =
                (0..ln.phases).any(|a| (0..ln.phases).any(|b| ln.c_f_per_m.get(a, b) != 0.0));
            if (!ln.closed[0] || !ln.closed[1]) && !has_c {
                continue;
            }
            let name = format!("Line.{}", ln.name);
            let mut ends = Vec::new();
            for (t, term) in [&ln.bus1, &ln.bus2].into_iter().enumerate() {
                if term.nodes.len() != ln.phases {
                    return Err(EmtError::bad(&name, "one node per phase on each terminal"));
                }
                if ln.closed[t] {
                    ends.push(nodes_of(self, &term.bus, &term.nodes));
                } else {
                    ends.push((0..ln.phases).map(|_| self.internal_node(&name)).collect());
                }
            }
            let lump = !opts.per_line_shunts && ln.closed[0] && ln.closed[1] && has_c;
            let banked = !opts.no_banks && ln.closed[0] && ln.closed[1] && ln.phases <= 3;
            if banked {
                let (r, l) = PiLine::series_rl(ln)?;
                rl_bank.push(i, &name, &ends[0], &ends[1], &r, &l)?;
                banked_lines.push(i);
                if has_c && !lump {
                    let half = PiLine::half_shunt(ln);
                    for end in &ends {
                        c_bank.push(&name, end, &half)?;
                    }
                }
            } else {
                let pl = PiLine::from_line_with(ln, &ends[0], &ends[1], !lump)?;
                map.lines.push((i, self.add(pl)));
            }
            if lump {
                let half = PiLine::half_shunt(ln);
                for (end, term) in ends.iter().zip([&ln.bus1, &ln.bus2]) {
                    let entry = shunts
                        .entry(term.bus.clone())
                        .or_insert_with(|| (Vec::new(), Vec::new()));
                    for a in 0..ln.phases {
                        for b in 0..ln.phases {
                            entry.1.push((end[a], end[b], half.get(a, b)));
                        }
                        if !entry.0.contains(&end[a]) {
                            entry.0.push(end[a]);
                        }
                    }
                }
            }
        }
        let mut buses: Vec<_> = shunts.into_iter().collect();
        buses.sort_by(|a, b| a.0.cmp(&b.0));
        for (bus, (nodes, entries)) in buses {
            let nodes: Vec<usize> = nodes.into_iter().filter(|&n| n != GROUND).collect();
            if nodes.is_empty() {
                continue;
            }
            let mut c = RMat::zeros(nodes.len());
            for (a, b, v) in entries {
                if let (Some(i), Some(j)) = (
                    nodes.iter().position(|&n| n == a),
                    nodes.iter().position(|&n| n == b),
                ) {
                    c.set(i, j, c.get(i, j) + v);
                }
            }
            let sname = format!("LineShunts.{bus}");
            if !opts.no_banks && nodes.len() <= 3 {
                c_bank.push(&sname, &nodes, &c)?;
                continue;
            }
            let g = vec![GROUND; nodes.len()];
            let sc = ShuntCapacitance::new(&sname, &nodes, &g, &c)?;
            map.line_shunts.push(self.add(sc));
        }
        if !rl_bank.is_empty() {
            rl_bank.interleave();
            let id = self.add(rl_bank);
            map.lines.extend(banked_lines.into_iter().map(|i| (i, id)));
            map.lines.sort_by_key(|e| e.0);
        }
        if !c_bank.is_empty() {
            map.line_shunts.push(self.add(c_bank));
        }
        let mut bank = PowerLoads::new("PowerLoads", f, opts.power_loads)?;
        bank.set_breakers(!opts.no_breakers);
        let mut in_bank = Vec::new();
        for (i, ld) in net
            .loads
            .iter()
            .enumerate()
            .filter(|(_, l)| l.enabled && keep("load", &l.name))
        {
            let want = match (ld.conn, ld.phases) {
                (Connection::Wye, p) => p + 1,
                (Connection::Delta, 1) => 2,
                (Connection::Delta, p) => p,
            };
            let ks = pad(&ld.bus1.nodes, want);
            let nodes = nodes_of(self, &ld.bus1.bus, &ks);
            let controlled =
                opts.loads == LoadRepresentation::Controlled && ld.model != LoadModel::ConstantZ;
            if controlled {
                bank.add_load(i, ld, &nodes, mult)?;
                in_bank.push(i);
            } else {
                let mut l = ImpedanceLoad::from_load(ld, &nodes, mult, f)?;
                l.set_breakers(!opts.no_breakers);
                map.loads.push((i, self.add(l)));
            }
        }
        if !bank.is_empty() {
            let id = self.add(bank);
            map.power_loads = Some(id);
            map.loads.extend(in_bank.into_iter().map(|i| (i, id)));
            map.loads.sort_by_key(|e| e.0);
        }
        for (i, cp) in net
            .capacitors
            .iter()
            .enumerate()
            .filter(|(_, c)| c.enabled && keep("capacitor", &c.name))
        {
            let b1 = nodes_of(self, &cp.bus1.bus, &cp.bus1.nodes);
            let b2 = nodes_of(self, &cp.bus2.bus, &cp.bus2.nodes);
            let c = ShuntCapacitor::from_capacitor(cp, &b1, &b2, f)?;
            map.capacitors.push((i, self.add(c)));
        }
        for (i, sh) in net
            .shunts
            .iter()
            .enumerate()
            .filter(|(_, s)| s.enabled && keep("sequenceshunt", &s.name))
        {
            let nodes = nodes_of(self, &sh.bus1.bus, &sh.bus1.nodes);
            let c = SequenceShunt::from_shunt(sh, &nodes, f)?;
            map.shunts.push((i, self.add(c)));
        }
        for (i, inv) in net
            .inverters
            .iter()
            .enumerate()
            .filter(|(_, v)| v.enabled && keep("currentinverter", &v.name))
        {
            let nodes = nodes_of(self, &inv.bus1.bus, &inv.bus1.nodes);
            let mut c = GridFollowingInverter::from_inverter(inv, &nodes, f, opts.grid_following)?;
            let v_rated = net
                .bus_kv_base
                .get(&inv.bus1.bus.to_ascii_lowercase())
                .map_or(0.0, |kv| kv * 1e3 / 3f64.sqrt());
            c.set_rating(inv.rating_va, v_rated);
            c.set_breakers(!opts.no_breakers);
            map.inverters.push((i, self.add(c)));
        }
        Ok(map)
    }
}
