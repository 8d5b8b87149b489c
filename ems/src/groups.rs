//! Load groups: which feeder loads are shed together, their phases, priority and shed
//! mode, and their per-phase demand over the dispatch intervals.
//!
//! A [`LoadGroup`] names its member loads (OpenDSS `Load` names, lower case), a priority
//! weight (cost per kWh shed; higher is shed later), whether it is `critical` (never
//! shed) and a [`ShedMode`]: a continuous fraction `0..=max_fraction` of its demand, or
//! discrete on/off blocks given as fractions of its demand (any subset of the blocks may
//! be off). A shed fraction applies to every member alike, so a block model is exact when
//! the members share one phase distribution (all on one phase, or all balanced
//! three-phase), and an approximation otherwise.
//!
//! # Nominal per-phase loads
//!
//! [`nominal_per_phase`] sums each group's members from a [`plant::network::Network`]
//! (rated kW and kvar, before `load_mult`), splitting each load over phases a, b, c
//! (nodes 1, 2, 3) by [`load_phase_shares`]: a wye load's phase conductors share it
//! equally (a 1-phase wye load on node k belongs to phase k; 3-phase loads split in
//! thirds); a delta load's branches share it equally and each branch splits half to each
//! of its two nodes (a 1-phase delta load between nodes i and j is half on phase i, half
//! on phase j; given one node only, its second conductor is grounded as OpenDSS pads it,
//! and the load is all on that one phase, as IEEE 34's `Bus1=832.1 Phases=1
//! Conn=Delta`). Unknown member names, loads in two groups and enabled loads in no group
//! are errors: every load in the island must be planned.
//!
//! # Demand per interval
//!
//! [`demand_from_profile`] turns a resampled load profile into per-group, per-phase
//! demand: a per-unit profile multiplies every group's nominal kW and kvar; a per-phase
//! kW profile (`p_a_kw`, ...) is distributed over the groups in proportion to their
//! nominal kW on that phase (kvar likewise when `q_*_kvar` columns are given, otherwise
//! at each group's nominal power factor); a per-group profile (`<group>_kw`,
//! `<group>_kvar`) is split over the group's phases by its nominal shares.
//!
//! # Default grouping for IEEE 123 ([`ieee123_default_groups`])
//!
//! The feeder's sectionalising switches Sw2 (13-152), Sw3 (18-135), Sw4 (60-160) and Sw5
//! (97-197) divide it into a *head* section, connected to the BESS at 149 with no switch in
//! between, and four switchable sections (Sw6 61-61s feeds only the unloaded 480 V
//! transformer XFM1). Within a section the loads are grouped by phase: the single-phase
//! wye loads on a, b and c (the laterals), and the three-phase and delta-connected loads
//! (`_abc`), so that the scheduler can shed on one phase to relieve unbalance. The head
//! section cannot be isolated without blacking out the island, so it is critical. The
//! priorities are placeholders (the IEEE test case names no customers): the Sw5 laterals
//! go first, then Sw4, Sw2 and Sw3; the Sw5 groups shed in blocks of one member load each
//! (exact, as each group is on one phase), the others continuously.
//!
//! | group | section | phases | members (loads) | kW | kvar | priority /kWh | critical | shed mode |
//! |---|---|---|---|---|---|---|---|---|
//! | `head_a` | head (149-1-...-34, 250) | a | s1a s7a s9a s10a s11a s19a s20a s28a s29a s33a | 360 | 180 | - | yes | - |
//! | `head_b` | head | b | s2b s12b s22b | 80 | 40 | - | yes | - |
//! | `head_c` | head | c | s4c s5c s6c s16c s17c s24c s30c s31c s32c s34c | 320 | 160 | - | yes | - |
//! | `sw3_abc` | Sw3 (135-35-...-51, 151) | a b c | s35a (delta ab) s47 s48 | 355 | 245 | 6 | no | continuous |
//! | `sw3_a` | Sw3 | a | s37a s42a s45a s46a s49a s51a | 155 | 85 | 4 | no | continuous |
//! | `sw3_b` | Sw3 | b | s38b s39b s43b s49b | 150 | 90 | 4 | no | continuous |
//! | `sw3_c` | Sw3 | c | s41c s49c s50c | 95 | 50 | 4 | no | continuous |
//! | `sw2_abc` | Sw2 (152-52-...-66) | a b c | s65a s65b s65c (delta) | 140 | 100 | 5 | no | continuous |
//! | `sw2_a` | Sw2 | a | s52a s53a s55a s60a s63a | 160 | 80 | 3 | no | continuous |
//! | `sw2_b` | Sw2 | b | s56b s58b s59b s64b | 135 | 65 | 3 | no | continuous |
//! | `sw2_c` | Sw2 | c | s62c s66c | 115 | 55 | 3 | no | continuous |
//! | `sw4_abc` | Sw4 (160-67-...-96, 97-100, 450) | a b c | s76a s76b s76c (delta) | 245 | 180 | 5 | no | continuous |
//! | `sw4_a` | Sw4 | a | s68a s69a s70a s71a s79a s82a s88a s94a s98a | 320 | 160 | 2 | no | continuous |
//! | `sw4_b` | Sw4 | b | s77b s80b s86b s87b s90b s95b s96b s99b | 260 | 130 | 2 | no | continuous |
//! | `sw4_c` | Sw4 | c | s73c s74c s75c s83c s84c s85c s92c s100c | 280 | 140 | 2 | no | continuous |
//! | `sw5_a` | Sw5 (197-101-...-114, 300) | a | s109a s111a s112a s113a s114a | 140 | 70 | 1 | no | blocks (one per load) |
//! | `sw5_b` | Sw5 | b | s106b s107b | 80 | 40 | 1 | no | blocks (one per load) |
//! | `sw5_c` | Sw5 | c | s102c s103c s104c | 100 | 50 | 1 | no | blocks (one per load) |
//!
//! Total 3490 kW, 1920 kvar, 91 loads (the feeder's nominal). The table is checked
//! against the feeder's topology by a test ([`sections_by_switch`]).
//!
//! ```no_run
//! use ems::groups::{ieee123_default_groups, nominal_per_phase};
//! use std::path::Path;
//! let net = plant::dss::read_file(Path::new("scenarios/ieee123/IEEE123Master.dss"))
//!     .unwrap()
//!     .network;
//! let nominal = nominal_per_phase(&net, &ieee123_default_groups()).unwrap();
//! let p_kw: f64 = nominal.iter().map(|g| g.p_kw.iter().sum::<f64>()).sum();
//! assert!((p_kw - 3490.0).abs() < 1e-9);
//! ```

