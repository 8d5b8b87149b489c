//! End-to-end tests of `gfems powerflow` and `gfems bench powerflow`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::common::{self, gfems};

fn feeder(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios/ieee123")
        .join(name)
}

/// (bus, phase) -> (vmag_pu, vang_deg)
type Voltages = HashMap<(String, u32), (f64, f64)>;

fn read_csv(path: &Path) -> (String, Voltages) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (f[0].to_string(), f[1].parse().unwrap()),
                (f[2].parse().unwrap(), f[3].parse().unwrap()),
            )
        })
        .collect();
    (header, rows)
}

#[test]
fn powerflow_writes_voltages_in_opendss_schema() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.csv");
    let o = gfems()
        .arg("powerflow")
        .arg(feeder("run_fixedtaps.dss"))
        .arg("--voltages")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("losses:") && stdout.contains("source source"),
        "{stdout}"
    );
    assert!(stdout.contains("voltage: min"), "{stdout}");
    let (header, got) = read_csv(&out);
    assert_eq!(header, "bus,phase,vmag_pu,vang_deg,vmag_v");
    let (_, want) = read_csv(&feeder("reference_opendss_snapshot_fixedtaps.csv"));
    assert_eq!(got.len(), want.len(), "one row per node, as OpenDSS");
    // Measured 4.0e-6 pu and 0.0002 deg: the solver's 3.8e-6 / 0.0002 deg against
    // OpenDSS (`plant/tests/integration/ieee123_reference.rs`, where the bounds are derived) plus both
    // files' rounding to 6 decimals of pu and 4 of a degree (5e-7 pu, 5e-5 deg each).
    // Bounds 4x and 5x.
    for (k, (vm, va)) in &want {
        let (gm, ga) = got
            .get(k)
            .unwrap_or_else(|| panic!("{k:?} missing from the output"));
        assert!((gm - vm).abs() < 1.6e-5, "{k:?}: {gm} vs {vm}");
        let d = (ga - va).rem_euclid(360.0);
        assert!(d.min(360.0 - d) < 1e-3, "{k:?}: {ga} vs {va}");
    }
    // No partial file is left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 1);
}

#[test]
fn malformed_script_names_file_and_line_and_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.dss");
    std::fs::write(
        &bad,
        "Clear\nNew Circuit.t basekv=4.16 bus1=a\nNew Line.l1 bus1=a bus2=b length=abc\nSolve\n",
    )
    .unwrap();
    let o = gfems().arg("powerflow").arg(&bad).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.dss") && err.contains(":3"), "{err}");
}

#[test]
fn missing_input_or_output_directory_is_a_usage_error() {
    let o = gfems()
        .args(["powerflow", "does/not/exist.dss"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let o = gfems()
        .arg("powerflow")
        .arg(feeder("run_fixedtaps.dss"))
        .args(["--voltages", "no/such/dir/v.csv"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no/such/dir"));
}

#[test]
fn bench_powerflow_reports_json() {
    let o = gfems()
        .args(["bench", "powerflow"])
        .arg(feeder("run_fixedtaps.dss"))
        .args(["--steps", "50", "--snapshots", "2", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("\"solves_per_s\"") && s.contains("\"steps\":50"),
        "{s}"
    );
}

#[test]
fn powerflow_into_a_closed_pipe_does_not_panic() {
    // `gfems powerflow ... | head -1`: the reader goes away before the report is written.
    common::into_closed_pipe(gfems().arg("powerflow").arg(feeder("run_fixedtaps.dss")));
}
