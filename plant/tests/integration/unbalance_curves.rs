//! PUF-VUF curves: the calibrated point, the two predictions checked against the
//! closed-form estimate from the sequence impedances, and physical invariants.

use crate::common::islanded_ieee123;
use num_complex::Complex64;
use plant::bess::{BessPlantSpec, GroundingKind, GroundingTransformer, VectorGroup};
use plant::unbalance::*;

/// The shipped calibration (scenarios/*.toml `zm0_x_pu`).
const ZM0_X_PU: f64 = 0.4105;

fn spec(group: VectorGroup, gt: bool) -> BessPlantSpec {
    let mut s = BessPlantSpec::reference("149");
    s.transformer.zm0_pu = Complex64::new(0.0, ZM0_X_PU);
    s.transformer.vector_group = group;
    s.grounding = gt.then(|| GroundingTransformer {
        kind: GroundingKind::Zigzag,
        rating_va: 3.772e6,
        z0_pu: Complex64::new(0.0, 0.6185),
    });
    s
}

/// The calibrated point: on the calibration curve (lumped loads, unity pf, half load,
/// supplying, worst pattern) Y-Yg reaches VUF 3 % at PUF 0.30.
#[test]
fn calibrated_point_is_pinned() {
    let lim = calibration_limit(&spec(VectorGroup::YYg, false), 60.0, 0.03, Basis::Meter).unwrap();
    // Recalibrating from another starting value finds the shipped value again.
    let mut s = spec(VectorGroup::YYg, false);
    s.transformer.zm0_pu = Complex64::new(0.0, 1.0);
    let x = calibrate_zm0(&s, 60.0, 0.03, 0.30, (0.05, 3.0)).unwrap();
    println!("calibrated: limit {lim:.6} at the shipped {ZM0_X_PU}; recalibrated zm0 {x:.6}");
    // The shipped reactance is the calibrated one rounded to 4 decimals (here 0.410543,
    // 4.3e-5 off), and the limit moves by dPUF/dx = -0.7 per pu around it: 3.1e-5 PUF
    // (measured 0.300031). Bisection (40 halvings of [0.05, 3]) adds nothing visible.
    // Bounds: 2e-4 on both, 5x.
    assert!((lim - 0.30).abs() < 2e-4, "calibrated limit {lim}");
    assert!((x - ZM0_X_PU).abs() < 2e-4, "calibrated zm0 {x}");
}

