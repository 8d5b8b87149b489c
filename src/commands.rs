//! The subcommands, run on a checked [`Config`].

use crate::cli::{
    BenchPowerflowConfig, CalibrateConfig, Config, LimitsConfig, LimitsOutput, PlanConfig,
    PowerflowConfig,
};
use crate::outln;
use crate::output::{display_path, emit_stdout, write_atomic};
use anyhow::{Context, Result};
use num_complex::Complex64;
use plant::network::ControlMode;
use plant::phasor::PowerFlow;
use std::path::Path;
use std::time::Instant;

/// Runs one command.
pub fn run(config: Config) -> Result<()> {
    match config {
        Config::Powerflow(c) => powerflow(&c),
        Config::BenchPowerflow(c) => bench_powerflow(&c),
        Config::Limits(c) => limits(&c),
        Config::Calibrate(c) => calibrate(&c),
        Config::Plan(c) => plan(&c),
        Config::Run(c) => crate::run::run(c),
        Config::Serve(c) => crate::serve::run(c),
        Config::Replay(c) => crate::replay::replay(c),
        Config::BenchServe(c) => crate::replay::bench(c),
        Config::Simulate(c) => crate::simulate::run(c),
        Config::BenchEmt(c) => crate::simulate::bench(&c),
    }
}

/// A plan was written but needed slack on some constraint (exit code 3).
#[derive(Debug, thiserror::Error)]
#[error("the day cannot be served within every limit: the plan in {out} has slack on {count} constraint(s), the largest: {largest}")]
pub struct PlanWithSlack {
    /// Output directory.
    pub out: String,
    /// Violations.
    pub count: usize,
    /// The largest violation.
    pub largest: String,
}

/// A plan was written but the plant's power flow breaks one of its limits (exit code 3).
#[derive(Debug, thiserror::Error)]
#[error("the plant does not confirm the plan in {out} (status unconfirmed): {reason}")]
pub struct PlanUnconfirmed {
    /// Output directory.
    pub out: String,
    /// The first broken limit.
    pub reason: String,
}

fn plan(c: &PlanConfig) -> Result<()> {
    eprintln!(
        "gfems: planning {} from {} and {}",
        c.scenario.name,
        display_path(&c.load),
        display_path(&c.pv)
    );
    let d = ems::day_ahead::plan(&c.scenario, &c.load, &c.pv, Some(c.limit))
        .context("day-ahead planning")?;
    c.out.write("plan.csv", &ems::report::plan_csv(&d))?;
    c.out
        .write("plan.json", &ems::report::plan_json(&d, &c.scenario.name))?;
    c.out.write("plan.svg", &ems::report::plan_svg(&d))?;
    let t = &d.plan.totals;
    outln!(
        "{} intervals of {:.0} s, limit {}{}: served {:.0} kWh, shed {:.0} kWh, curtailed {:.0} kWh; max PUF {:.3}, max VUF {:.2} % (plant); status {:?}; {} plant-coupling pass(es), max |P_plan - P_plant| {:.1} kW; {:.2} s",
        d.problem.intervals(),
        d.problem.dt_s,
        crate::cli::limit_name(d.limit),
        d.puf_limit
            .map(|p| format!(
                " ({} <= {p:.3}; plant max {:.3})",
                c.scenario.ems.puf_basis.plant().label(),
                d.plant
                    .iter()
                    .map(|x| x.puf_on(c.scenario.ems.puf_basis))
                    .fold(0.0, f64::max)
            ))
            .unwrap_or_default(),
        t.served_kwh,
        t.shed_kwh,
        t.curtailed_kwh,
        d.plan.puf.iter().copied().fold(0.0, f64::max),
        d.plant.iter().map(|p| p.vuf_pct).fold(0.0, f64::max),
        d.plan.status,
        d.passes,
        d.coupling_error_kw,
        d.wall_s
    );
    for b in d.plan.binding.iter().take(8) {
        outln!(
            "binding: {:?}{} intervals {}-{} (max dual {:.3})",
            b.constraint,
            b.phase
                .map(|p| format!(" phase {}", p.letter()))
                .unwrap_or_default(),
            b.first_interval,
            b.last_interval,
            b.max_dual
        );
    }
    for r in &d.confirmation.reasons {
        outln!("plant: {r}");
    }
    outln!("{}", c.out.wrote("plan.csv", &["plan.json", "plan.svg"]));
    if d.plan.status == ems::problem::PlanStatus::WithSlack {
        return Err(PlanWithSlack {
            out: display_path(c.out.path()),
            count: d.plan.violations.len(),
            largest: d
                .plan
                .violations
                .first()
                .map(|v| v.to_string())
                .unwrap_or_default(),
        }
        .into());
    }
    if !d.confirmation.confirmed {
        return Err(PlanUnconfirmed {
            out: display_path(c.out.path()),
            reason: d
                .confirmation
                .reasons
                .iter()
                .find(|r| !r.contains("not planned"))
                .cloned()
                .unwrap_or_default(),
        }
        .into());
    }
    Ok(())
}

