//! End-to-end tests of `gfems serve` (the binary on a free loopback port, driven over
//! HTTP): the replay equals `gfems run`, a kill -9 between the journal and the reply and a
//! restart continue with the same answers, a repeated request gets the stored answer,
//! every error code names its field, and no body makes the service fail.
//!
//! Every service runs the default scenario's first half hour (6 intervals) with the
//! sequence limit (its day-ahead plan takes tens of milliseconds).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common;
use common::gfems;

const DAY: [&str; 4] = ["--limit", "sequence", "--window", "07:00-07:30"];
const TOKEN: &str = "test-token-0123456789abcdef";

/// A `gfems serve` child on a free port; killed (kill -9) when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(state: &Path, extra: &[&str]) -> Self {
        let mut c = gfems();
        c.arg("serve")
            .args(DAY)
            .args(["--listen", "127.0.0.1:0", "--state-dir"])
            .arg(state)
            .args(extra);
        Self::spawn(c)
    }

    /// Starts `c` (a `gfems serve` on port 0) and reads the address it prints.
    fn spawn(mut c: Command) -> Self {
        let mut child = c
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let url = line
            .trim()
            .strip_prefix("gfems serve: listening on ")
            .unwrap_or_else(|| panic!("no address printed: {line:?}"))
            .to_string();
        Server { child, url }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

/// (status, body, `Idempotent-Replayed` header) of a request.
fn call(
    method: &str,
    url: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) -> (u16, String, bool) {
    let agent = ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(30))
        .build();
    let mut r = agent.request(method, url);
    for (k, v) in headers {
        r = r.set(k, v);
    }
    let res = match body {
        Some(b) => r.send_bytes(b),
        None => r.call(),
    };
    let resp = match res {
        Ok(resp) => resp,
        Err(ureq::Error::Status(_, resp)) => resp,
        Err(e) => panic!("{method} {url}: {e}"),
    };
    let code = resp.status();
    let replayed = resp.header("idempotent-replayed") == Some("true");
    (code, resp.into_string().unwrap(), replayed)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn lines(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .map(|t| t.lines().map(str::to_string).collect())
        .unwrap_or_default()
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("{name} not in /metrics"))
}

fn replay(url: &str, args: &[&str]) -> Command {
    let mut c = gfems();
    c.arg("replay").args(DAY).args(["--url", url]).args(args);
    c
}

