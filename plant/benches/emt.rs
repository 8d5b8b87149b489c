//! EMT steps per second at 50 us.
//!
//! - `feeder30`: a three-phase circuit of 30 nodes: a Thevenin source at 4.16 kV, a Dyg
//!   5 MVA transformer to 480 V, nine coupled pi sections (with shunt C) in a chain and an
//!   R-L load at every bus (3 + 27 nodes + the source's);
//! - `ieee123`: the IEEE 123 feeder as read from its OpenDSS files (loads at rated
//!   impedance, regulators at their scripted taps);
//! - `bess_pcc`: the averaged inverter with LC filter, alpha-beta PR voltage and current
//!   loops at 100 us, Yg-yg transformer to 4.16 kV and a lumped unbalanced load;
//! - `plant_pcc` and `plant_feeder`: the full EMT plant of [`plant::emt::bess`] (the
//!   grid-forming BESS with droop, secondary and each inner-loop scheme, the output
//!   transformer, magnetising shunt, zigzag grounding transformer, PV and loads lumped
//!   at the PCC / the islanded IEEE 123 feeder), at the paper's operating point
//!   (BESS currents (0.1, 0.6, 0.3) pu).
//!
//! Throughput is reported in steps (elements) per second; the real-time factor at 50 us
//! is that divided by 20 000.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use num_complex::Complex64;
use plant::emt::build::NetworkOptions;
use plant::emt::control::{BessBase, Pr, DEFAULT_SAMPLE_S};
use plant::emt::elements::Capacitor;
use plant::emt::inverter::{AveragedInverter, InverterParams};
use plant::emt::{Circuit, ComponentId, Simulation};
use plant::linalg::RMat;
use plant::network::*;
use plant::sequence::{clarke, inverse_clarke};
use std::hint::black_box;

const DT: f64 = 50e-6;
const STEPS: u64 = 2000;

fn winding(bus: &str, nodes: Vec<u32>, conn: Connection, kv: f64) -> Winding {
    Winding {
        terminal: Terminal::new(bus, nodes),
        conn,
        kv,
        kva: 5000.0,
        r_pct: 0.12,
        tap_pu: 1.0,
        min_tap_pu: 0.9,
        max_tap_pu: 1.1,
        num_taps: 32,
        rneut_ohm: -1.0,
        xneut_ohm: 0.0,
    }
}

fn load(name: &str, bus: &str, kv: f64, p: f64, nodes: Vec<u32>, phases: usize) -> Load {
    Load {
        name: name.into(),
        phases,
        bus1: Terminal::new(bus, nodes),
        conn: Connection::Wye,
        kv,
        p_w: p,
        q_var: 0.3 * p,
        model: LoadModel::ConstantZ,
        vminpu: 0.0,
        vmaxpu: 10.0,
        vlowpu: 0.0,
        enabled: true,
    }
}

fn feeder30() -> Network {
    let mut n = Network::new("bench");
    n.vsources.push(Vsource {
        name: "s".into(),
        phases: 3,
        bus1: Terminal::new("src", vec![1, 2, 3]),
        bus2: Terminal::new("src", vec![0, 0, 0]),
        base_kv: 4.16,
        pu: 1.0,
        angle_rad: 0.0,
        frequency_hz: 60.0,
        z1_ohm: Complex64::new(0.05, 0.4),
        z0_ohm: Complex64::new(0.1, 1.2),
        enabled: true,
    });
    n.transformers.push(Transformer {
        name: "t".into(),
        phases: 3,
        windings: vec![
            winding("src", vec![1, 2, 3], Connection::Delta, 4.16),
            winding("b0", vec![1, 2, 3, 0], Connection::Wye, 0.48),
        ],
        xsc_pct: vec![6.0],
        noload_loss_pct: 0.5,
        imag_pct: 0.5,
        ppm_antifloat: 1.0,
        bank: None,
        enabled: true,
    });
    let r = RMat::from_rows(&[
        vec![0.30, 0.10, 0.10],
        vec![0.10, 0.30, 0.10],
        vec![0.10, 0.10, 0.30],
    ])
    .unwrap()
    .scaled(1e-3);
    let x = RMat::from_rows(&[
        vec![0.40, 0.15, 0.12],
        vec![0.15, 0.40, 0.15],
        vec![0.12, 0.15, 0.40],
    ])
    .unwrap()
    .scaled(1e-3);
    let c = RMat::self_mutual(3, 10e-12, -2e-12);
    for k in 0..9 {
        n.lines.push(Line {
            name: format!("l{k}"),
            phases: 3,
            bus1: Terminal::new(&format!("b{k}"), vec![1, 2, 3]),
            bus2: Terminal::new(&format!("b{}", k + 1), vec![1, 2, 3]),
            length_m: 30.0,
            r_ohm_per_m: r.clone(),
            x_ohm_per_m: x.clone(),
            x_frequency_hz: 60.0,
            c_f_per_m: c.clone(),
            linecode: None,
            is_switch: false,
            closed: [true, true],
            enabled: true,
        });
        n.loads.push(load(
            &format!("ld{k}"),
            &format!("b{}", k + 1),
            0.48,
            300e3,
            vec![1, 2, 3, 0],
            3,
        ));
    }
    n
}

