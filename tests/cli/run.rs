//! End-to-end tests of `gfems run`: the files it writes, and that a run interrupted (by
//! an interval limit, or killed) and resumed ends with the same results as an
//! uninterrupted run.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::common;
use common::gfems;

fn run(args: &[&str], out: &Path) -> std::process::Output {
    let o = gfems()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "gfems run {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// summary.json without what differs from run to run (wall times, this invocation's
/// solver counts).
fn summary_without_timing(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&read(&dir.join("summary.json"))).unwrap();
    let m = v.as_object_mut().unwrap();
    assert!(m.remove("wall_s").unwrap().as_f64().unwrap() > 0.0);
    assert!(m.remove("timing").is_some());
    v
}

fn assert_same_results(a: &Path, b: &Path) {
    for f in [
        "intervals.csv",
        "steps.csv",
        "violations.csv",
        "plan.csv",
        "fig6.svg",
    ] {
        assert!(
            read(&a.join(f)) == read(&b.join(f)),
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert_eq!(summary_without_timing(a), summary_without_timing(b));
}

const WINDOW: &str = "16:00-17:00";

#[test]
fn default_scenario_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["--window", WINDOW], dir.path());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("12 intervals"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&read(&dir.path().join("summary.json"))).unwrap();
    for key in [
        "intervals",
        "violations",
        "violations_by_kind",
        "max_vuf_pct",
        "served_kwh",
        "shed_kwh",
        "curtailed_kwh",
        "wall_s",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(s["intervals"], 12);
    assert_eq!(s["steps"], 60);
    let kinds = s["violations_by_kind"].as_object().unwrap();
    for k in ["vuf", "voltage", "loading", "soc", "frequency"] {
        assert!(kinds.contains_key(k), "{k}");
    }
    let total: u64 = kinds.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(s["violations"].as_u64().unwrap(), total);
    let served = s["served_kwh"].as_f64().unwrap();
    let shed = s["shed_kwh"].as_f64().unwrap();
    assert!((served + shed - s["demand_kwh"].as_f64().unwrap()).abs() < 1e-6);
    let csv = read(&dir.path().join("intervals.csv"));
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    for col in [
        "time",
        "curtail_kw",
        "puf_max",
        "vuf_max_pct",
        "v_min_pu",
        "v_max_pu",
        "f_min_hz",
        "soc_pct",
        "violations",
    ] {
        assert!(
            header.split(',').any(|c| c == col),
            "intervals.csv lacks {col}"
        );
    }
    assert_eq!(lines.count(), 12);
    let v = read(&dir.path().join("violations.csv"));
    assert_eq!(v.lines().count() as u64, total + 1);
    let html = read(&dir.path().join("report.html"));
    assert!(html.contains("<svg") && html.contains("served (kWh)") && !html.contains("src=\"http"));
    assert!(read(&dir.path().join("fig6.svg")).contains("(c') PCC VUF"));
    // Atomic writes leave no partial files behind.
    for e in std::fs::read_dir(dir.path()).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        assert!(!name.ends_with(".partial"), "{name}");
    }
}

#[test]
fn interrupted_and_resumed_equals_uninterrupted() {
    let whole = tempfile::tempdir().unwrap();
    run(&["--window", WINDOW, "--limit", "sequence"], whole.path());
    let part = tempfile::tempdir().unwrap();
    let o = run(
        &[
            "--window",
            WINDOW,
            "--limit",
            "sequence",
            "--stop-after",
            "5",
        ],
        part.path(),
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("continue with --resume"));
    assert!(!part.path().join("summary.json").exists());
    assert_eq!(read(&part.path().join("journal.jsonl")).lines().count(), 6);
    let o = run(
        &["--window", WINDOW, "--limit", "sequence", "--resume"],
        part.path(),
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("(5 from the journal)"));
    assert_same_results(whole.path(), part.path());
}

/// A run killed mid-run resumes to the results of an uninterrupted one. One-second plant
/// steps make each interval take about 45 ms (2 h, 24 intervals: about 1.1 s), so the kill,
/// sent within milliseconds of the third interval reaching the journal, always lands with
/// 21 intervals to go; the test fails, rather than passing untested, if it did not.
#[test]
fn killed_and_resumed_equals_uninterrupted() {
    let args = ["--window", "12:00-14:00", "--plant-step-s", "1"];
    let whole = tempfile::tempdir().unwrap();
    run(&args, whole.path());
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join("journal.jsonl");
    let mut child = gfems()
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once three intervals (after the header line) are on disk.
    let t0 = Instant::now();
    loop {
        let n = std::fs::read_to_string(&journal).map_or(0, |t| t.lines().count());
        if n >= 4 || t0.elapsed() > Duration::from_secs(60) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let finished_before_kill = child.try_wait().unwrap().is_some();
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(
        !finished_before_kill && !status.success(),
        "the run ended before the kill ({status})"
    );
    assert!(
        !dir.path().join("summary.json").exists(),
        "the run finished before the kill"
    );
    let done = read(&journal).lines().count();
    assert!(
        (4..25).contains(&done),
        "{done} journal lines: not killed mid-run"
    );
    run(&[&args[..], &["--resume"]].concat(), dir.path());
    assert_same_results(whole.path(), dir.path());
}

#[test]
fn resume_refuses_a_journal_of_another_run() {
    let dir = tempfile::tempdir().unwrap();
    run(&["--window", WINDOW, "--stop-after", "2"], dir.path());
    let o = gfems()
        .args(["run", "--window", "16:00-16:30", "--resume", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("journal.jsonl:1") && e.contains("another run"),
        "{e}"
    );
    let o = gfems()
        .args(["run", "--resume", "--out"])
        .arg(dir.path().join("nothing"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no journal"));
}
