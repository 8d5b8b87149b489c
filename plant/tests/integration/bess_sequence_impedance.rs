//! Sequence impedances of the BESS plant seen from the PCC, recovered by injecting pure
//! positive, negative and zero-sequence currents, against the closed forms of the T model
//! (the paper's eqs. 7-9).

use num_complex::Complex64;
use plant::bess::{
    self, BessPlantSpec, CoreType, GroundingKind, GroundingTransformer, VectorGroup,
};
use plant::network::Network;
use plant::phasor::PowerFlow;
use plant::sequence::{A, A2};

fn par(a: Complex64, b: Complex64) -> Complex64 {
    a * b / (a + b)
}

/// (Z1, Z2, Z0) at the PCC, ohm, by injecting 1 A sequence sets.
fn measured(spec: &BessPlantSpec) -> [Complex64; 3] {
    let mut net = Network::new("plant");
    let h = bess::attach(&mut net, spec).unwrap();
    let pf = PowerFlow::new(&net).unwrap();
    let k: Vec<usize> = (1..=3)
        .map(|p| pf.node_index(&h.pcc_bus, p).unwrap())
        .collect();
    let one = Complex64::new(1.0, 0.0);
    let sets = [[one, A2, A], [one, A, A2], [one, one, one]];
    let mut z = [Complex64::new(0.0, 0.0); 3];
    for (s, set) in sets.iter().enumerate() {
        let inj: Vec<(usize, Complex64)> = (0..3).map(|p| (k[p], set[p])).collect();
        let v = pf.linear_response(&inj);
        let vs = plant::sequence::fortescue([v[k[0]], v[k[1]], v[k[2]]]);
        let (want, others) = match s {
            0 => (vs.positive, [vs.negative, vs.zero]),
            1 => (vs.negative, [vs.positive, vs.zero]),
            _ => (vs.zero, [vs.positive, vs.negative]),
        };
        // A pure sequence set must give a pure response of the same sequence.
        for o in others {
            assert!(
                o.norm() < 1e-6 * want.norm().max(1e-9),
                "sequence coupling {o}"
            );
        }
        z[s] = want;
    }
    z
}

struct Analytic {
    zl1: Complex64,
    zl2: Complex64,
    zm: Complex64,
    zm0: Complex64,
    zsrc: Complex64,
}

fn analytic(spec: &BessPlantSpec) -> Analytic {
    let t = &spec.transformer;
    let zb = t.v_hv_v * t.v_hv_v / t.rating_va;
    let n2 = (t.v_hv_v / t.v_lv_v).powi(2);
    let ym = Complex64::new(1.0 / t.rm_pu, -1.0 / t.xm_pu) / zb;
    // The transformer's 1 ppm anti-floating susceptance at each PCC-side winding terminal
    // (OpenDSS's convention) sits in parallel with the magnetising branch.
    let v_ph = t.v_hv_v / 3f64.sqrt();
    let y_ppm = Complex64::new(0.0, -1e-6 * t.rating_va / 3.0 / (v_ph * v_ph) / 2.0);
    let ym0 = match t.core {
        CoreType::ThreeLimb => (t.zm0_pu * zb).inv(),
        _ => ym,
    };
    Analytic {
        zl1: Complex64::new(t.r1_pu, t.x1_pu) * zb,
        zl2: Complex64::new(t.r2_pu, t.x2_pu) * zb,
        zm: (ym + y_ppm).inv(),
        zm0: (ym0 + y_ppm).inv(),
        // The ideal inverter's 1 micro-ohm source impedance, referred to the PCC side.
        zsrc: Complex64::new(1e-7, 1e-6) * n2,
    }
}

fn close(a: Complex64, b: Complex64, what: &str) {
    assert!(
        (a - b).norm() <= 1e-6 * b.norm(),
        "{what}: measured {a}, analytic {b}"
    );
}

fn spec(group: VectorGroup, gt: Option<GroundingKind>) -> BessPlantSpec {
    let mut s = BessPlantSpec::reference("pcc");
    s.pv = None;
    s.transformer.vector_group = group;
    s.grounding = gt.map(|kind| GroundingTransformer {
        kind,
        rating_va: 3.772e6,
        z0_pu: Complex64::new(0.02, 0.6185),
    });
    s
}

#[test]
fn y_yg_zero_sequence_is_leakage_plus_core_path() {
    let s = spec(VectorGroup::YYg, None);
    let a = analytic(&s);
    let [z1, z2, z0] = measured(&s);
    let zpos = a.zl2 + par(a.zl1 + a.zsrc, a.zm);
    close(z1, zpos, "Z1");
    close(z2, zpos, "Z2");
    close(z0, a.zl2 + a.zm0, "Z0 (eq. 7)");
}

#[test]
fn delta_yg_zero_sequence_circulates_in_the_delta() {
    let s = spec(VectorGroup::DeltaYg, None);
    let a = analytic(&s);
    let [z1, z2, z0] = measured(&s);
    let zpos = a.zl2 + par(a.zl1 + a.zsrc, a.zm);
    close(z1, zpos, "Z1");
    close(z2, zpos, "Z2");
    close(z0, a.zl2 + par(a.zl1, a.zm0), "Z0 (eq. 8)");
    // Z0 is close to the series leakage Z_l1 + Z_l2 as the paper's approximation says.
    assert!((z0 - (a.zl1 + a.zl2)).norm() / z0.norm() < 0.1);
}

#[test]
fn grounding_transformer_parallels_the_zero_sequence_paths() {
    for kind in [GroundingKind::YgDelta, GroundingKind::Zigzag] {
        let s = spec(VectorGroup::YYg, Some(kind));
        let a = analytic(&s);
        let [z1, z2, z0] = measured(&s);
        let zpos = a.zl2 + par(a.zl1 + a.zsrc, a.zm);
        close(z1, zpos, "Z1 with GT");
        close(z2, zpos, "Z2 with GT");
        let g = s.grounding.as_ref().unwrap();
        let zgt = g.z0_pu * (4160.0f64.powi(2) / g.rating_va);
        close(z0, par(zgt, a.zl2 + a.zm0), "Z0 (eq. 9)");
    }
}

#[test]
fn single_phase_bank_is_nearly_ungrounded_in_zero_sequence() {
    let mut s = spec(VectorGroup::YYg, None);
    s.transformer.core = CoreType::SinglePhaseBank;
    let a = analytic(&s);
    let [_, z2, z0] = measured(&s);
    // Here the only zero-sequence path is the 490-ohm magnetising branch, so the 1 ppm
    // anti-floating susceptances of the inverter-side winding (about 4e-7 S referred to
    // the PCC, through Z_l1) show at the 1e-4 level: the tolerance is 5e-4.
    let want = a.zl2 + a.zm;
    assert!((z0 - want).norm() < 5e-4 * want.norm(), "{z0} vs {want}");
    assert!(z0.norm() > 1000.0 * z2.norm());
}

#[test]
fn yg_delta_has_no_zero_sequence_path_from_the_pcc() {
    let s = spec(VectorGroup::YgDelta, None);
    let [z1, _, z0] = measured(&s);
    assert!(z0.norm() > 1e4 * z1.norm(), "Z0 {z0} vs Z1 {z1}");
}
