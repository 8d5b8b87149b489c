//! `gfems simulate`: EMT runs of the scenario's plant, with the alpha-beta PR (`srf`)
//! and/or the dual dq PI (`rrf`) inner loops, from the reference paper's operating point
//! (BESS in-phase phase currents (0.1, 0.6, 0.3) pu). Events at `--step-at` (default
//! 1 s):
//!
//! - `load-step`, the paper's control comparison (its Fig. 4): the currents step to
//!   (-0.4, 0.2, -0.1) pu (negative: the BESS absorbs), made by stepping the loads and
//!   the PV at the PCC ([`plant::emt::load_step`]);
//! - `trip`: the breakers of the loads `--loads a,b,...` (network names) and, with
//!   `--pv`, of the PV open, each pole at its next current zero (load shedding, loss of
//!   the PV); `phasor_after` in metrics.json is the power flow without them, which the
//!   EMT must settle on.
//!
//! Outputs in `--out`:
//! - `waveforms.csv`: per scheme (`control` column) and every `--record-every-us`
//!   (default 500 us): time, PCC phase voltages (V), BESS phase currents into the PCC (A),
//!   PCC phase RMS and BESS current RMS (fundamental over a sliding cycle of the island's
//!   frequency, pu of the PCC phase base and of the rated phase current), V1, V2, V0 (pu),
//!   VUF (%, the paper's), the BESS frequency (Hz);
//! - `metrics.json`: the run settings, the phasor solutions before and after the step,
//!   and per scheme the metrics of [`plant::emt::load_step::StepMetrics`]
//!   (`v2_overshoot_pct`, `v2_settling_ms`, `vpcc_rms_max_pu`, `vpcc_settling_ms`, `steps`,
//!   `wall_s`, `realtime_factor`, ...);
//! - `waveforms.svg`: per scheme (side by side) the PCC phase RMS voltages and, below, V2
//!   and V0, around the step (the paper's Fig. 4).

use crate::outln;
use crate::output::display_path;
use anyhow::{bail, Context, Result};
use clap::Args;
use ems::emt_window::emt_plant_options;
use ems::scenario::Scenario;
use ems::svg::{Chart, Series};
use num_complex::Complex64;
use plant::bess::PccState;
use plant::emt::bess::{BessEmtPlant, InnerLoop};
use plant::emt::load_step::{
    self, LoadStep, RunConfig, Sample, StepMetrics, PAPER_AFTER_PU, PAPER_BEFORE_PU,
};
use plant::unbalance::PlantCase;
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

/// EMT step, s.
const DT_S: f64 = 50e-6;

/// `gfems simulate` arguments.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    scenario: PathBuf,
    /// The event to simulate.
    #[arg(long, default_value = "load-step", value_parser = ["load-step", "trip"])]
    event: String,
    /// `--event trip`: loads whose breakers open (network names, comma-separated).
    #[arg(long, value_delimiter = ',')]
    loads: Vec<String>,
    /// `--event trip`: the PV's breaker opens.
    #[arg(long)]
    pv: bool,
    /// Inner-loop scheme: alpha-beta PR (`srf`), dual dq PI with notches (`rrf`), or both.
    #[arg(long, default_value = "both", value_parser = ["srf", "rrf", "both"])]
    control: String,
    /// Loads lumped at the PCC (`pcc`) or the scenario's feeder (`feeder`).
    #[arg(long, default_value = "pcc", value_parser = ["pcc", "feeder"])]
    network: String,
    /// Simulated time, s.
    #[arg(long, default_value_t = 2.0)]
    duration: f64,
    /// Time of the step, s.
    #[arg(long, default_value_t = 1.0)]
    step_at: f64,
    /// Quality factor of the dq scheme's 120 Hz notch filters (default: the scenario's
    /// `bess.control.notch_q`, 0.707).
    #[arg(long)]
    notch_q: Option<f64>,
    /// Recording interval of waveforms.csv, us (a multiple of the 50 us step).
    #[arg(long, default_value_t = 500.0)]
    record_every_us: f64,
    /// Output folder (created if missing).
    #[arg(long, default_value = "out/simulate")]
    out: PathBuf,
    /// Write into an output folder that holds another command's outputs.
    #[arg(long)]
    force: bool,
}

