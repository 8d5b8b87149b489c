//! Unbalance limits for a scenario: PUF-VUF curves, the power-unbalance limit table and the
//! sequence model, as files another EMS can load.
//!
//! For each transformer configuration the plant is swept twice ([`plant::unbalance`]):
//! loads lumped at the PCC, and the feeder's own loads rescaled phase by phase. The limit
//! table is taken from the feeder sweep (the network the EMS runs); the JSON carries both.
//!
//! `limits.csv` columns: `config` (vector group, `+GT` with a grounding transformer),
//! `vuf_limit_pct` (VUF limit, %, the paper's four-wire VUF), `puf_limit_worst` (largest
//! PUF, ratio of the BESS per-phase rating, that keeps VUF within the limit for every
//! pattern, loading, power factor and direction swept), then one column per pattern
//! (`one-heavy`, `one-light`, `two-phase`) with that pattern's limit.
//!
//! ```no_run
//! let s = ems::scenario::Scenario::from_file("scenarios/ieee123-yyg-gt.toml".as_ref()).unwrap();
//! let r = ems::limits::analyse(&s, &plant::unbalance::SweepSettings::default()).unwrap();
//! println!("{}", ems::limits::limits_csv(&[r]));
//! ```

use crate::scenario::Scenario;
use crate::svg::{Chart, Series};
use plant::bess;
use plant::network::Network;
use plant::unbalance::{
    self, CurvePoint, NetworkKind, Pattern, PlantCase, PufLimit, SequenceImpedances, SequenceModel,
    SweepSettings, UnbalanceError,
};
use serde::Serialize;
use std::fmt::Write;

/// Schema version of `limits.json`.
pub const SCHEMA_VERSION: u32 = 1;

/// VUF limits tabulated, ratio.
pub const VUF_LIMITS: [f64; 3] = [0.01, 0.02, 0.03];

/// Errors of the limit analysis.
#[derive(Debug, thiserror::Error)]
pub enum LimitsError {
    /// Reading the feeder failed.
    #[error("reading the feeder of scenario {scenario}: {source}")]
    Feeder {
        /// Scenario name.
        scenario: String,
        /// Cause.
        source: Box<plant::dss::DssError>,
    },
    /// Building or solving the plant failed.
    #[error("scenario {scenario}: {source}")]
    Plant {
        /// Scenario name.
        scenario: String,
        /// Cause.
        source: Box<UnbalanceError>,
    },
}

/// The analysis of one configuration.
#[derive(Debug, Clone)]
pub struct ConfigAnalysis {
    /// Configuration label (`Y-Yg`, `Y-Yg+GT`, `Delta-Yg`, ...).
    pub config: String,
    /// Points with the loads lumped at the PCC.
    pub pcc: Vec<CurvePoint>,
    /// Points with the feeder's own loads.
    pub feeder: Vec<CurvePoint>,
    /// Sequence impedances of the BESS plant seen from the PCC.
    pub impedances: SequenceImpedances,
    /// Sequence model at the balanced half-load operating point on the feeder.
    pub sequence_model: SequenceModel,
}

/// Reads the scenario's feeder and islands it.
pub fn islanded_feeder(s: &Scenario) -> Result<Network, LimitsError> {
    let script = plant::dss::read_file(&s.master_path()).map_err(|source| LimitsError::Feeder {
        scenario: s.name.clone(),
        source: Box::new(source),
    })?;
    let mut net = script.network;
    bess::island(&mut net, &s.feeder.disable).map_err(|e| LimitsError::Plant {
        scenario: s.name.clone(),
        source: Box::new(e.into()),
    })?;
    s.apply_phase_pf(&mut net);
    Ok(net)
}

/// Sweeps one scenario's configuration on both networks.
pub fn analyse(s: &Scenario, settings: &SweepSettings) -> Result<ConfigAnalysis, LimitsError> {
    let feeder = islanded_feeder(s)?;
    analyse_on(s, &feeder, settings)
}

