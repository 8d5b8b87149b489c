//! Scenarios: everything a run needs, in one TOML file, with the reference paper's values
//! as defaults (docs/DESIGN.md section 1).
//!
//! Paths inside a scenario are relative to the scenario file. Unknown keys, missing
//! required values and values outside their physical range are errors that name the
//! file, the key and the reason. Per-unit values are on the element's own rating and
//! rated voltage.
//!
//! ```toml
//! name = "ieee123-yyg-gt"
//! [feeder]
//! master = "ieee123/IEEE123Master.dss"
//! disable = ["Vsource.source", "Transformer.reg1a", "Line.sw1"]
//! pcc_bus = "149"
//! [transformer]
//! vector_group = "Y-Yg"
//! [grounding]
//! kind = "zigzag"
//! ```
//!
//! ```
//! let s = ems::scenario::Scenario::from_toml_str(
//!     "name = \"t\"\n[feeder]\nmaster = \"f.dss\"\n", std::path::Path::new("s.toml")).unwrap();
//! assert_eq!(s.bess.rating_kva, 2000.0);
//! assert_eq!(s.transformer.vector_group, "Y-Yg");
//! ```

use num_complex::Complex64;
use plant::bess::{
    Bess, BessPlantSpec, CoreType, GroundingKind, GroundingTransformer, OutputTransformer, PvPlant,
    VectorGroup,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors reading a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// Scenario file.
        file: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key or a wrong type (toml names the key, line and column).
    #[error("{file}: {message}")]
    Syntax {
        /// Scenario file.
        file: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value outside its physical range.
    #[error("{file}: `{key}`: {reason}")]
    Value {
        /// Scenario file.
        file: PathBuf,
        /// Dotted key.
        key: String,
        /// Why it is rejected.
        reason: String,
    },
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name (used in outputs).
    pub name: String,
    /// The feeder and how it is islanded.
    pub feeder: Feeder,
    /// The battery.
    #[serde(default)]
    pub bess: BessSection,
    /// Its output transformer.
    #[serde(default)]
    pub transformer: TransformerSection,
    /// Optional grounding transformer at the PCC.
    #[serde(default)]
    pub grounding: Option<GroundingSection>,
    /// Optional PV plant.
    #[serde(default = "default_pv")]
    pub pv: Option<PvSection>,
    /// The scheduler's settings.
    #[serde(default)]
    pub ems: EmsSection,
    /// The microgrid's fast layer between dispatches (under-frequency load shedding,
    /// PV frequency-watt, reclosing, black start).
    #[serde(default)]
    pub protection: ProtectionSection,
    /// Where the scenario file is (paths are relative to its directory); not in the file.
    #[serde(skip)]
    pub origin: PathBuf,
}

/// The feeder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feeder {
    /// OpenDSS master file, relative to the scenario file.
    pub master: PathBuf,
    /// Elements taken out to island the feeder (`Class.name`).
    #[serde(default = "default_disable")]
    pub disable: Vec<String>,
    /// Bus where the BESS transformer's PCC side lands.
    #[serde(default = "default_pcc")]
    pub pcc_bus: String,
    /// Power factor (lagging) imposed on every load wholly on a phase, e.g. `{ c = 0.8 }`
    /// (reactive-power unbalance); absent: the feeder's own.
    #[serde(default)]
    pub phase_pf: Option<PhasePf>,
}

/// Per-phase power factors of [`Feeder::phase_pf`] (each in (0, 1]; absent = unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PhasePf {
    /// Phase a.
    pub a: Option<f64>,
    /// Phase b.
    pub b: Option<f64>,
    /// Phase c.
    pub c: Option<f64>,
}

fn default_disable() -> Vec<String> {
    vec![
        "Vsource.source".into(),
        "Transformer.reg1a".into(),
        "Line.sw1".into(),
    ]
}

fn default_pcc() -> String {
    "149".into()
}

/// The battery energy storage system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BessSection {
    /// Inverter rating, kVA.
    pub rating_kva: f64,
    /// Inverter (filter-capacitor) voltage, line-line kV.
    pub inverter_kv: f64,
    /// Battery (DC link) voltage, V.
    pub dc_v: f64,
    /// Filter inductance, uH.
    pub lf_uh: f64,
    /// Filter capacitance, uF.
    pub cf_uf: f64,
    /// Usable energy capacity, kWh.
    pub energy_kwh: f64,
    /// Lowest state of charge, %.
    pub soc_min_pct: f64,
    /// Highest state of charge, %.
    pub soc_max_pct: f64,
    /// State of charge at the start of the day, %.
    pub soc_initial_pct: f64,
    /// Charging efficiency (AC to stored), ratio.
    pub charge_efficiency: f64,
    /// Discharging efficiency (stored to AC), ratio.
    pub discharge_efficiency: f64,
    /// Positive-sequence voltage set point at the inverter terminals, pu.
    pub v_setpoint_pu: f64,
    /// Frequency set point, Hz.
    pub f_setpoint_hz: f64,
    /// Controller gains (per unit on the BESS base, docs/DESIGN.md section 1).
    pub control: ControlSection,
    /// BMS: discharge stops at this SOC, % of the usable energy (the hardware's
    /// cutoff; `soc_min_pct` is the planning limit above it).
    pub soc_cutoff_low_pct: f64,
    /// BMS: charge stops at this SOC, % (full).
    pub soc_cutoff_high_pct: f64,
    /// Inverter: continuous phase-current limit, pu of the rated current
    /// `rating / (sqrt 3 inverter_kv)`.
    pub current_limit_pu: f64,
    /// Inverter: short-time overload current, pu of the rated current.
    pub overload_current_pu: f64,
    /// Inverter: how long the short-time overload may last from cold, s.
    pub overload_s: f64,
    /// Lowest voltage set point the EMS may dispatch, pu.
    pub v_setpoint_min_pu: f64,
    /// Highest voltage set point the EMS may dispatch, pu.
    pub v_setpoint_max_pu: f64,
}

