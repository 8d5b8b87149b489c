//! The published limit tables are safe as published: on random operating points of the
//! feeder (loading, power factor, direction, unbalance in any direction, PV level) that
//! the sweep did not run, every point whose PUF on a basis is within that basis's limit
//! keeps VUF within the VUF limit. A reduced sweep and a few hundred points per
//! configuration here; the shipped sweep over 12,000 candidates per configuration is
//! `cargo run --release -p ems --example limits_safety` (README).

use ems::limits;
use ems::scenario::Scenario;
use plant::unbalance::{self, Direction, Pattern, PlantCase, RandomPoints, SweepSettings};

#[test]
fn random_points_within_the_table_stay_within_the_vuf_limit() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/ieee123-yyg-gt.toml"
    );
    let s = Scenario::from_file(path.as_ref()).unwrap();
    let settings = SweepSettings {
        loadings: vec![0.3, 0.5, 0.7],
        power_factors: vec![1.0, 0.9],
        directions: vec![Direction::Supplying, Direction::Absorbing],
        patterns: Pattern::ALL.to_vec(),
        pv_extra_pu: vec![0.0, 0.5],
        ..SweepSettings::default()
    };
    let feeder = limits::islanded_feeder(&s).unwrap();
    let r = RandomPoints {
        count: 300,
        seed: 7,
        loading_pu: (0.3, 0.7),
        power_factor: (0.9, 1.0),
        puf_max: 0.6,
        pv_extra_pu: (0.0, 0.5),
        i_inverter_max_pu: 1.0,
    };
    for c in limits::paper_configs(&s) {
        let a = limits::analyse_all(&c, std::slice::from_ref(&c), &settings)
            .unwrap()
            .remove(0);
        let case = PlantCase::feeder(&feeder, &c.plant_spec()).unwrap();
        let pts = unbalance::random_points(&case, &r).unwrap();
        assert!(
            pts.len() >= 250,
            "{}: {} points within rating",
            a.config,
            pts.len()
        );
        for rep in limits::safety_check(&a, &pts, &settings) {
            assert_eq!(
                rep.above,
                0,
                "{} {} VUF {} %: {} of {} admitted points above the limit, worst {:.3} % at {:?}",
                rep.config,
                rep.basis,
                rep.vuf_limit_pct,
                rep.above,
                rep.admitted,
                rep.worst_vuf_pct,
                rep.worst_point
            );
            // Not vacuous: at the 3 % limit a fair share of the points is admitted, and
            // the worst of them comes close to the limit.
            if rep.vuf_limit_pct == 3.0 && a.config != "Delta-Yg" {
                assert!(rep.admitted >= 60, "{rep:?}");
                assert!(rep.worst_vuf_pct > 2.0, "{rep:?}");
            }
        }
    }
}
