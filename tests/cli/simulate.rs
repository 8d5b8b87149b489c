//! End-to-end test of `gfems simulate --event load-step` (the paper's Fig. 4 test), short
//! run on the lumped PCC network with both inner-loop schemes, and the argument checks.

use std::path::Path;

use crate::common::{gfems, scenario};

/// `gfems simulate` on the Y-Yg + GT scenario writing to `out`, with `args`.
fn simulate(out: &Path, args: &[&str]) -> std::process::Output {
    gfems()
        .arg("simulate")
        .args(args)
        .arg("--scenario")
        .arg(scenario("ieee123-yyg-gt.toml"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn simulate_load_step_writes_waveforms_metrics_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let o = simulate(
        dir.path(),
        &[
            "--event",
            "load-step",
            "--control",
            "both",
            "--network",
            "pcc",
            "--duration",
            "0.5",
            "--step-at",
            "0.25",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(dir.path().join("waveforms.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "control");
    for col in [
        "t_s",
        "va_v",
        "ia_a",
        "va_rms_pu",
        "v1_pu",
        "v2_pu",
        "v0_pu",
        "vuf_pct",
    ] {
        assert!(header.contains(&col), "missing column {col}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    for scheme in ["srf", "rrf"] {
        let n = rows.iter().filter(|r| r[0] == scheme).count();
        // 0.5 s at 500 us, less the first cycle the sliding meter needs.
        assert!((960..=1000).contains(&n), "{scheme}: {n} rows");
    }
    for r in &rows {
        assert_eq!(r.len(), header.len());
        assert!(r[1..].iter().all(|x| x.parse::<f64>().unwrap().is_finite()));
    }
    let v1 = header.iter().position(|&c| c == "v1_pu").unwrap();
    let last: f64 = rows.last().unwrap()[v1].parse().unwrap();
    assert!((last - 1.0).abs() < 0.02, "V1 at the end {last} pu");

    let json = std::fs::read_to_string(dir.path().join("metrics.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["event"], "load-step");
    assert_eq!(v["network"], "pcc");
    for scheme in ["srf", "rrf"] {
        let m = &v[scheme];
        for key in [
            "v2_overshoot_pct",
            "v2_settling_ms",
            "vpcc_rms_max_pu",
            "vpcc_settling_ms",
            "wall_s",
            "realtime_factor",
        ] {
            let x = m[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{scheme}.{key}: {}", m[key]));
            assert!(x.is_finite() && x >= 0.0, "{scheme}.{key} = {x}");
        }
        assert_eq!(m["steps"].as_u64().unwrap(), 10_000);
        let f = |key: &str| m[key].as_f64().unwrap();
        // Before and after the step the EMT's sequence voltages are the phasor solutions'.
        // Measured: V2 within 5e-6 pu and V0 within 1.2e-5 pu (the trapezoid's 3e-5 of
        // V0 = 0.025 pu, plus the sliding meter's), V1 within 4e-4 pu 0.25 s after the
        // step (the secondary voltage control's e^{-t / 2 s}, `plant/tests/integration/emt_bess.rs`),
        // VUF within 0.003 pp. Bounds: 2e-5, 5e-5, 6e-4 pu, 0.006 pp.
        for (state, ph) in [
            ("initial_v1_v2_v0_pu_vuf_pct", &v["phasor_before"]),
            ("final_v1_v2_v0_pu_vuf_pct", &v["phasor_after"]),
        ] {
            let got: Vec<f64> = m[state]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let want = ["v1_pu", "v2_pu", "v0_pu", "vuf_pct"].map(|k| ph[k].as_f64().unwrap());
            let bound = [6e-4, 2e-5, 5e-5, 6e-3];
            for k in 0..4 {
                assert!(
                    (got[k] - want[k]).abs() < bound[k],
                    "{scheme} {state}[{k}]: {} vs the phasor {}",
                    got[k],
                    want[k]
                );
            }
        }
        assert!((f("v2_initial_pu") - v["phasor_before"]["v2_pu"].as_f64().unwrap()).abs() < 2e-5);
        assert!((f("v2_final_pu") - v["phasor_after"]["v2_pu"].as_f64().unwrap()).abs() < 2e-5);
        // The overshoot is the peak's excess over the final V2, in %.
        let over = 100.0 * (f("v2_peak_pu") - f("v2_final_pu")) / f("v2_final_pu");
        assert!((f("v2_overshoot_pct") - over).abs() < 1e-9 * over, "{over}");
        // A step registers in a one-cycle sliding meter over a full cycle (16.7 ms), so
        // nothing settles sooner; the run leaves 250 ms after the step.
        for key in ["v2_settling_ms", "vpcc_settling_ms"] {
            assert!(
                f(key) > 1e3 / 60.0 && f(key) < 250.0,
                "{scheme}.{key} = {}",
                f(key)
            );
        }
        // The PCC voltage passes both steady states' (V1 0.9994 and 0.9998 pu).
        assert!(f("vpcc_rms_max_pu") > 0.9998 && f("vpcc_rms_min_pu") < 0.9994);
    }
    // README's Fig. 4 table, rows `pcc` (the same figures with the step at 0.25 s of a
    // 0.5 s run as at 1 s of 2 s: the plant starts in steady state), at README's rounding:
    // overshoot to 0.5 %, settling times to the 0.5 ms recording step, PCC RMS to 5e-4 pu.
    assert_fig4_rows(
        &v,
        [
            ("srf", 273.0, 87.0, 1.066, 32.5),
            ("rrf", 350.0, 87.0, 1.068, 39.0),
        ],
    );
    // Both schemes' V2 settling is set by the integral action they share by construction
    // (ki = kr / 2): equal to the 500 us recording step (README; measured 87.0 ms both).
    let settle = |s: &str| v[s]["v2_settling_ms"].as_f64().unwrap();
    assert!(
        (settle("srf") - settle("rrf")).abs() <= 0.5 + 1e-9,
        "{} vs {}",
        settle("srf"),
        settle("rrf")
    );
    let svg = std::fs::read_to_string(dir.path().join("waveforms.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("alpha-beta PR") && svg.contains("dual dq PI"));
    assert_eq!(svg.matches("<polyline").count(), 2 * (3 + 2));
}

#[test]
fn simulate_checks_its_arguments_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str]| simulate(dir.path(), extra);
    let o = run(&["--duration", "0.5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--duration"));
    let o = run(&["--notch-q", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["--record-every-us", "75"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["--control", "pi"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

/// `--event trip`: the breaker of one PCC load opens; the EMT settles on the phasor
/// solution without that load (a different operating point: the check is not vacuous).
#[test]
fn simulate_trip_settles_on_the_power_flow_without_the_tripped_load() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .args([
            "simulate",
            "--event",
            "trip",
            "--loads",
            "pcc_b",
            "--control",
            "srf",
        ])
        .args(["--network", "pcc", "--duration", "0.6", "--step-at", "0.25"])
        .arg("--scenario")
        .arg(scenario("ieee123-yyg-gt.toml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = std::fs::read_to_string(dir.path().join("metrics.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["event"], "trip");
    assert_eq!(v["opened_loads"][0], "pcc_b");
    let (before, after) = (&v["phasor_before"], &v["phasor_after"]);
    let f = |x: &serde_json::Value, k: &str| x[k].as_f64().unwrap();
    assert!(
        (f(before, "v0_pu") - f(after, "v0_pu")).abs() > 5e-3,
        "the trip moves V0: {before} -> {after}"
    );
    let fin = final_state(&v, "srf");
    // Measured: 4e-7 pu, 2.4e-6 pu and 4e-4 points from the phasor solution; the bounds
    // (2e-5 pu, 0.01 points) are a tenth of the V2 and V0 the trip moves through.
    assert!(
        (fin[1] - f(after, "v2_pu")).abs() < 2e-5,
        "V2 {fin:?} vs {after}"
    );
    assert!(
        (fin[2] - f(after, "v0_pu")).abs() < 2e-5,
        "V0 {fin:?} vs {after}"
    );
    assert!(
        (fin[3] - f(after, "vuf_pct")).abs() < 0.01,
        "VUF {fin:?} vs {after}"
    );
}

#[test]
fn simulate_trip_checks_its_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let run = |extra: &[&str]| simulate(&out, extra);
    let o = run(&["--event", "trip"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--loads"));
    let o = run(&["--event", "load-step", "--pv"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&[
        "--event",
        "trip",
        "--loads",
        "nonesuch",
        "--duration",
        "0.3",
        "--step-at",
        "0.2",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nonesuch"));
}

/// `gfems bench emt`: one JSON object with a positive rate and real-time factor per
/// network and scheme (the factor is the rate times the 50 us step); bad arguments are
/// refused with exit code 2.
#[test]
fn bench_emt_reports_steps_per_second_and_realtime_factor() {
    let o = gfems()
        .args(["bench", "emt", "--network", "pcc", "--control", "both"])
        .args(["--simulated-s", "0.005", "--repeats", "2", "--json"])
        .arg("--scenario")
        .arg(scenario("ieee123-yyg-gt.toml"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["results"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for r in rows {
        let rate = r["steps_per_s"].as_f64().unwrap();
        let rt = r["realtime_factor"].as_f64().unwrap();
        assert!(rate > 0.0 && (rt - rate * 50e-6).abs() < 1e-9 * rate, "{r}");
        assert_eq!(r["nodes"], 12);
    }
    let o = gfems()
        .args(["bench", "emt", "--repeats", "0"])
        .arg("--scenario")
        .arg(scenario("ieee123-yyg-gt.toml"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// Phase-a PCC voltage of `waveforms.csv` over `[t0, t1)`: the residual after the
/// least-squares 60 Hz fit (RMS, relative to the waveform's RMS) and the frequency of
/// the residual's largest DFT component between 200 and 1500 Hz (5 Hz steps).
fn residual_and_peak(csv: &str, t0: f64, t1: f64) -> (f64, f64) {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let it = header.iter().position(|&c| c == "t_s").unwrap();
    let iv = header.iter().position(|&c| c == "va_v").unwrap();
    let (t, v): (Vec<f64>, Vec<f64>) = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .map(|r| (r[it].parse::<f64>().unwrap(), r[iv].parse::<f64>().unwrap()))
        .filter(|(t, _)| *t >= t0 && *t < t1)
        .unzip();
    let w = 2.0 * std::f64::consts::PI * 60.0;
    // Normal equations of v ~ a cos + b sin + c.
    let basis = |t: f64| [(w * t).cos(), (w * t).sin(), 1.0];
    let mut m = [[0.0; 4]; 3];
    for (&ti, &vi) in t.iter().zip(&v) {
        let b = basis(ti);
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += b[r] * b[c];
            }
            m[r][3] += b[r] * vi;
        }
    }
    for p in 0..3 {
        for r in 0..3 {
            if r != p {
                let f = m[r][p] / m[p][p];
                let pivot = m[p];
                for (x, y) in m[r].iter_mut().zip(pivot) {
                    *x -= f * y;
                }
            }
        }
    }
    let x = [m[0][3] / m[0][0], m[1][3] / m[1][1], m[2][3] / m[2][2]];
    let res: Vec<f64> = t
        .iter()
        .zip(&v)
        .map(|(&ti, &vi)| {
            let b = basis(ti);
            vi - (x[0] * b[0] + x[1] * b[1] + x[2] * b[2])
        })
        .collect();
    let rms = |s: &[f64]| (s.iter().map(|x| x * x).sum::<f64>() / s.len() as f64).sqrt();
    let (mut best, mut f_best) = (0.0, 0.0);
    for k in 40..=300 {
        let f = 5.0 * k as f64;
        let (mut re, mut im) = (0.0, 0.0);
        for (&ti, &r) in t.iter().zip(&res) {
            re += r * (2.0 * std::f64::consts::PI * f * ti).cos();
            im += r * (2.0 * std::f64::consts::PI * f * ti).sin();
        }
        if re * re + im * im > best {
            best = re * re + im * im;
            f_best = f;
        }
    }
    (rms(&res) / rms(&v), f_best)
}

/// `bess.control.computation_delay` (`scenarios/ieee123-yyg-gt-delay.toml`): with one
/// sample of computational delay the paper's alpha-beta gains leave a sustained
/// oscillation near 550 Hz on IEEE 123 (README, measured 555 Hz and a residual of 34 %
/// of the waveform's RMS 0.1-0.3 s into the run, growing); without it the same window
/// is a clean 60 Hz wave (residual measured below 0.005 %: the phasor initialisation's
/// steady state; bound 5e-5, 7x the measured 7e-6).
#[test]
fn computational_delay_leaves_the_550_hz_oscillation_on_ieee123() {
    let mut got = Vec::new();
    for (name, delay) in [
        ("ieee123-yyg-gt-delay.toml", true),
        ("ieee123-yyg-gt.toml", false),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let o = gfems()
            .arg("simulate")
            .arg("--scenario")
            .arg(scenario(name))
            .args([
                "--control",
                "srf",
                "--network",
                "feeder",
                "--duration",
                "0.35",
            ])
            .args(["--step-at", "0.3", "--record-every-us", "50", "--out"])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json = std::fs::read_to_string(dir.path().join("metrics.json")).unwrap();
        let m: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(m["computation_delay"], delay, "{name}");
        let csv = std::fs::read_to_string(dir.path().join("waveforms.csv")).unwrap();
        let (res, f) = residual_and_peak(&csv, 0.1, 0.3);
        println!(
            "{name}: residual {:.4} % of the RMS, largest at {f} Hz",
            100.0 * res
        );
        got.push((delay, res, f));
    }
    let (_, res_d, f_d) = got[0];
    assert!(res_d > 0.10, "{res_d}");
    assert!((500.0..=600.0).contains(&f_d), "{f_d} Hz");
    let (_, res_n, _) = got[1];
    assert!(res_n < 5e-5, "{res_n}");
}

/// README's Fig. 4 table, rows `feeder` (IEEE 123, Y-Yg + GT), at README's rounding: the
/// overshoot to 0.5 %, settling times to the 0.5 ms recording step, PCC RMS to 5e-4 pu.
#[test]
fn simulate_load_step_on_the_feeder_gives_readmes_fig4_rows() {
    let v = metrics_of(&["--control", "both", "--network", "feeder"]);
    assert_eq!(v["network"], "feeder");
    assert_fig4_rows(
        &v,
        [
            ("srf", 315.0, 86.0, 1.074, 26.5),
            ("rrf", 343.0, 77.5, 1.084, 43.5),
        ],
    );
}

/// README's Fig. 4 rows (scheme, V2 overshoot %, V2 settling ms, PCC RMS max pu, PCC
/// settling ms) against `metrics.json`, at README's rounding: the overshoot to 0.5 %, the
/// settling times to the 0.5 ms recording step, the PCC RMS to 5e-4 pu.
fn assert_fig4_rows(v: &serde_json::Value, rows: [(&str, f64, f64, f64, f64); 2]) {
    for (scheme, over, v2_ms, vmax, v_ms) in rows {
        let m = &v[scheme];
        let f = |key: &str| m[key].as_f64().unwrap();
        assert!((f("v2_overshoot_pct") - over).abs() <= 0.5, "{scheme}: {m}");
        assert!(
            (f("v2_settling_ms") - v2_ms).abs() <= 0.5 + 1e-9,
            "{scheme}: {m}"
        );
        assert!((f("vpcc_rms_max_pu") - vmax).abs() <= 5e-4, "{scheme}: {m}");
        assert!(
            (f("vpcc_settling_ms") - v_ms).abs() <= 0.5 + 1e-9,
            "{scheme}: {m}"
        );
    }
}

/// README's notch-Q dependence of the dq scheme's V2 settling (Q = 0.707 is in the Fig. 4
/// rows), to README's whole milliseconds (0.5 ms recording step).
#[test]
fn dq_settling_follows_the_notch_q_as_readme_says() {
    for (network, rows) in [
        (
            "feeder",
            [(0.5, 129.0), (1.0, 107.0), (2.0, 131.0), (5.0, 114.0)],
        ),
        (
            "pcc",
            [(0.5, 110.0), (1.0, 88.0), (2.0, 83.0), (5.0, 100.0)],
        ),
    ] {
        for (q, ms) in rows {
            let q_arg = q.to_string();
            let v = metrics_of(&[
                "--control",
                "rrf",
                "--network",
                network,
                "--notch-q",
                &q_arg,
            ]);
            let got = v["rrf"]["v2_settling_ms"].as_f64().unwrap();
            assert!(
                (got - ms).abs() <= 0.5 + 1e-9,
                "{network} Q = {q}: {got} ms"
            );
        }
    }
}

/// `metrics.json` of `gfems simulate` on Y-Yg + GT with `args`, the step at 0.25 s of a
/// 0.5 s run.
fn metrics_of(args: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let mut all = args.to_vec();
    all.extend(["--duration", "0.5", "--step-at", "0.25"]);
    let o = simulate(dir.path(), &all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = std::fs::read_to_string(dir.path().join("metrics.json")).unwrap();
    serde_json::from_str(&json).unwrap()
}

/// README's trip figures (alpha-beta scheme, the step at 1 s of 2 s): tripping `pcc_b` on
/// the lumped plant settles at V2 0.002236 pu, V0 0.010723 pu, VUF 1.0958 % against the
/// power flow's 0.002235, 0.010721 and 1.0955; tripping `s48,s49a` on IEEE 123 at VUF
/// 2.1235 % against 2.1233 %. Each to README's last digit.
#[test]
fn trips_settle_where_readme_says() {
    let run = |args: &[&str]| {
        let dir = tempfile::tempdir().unwrap();
        let mut all = vec!["--event", "trip", "--control", "srf"];
        all.extend_from_slice(args);
        let o = simulate(dir.path(), &all);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json = std::fs::read_to_string(dir.path().join("metrics.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        let fin = final_state(&v, "srf");
        let ph =
            ["v1_pu", "v2_pu", "v0_pu", "vuf_pct"].map(|k| v["phasor_after"][k].as_f64().unwrap());
        (fin, ph)
    };
    let close = |x: f64, want: f64, half_digit: f64, what: &str| {
        assert!(
            (x - want).abs() <= half_digit * (1.0 + 1e-9),
            "{what}: {x} vs README {want}"
        );
    };
    let (fin, ph) = run(&["--loads", "pcc_b", "--network", "pcc"]);
    close(fin[1], 0.002236, 5e-7, "EMT V2");
    close(ph[1], 0.002235, 5e-7, "phasor V2");
    close(fin[2], 0.010723, 5e-7, "EMT V0");
    close(ph[2], 0.010721, 5e-7, "phasor V0");
    close(fin[3], 1.0958, 5e-5, "EMT VUF");
    close(ph[3], 1.0955, 5e-5, "phasor VUF");
    let (fin, ph) = run(&["--loads", "s48,s49a", "--network", "feeder"]);
    close(fin[3], 2.1235, 5e-5, "feeder EMT VUF");
    close(ph[3], 2.1233, 5e-5, "feeder phasor VUF");
}

/// `final_v1_v2_v0_pu_vuf_pct` of `scheme` in `metrics.json`.
fn final_state(v: &serde_json::Value, scheme: &str) -> Vec<f64> {
    v[scheme]["final_v1_v2_v0_pu_vuf_pct"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}