impl Default for BessSection {
    fn default() -> Self {
        Self {
            rating_kva: 2000.0,
            inverter_kv: 0.48,
            dc_v: 1200.0,
            lf_uh: 350.0,
            cf_uf: 5000.0,
            energy_kwh: 4000.0,
            soc_min_pct: 10.0,
            soc_max_pct: 90.0,
            soc_initial_pct: 50.0,
            charge_efficiency: 0.95,
            discharge_efficiency: 0.95,
            v_setpoint_pu: 1.0,
            f_setpoint_hz: 60.0,
            control: ControlSection::default(),
            soc_cutoff_low_pct: 5.0,
            soc_cutoff_high_pct: 100.0,
            current_limit_pu: 1.0,
            overload_current_pu: 1.33,
            overload_s: 1800.0,
            v_setpoint_min_pu: 0.95,
            v_setpoint_max_pu: 1.05,
        }
    }
}

/// Controller gains, the paper's Table I read as per unit on the BESS base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSection {
    /// Voltage PR proportional gain, pu.
    pub kpv: f64,
    /// Voltage PR resonant gain, pu/s.
    pub krv: f64,
    /// Current PR proportional gain, pu.
    pub kpi: f64,
    /// Current PR resonant gain, pu/s.
    pub kri: f64,
    /// P-f droop, rad/s per W.
    pub np: f64,
    /// Q-V droop, V (phase peak) per var.
    pub nq: f64,
    /// Secondary frequency PI proportional gain.
    pub kp_f: f64,
    /// Secondary frequency PI integral gain, 1/s.
    pub ki_f: f64,
    /// Secondary voltage PI proportional gain.
    pub kp_v: f64,
    /// Secondary voltage PI integral gain, 1/s.
    pub ki_v: f64,
    /// Quality factor of the 120 Hz notches (dq scheme; the secondary's V1 estimate).
    pub notch_q: f64,
    /// One control sample of computational delay (the command applied a sample after it
    /// is computed); `false`: applied in the sample it is computed.
    pub computation_delay: bool,
}

impl Default for ControlSection {
    fn default() -> Self {
        Self {
            kpv: 2.0,
            krv: 1000.0,
            kpi: 4.0,
            kri: 200.0,
            np: 1e-7,
            nq: 1e-7,
            kp_f: 0.3,
            ki_f: 10.0,
            kp_v: 0.001,
            ki_v: 0.5,
            notch_q: plant::emt::bess::DEFAULT_NOTCH_Q,
            computation_delay: false,
        }
    }
}

/// The output transformer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransformerSection {
    /// `Y-Yg`, `Delta-Yg`, `Yg-Yg` or `Yg-Delta` (inverter side first).
    pub vector_group: String,
    /// Rating, kVA.
    pub kva: f64,
    /// Inverter-side rated voltage, line-line kV.
    pub kv_lv: f64,
    /// PCC-side rated voltage, line-line kV.
    pub kv_hv: f64,
    /// Inverter-side winding resistance, pu.
    pub r1_pu: f64,
    /// Inverter-side leakage reactance, pu.
    pub x1_pu: f64,
    /// PCC-side winding resistance, pu.
    pub r2_pu: f64,
    /// PCC-side leakage reactance, pu.
    pub x2_pu: f64,
    /// Magnetising resistance, pu (parallel with `xm_pu`).
    pub rm_pu: f64,
    /// Magnetising reactance, pu.
    pub xm_pu: f64,
    /// `three-limb`, `five-limb` or `single-phase-bank`.
    pub core: String,
    /// Three-limb zero-sequence magnetising resistance, pu on the PCC side.
    pub zm0_r_pu: f64,
    /// Three-limb zero-sequence magnetising reactance, pu on the PCC side (calibrated on
    /// the paper's Y-Yg point, see README).
    pub zm0_x_pu: f64,
}

/// The three-limb zero-sequence magnetising reactance calibrated on the paper's Y-Yg
/// point (VUF 3 % at PUF 0.30 on the calibration curve), pu on 5 MVA, 4.16 kV.
pub const CALIBRATED_ZM0_X_PU: f64 = 0.4105;

impl Default for TransformerSection {
    fn default() -> Self {
        Self {
            vector_group: "Y-Yg".into(),
            kva: 5000.0,
            kv_lv: 0.48,
            kv_hv: 4.16,
            r1_pu: 0.0012,
            x1_pu: 0.03,
            r2_pu: 0.0012,
            x2_pu: 0.03,
            rm_pu: 200.0,
            xm_pu: 200.0,
            core: "three-limb".into(),
            zm0_r_pu: 0.0,
            zm0_x_pu: CALIBRATED_ZM0_X_PU,
        }
    }
}

/// A grounding transformer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundingSection {
    /// `zigzag` or `yg-delta`.
    pub kind: String,
    /// Rating, kVA.
    pub kva: f64,
    /// Zero-sequence resistance per phase, pu on its own rating.
    pub z0_r_pu: f64,
    /// Zero-sequence reactance per phase, pu on its own rating.
    pub z0_x_pu: f64,
}

impl Default for GroundingSection {
    fn default() -> Self {
        Self {
            kind: "zigzag".into(),
            kva: 3772.0,
            z0_r_pu: 0.0,
            z0_x_pu: 0.6185,
        }
    }
}

/// The PV plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PvSection {
    /// Rating, kVA.
    pub kva: f64,
    /// Bus (default: the PCC).
    pub bus: Option<String>,
    /// Power factor of its output.
    pub power_factor: f64,
}