/// Which network the plant is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetworkChoice {
    /// Loads lumped at the PCC.
    Pcc,
    /// The scenario's feeder.
    Feeder,
}

impl NetworkChoice {
    /// The `--network` value.
    pub fn label(self) -> &'static str {
        match self {
            NetworkChoice::Pcc => "pcc",
            NetworkChoice::Feeder => "feeder",
        }
    }
}

/// The event, checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The paper's load step.
    LoadStep,
    /// Breakers open: these loads (network names) and, if true, the PV.
    Trip(Vec<String>, bool),
}

impl Event {
    /// Name in metrics.json.
    pub fn label(&self) -> &'static str {
        match self {
            Event::LoadStep => "load-step",
            Event::Trip(..) => "trip",
        }
    }
}

/// Checked `gfems simulate` arguments.
#[derive(Debug)]
pub struct SimulateConfig {
    /// The event.
    pub event: Event,
    /// The scenario, read and checked.
    pub scenario: Scenario,
    /// Schemes to run, in order.
    pub schemes: Vec<InnerLoop>,
    /// Network.
    pub network: NetworkChoice,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Step time, s.
    pub step_at_s: f64,
    /// Notch quality factor.
    pub notch_q: f64,
    /// Record every this many EMT steps.
    pub decimate: usize,
    /// Output folder (exists; locked).
    pub out: crate::output::OutDir,
}

impl SimulateArgs {
    /// Checks the arguments, reads the scenario and creates the output directory.
    pub fn check(self) -> Result<SimulateConfig> {
        if !self.scenario.is_file() {
            bail!(
                "scenario file {} does not exist",
                display_path(&self.scenario)
            );
        }
        let mut scenario = Scenario::from_file(&self.scenario)?;
        if let Some(q) = self.notch_q {
            if !(q.is_finite() && q > 0.0 && q <= 100.0) {
                bail!("--notch-q must be in (0, 100], got {q}");
            }
            scenario.bess.control.notch_q = q;
        }
        let notch_q = scenario.bess.control.notch_q;
        let loads: Vec<String> = self
            .loads
            .iter()
            .map(|l| l.trim().to_string())
            .filter(|l| !l.is_empty())
            .collect();
        let event = match self.event.as_str() {
            "load-step" => {
                if !loads.is_empty() || self.pv {
                    bail!("--loads and --pv go with --event trip");
                }
                Event::LoadStep
            }
            "trip" => {
                if loads.is_empty() && !self.pv {
                    bail!("--event trip needs --loads NAME[,NAME...] and/or --pv");
                }
                Event::Trip(loads, self.pv)
            }
            e => bail!("--event {e}: load-step or trip"),
        };
        let schemes = parse_schemes(&self.control)?;
        let network = match parse_networks(&self.network)?.as_slice() {
            [one] => *one,
            _ => bail!("--network {}: pcc or feeder", self.network),
        };
        if !(self.step_at.is_finite() && self.step_at >= 0.05) {
            bail!("--step-at must be at least 0.05 s, got {}", self.step_at);
        }
        if !(self.duration.is_finite() && self.duration >= self.step_at + 0.05) {
            bail!(
                "--duration must be at least 50 ms after --step-at ({} s), got {}",
                self.step_at,
                self.duration
            );
        }
        if self.duration > 60.0 {
            bail!("--duration is limited to 60 s, got {}", self.duration);
        }
        let n = self.record_every_us * 1e-6 / DT_S;
        // `n` is a ratio of decimal fractions (50 us / 50e-6 s is 0.999..., not 1).
        if !(n.round() >= 1.0 && (n - n.round()).abs() < 1e-9) {
            bail!(
                "--record-every-us must be a multiple of {} us, got {}",
                DT_S * 1e6,
                self.record_every_us
            );
        }
        let out = crate::output::OutDir::open(&self.out, "simulate", self.force)?;
        Ok(SimulateConfig {
            event,
            scenario,
            schemes,
            network,
            duration_s: self.duration,
            step_at_s: self.step_at,
            notch_q,
            decimate: n.round() as usize,
            out,
        })
    }
}