/// Each configuration's limits from the full solution agree with the closed-form
/// estimate from its sequence impedances within 0.02 PUF.
#[test]
fn full_solution_agrees_with_closed_form_estimate() {
    for (group, gt) in [
        (VectorGroup::YYg, false),
        (VectorGroup::YYg, true),
        (VectorGroup::DeltaYg, false),
    ] {
        let s = spec(group, gt);
        let z = sequence_impedances(&s, 60.0).unwrap();
        let case = PlantCase::lumped(&s, 60.0).unwrap();
        // The closed form stops at 1 pu of phase power: so does this sweep. Its loads sit
        // at rated voltage, which holds to 0.02 PUF down to pf 0.9 (at 0.8 the larger
        // currents' voltage drop moves the mirrored two-phase curve by 0.025).
        let settings = SweepSettings {
            loadings: vec![0.2, 0.4, 0.6, 0.8],
            power_factors: vec![1.0, 0.9],
            all_placements: false,
            p_phase_max_pu: 1.0,
            i_inverter_max_pu: f64::INFINITY,
            ..SweepSettings::default()
        };
        let pts = sweep(&case, &settings).unwrap();
        let mut checked_unbound = 0;
        let mut worst_diff = 0.0f64;
        for u in [0.01, 0.02, 0.03] {
            let (w, per) = limits(&pts, u, Basis::Meter, &|_| true);
            let mut checked = 0;
            // The worst curve and every pattern's own limiting curve.
            for l in std::iter::once(&w).chain(per.iter().map(|(_, l)| l)) {
                let Some(key) = l.worst else { continue };
                let end = pts
                    .iter()
                    .filter(|p| p.key == key)
                    .map(|p| p.state.puf)
                    .fold(0.0, f64::max);
                // Where the closed form stays just below the limit up to the phase
                // rating, the full solution must cross within 0.02 of that end.
                let cf = closed_form_limit(&z, &s, &key, u).unwrap_or(end);
                worst_diff = worst_diff.max((cf - l.puf).abs());
                assert!(
                    (cf - l.puf).abs() < 0.02,
                    "{group:?} gt {gt} VUF {u}: full {:.4} vs closed form {cf:.4} on {key:?}",
                    l.puf
                );
                checked += 1;
            }
            if group != VectorGroup::DeltaYg || u == 0.01 {
                assert!(checked >= 1, "{group:?} gt {gt} VUF {u}: no binding curve");
            }
            if checked == 0 {
                // Delta-Yg at 3 %: no curve reaches the limit. Then the sweep's
                // largest VUF is below it, and the closed form finds no crossing within
                // any curve's swept PUF either (to the same 0.02).
                let vmax = pts.iter().map(|p| p.state.vuf).fold(0.0, f64::max);
                assert!(vmax < u, "{group:?} VUF {u}: a point reaches {vmax}");
                let mut keys: Vec<_> = Vec::new();
                for p in &pts {
                    if !keys.contains(&p.key) {
                        keys.push(p.key);
                    }
                }
                for key in &keys {
                    let end = pts
                        .iter()
                        .filter(|p| p.key == *key)
                        .map(|p| p.state.puf)
                        .fold(0.0, f64::max);
                    if let Some(cf) = closed_form_limit(&z, &s, key, u) {
                        assert!(
                            cf > end - 0.02,
                            "{group:?} VUF {u}: the closed form crosses at {cf:.4} within {key:?} (swept to {end:.4})"
                        );
                    }
                }
                println!(
                    "{group:?} VUF {u}: no curve binds (largest VUF {:.3} %), closed form agrees on {} curves",
                    100.0 * vmax,
                    keys.len()
                );
                checked_unbound += 1;
            }
        }
        println!("{group:?} gt {gt}: full against closed form, worst {worst_diff:.4} PUF");
        // Delta-Yg's 3 % is the unbound one (its largest VUF is 2.31 %); every other
        // configuration and limit binds.
        let want = if group == VectorGroup::DeltaYg { 1 } else { 0 };
        assert_eq!(checked_unbound, want, "{group:?} gt {gt}");
    }
}

/// Physics of the predictions: the grounding transformer raises the Y-Yg limit (its Z0
/// is in parallel), Delta-Yg keeps VUF below 1 % far beyond and nearly linearly.
#[test]
fn predictions_follow_the_zero_sequence_impedances() {
    let lim = |group, gt| {
        let case = PlantCase::lumped(&spec(group, gt), 60.0).unwrap();
        let pts = sweep(&case, &SweepSettings::default()).unwrap();
        let all = |_: &CurveKey| true;
        (
            limits(&pts, 0.03, Basis::Meter, &all).0.puf,
            limits(&pts, 0.01, Basis::Meter, &all).0.puf,
            pts,
        )
    };
    let (yyg3, _, _) = lim(VectorGroup::YYg, false);
    let (gt3, _, _) = lim(VectorGroup::YYg, true);
    let (_, dyg1, dpts) = lim(VectorGroup::DeltaYg, false);
    assert!(gt3 > yyg3 + 0.05, "GT {gt3} vs Y-Yg {yyg3}");
    assert!(dyg1 > 0.4, "Delta-Yg 1 % limit {dyg1}");
    // Near-linear: on the one-heavy unity-pf half-load curves VUF / PUF varies < 5 %.
    let ratios: Vec<f64> = dpts
        .iter()
        .filter(|p| {
            p.key.pattern == Pattern::OneHeavy
                && p.key.pf == 1.0
                && p.key.loading == 0.4
                && p.key.direction == Direction::Supplying
                && p.state.puf > 0.05
        })
        .map(|p| p.state.vuf / p.state.puf)
        .collect();
    let (lo, hi) = ratios
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &r| (a.min(r), b.max(r)));
    assert!(
        ratios.len() > 10 && hi / lo < 1.05,
        "VUF/PUF from {lo} to {hi}"
    );
}

