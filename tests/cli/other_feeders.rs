//! The scheduler on feeders it was not built on: OpenDSS's IEEE 37-node (a three-wire
//! delta feeder, `scenarios/ieee37-island.toml`) and IEEE 34-node (a long 24.9 kV feeder
//! with two regulator banks, `scenarios/ieee34-island.toml`) test feeders as published,
//! islanded at their heads with the default per-phase groups. The day-ahead plans of
//! both are confirmed by the plant with both limits; the IEEE 37 closed-loop day keeps
//! every limit at every one-minute step.

use std::path::Path;
use std::process::Command;

fn gfems(cmd: &str, scenario: &str, limit: &str, out: &Path) -> std::process::Output {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    Command::new(env!("CARGO_BIN_EXE_gfems"))
        .current_dir(root)
        .args([cmd, "--limit", limit, "--scenario", scenario, "--out"])
        .arg(out)
        .output()
        .unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn the_day_ahead_plans_are_confirmed_on_ieee34_and_ieee37() {
    for scenario in [
        "scenarios/ieee34-island.toml",
        "scenarios/ieee37-island.toml",
    ] {
        for limit in ["puf", "sequence"] {
            let dir = tempfile::tempdir().unwrap();
            let o = gfems("plan", scenario, limit, dir.path());
            let what = format!("{scenario} {limit}");
            assert!(
                o.status.success(),
                "{what}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let v = json(&dir.path().join("plan.json"));
            assert_eq!(v["status"], "optimal", "{what}");
            assert_eq!(v["confirmation"]["confirmed"], true, "{what}");
            for c in v["confirmation"]["checks"].as_array().unwrap() {
                let margin = c["margin"].as_f64().unwrap();
                // Each limit the plant checks, held to its own tolerance (the SOC and
                // loading within the solver's and the coupling's, 1e-3 % and 0.7 %).
                let tol = match c["limit"].as_str().unwrap() {
                    "loading" => 0.0071 * c["limit_value"].as_f64().unwrap(),
                    "soc_min" | "soc_max" => 1e-3,
                    _ => 1e-4,
                };
                assert!(margin >= -tol, "{what}: {c}");
            }
            let served = v["totals"]["served_kwh"].as_f64().unwrap();
            let shed = v["totals"]["shed_kwh"].as_f64().unwrap();
            let demand = v["totals"]["demand_kwh"].as_f64().unwrap();
            assert!(
                (served + shed - demand).abs() < 1e-6 * demand,
                "{what}: {served} + {shed} against {demand}"
            );
        }
    }
}

#[test]
fn the_ieee37_day_keeps_every_limit_in_closed_loop() {
    for limit in ["puf", "sequence"] {
        let dir = tempfile::tempdir().unwrap();
        let o = gfems("run", "scenarios/ieee37-island.toml", limit, dir.path());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s = json(&dir.path().join("summary.json"));
        for (k, n) in s["violations_by_kind"].as_object().unwrap() {
            assert_eq!(n.as_u64(), Some(0), "{limit}: {k} violations");
        }
        assert_eq!(s["blackouts"].as_u64(), Some(0), "{limit}");
        let (lo, hi) = (
            s["v_min_pu"].as_f64().unwrap(),
            s["v_max_pu"].as_f64().unwrap(),
        );
        println!(
            "{limit}: served {} kWh, V {lo:.4}-{hi:.4} pu, VUF {} %",
            s["served_kwh"], s["max_vuf_pct"]
        );
        assert!(lo >= 0.95 && hi <= 1.05, "{limit}: {lo} {hi}");
        assert!(s["max_vuf_pct"].as_f64().unwrap() <= 3.0, "{limit}");
    }
}