/// `--control`: `srf`, `rrf` or `both`.
fn parse_schemes(control: &str) -> Result<Vec<InnerLoop>> {
    Ok(match control {
        "both" => InnerLoop::ALL.to_vec(),
        s => vec![InnerLoop::from_label(s).context("--control: srf, rrf or both")?],
    })
}

/// `--network`: `pcc`, `feeder` or `both`.
fn parse_networks(network: &str) -> Result<Vec<NetworkChoice>> {
    Ok(match network {
        "pcc" => vec![NetworkChoice::Pcc],
        "feeder" => vec![NetworkChoice::Feeder],
        "both" => vec![NetworkChoice::Pcc, NetworkChoice::Feeder],
        n => bail!("--network {n}: pcc, feeder or both"),
    })
}

/// The two operating points and the step between them.
struct Points {
    before: PlantCase,
    state_before: PccState,
    state_after: PccState,
    step: LoadStep,
}

/// The scenario's plant on `network` at the paper's operating point before the step.
fn case_before(scenario: &Scenario, network: NetworkChoice) -> Result<(PlantCase, PccState)> {
    let spec = scenario.plant_spec();
    let f = scenario.bess.f_setpoint_hz;
    let mut case = match network {
        NetworkChoice::Pcc => PlantCase::lumped(&spec, f)?,
        NetworkChoice::Feeder => {
            let feeder = ems::limits::islanded_feeder(scenario)?;
            PlantCase::feeder(&feeder, &spec)?
        }
    };
    let state = load_step::realise_currents(&mut case, PAPER_BEFORE_PU, 1.0)
        .context("the operating point before the step")?;
    Ok((case, state))
}

fn operating_points(c: &SimulateConfig) -> Result<Points> {
    let (case, state_before) = case_before(&c.scenario, c.network)?;
    let (step, state_after) = match &c.event {
        Event::LoadStep => {
            let mut after = case.clone();
            let state = load_step::step_to(&mut after, PAPER_AFTER_PU, 1.0)
                .context("the operating point after the step")?;
            (LoadStep::from_case(&after), state)
        }
        Event::Trip(loads, pv) => {
            let step = LoadStep::trip(loads.clone(), *pv);
            let (_, state) = step
                .tripped_case(&case)
                .context("the operating point after the trip")?;
            (step, state)
        }
    };
    Ok(Points {
        step,
        before: case,
        state_before,
        state_after,
    })
}

/// One scheme's result.
struct SchemeRun {
    scheme: InnerLoop,
    samples: Vec<Sample>,
    metrics: StepMetrics,
}

