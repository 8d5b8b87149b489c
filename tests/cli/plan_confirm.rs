//! `gfems plan` states the plant's own worst VUF, voltage, loading and SOC and refuses to
//! call a plan the plant breaks optimal:
//! - the sequence-cone plan of the Y-Yg feeder (without a grounding transformer) solved
//!   once, without the plant's feedback (`coupling_passes = voltage_passes = 1`), exceeds
//!   3 % VUF in the plant's power flow: status `unconfirmed`, exit code 3, with the
//!   limit, value, time and interval named;
//! - iterated as by default, the sequence and PUF plans of the default scenario (the
//!   same feeder with its grounding transformer) are confirmed, every interval's plant
//!   VUF within the plan's own limit (the limit less the profiles' margin).

use std::path::Path;
use std::process::Command;

/// `gfems plan` of `scenario` with `limit` into `out`, on the shipped summer day.
fn plan(scenario: &Path, limit: &str, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_gfems"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["plan", "--limit", limit, "--scenario"])
        .arg(scenario)
        .args([
            "--load",
            "profiles/load_ckt24_summer_peak_day.csv",
            "--pv",
            "profiles/pv_tmy3_greensboro_clear_summer.csv",
            "--out",
        ])
        .arg(out)
        .output()
        .unwrap()
}

fn plan_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("plan.json")).unwrap()).unwrap()
}

#[test]
fn a_plan_the_plant_breaks_is_unconfirmed() {
    let dir = tempfile::tempdir().unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The Y-Yg scenario with its paths made absolute and one pass only.
    let text = std::fs::read_to_string(repo.join("scenarios/ieee123-yyg.toml"))
        .unwrap()
        .replace(
            "master = \"ieee123/",
            &format!("master = \"{}/", repo.join("scenarios/ieee123").display()),
        );
    let scenario = dir.path().join("one-pass.toml");
    std::fs::write(
        &scenario,
        format!("{text}\n[ems]\ncoupling_passes = 1\nvoltage_passes = 1\n"),
    )
    .unwrap();
    let o = plan(&scenario, "sequence", dir.path());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("unconfirmed") && err.contains("vuf"), "{err}");
    let v = plan_json(dir.path());
    assert_eq!(v["status"], "unconfirmed");
    let c = &v["confirmation"];
    assert_eq!(c["confirmed"], false);
    let checks = c["checks"].as_array().unwrap();
    let names: Vec<&str> = checks
        .iter()
        .map(|c| c["limit"].as_str().unwrap())
        .collect();
    for want in [
        "vuf",
        "voltage_min",
        "voltage_max",
        "loading",
        "soc_min",
        "soc_max",
    ] {
        assert!(names.contains(&want), "{names:?}");
    }
    let vuf = checks.iter().find(|c| c["limit"] == "vuf").unwrap();
    let worst = vuf["worst"].as_f64().unwrap();
    assert!(worst > 3.0, "{vuf}");
    assert!((vuf["margin"].as_f64().unwrap() - (3.0 - worst)).abs() < 1e-12);
    assert!(vuf["time"].as_str().unwrap().starts_with("2019-"));
}

/// The default day with both limits, and the Y-Yg day (no grounding transformer) with
/// `sequence`, where the plant's VUF comes out above the plan's limit at first (49
/// intervals after the first pass) and the iteration tightens those intervals' limits:
/// every interval's plant VUF within the plan's limit (3 % less the margin), the plan
/// confirmed, in 5 passes at most (before the tightening was checked against the
/// tightened limit itself it chased a constant 0.11-point plan-plant difference through
/// all 8 passes).
#[test]
fn the_iterated_plans_are_confirmed() {
    let dir = tempfile::tempdir().unwrap();
    for (scenario, limit) in [
        ("scenarios/default.toml", "sequence"),
        ("scenarios/default.toml", "puf"),
        ("scenarios/ieee123-yyg.toml", "sequence"),
    ] {
        let o = plan(Path::new(scenario), limit, dir.path());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v = plan_json(dir.path());
        let limit = format!("{scenario} {limit}");
        assert_eq!(v["confirmation"]["confirmed"], true, "{limit}");
        assert_eq!(v["status"], "optimal", "{limit}");
        let passes = v["plant_coupling"]["passes"].as_u64().unwrap();
        assert!(passes <= 5, "{limit}: {passes} passes");
        let vuf = &v["vuf"];
        assert_eq!(vuf["limit_pct"], 3.0);
        assert!(vuf["above_limit"].as_array().unwrap().is_empty(), "{vuf}");
        let plant: Vec<f64> = vuf["plant_vuf_pct"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let own: Vec<f64> = vuf["plan_limit_pct"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(plant.len(), v["intervals"].as_u64().unwrap() as usize);
        // The plan's limit is below 3 % by the forecast's load rise inside an interval
        // (and an interval the plant found above it holds its plan to less); the plant
        // holds it (to the 0.1 % of itself the iteration stops at).
        let rise = vuf["load_rise"].as_f64().unwrap();
        assert!(rise > 0.0 && rise < 0.1, "{rise}");
        let plan_limit = 3.0 / (1.0 + rise);
        for (t, (p, l)) in plant.iter().zip(&own).enumerate() {
            assert!(*l <= plan_limit + 1e-12, "{limit} interval {t}: {l}");
            assert!(
                *p <= plan_limit * 1.001,
                "{limit} interval {t}: plant {p} > the plan's limit {plan_limit}"
            );
        }
        let tightened = own.iter().filter(|l| **l < plan_limit - 1e-9).count();
        if scenario.contains("yyg") {
            assert!(tightened > 0, "{limit}: no interval tightened");
        }
    }
}

/// The coupling on a day it was not tuned for: the winter peak load against the clear
/// winter PV, both limits. Confirmed, the plan and the plant within the coupling
/// tolerance (0.5 % of S/3, 3.3 kW), in four passes (measured: 47-49 kW apart after the
/// first, 0.5 kW after the fourth), the last one rounded.
#[test]
fn a_winter_day_converges_in_four_passes() {
    for limit in ["puf", "sequence"] {
        let dir = tempfile::tempdir().unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_gfems"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args([
                "plan",
                "--limit",
                limit,
                "--scenario",
                "scenarios/default.toml",
                "--load",
                "profiles/load_ckt24_winter_peak_day.csv",
                "--pv",
                "profiles/pv_tmy3_greensboro_clear_winter.csv",
                "--out",
            ])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v = plan_json(dir.path());
        assert_eq!(v["confirmation"]["confirmed"], true, "{limit}");
        let c = &v["plant_coupling"];
        let passes = c["per_pass"].as_array().unwrap();
        assert_eq!(passes.len() as u64, c["passes"].as_u64().unwrap());
        assert!(passes.len() <= 4, "{limit}: {} passes", passes.len());
        let last = passes.last().unwrap();
        assert_eq!(last["rounded"], true, "{limit}");
        let s3 = 2000.0 / 3.0;
        for k in ["p_error_kw", "q_error_kvar"] {
            let e = last[k].as_f64().unwrap();
            assert!(e <= 0.005 * s3, "{limit}: {k} {e}");
        }
        assert!(passes[0]["p_error_kw"].as_f64().unwrap() > 10.0 * 0.005 * s3);
    }
}