impl Default for PvSection {
    fn default() -> Self {
        Self {
            kva: 5000.0,
            bus: None,
            power_factor: 1.0,
        }
    }
}

/// The unbalance limit the scheduler enforces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LimitModel {
    /// PUF within the limit of the PUF-VUF table (the paper's method, linear).
    Puf,
    /// VUF within its limit through the plant's sequence model (a second-order cone).
    Sequence,
}

/// Where the planner's PUF limit measures the phase powers (DESIGN.md section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PufBasis {
    /// Net demand per phase at the PCC (loads + losses - PV; excludes the grounding
    /// transformer).
    Load,
    /// The BESS phase powers at the output transformer's PCC-side terminals: the
    /// planner's own phase powers once the plant's losses are fed back.
    Meter,
    /// The inverter's phase powers at its terminals.
    Inverter,
}

impl PufBasis {
    /// The plant's basis.
    pub fn plant(self) -> plant::unbalance::Basis {
        match self {
            PufBasis::Load => plant::unbalance::Basis::Load,
            PufBasis::Meter => plant::unbalance::Basis::Meter,
            PufBasis::Inverter => plant::unbalance::Basis::Inverter,
        }
    }
}

/// The scheduler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmsSection {
    /// Dispatch interval, s.
    pub interval_s: f64,
    /// Window start, local time `HH:MM`.
    pub window_start: String,
    /// Window end, local time `HH:MM`.
    pub window_end: String,
    /// Unbalance-limit model.
    pub limit: LimitModel,
    /// VUF limit, % (paper's four-wire VUF at the PCC).
    pub vuf_limit_pct: f64,
    /// PUF limit, ratio; absent: taken from the plant's PUF-VUF sweep at `vuf_limit_pct`
    /// (worst case on the feeder, as `gfems table`).
    pub puf_limit: Option<f64>,
    /// Basis of the PUF limit and of the planner's PUF: `meter` (default: the BESS
    /// phase powers at the PCC, as the planner's own phase powers), `load` or
    /// `inverter`; the plant's offsets between the bases are fed back per interval.
    pub puf_basis: PufBasis,
    /// Least SOC at the end of the window, % (absent: free).
    pub terminal_soc_pct: Option<f64>,
    /// Cost per kWh of PV curtailed.
    pub curtail_per_kwh: f64,
    /// Cost per kWh of battery throughput.
    pub throughput_per_kwh: f64,
    /// Ramp penalty per kW of change of a phase power between intervals.
    pub ramp_per_kw: f64,
    /// Sides of the polygon replacing the apparent-power cone (0 = exact cone).
    pub rating_polygon_sides: usize,
    /// Load groups; absent: the IEEE 123 default grouping when the feeder has its loads,
    /// else one continuous group per phase.
    pub groups: Option<Vec<crate::groups::LoadGroup>>,
    /// Default load profile (per unit of the nominal loads), relative to the scenario.
    pub load_profile: Option<PathBuf>,
    /// Default PV profile (per unit of the PV rating), relative to the scenario.
    pub pv_profile: Option<PathBuf>,
    /// Plant-coupling passes at most (losses and feeder vars from the power flow).
    pub coupling_passes: usize,
    /// Closed loop: "actual" load profile (per unit), relative to the scenario; absent:
    /// the forecast (`load_profile`).
    pub actual_load_profile: Option<PathBuf>,
    /// Closed loop: "actual" PV profile (per unit), relative to the scenario; absent:
    /// the forecast (`pv_profile`).
    pub actual_pv_profile: Option<PathBuf>,
    /// Closed loop: plant step, s (1..=`interval_s`, dividing it).
    pub plant_step_s: f64,
    /// Closed loop: EMT window at each dispatch step, s (0 = phasor only; at most 10).
    pub emt_window_s: f64,
    /// Real time: receding horizon, s (at least one interval).
    pub horizon_s: f64,
    /// Real time: price per kWh short of the day-ahead SOC at the horizon's end; absent:
    /// the day-ahead plan's marginal value of stored energy at that time.
    pub soc_value_per_kwh: Option<f64>,
    /// Real time: a discrete shed block reconnected stays on at least this long, s.
    pub block_min_on_s: f64,
    /// Real time: a discrete shed block switched off stays off at least this long, s.
    pub block_min_off_s: f64,
    /// Real time: weight of the newest measured-minus-predicted BESS power in the
    /// loss/var bias carried forward, 0..=1.
    pub bias_gain: f64,
    /// Closed loop: lowest admissible node voltage, pu (ANSI C84.1 range A: 0.95).
    pub v_min_pu: f64,
    /// Closed loop: highest admissible node voltage, pu (ANSI C84.1 range A: 1.05).
    pub v_max_pu: f64,
    /// Plans hold node voltages within `v_min_pu..v_max_pu` (linearised constraints on
    /// every load node near a limit and the PCC, the BESS set point a decision,
    /// re-linearised until the plant agrees; day-ahead and real-time). On by default;
    /// off plans on the PUF/VUF limit, the rating and the SOC alone.
    pub voltage_in_plan: bool,
    /// Plan: a node enters the constraints when within this much of a limit, pu.
    pub voltage_screen_pu: f64,
    /// Plan: re-linearisations of the node voltages at most (with the plant coupling).
    pub voltage_passes: usize,
    /// Quantile over the window's intervals of the profiles' within-interval variation
    /// that the plans' margins and reserves cover ([`crate::variation`]), 0..=1; 0
    /// plans on interval means alone.
    pub reserve_quantile: f64,
    /// Real time: memory of the forecasts' measured error, s (the time constant of the
    /// exponentially weighted actual-over-forecast ratios of PV and demand that the
    /// horizon plans on, [`crate::real_time::ForecastTrack`]); 0 plans on the forecasts
    /// as they are.
    pub forecast_memory_s: f64,
    /// Real time: how long the measured forecast error persists into the horizon, s:
    /// at lead time `tau` its departure from 1 is scaled by `exp(-tau / this)`.
    pub forecast_persistence_s: f64,
    /// Alarm level below range A (ANSI C84.1 range B: 0.917 pu), pu.
    pub v_alarm_min_pu: f64,
    /// Alarm level above range A (range B: 1.058 pu), pu.
    pub v_alarm_max_pu: f64,
    /// Closed loop: lowest admissible frequency, Hz.
    pub f_min_hz: f64,
    /// Closed loop: highest admissible frequency, Hz.
    pub f_max_hz: f64,
}

