//! Profiles: the real files in `profiles/`, and one tiny synthetic CSV per error outcome.

use ems::profile::{
    parse_profile, read_profile, ProfileError, ProfileKind, ProfileWarning, Window,
};
use std::path::{Path, PathBuf};

fn profiles_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles")
}

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const REAL: [(&str, ProfileKind); 7] = [
    ("load_ckt24_summer_peak_day.csv", ProfileKind::LoadPerUnit),
    ("load_ckt24_winter_peak_day.csv", ProfileKind::LoadPerUnit),
    ("load_opendss_1wk15min_day.csv", ProfileKind::LoadPerUnit),
    ("pv_opendss_1day_1s_solar2_1min.csv", ProfileKind::PvPerUnit),
    ("pv_opendss_1day_1s_solar2_1s.csv", ProfileKind::PvPerUnit),
    (
        "pv_tmy3_greensboro_clear_summer.csv",
        ProfileKind::PvPerUnit,
    ),
    (
        "pv_tmy3_greensboro_clear_winter.csv",
        ProfileKind::PvPerUnit,
    ),
];

#[test]
fn real_profiles_read_resample_and_preserve_energy() {
    for (name, kind) in REAL {
        let p = read_profile(&profiles_dir().join(name), kind).unwrap();
        assert!(p.warnings.is_empty(), "{name}: {:?}", p.warnings);
        let w = p.default_window();
        assert_eq!(w.duration_s(), 43200.0);
        let e = p.energy_h(0, &w).unwrap();
        for (dt, n) in [(60.0, 720), (300.0, 144), (900.0, 48), (3600.0, 12)] {
            let r = p.resample(&w, dt).unwrap();
            assert_eq!(r.len(), n, "{name} at {dt} s");
            assert_eq!(r.dropped_tail_s, 0.0);
            let er = r.energy_h(0);
            let rel = (er - e).abs() / e;
            assert!(
                rel < 1e-9,
                "{name} at {dt} s: {er} vs {e} pu-h (rel {rel:e})"
            );
            // Interval k covers [07:00 + k dt, 07:00 + (k+1) dt).
            assert_eq!(r.interval_start(0), w.start);
            assert_eq!(
                r.interval_start(n - 1) + chrono::TimeDelta::seconds(dt as i64),
                w.end
            );
        }
        println!("{name}: {} rows, {e:.4} pu-h over 07-19 h", p.t_s.len());
    }
}

