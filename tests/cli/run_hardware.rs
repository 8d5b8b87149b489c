//! End-to-end tests of `gfems run` against inputs that cannot be right (refused before
//! any work, exit code 2, naming the file, line and likely mistake) and against a day
//! the battery cannot carry (the protection acts, every consequence is an event with its
//! energy, and a run stopped and resumed ends byte for byte as the uninterrupted one).

use std::fmt::Write;
use std::path::Path;

use crate::common;
use common::gfems;

/// A shipped profile with every value times `k` (and at most `cap`).
fn scaled(src: &str, dst: &Path, k: f64, cap: f64) {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(src)).unwrap();
    let mut o = String::from("time,value\n");
    for line in text.lines().skip(1) {
        let (t, v) = line.split_once(',').unwrap();
        let v: f64 = v.parse().unwrap();
        let _ = writeln!(o, "{t},{}", (v * k).min(cap));
    }
    std::fs::write(dst, o).unwrap();
}

const LOAD: &str = "profiles/load_ckt24_summer_peak_day.csv";
const PV: &str = "profiles/pv_opendss_1day_1s_solar2_1min.csv";

fn refused(args: &[&str], out: &Path) -> String {
    let o = gfems()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        !out.exists(),
        "nothing may be written before the inputs are checked"
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn implausible_inputs_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    // A load profile in kW read as per unit (the feeder's nominal 3.49 MW: x3000).
    let kw = dir.path().join("load_kw.csv");
    scaled(LOAD, &kw, 3000.0, f64::INFINITY);
    let err = refused(
        &["--actual-load", kw.to_str().unwrap()],
        &dir.path().join("o1"),
    );
    assert!(err.contains(&format!("{}:2:", kw.display())), "{err}");
    assert!(
        err.contains("per unit of the feeder's nominal load") && err.contains("look like kW"),
        "{err}"
    );
    // A PV profile in kW of a 5 MVA plant.
    let pv_kw = dir.path().join("pv_kw.csv");
    scaled(PV, &pv_kw, 5000.0, f64::INFINITY);
    let err = refused(
        &["--forecast-pv", pv_kw.to_str().unwrap()],
        &dir.path().join("o2"),
    );
    assert!(err.contains("per unit of the PV plant's rating"), "{err}");
    // A window the 5-minute interval does not divide (8 min 40 s would be dropped).
    let err = refused(&["--window", "07:00-18:57"], &dir.path().join("o3"));
    assert!(
        err.contains("ems.interval_s") && err.contains("does not divide"),
        "{err}"
    );
}

#[test]
fn a_day_the_battery_cannot_carry_trips_blacks_out_and_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    // Twice the load and a third of the PV in the evening: the battery empties.
    let load = dir.path().join("load.csv");
    let pv = dir.path().join("pv.csv");
    scaled(LOAD, &load, 2.0, 3.0);
    scaled(PV, &pv, 0.3, 1.0);
    let args = [
        "--actual-load",
        load.to_str().unwrap(),
        "--actual-pv",
        pv.to_str().unwrap(),
        "--window",
        "15:00-19:00",
    ];
    let whole = dir.path().join("whole");
    let o = gfems()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(&whole)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["schema_version"], 2);
    let f = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("{k}: {}", s[k]));
    assert!(f("ufls_trips") >= 1.0 && f("blackouts") >= 1.0, "{s}");
    assert!(f("blackout_kwh") > 0.0);
    assert!(f("soc_min_pct") >= 0.0 && f("soc_max_pct") <= 100.0);
    // The protection's energy is part of what was not served.
    assert!(f("unplanned_shed_kwh") + f("blackout_kwh") <= f("shed_kwh") + 1e-6);
    assert!((f("demand_kwh") - f("served_kwh") - f("shed_kwh")).abs() < 1e-6);
    // events.csv: every blackout and trip, its energy summing to the summary's.
    let ev = std::fs::read_to_string(whole.join("events.csv")).unwrap();
    let mut lines = ev.lines();
    assert_eq!(
        lines.next().unwrap(),
        "id,time,interval,kind,what,why,f_hz,energy_kwh"
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| {
            // The `why` column may be quoted with commas inside: split off the last two.
            let mut parts: Vec<String> = l.rsplitn(3, ',').map(str::to_string).collect();
            parts.reverse();
            parts
        })
        .collect();
    let kind = |r: &Vec<String>| r[0].split(',').nth(3).unwrap().to_string();
    let blackout_energy: f64 = rows
        .iter()
        .filter(|r| kind(r) == "blackout")
        .map(|r| r[2].parse::<f64>().unwrap())
        .sum();
    assert_eq!(
        rows.iter().filter(|r| kind(r) == "blackout").count() as f64,
        f("blackouts")
    );
    // A blackout's energy is the load unserved until every group is back: the summary's
    // blackout energy, to the files' rounding (3 decimals per event).
    assert!(
        (blackout_energy - f("blackout_kwh")).abs() < 1e-3 * (rows.len() as f64 + 1.0),
        "{blackout_energy} vs {}",
        f("blackout_kwh")
    );
    // Stopped half-way and resumed: the same bytes.
    let part = dir.path().join("part");
    let o = gfems()
        .arg("run")
        .args(args)
        .args(["--stop-after", "29", "--out"])
        .arg(&part)
        .output()
        .unwrap();
    assert!(o.status.success());
    let o = gfems()
        .arg("run")
        .args(args)
        .args(["--resume", "--out"])
        .arg(&part)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in ["steps.csv", "intervals.csv", "events.csv", "violations.csv"] {
        let a = std::fs::read(whole.join(file)).unwrap();
        let b = std::fs::read(part.join(file)).unwrap();
        assert!(a == b, "{file} differs after the resume");
    }
}
