//! Node voltages in the plan: the plant's voltage magnitudes at every load node and at the
//! PCC, linearised at an interval's operating point in the decisions an operator has
//! (each group's shed fraction, the PV curtailment, the BESS voltage set point), so that
//! the dispatch problem can hold them within ANSI C84.1 range A as affine constraints
//! ([`crate::problem::VoltageRow`]). The plan is re-linearised at its own new operating
//! point until the plant's power flow agrees with it.
//!
//! At the solved point `V` (node voltages, with the regulators' taps where they are),
//! the change of the node voltages for current injections `dI` is `dV = Y^-1 dI` (the
//! plant's factored admittance matrix; `PowerFlow::linear_response`), and the change of a
//! magnitude is `d|V_n| = Re(conj(V_n) dV_n) / |V_n|`. Then, per unit of the node's base:
//!
//! - shedding all of group g removes the currents its loads draw: `dI = +I_load` at their
//!   nodes;
//! - curtailing 1 kW of the balanced PV plant removes `conj(1 kW / (3 V1))` of positive
//!   sequence current at the PCC;
//! - raising the BESS set point by 1 pu scales the inverter's EMF: `dI` = its Norton
//!   currents divided by its present scale.
//!
//! Constant-power loads make the true response differ slightly from this constant-
//! admittance one; the re-linearisation absorbs it.

use crate::day_ahead::PlanningPlant;
use crate::problem::{RowSide, VoltageRow};
use num_complex::Complex64;

/// Node voltage limits, pu of each node's base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoltageLimits {
    /// Lowest (ANSI C84.1 range A: 0.95).
    pub lo_pu: f64,
    /// Highest (range A: 1.05).
    pub hi_pu: f64,
    /// A node enters the plan when its voltage is within this much of a limit (or
    /// beyond it), pu.
    pub screen_pu: f64,
    /// Soft margin kept inside the limits where it can be, pu.
    pub margin_pu: f64,
}

/// The sensitivity of the constrained node voltages at one operating point.
#[derive(Debug, Clone)]
pub struct Linearised {
    /// Constrained nodes (index in the power flow, `bus.node`).
    pub nodes: Vec<(usize, String)>,
    /// Their magnitudes, pu.
    pub v_pu: Vec<f64>,
    /// Per node, per group: d|V| / d(shed fraction), pu.
    pub d_shed: Vec<Vec<f64>>,
    /// Per node: d|V| / d(curtailment kW), pu per kW.
    pub d_curtail: Vec<f64>,
    /// Per node: d|V| / d(BESS set point pu), pu per pu.
    pub d_vset: Vec<f64>,
    /// Per group: the BESS's power per phase at its meter (P + jQ), its change per unit
    /// shed fraction, VA.
    pub ds_shed: Vec<[Complex64; 3]>,
    /// Its change per kW of PV curtailed, VA per kW.
    pub ds_curtail: [Complex64; 3],
    /// Its change per pu of the BESS set point, VA per pu.
    pub ds_vset: [Complex64; 3],
}

/// Fixed-point steps of [`plant::phasor::PowerFlow::incremental_response`] in the
/// sensitivities: the loads' own voltage laws (constant power, current, impedance) in
/// place of the constant admittance `Y` holds them at.
pub const RESPONSE_REFINEMENTS: usize = 1;

/// Every phase node of a bus with a load, and the PCC's phase nodes (the plant's own
/// buses excluded), in power-flow order.
pub fn constrained_nodes(plant: &PlanningPlant) -> Vec<(usize, String)> {
    let nodes = plant.pf.nodes();
    plant
        .service_nodes
        .iter()
        .map(|&i| (i, format!("{}.{}", nodes[i].bus, nodes[i].node)))
        .collect()
}