impl Default for EmsSection {
    fn default() -> Self {
        Self {
            interval_s: 300.0,
            window_start: "07:00".into(),
            window_end: "19:00".into(),
            limit: LimitModel::Puf,
            vuf_limit_pct: 3.0,
            puf_limit: None,
            puf_basis: PufBasis::Meter,
            terminal_soc_pct: None,
            curtail_per_kwh: 0.1,
            throughput_per_kwh: 0.02,
            ramp_per_kw: 1e-4,
            rating_polygon_sides: 0,
            groups: None,
            load_profile: None,
            pv_profile: None,
            coupling_passes: 4,
            actual_load_profile: None,
            actual_pv_profile: None,
            plant_step_s: 60.0,
            emt_window_s: 0.0,
            horizon_s: 7200.0,
            soc_value_per_kwh: None,
            block_min_on_s: 900.0,
            block_min_off_s: 900.0,
            bias_gain: 0.5,
            v_min_pu: 0.95,
            v_max_pu: 1.05,
            voltage_in_plan: true,
            voltage_screen_pu: 0.01,
            voltage_passes: 8,
            reserve_quantile: 0.95,
            forecast_memory_s: 3600.0,
            forecast_persistence_s: 14_400.0,
            v_alarm_min_pu: 0.917,
            v_alarm_max_pu: 1.058,
            f_min_hz: 59.5,
            f_max_hz: 60.5,
        }
    }
}

/// One under-frequency load-shedding stage given in a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UflsStageSection {
    /// Pick-up threshold, Hz.
    pub f_hz: f64,
    /// Delay from pick-up to trip, s.
    #[serde(default = "default_ufls_delay")]
    pub delay_s: f64,
    /// Load groups it trips (names of `ems.groups` or the default grouping).
    pub groups: Vec<String>,
}

fn default_ufls_delay() -> f64 {
    0.2
}

/// The fast layer: what the microgrid's protection does between dispatches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProtectionSection {
    /// UFLS stages; absent: one stage per non-critical group, lowest priority first,
    /// at `ufls_first_hz`, then every `ufls_step_hz` lower.
    pub ufls: Option<Vec<UflsStageSection>>,
    /// Default stages: threshold of the first, Hz.
    pub ufls_first_hz: f64,
    /// Default stages: spacing, Hz.
    pub ufls_step_hz: f64,
    /// Default stages: delay, s.
    pub ufls_delay_s: f64,
    /// PV frequency-watt dead band above the set point, Hz (IEEE 1547-2018: 0.036).
    pub fw_deadband_hz: f64,
    /// PV frequency-watt droop, per-unit frequency per per-unit power (IEEE 1547: 0.05).
    pub fw_droop: f64,
    /// A tripped group recloses at a dispatch only if the BESS stays this fraction below
    /// its continuous current limit.
    pub reclose_margin: f64,
    /// Lowest PCC positive-sequence voltage, pu, at which a current-limited island
    /// holds (IEEE 1547-2018: DER ride through continuously down to 0.88 pu); below it
    /// the island is lost (blackout).
    pub v_hold_min_pu: f64,
    /// The PV's enter-service delay after the island is re-energised, s (IEEE
    /// 1547-2018 4.10.3 default: 300 s).
    pub pv_reconnect_s: f64,
}

impl Default for ProtectionSection {
    fn default() -> Self {
        Self {
            ufls: None,
            ufls_first_hz: 59.7,
            ufls_step_hz: 0.05,
            ufls_delay_s: 0.2,
            fw_deadband_hz: 0.036,
            fw_droop: 0.05,
            reclose_margin: 0.05,
            v_hold_min_pu: 0.88,
            pv_reconnect_s: 300.0,
        }
    }
}