use crate::profile::{ProfileKind, Resampled};
use plant::network::{Connection, Load, Network};
use std::collections::{HashMap, HashSet, VecDeque};

/// A phase of the feeder: a, b, c are bus nodes 1, 2, 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Phase a (node 1).
    A,
    /// Phase b (node 2).
    B,
    /// Phase c (node 3).
    C,
}

impl Phase {
    /// All three, in order.
    pub const ALL: [Phase; 3] = [Phase::A, Phase::B, Phase::C];

    /// 0, 1, 2 for a, b, c.
    pub fn index(self) -> usize {
        self as usize
    }

    /// `a`, `b` or `c`.
    pub fn letter(self) -> char {
        ['a', 'b', 'c'][self.index()]
    }
}

/// How a group can be shed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum ShedMode {
    /// Any fraction from 0 to `max_fraction` (at most 1) of the group's demand.
    Continuous {
        /// Largest sheddable fraction, 0..=1.
        max_fraction: f64,
    },
    /// On/off blocks: each entry is a block's share of the group's demand (all positive,
    /// summing to at most 1); any subset of blocks may be off.
    Blocks {
        /// Block sizes as fractions of the group's demand.
        sizes: Vec<f64>,
    },
}

impl ShedMode {
    /// Largest sheddable fraction.
    pub fn max_fraction(&self) -> f64 {
        match self {
            ShedMode::Continuous { max_fraction } => *max_fraction,
            ShedMode::Blocks { sizes } => sizes.iter().sum(),
        }
    }