/// Runs `gfems simulate`.
pub fn run(c: SimulateConfig) -> Result<()> {
    let t0 = Instant::now();
    let pts = operating_points(&c)?;
    let (i_base, v_base) = load_step::current_base(&pts.before, &pts.state_before);
    let net_label = c.network.label();
    let what = match &c.event {
        Event::LoadStep => {
            format!("BESS in-phase currents {PAPER_BEFORE_PU:?} -> {PAPER_AFTER_PU:?} pu")
        }
        Event::Trip(loads, pv) => format!(
            "from {PAPER_BEFORE_PU:?} pu, breakers open: {}{}",
            loads.join(", "),
            if *pv { " + PV" } else { "" }
        ),
    };
    eprintln!(
        "gfems: {} ({}), network {net_label}: {what} at t = {} s, {} s simulated at {} us",
        c.scenario.name,
        c.scenario.config_label(),
        c.step_at_s,
        c.duration_s,
        DT_S * 1e6
    );
    let cfg = RunConfig {
        duration_s: c.duration_s,
        t_step_s: c.step_at_s,
        decimate: c.decimate,
        v_base_v: v_base,
        i_base_a: i_base,
        vpcc_band_pu: 0.005,
    };
    let mut runs = Vec::new();
    for &scheme in &c.schemes {
        let opts = emt_plant_options(&c.scenario, scheme);
        let mut emt = BessEmtPlant::from_case(&pts.before, &opts)
            .with_context(|| format!("building the EMT plant ({})", scheme.label()))?;
        let label = scheme.label();
        let tty = std::io::stderr().is_terminal();
        let wall = Instant::now();
        let mut progress = |t: f64| {
            // Only runs that take a while report progress.
            if wall.elapsed().as_secs_f64() < 1.0 {
                return;
            }
            let rate = t / wall.elapsed().as_secs_f64().max(1e-9);
            let text = format!(
                "gfems: {label}: t = {t:.2} s of {:.2} s ({rate:.1} x real time)",
                c.duration_s
            );
            if tty {
                eprint!("\r{text}   ");
            } else if t > 0.0 {
                eprintln!("{text}");
            }
        };
        let (samples, metrics) = load_step::run(&mut emt, &pts.step, &cfg, &mut progress)
            .with_context(|| format!("simulating the {} ({label})", c.event.label()))?;
        if tty && metrics.wall_s >= 1.0 {
            eprintln!();
        }
        eprintln!(
            "gfems: {label}: V2 overshoot {:.1} %, V2 settling {:.1} ms, PCC RMS max {:.4} pu, PCC settling {:.1} ms; {} steps in {:.2} s ({:.1} x real time)",
            metrics.v2_overshoot_pct,
            metrics.v2_settling_ms,
            metrics.vpcc_rms_max_pu,
            metrics.vpcc_settling_ms,
            metrics.steps,
            metrics.wall_s,
            metrics.realtime_factor
        );
        runs.push(SchemeRun {
            scheme,
            samples,
            metrics,
        });
    }
    c.out.write("waveforms.csv", &waveforms_csv(&runs))?;
    c.out.write(
        "metrics.json",
        &metrics_json(&c, &pts, &runs, net_label, v_base, i_base),
    )?;
    c.out.write("waveforms.svg", &waveforms_svg(&c, &runs))?;
    outln!(
        "{}; {:.1} s",
        c.out
            .wrote("waveforms.svg", &["waveforms.csv", "metrics.json"]),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn waveforms_csv(runs: &[SchemeRun]) -> String {
    let mut o = String::from(
        "control,t_s,va_v,vb_v,vc_v,ia_a,ib_a,ic_a,va_rms_pu,vb_rms_pu,vc_rms_pu,ia_rms_pu,ib_rms_pu,ic_rms_pu,v1_pu,v2_pu,v0_pu,vuf_pct,f_hz\n",
    );
    for r in runs {
        for s in &r.samples {
            let _ = write!(o, "{},{:.6}", r.scheme.label(), s.t);
            for x in s.v_pcc.iter().chain(&s.i_bess) {
                let _ = write!(o, ",{x:.3}");
            }
            for x in s.v_rms_pu.iter().chain(&s.i_rms_pu) {
                let _ = write!(o, ",{x:.6}");
            }
            let _ = writeln!(
                o,
                ",{:.6},{:.7},{:.7},{:.5},{:.6}",
                s.v1_pu, s.v2_pu, s.v0_pu, s.vuf_pct, s.f_hz
            );
        }
    }
    o
}

/// A JSON number (`null` when not finite).
fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "null".into()
    }
}

fn arr(xs: &[f64]) -> String {
    let v: Vec<String> = xs.iter().map(|&x| num(x)).collect();
    format!("[{}]", v.join(", "))
}

fn phasor_json(s: &PccState, v_base: f64, i_base: f64) -> String {
    let q = &s.v_seq;
    format!(
        "{{\"v1_pu\": {}, \"v2_pu\": {}, \"v0_pu\": {}, \"vuf_pct\": {}, \"bess_current_rms_pu\": {}, \"bess_p_pu\": {}}}",
        num(q.positive.norm() / v_base),
        num(q.negative.norm() / v_base),
        num(q.zero.norm() / v_base),
        num(s.vuf * 100.0),
        arr(&s.i_bess_a.map(|i: Complex64| i.norm() / i_base)),
        arr(&s.p_w.map(|p| p / (v_base * i_base)))
    )
}