fn limits(c: &LimitsConfig) -> Result<()> {
    use plant::unbalance::{NetworkKind, SweepSettings};
    let settings = SweepSettings::default();
    let t0 = Instant::now();
    let configs = if c.all_configs {
        ems::limits::paper_configs(&c.scenario)
    } else {
        vec![c.scenario.clone()]
    };
    eprintln!(
        "gfems: sweeping {} configuration(s) of {} on {} thread(s)",
        configs.len(),
        c.scenario.name,
        rayon_threads()
    );
    let results = ems::limits::analyse_all(&c.scenario, &configs, &settings)?;
    let points: usize = results.iter().map(|r| r.pcc.len() + r.feeder.len()).sum();
    match c.output {
        LimitsOutput::Curves => {
            c.out
                .write("curves.csv", &ems::limits::curves_csv(&results))?;
            c.out.write(
                "curves.svg",
                &ems::limits::curves_svg(&results, NetworkKind::Feeder, c.basis),
            )?;
            c.out.write(
                "curves_pcc.svg",
                &ems::limits::curves_svg(&results, NetworkKind::Pcc, c.basis),
            )?;
        }
        LimitsOutput::Table => {
            c.out.write(
                "limits.csv",
                &ems::limits::limits_csv(&results, c.basis, &settings),
            )?;
            c.out.write(
                "limits.json",
                &ems::limits::limits_json(&results, c.basis, &settings),
            )?;
        }
    }
    outln!(
        "{} operating points solved in {:.2} s",
        points,
        t0.elapsed().as_secs_f64()
    );
    for r in &results {
        for u in [0.01, 0.03] {
            let w: Vec<String> = plant::unbalance::Basis::ALL
                .iter()
                .map(|&b| {
                    let l = ems::limits::worst_limit(r, u, b);
                    format!(
                        "{} {:.3}{}",
                        b.label(),
                        l.puf,
                        if l.binding { "" } else { " (not reached)" }
                    )
                })
                .collect();
            outln!(
                "{:<10} VUF <= {:.0} %: worst-case PUF limit {}",
                r.config,
                u * 100.0,
                w.join(", ")
            );
        }
    }
    let last = match c.output {
        LimitsOutput::Curves => c.out.wrote("curves.svg", &["curves.csv", "curves_pcc.svg"]),
        LimitsOutput::Table => c.out.wrote("limits.csv", &["limits.json"]),
    };
    outln!("{last}");
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn calibrate(c: &CalibrateConfig) -> Result<()> {
    let mut spec = c.scenario.plant_spec();
    spec.transformer.vector_group = plant::bess::VectorGroup::YYg;
    spec.grounding = None;
    let x = plant::unbalance::calibrate_zm0(&spec, 60.0, c.vuf, c.puf, (0.02, 5.0))
        .context("calibrating the zero-sequence magnetising reactance")?;
    spec.transformer.zm0_pu = Complex64::new(0.0, x);
    let check =
        plant::unbalance::calibration_limit(&spec, 60.0, c.vuf, plant::unbalance::Basis::Meter)?;
    outln!(
        "three-limb zero-sequence magnetising reactance: zm0_x_pu = {x:.4} (pu on {:.0} kVA, {:.2} kV); calibration curve reaches VUF {:.1} % at PUF {check:.4}",
        spec.transformer.rating_va / 1e3,
        spec.transformer.v_hv_v / 1e3,
        c.vuf * 100.0
    );
    // The paper's three configurations on the calibration curve, every basis.
    outln!("calibration curve (lumped loads, pf 1, half load, supplying, worst pattern):");
    for (cfg, u) in ems::limits::paper_configs(&c.scenario)
        .iter()
        .zip([c.vuf, c.vuf, 0.01])
    {
        let mut sp = cfg.plant_spec();
        sp.transformer.zm0_pu = Complex64::new(0.0, x);
        let label = cfg.config_label();
        let mut cells = Vec::new();
        for b in plant::unbalance::Basis::ALL {
            let l = plant::unbalance::calibration_limit(&sp, 60.0, u, b)?;
            cells.push(format!("{} {l:.4}", b.label()));
        }
        outln!("  {label:<9} VUF {:.0} %: {}", u * 100.0, cells.join(", "));
    }
    Ok(())
}

fn load_script(master: &Path) -> Result<plant::dss::DssScript> {
    let script = plant::dss::read_file(master)
        .with_context(|| format!("reading OpenDSS script {}", display_path(master)))?;
    for w in &script.warnings {
        eprintln!(
            "gfems: warning: {}",
            crate::output::printable(&w.to_string())
        );
    }
    Ok(script)
}

fn powerflow(c: &PowerflowConfig) -> Result<()> {
    use std::fmt::Write as _;
    let script = load_script(&c.master)?;
    let mut pf = PowerFlow::new(&script.network)
        .with_context(|| format!("compiling the circuit of {}", display_path(&c.master)))?;
    if let Some(t) = c.tolerance_pu {
        pf.set_tolerance_pu(t);
    }
    let report = pf
        .solve()
        .with_context(|| format!("solving {}", display_path(&c.master)))?;
    let dead = pf.dead_nodes();
    if !dead.is_empty() {
        let names: Vec<String> = dead
            .iter()
            .take(20)
            .map(|n| format!("{}.{}", n.bus, n.node))
            .collect();
        eprintln!(
            "gfems: warning: {} node(s) have no path to a source and are solved at 0 V (open switches or missing nodes): {}{}",
            dead.len(),
            names.join(", "),
            if dead.len() > 20 { ", ..." } else { "" }
        );
    }
    if let Some(path) = &c.voltages {
        write_voltages(&pf, path)?;
    }
    let wrote = c
        .voltages
        .as_deref()
        .map(|p| format!("wrote {}\n", display_path(p)));
    let net = pf.network();
    let mut out = String::new();
    writeln!(out, "circuit {}", net.name)?;
    writeln!(
        out,
        "converged: {} power-flow iterations in {} control iterations (control mode {:?}{})",
        report.iterations,
        report.control_iterations,
        net.options.control_mode,
        if report.controls_settled || net.options.control_mode == ControlMode::Off {
            ""
        } else {
            ", CONTROLS NOT SETTLED: control-iteration limit reached"
        }
    )?;
    let losses = pf.losses();
    writeln!(
        out,
        "losses: {:.3} kW, {:.3} kvar (lines and transformers: {:.3} kW, {:.3} kvar)",
        losses.re / 1e3,
        losses.im / 1e3,
        pf.series_losses().re / 1e3,
        pf.series_losses().im / 1e3
    )?;
    for (s, phases) in net
        .vsources
        .iter()
        .filter(|v| v.enabled)
        .zip(pf.source_powers())
    {
        let total: Complex64 = phases.iter().sum();
        let per: Vec<String> = phases
            .iter()
            .enumerate()
            .map(|(k, p)| format!("{}: {:.2} kW {:.2} kvar", k + 1, p.re / 1e3, p.im / 1e3))
            .collect();
        writeln!(
            out,
            "source {}: {:.2} kW, {:.2} kvar; per phase {}",
            s.name,
            total.re / 1e3,
            total.im / 1e3,
            per.join(", ")
        )?;
    }
    let load = pf.total_load_power();
    writeln!(
        out,
        "load: {:.2} kW, {:.2} kvar",
        load.re / 1e3,
        load.im / 1e3
    )?;
    if let Some(((lo_n, lo), (hi_n, hi))) = voltage_extremes(&pf) {
        writeln!(
            out,
            "voltage: min {:.5} pu at {}, max {:.5} pu at {}",
            lo, lo_n, hi, hi_n
        )?;
    }
    for (cap, states) in pf.controlled_capacitor_states() {
        let st: Vec<&str> = states
            .iter()
            .map(|&on| if on { "1" } else { "0" })
            .collect();
        writeln!(out, "capacitor {cap}: steps in service [{}]", st.join(" "))?;
    }
    for r in pf.regulators() {
        writeln!(
            out,
            "regulator {} ({}): tap {:.5} pu (step {:+}), compensated {:.2} V",
            r.name, r.transformer, r.tap_pu, r.step, r.v_compensated_v
        )?;
    }
    out.push_str(wrote.as_deref().unwrap_or_default());
    emit_stdout(&out)
}

/// Phase nodes (1..=3) and their pu magnitudes.
fn phase_nodes(pf: &PowerFlow) -> impl Iterator<Item = (String, u32, f64, f64)> + '_ {
    pf.nodes()
        .iter()
        .zip(pf.voltages())
        .filter(|(n, _)| n.node < 10_000)
        .map(|(n, v)| (n.bus.clone(), n.node, v.norm() / n.vbase_v, v.arg()))
}

