//! Command-line arguments: the raw clap structs, and the checked configuration the
//! commands run on. Everything that can be checked before work starts is checked here.

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// Raw arguments as clap parses them.
#[derive(Debug, Parser)]
#[command(name = "gfems", version, about = "Energy management for islanded, battery-formed microgrids", long_about = None)]
pub struct RawArgs {
    #[command(subcommand)]
    pub command: RawCommand,
}

/// Raw subcommands.
#[derive(Debug, Subcommand)]
pub enum RawCommand {
    /// Solve an OpenDSS script's circuit as OpenDSS's snapshot would and report it.
    Powerflow {
        /// The master .dss file (Redirect/Compile paths are relative to it).
        master: PathBuf,
        /// Write node voltages here: bus,phase,vmag_pu,vang_deg,vmag_v (pu of the bus's
        /// line-to-neutral base, degrees, volts).
        #[arg(long)]
        voltages: Option<PathBuf>,
        /// Override the convergence tolerance: the largest change of any node voltage (complex,
        /// pu of its base) between two iterations (default: the script's `Set Tolerance`, else
        /// 1e-6, a hundred times tighter than OpenDSS's default 1e-4).
        #[arg(long)]
        tolerance_pu: Option<f64>,
    },
    /// PUF-VUF curves of the scenario's plant (paper Fig. 5): curves.csv and curves.svg.
    Curves {
        /// Scenario file (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, default_value = "out/curves")]
        out: PathBuf,
        /// Write into an output folder that holds another command's outputs.
        #[arg(long)]
        force: bool,
        /// Sweep the three configurations (Y-Yg, Y-Yg+GT, Delta-Yg) on the same feeder.
        #[arg(long)]
        all_configs: bool,
        /// PUF basis of the table's limits and the plot's axis: `load` (net demand per
        /// phase at the PCC, what another EMS can compute), `meter` (the output
        /// transformer's PCC-side terminals) or `inverter` (the inverter's terminals).
        #[arg(long, default_value = "load", value_parser = ["load", "meter", "inverter"])]
        basis: String,
    },
    /// Power-unbalance limit tables and the sequence model: limits.csv and limits.json.
    Table {
        /// Scenario file (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// Output folder (created if missing).
        #[arg(long, default_value = "out/table")]
        out: PathBuf,
        /// Write into an output folder that holds another command's outputs.
        #[arg(long)]
        force: bool,
        /// Tabulate the three configurations (Y-Yg, Y-Yg+GT, Delta-Yg).
        #[arg(long)]
        all_configs: bool,
        /// PUF basis of the table's limits and the plot's axis: `load` (net demand per
        /// phase at the PCC, what another EMS can compute), `meter` (the output
        /// transformer's PCC-side terminals) or `inverter` (the inverter's terminals).
        #[arg(long, default_value = "load", value_parser = ["load", "meter", "inverter"])]
        basis: String,
    },
    /// Calibrates the three-limb zero-sequence magnetising reactance on one published
    /// point: the PUF at which the calibration curve reaches the VUF limit.
    Calibrate {
        /// Scenario file (TOML); its transformer is taken as Y-Yg without grounding.
        #[arg(long)]
        scenario: PathBuf,
        /// Target PUF (the paper: 0.30).
        #[arg(long, default_value_t = 0.30)]
        puf: f64,
        /// VUF limit, % (the paper: 3).
        #[arg(long, default_value_t = 3.0)]
        vuf_pct: f64,
    },
    /// Day-ahead plan: PV curtailment and load shedding under the battery's power,
    /// energy and unbalance limits, checked against the plant's power flow.
    Plan {
        /// Scenario file (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// Load profile (CSV, per unit of the feeder's nominal loads); default: the
        /// scenario's `ems.load_profile`, else the shipped summer day.
        #[arg(long)]
        load: Option<PathBuf>,
        /// PV profile (CSV, per unit of the PV rating); default: the scenario's, else the
        /// shipped clear summer day.
        #[arg(long)]
        pv: Option<PathBuf>,
        /// Unbalance limit model (default: the scenario's).
        #[arg(long, value_parser = ["puf", "sequence"])]
        limit: Option<String>,
        /// Output folder (created if missing).
        #[arg(long, default_value = "out/plan")]
        out: PathBuf,
        /// Write into an output folder that holds another command's outputs.
        #[arg(long)]
        force: bool,
    },
    /// The day end to end: day-ahead plan, closed-loop day with the real-time scheduler
    /// and the plant, report (intervals.csv, summary.json, fig6.svg, report.html).
    Run(crate::run::RunArgs),
    /// The real-time scheduler as an HTTP service (JSON): day-ahead plan, dispatch,
    /// limits, state, metrics; journaled in --state-dir.
    Serve(crate::serve::ServeArgs),
    /// Drives a running `gfems serve` with the plant's measurements of a day and compares
    /// its dispatches with the in-process scheduler's (`gfems run`'s).
    Replay(crate::replay::ReplayArgs),
    /// EMT simulation of an event (the paper's load step, Fig. 4): waveforms.csv,
    /// metrics.json, waveforms.svg.
    Simulate(crate::simulate::SimulateArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: RawBench,
    },
}