    /// The admissible shed fractions, sorted and deduplicated (for blocks: every subset
    /// sum; for a continuous mode: the two ends).
    pub fn levels(&self) -> Vec<f64> {
        match self {
            ShedMode::Continuous { max_fraction } => vec![0.0, *max_fraction],
            ShedMode::Blocks { sizes } => {
                let mut levels = vec![0.0];
                for &s in sizes {
                    let n = levels.len();
                    for i in 0..n {
                        levels.push(levels[i] + s);
                    }
                }
                levels.sort_by(f64::total_cmp);
                levels.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
                levels
            }
        }
    }
}

/// Largest number of blocks a group may have (the rounding enumerates subset sums).
pub const MAX_BLOCKS: usize = 16;

/// A group of feeder loads that is planned and shed together.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LoadGroup {
    /// Group name (used in profile columns `<name>_kw` and plan columns).
    pub name: String,
    /// Member loads (OpenDSS names, matched case-insensitively).
    pub loads: Vec<String>,
    /// The phases the group is on; `None` = whatever its members are on. When given,
    /// a member on another phase is an error.
    #[serde(default)]
    pub phases: Option<Vec<Phase>>,
    /// Cost per kWh shed (higher = more important, shed later).
    pub priority: f64,
    /// Never shed.
    #[serde(default)]
    pub critical: bool,
    /// How it can be shed.
    pub shed: ShedMode,
}

/// A group's nominal demand per phase, from the network.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupNominal {
    /// The group definition.
    pub group: LoadGroup,
    /// Rated kW on phases a, b, c.
    pub p_kw: [f64; 3],
    /// Rated kvar on phases a, b, c.
    pub q_kvar: [f64; 3],
    /// Phases with any member load.
    pub phases: Vec<Phase>,
}

/// A group's demand per interval and phase.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupDemand {
    /// The group definition.
    pub group: LoadGroup,
    /// kW per interval, phases a, b, c.
    pub p_kw: Vec<[f64; 3]>,
    /// kvar per interval, phases a, b, c.
    pub q_kvar: Vec<[f64; 3]>,
}

/// What can be wrong with group definitions, their loads or their profiles.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GroupError {
    /// Two groups with one name.
    #[error("group `{group}` is defined twice")]
    DuplicateGroup {
        /// Group name.
        group: String,
    },
    /// A member that is not a load of the network.
    #[error("group `{group}`: no load `{load}` in network `{network}`")]
    UnknownLoad {
        /// Group name.
        group: String,
        /// Member name.
        load: String,
        /// Network name.
        network: String,
    },
    /// A load that is a member of two groups.
    #[error("load `{load}` is in group `{first}` and in group `{second}`")]
    LoadInTwoGroups {
        /// Load name.
        load: String,
        /// First group.
        first: String,
        /// Second group.
        second: String,
    },
    /// Enabled loads that are in no group.
    #[error(
        "loads in no group (every load must be planned; put them in a critical group): {loads:?}"
    )]
    Ungrouped {
        /// Load names.
        loads: Vec<String>,
    },
    /// A member that is disabled in the network.
    #[error("group `{group}`: load `{load}` is disabled in the network")]
    DisabledLoad {
        /// Group name.
        group: String,
        /// Load name.
        load: String,
    },
    /// A load whose connection cannot be mapped to phases a, b, c.
    #[error("load `{load}`: {reason}")]
    UnsupportedLoad {
        /// Load name.
        load: String,
        /// Why.
        reason: String,
    },
    /// A member on a phase the group does not declare.
    #[error("group `{group}`: load `{load}` is on phase {phase}, which the group does not list")]
    PhaseMismatch {
        /// Group name.
        group: String,
        /// Load name.
        load: String,
        /// Phase letter.
        phase: char,
    },
    /// A bad priority, fraction or block list.
    #[error("group `{group}`: {reason}")]
    BadDefinition {
        /// Group name.
        group: String,
        /// Why.
        reason: String,
    },
    /// A profile kind that does not describe loads (PV).
    #[error("{file}: a {kind} does not describe load demand")]
    WrongProfileKind {
        /// Profile file.
        file: String,
        /// Its kind.
        kind: ProfileKind,
    },
    /// A per-group profile without a column for this group.
    #[error("{file}: no column `{column}` for group `{group}`")]
    MissingGroupColumn {
        /// Profile file.
        file: String,
        /// Expected column.
        column: String,
        /// Group name.
        group: String,
    },
    /// A per-group profile column for no known group.
    #[error("{file}: column `{column}` names no group")]
    UnknownGroupColumn {
        /// Profile file.
        file: String,
        /// Column name.
        column: String,
    },
    /// A per-phase profile gives demand on a phase that has no load in any group.
    #[error("{file}: column `{column}` has demand but no group has load on that phase")]
    NoLoadOnPhase {
        /// Profile file.
        file: String,
        /// Column name.
        column: String,
    },
}

