//! End-to-end tests of `gfems curves`, `gfems table` and `gfems calibrate`.

use crate::common::{gfems, scenario};

// README's Fig. 5 worst cases on the feeder (`gfems table --all-configs`, puf_load).
const FIG5_YYG: f64 = 0.196;
const FIG5_YYG_GT: f64 = 0.336;
const FIG5_DYG: f64 = 0.395;

#[test]
fn table_all_configs_writes_limits_in_the_documented_schema() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .arg("table")
        .arg("--scenario")
        .arg(scenario("ieee123-yyg-gt.toml"))
        .arg("--out")
        .arg(dir.path())
        .arg("--all-configs")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("limits.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "schema_version,basis,config,direction,pf_min,pf_max,vuf_limit_pct,puf_load_limit_worst,puf_load_one_heavy,puf_load_one_light,puf_load_two_phase"
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(
        rows.len(),
        3 * 3 * 3 * 3,
        "3 configurations x 3 directions x 3 pf bands x 3 VUF limits"
    );
    assert!(rows.iter().all(|r| r[0] == "2" && r[1] == "puf_load"));
    let get = |cfg: &str, dir: &str, lim: &str| -> f64 {
        rows.iter()
            .find(|r| r[2] == cfg && r[3] == dir && r[4] == "0.8" && r[5] == "1" && r[6] == lim)
            .unwrap_or_else(|| panic!("no row {cfg} {dir} {lim}"))[7]
            .parse()
            .unwrap()
    };
    // Ordering the physics implies: the GT relaxes the Y-Yg limit, Delta-Yg is far
    // above both, every limit grows with the VUF limit, and `any` is the lower of the
    // two directions.
    assert!(get("Y-Yg+GT", "any", "3") > get("Y-Yg", "any", "3"));
    assert!(get("Delta-Yg", "any", "1") > get("Y-Yg+GT", "any", "3"));
    for c in ["Y-Yg", "Y-Yg+GT"] {
        assert!(get(c, "any", "1") < get(c, "any", "2") && get(c, "any", "2") < get(c, "any", "3"));
        for u in ["1", "2", "3"] {
            let any = get(c, "any", u);
            assert_eq!(any, get(c, "supplying", u).min(get(c, "absorbing", u)));
        }
    }
    // README's Fig. 5 table, worst case on the feeder (3 decimals), load basis.
    for (cfg, lim, want) in [
        ("Y-Yg", "3", FIG5_YYG),
        ("Y-Yg+GT", "3", FIG5_YYG_GT),
        ("Delta-Yg", "1", FIG5_DYG),
    ] {
        assert!(
            (get(cfg, "any", lim) - want).abs() <= 5e-4,
            "{cfg} {lim} %: {}",
            get(cfg, "any", lim)
        );
    }
    let json = std::fs::read_to_string(dir.path().join("limits.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["schema_version"], 2);
    assert_eq!(v["basis"], "puf_load");
    let bases: Vec<&str> = v["bases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["basis"].as_str().unwrap())
        .collect();
    assert_eq!(bases, ["puf_load", "puf_meter", "puf_inverter"]);
    for b in v["bases"].as_array().unwrap() {
        for k in ["phase_powers", "includes", "excludes"] {
            assert!(!b[k].as_str().unwrap().is_empty(), "{b}: {k}");
        }
    }
    assert!(v["sign_conventions"]
        .as_str()
        .unwrap()
        .contains("discharging"));
    assert_eq!(v["limits_all_bases"].as_array().unwrap().len(), 3 * 81);
    // README's zero-sequence figures: the calibrated Y-Yg path 1.52 ohm, the GT's 2.84 ohm,
    // 0.99 ohm in parallel, the GT taking 35 % of the zero-sequence current.
    let z = |m: &serde_json::Value, k: &str| {
        let a = m[k].as_array().unwrap();
        num_complex::Complex64::new(a[0].as_f64().unwrap(), a[1].as_f64().unwrap())
    };
    let gt = &v["sequence_models"][1];
    assert_eq!(gt["config"], "Y-Yg+GT");
    let (z0, zg) = (z(gt, "z0_ohm"), z(gt, "z0_grounding_ohm"));
    let par = z0 * zg / (z0 + zg);
    let share = (z0 / (z0 + zg)).norm();
    assert!((z0.norm() - 1.52).abs() <= 5e-3, "{z0}");
    assert!((zg.norm() - 2.84).abs() <= 5e-3, "{zg}");
    assert!((par.norm() - 0.99).abs() <= 5e-3, "{par}");
    assert!((share - 0.35).abs() <= 5e-3, "{share}");
    assert_eq!(v["sequence_models"].as_array().unwrap().len(), 3);
    assert_eq!(
        v["sequence_models"][0]["jacobian"]
            .as_array()
            .unwrap()
            .len(),
        4
    );
}

#[test]
fn curves_writes_csv_and_a_labelled_plot() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .arg("curves")
        .arg("--scenario")
        .arg(scenario("ieee123-dyg.toml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("curves.csv")).unwrap();
    assert!(csv.starts_with(
        "config,network,pattern,loading_pu,pf,direction,pv_extra_pu,target_puf,puf_load,puf_meter,puf_inverter,vuf_pct"
    ));
    assert!(csv.lines().count() > 1000);
    let svg = std::fs::read_to_string(dir.path().join("curves.svg")).unwrap();
    for s in ["Delta-Yg", "3 %", "1 %", "PUF", "VUF"] {
        assert!(svg.contains(s), "the plot lacks {s}");
    }
}

#[test]
fn bad_scenario_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"x\"\n[feeder]\nmaster = \"m.dss\"\n[bess]\nsoc_min_pct = 95\n",
    )
    .unwrap();
    let o = gfems()
        .arg("table")
        .arg("--scenario")
        .arg(&bad)
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("bess.soc"),
        "{err}"
    );
}

#[test]
fn calibrate_recovers_the_shipped_value() {
    let o = gfems()
        .arg("calibrate")
        .arg("--scenario")
        .arg(scenario("ieee123-yyg.toml"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("zm0_x_pu = 0.410"), "{s}");
    // README's Fig. 5 table, calibration-curve column (printed to 3 decimals).
    for line in [
        "Y-Yg      VUF 3 %: puf_load 0.3000, puf_meter 0.3000",
        "Y-Yg+GT   VUF 3 %: puf_load 0.4551, puf_meter 0.3789",
        "Delta-Yg  VUF 1 %: puf_load 0.5977, puf_meter 0.5977",
    ] {
        assert!(s.contains(line), "{line} missing from\n{s}");
    }
}

#[test]
fn table_basis_meter_names_its_columns_and_an_unknown_basis_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .args(["table", "--basis", "meter", "--scenario"])
        .arg(scenario("ieee123-yyg-gt.toml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("limits.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(header.contains("puf_meter_limit_worst"), "{header}");
    assert!(csv
        .lines()
        .skip(1)
        .all(|l| l.starts_with("2,puf_meter,Y-Yg+GT,")));
    let bad = gfems()
        .args(["table", "--basis", "gt", "--scenario"])
        .arg(scenario("ieee123-yyg-gt.toml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}