/// Raw benchmark subcommands.
#[derive(Debug, Subcommand)]
pub enum RawBench {
    /// p50/p99 latency of a running `gfems serve`'s /v1/dispatch at given request rates
    /// through a replayed day (bounded: stops by itself).
    Serve(crate::replay::BenchServeArgs),
    /// Snapshot solves and a quasi-static time series on a feeder, taps fixed.
    Powerflow {
        /// The master .dss file.
        master: PathBuf,
        /// Time-series steps (1 s each; 43,200 = 12 h).
        #[arg(long, default_value_t = 43_200)]
        steps: usize,
        /// Snapshot solves from the no-load start.
        #[arg(long, default_value_t = 200)]
        snapshots: usize,
        /// Convergence tolerance, pu (OpenDSS's default is 1e-4).
        #[arg(long, default_value_t = 1e-4)]
        tolerance_pu: f64,
        /// Print the result as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// EMT steps per second and real-time factor of the scenario's plant (50 us).
    Emt {
        /// Scenario file (TOML).
        #[arg(long, default_value = "scenarios/default.toml")]
        scenario: PathBuf,
        /// Loads lumped at the PCC (`pcc`), the scenario's feeder (`feeder`) or both.
        #[arg(long, default_value = "both", value_parser = ["pcc", "feeder", "both"])]
        network: String,
        /// Inner-loop scheme: `srf`, `rrf` or both.
        #[arg(long, default_value = "both", value_parser = ["srf", "rrf", "both"])]
        control: String,
        /// Simulated time per timed run, s.
        #[arg(long, default_value_t = 0.1)]
        simulated_s: f64,
        /// Timed runs per case; the best is reported.
        #[arg(long, default_value_t = 15)]
        repeats: usize,
        /// Print the result as one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// The limit model's name as on the command line and in the outputs (`puf`, `sequence`).
pub fn limit_name(l: ems::scenario::LimitModel) -> &'static str {
    match l {
        ems::scenario::LimitModel::Puf => "puf",
        ems::scenario::LimitModel::Sequence => "sequence",
    }
}

/// Parses the process arguments (exits with code 2 on a usage error).
pub fn parse() -> RawArgs {
    RawArgs::parse()
}

/// A checked configuration.
#[derive(Debug)]
pub enum Config {
    /// `gfems powerflow`.
    Powerflow(PowerflowConfig),
    /// `gfems bench powerflow`.
    BenchPowerflow(BenchPowerflowConfig),
    /// `gfems curves` / `gfems table`.
    Limits(LimitsConfig),
    /// `gfems calibrate`.
    Calibrate(CalibrateConfig),
    /// `gfems plan`.
    Plan(PlanConfig),
    /// `gfems run`.
    Run(crate::run::RunConfig),
    /// `gfems serve`.
    Serve(crate::serve::ServeConfig),
    /// `gfems replay`.
    Replay(crate::replay::ReplayConfig),
    /// `gfems bench serve`.
    BenchServe(crate::replay::BenchServeConfig),
    /// `gfems simulate`.
    Simulate(crate::simulate::SimulateConfig),
    /// `gfems bench emt`.
    BenchEmt(crate::simulate::BenchEmtConfig),
}

/// Checked `plan` arguments.
#[derive(Debug)]
pub struct PlanConfig {
    /// The scenario.
    pub scenario: ems::scenario::Scenario,
    /// Load profile; exists.
    pub load: PathBuf,
    /// PV profile; exists.
    pub pv: PathBuf,
    /// Limit model.
    pub limit: ems::scenario::LimitModel,
    /// Output folder (exists or was created; locked).
    pub out: crate::output::OutDir,
}

/// Which outputs a limits run writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitsOutput {
    /// curves.csv and curves.svg.
    Curves,
    /// limits.csv and limits.json.
    Table,
}

/// Checked `curves`/`table` arguments.
#[derive(Debug)]
pub struct LimitsConfig {
    /// The scenario, read and checked.
    pub scenario: ems::scenario::Scenario,
    /// Output folder (exists or was created; locked).
    pub out: crate::output::OutDir,
    /// All three configurations.
    pub all_configs: bool,
    /// What to write.
    pub output: LimitsOutput,
    /// PUF basis of the table (and the plot's axis).
    pub basis: plant::unbalance::Basis,
}

/// Checked `calibrate` arguments.
#[derive(Debug)]
pub struct CalibrateConfig {
    /// The scenario.
    pub scenario: ems::scenario::Scenario,
    /// Target PUF, in (0, 1).
    pub puf: f64,
    /// VUF limit, ratio, in (0, 0.2).
    pub vuf: f64,
}

fn read_scenario(path: &std::path::Path) -> Result<ems::scenario::Scenario> {
    check_input(path)?;
    Ok(ems::scenario::Scenario::from_file(path)?)
}

/// Checked `powerflow` arguments.
#[derive(Debug)]
pub struct PowerflowConfig {
    /// Master file; exists.
    pub master: PathBuf,
    /// Output CSV path; its directory exists.
    pub voltages: Option<PathBuf>,
    /// Tolerance override, pu; positive and finite.
    pub tolerance_pu: Option<f64>,
}

/// Checked `bench powerflow` arguments.
#[derive(Debug)]
pub struct BenchPowerflowConfig {
    /// Master file; exists.
    pub master: PathBuf,
    /// Time-series steps, at least 1.
    pub steps: usize,
    /// Snapshot repetitions, at least 1.
    pub snapshots: usize,
    /// Tolerance, pu; positive and finite.
    pub tolerance_pu: f64,
    /// JSON output.
    pub json: bool,
}

fn check_input(path: &std::path::Path) -> Result<()> {
    if !path.is_file() {
        bail!(
            "input file {} does not exist",
            crate::output::display_path(path)
        );
    }
    Ok(())
}

fn check_output(path: &std::path::Path) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        bail!(
            "output directory {} of {} does not exist",
            crate::output::display_path(dir),
            crate::output::display_path(path)
        );
    }
    if path.is_dir() {
        bail!(
            "{} is a folder: give the path of the file to write",
            crate::output::display_path(path)
        );
    }
    Ok(())
}

