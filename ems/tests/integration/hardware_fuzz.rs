//! Property test of the closed loop's plant: on five random actual days (load scaled 0-5x with
//! noise, PV scaled 0-1x with random drops, random start SOC and window) the plant never
//! leaves physics. A load profile no feeder can carry (above 3x its nominal load) is
//! refused with an error naming the file and line; every other day runs, and at every
//! plant step:
//!
//! - SOC is within [0, 100] % of the usable energy;
//! - while the island is energised, no inverter phase current exceeds its short-time
//!   limit (1.33 pu), nor its continuous limit (1 pu) once the allowance is spent;
//! - served + unplanned shed + blackout never exceed the demand, and nothing is NaN;
//! - frequencies are 0 (dark) or within the stages' range and the frequency-watt span.
//!
//! The generator is a fixed-seed xorshift, so a failure reproduces.

use ems::day_ahead;
use ems::scenario::Scenario;
use ems::verify::{ClosedLoop, PhasorOnly};
use std::fmt::Write;
use std::path::{Path, PathBuf};

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// 07:00-19:00 at 1 minute: the shipped shape times `scale` with +-10 % noise.
fn load_csv(rng: &mut Rng, scale: f64) -> String {
    let src =
        std::fs::read_to_string(repo().join("profiles/load_ckt24_summer_peak_day.csv")).unwrap();
    let mut o = String::from("time,value\n");
    for line in src.lines().skip(1) {
        let (t, v) = line.split_once(',').unwrap();
        let v: f64 = v.parse().unwrap();
        let _ = writeln!(o, "{t},{}", v * scale * (0.9 + 0.2 * rng.next()));
    }
    o
}

/// The cloudy measured day times `scale`, with a few random drops to 0-30 % lasting
/// 1-20 minutes.
fn pv_csv(rng: &mut Rng, scale: f64) -> String {
    let src = std::fs::read_to_string(repo().join("profiles/pv_opendss_1day_1s_solar2_1min.csv"))
        .unwrap();
    let rows: Vec<(String, f64)> = src
        .lines()
        .skip(1)
        .map(|l| {
            let (t, v) = l.split_once(',').unwrap();
            (t.to_string(), v.parse::<f64>().unwrap() * scale)
        })
        .collect();
    let mut v: Vec<f64> = rows.iter().map(|r| r.1).collect();
    for _ in 0..6 {
        let at = (rng.next() * v.len() as f64) as usize;
        let len = 1 + (rng.next() * 20.0) as usize;
        let depth = 0.3 * rng.next();
        for x in v.iter_mut().skip(at).take(len) {
            *x *= depth;
        }
    }
    let mut o = String::from("time,value\n");
    for ((t, _), x) in rows.iter().zip(v) {
        let _ = writeln!(o, "{t},{x}");
    }
    o
}