#[test]
fn replay_equals_run_through_a_kill_and_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let state = dir.path().join("state");
    let token = dir.path().join("token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    let o = gfems()
        .arg("run")
        .args(DAY)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let journal = state.join("serve.jsonl");

    // Service A holds each answer 20 s after journaling it: it is killed (-9) between
    // the journal and the reply of the first dispatch.
    let mut a = Server::start(&state, &["--pause-before-reply-ms", "20000"]);
    let mut first = replay(&a.url, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    // Complete lines only: a line is journaled whole once its newline is written (the
    // file can be read between the service's writes of one line).
    let complete = |p: &Path| {
        std::fs::read_to_string(p).map_or(0, |t| t.bytes().filter(|&b| b == b'\n').count())
    };
    while complete(&journal) < 2 {
        assert!(t0.elapsed() < Duration::from_secs(20), "nothing journaled");
        std::thread::sleep(Duration::from_millis(10));
    }
    a.kill();
    assert!(!first.wait().unwrap().success(), "the replay got no answer");
    let before = lines(&journal);
    assert_eq!(before.len(), 2, "header and the first dispatch");
    let stored = json(&before[1]);
    assert_eq!(stored["kind"], "dispatch");

    // Service B on the same state directory, now with a token: the replay's first
    // request is the one A never answered; B answers it from the journal, solves the
    // other five, and every dispatch equals `gfems run`'s.
    let b = Server::start(&state, &["--token-file", token.to_str().unwrap()]);
    let o = replay(
        &b.url,
        &["--token-file", token.to_str().unwrap(), "--compare"],
    )
    .arg(run.join("journal.jsonl"))
    .output()
    .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    println!("{}", out.trim());
    let diff: f64 = out
        .split("largest difference from ")
        .nth(1)
        .and_then(|x| x.split_whitespace().nth(1))
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no difference printed: {out}"));
    assert!(diff <= 1e-9, "replay differs from gfems run by {diff}");
    let after = lines(&journal);
    assert_eq!(after.len(), 7, "the first answer was not solved again");
    assert_eq!(after[1], before[1]);
    let (_, m, _) = call("GET", &format!("{}/metrics", b.url), &[], None);
    assert_eq!(metric(&m, "gfems_dispatch_solve_seconds_count"), 5.0);
    assert_eq!(
        metric(
            &m,
            "gfems_requests_total{route=\"/v1/dispatch\",code=\"200\"}"
        ),
        6.0
    );

    // The stored answer of the first interval, again, by its key.
    let first_req = serde_json::to_vec(&stored["request"]).unwrap();
    let auth = format!("Bearer {TOKEN}");
    let post = |body: &[u8], key: &str| {
        call(
            "POST",
            &format!("{}/v1/dispatch", b.url),
            &[("Authorization", &auth), ("Idempotency-Key", key)],
            Some(body),
        )
    };
    let key = stored["key"].as_str().unwrap();
    let (code, text, replayed) = post(&first_req, key);
    assert_eq!((code, replayed), (200, true), "{text}");
    assert_eq!(json(&text), stored["answer"]);

    let (code, text, _) = call("GET", &format!("{}/v1/state", b.url), &[], None);
    assert_eq!(code, 200);
    let st = json(&text);
    assert_eq!(st["dispatched"], 6);
    assert!(
        st["next_time"].is_null(),
        "the window is done: {}",
        st["next_time"]
    );
    assert_eq!(st["soc_trajectory"].as_array().unwrap().len(), 6);
    assert!(
        st["day_ahead"]["intervals"] == 6,
        "{}",
        st["day_ahead"]["intervals"]
    );
}

/// A dispatch request of the first interval, as the replay sent it (from a journal).
fn first_request(journal: &Path) -> serde_json::Value {
    json(&lines(journal)[1])["request"].clone()
}

#[test]
fn bad_requests_get_their_code_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let token = dir.path().join("token");
    std::fs::write(&token, TOKEN).unwrap();
    let s = Server::start(
        &state,
        &[
            "--token-file",
            token.to_str().unwrap(),
            "--order-wait-ms",
            "50",
        ],
    );
    let url = &s.url;
    let auth = format!("Bearer {TOKEN}");
    // Two intervals answered, by the replay's requests.
    let o = replay(url, &["--token-file", token.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let req0 = first_request(&state.join("serve.jsonl"));
    let req1 = json(&lines(&state.join("serve.jsonl"))[2])["request"].clone();
    // The day again from the forecasts: the scheduler starts over at 07:00.
    let da = serde_json::json!({
        "load": {"csv": std::fs::read_to_string("profiles/load_ckt24_summer_peak_day.csv").unwrap()},
        "pv": {"start": "2019-07-24T07:00:00", "step_s": 600, "values_pu": [0.1, 0.2, 0.3, 0.4]},
        "limit": "sequence"
    });
    let post = |path: &str, hdr: &[(&str, &str)], body: &[u8]| {
        call("POST", &format!("{url}{path}"), hdr, Some(body))
    };
    let ok = [("Authorization", auth.as_str())];
    let (code, text, _) = post("/v1/day-ahead", &ok, da.to_string().as_bytes());
    assert_eq!(code, 200, "{text}");
    let plan = json(&text);
    assert_eq!(plan["intervals"], 6);
    assert_eq!(plan["schema_version"], 1);

    let with = |mut v: serde_json::Value, path: &[&str], x: serde_json::Value| {
        let mut p = &mut v;
        for k in &path[..path.len() - 1] {
            p = match k.parse::<usize>() {
                Ok(i) => &mut p[i],
                Err(_) => &mut p[*k],
            };
        }
        let last = path[path.len() - 1];
        match last.parse::<usize>() {
            Ok(i) => p[i] = x,
            Err(_) => p[last] = x,
        }
        v.to_string().into_bytes()
    };
    let r0 = req0.to_string().into_bytes();
    let big = vec![b' '; 70 * 1024];
    type Case<'a> = (&'a str, Vec<(&'a str, &'a str)>, Vec<u8>, u16, &'a str);
    let cases: Vec<Case> = vec![
        ("no token", vec![], r0.clone(), 401, "Authorization"),
        (
            "not a bearer token",
            vec![("Authorization", "Basic abc")],
            r0.clone(),
            401,
            "Authorization",
        ),
        (
            "wrong token",
            vec![("Authorization", "Bearer test-token-0123456789abcdeX")],
            r0.clone(),
            403,
            "Authorization",
        ),
        (
            "malformed JSON",
            ok.to_vec(),
            b"{\"time\": ".to_vec(),
            400,
            "",
        ),
        (
            "time a number",
            ok.to_vec(),
            with(req0.clone(), &["time"], 5.into()),
            400,
            "time",
        ),
        (
            "p_kw a string",
            ok.to_vec(),
            with(req0.clone(), &["groups", "0", "p_kw", "1"], "x".into()),
            400,
            "groups[0].p_kw[1]",
        ),
        (
            "unknown field",
            ok.to_vec(),
            with(req0.clone(), &["pv_kw"], 1.into()),
            400,
            "",
        ),
        (
            "time not in the window",
            ok.to_vec(),
            with(req0.clone(), &["time"], "2019-07-24T12:00:00".into()),
            422,
            "time",
        ),
        (
            "PV above its rating",
            ok.to_vec(),
            with(req0.clone(), &["pv_avail_kw"], 1e5.into()),
            422,
            "pv_avail_kw",
        ),
        (
            "load in W",
            ok.to_vec(),
            with(req0.clone(), &["groups", "0", "p_kw", "0"], 2e5.into()),
            422,
            "groups[0].p_kw[0]",
        ),
        (
            "reactive load far out of range",
            ok.to_vec(),
            with(req0.clone(), &["groups", "1", "q_kvar", "0"], (-1e6).into()),
            422,
            "groups[1].q_kvar[0]",
        ),
        (
            "second interval first",
            ok.to_vec(),
            req1.to_string().into_bytes(),
            409,
            "time",
        ),
        ("body too large", ok.to_vec(), big, 413, "body"),
    ];
    println!("| request | code | message |\n|---|---|---|");
    for (what, hdr, body, want, field) in &cases {
        let (code, text, _) = post("/v1/dispatch", hdr, body);
        let e = json(&text);
        println!(
            "| {what} | {code} | {} |",
            e["error"]["message"].as_str().unwrap_or("")
        );
        assert_eq!(code, *want, "{what}: {text}");
        assert_eq!(e["error"]["status"], *want, "{what}: {text}");
        if !field.is_empty() {
            assert_eq!(e["error"]["field"], *field, "{what}: {text}");
        }
    }
    // The first interval is accepted after all of them (none changed the state) ...
    let (code, text, _) = post("/v1/dispatch", &ok, &r0);
    assert_eq!(code, 200, "{text}");
    // ... then a measurement that no battery holds, and the same time with other data.
    for (what, body, want, field) in [
        (
            "SOC above capacity",
            with(req1.clone(), &["previous", "soc_kwh"], 5e4.into()),
            422,
            "previous.soc_kwh",
        ),
        (
            "no measurement of 07:00",
            with(req1.clone(), &["previous"], serde_json::Value::Null),
            422,
            "previous",
        ),
        (
            "a node voltage in volts",
            with(
                req1.clone(),
                &["previous", "node_voltages"],
                serde_json::json!([{"node": "65.1", "vm_pu": 2401.0}]),
            ),
            422,
            "previous.node_voltages[0].vm_pu",
        ),
        (
            "07:00 again, other data",
            with(req0.clone(), &["pv_avail_kw"], 1.0.into()),
            409,
            "time",
        ),
    ] {
        let (code, text, _) = post("/v1/dispatch", &ok, &body);
        let e = json(&text);
        println!(
            "| {what} | {code} | {} |",
            e["error"]["message"].as_str().unwrap_or("")
        );
        assert_eq!(
            (code, e["error"]["field"].as_str().unwrap()),
            (want, field),
            "{what}: {text}"
        );
    }
    // Measured node voltages in pu are taken (and change nothing of the dispatch).
    let (code, text, _) = post(
        "/v1/dispatch",
        &ok,
        &with(
            req1.clone(),
            &["previous", "node_voltages"],
            serde_json::json!([{"node": "65.1", "vm_pu": 0.951}, {"node": "150r.2", "vm_pu": 1.03}]),
        ),
    );
    assert_eq!(code, 200, "{text}");
    let (code, _, _) = call("GET", &format!("{url}/healthz"), &[], None);
    assert_eq!(code, 200);
    let (code, text, _) = call("GET", &format!("{url}/v1/openapi.json"), &[], None);
    assert_eq!(code, 200);
    assert!(json(&text)["paths"]["/v1/dispatch"]["post"].is_object());
    let (code, text, _) = call("GET", &format!("{url}/nowhere"), &[], None);
    assert_eq!(code, 404, "{text}");
    let (code, text, _) = call("GET", &format!("{url}/v1/dispatch"), &[], None);
    assert_eq!(code, 405, "{text}");
    assert_eq!(
        json(&text)["error"]["message"],
        "/v1/dispatch takes POST only"
    );
}

/// A small deterministic generator (xorshift).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// Random bytes, and a valid request with one value swapped for an odd one, to both POST
/// endpoints: every answer is a 4xx with a JSON error naming its status (or a 200 where
/// the mutation left the request valid), never a 5xx, and the service lives on.
#[test]
fn no_body_makes_the_service_fail() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let s = Server::start(&state, &["--order-wait-ms", "0"]);
    let o = replay(&s.url, &[]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let valid = first_request(&state.join("serve.jsonl")).to_string();
    // The day again (the scheduler starts over at 07:00): mutated requests of the first
    // interval reach the scheduler's checks.
    let da = serde_json::json!({
        "load": {"csv": std::fs::read_to_string("profiles/load_ckt24_summer_peak_day.csv").unwrap()},
        "pv": {"csv": std::fs::read_to_string("profiles/pv_tmy3_greensboro_clear_summer.csv").unwrap()},
    });
    let (code, text, _) = call(
        "POST",
        &format!("{}/v1/day-ahead", s.url),
        &[],
        Some(da.to_string().as_bytes()),
    );
    assert_eq!(code, 200, "{text}");
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let odd = [
        "null", "-1e308", "1e999", "\"\"", "[]", "{}", "true", "-0", "18446744073709551616",
        "\"\u{0}\"", "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[]]",
    ];
    let mut codes = std::collections::BTreeMap::new();
    let t0 = Instant::now();
    for i in 0..400 {
        let body: Vec<u8> = if i % 2 == 0 {
            let n = (rng.next() % 300) as usize;
            (0..n).map(|_| rng.next() as u8).collect()
        } else {
            // Replace the k-th number or string of the valid request.
            let b = valid.as_bytes();
            let starts: Vec<usize> = (1..b.len())
                .filter(|&j| {
                    (b[j].is_ascii_digit() || b[j] == b'"' || b[j] == b'-')
                        && matches!(b[j - 1], b':' | b',' | b'[')
                })
                .collect();
            let j = starts[(rng.next() as usize) % starts.len()];
            let end = (j + 1..b.len())
                .find(|&e| matches!(b[e], b',' | b']' | b'}'))
                .unwrap_or(b.len());
            let mut out = b[..j].to_vec();
            out.extend_from_slice(odd[(rng.next() as usize) % odd.len()].as_bytes());
            out.extend_from_slice(&b[end..]);
            out
        };
        let path = if i % 5 == 0 {
            "/v1/day-ahead"
        } else {
            "/v1/dispatch"
        };
        let (code, text, _) = call("POST", &format!("{}{path}", s.url), &[], Some(&body));
        assert!(
            code == 200 || (400..500).contains(&code),
            "{path} {:?}: {code} {text}",
            String::from_utf8_lossy(&body)
        );
        let e = json(&text);
        if code != 200 {
            assert_eq!(e["error"]["status"], code);
        }
        *codes.entry(code).or_insert(0) += 1;
    }
    println!(
        "400 bodies in {:.2} s: {codes:?}",
        t0.elapsed().as_secs_f64()
    );
    let (code, _, _) = call("GET", &format!("{}/healthz", s.url), &[], None);
    assert_eq!(code, 200);
    assert!(
        codes.contains_key(&400) && codes.contains_key(&422),
        "{codes:?}"
    );
}

#[test]
fn off_loopback_without_a_token_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = gfems()
        .args(["serve", "--listen", "0.0.0.0:0", "--state-dir"])
        .arg(dir.path().join("s"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("needs --token-file"), "{e}");
    assert!(
        !dir.path().join("s").exists(),
        "nothing created before the check"
    );
}

/// A user's own feeder (IEEE 13, islanded): `/v1/limits` is `gfems table`'s limits.json,
/// and a dispatch takes the feeder's demand per phase instead of per group.
#[test]
fn limits_and_a_per_phase_dispatch_on_ieee13() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = gfems();
    c.args(["serve", "--scenario", "scenarios/ieee13-island.toml"])
        .args([
            "--window",
            "12:00-12:30",
            "--listen",
            "127.0.0.1:0",
            "--state-dir",
        ])
        .arg(dir.path().join("state"));
    let s = Server::spawn(c);
    let o = gfems()
        .args([
            "table",
            "--scenario",
            "scenarios/ieee13-island.toml",
            "--out",
        ])
        .arg(dir.path().join("table"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (code, text, _) = call("GET", &format!("{}/v1/limits", s.url), &[], None);
    assert_eq!(code, 200, "{text}");
    let table = std::fs::read_to_string(dir.path().join("table/limits.json")).unwrap();
    assert_eq!(json(&text), json(&table));

    let (_, st, _) = call("GET", &format!("{}/v1/state", s.url), &[], None);
    let time = json(&st)["next_time"].as_str().unwrap().to_string();
    let load = serde_json::json!({"p_kw": [300.0, 250.0, 350.0], "q_kvar": [100.0, 80.0, 120.0]});
    let url = format!("{}/v1/dispatch", s.url);
    let both = serde_json::json!({"time": time, "pv_avail_kw": 0.0, "load_per_phase": load,
        "groups": [{"name": "x", "p_kw": [0.0, 0.0, 0.0], "q_kvar": [0.0, 0.0, 0.0]}]});
    let (code, text, _) = call("POST", &url, &[], Some(both.to_string().as_bytes()));
    assert_eq!(code, 422, "{text}");
    assert_eq!(json(&text)["error"]["field"], "load_per_phase");
    let req = serde_json::json!({"time": time, "pv_avail_kw": 0.0, "load_per_phase": load});
    let (code, text, _) = call("POST", &url, &[], Some(req.to_string().as_bytes()));
    assert_eq!(code, 200, "{text}");
    let d = json(&text);
    let groups = d["groups"].as_array().unwrap().len();
    assert!(groups > 1, "{}", d["groups"]);
    assert_eq!(d["shed_fraction"].as_array().unwrap().len(), groups);
    // With the PV at 0 the battery carries the served demand and the feeder's losses
    // (per phase the plant moves power between phases; the three together are bound):
    // the plan's BESS power lies within 0..10 % above the demand not shed.
    let sum = |v: &serde_json::Value| (0..3).map(|k| v[k].as_f64().unwrap()).sum::<f64>();
    let served = sum(&load["p_kw"]) - sum(&d["shed_kw"]);
    let p = sum(&d["plan_p_kw"]);
    assert!(
        p >= served && p <= 1.1 * served,
        "{p} kW for {served} kW served"
    );
}