/// Linearises the constrained node voltages at the plant's present solution, solved
/// with load multipliers `m` and shed fractions `x0` per group (the sensitivity to a
/// group's shed fraction is that of its whole demand, also where it is shed now).
pub fn linearise(
    plant: &mut PlanningPlant,
    nodes: &[(usize, String)],
    m: &[f64],
    x0: &[f64],
) -> Linearised {
    // Each group's currents at its full demand at the present voltages (the loads are
    // set to it and back, `Y` kept as it is factored).
    let mut group_inj: Vec<Vec<(usize, Complex64)>> = Vec::with_capacity(plant.members.len());
    for (g, mem) in plant.members.iter().enumerate() {
        let mut inj: Vec<(usize, Complex64)> = Vec::new();
        let f = m.get(g).copied().unwrap_or(1.0);
        let now = f * (1.0 - x0.get(g).copied().unwrap_or(0.0));
        for &(i, p, q) in mem {
            plant.pf.perturb_load_power(i, p * f, q * f);
            inj.extend(plant.pf.load_node_currents(i));
            plant.pf.perturb_load_power(i, p * now, q * now);
        }
        group_inj.push(inj);
    }
    let plant: &PlanningPlant = plant;
    let pf = &plant.pf;
    let v = pf.voltages();
    let zero = Complex64::new(0.0, 0.0);
    let meter_response = plant::bess::MeterResponse::new(pf, &plant.handles).ok();
    let meter = |dv: &[Complex64]| -> [Complex64; 3] {
        meter_response.as_ref().map_or([zero; 3], |m| m.power(dv))
    };
    let info = pf.nodes();
    let v_abs: Vec<f64> = nodes.iter().map(|&(k, _)| v[k].norm_sqr().sqrt()).collect();
    let mag = |dv: &[Complex64]| -> Vec<f64> {
        nodes
            .iter()
            .zip(&v_abs)
            .map(|(&(k, _), &m)| {
                if m > 0.0 {
                    (v[k].conj() * dv[k]).re / m / info[k].vbase_v
                } else {
                    0.0
                }
            })
            .collect()
    };
    let v_pu: Vec<f64> = nodes
        .iter()
        .zip(&v_abs)
        .map(|(&(k, _), &m)| m / info[k].vbase_v)
        .collect();
    // PV: 1 kW less of balanced positive-sequence current at the PCC.
    let curtail_inj: Option<Vec<(usize, Complex64)>> = plant.handles.pv.and_then(|_| {
        let pcc = &plant.handles.pcc_bus;
        let idx: Vec<Option<usize>> = (1..=3).map(|p| pf.node_index(pcc, p)).collect();
        let vp: Vec<Complex64> = idx.iter().map(|k| k.map_or(zero, |k| v[k])).collect();
        let a = plant::sequence::A;
        let v1 = (vp[0] + a * vp[1] + a * a * vp[2]) / 3.0;
        (v1.norm_sqr() > 0.0).then(|| {
            let i1 = (Complex64::new(1e3, 0.0) / (v1 * 3.0)).conj();
            let cur = [i1, a * a * i1, a * i1];
            idx.iter()
                .zip(cur)
                .filter_map(|(k, c)| k.map(|k| (k, -c)))
                .collect()
        })
    });
    // BESS set point: its Norton currents per unit of its EMF scale.
    let vs = plant.handles.vsource;
    let scale = pf.source_scale(vs).max(1e-6);
    let vset_inj: Vec<(usize, Complex64)> = pf
        .source_injection(vs)
        .into_iter()
        .map(|(k, i)| (k, i / scale))
        .collect();
    // Every direction's response in one batch: the groups (removing a whole group
    // injects back the currents its loads draw; an empty group moves nothing), then the
    // curtailment, then the set point.
    let mut sets: Vec<&[(usize, Complex64)]> = group_inj
        .iter()
        .filter(|inj| !inj.is_empty())
        .map(|inj| &inj[..])
        .collect();
    if let Some(inj) = &curtail_inj {
        sets.push(inj);
    }
    sets.push(&vset_inj);
    let mut responses = pf
        .incremental_responses(&sets, RESPONSE_REFINEMENTS)
        .into_iter();
    let mut d_shed = vec![Vec::with_capacity(plant.members.len()); nodes.len()];
    let mut ds_shed = Vec::with_capacity(group_inj.len());
    for inj in &group_inj {
        let dv = if inj.is_empty() {
            vec![zero; v.len()]
        } else {
            responses.next().expect("one response per set")
        };
        for (n, d) in mag(&dv).into_iter().enumerate() {
            d_shed[n].push(d);
        }
        ds_shed.push(meter(&dv));
    }
    let (d_curtail, ds_curtail) = match curtail_inj {
        Some(_) => {
            let dv = responses.next().expect("one response per set");
            (mag(&dv), meter(&dv))
        }
        None => (vec![0.0; nodes.len()], [zero; 3]),
    };
    let dv = responses.next().expect("one response per set");
    let per_scale = mag(&dv);
    // The set point in pu of the inverter base: scale = v_set / v_set0.
    let v_set0 = plant.v_setpoint0_pu;
    let d_vset = per_scale.iter().map(|d| d / v_set0).collect();
    let ds_vset = meter(&dv).map(|d| d / v_set0);
    Linearised {
        nodes: nodes.to_vec(),
        v_pu,
        d_shed,
        d_curtail,
        d_vset,
        ds_shed,
        ds_curtail,
        ds_vset,
    }
}