fn default_pv() -> Option<PvSection> {
    Some(PvSection::default())
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and checks scenario text; `path` names it in errors and anchors its
    /// relative paths.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Syntax {
            file: path.to_path_buf(),
            // Multi-line: toml's caret snippet points at the column only line by line.
            message: format!("\n{}", e.to_string().trim_end()),
        })?;
        s.origin = path.to_path_buf();
        s.check()?;
        Ok(s)
    }

    /// A path from the scenario, resolved against the scenario's directory.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        let dir = self.origin.parent().unwrap_or(Path::new("."));
        dir.join(p)
    }

    /// The feeder master file, resolved against the scenario's directory.
    pub fn master_path(&self) -> PathBuf {
        let dir = self.origin.parent().unwrap_or(Path::new("."));
        dir.join(&self.feeder.master)
    }

    fn err(&self, key: &str, reason: String) -> ScenarioError {
        ScenarioError::Value {
            file: self.origin.clone(),
            key: key.into(),
            reason,
        }
    }

    /// Checks every value (run again after overriding keys from the command line).
    pub fn check(&self) -> Result<(), ScenarioError> {
        let pos = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(self.err(key, format!("must be positive, got {v}")))
            }
        };
        let nonneg = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(self.err(key, format!("must not be negative, got {v}")))
            }
        };
        let b = &self.bess;
        pos("bess.rating_kva", b.rating_kva)?;
        pos("bess.inverter_kv", b.inverter_kv)?;
        pos("bess.dc_v", b.dc_v)?;
        pos("bess.lf_uh", b.lf_uh)?;
        pos("bess.cf_uf", b.cf_uf)?;
        pos("bess.energy_kwh", b.energy_kwh)?;
        pos("bess.v_setpoint_pu", b.v_setpoint_pu)?;
        pos("bess.f_setpoint_hz", b.f_setpoint_hz)?;
        if !(b.control.notch_q > 0.0 && b.control.notch_q <= 100.0) {
            return Err(self.err(
                "bess.control.notch_q",
                format!("must be in (0, 100], got {}", b.control.notch_q),
            ));
        }
        for (k, v) in [
            ("bess.soc_min_pct", b.soc_min_pct),
            ("bess.soc_max_pct", b.soc_max_pct),
            ("bess.soc_initial_pct", b.soc_initial_pct),
        ] {
            if !(0.0..=100.0).contains(&v) {
                return Err(self.err(k, format!("must be within 0..100 %, got {v}")));
            }
        }
        if b.soc_min_pct > b.soc_max_pct {
            return Err(self.err(
                "bess.soc_min_pct",
                format!(
                    "{} % is above bess.soc_max_pct = {} %",
                    b.soc_min_pct, b.soc_max_pct
                ),
            ));
        }
        if !(b.soc_min_pct..=b.soc_max_pct).contains(&b.soc_initial_pct) {
            return Err(self.err(
                "bess.soc_initial_pct",
                format!(
                    "{} % is outside [soc_min_pct, soc_max_pct] = [{}, {}] %",
                    b.soc_initial_pct, b.soc_min_pct, b.soc_max_pct
                ),
            ));
        }
        for (k, v) in [
            ("bess.charge_efficiency", b.charge_efficiency),
            ("bess.discharge_efficiency", b.discharge_efficiency),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(self.err(k, format!("must be in (0, 1], got {v}")));
            }
        }
        for (k, v) in [
            ("bess.soc_cutoff_low_pct", b.soc_cutoff_low_pct),
            ("bess.soc_cutoff_high_pct", b.soc_cutoff_high_pct),
        ] {
            if !(0.0..=100.0).contains(&v) {
                return Err(self.err(k, format!("must be within 0..100 %, got {v}")));
            }
        }
        if b.soc_cutoff_low_pct > b.soc_min_pct {
            return Err(self.err(
                "bess.soc_cutoff_low_pct",
                format!(
                    "the BMS cutoff {} % is above the planning minimum bess.soc_min_pct = {} %",
                    b.soc_cutoff_low_pct, b.soc_min_pct
                ),
            ));
        }
        if b.soc_cutoff_high_pct < b.soc_max_pct {
            return Err(self.err(
                "bess.soc_cutoff_high_pct",
                format!(
                    "the BMS full mark {} % is below the planning maximum bess.soc_max_pct = {} %",
                    b.soc_cutoff_high_pct, b.soc_max_pct
                ),
            ));
        }
        if !(b.current_limit_pu > 0.1 && b.current_limit_pu <= 3.0) {
            return Err(self.err(
                "bess.current_limit_pu",
                format!("must be within (0.1, 3] pu, got {}", b.current_limit_pu),
            ));
        }
        if !(b.overload_current_pu >= b.current_limit_pu && b.overload_current_pu <= 5.0) {
            return Err(self.err(
                "bess.overload_current_pu",
                format!(
                    "must be within [bess.current_limit_pu = {}, 5] pu, got {}",
                    b.current_limit_pu, b.overload_current_pu
                ),
            ));
        }
        nonneg("bess.overload_s", b.overload_s)?;
        if !(0.8..=1.2).contains(&b.v_setpoint_min_pu)
            || !(0.8..=1.2).contains(&b.v_setpoint_max_pu)
            || b.v_setpoint_min_pu > b.v_setpoint_pu
            || b.v_setpoint_pu > b.v_setpoint_max_pu
        {
            return Err(self.err(
                "bess.v_setpoint_min_pu",
                format!(
                    "need 0.8 <= v_setpoint_min_pu <= v_setpoint_pu <= v_setpoint_max_pu <= 1.2, got {} <= {} <= {}",
                    b.v_setpoint_min_pu, b.v_setpoint_pu, b.v_setpoint_max_pu
                ),
            ));
        }
        let pr = &self.protection;
        let f_set = b.f_setpoint_hz;
        for (k, v) in [
            ("protection.ufls_first_hz", pr.ufls_first_hz),
            ("protection.ufls_step_hz", pr.ufls_step_hz),
            ("protection.ufls_delay_s", pr.ufls_delay_s),
            ("protection.fw_deadband_hz", pr.fw_deadband_hz),
            ("protection.pv_reconnect_s", pr.pv_reconnect_s),
        ] {
            nonneg(k, v)?;
        }
        if !(pr.ufls_first_hz < f_set && pr.ufls_first_hz > 0.8 * f_set) {
            return Err(self.err(
                "protection.ufls_first_hz",
                format!(
                    "must be below bess.f_setpoint_hz = {f_set} Hz and above 80 % of it, got {}",
                    pr.ufls_first_hz
                ),
            ));
        }
        if let Some(stages) = &pr.ufls {
            let mut last = f_set;
            for (i, st) in stages.iter().enumerate() {
                let key = format!("protection.ufls[{i}].f_hz");
                if !(st.f_hz < last && st.f_hz > 0.8 * f_set) {
                    return Err(self.err(
                        &key,
                        format!(
                            "stages must have falling thresholds below the set point (and above 80 % of it): {} Hz after {last} Hz",
                            st.f_hz
                        ),
                    ));
                }
                last = st.f_hz;
                nonneg(&format!("protection.ufls[{i}].delay_s"), st.delay_s)?;
                if st.groups.is_empty() {
                    return Err(self.err(
                        &format!("protection.ufls[{i}].groups"),
                        "a stage must trip at least one group".into(),
                    ));
                }
            }
        }
        if !(pr.fw_droop > 0.0 && pr.fw_droop <= 1.0) {
            return Err(self.err(
                "protection.fw_droop",
                format!("must be in (0, 1], got {}", pr.fw_droop),
            ));
        }
        if !(0.0..0.5).contains(&pr.reclose_margin) {
            return Err(self.err(
                "protection.reclose_margin",
                format!("must be within [0, 0.5), got {}", pr.reclose_margin),
            ));
        }
        if !(pr.v_hold_min_pu > 0.3 && pr.v_hold_min_pu < 1.0) {
            return Err(self.err(
                "protection.v_hold_min_pu",
                format!("must be within (0.3, 1) pu, got {}", pr.v_hold_min_pu),
            ));
        }
        let t = &self.transformer;
        vector_group(&t.vector_group).map_err(|r| self.err("transformer.vector_group", r))?;
        core_type(&t.core).map_err(|r| self.err("transformer.core", r))?;
        pos("transformer.kva", t.kva)?;
        pos("transformer.kv_lv", t.kv_lv)?;
        pos("transformer.kv_hv", t.kv_hv)?;
        for (k, v) in [
            ("transformer.r1_pu", t.r1_pu),
            ("transformer.x1_pu", t.x1_pu),
            ("transformer.r2_pu", t.r2_pu),
            ("transformer.x2_pu", t.x2_pu),
            ("transformer.zm0_r_pu", t.zm0_r_pu),
            ("transformer.zm0_x_pu", t.zm0_x_pu),
        ] {
            nonneg(k, v)?;
        }
        pos("transformer.rm_pu", t.rm_pu)?;
        pos("transformer.xm_pu", t.xm_pu)?;
        if (t.kv_lv - b.inverter_kv).abs() > 1e-9 {
            return Err(self.err(
                "transformer.kv_lv",
                format!(
                    "{} kV differs from bess.inverter_kv = {} kV",
                    t.kv_lv, b.inverter_kv
                ),
            ));
        }
        if let Some(g) = &self.grounding {
            grounding_kind(&g.kind).map_err(|r| self.err("grounding.kind", r))?;
            pos("grounding.kva", g.kva)?;
            nonneg("grounding.z0_r_pu", g.z0_r_pu)?;
            nonneg("grounding.z0_x_pu", g.z0_x_pu)?;
            if g.z0_r_pu == 0.0 && g.z0_x_pu == 0.0 {
                return Err(self.err(
                    "grounding.z0_x_pu",
                    "the zero-sequence impedance must not be zero".into(),
                ));
            }
        }
        if let Some(p) = &self.pv {
            pos("pv.kva", p.kva)?;
            if !(p.power_factor.abs() > 0.0 && p.power_factor.abs() <= 1.0) {
                return Err(self.err(
                    "pv.power_factor",
                    format!("must be in (0, 1], got {}", p.power_factor),
                ));
            }
        }
        let e = &self.ems;
        pos("ems.interval_s", e.interval_s)?;
        if e.interval_s < 1.0 || e.interval_s > 3600.0 {
            return Err(self.err(
                "ems.interval_s",
                format!("must be within 1..3600 s, got {}", e.interval_s),
            ));
        }
        for (k, v) in [
            ("ems.window_start", &e.window_start),
            ("ems.window_end", &e.window_end),
        ] {
            if chrono::NaiveTime::parse_from_str(v, "%H:%M").is_err() {
                return Err(self.err(k, format!("`{v}` is not a time HH:MM")));
            }
        }
        if let (Ok(a), Ok(b)) = (
            chrono::NaiveTime::parse_from_str(&e.window_start, "%H:%M"),
            chrono::NaiveTime::parse_from_str(&e.window_end, "%H:%M"),
        ) {
            let len_s = (b - a).num_seconds() as f64;
            if len_s <= 0.0 {
                return Err(self.err(
                    "ems.window_end",
                    format!(
                        "{} is not after ems.window_start = {}",
                        e.window_end, e.window_start
                    ),
                ));
            }
            let n = len_s / e.interval_s;
            if (n - n.round()).abs() > 1e-9 {
                return Err(self.err(
                    "ems.interval_s",
                    format!(
                        "{} s does not divide the window {}-{} ({len_s} s): the last {:.0} s would be dropped",
                        e.interval_s,
                        e.window_start,
                        e.window_end,
                        len_s - n.floor() * e.interval_s
                    ),
                ));
            }
        }
        if !(e.vuf_limit_pct > 0.0 && e.vuf_limit_pct < 20.0) {
            return Err(self.err(
                "ems.vuf_limit_pct",
                format!("must be in (0, 20) %, got {}", e.vuf_limit_pct),
            ));
        }
        if let Some(p) = e.puf_limit {
            if !(p > 0.0 && p <= 2.0) {
                return Err(self.err("ems.puf_limit", format!("must be in (0, 2], got {p}")));
            }
        }
        if let Some(t) = e.terminal_soc_pct {
            if !(b.soc_min_pct..=b.soc_max_pct).contains(&t) {
                return Err(self.err(
                    "ems.terminal_soc_pct",
                    format!("{t} % is outside [soc_min_pct, soc_max_pct]"),
                ));
            }
        }
        nonneg("ems.curtail_per_kwh", e.curtail_per_kwh)?;
        nonneg("ems.throughput_per_kwh", e.throughput_per_kwh)?;
        nonneg("ems.ramp_per_kw", e.ramp_per_kw)?;
        if e.rating_polygon_sides != 0 && e.rating_polygon_sides < 4 {
            return Err(self.err(
                "ems.rating_polygon_sides",
                "must be 0 (cone) or at least 4".into(),
            ));
        }
        if e.coupling_passes == 0 {
            return Err(self.err("ems.coupling_passes", "must be at least 1".into()));
        }
        let steps = e.interval_s / e.plant_step_s;
        if !(e.plant_step_s >= 1.0 && steps >= 1.0 - 1e-9 && (steps - steps.round()).abs() < 1e-9) {
            return Err(self.err(
                "ems.plant_step_s",
                format!(
                    "must be at least 1 s and divide ems.interval_s = {} s, got {}",
                    e.interval_s, e.plant_step_s
                ),
            ));
        }
        if !(0.0..=10.0).contains(&e.emt_window_s) {
            return Err(self.err(
                "ems.emt_window_s",
                format!("must be within 0..10 s, got {}", e.emt_window_s),
            ));
        }
        if !(e.horizon_s.is_finite() && e.horizon_s >= e.interval_s) {
            return Err(self.err(
                "ems.horizon_s",
                format!(
                    "must be at least ems.interval_s = {} s, got {}",
                    e.interval_s, e.horizon_s
                ),
            ));
        }
        if let Some(v) = e.soc_value_per_kwh {
            nonneg("ems.soc_value_per_kwh", v)?;
        }
        nonneg("ems.block_min_on_s", e.block_min_on_s)?;
        nonneg("ems.block_min_off_s", e.block_min_off_s)?;
        if !(0.0..=1.0).contains(&e.bias_gain) {
            return Err(self.err(
                "ems.bias_gain",
                format!("must be within 0..1, got {}", e.bias_gain),
            ));
        }
        if !(0.5 < e.v_min_pu && e.v_min_pu < 1.0 && 1.0 < e.v_max_pu && e.v_max_pu < 1.5) {
            return Err(self.err(
                "ems.v_min_pu",
                format!(
                    "need 0.5 < v_min_pu < 1 < v_max_pu < 1.5 pu, got {} and {}",
                    e.v_min_pu, e.v_max_pu
                ),
            ));
        }
        if !(e.v_alarm_min_pu <= e.v_min_pu && e.v_max_pu <= e.v_alarm_max_pu) {
            return Err(self.err(
                "ems.v_alarm_min_pu",
                format!(
                    "the alarm levels must lie outside range A: {} <= {} and {} <= {}",
                    e.v_alarm_min_pu, e.v_min_pu, e.v_max_pu, e.v_alarm_max_pu
                ),
            ));
        }
        if !(0.0..=1.0).contains(&e.reserve_quantile) {
            return Err(self.err(
                "ems.reserve_quantile",
                format!("must be within 0..=1, got {}", e.reserve_quantile),
            ));
        }
        if !(0.0..=86_400.0).contains(&e.forecast_memory_s) {
            return Err(self.err(
                "ems.forecast_memory_s",
                format!("must be within 0..=86400 s, got {}", e.forecast_memory_s),
            ));
        }
        if !(e.forecast_persistence_s > 0.0 && e.forecast_persistence_s <= 1e6) {
            return Err(self.err(
                "ems.forecast_persistence_s",
                format!(
                    "must be within 0..=1e6 s and above 0, got {}",
                    e.forecast_persistence_s
                ),
            ));
        }
        if !(0.0..=0.1).contains(&e.voltage_screen_pu) {
            return Err(self.err(
                "ems.voltage_screen_pu",
                format!("must be within 0..0.1 pu, got {}", e.voltage_screen_pu),
            ));
        }
        let f0 = self.bess.f_setpoint_hz;
        if !(e.f_min_hz < f0 && f0 < e.f_max_hz && e.f_min_hz > 0.5 * f0 && e.f_max_hz < 1.5 * f0) {
            return Err(self.err(
                "ems.f_min_hz",
                format!(
                    "need f_min_hz < bess.f_setpoint_hz = {f0} < f_max_hz (within 50 %), got {} and {}",
                    e.f_min_hz, e.f_max_hz
                ),
            ));
        }
        if let Some(pf) = &self.feeder.phase_pf {
            for (k, v) in [("a", pf.a), ("b", pf.b), ("c", pf.c)] {
                if let Some(v) = v {
                    if !(v > 0.0 && v <= 1.0) {
                        return Err(self.err(
                            &format!("feeder.phase_pf.{k}"),
                            format!("must be in (0, 1], got {v}"),
                        ));
                    }
                }
            }
        }
        if self.feeder.pcc_bus.trim().is_empty() {
            return Err(self.err("feeder.pcc_bus", "must not be empty".into()));
        }
        Ok(())
    }

    /// The plant's parameters in the plant crate's terms (SI).
    pub fn plant_spec(&self) -> BessPlantSpec {
        let t = &self.transformer;
        let pcc = self.feeder.pcc_bus.to_ascii_lowercase();
        BessPlantSpec {
            bess: Bess {
                rating_va: self.bess.rating_kva * 1e3,
                v_setpoint_pu: self.bess.v_setpoint_pu,
            },
            transformer: OutputTransformer {
                vector_group: vector_group(&t.vector_group).unwrap_or(VectorGroup::YYg),
                rating_va: t.kva * 1e3,
                v_lv_v: t.kv_lv * 1e3,
                v_hv_v: t.kv_hv * 1e3,
                r1_pu: t.r1_pu,
                x1_pu: t.x1_pu,
                r2_pu: t.r2_pu,
                x2_pu: t.x2_pu,
                rm_pu: t.rm_pu,
                xm_pu: t.xm_pu,
                core: core_type(&t.core).unwrap_or(CoreType::ThreeLimb),
                zm0_pu: Complex64::new(t.zm0_r_pu, t.zm0_x_pu),
            },
            grounding: self.grounding.as_ref().map(|g| GroundingTransformer {
                kind: grounding_kind(&g.kind).unwrap_or(GroundingKind::Zigzag),
                rating_va: g.kva * 1e3,
                z0_pu: Complex64::new(g.z0_r_pu, g.z0_x_pu),
            }),
            pv: self.pv.as_ref().map(|p| PvPlant {
                rating_va: p.kva * 1e3,
                bus: p.bus.clone().unwrap_or_else(|| pcc.clone()),
                power_factor: p.power_factor,
            }),
            pcc_bus: pcc,
        }
    }

    /// Applies [`Feeder::phase_pf`]: every enabled load wholly on phase k gets
    /// `Q = P tan(acos pf_k)` (lagging). Returns the number of loads changed.
    pub fn apply_phase_pf(&self, net: &mut plant::network::Network) -> usize {
        let Some(pf) = self.feeder.phase_pf else {
            return 0;
        };
        let mut changed = 0;
        for l in net.loads.iter_mut().filter(|l| l.enabled) {
            let Ok(share) = crate::groups::load_phase_shares(l) else {
                continue;
            };
            for (k, v) in [pf.a, pf.b, pf.c].into_iter().enumerate() {
                if let Some(v) = v {
                    if (share[k] - 1.0).abs() < 1e-12 {
                        l.q_var = l.p_w * v.acos().tan();
                        changed += 1;
                    }
                }
            }
        }
        changed
    }

    /// A label for the transformer configuration: vector group, plus `+GT` with a
    /// grounding transformer.
    pub fn config_label(&self) -> String {
        let mut s = self.transformer.vector_group.clone();
        if self.grounding.is_some() {
            s.push_str("+GT");
        }
        s
    }
}