fn phase_of_node(load: &str, node: u32) -> Result<usize, GroupError> {
    match node {
        1..=3 => Ok(node as usize - 1),
        _ => Err(GroupError::UnsupportedLoad {
            load: load.to_string(),
            reason: format!("phase conductor on node {node}; only nodes 1, 2, 3 are phases"),
        }),
    }
}

/// Shares of a load on phases a, b, c (summing to 1), by the rules in the module doc.
pub fn load_phase_shares(load: &Load) -> Result<[f64; 3], GroupError> {
    let nodes = &load.bus1.nodes;
    let mut share = [0.0; 3];
    match load.conn {
        Connection::Wye => {
            if nodes.len() < load.phases || load.phases == 0 {
                return Err(GroupError::UnsupportedLoad {
                    load: load.name.clone(),
                    reason: format!("{} phase(s) but {} conductor(s)", load.phases, nodes.len()),
                });
            }
            let w = 1.0 / load.phases as f64;
            for &n in &nodes[..load.phases] {
                share[phase_of_node(&load.name, n)?] += w;
            }
        }
        Connection::Delta => {
            // Branch i between conductor i and i+1 (cyclic); 1-phase: the two conductors.
            let branches: Vec<(u32, u32)> = if load.phases == 1 {
                // A conductor not given is grounded (OpenDSS's padding, as the power
                // flow's).
                match nodes[..] {
                    [] => {
                        return Err(GroupError::UnsupportedLoad {
                            load: load.name.clone(),
                            reason: "1-phase delta load with no conductor".into(),
                        })
                    }
                    [i] => vec![(i, 0)],
                    [i, j, ..] => vec![(i, j)],
                }
            } else {
                if nodes.len() < load.phases || load.phases < 2 {
                    return Err(GroupError::UnsupportedLoad {
                        load: load.name.clone(),
                        reason: format!(
                            "{}-phase delta load with {} conductor(s)",
                            load.phases,
                            nodes.len()
                        ),
                    });
                }
                (0..load.phases)
                    .map(|i| (nodes[i], nodes[(i + 1) % load.phases]))
                    .collect()
            };
            let w = 1.0 / branches.len() as f64;
            for (i, j) in branches {
                match (i, j) {
                    // A branch to ground is all on its phase node.
                    (k, 0) | (0, k) if k != 0 => share[phase_of_node(&load.name, k)?] += w,
                    _ => {
                        share[phase_of_node(&load.name, i)?] += 0.5 * w;
                        share[phase_of_node(&load.name, j)?] += 0.5 * w;
                    }
                }
            }
        }
    }
    Ok(share)
}

