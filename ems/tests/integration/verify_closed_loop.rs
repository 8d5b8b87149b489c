//! The closed loop on a short window of the default scenario (IEEE 123, Y-Yg + GT): a
//! feasible plan runs without violations and the SOC integrated from the plant follows the
//! plan; an unachievable VUF limit is flagged with its time and kind and tightens the
//! next plans; a day continued from a saved state equals the uninterrupted day; an
//! optimistic PV forecast is met by earlier, smaller shedding instead of an empty battery.

use ems::day_ahead;
use ems::scenario::{LimitModel, Scenario};
use ems::verify::{ClosedLoop, IntervalRecord, PhasorOnly, ViolationKind};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The default scenario with the `key = value` lines of `extra` set in its `[ems]`
/// section (the file ends inside it; a key given there is replaced).
fn scenario(extra: &str) -> Scenario {
    let path = repo().join("scenarios/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let keys: Vec<&str> = extra
        .lines()
        .filter_map(|l| l.split('=').next())
        .map(str::trim)
        .collect();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            let k = l.split('=').next().unwrap_or("").trim();
            !(l.contains('=') && keys.contains(&k))
        })
        .collect();
    Scenario::from_toml_str(&format!("{}\n{extra}\n", kept.join("\n")), &path).unwrap()
}

const CLEAR_PV: &str = "profiles/pv_tmy3_greensboro_clear_summer.csv";
const LOAD: &str = "profiles/load_ckt24_summer_peak_day.csv";

fn closed_loop(s: &Scenario, limit: LimitModel, actual_pv: &str) -> ClosedLoop {
    let load = repo().join(LOAD);
    let da = day_ahead::plan(s, &load, &repo().join(CLEAR_PV), Some(limit)).unwrap();
    ClosedLoop::new(s, da, &load, &repo().join(actual_pv), Box::new(PhasorOnly)).unwrap()
}

fn run_all(cl: &mut ClosedLoop) -> Vec<IntervalRecord> {
    let mut out = Vec::new();
    while cl.next_interval() < cl.intervals() {
        out.push(cl.run_interval().unwrap());
    }
    out
}

/// 07:00-08:00, forecast = actual, the battery kept above 40 %: nothing near a limit.
const FEASIBLE: &str =
    "window_start = \"07:00\"\nwindow_end = \"08:00\"\nterminal_soc_pct = 40.0\n";

#[test]
fn feasible_plan_runs_without_violations_and_the_plant_soc_follows_the_plan() {
    for limit in [LimitModel::Puf, LimitModel::Sequence] {
        let s = scenario(FEASIBLE);
        let mut cl = closed_loop(&s, limit, CLEAR_PV);
        assert_eq!(cl.intervals(), 12);
        let recs = run_all(&mut cl);
        let v: Vec<_> = recs.iter().flat_map(|r| &r.violations).collect();
        assert!(v.is_empty(), "{limit:?}: {v:#?}");
        assert_eq!(recs.iter().map(|r| r.steps.len()).sum::<usize>(), 60);
        // SOC integrated from the plant's BESS power against the real-time plan's SOC
        // at each interval's end: within 0.03 % of capacity (1.2 kWh; measured: up to
        // 0.023 %, with the regulators' taps carried from step to step) — the plan sees
        // the interval mean, the plant the 1-minute steps.
        for r in &recs {
            let plant = 100.0 * r.measured.soc_kwh / s.bess.energy_kwh;
            let err = (plant - r.dispatch.plan_soc_end_pct).abs();
            assert!(
                err < 0.03,
                "{limit:?} {}: plant {plant} vs plan {}",
                r.time,
                r.dispatch.plan_soc_end_pct
            );
        }
        // ... and against the day-ahead plan (forecast = actual here): within 0.5 %.
        let da = cl.operator().real_time().day_ahead();
        for (t, r) in recs.iter().enumerate() {
            let plant = 100.0 * r.measured.soc_kwh / s.bess.energy_kwh;
            let err = (plant - da.plan.soc_pct[t + 1]).abs();
            assert!(
                err < 0.5,
                "{limit:?} {}: plant {plant} vs day-ahead {}",
                r.time,
                da.plan.soc_pct[t + 1]
            );
        }
        // The measured BESS power is what the scheduler's model predicted, within 1 % of
        // the phase rating.
        for r in &recs {
            for k in 0..3 {
                let e = (r.measured.p_mean_kw[k] - r.dispatch.predicted_p_kw[k]).abs();
                assert!(e < 6.7, "{limit:?} {} phase {k}: {e} kW", r.time);
            }
        }
        let last = recs.last().unwrap();
        assert!(100.0 * last.measured.soc_kwh / s.bess.energy_kwh >= 40.0 - 0.05);
    }
}