fn metrics_json(
    c: &SimulateConfig,
    pts: &Points,
    runs: &[SchemeRun],
    network: &str,
    v_base: f64,
    i_base: f64,
) -> String {
    let k = &c.scenario.bess.control;
    let mut o = String::from("{\n");
    let _ = writeln!(
        o,
        "  \"scenario\": \"{}\",",
        c.scenario.name.replace('"', "'")
    );
    let _ = writeln!(o, "  \"config\": \"{}\",", c.scenario.config_label());
    let _ = writeln!(o, "  \"event\": \"{}\",", c.event.label());
    if let Event::Trip(loads, pv) = &c.event {
        let names: Vec<String> = loads
            .iter()
            .map(|l| format!("\"{}\"", l.replace('"', "'")))
            .collect();
        let _ = writeln!(o, "  \"opened_loads\": [{}],", names.join(", "));
        let _ = writeln!(o, "  \"opened_pv\": {pv},");
    }
    let _ = writeln!(o, "  \"network\": \"{network}\",");
    let _ = writeln!(o, "  \"dt_s\": {},", num(DT_S));
    let _ = writeln!(o, "  \"control_sample_s\": {},", num(100e-6));
    let _ = writeln!(
        o,
        "  \"computation_delay\": {},",
        c.scenario.bess.control.computation_delay
    );
    let _ = writeln!(
        o,
        "  \"record_every_s\": {},",
        num(c.decimate as f64 * DT_S)
    );
    let _ = writeln!(o, "  \"duration_s\": {},", num(c.duration_s));
    let _ = writeln!(o, "  \"step_at_s\": {},", num(c.step_at_s));
    let _ = writeln!(o, "  \"currents_before_pu\": {},", arr(&PAPER_BEFORE_PU));
    if c.event == Event::LoadStep {
        let _ = writeln!(o, "  \"currents_after_pu\": {},", arr(&PAPER_AFTER_PU));
    }
    let _ = writeln!(o, "  \"v_base_v\": {},", num(v_base));
    let _ = writeln!(o, "  \"i_base_a\": {},", num(i_base));
    let _ = writeln!(
        o,
        "  \"srf_gains_pu\": {{\"kpv\": {}, \"krv\": {}, \"kpi\": {}, \"kri\": {}}},",
        num(k.kpv),
        num(k.krv),
        num(k.kpi),
        num(k.kri)
    );
    let _ = writeln!(
        o,
        "  \"rrf_gains_pu\": {{\"kpv\": {}, \"kiv\": {}, \"kpi\": {}, \"kii\": {}, \"notch_hz\": 120, \"notch_q\": {}}},",
        num(k.kpv),
        num(0.5 * k.krv),
        num(k.kpi),
        num(0.5 * k.kri),
        num(c.notch_q)
    );
    let _ = writeln!(
        o,
        "  \"phasor_before\": {},",
        phasor_json(&pts.state_before, v_base, i_base)
    );
    let _ = writeln!(
        o,
        "  \"phasor_after\": {},",
        phasor_json(&pts.state_after, v_base, i_base)
    );
    let _ = writeln!(o, "  \"v2_settling_band\": 0.02,");
    for (n, r) in runs.iter().enumerate() {
        let m = &r.metrics;
        let _ = writeln!(o, "  \"{}\": {{", r.scheme.label());
        let fields = [
            ("v2_overshoot_pct", num(m.v2_overshoot_pct)),
            ("v2_settling_ms", num(m.v2_settling_ms)),
            ("vpcc_rms_max_pu", num(m.vpcc_rms_max_pu)),
            ("vpcc_rms_min_pu", num(m.vpcc_rms_min_pu)),
            ("vpcc_settling_ms", num(m.vpcc_settling_ms)),
            ("vpcc_band_pu", num(m.vpcc_band_pu)),
            ("v2_initial_pu", num(m.v2_initial_pu)),
            ("v2_peak_pu", num(m.v2_peak_pu)),
            ("v2_final_pu", num(m.v2_final_pu)),
            ("initial_v1_v2_v0_pu_vuf_pct", arr(&m.initial_seq)),
            ("final_v1_v2_v0_pu_vuf_pct", arr(&m.final_seq)),
            ("steps", m.steps.to_string()),
            ("wall_s", num(m.wall_s)),
            ("realtime_factor", num(m.realtime_factor)),
        ];
        let body: Vec<String> = fields
            .iter()
            .map(|(k, v)| format!("    \"{k}\": {v}"))
            .collect();
        let _ = writeln!(
            o,
            "{}\n  }}{}",
            body.join(",\n"),
            if n + 1 < runs.len() { "," } else { "" }
        );
    }
    o.push_str("}\n");
    o
}