/// Check one group definition (priority, fractions, blocks).
pub fn validate_group(g: &LoadGroup) -> Result<(), GroupError> {
    let bad = |reason: String| GroupError::BadDefinition {
        group: g.name.clone(),
        reason,
    };
    if g.name.is_empty() {
        return Err(bad("empty group name".into()));
    }
    if !(g.priority.is_finite() && g.priority >= 0.0) {
        return Err(bad(format!(
            "priority {} must be finite and >= 0",
            g.priority
        )));
    }
    match &g.shed {
        ShedMode::Continuous { max_fraction } => {
            if !(0.0..=1.0).contains(max_fraction) {
                return Err(bad(format!("max_fraction {max_fraction} outside 0..=1")));
            }
        }
        ShedMode::Blocks { sizes } => {
            if sizes.is_empty() || sizes.len() > MAX_BLOCKS {
                return Err(bad(format!(
                    "{} blocks; give 1 to {MAX_BLOCKS}",
                    sizes.len()
                )));
            }
            if sizes.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(bad(format!("block sizes {sizes:?} must be positive")));
            }
            let total: f64 = sizes.iter().sum();
            if total > 1.0 + 1e-9 {
                return Err(bad(format!("block sizes sum to {total} > 1")));
            }
        }
    }
    Ok(())
}

/// Per-group, per-phase nominal (kW, kvar) from the network; errors on unknown, doubly
/// assigned, disabled or ungrouped loads.
pub fn nominal_per_phase(
    net: &Network,
    groups: &[LoadGroup],
) -> Result<Vec<GroupNominal>, GroupError> {
    let by_name: HashMap<&str, &Load> = net.loads.iter().map(|l| (l.name.as_str(), l)).collect();
    let mut owner: HashMap<String, String> = HashMap::new();
    let mut names = HashSet::new();
    let mut out = Vec::with_capacity(groups.len());
    for g in groups {
        validate_group(g)?;
        if !names.insert(g.name.clone()) {
            return Err(GroupError::DuplicateGroup {
                group: g.name.clone(),
            });
        }
        let mut p_kw = [0.0; 3];
        let mut q_kvar = [0.0; 3];
        let mut on = [false; 3];
        for member in &g.loads {
            let key = member.to_ascii_lowercase();
            let load = by_name
                .get(key.as_str())
                .ok_or_else(|| GroupError::UnknownLoad {
                    group: g.name.clone(),
                    load: member.clone(),
                    network: net.name.clone(),
                })?;
            if let Some(first) = owner.insert(key.clone(), g.name.clone()) {
                return Err(GroupError::LoadInTwoGroups {
                    load: key,
                    first,
                    second: g.name.clone(),
                });
            }
            if !load.enabled {
                return Err(GroupError::DisabledLoad {
                    group: g.name.clone(),
                    load: key,
                });
            }
            let share = load_phase_shares(load)?;
            for k in 0..3 {
                if share[k] > 0.0 {
                    on[k] = true;
                    if let Some(ph) = &g.phases {
                        if !ph.iter().any(|p| p.index() == k) {
                            return Err(GroupError::PhaseMismatch {
                                group: g.name.clone(),
                                load: key.clone(),
                                phase: Phase::ALL[k].letter(),
                            });
                        }
                    }
                }
                p_kw[k] += share[k] * load.p_w / 1000.0;
                q_kvar[k] += share[k] * load.q_var / 1000.0;
            }
        }
        let phases = Phase::ALL.into_iter().filter(|p| on[p.index()]).collect();
        out.push(GroupNominal {
            group: g.clone(),
            p_kw,
            q_kvar,
            phases,
        });
    }
    let mut ungrouped: Vec<String> = net
        .loads
        .iter()
        .filter(|l| l.enabled && !owner.contains_key(&l.name))
        .map(|l| l.name.clone())
        .collect();
    if !ungrouped.is_empty() {
        ungrouped.sort();
        return Err(GroupError::Ungrouped { loads: ungrouped });
    }
    Ok(out)
}