fn analyse_on(
    s: &Scenario,
    feeder: &Network,
    settings: &SweepSettings,
) -> Result<ConfigAnalysis, LimitsError> {
    let wrap = |source: UnbalanceError| LimitsError::Plant {
        scenario: s.name.clone(),
        source: Box::new(source),
    };
    let spec = s.plant_spec();
    let f = feeder.options.base_frequency_hz;
    let lumped = PlantCase::lumped(&spec, f).map_err(wrap)?;
    let on_feeder = PlantCase::feeder(feeder, &spec).map_err(wrap)?;
    let pcc = unbalance::sweep(&lumped, settings).map_err(wrap)?;
    let fd = unbalance::sweep(&on_feeder, settings).map_err(wrap)?;
    let impedances = unbalance::sequence_impedances(&spec, f).map_err(wrap)?;
    let sequence_model =
        unbalance::sequence_model(&on_feeder, [0.5, 0.5, 0.5], 1.0).map_err(wrap)?;
    Ok(ConfigAnalysis {
        config: s.config_label(),
        pcc,
        feeder: fd,
        impedances,
        sequence_model,
    })
}

/// The three configurations of the paper on the scenario's feeder: Y-Yg, Y-Yg with the
/// scenario's grounding transformer (or the paper's), Delta-Yg.
pub fn paper_configs(s: &Scenario) -> Vec<Scenario> {
    let gt = s.grounding.clone().unwrap_or_default();
    let mk = |group: &str, g: Option<crate::scenario::GroundingSection>| {
        let mut c = s.clone();
        c.transformer.vector_group = group.into();
        c.grounding = g;
        c
    };
    vec![mk("Y-Yg", None), mk("Y-Yg", Some(gt)), mk("Delta-Yg", None)]
}

/// Sweeps several configurations on one feeder (read once).
pub fn analyse_all(
    s: &Scenario,
    configs: &[Scenario],
    settings: &SweepSettings,
) -> Result<Vec<ConfigAnalysis>, LimitsError> {
    let feeder = islanded_feeder(s)?;
    configs
        .iter()
        .map(|c| analyse_on(c, &feeder, settings))
        .collect()
}

/// `curves.csv`: one row per solved point.
pub fn curves_csv(results: &[ConfigAnalysis]) -> String {
    let mut o = String::from(
        "config,pattern,loading,pf,puf,vuf_pct,v2_pct,v0_pct,direction,network,target_puf,vuf_iec_pct,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar,v1_pu\n",
    );
    for r in results {
        for p in r.pcc.iter().chain(&r.feeder) {
            let s = &p.state;
            let _ = writeln!(
                o,
                "{},{},{},{},{:.5},{:.4},{:.4},{:.4},{},{},{:.4},{:.4},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.5}",
                r.config,
                p.key.pattern.label(),
                p.key.loading,
                p.key.pf,
                s.puf,
                s.vuf * 100.0,
                p.v2_ratio() * 100.0,
                p.v0_ratio() * 100.0,
                p.key.direction.label(),
                p.key.network.label(),
                p.target_puf,
                s.vuf_iec * 100.0,
                s.p_w[0] / 1e3,
                s.p_w[1] / 1e3,
                s.p_w[2] / 1e3,
                s.q_var[0] / 1e3,
                s.q_var[1] / 1e3,
                s.q_var[2] / 1e3,
                s.v1_pu
            );
        }
    }
    o
}

/// The upper envelope of VUF against PUF (bins of `bin` PUF), in percent: the worst case
/// the limit table is drawn from.
pub fn envelope(points: &[CurvePoint], bin: f64) -> Vec<(f64, f64)> {
    let mut bins: Vec<(f64, f64)> = Vec::new();
    for p in points {
        let b = (p.state.puf / bin).round() as usize;
        if bins.len() <= b {
            bins.resize(b + 1, (f64::NAN, f64::NAN));
        }
        let v = p.state.vuf * 100.0;
        if bins[b].1.is_nan() || v > bins[b].1 {
            bins[b] = (b as f64 * bin, v);
        }
    }
    bins.into_iter().filter(|(x, _)| x.is_finite()).collect()
}