/// Parses a vector group name (case-insensitive; `D`/`Delta`, `Y`, `Yg`).
pub fn vector_group(s: &str) -> Result<VectorGroup, String> {
    match s.to_ascii_lowercase().replace([' ', '_'], "-").as_str() {
        "y-yg" | "yyg" | "yyn" => Ok(VectorGroup::YYg),
        "delta-yg" | "d-yg" | "dyg" | "dyn" => Ok(VectorGroup::DeltaYg),
        "yg-yg" | "ygyg" | "ynyn" => Ok(VectorGroup::YgYg),
        "yg-delta" | "yg-d" | "ygd" | "ynd" => Ok(VectorGroup::YgDelta),
        _ => Err(format!(
            "unknown vector group `{s}` (use Y-Yg, Delta-Yg, Yg-Yg or Yg-Delta)"
        )),
    }
}

/// Parses a core type name.
pub fn core_type(s: &str) -> Result<CoreType, String> {
    match s.to_ascii_lowercase().replace([' ', '_'], "-").as_str() {
        "three-limb" | "3-limb" => Ok(CoreType::ThreeLimb),
        "five-limb" | "5-limb" => Ok(CoreType::FiveLimb),
        "single-phase-bank" | "bank" | "shell" => Ok(CoreType::SinglePhaseBank),
        _ => Err(format!(
            "unknown core `{s}` (use three-limb, five-limb or single-phase-bank)"
        )),
    }
}