/// Rated reactive power of the network's enabled capacitors per phase, kvar (positive =
/// supplied to the feeder), split over phases like loads. A first approximation of the
/// feeder's own reactive support until the plant's power flow supplies `Q_feeder`.
pub fn capacitor_kvar_per_phase(net: &Network) -> [f64; 3] {
    let mut q = [0.0; 3];
    for c in net.capacitors.iter().filter(|c| c.enabled) {
        let nodes: Vec<u32> = c.bus1.nodes.iter().copied().take(c.phases).collect();
        let share = match c.conn {
            Connection::Wye => nodes
                .iter()
                .filter(|n| (1..=3).contains(*n))
                .map(|&n| (n as usize - 1, 1.0 / c.phases as f64))
                .collect::<Vec<_>>(),
            Connection::Delta => {
                let m = nodes.len();
                let mut v = Vec::new();
                let branches = if c.phases == 1 { 1 } else { m };
                for i in 0..branches {
                    for n in [nodes[i], nodes[(i + 1) % m]] {
                        if (1..=3).contains(&n) {
                            v.push((n as usize - 1, 0.5 / branches as f64));
                        }
                    }
                }
                v
            }
        };
        for (k, w) in share {
            q[k] += w * c.q_var / 1000.0;
        }
    }
    q
}

fn file_name(r: &Resampled) -> String {
    r.file.display().to_string()
}

/// Per-group, per-phase demand over the intervals of a resampled load profile (see the
/// module doc for how each [`ProfileKind`] is mapped).
pub fn demand_from_profile(
    nominal: &[GroupNominal],
    profile: &Resampled,
) -> Result<Vec<GroupDemand>, GroupError> {
    let n = profile.len();
    let file = file_name(profile);
    let pf_q = |g: &GroupNominal, k: usize, p: f64| {
        if g.p_kw[k].abs() > 0.0 {
            p * g.q_kvar[k] / g.p_kw[k]
        } else {
            0.0
        }
    };
    match profile.kind {
        ProfileKind::PvPerUnit | ProfileKind::PvKw => Err(GroupError::WrongProfileKind {
            file,
            kind: profile.kind,
        }),
        ProfileKind::LoadPerUnit => {
            let m = profile.single();
            Ok(nominal
                .iter()
                .map(|g| GroupDemand {
                    group: g.group.clone(),
                    p_kw: m.iter().map(|&x| g.p_kw.map(|v| v * x)).collect(),
                    q_kvar: m.iter().map(|&x| g.q_kvar.map(|v| v * x)).collect(),
                })
                .collect())
        }
        ProfileKind::PhaseKw => {
            let mut p_tot = [0.0; 3];
            let mut q_tot = [0.0; 3];
            for g in nominal {
                for k in 0..3 {
                    p_tot[k] += g.p_kw[k];
                    q_tot[k] += g.q_kvar[k];
                }
            }
            let col = |name: &str| profile.series(name);
            let p_cols: Vec<&[f64]> = ["p_a_kw", "p_b_kw", "p_c_kw"]
                .iter()
                .map(|c| col(c).expect("checked by the profile reader"))
                .collect();
            let q_cols: Option<Vec<&[f64]>> = ["q_a_kvar", "q_b_kvar", "q_c_kvar"]
                .iter()
                .map(|c| col(c))
                .collect();
            for k in 0..3 {
                if p_tot[k] == 0.0 && p_cols[k].iter().any(|v| *v != 0.0) {
                    return Err(GroupError::NoLoadOnPhase {
                        file,
                        column: format!("p_{}_kw", Phase::ALL[k].letter()),
                    });
                }
            }
            Ok(nominal
                .iter()
                .map(|g| {
                    let mut p_kw = Vec::with_capacity(n);
                    let mut q_kvar = Vec::with_capacity(n);
                    for t in 0..n {
                        let mut p = [0.0; 3];
                        let mut q = [0.0; 3];
                        for k in 0..3 {
                            if p_tot[k] != 0.0 {
                                p[k] = p_cols[k][t] * g.p_kw[k] / p_tot[k];
                            }
                            q[k] = match &q_cols {
                                Some(qc) if q_tot[k] != 0.0 => qc[k][t] * g.q_kvar[k] / q_tot[k],
                                Some(_) => 0.0,
                                None => pf_q(g, k, p[k]),
                            };
                        }
                        p_kw.push(p);
                        q_kvar.push(q);
                    }
                    GroupDemand {
                        group: g.group.clone(),
                        p_kw,
                        q_kvar,
                    }
                })
                .collect())
        }
        ProfileKind::GroupKw => {
            for c in &profile.columns {
                let g = c
                    .strip_suffix("_kvar")
                    .or_else(|| c.strip_suffix("_kw"))
                    .unwrap_or(c);
                if !nominal.iter().any(|x| x.group.name.eq_ignore_ascii_case(g)) {
                    return Err(GroupError::UnknownGroupColumn {
                        file,
                        column: c.clone(),
                    });
                }
            }
            nominal
                .iter()
                .map(|g| {
                    let name = g.group.name.to_ascii_lowercase();
                    let kw_col = format!("{name}_kw");
                    let kw =
                        profile
                            .series(&kw_col)
                            .ok_or_else(|| GroupError::MissingGroupColumn {
                                file: file.clone(),
                                column: kw_col.clone(),
                                group: g.group.name.clone(),
                            })?;
                    let kvar = profile.series(&format!("{name}_kvar"));
                    let p_sum: f64 = g.p_kw.iter().sum();
                    let q_sum: f64 = g.q_kvar.iter().sum();
                    let mut p_kw = Vec::with_capacity(n);
                    let mut q_kvar = Vec::with_capacity(n);
                    for t in 0..n {
                        let mut p = [0.0; 3];
                        let mut q = [0.0; 3];
                        for k in 0..3 {
                            if p_sum != 0.0 {
                                p[k] = kw[t] * g.p_kw[k] / p_sum;
                            }
                            q[k] = match kvar {
                                Some(qc) if q_sum != 0.0 => qc[t] * g.q_kvar[k] / q_sum,
                                Some(_) => 0.0,
                                None => pf_q(g, k, p[k]),
                            };
                        }
                        p_kw.push(p);
                        q_kvar.push(q);
                    }
                    Ok(GroupDemand {
                        group: g.group.clone(),
                        p_kw,
                        q_kvar,
                    })
                })
                .collect()
        }
    }
}