#[test]
fn unachievable_vuf_limit_is_flagged_with_time_and_kind() {
    // PUF limit 0.3 (the paper's Y-Yg value) but a VUF limit of 0.5 %: the feeder's own
    // unbalance alone gives about 1 %.
    let s = scenario(&format!("{FEASIBLE}puf_limit = 0.3\nvuf_limit_pct = 0.5\n"));
    let mut cl = closed_loop(&s, LimitModel::Puf, CLEAR_PV);
    let first = cl.run_interval().unwrap();
    let vuf: Vec<_> = first
        .violations
        .iter()
        .filter(|v| v.kind == ViolationKind::Vuf)
        .collect();
    assert_eq!(vuf.len(), 5, "one per plant step: {:#?}", first.violations);
    assert_eq!(vuf[0].time, "2019-07-24T07:00:00");
    assert_eq!(vuf[1].time, "2019-07-24T07:01:00");
    assert!(vuf[0].value > 0.5 && vuf[0].limit == 0.5 && vuf[0].unit == "%");
    assert!(vuf[0].cause.contains("PUF"), "{}", vuf[0].cause);
    // The next plan is tightened from the measurement.
    let scale = first.state.as_ref().unwrap().unbalance_scale;
    assert!(scale < 0.99 * 0.5 / 0.9, "unbalance scale {scale}");
    let second = cl.run_interval().unwrap();
    let lim = second.dispatch.puf_limit.unwrap();
    assert!((lim - 0.3 * scale).abs() < 1e-9, "PUF limit {lim}");
}

fn strip_wall(mut r: IntervalRecord) -> IntervalRecord {
    r.wall_s = 0.0;
    r.dispatch.wall_s = 0.0;
    r
}

#[test]
fn restored_day_equals_the_uninterrupted_day() {
    // Cloudy actual PV against the clear forecast: biases, margins and holds all move.
    let extra = "window_start = \"16:00\"\nwindow_end = \"17:00\"\n";
    let s = scenario(extra);
    let cloudy = "profiles/pv_opendss_1day_1s_solar2_1min.csv";
    let mut whole = closed_loop(&s, LimitModel::Sequence, cloudy);
    let all: Vec<IntervalRecord> = run_all(&mut whole).into_iter().map(strip_wall).collect();
    let mut first = closed_loop(&s, LimitModel::Sequence, cloudy);
    let mut part: Vec<IntervalRecord> = (0..5)
        .map(|_| strip_wall(first.run_interval().unwrap()))
        .collect();
    // A new process: a fresh closed loop restored from the state after interval 4,
    // through the journal's JSON.
    let line = part.last().unwrap().to_line();
    let saved = IntervalRecord::from_line(&line).unwrap();
    assert_eq!(saved, *part.last().unwrap());
    let mut second = closed_loop(&s, LimitModel::Sequence, cloudy);
    second
        .restore(saved.state.clone().unwrap(), saved.hardware.clone())
        .unwrap();
    part.extend(run_all(&mut second).into_iter().map(strip_wall));
    assert_eq!(part.len(), all.len());
    for (a, b) in part.iter().zip(&all) {
        assert_eq!(a, b, "interval {}", a.interval);
    }
    // Discrete blocks (the Sw5 groups) keep their level for at least 15 min (3
    // intervals) after each change; at least one changes on this cloudy hour.
    let groups = &whole.operator().real_time().day_ahead().problem.groups;
    let mut changes = 0;
    for (g, grp) in groups.iter().enumerate() {
        if !matches!(grp.shed, ems::groups::ShedMode::Blocks { .. }) {
            continue;
        }
        let levels: Vec<f64> = all.iter().map(|r| r.dispatch.shed_fraction[g]).collect();
        let mut last_change: Option<usize> = None;
        for i in 1..levels.len() {
            if (levels[i] - levels[i - 1]).abs() > 1e-9 {
                if let Some(j) = last_change {
                    assert!(
                        i - j >= 3,
                        "{}: changes at {j} and {i}: {levels:?}",
                        grp.name
                    );
                }
                last_change = Some(i);
                changes += 1;
            }
        }
    }
    assert!(changes > 0, "no block changed level");
}