/// Places a standalone chart at (x, y) inside an outer SVG, with its clip path renamed.
fn embed(svg: &str, x: f64, y: f64, id: usize) -> String {
    svg.replacen(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" ",
        &format!("<svg x=\"{x}\" y=\"{y}\" "),
        1,
    )
    .replace("id=\"plot\"", &format!("id=\"plot{id}\""))
    .replace("url(#plot)", &format!("url(#plot{id})"))
}

fn waveforms_svg(c: &SimulateConfig, runs: &[SchemeRun]) -> String {
    let (w, h) = (560.0, 360.0);
    let t0 = (c.step_at_s - 0.1).max(0.0);
    let t1 = (c.step_at_s + 0.5).min(c.duration_s);
    let colours = ["#1f77b4", "#d62728", "#2ca02c"];
    let window = |r: &SchemeRun| -> Vec<Sample> {
        r.samples
            .iter()
            .filter(|s| s.t >= t0 && s.t <= t1)
            .copied()
            .collect()
    };
    // Common ranges so the schemes compare at a glance.
    let (mut vlo, mut vhi, mut shi) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for r in runs {
        for s in window(r) {
            for v in s.v_rms_pu {
                vlo = vlo.min(v);
                vhi = vhi.max(v);
            }
            shi = shi.max(s.v2_pu.max(s.v0_pu));
        }
    }
    let vr = ((vlo - 0.01).min(0.95), (vhi + 0.01).max(1.06));
    let sr = (0.0, 100.0 * shi * 1.1 + 1e-3);
    let mut body = String::new();
    for (col, r) in runs.iter().enumerate() {
        let s = window(r);
        let name = match r.scheme {
            InnerLoop::AlphaBetaPr => "alpha-beta PR (srf)",
            InnerLoop::DualDqPi => "dual dq PI + 120 Hz notch (rrf)",
        };
        let mut top = Chart::new(&format!("{name}: PCC RMS voltage"), "t (s)", "V (pu)");
        for (p, ph) in ["a", "b", "c"].iter().enumerate() {
            let mut ser = Series::line(
                &format!("phase {ph}"),
                colours[p],
                s.iter().map(|x| (x.t, x.v_rms_pu[p])).collect(),
            );
            ser.markers = false;
            top.series.push(ser);
        }
        top.hline(1.05, "1.05 pu");
        top.x_range = Some((t0, t1));
        top.y_range = Some(vr);
        let mut bottom = Chart::new(
            &format!("{name}: sequence voltages"),
            "t (s)",
            "% of the phase base",
        );
        for (label, colour, f) in [
            (
                "V2",
                colours[1],
                (|x: &Sample| x.v2_pu) as fn(&Sample) -> f64,
            ),
            ("V0", colours[2], |x: &Sample| x.v0_pu),
        ] {
            let mut ser = Series::line(
                label,
                colour,
                s.iter().map(|x| (x.t, 100.0 * f(x))).collect(),
            );
            ser.markers = false;
            bottom.series.push(ser);
        }
        bottom.x_range = Some((t0, t1));
        bottom.y_range = Some(sr);
        let x = col as f64 * w;
        body.push_str(&embed(&top.render(w, h), x, 0.0, 2 * col));
        body.push_str(&embed(&bottom.render(w, h), x, h, 2 * col + 1));
    }
    let total_w = w * runs.len().max(1) as f64;
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{total_w}\" height=\"{}\" viewBox=\"0 0 {total_w} {}\">\n{body}</svg>\n",
        2.0 * h,
        2.0 * h
    )
}