/// On the islanded IEEE 123 feeder: the BESS and PV supply the loads and losses, the
/// measured PUF follows the pattern asked for, and a grounding transformer takes its
/// share Z0_bess / (Z0_bess + Z0_gt) of the zero-sequence current.
#[test]
fn islanded_feeder_balances_and_follows_the_pattern() {
    let net = islanded_ieee123();
    let mut i0 = Vec::new();
    for gt in [false, true] {
        let s = spec(VectorGroup::YYg, gt);
        let mut case = PlantCase::feeder(&net, &s).unwrap();
        // One phase heavy, d = 0.1: PUF 0.2 asked for.
        let st = case.solve_point([0.7, 0.4, 0.4], 1.0).unwrap();
        let pf = &case.pf;
        let src: Complex64 = pf.source_powers().iter().flatten().sum();
        let pv: Complex64 = pf
            .inverter_powers()
            .iter()
            .flat_map(|(_, s)| s.iter())
            .sum();
        let load = pf.total_load_power();
        let losses = pf.losses();
        let mismatch = (src + pv - load - losses).norm() / load.norm();
        println!(
            "gt {gt}: mismatch {mismatch:.1e}, PUF {:.4}, VUF {:.4} %, V1 {:.4} pu",
            st.puf,
            100.0 * st.vuf,
            st.v1_pu
        );
        assert!(mismatch < 1e-6, "balance mismatch {mismatch:e}");
        if !gt {
            // Losses and the feeder's voltage-dependent loads shift it a little.
            assert!((st.puf - 0.2).abs() < 0.02, "PUF {}", st.puf);
        }
        assert!(st.vuf > 0.005 && st.vuf < 0.05, "VUF {}", st.vuf);
        assert!((st.v1_pu - 1.0).abs() < 0.05, "V1 {}", st.v1_pu);
        i0.push(st.i_seq.zero.norm());
    }
    let z = sequence_impedances(&spec(VectorGroup::YYg, true), 60.0).unwrap();
    let gt = z.z0_gt_ohm.unwrap();
    let share = (gt / (gt + z.z0_ohm)).norm();
    let got = i0[1] / i0[0];
    println!("BESS I0 share {got:.4} vs {share:.4}");
    // The closed-form share holds for loads at rated voltage on a linear network; the
    // feeder's loads and the GT-changed voltages move it by 2.6 % (0.668 against 0.651):
    // bound 5 %.
    assert!(
        (got - share).abs() < 0.05 * share,
        "BESS I0 share {got} vs {share}"
    );
}