/// Parses a grounding transformer kind.
pub fn grounding_kind(s: &str) -> Result<GroundingKind, String> {
    match s.to_ascii_lowercase().replace([' ', '_'], "-").as_str() {
        "zigzag" | "zig-zag" => Ok(GroundingKind::Zigzag),
        "yg-delta" | "ygd" | "ynd" => Ok(GroundingKind::YgDelta),
        _ => Err(format!(
            "unknown grounding kind `{s}` (use zigzag or yg-delta)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(text, Path::new("t.toml"))
    }

    const MIN: &str = "name = \"t\"\n[feeder]\nmaster = \"f.dss\"\n";

    #[test]
    fn defaults_are_the_papers() {
        let s = parse(MIN).unwrap();
        let p = s.plant_spec();
        assert_eq!(p.bess.rating_va, 2e6);
        assert_eq!(p.transformer.rating_va, 5e6);
        assert_eq!(p.transformer.x1_pu, 0.03);
        assert_eq!(p.transformer.core, CoreType::ThreeLimb);
        assert_eq!(p.pcc_bus, "149");
        assert_eq!(s.feeder.disable.len(), 3);
        assert!(s.grounding.is_none());
    }

    #[test]
    fn unknown_key_is_named() {
        let e = parse(&format!("{MIN}[bess]\nrating_kw = 3\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.toml") && e.contains("rating_kw"), "{e}");
    }

    #[test]
    fn missing_value_is_named() {
        let e = parse("name = \"t\"\n[feeder]\npcc_bus = \"1\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("master"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_named_with_the_reason() {
        let e = parse(&format!("{MIN}[transformer]\nx1_pu = -0.1\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("transformer.x1_pu") && e.contains("negative"),
            "{e}"
        );
        let e = parse(&format!(
            "{MIN}[bess]\nsoc_min_pct = 80\nsoc_max_pct = 20\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("bess.soc_min_pct") && e.contains("above"), "{e}");
        let e = parse(&format!("{MIN}[transformer]\nvector_group = \"Z-Q\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("transformer.vector_group"), "{e}");
    }
}