type Extreme = (String, f64);

fn voltage_extremes(pf: &PowerFlow) -> Option<(Extreme, Extreme)> {
    let mut lo: Option<Extreme> = None;
    let mut hi: Option<Extreme> = None;
    for (bus, node, vpu, _) in phase_nodes(pf).filter(|n| n.1 <= 3) {
        let name = format!("{bus}.{node}");
        if lo.as_ref().is_none_or(|l| vpu < l.1) {
            lo = Some((name.clone(), vpu));
        }
        if hi.as_ref().is_none_or(|h| vpu > h.1) {
            hi = Some((name, vpu));
        }
    }
    Some((lo?, hi?))
}

/// Writes `bus,phase,vmag_pu,vang_deg,vmag_v` (pu of the bus's line-to-neutral base,
/// degrees, volts), sorted by bus name then node, atomically
/// (a temporary file in the same directory, renamed into place).
fn write_voltages(pf: &PowerFlow, path: &Path) -> Result<()> {
    let mut rows: Vec<(String, u32, f64, f64, f64)> = pf
        .nodes()
        .iter()
        .zip(pf.voltages())
        .filter(|(n, _)| n.node < 10_000)
        .map(|(n, v)| {
            (
                n.bus.clone(),
                n.node,
                v.norm() / n.vbase_v,
                v.arg(),
                v.norm(),
            )
        })
        .collect();
    rows.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.cmp(&b.1)));
    use std::fmt::Write as _;
    let mut text = String::from("bus,phase,vmag_pu,vang_deg,vmag_v\n");
    for (bus, node, vpu, ang, vmag_v) in rows {
        let _ = writeln!(
            text,
            "{bus},{node},{vpu:.9},{:.6},{vmag_v:.6}",
            ang.to_degrees()
        );
    }
    write_atomic(path, &text)
}