/// Checked `gfems bench emt` arguments.
#[derive(Debug)]
pub struct BenchEmtConfig {
    /// The scenario, read and checked.
    pub scenario: Scenario,
    /// Networks to time.
    pub networks: Vec<NetworkChoice>,
    /// Schemes to time.
    pub schemes: Vec<InnerLoop>,
    /// Simulated time per timed run, s.
    pub simulated_s: f64,
    /// Timed runs per case (the best is reported).
    pub repeats: usize,
    /// Print one JSON object.
    pub json: bool,
}

impl BenchEmtConfig {
    /// Checks raw `gfems bench emt` arguments and reads the scenario.
    pub fn check(
        scenario: &std::path::Path,
        network: &str,
        control: &str,
        simulated_s: f64,
        repeats: usize,
        json: bool,
    ) -> Result<Self> {
        if !scenario.is_file() {
            bail!("scenario file {} does not exist", display_path(scenario));
        }
        let scenario = Scenario::from_file(scenario)?;
        let networks = parse_networks(network)?;
        let schemes = parse_schemes(control)?;
        if !(simulated_s.is_finite() && (0.001..=10.0).contains(&simulated_s)) {
            bail!("--simulated-s must be in [0.001, 10], got {simulated_s}");
        }
        if !(1..=1000).contains(&repeats) {
            bail!("--repeats must be in 1..=1000, got {repeats}");
        }
        Ok(Self {
            scenario,
            networks,
            schemes,
            simulated_s,
            repeats,
            json,
        })
    }
}

/// `gfems bench emt`: EMT steps per second of the scenario's plant at 50 us (controls at
/// 100 us) from the paper's operating point, the best of `repeats` timed runs after a
/// warm-up cycle, on one thread; the real-time factor is simulated over wall time.
pub fn bench(c: &BenchEmtConfig) -> Result<()> {
    let mut rows = Vec::new();
    for &network in &c.networks {
        let (case, _) = case_before(&c.scenario, network)?;
        for &scheme in &c.schemes {
            let opts = emt_plant_options(&c.scenario, scheme);
            let mut emt = BessEmtPlant::from_case(&case, &opts)
                .with_context(|| format!("building the EMT plant ({})", scheme.label()))?;
            emt.run_until(1.0 / c.scenario.bess.f_setpoint_hz)?;
            let steps = (c.simulated_s / DT_S).round().max(1.0) as u64;
            let mut best = f64::INFINITY;
            for _ in 0..c.repeats {
                let t0 = Instant::now();
                for _ in 0..steps {
                    emt.step()?;
                }
                best = best.min(t0.elapsed().as_secs_f64());
            }
            let rate = steps as f64 / best.max(1e-12);
            let label = network.label();
            rows.push((
                label,
                scheme.label(),
                emt.sim.circuit().n_nodes(),
                emt.sim.circuit().n_components(),
                rate,
                rate * DT_S,
            ));
        }
    }
    if c.json {
        let items: Vec<String> = rows
            .iter()
            .map(|(n, s, nodes, comps, rate, rt)| {
                format!(
                    "{{\"network\": \"{n}\", \"control\": \"{s}\", \"nodes\": {nodes}, \"components\": {comps}, \"steps_per_s\": {}, \"realtime_factor\": {}}}",
                    num(*rate),
                    num(*rt)
                )
            })
            .collect();
        outln!(
            "{{\"dt_s\": {}, \"simulated_s\": {}, \"repeats\": {}, \"results\": [{}]}}",
            num(DT_S),
            num(c.simulated_s),
            c.repeats,
            items.join(", ")
        );
    } else {
        outln!(
            "EMT at {} us, best of {} runs of {} s simulated, one thread:",
            DT_S * 1e6,
            c.repeats,
            c.simulated_s
        );
        for (n, s, nodes, comps, rate, rt) in &rows {
            outln!(
                "  {n:6} {s}: {nodes:4} nodes, {comps:3} components: {rate:>10.0} steps/s, {rt:7.1}x real time"
            );
        }
    }
    Ok(())
}