/// Most rows per interval and side. Along a feeder section the sensitivities of
/// neighbouring nodes are nearly parallel, so of a set of nodes the one nearest the
/// limit binds first; a node left out that the plant then finds beyond a limit enters at
/// the next pass.
pub const ROWS_PER_SIDE: usize = 4;

/// Most rows per interval and side when the nodes are beyond the limit.
pub const BEYOND_ROWS_PER_SIDE: usize = 12;

/// A node's row is implied by a taken one's when their sensitivities have a cosine above
/// this and the move that brings the taken node to its limit brings this one to its own
/// (`rows`); a node beyond its limit always has its own row.
pub const PARALLEL_COS: f64 = 0.995;

/// Rows for an operating point with shed fractions `x0`, curtailment `c0_kw` and set
/// point `vset0_pu` (nominal `vset_nominal_pu`): on each side, the nodes within the
/// screen of the limit or beyond it, nearest first, without rows another implies
/// ([`PARALLEL_COS`]), at most [`ROWS_PER_SIDE`] (nodes beyond the limit, each with a row
/// of its own, up to [`BEYOND_ROWS_PER_SIDE`]); when any node is near a limit or the set
/// point is off its nominal, the lowest and the highest node of each phase too (the set
/// point moves every node, shedding with the taps held moves the phases apart); and
/// the nodes named in `keep` that are still within twice the screen. Each row holds the
/// limit (or limits) its node was picked for.
#[allow(clippy::too_many_arguments)]
pub fn rows(
    lin: &Linearised,
    lim: &VoltageLimits,
    x0: &[f64],
    c0_kw: f64,
    vset0_pu: f64,
    vset_nominal_pu: f64,
    keep: &[String],
) -> Vec<VoltageRow> {
    let mut order: Vec<usize> = (0..lin.nodes.len()).collect();
    order.sort_by(|&a, &b| lin.v_pu[a].total_cmp(&lin.v_pu[b]));
    let near_lo: Vec<usize> = order
        .iter()
        .copied()
        .filter(|&n| lin.v_pu[n] < lim.lo_pu + lim.screen_pu)
        .collect();
    let near_hi: Vec<usize> = order
        .iter()
        .rev()
        .copied()
        .filter(|&n| lin.v_pu[n] > lim.hi_pu - lim.screen_pu)
        .collect();
    let active =
        !near_lo.is_empty() || !near_hi.is_empty() || (vset0_pu - vset_nominal_pu).abs() > 1e-6;
    let sens = |n: usize| -> Vec<f64> {
        let mut v = lin.d_shed[n].clone();
        v.push(lin.d_curtail[n] * 1e3);
        v.push(lin.d_vset[n]);
        v
    };
    // How far a node's voltage has to move to reach its side's limit less the margin
    // (positive: it has to rise on the lower side, fall on the upper).
    let gap = |n: usize, side: RowSide| -> f64 {
        match side {
            RowSide::Upper => lin.v_pu[n] - (lim.hi_pu - lim.margin_pu),
            _ => lim.lo_pu + lim.margin_pu - lin.v_pu[n],
        }
    };
    // Node `b`'s row is implied by node `a`'s when their sensitivities are parallel,
    // `s_b = l s_a` (cosine above PARALLEL_COS), and the move that takes `a` to its
    // limit takes `b` to its own: `l gap_a >= gap_b`.
    let implied = |a: &[f64], gap_a: f64, b: &[f64], gap_b: f64| -> bool {
        let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let na: f64 = a.iter().map(|x| x * x).sum::<f64>();
        let nb: f64 = b.iter().map(|x| x * x).sum::<f64>();
        if na <= 0.0 || nb <= 0.0 {
            return na <= 0.0 && nb <= 0.0;
        }
        let cos = dot / (na * nb).sqrt();
        cos >= PARALLEL_COS && (dot / na) * gap_a >= gap_b
    };
    // Picked nodes, each with the limits its row holds.
    let mut pick: Vec<(usize, RowSide)> = Vec::new();
    let mut add = |n: usize, side: RowSide| match pick.iter_mut().find(|(m, _)| *m == n) {
        Some((_, s)) => *s = s.union(side),
        None => pick.push((n, side)),
    };
    for (cands, side) in [(near_lo, RowSide::Lower), (near_hi, RowSide::Upper)] {
        let mut taken: Vec<(Vec<f64>, f64)> = Vec::new();
        for n in cands {
            // Beyond the limit (by more than the margin), a node has a row of its own:
            // the plan's moves need not be along the sensitivity it parallels.
            let g = gap(n, side);
            let beyond = g > lim.margin_pu;
            if taken.len()
                >= if beyond {
                    BEYOND_ROWS_PER_SIDE
                } else {
                    ROWS_PER_SIDE
                }
            {
                break;
            }
            let sv = sens(n);
            if beyond || !taken.iter().any(|(t, gt)| implied(t, *gt, &sv, g)) {
                taken.push((sv, g));
                add(n, side);
            }
        }
    }
    if active {
        // The lowest and the highest node of each phase: shedding with the taps held
        // moves the phases apart, and the set point moves them all.
        for phase in ['1', '2', '3'] {
            let on: Vec<usize> = order
                .iter()
                .copied()
                .filter(|&n| lin.nodes[n].1.ends_with(phase))
                .collect();
            if let (Some(&lo), Some(&hi)) = (on.first(), on.last()) {
                add(lo, RowSide::Lower);
                add(hi, RowSide::Upper);
            }
        }
    }
    for (n, (_, name)) in lin.nodes.iter().enumerate() {
        if !keep.contains(name) {
            continue;
        }
        let v = lin.v_pu[n];
        if v < lim.lo_pu + 2.0 * lim.screen_pu {
            add(n, RowSide::Lower);
        }
        if v > lim.hi_pu - 2.0 * lim.screen_pu {
            add(n, RowSide::Upper);
        }
    }
    pick.sort_unstable_by_key(|&(n, _)| n);
    let mut out = Vec::new();
    for (n, side) in pick {
        let v = lin.v_pu[n];
        let name = &lin.nodes[n].1;
        out.push(VoltageRow {
            node: name.clone(),
            v0_pu: v,
            x0: x0.to_vec(),
            d_shed: lin.d_shed[n].clone(),
            c0_kw,
            d_curtail: lin.d_curtail[n],
            vset0_pu,
            d_vset: lin.d_vset[n],
            lo_pu: lim.lo_pu,
            hi_pu: lim.hi_pu,
            margin_pu: lim.margin_pu,
            side,
        });
    }
    out
}