/// For each enabled load, the section it is in: the name of the last switch line
/// (`switch=yes`) on its path from `root_bus`, or `"head"` when there is none. Lines
/// with an open terminal and disabled elements are not followed; transformers join their
/// windings' buses. Loads not reachable from `root_bus` map to `"unreachable"`.
pub fn sections_by_switch(net: &Network, root_bus: &str) -> HashMap<String, String> {
    // Adjacency: bus -> (other bus, switch name if the edge is a switch).
    let mut adj: HashMap<&str, Vec<(&str, Option<&str>)>> = HashMap::new();
    for l in net
        .lines
        .iter()
        .filter(|l| l.enabled && l.closed[0] && l.closed[1])
    {
        let sw = if l.is_switch {
            Some(l.name.as_str())
        } else {
            None
        };
        adj.entry(l.bus1.bus.as_str())
            .or_default()
            .push((l.bus2.bus.as_str(), sw));
        adj.entry(l.bus2.bus.as_str())
            .or_default()
            .push((l.bus1.bus.as_str(), sw));
    }
    for t in net.transformers.iter().filter(|t| t.enabled) {
        for w in &t.windings {
            for v in &t.windings {
                if w.terminal.bus != v.terminal.bus {
                    adj.entry(w.terminal.bus.as_str())
                        .or_default()
                        .push((v.terminal.bus.as_str(), None));
                }
            }
        }
    }
    let root = root_bus.to_ascii_lowercase();
    let mut section: HashMap<&str, String> = HashMap::new();
    let mut queue = VecDeque::new();
    if let Some((k, _)) = adj.get_key_value(root.as_str()) {
        section.insert(k, "head".to_string());
        queue.push_back(*k);
    }
    while let Some(b) = queue.pop_front() {
        let here = section[b].clone();
        if let Some(next) = adj.get(b) {
            for &(o, sw) in next {
                if !section.contains_key(o) {
                    section.insert(o, sw.map_or(here.clone(), str::to_string));
                    queue.push_back(o);
                }
            }
        }
    }
    net.loads
        .iter()
        .filter(|l| l.enabled)
        .map(|l| {
            (
                l.name.clone(),
                section
                    .get(l.bus1.bus.as_str())
                    .cloned()
                    .unwrap_or_else(|| "unreachable".to_string()),
            )
        })
        .collect()
}

