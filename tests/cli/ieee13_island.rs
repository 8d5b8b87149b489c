//! The scheduler on a user's own feeder: `scenarios/ieee13-island.toml` (OpenDSS's IEEE
//! 13-node feeder as published, islanded at its head, the BESS at bus 650) through
//! `gfems table`, `gfems plan` and `gfems run`, checked on the figures they write.

use std::path::Path;
use std::process::Command;

fn gfems(args: &[&str], out: &Path) -> std::process::Output {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_gfems"))
        .args(args)
        .arg("--scenario")
        .arg(root.join("scenarios/ieee13-island.toml"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "gfems {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// CSV rows as maps from the header.
fn rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|s| s.to_string())
        .collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(|s| s.to_string()))
                .collect()
        })
        .collect()
}

fn num(r: &std::collections::HashMap<String, String>, k: &str) -> f64 {
    r.get(k)
        .unwrap_or_else(|| panic!("no column {k}"))
        .parse()
        .unwrap_or_else(|_| panic!("{k} = {:?}", r[k]))
}

#[test]
fn ieee13_island_tables_plans_and_runs() {
    let dir = tempfile::tempdir().unwrap();

    // Table: at each VUF limit the worst-case PUF limit is the least over the load
    // patterns, and small on this feeder (its own loads are unbalanced: 1.42/0.88/1.17 MW
    // on a/b/c at rating): between 0.5 % and 10 %. (It is not monotonic in the VUF limit
    // here: at 3 % a pattern with extra PV, whose VUF is above 2 % already at PUF 0,
    // enters and binds at 0.016, below the 2 % figure 0.022.)
    let t = dir.path().join("table");
    gfems(&["table"], &t);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(t.join("limits.json")).unwrap()).unwrap();
    let limits = v["limits"].as_array().unwrap();
    assert!(limits.len() >= 6, "{}", limits.len());
    for l in limits {
        let worst = l["puf_limit_worst"].as_f64().unwrap();
        let least = l["per_pattern"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[1].as_f64().unwrap())
            .fold(f64::INFINITY, f64::min);
        assert_eq!(worst, least, "{l}");
        assert!(worst > 0.005 && worst < 0.1, "{l}");
    }
    assert!(v["sequence_models"]
        .as_array()
        .is_some_and(|m| !m.is_empty()));

    // Plan (the whole 07:00-19:00 day): the BESS supplies, per phase and interval, what
    // the loads draw less what is shed, plus the losses, less a third of the PV used.
    // The CSV has 3 decimals: four rounded terms, at most 2e-3 kW apart (measured
    // 1.7e-3); a phase mixed up or the PV counted twice would be hundreds of kW.
    let p = dir.path().join("plan");
    gfems(&["plan"], &p);
    let plan = rows(&p.join("plan.csv"));
    assert_eq!(plan.len(), 144, "12 h at 5 min");
    let groups = [
        "industrial_671",
        "building_634",
        "lateral_645",
        "lateral_675",
        "laterals_611_652_692",
        "spot_670",
    ];
    for r in &plan {
        let pv = num(r, "pv_avail_kw") - num(r, "pv_curtail_kw");
        let mut shed = 0.0;
        for ph in ["a", "b", "c"] {
            let supplied = num(r, &format!("load_{ph}_kw")) - num(r, &format!("shed_{ph}_kw"))
                + num(r, &format!("loss_{ph}_kw"))
                - pv / 3.0;
            let bess = num(r, &format!("p_{ph}_kw"));
            assert!(
                (supplied - bess).abs() < 2e-3,
                "{}: {ph} {supplied} vs {bess}",
                r["time"]
            );
            shed += num(r, &format!("shed_{ph}_kw"));
        }
        // Group sheds add up to the phase sheds (six 3-decimal figures against three).
        let by_group: f64 = groups.iter().map(|g| num(r, &format!("shed_{g}_kw"))).sum();
        assert!(
            (by_group - shed).abs() < 5e-3,
            "{}: {by_group} vs {shed}",
            r["time"]
        );
        // The industrial load and the 480 V building are critical: never shed.
        assert_eq!(num(r, "shed_industrial_671_kw"), 0.0);
        assert_eq!(num(r, "shed_building_634_kw"), 0.0);
        // The plant (which computed vuf_pct) keeps the VUF limit (3 %) the plan holds.
        assert!(num(r, "vuf_pct") <= 3.0 + 1e-3, "{}", r["vuf_pct"]);
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p.join("plan.json")).unwrap()).unwrap();
    let tot = &v["totals"];
    let (demand, served, shed) = (
        tot["demand_kwh"].as_f64().unwrap(),
        tot["served_kwh"].as_f64().unwrap(),
        tot["shed_kwh"].as_f64().unwrap(),
    );
    // 3466 kW at rating over 12 h of the ckt24 summer peak-day shape: 32.7 MWh.
    assert!(demand > 30e3 && demand < 35e3, "{demand}");
    assert!(
        (served + shed - demand).abs() < 1e-6 * demand,
        "{served} + {shed} vs {demand}"
    );

    // Run, one hour: 12 dispatch intervals closed on the plant.
    let r = dir.path().join("run");
    gfems(&["run", "--window", "12:00-13:00"], &r);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["intervals"], 12);
    let f = |k: &str| s[k].as_f64().unwrap();
    assert!(
        (f("served_kwh") + f("shed_kwh") + f("blackout_kwh") - f("demand_kwh")).abs()
            < 1e-6 * f("demand_kwh"),
        "{s}"
    );
    assert_eq!(s["blackouts"], 0);
    // The scheduler's VUF prediction (sequence model) against the plant's VUF over each
    // interval: measured at most 0.0071 percentage points (the actual PV moves within
    // the interval; the prediction holds it); a wrong sequence model or transformer
    // misses by tenths. Bound 0.03 points.
    let iv = rows(&r.join("intervals.csv"));
    assert_eq!(iv.len(), 12);
    for x in &iv {
        let (pred, plant) = (num(x, "pred_vuf_pct"), num(x, "vuf_max_pct"));
        assert!(
            (pred - plant).abs() < 0.03,
            "{}: {pred} vs {plant}",
            x["time"]
        );
        assert!(plant <= 3.0 + 0.03, "{plant}");
    }
}