fn check_tolerance(t: f64) -> Result<()> {
    if !(t.is_finite() && t > 0.0 && t < 0.1) {
        bail!("--tolerance-pu must be in (0, 0.1), got {t}");
    }
    Ok(())
}

impl Config {
    /// Checks raw arguments.
    pub fn from_raw(raw: RawArgs) -> Result<Self> {
        let (is_curves, command) = match raw.command {
            RawCommand::Curves { .. } => (true, "curves"),
            _ => (false, "table"),
        };
        Ok(match raw.command {
            RawCommand::Powerflow {
                master,
                voltages,
                tolerance_pu,
            } => {
                check_input(&master)?;
                if let Some(v) = &voltages {
                    check_output(v)?;
                }
                if let Some(t) = tolerance_pu {
                    check_tolerance(t)?;
                }
                Config::Powerflow(PowerflowConfig {
                    master,
                    voltages,
                    tolerance_pu,
                })
            }
            RawCommand::Curves {
                scenario,
                out,
                force,
                all_configs,
                basis,
            }
            | RawCommand::Table {
                scenario,
                out,
                force,
                all_configs,
                basis,
            } => {
                let Some(basis) = plant::unbalance::Basis::parse(&basis) else {
                    bail!("--basis must be load, meter or inverter, got {basis}");
                };
                let output = if is_curves {
                    LimitsOutput::Curves
                } else {
                    LimitsOutput::Table
                };
                let scenario = read_scenario(&scenario)?;
                let out = crate::output::OutDir::open(&out, command, force)?;
                Config::Limits(LimitsConfig {
                    scenario,
                    out,
                    all_configs,
                    output,
                    basis,
                })
            }
            RawCommand::Plan {
                scenario,
                load,
                pv,
                limit,
                out,
                force,
            } => {
                let scenario = read_scenario(&scenario)?;
                let (dl, dp) = ems::day_ahead::default_profiles(&scenario);
                let load = load.unwrap_or(dl);
                let pv = pv.unwrap_or(dp);
                check_input(&load)?;
                check_input(&pv)?;
                let limit = match limit.as_deref() {
                    Some("sequence") => ems::scenario::LimitModel::Sequence,
                    Some(_) => ems::scenario::LimitModel::Puf,
                    None => scenario.ems.limit,
                };
                let out = crate::output::OutDir::open(&out, "plan", force)?;
                Config::Plan(PlanConfig {
                    scenario,
                    load,
                    pv,
                    limit,
                    out,
                })
            }
            RawCommand::Run(a) => Config::Run(a.check()?),
            RawCommand::Serve(a) => Config::Serve(a.check()?),
            RawCommand::Replay(a) => Config::Replay(a.check()?),
            RawCommand::Bench {
                what: RawBench::Serve(a),
            } => Config::BenchServe(a.check()?),
            RawCommand::Simulate(a) => Config::Simulate(a.check()?),
            RawCommand::Calibrate {
                scenario,
                puf,
                vuf_pct,
            } => {
                let scenario = read_scenario(&scenario)?;
                if !(puf > 0.0 && puf < 1.0) {
                    bail!("--puf must be in (0, 1), got {puf}");
                }
                if !(vuf_pct > 0.0 && vuf_pct < 20.0) {
                    bail!("--vuf-pct must be in (0, 20), got {vuf_pct}");
                }
                Config::Calibrate(CalibrateConfig {
                    scenario,
                    puf,
                    vuf: vuf_pct / 100.0,
                })
            }
            RawCommand::Bench {
                what:
                    RawBench::Powerflow {
                        master,
                        steps,
                        snapshots,
                        tolerance_pu,
                        json,
                    },
            } => {
                check_input(&master)?;
                check_tolerance(tolerance_pu)?;
                if steps == 0 || snapshots == 0 {
                    bail!("--steps and --snapshots must be at least 1");
                }
                Config::BenchPowerflow(BenchPowerflowConfig {
                    master,
                    steps,
                    snapshots,
                    tolerance_pu,
                    json,
                })
            }
            RawCommand::Bench {
                what:
                    RawBench::Emt {
                        scenario,
                        network,
                        control,
                        simulated_s,
                        repeats,
                        json,
                    },
            } => Config::BenchEmt(crate::simulate::BenchEmtConfig::check(
                &scenario,
                &network,
                &control,
                simulated_s,
                repeats,
                json,
            )?),
        })
    }
}