const COLORS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// `curves.svg`: VUF against PUF, one envelope per configuration (the paper's Fig. 5),
/// every point faint behind it, the 1 % and 3 % lines.
pub fn curves_svg(results: &[ConfigAnalysis], network: NetworkKind) -> String {
    let mut c = Chart::new(
        &format!(
            "PUF-VUF, worst case over patterns, loadings and power factors ({} loads)",
            match network {
                NetworkKind::Pcc => "lumped at the PCC",
                NetworkKind::Feeder => "IEEE 123 feeder",
            }
        ),
        "PUF of the BESS phase powers (ratio of S/3)",
        "VUF at the PCC (%), sqrt(V2^2 + V0^2)/V1",
    );
    for (i, r) in results.iter().enumerate() {
        let pts = match network {
            NetworkKind::Pcc => &r.pcc,
            NetworkKind::Feeder => &r.feeder,
        };
        let color = COLORS[i % COLORS.len()];
        c.series.push(Series::scatter(
            "",
            color,
            pts.iter()
                .map(|p| (p.state.puf, p.state.vuf * 100.0))
                .collect(),
        ));
        c.series
            .push(Series::line(&r.config, color, envelope(pts, 0.025)));
    }
    c.hline(1.0, "1 %");
    c.hline(3.0, "3 %");
    c.x_range = Some((0.0, 1.0));
    c.y_range = Some((0.0, 6.0));
    c.render(760.0, 480.0)
}

/// One row of the limit table.
#[derive(Debug, Clone, Serialize)]
pub struct LimitRow {
    /// Configuration.
    pub config: String,
    /// Network the limits come from (`feeder` or `pcc`).
    pub network: String,
    /// VUF limit, %.
    pub vuf_limit_pct: f64,
    /// Worst-case PUF limit, ratio of the per-phase rating.
    pub puf_limit_worst: f64,
    /// False when no swept point reached the VUF limit (the value is then the largest
    /// PUF swept, a lower bound of the true limit).
    pub binding: bool,
    /// The curve that sets the worst case: pattern, loading (pu), pf, direction.
    pub worst_case: Option<String>,
    /// Per-pattern limits, ratio.
    pub per_pattern: Vec<(String, f64)>,
}

fn row(config: &str, network: NetworkKind, pts: &[CurvePoint], u: f64) -> LimitRow {
    let (w, per): (PufLimit, Vec<(Pattern, PufLimit)>) = unbalance::limits(pts, u);
    LimitRow {
        config: config.into(),
        network: network.label().into(),
        vuf_limit_pct: u * 100.0,
        puf_limit_worst: w.puf,
        binding: w.binding,
        worst_case: w.worst.map(|k| {
            format!(
                "{} loading {} pf {} {}",
                k.pattern.label(),
                k.loading,
                k.pf,
                k.direction.label()
            )
        }),
        per_pattern: per
            .into_iter()
            .map(|(p, l)| (p.label().to_string(), l.puf))
            .collect(),
    }
}

/// Limit rows for every configuration and VUF limit on one network.
pub fn limit_rows(results: &[ConfigAnalysis], network: NetworkKind) -> Vec<LimitRow> {
    let mut rows = Vec::new();
    for r in results {
        let pts = match network {
            NetworkKind::Pcc => &r.pcc,
            NetworkKind::Feeder => &r.feeder,
        };
        for u in VUF_LIMITS {
            rows.push(row(&r.config, network, pts, u));
        }
    }
    rows
}