/// The default IEEE 123 grouping (the table in the module doc).
pub fn ieee123_default_groups() -> Vec<LoadGroup> {
    use Phase::{A, B, C};
    // (name, phases, members, priority, critical, blocks-per-member)
    type Row = (
        &'static str,
        &'static [Phase],
        &'static str,
        f64,
        bool,
        bool,
    );
    const ROWS: &[Row] = &[
        (
            "head_a",
            &[A],
            "s1a s7a s9a s10a s11a s19a s20a s28a s29a s33a",
            0.0,
            true,
            false,
        ),
        ("head_b", &[B], "s2b s12b s22b", 0.0, true, false),
        (
            "head_c",
            &[C],
            "s4c s5c s6c s16c s17c s24c s30c s31c s32c s34c",
            0.0,
            true,
            false,
        ),
        ("sw3_abc", &[A, B, C], "s35a s47 s48", 6.0, false, false),
        (
            "sw3_a",
            &[A],
            "s37a s42a s45a s46a s49a s51a",
            4.0,
            false,
            false,
        ),
        ("sw3_b", &[B], "s38b s39b s43b s49b", 4.0, false, false),
        ("sw3_c", &[C], "s41c s49c s50c", 4.0, false, false),
        ("sw2_abc", &[A, B, C], "s65a s65b s65c", 5.0, false, false),
        ("sw2_a", &[A], "s52a s53a s55a s60a s63a", 3.0, false, false),
        ("sw2_b", &[B], "s56b s58b s59b s64b", 3.0, false, false),
        ("sw2_c", &[C], "s62c s66c", 3.0, false, false),
        ("sw4_abc", &[A, B, C], "s76a s76b s76c", 5.0, false, false),
        (
            "sw4_a",
            &[A],
            "s68a s69a s70a s71a s79a s82a s88a s94a s98a",
            2.0,
            false,
            false,
        ),
        (
            "sw4_b",
            &[B],
            "s77b s80b s86b s87b s90b s95b s96b s99b",
            2.0,
            false,
            false,
        ),
        (
            "sw4_c",
            &[C],
            "s73c s74c s75c s83c s84c s85c s92c s100c",
            2.0,
            false,
            false,
        ),
        (
            "sw5_a",
            &[A],
            "s109a s111a s112a s113a s114a",
            1.0,
            false,
            true,
        ),
        ("sw5_b", &[B], "s106b s107b", 1.0, false, true),
        ("sw5_c", &[C], "s102c s103c s104c", 1.0, false, true),
    ];
    // Member kW for the block sizes of the Sw5 groups (IEEE123Loads.DSS).
    let kw = |name: &str| -> f64 {
        match name {
            "s111a" | "s112a" | "s114a" | "s102c" => 20.0,
            _ => 40.0,
        }
    };
    ROWS.iter()
        .map(|&(name, phases, members, priority, critical, blocks)| {
            let loads: Vec<String> = members.split_whitespace().map(str::to_string).collect();
            let shed = if blocks {
                let total: f64 = loads.iter().map(|l| kw(l)).sum();
                ShedMode::Blocks {
                    sizes: loads.iter().map(|l| kw(l) / total).collect(),
                }
            } else {
                ShedMode::Continuous { max_fraction: 1.0 }
            };
            LoadGroup {
                name: name.to_string(),
                loads,
                phases: Some(phases.to_vec()),
                priority,
                critical,
                shed,
            }
        })
        .collect()
}