#[test]
fn one_second_file_matches_its_one_minute_sibling_at_five_minutes() {
    let s = read_profile(
        &profiles_dir().join("pv_opendss_1day_1s_solar2_1s.csv"),
        ProfileKind::PvPerUnit,
    )
    .unwrap();
    let m = read_profile(
        &profiles_dir().join("pv_opendss_1day_1s_solar2_1min.csv"),
        ProfileKind::PvPerUnit,
    )
    .unwrap();
    assert_eq!(s.t_s.len(), 43201);
    let w = s.default_window();
    let rs = s.resample(&w, 300.0).unwrap();
    let rm = m.resample(&w, 300.0).unwrap();
    let mut worst = 0.0f64;
    let mut worst_k = 0;
    let mut sum_sq = 0.0;
    for k in 0..rs.len() {
        let d = (rs.single()[k] - rm.single()[k]).abs();
        sum_sq += d * d;
        if d > worst {
            worst = d;
            worst_k = k;
        }
    }
    let rms = (sum_sq / rs.len() as f64).sqrt();
    let de = (rs.energy_h(0) - rm.energy_h(0)).abs();
    println!(
        "5-min means, 1 s vs 1 min file: max |diff| {worst:.5} pu at interval {worst_k} ({}), rms {rms:.5} pu, energy diff {de:.5} pu-h",
        rs.interval_start(worst_k)
    );
    // The 1-minute file holds centred 60-s means of the 1-s data (the 60 samples in
    // [t - 30 s, t + 30 s), clipped at the ends, rounded to 1e-5). Rebuild those means from
    // the 1-s file and take their trapezoidal 5-minute average: it must equal the
    // resampled 1-minute file to the rounding, so the whole 1 s / 1 min difference is the
    // sampling (the 60-s smoothing across each interval edge), not the resampler.
    let v = &s.values[0];
    let m_rebuilt: Vec<f64> = (0..721usize)
        .map(|j| {
            let lo = (60 * j).saturating_sub(30);
            let hi = (60 * j + 30).min(v.len());
            v[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect();
    let mut worst_rebuilt = 0.0f64;
    for k in 0..rs.len() {
        let m = &m_rebuilt[5 * k..=5 * k + 5];
        let trap = (0.5 * m[0] + m[1] + m[2] + m[3] + m[4] + 0.5 * m[5]) / 5.0;
        worst_rebuilt = worst_rebuilt.max((trap - rm.single()[k]).abs());
    }
    println!("5-min means of the rebuilt 60-s means vs the 1-min file: max |diff| {worst_rebuilt:.2e} pu");
    assert!(worst_rebuilt < 1e-5, "{worst_rebuilt}");
    // The sampling difference itself: bounded by 1/20 of the jumps of the 30-s means
    // across the two interval edges (0.6 pu at most in this file).
    assert!(worst < 0.03, "max diff {worst}");
    assert!(rms < 0.01, "rms diff {rms}");
    assert!(de < 1e-3, "energy diff {de} pu-h");
}

#[test]
fn offsets_and_z_are_accepted_and_windows_use_the_local_clock() {
    let text = "time,value\n2019-06-21T07:00:00-05:00,0\n2019-06-21T13:00:00-05:00,1\n2019-06-21T19:00:00-05:00,0\n";
    let p = parse_profile(text, Path::new("o.csv"), ProfileKind::PvPerUnit).unwrap();
    assert_eq!(p.default_window().start.to_string(), "2019-06-21 07:00:00");
    let r = p.resample(&p.default_window(), 300.0).unwrap();
    assert_eq!(r.len(), 144);
    assert!((r.energy_h(0) - 6.0).abs() < 1e-12);
    // Same instants written in UTC.
    let z = "time,value\n2019-06-21T12:00:00Z,0\n2019-06-21T18:00:00Z,1\n2019-06-22T00:00:00Z,0\n";
    let pz = parse_profile(z, Path::new("z.csv"), ProfileKind::PvPerUnit).unwrap();
    assert_eq!(pz.default_window().start.to_string(), "2019-06-21 07:00:00");
    let rz = pz
        .resample(
            &Window::new(pz.times[0], pz.times[0] + chrono::TimeDelta::hours(12)),
            300.0,
        )
        .unwrap();
    for k in 0..144 {
        assert!((rz.single()[k] - r.single()[k]).abs() < 1e-12);
    }
}

#[test]
fn non_dividing_interval_drops_the_tail() {
    let text = "time,value\n2019-06-21T07:00:00,1\n2019-06-21T19:00:00,1\n";
    let p = parse_profile(text, Path::new("c.csv"), ProfileKind::LoadPerUnit).unwrap();
    let r = p.resample(&p.default_window(), 7.0 * 60.0).unwrap();
    assert_eq!(r.len(), 102);
    assert!((r.dropped_tail_s - 360.0).abs() < 1e-9);
    assert!(r.single().iter().all(|v| (v - 1.0).abs() < 1e-12));
}

#[test]
fn phase_and_group_kinds_check_their_columns() {
    let ok = "time,p_a_kw,p_b_kw,p_c_kw,q_a_kvar,q_b_kvar,q_c_kvar\n2019-01-01T07:00:00,1,2,3,-1,0,1\n2019-01-01T19:00:00,1,2,3,-1,0,1\n";
    let p = parse_profile(ok, Path::new("ph.csv"), ProfileKind::PhaseKw).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    assert_eq!(r.series("q_a_kvar").unwrap()[3], -1.0);
    let partial_q = "time,p_a_kw,p_b_kw,p_c_kw,q_a_kvar\n2019-01-01T07:00:00,1,2,3,1\n2019-01-01T19:00:00,1,2,3,1\n";
    match parse_profile(partial_q, Path::new("ph.csv"), ProfileKind::PhaseKw) {
        Err(ProfileError::MissingColumn { column, .. }) => assert_eq!(column, "q_b_kvar"),
        other => panic!("{other:?}"),
    }
    let groups = "time,sw4_a_kw,sw4_a_kvar,head_b_kw\n2019-01-01T07:00:00,1,2,3\n2019-01-01T19:00:00,1,2,3\n";
    parse_profile(groups, Path::new("g.csv"), ProfileKind::GroupKw).unwrap();
    let orphan = "time,sw4_a_kvar\n2019-01-01T07:00:00,1\n2019-01-01T19:00:00,1\n";
    match parse_profile(orphan, Path::new("g.csv"), ProfileKind::GroupKw) {
        Err(ProfileError::MissingColumn { column, .. }) => assert_eq!(column, "sw4_a_kw"),
        other => panic!("{other:?}"),
    }
}

/// Every error outcome, each from a tiny file on disk, with file, line and column checked.
#[test]
fn each_error_names_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let h = "time,value\n";
    let ok1 = "2019-06-21T07:00:00,0.1\n";
    let ok2 = "2019-06-21T07:01:00,0.2\n";
    let cases: Vec<(&str, String, ProfileKind)> = vec![
        (
            "nan.csv",
            format!("{h}{ok1}2019-06-21T07:01:00,NaN\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "inf.csv",
            format!("{h}{ok1}2019-06-21T07:01:00,inf\n"),
            ProfileKind::LoadPerUnit,
        ),
        (
            "empty.csv",
            format!("{h}{ok1}2019-06-21T07:01:00,\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "text.csv",
            format!("{h}{ok1}2019-06-21T07:01:00,abc\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "neg.csv",
            format!("{h}{ok1}{ok2}2019-06-21T07:02:00,-0.01\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "dup.csv",
            format!("{h}{ok1}{ok2}2019-06-21T07:01:00,0.3\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "back.csv",
            format!("{h}{ok1}{ok2}2019-06-21T07:00:30,0.3\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "badtime.csv",
            format!("{h}{ok1}21/06/2019 07:01,0.3\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "mixed.csv",
            format!("{h}{ok1}2019-06-21T07:01:00Z,0.3\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "fields.csv",
            format!("{h}{ok1}2019-06-21T07:01:00,0.3,9\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "notime.csv",
            "t,value\n2019-06-21T07:00:00,1\n".to_string(),
            ProfileKind::PvPerUnit,
        ),
        (
            "twovals.csv",
            format!("time,a,b\n{}", "2019-06-21T07:00:00,1,2\n"),
            ProfileKind::PvPerUnit,
        ),
        (
            "novals.csv",
            "time\n2019-06-21T07:00:00\n".to_string(),
            ProfileKind::LoadPerUnit,
        ),
        (
            "dupcol.csv",
            "time,value,value\n2019-06-21T07:00:00,1,2\n".to_string(),
            ProfileKind::GroupKw,
        ),
        ("onerow.csv", format!("{h}{ok1}"), ProfileKind::PvPerUnit),
        (
            "phase.csv",
            "time,p_a_kw,p_b_kw\n2019-06-21T07:00:00,1,2\n".to_string(),
            ProfileKind::PhaseKw,
        ),
        (
            "extra.csv",
            "time,p_a_kw,p_b_kw,p_c_kw,x\n2019-06-21T07:00:00,1,2,3,4\n".to_string(),
            ProfileKind::PhaseKw,
        ),
    ];
    for (name, text, kind) in cases {
        let path = write(&dir, name, &text);
        let err = read_profile(&path, kind).expect_err(name);
        let msg = err.to_string();
        assert!(msg.contains(name), "{name}: message `{msg}` lacks the file");
        match (name, &err) {
            (
                "nan.csv",
                ProfileError::NonFinite {
                    line: 3, column, ..
                },
            )
            | (
                "inf.csv",
                ProfileError::NonFinite {
                    line: 3, column, ..
                },
            )
            | (
                "empty.csv",
                ProfileError::EmptyValue {
                    line: 3, column, ..
                },
            )
            | (
                "text.csv",
                ProfileError::NotANumber {
                    line: 3, column, ..
                },
            )
            | (
                "neg.csv",
                ProfileError::Negative {
                    line: 4, column, ..
                },
            ) => {
                assert_eq!(column, "value");
            }
            (
                "dup.csv",
                ProfileError::DuplicateTime {
                    line: 4,
                    column,
                    previous_line: 3,
                    ..
                },
            )
            | (
                "back.csv",
                ProfileError::NotIncreasing {
                    line: 4,
                    column,
                    previous_line: 3,
                    ..
                },
            )
            | (
                "badtime.csv",
                ProfileError::BadTime {
                    line: 3, column, ..
                },
            )
            | (
                "mixed.csv",
                ProfileError::MixedOffsets {
                    line: 3, column, ..
                },
            ) => {
                assert_eq!(column, "time");
            }
            ("fields.csv", ProfileError::Csv { line: 3, .. })
            | ("notime.csv", ProfileError::NoTimeColumn { .. })
            | ("twovals.csv", ProfileError::UnexpectedColumn { .. })
            | ("novals.csv", ProfileError::MissingColumn { .. })
            | ("dupcol.csv", ProfileError::DuplicateColumn { .. })
            | ("onerow.csv", ProfileError::TooFewRows { rows: 1, .. })
            | ("phase.csv", ProfileError::MissingColumn { .. })
            | ("extra.csv", ProfileError::UnexpectedColumn { .. }) => {}
            _ => panic!("{name}: unexpected {err:?}"),
        }
        println!("{msg}");
    }
    // A missing file.
    let missing = dir.path().join("absent.csv");
    assert!(matches!(
        read_profile(&missing, ProfileKind::PvPerUnit),
        Err(ProfileError::Io { .. })
    ));
    // Negative values are fine where they mean net load (kW per phase).
    let neg = write(
        &dir,
        "netload.csv",
        "time,p_a_kw,p_b_kw,p_c_kw\n2019-06-21T07:00:00,-1,2,3\n2019-06-21T19:00:00,1,2,3\n",
    );
    read_profile(&neg, ProfileKind::PhaseKw).unwrap();
}

#[test]
fn window_errors() {
    let dir = tempfile::tempdir().unwrap();
    let short = write(
        &dir,
        "short.csv",
        "time,value\n2019-06-21T07:00:00,1\n2019-06-21T18:59:00,1\n",
    );
    let p = read_profile(&short, ProfileKind::LoadPerUnit).unwrap();
    let e = p.resample(&p.default_window(), 300.0).unwrap_err();
    assert!(matches!(e, ProfileError::WindowNotCovered { .. }), "{e}");
    assert!(e.to_string().contains("short.csv"));
    let w = Window::new(p.times[0], p.times[0]);
    assert!(matches!(
        p.resample(&w, 60.0),
        Err(ProfileError::EmptyWindow { .. })
    ));
    let w = Window::new(p.times[0], p.times[1]);
    for dt in [0.0, -60.0, f64::NAN, 1e9] {
        assert!(matches!(
            p.resample(&w, dt),
            Err(ProfileError::BadInterval { .. })
        ));
    }
}

#[test]
fn gaps_are_warnings_with_their_times() {
    let dir = tempfile::tempdir().unwrap();
    let text = "time,value\n2019-06-21T07:00:00,1\n2019-06-21T07:01:00,1\n2019-06-21T07:02:00,1\n2019-06-21T07:10:00,3\n2019-06-21T07:11:00,3\n";
    let path = write(&dir, "gap.csv", text);
    let p = read_profile(&path, ProfileKind::LoadPerUnit).unwrap();
    assert_eq!(p.warnings.len(), 1);
    match &p.warnings[0] {
        ProfileWarning::Gap {
            line,
            after,
            before,
            step_s,
            median_step_s,
            ..
        } => {
            assert_eq!(*line, 5);
            assert_eq!(after, "2019-06-21T07:02:00");
            assert_eq!(before, "2019-06-21T07:10:00");
            assert_eq!(*step_s, 480.0);
            assert_eq!(*median_step_s, 60.0);
        }
    }
    println!("{}", p.warnings[0]);
    // Linear across the gap: the mean over 07:02-07:10 is 2.
    let w = Window::new(p.times[2], p.times[3]);
    let r = p.resample(&w, 480.0).unwrap();
    assert!((r.single()[0] - 2.0).abs() < 1e-12);
}
