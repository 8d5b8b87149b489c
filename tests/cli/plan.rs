//! End-to-end tests of `gfems plan`.

use std::path::Path;

use crate::common::gfems;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn plan_writes_the_documented_files() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .arg("plan")
        .arg("--scenario")
        .arg(root().join("scenarios/ieee123-yyg-gt.toml"))
        .arg("--load")
        .arg(root().join("profiles/load_opendss_1wk15min_day.csv"))
        .arg("--pv")
        .arg(root().join("profiles/pv_opendss_1day_1s_solar2_1min.csv"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("plan.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(header
        .starts_with("time,load_a_kw,load_b_kw,load_c_kw,shed_a_kw,shed_b_kw,shed_c_kw,shed_"));
    assert!(header.contains(",pv_avail_kw,pv_curtail_kw,loss_a_kw,loss_b_kw,loss_c_kw,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar,soc_pct,puf,vuf_pct"));
    assert_eq!(csv.lines().count(), 1 + 144, "12 h at 5 min");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("plan.json")).unwrap())
            .unwrap();
    assert_eq!(v["schema_version"], 1);
    assert_eq!(v["intervals"], 144);
    assert!(v["totals"]["served_kwh"].as_f64().unwrap() > 0.0);
    assert!(v["solver"]["iterations"].as_u64().unwrap() > 0);
    let svg = std::fs::read_to_string(dir.path().join("plan.svg")).unwrap();
    assert!(svg.contains("SOC") && svg.contains("PUF"));
    // Issue 15: no "-0" tick, the VUF limit line says its value, the axes their units.
    assert!(
        !svg.contains(">-0<") && !svg.contains(">-0.0<"),
        "a -0 tick"
    );
    assert!(svg.contains(">VUF limit 3 %<"), "VUF limit label");
    assert!(svg.contains(">power (kW)<") && svg.contains(">time of day (h)<"));
    // The last line names the main output file.
    let stdout = String::from_utf8_lossy(&o.stdout);
    let last = stdout.lines().last().unwrap();
    assert!(
        last.starts_with(&format!("wrote {}", dir.path().join("plan.csv").display())),
        "{last}"
    );
}

#[test]
fn a_day_that_cannot_be_served_exits_3_and_names_the_constraint() {
    let dir = tempfile::tempdir().unwrap();
    let scen = dir.path().join("small.toml");
    let feeder = root().join("scenarios/ieee123/IEEE123Master.dss");
    // A tiny battery that must end the day full: the terminal SOC cannot be met.
    std::fs::write(
        &scen,
        format!(
            "name = \"small\"\n[feeder]\nmaster = \"{}\"\n[bess]\nenergy_kwh = 50.0\nsoc_initial_pct = 10.0\nsoc_min_pct = 10.0\n[ems]\nterminal_soc_pct = 90.0\npuf_limit = 0.5\nload_profile = \"{}\"\npv_profile = \"{}\"\n",
            feeder.display(),
            root().join("profiles/load_ckt24_winter_peak_day.csv").display(),
            root().join("profiles/pv_tmy3_greensboro_clear_winter.csv").display()
        ),
    )
    .unwrap();
    let o = gfems()
        .arg("plan")
        .arg("--scenario")
        .arg(&scen)
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.to_lowercase().contains("slack"), "{err}");
    assert!(
        dir.path().join("plan.csv").exists(),
        "the best-effort plan is written"
    );
}