/// Load multiplier of time-series step `k` of `n`: a slow daily swing with a faster
/// ripple, 0.45..1.05. `bench/opendss_qsts.py` uses the same formula.
pub fn bench_multiplier(k: usize, n: usize) -> f64 {
    let x = k as f64 / n as f64;
    0.75 + 0.25 * (2.0 * std::f64::consts::PI * x).sin()
        + 0.05 * (2.0 * std::f64::consts::PI * 60.0 * x).sin()
}

fn bench_powerflow(c: &BenchPowerflowConfig) -> Result<()> {
    let script = load_script(&c.master)?;
    let mut net = script.network.clone();
    net.options.control_mode = ControlMode::Off;
    let mut pf = PowerFlow::new(&net).context("compiling the circuit")?;
    pf.set_tolerance_pu(c.tolerance_pu);
    let start_v = pf.voltages().to_vec();
    // Snapshot: from the no-load start each time.
    let t0 = Instant::now();
    let mut snap_iters = 0;
    for _ in 0..c.snapshots {
        pf.set_voltages(&start_v);
        snap_iters += pf.solve_power_flow().context("snapshot solve")?;
    }
    let snap_s = t0.elapsed().as_secs_f64() / c.snapshots as f64;
    // Warm re-solve: the converged circuit solved again (OpenDSS's repeated `Solve`).
    pf.solve_power_flow().context("snapshot solve")?;
    let tw = Instant::now();
    let mut warm_iters = 0;
    for _ in 0..c.snapshots {
        warm_iters += pf.solve_power_flow().context("warm re-solve")?;
    }
    let warm_s = tw.elapsed().as_secs_f64() / c.snapshots as f64;
    // Time series: warm start, multiplier changing every step.
    let t1 = Instant::now();
    let mut ts_iters = 0;
    for k in 0..c.steps {
        pf.set_load_mult(bench_multiplier(k, c.steps));
        ts_iters += pf
            .solve_power_flow()
            .with_context(|| format!("time-series step {k}"))?;
    }
    let ts_s = t1.elapsed().as_secs_f64();
    let rate = c.steps as f64 / ts_s;
    if c.json {
        outln!(
            "{{\"tool\":\"gfems\",\"nodes\":{},\"lu_nnz_l\":{},\"snapshot_us\":{:.3},\"snapshot_iterations\":{:.2},\"warm_us\":{:.3},\"warm_iterations\":{:.2},\"steps\":{},\"qsts_s\":{:.4},\"solves_per_s\":{:.1},\"iterations_per_step\":{:.3},\"tolerance_pu\":{}}}",
            pf.nodes().len(),
            pf.lu_nnz(),
            snap_s * 1e6,
            snap_iters as f64 / c.snapshots as f64,
            warm_s * 1e6,
            warm_iters as f64 / c.snapshots as f64,
            c.steps,
            ts_s,
            rate,
            ts_iters as f64 / c.steps as f64,
            c.tolerance_pu
        );
    } else {
        outln!("nodes: {}", pf.nodes().len());
        outln!(
            "snapshot from no-load start: {:.2} us ({:.1} iterations)",
            snap_s * 1e6,
            snap_iters as f64 / c.snapshots as f64
        );
        outln!(
            "warm re-solve: {:.2} us ({:.1} iterations)",
            warm_s * 1e6,
            warm_iters as f64 / c.snapshots as f64
        );
        outln!(
            "time series: {} steps in {:.3} s = {:.0} solves/s ({:.2} iterations per step, tolerance {} pu)",
            c.steps,
            ts_s,
            rate,
            ts_iters as f64 / c.steps as f64,
            c.tolerance_pu
        );
    }
    Ok(())
}
