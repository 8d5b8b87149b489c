//! End-to-end tests of output safety: the lock on the output folder, no `*.partial`
//! left on a failure, no empty folder after an early failure, `--out` that is a file,
//! another command's outputs, and non-printable bytes in messages. Every case fails
//! before any planning, so each test takes well under a second.

use std::path::{Path, PathBuf};

use crate::common;
use common::{gfems, refused, simulate, stderr};

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_second_writer_gets_a_clear_error_and_exit_2() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    std::fs::create_dir(&out).unwrap();
    // This process holds the folder's lock, as a running `gfems run` would.
    let lock = std::fs::File::open(&out).unwrap();
    lock.try_lock().unwrap();
    for cmd in [
        vec!["run", "--out"],
        vec!["plan", "--scenario", "scenarios/default.toml", "--out"],
    ] {
        let o = gfems().args(&cmd).arg(&out).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{cmd:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("another gfems is writing to this folder now"),
            "{}",
            stderr(&o)
        );
    }
    // Nothing was written into the locked folder.
    assert!(names(&out).is_empty(), "{:?}", names(&out));
    drop(lock);
    let o = simulate(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn an_output_file_blocked_by_a_folder_leaves_no_partial() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("sim");
    std::fs::create_dir_all(out.join("metrics.json")).unwrap();
    let o = simulate(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("metrics.json: a folder of that name is in the way"),
        "{e}"
    );
    let left = names(&out);
    assert!(!left.iter().any(|n| n.ends_with(".partial")), "{left:?}");
    // The file written before the failure is complete; the blocked one untouched.
    assert!(left.contains(&"waveforms.csv".to_string()), "{left:?}");
    assert!(out.join("metrics.json").is_dir());
}

#[test]
fn voltages_into_a_folder_is_refused_without_a_partial() {
    let d = tempfile::tempdir().unwrap();
    let target = d.path().join("v.csv");
    std::fs::create_dir(&target).unwrap();
    let o = gfems()
        .args([
            "powerflow",
            "scenarios/ieee123/run_fixedtaps.dss",
            "--voltages",
        ])
        .arg(&target)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("is a folder: give the path of the file to write"));
    assert_eq!(names(d.path()), vec!["v.csv".to_string()]);
}

#[test]
fn an_early_failure_leaves_no_empty_folder() {
    let d = tempfile::tempdir().unwrap();
    // Fails in the checks, after the folder is opened.
    let out = d.path().join("a/b");
    let o = gfems()
        .args(["run", "--resume", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no journal"), "{}", stderr(&o));
    assert!(!out.exists(), "{} was left behind", out.display());
    // Fails in the work, before the first output: a load name that is not on the plant.
    let out2 = d.path().join("trip");
    let o = simulate(&out2)
        .args(["--event", "trip", "--loads", "no_such_load"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(!out2.exists(), "{} was left behind", out2.display());
}

#[test]
fn out_that_is_a_file_is_named_as_such() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("report.html");
    std::fs::write(&f, "not a folder").unwrap();
    for cmd in [
        vec!["run"],
        vec!["simulate", "--scenario", "scenarios/default.toml"],
    ] {
        let e = refused(gfems().args(&cmd).arg("--out").arg(&f));
        assert!(e.contains("is a file, not a folder"), "{e}");
        assert!(!e.contains("os error"), "{e}");
    }
    assert_eq!(std::fs::read_to_string(&f).unwrap(), "not a folder");
}

#[test]
fn another_commands_outputs_need_force() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("o");
    let o = simulate(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let o = gfems().args(["run", "--out"]).arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o)
            .contains("holds the outputs of `gfems simulate`; give another --out, or add --force"),
        "{}",
        stderr(&o)
    );
    // The same command may write there again.
    assert!(simulate(&out).output().unwrap().status.success());
    // Each command has a folder of its own by default.
    for (cmd, default) in [
        ("run", "out/run"),
        ("plan", "out/plan"),
        ("simulate", "out/simulate"),
        ("curves", "out/curves"),
        ("table", "out/table"),
    ] {
        let o = gfems().args([cmd, "--help"]).output().unwrap();
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(
            help.contains(&format!("[default: {default}]")),
            "{cmd}: {help}"
        );
    }
}

#[test]
fn non_printable_bytes_are_escaped_in_messages() {
    let d = tempfile::tempdir().unwrap();
    let dss: PathBuf = d.path().join("binary.dss");
    std::fs::write(&dss, b"New Circuit.x\x00\x1b[31m basekv=(4.16\x07\n").unwrap();
    let o = gfems().arg("powerflow").arg(&dss).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let raw = &o.stderr;
    for b in [0u8, 0x1b, 0x07] {
        assert!(!raw.contains(&b), "byte {b:#04x} in {:?}", stderr(&o));
    }
    // A file name with control characters is quoted escaped.
    let name = d.path().join("bad\x1b[2J\x07.dss");
    let o = gfems().arg("powerflow").arg(&name).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(!o.stderr.contains(&0x1b) && !o.stderr.contains(&0x07));
    let e = stderr(&o);
    assert!(e.contains("bad\\x1b[2J\\x07.dss does not exist"), "{e}");
}