fn scenario(start_h: u32, soc0: f64) -> Scenario {
    let path = repo().join("scenarios/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with("window_start") && !l.starts_with("window_end"))
        .collect();
    let text = kept
        .join("\n")
        .replace("[bess]\n", &format!("[bess]\nsoc_initial_pct = {soc0}\n"));
    let extra = format!(
        "window_start = \"{start_h:02}:00\"\nwindow_end = \"{:02}:00\"\n",
        start_h + 1
    );
    Scenario::from_toml_str(&format!("{text}\n{extra}"), &path).unwrap()
}

#[test]
fn random_days_stay_within_physics() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let dir = tempfile::tempdir().unwrap();
    let forecast_load = repo().join("profiles/load_ckt24_summer_peak_day.csv");
    let forecast_pv = repo().join("profiles/pv_tmy3_greensboro_clear_summer.csv");
    let (mut refused, mut ran, mut with_protection) = (0, 0, 0);
    for case in 0..5 {
        let load_scale = 5.0 * rng.next();
        let pv_scale = rng.next();
        let start_h = 7 + (rng.next() * 11.0) as u32;
        let soc0 = 10.0 + 80.0 * rng.next();
        let lp = dir.path().join(format!("load{case}.csv"));
        let pp = dir.path().join(format!("pv{case}.csv"));
        std::fs::write(&lp, load_csv(&mut rng, load_scale)).unwrap();
        std::fs::write(&pp, pv_csv(&mut rng, pv_scale)).unwrap();
        let s = scenario(start_h, soc0);
        let what = format!(
            "case {case}: load x{load_scale:.2}, PV x{pv_scale:.2}, {start_h}:00, SOC {soc0:.1} %"
        );
        let da = day_ahead::plan(&s, &forecast_load, &forecast_pv, None).unwrap();
        match ClosedLoop::new(&s, da, &lp, &pp, Box::new(PhasorOnly)) {
            Err(e) => {
                let msg = e.to_string();
                // Refused only when the profile is above 3x somewhere (with the noise,
                // a scale above 3 / 0.897 / 1.1 surely is, one below 3 / 0.897 / 0.9 surely not).
                assert!(load_scale > 3.0 / 0.8976 / 1.1, "{what}: refused: {msg}");
                assert!(
                    msg.contains("plausible") && msg.contains(lp.to_str().unwrap()),
                    "{what}: {msg}"
                );
                refused += 1;
            }
            Ok(mut cl) => {
                assert!(load_scale < 3.0 / 0.8976 / 0.9, "{what}: not refused");
                ran += 1;
                let hw = cl.hardware().settings.clone();
                let lowest = hw.stages.last().map_or(60.0, |st| st.f_hz);
                let mut spent = false;
                while cl.next_interval() < cl.intervals() {
                    let r = cl.run_interval().unwrap_or_else(|e| panic!("{what}: {e}"));
                    if !r.events.is_empty() {
                        with_protection += 1;
                    }
                    for st in &r.steps {
                        let at = format!("{what} at {}", st.time);
                        assert!(
                            (0.0..=100.0).contains(&st.soc_pct),
                            "{at}: SOC {}",
                            st.soc_pct
                        );
                        let nums = [
                            st.served_kw,
                            st.pv_kw,
                            st.vuf_pct,
                            st.v_min_pu,
                            st.v_max_pu,
                            st.f_hz,
                            st.f_min_hz,
                            st.f_max_hz,
                            st.i_max_pu,
                            st.unplanned_shed_kw,
                            st.blackout_kw,
                            st.p_kw[0] + st.p_kw[1] + st.p_kw[2],
                        ];
                        assert!(nums.iter().all(|x| x.is_finite()), "{at}: {st:?}");
                        if st.dark_s < 60.0 {
                            assert!(
                                st.i_max_pu <= 1.33 * (1.0 + 1e-6),
                                "{at}: {} pu",
                                st.i_max_pu
                            );
                            assert!(st.f_min_hz >= lowest - 1e-9, "{at}: f {}", st.f_min_hz);
                            assert!(st.f_max_hz <= 63.1, "{at}: f {}", st.f_max_hz);
                            assert!(st.v_min_pu > 0.0, "{at}");
                        }
                        let accounted = st.served_kw + st.unplanned_shed_kw + st.blackout_kw;
                        assert!(
                            accounted <= st.demand_kw * (1.0 + 1e-9) + 1e-9,
                            "{at}: {accounted} of {}",
                            st.demand_kw
                        );
                    }
                    // An interval that starts with the allowance spent runs its first
                    // step within the continuous limit.
                    if spent {
                        let first = &r.steps[0];
                        if first.dark_s < 60.0 {
                            assert!(
                                first.i_max_pu <= 1.0 + 1e-6,
                                "{what} at {}: {} pu with the allowance spent",
                                first.time,
                                first.i_max_pu
                            );
                        }
                    }
                    spent = r.hardware.overload.remaining_s <= 0.0;
                }
            }
        }
    }
    assert!(refused >= 1 && ran >= 2, "refused {refused}, ran {ran}");
    eprintln!(
        "{ran} days ran ({with_protection} intervals with protection events), {refused} refused"
    );
}