/// `limits.csv` (feeder network).
pub fn limits_csv(results: &[ConfigAnalysis]) -> String {
    let mut o = String::from("config,vuf_limit_pct,puf_limit_worst");
    for p in Pattern::ALL {
        o.push(',');
        o.push_str(p.label());
    }
    o.push('\n');
    for r in limit_rows(results, NetworkKind::Feeder) {
        let _ = write!(
            o,
            "{},{},{:.4}",
            r.config, r.vuf_limit_pct, r.puf_limit_worst
        );
        for (_, v) in &r.per_pattern {
            let _ = write!(o, ",{v:.4}");
        }
        o.push('\n');
    }
    o
}

#[derive(Serialize)]
struct JsonSequenceModel<'a> {
    config: &'a str,
    operating_point: JsonOperatingPoint,
    v2_pu: [f64; 2],
    v0_pu: [f64; 2],
    jacobian_rows: [&'static str; 4],
    jacobian_cols: [&'static str; 6],
    jacobian: [[f64; 6]; 4],
    z1_ohm: [f64; 2],
    z2_ohm: [f64; 2],
    z0_ohm: [f64; 2],
    z0_grounding_ohm: Option<[f64; 2]>,
}

#[derive(Serialize)]
struct JsonOperatingPoint {
    p_kw: [f64; 3],
    q_kvar: [f64; 3],
    v1_pu: f64,
}

#[derive(Serialize)]
struct JsonLimits<'a> {
    schema_version: u32,
    units: Units,
    limits: Vec<LimitRow>,
    limits_pcc: Vec<LimitRow>,
    sequence_models: Vec<JsonSequenceModel<'a>>,
}

#[derive(Serialize)]
struct Units {
    vuf_limit_pct: &'static str,
    puf: &'static str,
    v_pu: &'static str,
    jacobian: &'static str,
    impedance_ohm: &'static str,
}

/// `limits.json`: the tables on both networks and the sequence models (documented in
/// README).
pub fn limits_json(results: &[ConfigAnalysis]) -> String {
    let c = |z: num_complex::Complex64| [z.re, z.im];
    let doc = JsonLimits {
        schema_version: SCHEMA_VERSION,
        units: Units {
            vuf_limit_pct: "percent; VUF = sqrt(|V2|^2 + |V0|^2) / |V1| at the PCC",
            puf: "ratio; max_k |P_k - P_avg| / (S_BESS / 3), BESS phase powers at the PCC",
            v_pu: "per unit of the PCC line-to-neutral base, phase a of V1 at angle 0",
            jacobian: "d(pu voltage) / d(pu power), powers in pu of S_BESS / 3",
            impedance_ohm: "ohm at the PCC voltage, [re, im]",
        },
        limits: limit_rows(results, NetworkKind::Feeder),
        limits_pcc: limit_rows(results, NetworkKind::Pcc),
        sequence_models: results
            .iter()
            .map(|r| {
                let m = &r.sequence_model;
                JsonSequenceModel {
                    config: &r.config,
                    operating_point: JsonOperatingPoint {
                        p_kw: m.p_w.map(|x| x / 1e3),
                        q_kvar: m.q_var.map(|x| x / 1e3),
                        v1_pu: m.v1_pu,
                    },
                    v2_pu: m.v2_pu,
                    v0_pu: m.v0_pu,
                    jacobian_rows: ["re_v2", "im_v2", "re_v0", "im_v0"],
                    jacobian_cols: ["p_a", "p_b", "p_c", "q_a", "q_b", "q_c"],
                    jacobian: m.jacobian,
                    z1_ohm: c(r.impedances.z1_ohm),
                    z2_ohm: c(r.impedances.z2_ohm),
                    z0_ohm: c(r.impedances.z0_ohm),
                    z0_grounding_ohm: r.impedances.z0_gt_ohm.map(c),
                }
            })
            .collect(),
    };
    serde_json::to_string_pretty(&doc).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
}