fn bench_feeder30(c: &mut Criterion) {
    let net = feeder30();
    let mut circ = Circuit::new();
    circ.add_network(&net, &NetworkOptions::default()).unwrap();
    let nodes = circ.n_nodes();
    let mut sim = Simulation::new(circ, DT).unwrap();
    sim.run_until(0.1).unwrap();
    let mut g = c.benchmark_group("emt");
    g.throughput(Throughput::Elements(STEPS));
    g.bench_function(format!("feeder30 ({nodes} nodes) x{STEPS} steps"), |b| {
        b.iter(|| {
            for _ in 0..STEPS {
                sim.step().unwrap();
            }
            black_box(sim.voltage(1))
        })
    });
    g.finish();
}

struct Bess {
    sim: Simulation,
    inv: ComponentId,
    prv: [Pr; 2],
    pri: [Pr; 2],
    pending: [f64; 3],
    k: u64,
    vb: f64,
}

impl Bess {
    fn new() -> Self {
        let base = BessBase::default();
        let mut n = Network::new("pcc");
        n.transformers.push(Transformer {
            name: "t".into(),
            phases: 3,
            windings: vec![
                winding("inv", vec![1, 2, 3, 4], Connection::Wye, 0.48),
                winding("pcc", vec![1, 2, 3, 0], Connection::Wye, 4.16),
            ],
            xsc_pct: vec![6.0],
            noload_loss_pct: 0.5,
            imag_pct: 0.5,
            ppm_antifloat: 1.0,
            bank: None,
            enabled: true,
        });
        n.loads
            .push(load("l3", "pcc", 4.16, 1.0e6, vec![1, 2, 3, 0], 3));
        n.loads.push(load("l1", "pcc", 2.4, 0.3e6, vec![1, 0], 1));
        let mut c = Circuit::new();
        let t = [c.node("inv", 1), c.node("inv", 2), c.node("inv", 3)];
        let inv = AveragedInverter::new("bess", &mut c, t, &InverterParams::default()).unwrap();
        let inv = c.add(inv);
        c.add_network(&n, &NetworkOptions::default()).unwrap();
        for (k, &nd) in t.iter().enumerate() {
            let cf = Capacitor::new(&format!("cf{k}"), nd, 0, 5000e-6).unwrap();
            c.add(cf);
        }
        let ts = DEFAULT_SAMPLE_S;
        Self {
            sim: Simulation::new(c, DT).unwrap(),
            inv,
            prv: [
                base.voltage_pr(2.0, 1000.0, 60.0, ts),
                base.voltage_pr(2.0, 1000.0, 60.0, ts),
            ],
            pri: [
                base.current_pr(4.0, 200.0, 60.0, ts),
                base.current_pr(4.0, 200.0, 60.0, ts),
            ],
            pending: [0.0; 3],
            k: 0,
            vb: base.v_base(),
        }
    }

    fn step(&mut self) {
        if self.k & 1 == 0 {
            let t = self.sim.time();
            let pending = self.pending;
            self.sim
                .component_mut::<AveragedInverter>(self.inv)
                .unwrap()
                .set_command(pending);
            let inv = self.sim.component::<AveragedInverter>(self.inv).unwrap();
            let il = clarke(inv.currents());
            let vo = clarke(inv.terminal_voltages(self.sim.voltages()));
            let th = 2.0 * std::f64::consts::PI * 60.0 * t;
            let r = [self.vb * th.cos(), self.vb * th.sin()];
            let ev = [r[0] - vo[0], r[1] - vo[1]];
            let iref = [self.prv[0].step(ev[0]), self.prv[1].step(ev[1])];
            let ei = [iref[0] - il[0], iref[1] - il[1]];
            let v = [self.pri[0].step(ei[0]), self.pri[1].step(ei[1])];
            self.pending = inverse_clarke([v[0], v[1], 0.0]);
        }
        self.sim.step().unwrap();
        self.k += 1;
    }
}