/// The clear-sky PV profile with every value times `factor`.
fn scaled_pv(factor: f64, out: &Path) {
    let text = std::fs::read_to_string(repo().join(CLEAR_PV)).unwrap();
    let mut lines = text.lines();
    let mut scaled = vec![lines.next().unwrap().to_string()];
    for l in lines {
        let (time, value) = l.split_once(',').unwrap();
        scaled.push(format!(
            "{time},{:.6}",
            value.parse::<f64>().unwrap() * factor
        ));
    }
    std::fs::write(out, scaled.join("\n") + "\n").unwrap();
}

#[test]
fn an_optimistic_pv_forecast_is_met_by_earlier_smaller_shedding() {
    // An overcast morning: the actual PV a tenth of the clear-sky forecast, 07:00-09:00,
    // the battery at 50 %. Planning on the forecast as it is, the horizon waits for PV
    // that does not come: the plant's SOC falls through the 10 % minimum to the 5 %
    // cutoff (measured: 5.0 %, one blackout). With the forecast track the horizon
    // plans on the PV measured so far: shedding starts at once and never reaches the
    // forecast-as-is peak, and the SOC stays at its minimum (measured: 10.0 %).
    let dir = tempfile::tempdir().unwrap();
    let pv = dir.path().join("pv_clear_tenth.csv");
    scaled_pv(0.1, &pv);
    let run = |memory_s: f64| {
        let s = scenario(&format!(
            "window_start = \"07:00\"\nwindow_end = \"09:00\"\nforecast_memory_s = {memory_s}\n"
        ));
        let mut cl = closed_loop(&s, LimitModel::Puf, pv.to_str().unwrap());
        (s, run_all(&mut cl))
    };
    let soc_min = |recs: &[IntervalRecord]| {
        recs.iter()
            .flat_map(|r| &r.steps)
            .map(|st| st.soc_pct)
            .fold(f64::INFINITY, f64::min)
    };
    let shed = |r: &IntervalRecord| r.dispatch.shed_kw.iter().sum::<f64>();
    // The two days on two threads (each closed loop is sequential).
    let ((s, as_is), (_, tracked)) = std::thread::scope(|sc| {
        let a = sc.spawn(|| run(0.0));
        let b = sc.spawn(|| run(3600.0));
        (a.join().unwrap(), b.join().unwrap())
    });
    let planning_min = s.bess.soc_min_pct;
    assert!(
        soc_min(&as_is) < planning_min - 1.0,
        "forecast as is: SOC min {}",
        soc_min(&as_is)
    );
    // With the track: no violation of any kind, the SOC within 0.05 % of capacity of its
    // minimum at worst (the plan's own coupling tolerance over an interval).
    let v: Vec<_> = tracked.iter().flat_map(|r| &r.violations).collect();
    assert!(v.is_empty(), "{v:#?}");
    assert!(
        soc_min(&tracked) >= planning_min - 0.05,
        "{}",
        soc_min(&tracked)
    );
    // Earlier: more shed in the first interval; smaller: a lower peak.
    assert!(shed(&tracked[0]) > shed(&as_is[0]) + 100.0);
    let peak = |recs: &[IntervalRecord]| recs.iter().map(shed).fold(0.0, f64::max);
    assert!(
        peak(&tracked) < peak(&as_is),
        "{} vs {}",
        peak(&tracked),
        peak(&as_is)
    );
    // The factor the horizon planned on is the measured ratio (0.1 to 1e-6).
    let st = tracked.last().unwrap().state.as_ref().unwrap();
    let ratio = st.forecast.pv_actual_kw / st.forecast.pv_forecast_kw;
    assert!((ratio - 0.1).abs() < 1e-6, "{ratio}");
}
