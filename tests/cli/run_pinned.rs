//! The closed-loop figures README quotes ("The default day, measured"), pinned: the
//! default day with `--limit puf` and with an EMT window at every dispatch step. A change
//! that moves one of them must update README with the new figure.
//!
//! Tolerances: the runs are deterministic (same binary, same inputs: bit-identical
//! results, which `--resume` relies on), so what is allowed is README's own rounding
//! (kWh to the unit, VUF to 0.01 %, voltages to 1e-4 pu, frequency to 1 mHz, current to
//! 1e-3 pu) plus a margin for floating-point differences between machines; counts are
//! exact.

use std::path::Path;
use std::process::Command;

fn run(args: &[&str], out: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_gfems"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

struct Pin {
    served_kwh: f64,
    shed_kwh: f64,
    curtailed_kwh: f64,
    max_vuf_pct: f64,
    v_min_pu: f64,
    v_max_pu: f64,
    f_hz: (f64, f64),
    i_max_pu: f64,
    violations: [(&'static str, u64); 5],
    overload_episodes: u64,
}

fn check(s: &serde_json::Value, p: &Pin, what: &str) {
    let f = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("{what}: {k}"));
    let near = |k: &str, want: f64, tol: f64| {
        let got = f(k);
        assert!(
            (got - want).abs() <= tol,
            "{what}: {k} = {got}, README says {want} (+-{tol}): update README if the change is meant"
        );
    };
    near("served_kwh", p.served_kwh, 1.0);
    near("shed_kwh", p.shed_kwh, 1.0);
    near("curtailed_kwh", p.curtailed_kwh, 1.0);
    near("max_vuf_pct", p.max_vuf_pct, 0.006);
    near("v_min_pu", p.v_min_pu, 1e-4);
    near("v_max_pu", p.v_max_pu, 1e-4);
    near("f_min_hz", p.f_hz.0, 1e-3);
    near("f_max_hz", p.f_hz.1, 1e-3);
    near("i_max_pu", p.i_max_pu, 1e-3);
    for (k, n) in p.violations {
        assert_eq!(
            s["violations_by_kind"][k].as_u64(),
            Some(n),
            "{what}: {k} violations"
        );
    }
    assert_eq!(
        s["events_by_kind"]["overload"].as_u64(),
        Some(p.overload_episodes),
        "{what}"
    );
    assert_eq!(s["blackouts"].as_u64(), Some(0), "{what}");
    assert_eq!(s["ufls_trips"].as_u64(), Some(0), "{what}");
}

#[test]
fn the_default_day_with_the_puf_limit() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(&["--limit", "puf"], dir.path());
    check(
        &s,
        &Pin {
            served_kwh: 25_787.0,
            shed_kwh: 7_115.0,
            curtailed_kwh: 1_415.0,
            max_vuf_pct: 2.03,
            v_min_pu: 0.9519,
            v_max_pu: 1.0484,
            f_hz: (59.997, 60.004),
            i_max_pu: 1.185,
            violations: [
                ("vuf", 0),
                ("voltage", 0),
                ("loading", 0),
                ("soc", 0),
                ("frequency", 0),
            ],
            overload_episodes: 12,
        },
        "gfems run --limit puf",
    );
}

#[test]
fn the_default_day_with_emt_windows() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(&["--limit", "puf", "--emt-window-s", "0.5"], dir.path());
    check(
        &s,
        &Pin {
            served_kwh: 25_787.0,
            shed_kwh: 7_115.0,
            curtailed_kwh: 1_415.0,
            max_vuf_pct: 2.91,
            v_min_pu: 0.9121,
            v_max_pu: 1.0877,
            f_hz: (59.988, 60.015),
            i_max_pu: 1.185,
            violations: [
                ("vuf", 0),
                ("voltage", 15),
                ("loading", 0),
                ("soc", 0),
                ("frequency", 0),
            ],
            overload_episodes: 12,
        },
        "gfems run --limit puf --emt-window-s 0.5",
    );
    assert_eq!(s["emt_windows"].as_u64(), Some(144));
}
