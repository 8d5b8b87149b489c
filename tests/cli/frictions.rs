//! End-to-end tests of the command-line frictions and error messages of issue 15, one
//! test (or assertion) each; the report's own tests are in `report.rs`, output
//! safety in `output_safety.rs`. Each case here runs in well under a second.

use std::path::Path;

use crate::common;
use common::{gfems, refused, simulate, stderr};

fn readme() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap()
}

/// `cargo install --path .` re-locks; README says `--locked`.
#[test]
fn readme_installs_with_locked() {
    let r = readme();
    assert!(r.contains("cargo install --locked --path ."), "README");
    assert!(
        !r.contains("cargo install --path ."),
        "README has an install without --locked"
    );
}

/// README documents every scenario key (the default scenario serialised, flattened),
/// and the profile format with its unit.
#[test]
fn readme_documents_every_scenario_key_and_the_profile_format() {
    let r = readme();
    let s = ems::scenario::Scenario::from_file(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/default.toml"),
    )
    .unwrap();
    let v = toml::Value::try_from(&s).unwrap();
    let mut missing = Vec::new();
    for (section, t) in v.as_table().unwrap() {
        let Some(t) = t.as_table() else { continue };
        for key in t.keys() {
            if section == "bess" && key == "control" {
                continue; // `bess.control.*`
            }
            // Documented as `section.key`, or as a bare `key` in a row that starts with
            // `section.` (several keys a row).
            let full = format!("`{section}.{key}`");
            let in_row = r.lines().any(|l| {
                l.starts_with(&format!("| `{section}.")) && l.contains(&format!("`{key}`"))
                    || l.starts_with(&format!("| `{section}.")) && l.contains(&format!(", {key}`"))
            });
            if !r.contains(&full) && !in_row {
                missing.push(format!("{section}.{key}"));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "README lacks scenario keys: {missing:?}"
    );
    assert!(r.contains("### Profiles") && r.contains("per unit of the feeder's nominal load"));
}

/// Paths in messages print without `a/../` (the run's own header line is checked in
/// `report.rs`).
#[test]
fn paths_print_without_parent_components() {
    let d = tempfile::tempdir().unwrap();
    let e = refused(
        gfems()
            .args([
                "run",
                "--actual-pv",
                "scenarios/../profiles/no_such.csv",
                "--out",
            ])
            .arg(d.path().join("o")),
    );
    assert!(
        e.contains("actual_pv profile profiles/no_such.csv does not exist"),
        "{e}"
    );
}

/// `--record-every-us 50` (every EMT step) is accepted: 50e-6 / 50e-6 rounds to 1.
#[test]
fn record_every_step_is_accepted() {
    let d = tempfile::tempdir().unwrap();
    let o = simulate(d.path())
        .args(["--record-every-us", "50"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(d.path().join("waveforms.csv")).unwrap();
    let t: Vec<f64> = csv
        .lines()
        .skip(1)
        .take(3)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!((t[1] - t[0] - 50e-6).abs() < 1e-9, "{t:?}");
    // The last line names the main output file.
    let last = String::from_utf8_lossy(&o.stdout)
        .lines()
        .last()
        .unwrap()
        .to_string();
    assert!(
        last.starts_with("wrote ") && last.contains("waveforms.svg"),
        "{last}"
    );
}

/// `gfems powerflow --voltages F`: the last line names the file.
#[test]
fn powerflow_last_line_names_its_file() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("v.csv");
    let o = gfems()
        .args([
            "powerflow",
            "scenarios/ieee123/run_fixedtaps.dss",
            "--voltages",
        ])
        .arg(&f)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        out.lines().last().unwrap(),
        format!("wrote {}", f.display())
    );
}

/// An empty profile names the file and says what a profile is.
#[test]
fn empty_csv_says_what_a_profile_is() {
    let d = tempfile::tempdir().unwrap();
    let empty = d.path().join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    let e = refused(
        gfems()
            .args(["run", "--actual-load"])
            .arg(&empty)
            .arg("--out")
            .arg(d.path().join("o")),
    );
    assert!(
        e.contains(&format!(
            "{}: the file is empty; a profile is a CSV file with a header line `time,<value>`",
            empty.display()
        )),
        "{e}"
    );
    assert!(!e.contains("header: )"), "{e}");
    assert!(!d.path().join("o").exists());
}

fn scenario_with(d: &Path, from: &str, to: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/default.toml"),
    )
    .unwrap();
    assert!(text.contains(from));
    let p = d.join("s.toml");
    std::fs::write(&p, text.replace(from, to)).unwrap();
    p
}

/// A window that ends before it starts is blamed on `ems.window_end`, not on a profile.
#[test]
fn backwards_window_is_blamed_on_the_key() {
    let d = tempfile::tempdir().unwrap();
    let s = scenario_with(d.path(), "window_end = \"19:00\"", "window_end = \"06:00\"");
    for cmd in ["run", "plan"] {
        let o = gfems()
            .args([cmd, "--scenario"])
            .arg(&s)
            .arg("--out")
            .arg(d.path().join(cmd))
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{cmd}");
        let e = stderr(&o);
        assert!(
            e.contains("`ems.window_end`: 06:00 is not after ems.window_start = 07:00"),
            "{cmd}: {e}"
        );
        assert!(!e.contains("load"), "{cmd}: {e}");
    }
    let o = gfems()
        .args(["run", "--window", "12:00-11:00"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--window 12:00-11:00: the end must be after the start"));
}

/// toml's caret snippet keeps its lines, so the caret sits under the column.
#[test]
fn toml_error_keeps_its_caret_snippet() {
    let d = tempfile::tempdir().unwrap();
    let s = scenario_with(d.path(), "[ems]", "[ems");
    let o = gfems()
        .args(["run", "--scenario"])
        .arg(&s)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    let lines: Vec<&str> = e.lines().collect();
    let src = lines
        .iter()
        .position(|l| l.ends_with("| [ems"))
        .unwrap_or_else(|| panic!("no source line in {e}"));
    let caret = lines[src + 1];
    // `NN | [ems` then `   |     ^`: the caret under the column after `[ems`.
    assert_eq!(caret.find('^'), Some(lines[src].len()), "{e}");
    assert!(e.contains("TOML parse error at line"), "{e}");
}

/// Every command's stdout ends quietly on a closed pipe (`gfems ... | head`), not only
/// `powerflow`'s (`powerflow.rs`): here `simulate`, whose report lines go through
/// the same writer as `run`'s and `plan`'s.
#[test]
fn simulate_into_a_closed_pipe_does_not_panic() {
    let d = tempfile::tempdir().unwrap();
    common::into_closed_pipe(&mut simulate(d.path()));
    assert!(d.path().join("waveforms.svg").is_file());
}
