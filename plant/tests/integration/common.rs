//! Helpers shared by the integration tests: the EMT ones' fundamental phasors (`emt_basic`,
//! `emt_bess`, `emt_breakers`, `emt_phasor`), the islanded IEEE 123 feeder (`emt_bess`,
//! `unbalance_curves`).

use num_complex::Complex64;
use plant::emt::Simulation;
use std::f64::consts::PI;

/// Runs `cycles` whole cycles of `f` (the step must divide them into an integer number
/// of samples) and returns the RMS fundamental phasor of every node voltage over them,
/// `X = sqrt(2)/N sum x(t_k) e^{-j w t_k}` (so `x(t) = sqrt(2) Re(X e^{j w t})`).
pub fn fundamental_node_phasors(sim: &mut Simulation, f: f64, cycles: usize) -> Vec<Complex64> {
    let n = (cycles as f64 / f / sim.dt()).round() as usize;
    assert!(
        ((n as f64) * sim.dt() * f - cycles as f64).abs() < 1e-9,
        "the window is not a whole number of steps"
    );
    let w = 2.0 * PI * f;
    let mut acc = vec![Complex64::new(0.0, 0.0); sim.voltages().len()];
    for _ in 0..n {
        sim.step().unwrap();
        let rot = Complex64::from_polar(1.0, -w * sim.time());
        for (a, &v) in acc.iter_mut().zip(sim.voltages()) {
            *a += rot * v;
        }
    }
    acc.iter().map(|a| a * (2f64.sqrt() / n as f64)).collect()
}

/// Fundamental phasor of a sampled signal `x` at times `t`.
pub fn fundamental(x: &[f64], t: &[f64], f: f64) -> Complex64 {
    let w = 2.0 * PI * f;
    let s: Complex64 = x
        .iter()
        .zip(t)
        .map(|(&x, &t)| x * Complex64::from_polar(1.0, -w * t))
        .sum();
    s * (2f64.sqrt() / x.len() as f64)
}

/// The IEEE 123 feeder islanded: its source, regulator `reg1a` and switch `sw1` disabled.
pub fn islanded_ieee123() -> plant::network::Network {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let mut net = plant::dss::read_file(&path).unwrap().network;
    plant::bess::island(
        &mut net,
        &[
            "Vsource.source".into(),
            "Transformer.reg1a".into(),
            "Line.sw1".into(),
        ],
    )
    .unwrap();
    net
}