fn bench_bess_pcc(c: &mut Criterion) {
    let mut b = Bess::new();
    for _ in 0..2000 {
        b.step();
    }
    let nodes = b.sim.circuit().n_nodes();
    let mut g = c.benchmark_group("emt");
    g.throughput(Throughput::Elements(STEPS));
    g.bench_function(
        format!("bess_pcc with PR control ({nodes} nodes) x{STEPS} steps"),
        |bch| {
            bch.iter(|| {
                for _ in 0..STEPS {
                    b.step();
                }
                black_box(b.sim.voltage(1))
            })
        },
    );
    g.finish();
}

fn bench_ieee123(c: &mut Criterion) {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let net = plant::dss::read_file(&path).unwrap().network;
    let mut circ = Circuit::new();
    circ.add_network(&net, &NetworkOptions::default()).unwrap();
    let nodes = circ.n_nodes();
    let comps = circ.n_components();
    let mut sim = Simulation::new(circ, DT).unwrap();
    sim.run_until(0.02).unwrap();
    let mut g = c.benchmark_group("emt");
    g.throughput(Throughput::Elements(STEPS));
    g.bench_function(
        format!("ieee123 ({nodes} nodes, {comps} components) x{STEPS} steps"),
        |b| {
            b.iter(|| {
                for _ in 0..STEPS {
                    sim.step().unwrap();
                }
                black_box(sim.voltage(1))
            })
        },
    );
    g.finish();
}

fn plant_spec() -> plant::bess::BessPlantSpec {
    let mut spec = plant::bess::BessPlantSpec::reference("149");
    spec.transformer.zm0_pu = Complex64::new(0.0, 0.4105);
    spec.grounding = Some(plant::bess::GroundingTransformer {
        kind: plant::bess::GroundingKind::Zigzag,
        rating_va: 3.772e6,
        z0_pu: Complex64::new(0.0, 0.6185),
    });
    spec
}

fn bench_plant(c: &mut Criterion) {
    use plant::emt::bess::{BessEmtPlant, EmtPlantOptions, InnerLoop};
    use plant::emt::load_step::{realise_currents, PAPER_BEFORE_PU};
    use plant::unbalance::PlantCase;
    let spec = plant_spec();
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/ieee123/IEEE123Master.dss");
    let mut feeder = plant::dss::read_file(&path).unwrap().network;
    plant::bess::island(
        &mut feeder,
        &[
            "Vsource.source".into(),
            "Transformer.reg1a".into(),
            "Line.sw1".into(),
        ],
    )
    .unwrap();
    let cases = [
        ("plant_pcc", PlantCase::lumped(&spec, 60.0).unwrap()),
        ("plant_feeder", PlantCase::feeder(&feeder, &spec).unwrap()),
    ];
    let mut g = c.benchmark_group("emt");
    g.throughput(Throughput::Elements(STEPS));
    for (name, mut case) in cases {
        realise_currents(&mut case, PAPER_BEFORE_PU, 1.0).unwrap();
        for scheme in InnerLoop::ALL {
            let mut o = EmtPlantOptions::default();
            o.control.scheme = scheme;
            let mut emt = BessEmtPlant::from_case(&case, &o).unwrap();
            let nodes = emt.sim.circuit().n_nodes();
            let comps = emt.sim.circuit().n_components();
            emt.run_until(0.02).unwrap();
            g.bench_function(
                format!(
                    "{name} {} ({nodes} nodes, {comps} components) x{STEPS} steps",
                    scheme.label()
                ),
                |b| {
                    b.iter(|| {
                        for _ in 0..STEPS {
                            emt.step().unwrap();
                        }
                        black_box(emt.sim.voltage(1))
                    })
                },
            );
        }
    }
    g.finish();
}

criterion_group!(
    benches,
    bench_feeder30,
    bench_bess_pcc,
    bench_ieee123,
    bench_plant
);
criterion_main!(benches);