/// The sequence model predicts V2 and V0 after a change of the BESS phase powers to
/// first order: within 2 % of the change on the feeder.
#[test]
fn sequence_model_predicts_the_change() {
    let net = islanded_ieee123();
    let s = spec(VectorGroup::YYg, false);
    let case = PlantCase::feeder(&net, &s).unwrap();
    let m = sequence_model(&case, [0.5, 0.5, 0.5], 1.0).unwrap();
    let mut c = case.clone();
    let st = c.solve_point([0.6, 0.5, 0.44], 1.0).unwrap();
    let sph = case.s_phase_va();
    let dx = [
        (st.p_w[0] - m.p_w[0]) / sph,
        (st.p_w[1] - m.p_w[1]) / sph,
        (st.p_w[2] - m.p_w[2]) / sph,
        (st.q_var[0] - m.q_var[0]) / sph,
        (st.q_var[1] - m.q_var[1]) / sph,
        (st.q_var[2] - m.q_var[2]) / sph,
    ];
    let pred: Vec<f64> = (0..4)
        .map(|i| (0..6).map(|j| m.jacobian[i][j] * dx[j]).sum())
        .collect();
    let base = [m.v2_pu[0], m.v2_pu[1], m.v0_pu[0], m.v0_pu[1]];
    // Actual, rotated to the operating point's V1 angle like the model.
    let vbase = st.v_seq.positive.norm() / st.v1_pu;
    let rot = |x: Complex64| {
        let y = x * st.v_seq.positive.conj() / st.v_seq.positive.norm() / vbase;
        [y.re, y.im]
    };
    let (a2, a0) = (rot(st.v_seq.negative), rot(st.v_seq.zero));
    let actual = [a2[0], a2[1], a0[0], a0[1]];
    let change: f64 = (0..4)
        .map(|i| (actual[i] - base[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    let err: f64 = (0..4)
        .map(|i| (actual[i] - base[i] - pred[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    println!("sequence model: first-order error {err:.2e} of a change {change:.2e}");
    assert!(change > 1e-3, "the test change is too small: {change}");
    // The remainder is second order in the 0.1 pu step of the phase powers: measured 0.8 %
    // of the change; bound 2 %.
    assert!(
        err < 0.02 * change,
        "first-order error {err:e} of a change {change:e}"
    );
}

/// The three PUF bases are linked per phase by the grounding transformer's and the
/// output transformer's own phase powers; the identity closes on the power flow to 1e-6
/// of the BESS rating. The load basis is checked against the feeder side of the PCC
/// (every non-plant element's power at the PCC node of each phase, plus the PCC loads,
/// less the PV), the meter - load and inverter - meter differences against the
/// grounding and output transformers' own losses.
#[test]
fn puf_bases_close_on_the_power_flow() {
    let net = islanded_ieee123();
    let mut with_delta_gt = spec(VectorGroup::YYg, true);
    if let Some(g) = with_delta_gt.grounding.as_mut() {
        g.kind = GroundingKind::YgDelta;
    }
    let cases = [
        ("Y-Yg", spec(VectorGroup::YYg, false)),
        ("Y-Yg+zigzag", spec(VectorGroup::YYg, true)),
        ("Y-Yg+YgDelta", with_delta_gt),
        ("Delta-Yg", spec(VectorGroup::DeltaYg, false)),
    ];
    for (label, s) in cases {
        for network in [NetworkKind::Pcc, NetworkKind::Feeder] {
            let mut case = match network {
                NetworkKind::Pcc => PlantCase::lumped(&s, 60.0).unwrap(),
                NetworkKind::Feeder => PlantCase::feeder(&net, &s).unwrap(),
            };
            case.pf.set_tolerance_pu(1e-12);
            for (p, pf, pv) in [
                ([0.7, 0.2, 0.45], 0.9, 0.3),
                ([-0.6, -0.1, -0.35], 0.95, 0.8),
            ] {
                let st = case.solve_point_pv(p, pf, pv).unwrap();
                let tol = 1e-6 * s.bess.rating_va;
                let pfl = &case.pf;
                let pcc: Vec<usize> = (1..=3)
                    .map(|k| pfl.node_index(&case.handles.pcc_bus, k).unwrap())
                    .collect();
                let plant_elements = [
                    "Line.bess_xfmr_l2".to_string(),
                    "SequenceShunt.gt".into(),
                    "Transformer.gt".into(),
                ];
                let mut demand = [0.0; 3];
                for e in pfl.elements() {
                    if plant_elements.contains(&e.name) {
                        continue;
                    }
                    let sp = pfl.element_powers(e);
                    for (c, n) in e.nodes.iter().enumerate() {
                        if let Some(k) = pcc.iter().position(|&x| Some(x) == *n) {
                            demand[k] += sp[c].re;
                        }
                    }
                }
                let loads = pfl.load_powers();
                for (k, &i) in case.pcc_loads.iter().enumerate() {
                    demand[k] += loads
                        .iter()
                        .find(|(l, _)| *l == i)
                        .map_or(0.0, |(_, s)| s.re);
                }
                for (_, sp) in pfl.inverter_powers() {
                    for (d, x) in demand.iter_mut().zip(sp) {
                        *d -= x.re;
                    }
                }
                for (k, (d, l)) in demand.iter().zip(st.p_load_w).enumerate() {
                    assert!(
                        (d - l).abs() < tol,
                        "{label} {network:?} {p:?}: phase {k} net demand {d} W vs load basis {l} W"
                    );
                }
                let absorbed = |names: &[&str]| -> f64 {
                    pfl.elements()
                        .iter()
                        .filter(|e| names.contains(&e.name.as_str()))
                        .map(|e| pfl.element_powers(e).iter().map(|x| x.re).sum::<f64>())
                        .sum()
                };
                let gt_loss = absorbed(&["SequenceShunt.gt", "Transformer.gt"]);
                let meter_minus_load: f64 = (0..3).map(|k| st.p_w[k] - st.p_load_w[k]).sum();
                assert!(
                    (meter_minus_load - gt_loss).abs() < tol,
                    "{label}: sum of P_gt {meter_minus_load} W vs GT losses {gt_loss} W"
                );
                let xfmr_loss = absorbed(&[
                    "Transformer.bess_xfmr",
                    "SequenceShunt.bess_xfmr_core",
                    "Line.bess_xfmr_l2",
                ]);
                let inv_minus_meter: f64 = (0..3).map(|k| st.p_inverter_w[k] - st.p_w[k]).sum();
                assert!(
                    (inv_minus_meter - xfmr_loss).abs() < tol,
                    "{label}: sum of P_xfmr {inv_minus_meter} W vs transformer losses {xfmr_loss} W"
                );
                // The BESS is the only source of the island.
                let sources = pfl.source_powers();
                assert_eq!(sources.len(), 1);
                let src: f64 = sources[0].iter().map(|x| x.re).sum();
                let inv: f64 = st.p_inverter_w.iter().sum();
                assert!(
                    (src - inv).abs() < tol,
                    "{label}: source {src} W vs {inv} W"
                );
                if s.grounding.is_some() {
                    // The GT moves power between phases: far more on a phase than its
                    // losses in all.
                    let most = st.p_gt_w.iter().fold(0.0f64, |a, x| a.max(x.abs()));
                    assert!(
                        most > 10e3 && most > 20.0 * gt_loss.abs(),
                        "{label}: P_gt {:?}",
                        st.p_gt_w
                    );
                }
            }
        }
    }
}

/// The calibration curve (lumped loads, unity pf, half load, supplying, worst pattern)
/// of Y-Yg with the paper's grounding transformer reaches VUF 3 % at PUF 0.455 of the
/// loads (an independent OpenDSS model of the same PCC gives 0.455) and 0.379 at the
/// meter, where the GT's exchange is added; without a GT the two are one.
#[test]
fn calibration_curve_crossings_per_basis() {
    let gt = spec(VectorGroup::YYg, true);
    let load = calibration_limit(&gt, 60.0, 0.03, Basis::Load).unwrap();
    let meter = calibration_limit(&gt, 60.0, 0.03, Basis::Meter).unwrap();
    assert!((load - 0.455).abs() < 0.01, "Y-Yg+GT puf_load {load}");
    assert!((meter - 0.379).abs() < 0.01, "Y-Yg+GT puf_meter {meter}");
    let yyg = spec(VectorGroup::YYg, false);
    let l = calibration_limit(&yyg, 60.0, 0.03, Basis::Load).unwrap();
    let m = calibration_limit(&yyg, 60.0, 0.03, Basis::Meter).unwrap();
    assert!((l - m).abs() < 1e-9, "Y-Yg load {l} vs meter {m}");
}

/// The first-order response of the islanded feeder with every load on its own law
/// (`PowerFlow::incremental_response`) against a second method, the nonlinear power
/// flow solved again after a small change of one load: within 0.5 % of the change on every
/// node once the fixed point has converged. The constant-admittance response
/// (`linear_response`, no refinement) is off by several times that, which is the error
/// the refinement removes. In a batch (`incremental_responses`) each response is the one
/// it has alone.
#[test]
fn incremental_response_matches_the_power_flow() {
    let net = islanded_ieee123();
    let s = spec(VectorGroup::YYg, true);
    let mut case = PlantCase::feeder(&net, &s).unwrap();
    case.solve_point([0.5, 0.4, 0.3], 0.9).unwrap();
    let pf = &mut case.pf;
    // The largest load, drawing 5 % more.
    let (i, p, q) = pf
        .network()
        .loads
        .iter()
        .enumerate()
        .filter(|(_, l)| l.enabled && l.p_w > 0.0)
        .map(|(i, l)| (i, l.p_w, l.q_var))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let v0 = pf.voltages().to_vec();
    let before = pf.load_node_currents(i);
    pf.perturb_load_power(i, 1.05 * p, 1.05 * q);
    let after = pf.load_node_currents(i);
    // The current the change draws at the present voltages leaves the network there.
    let inj: Vec<(usize, Complex64)> = before
        .iter()
        .zip(&after)
        .map(|(&(k, a), &(_, b))| (k, a - b))
        .collect();
    let predict = |n: usize| pf.incremental_response(&inj, n);
    let (lin0, lin1, lin8) = (predict(0), predict(1), predict(8));
    // In a batch with two other sets (twice this one, and its opposite at another node),
    // each response is the one it has alone, to the bit.
    let twice: Vec<(usize, Complex64)> = inj.iter().map(|&(k, c)| (k, c * 2.0)).collect();
    let other: Vec<(usize, Complex64)> =
        inj.iter().map(|&(k, c)| ((k + 7) % v0.len(), -c)).collect();
    for n in [0, 1, 3] {
        let batch = pf.incremental_responses(&[&twice, &inj, &other], n);
        assert_eq!(batch.len(), 3);
        assert_eq!(batch[0], pf.incremental_response(&twice, n), "{n} steps");
        assert_eq!(batch[1], pf.incremental_response(&inj, n), "{n} steps");
        assert_eq!(batch[2], pf.incremental_response(&other, n), "{n} steps");
    }
    pf.solve().unwrap();
    let dv: Vec<Complex64> = pf.voltages().iter().zip(&v0).map(|(a, b)| a - b).collect();
    let size = dv.iter().map(|d| d.norm()).fold(0.0, f64::max);
    let err = |x: &[Complex64]| {
        x.iter()
            .zip(&dv)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max)
            / size
    };
    let (e0, e1, e8) = (err(&lin0), err(&lin1), err(&lin8));
    println!("largest change {size:.3} V; error of the response: Y only {e0:.3}, 1 step {e1:.4}, 8 steps {e8:.5}");
    assert!(size > 0.2, "the test change is too small: {size} V");
    // Second order in a 5 % step; bound 0.5 %.
    assert!(e8 < 0.005, "converged response off by {e8} of the change");
    // One step takes most of the constant-admittance error away (measured 1/20).
    assert!(e1 < 0.1 * e0, "one step {e1} against Y only {e0}");
    assert!(
        e0 > 0.01,
        "the constant-admittance response is already exact: {e0}"
    );
}

/// The sequence model by the incremental response (no new power-flow solutions) against
/// the central differences of the power flow (`sequence_model_at`): the same operating
/// point and a Jacobian within 1e-3 of its largest entry (measured 5.7e-4 at most).
#[test]
fn sequence_model_methods_agree() {
    let net = islanded_ieee123();
    for (group, gt) in [
        (VectorGroup::YYg, false),
        (VectorGroup::YYg, true),
        (VectorGroup::DeltaYg, false),
    ] {
        let s = spec(group, gt);
        let mut case = PlantCase::feeder(&net, &s).unwrap();
        case.solve_point([0.6, 0.45, 0.35], 0.9).unwrap();
        let probes = case.pcc_loads;
        let handles = case.handles.clone();
        let inc = sequence_model_incremental(&case.pf, &handles, probes).unwrap();
        let fd = sequence_model_at(&mut case.pf, &handles, probes).unwrap();
        let big = fd
            .jacobian
            .iter()
            .flatten()
            .fold(0.0f64, |m, x| m.max(x.abs()));
        let diff = (0..4)
            .flat_map(|i| (0..6).map(move |j| (i, j)))
            .map(|(i, j)| (inc.jacobian[i][j] - fd.jacobian[i][j]).abs())
            .fold(0.0, f64::max);
        let point = (0..2)
            .map(|c| {
                (inc.v2_pu[c] - fd.v2_pu[c])
                    .abs()
                    .max((inc.v0_pu[c] - fd.v0_pu[c]).abs())
            })
            .fold(0.0, f64::max);
        // (The central differences solve the point again, to the solver's tolerance.)
        println!("{group:?} gt {gt}: largest entry {big:.4}, largest difference {diff:.2e}, point {point:.1e} pu");
        assert!(big > 1e-3, "no sensitivity: {big}");
        assert!(diff < 1e-3 * big, "Jacobians differ by {diff} of {big}");
        assert!(point < 1e-6, "operating points differ by {point} pu");
    }
}
