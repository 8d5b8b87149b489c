//! EMT steps per second of the BESS plant at 50 us, best of several runs (the minimum
//! wall time is the least disturbed by other load on the machine):
//! `cargo run --release -p plant --example emt_speed [repeats]` (`EMT_SPEED_CASE=pcc`
//! or `feeder` for one network only, `EMT_SPEED_CONTROL=srf` or `rrf` for one scheme).
//! The criterion benchmark (`cargo bench -p plant --bench emt -- plant_`) measures the
//! same loops with statistics; this is for quick A/B comparisons of a change.

use num_complex::Complex64;
use plant::emt::bess::{BessEmtPlant, EmtPlantOptions, InnerLoop};
use plant::emt::load_step::{realise_currents, PAPER_BEFORE_PU};
use plant::unbalance::PlantCase;
use std::time::Instant;

fn main() {
    let repeats: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let mut spec = plant::bess::BessPlantSpec::reference("149");
    spec.transformer.zm0_pu = Complex64::new(0.0, 0.4105);
    spec.grounding = Some(plant::bess::GroundingTransformer {
        kind: plant::bess::GroundingKind::Zigzag,
        rating_va: 3.772e6,
        z0_pu: Complex64::new(0.0, 0.6185),
    });
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let mut feeder = plant::dss::read_file(&path).expect("feeder").network;
    plant::bess::island(
        &mut feeder,
        &[
            "Vsource.source".into(),
            "Transformer.reg1a".into(),
            "Line.sw1".into(),
        ],
    )
    .expect("island");
    let cases = [
        (
            "pcc",
            PlantCase::lumped(&spec, 60.0).expect("lumped"),
            20_000,
        ),
        (
            "feeder",
            PlantCase::feeder(&feeder, &spec).expect("feeder"),
            2_000,
        ),
    ];
    let only = std::env::var("EMT_SPEED_CASE").ok();
    for (name, mut case, steps) in cases {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        realise_currents(&mut case, PAPER_BEFORE_PU, 1.0).expect("operating point");
        for scheme in InnerLoop::ALL {
            let want = std::env::var("EMT_SPEED_CONTROL").ok();
            if want.as_deref().is_some_and(|w| w != scheme.label()) {
                continue;
            }
            let mut o = EmtPlantOptions::default();
            o.control.scheme = scheme;
            o.network.no_breakers = std::env::var("EMT_SPEED_NO_BREAKERS").is_ok();
            let mut emt = BessEmtPlant::from_case(&case, &o).expect("plant");
            emt.run_until(0.02).expect("run");
            let mut best = f64::INFINITY;
            for _ in 0..repeats {
                let t0 = Instant::now();
                for _ in 0..steps {
                    emt.step().expect("step");
                }
                best = best.min(t0.elapsed().as_secs_f64());
            }
            let rate = steps as f64 / best;
            println!(
                "{name:6} {:3}: {:8.0} steps/s, {:6.1}x real time at 50 us",
                scheme.label(),
                rate,
                rate * 50e-6
            );
        }
    }
}
