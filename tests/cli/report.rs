//! End-to-end test of `report.html` and `fig6.svg` on one short `gfems run` (13:20-13:40
//! of the default day planned without node voltages, `ems.voltage_in_plan = false`: an
//! undervoltage episode, and BESS overload events), every assertion on the same output
//! so the suite pays for one run.

use std::process::Command;

fn between<'a>(s: &'a str, from: &str, to: &str) -> &'a str {
    let a = s.find(from).unwrap_or_else(|| panic!("no {from}"));
    let b = s[a..].find(to).map_or(s.len(), |b| a + b);
    &s[a..b]
}

/// The numbers in a CSV column.
fn column(csv: &str, name: &str) -> Vec<String> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let k = header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| l.split(',').nth(k).unwrap().to_string())
        .collect()
}

#[test]
fn report_answers_the_operators_questions() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    // The default scenario beside its own, so that its relative paths hold.
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(repo.join("scenarios/default.toml"))
        .unwrap()
        .replace("[ems]\n", "[ems]\nvoltage_in_plan = false\n");
    let scenario = repo.join("scenarios/default-no-voltage.toml.test");
    std::fs::write(&scenario, text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_gfems"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--window",
            "13:20-13:40",
            "--scenario",
            "scenarios/default-no-voltage.toml.test",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&scenario);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    // Command line: the header names clean paths and the limit as on the command line;
    // the last line names the report.
    let head = stderr.lines().next().unwrap();
    assert!(
        head.contains("limit puf") && !head.contains("Puf"),
        "{head}"
    );
    assert!(
        head.contains("forecast profiles/load_ckt24_summer_peak_day.csv") && !head.contains("/../"),
        "{head}"
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    let last = stdout.lines().last().unwrap();
    assert!(
        last.starts_with(&format!("wrote {}", out.join("report.html").display())),
        "{last}"
    );
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    assert!(!summary.contains("/../"), "{summary}");
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();

    // summary.json lists every plant-checked limit with its worst step, where, when and
    // margin, consistent with the summary's own extremes and violation counts.
    let limits = s["limits"].as_array().unwrap();
    let names: Vec<&str> = limits
        .iter()
        .map(|l| l["limit"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "vuf",
            "voltage_min",
            "voltage_max",
            "loading",
            "soc_min",
            "soc_max"
        ]
    );
    let vmin = &limits[1];
    assert_eq!(vmin["worst"].as_f64(), s["v_min_pu"].as_f64());
    assert!(
        (vmin["margin"].as_f64().unwrap() - (s["v_min_pu"].as_f64().unwrap() - 0.95)).abs() < 1e-12
    );
    assert!(vmin["location"].as_str().unwrap().contains('.'), "{vmin}");
    assert!(vmin["time"].as_str().unwrap().starts_with("2019-07-24T13:"));
    let n_volt: u64 = limits[1..3]
        .iter()
        .map(|l| l["violations"].as_u64().unwrap())
        .sum();
    assert_eq!(Some(n_volt), s["violations_by_kind"]["voltage"].as_u64());
    assert_eq!(limits[0]["worst"].as_f64(), s["max_vuf_pct"].as_f64());
    assert_eq!(limits[3]["worst"].as_f64(), s["i_max_pu"].as_f64());

    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    // Operator's order.
    let pos = |id: &str| {
        html.find(&format!("id=\"{id}\""))
            .unwrap_or_else(|| panic!("{id}"))
    };
    let order = ["verdict", "done", "why", "limits", "fig6", "totals"].map(pos);
    assert!(order.windows(2).all(|w| w[0] < w[1]), "{order:?}");
    // Self-contained: no script, no external resource.
    assert!(!html.contains("<script") && !html.contains(" src=") && !html.contains("href=\"http"));
    // Verdict: the lowest node voltage with its value, time, node and margin, as in the
    // summary (what the plant measured).
    let verdict = between(&html, "id=\"verdict\"", "id=\"done\"");
    let v_min = s["v_min_pu"].as_f64().unwrap();
    assert!(v_min < 0.95, "the window has an undervoltage: {v_min}");
    let row = between(verdict, "<td class=\"l\">node voltage, lowest", "</tr>");
    assert!(row.contains(&format!("{v_min:.4} pu")), "{row}");
    assert!(
        row.contains(&format!("{:+.4} pu", v_min - 0.95)),
        "margin: {row}"
    );
    assert!(row.contains("node "), "{row}");
    assert!(verdict.contains("limit(s) broken"));
    // Episodes: the undervoltage violations of violations.csv (every minute) are one
    // episode here, with its worst value and a cause in words naming the node.
    let viol = std::fs::read_to_string(out.join("violations.csv")).unwrap();
    let kinds = column(&viol, "kind");
    let values = column(&viol, "value");
    let under: Vec<f64> = kinds
        .iter()
        .zip(&values)
        .filter(|(k, _)| *k == "voltage")
        .map(|(_, v)| v.parse().unwrap())
        .filter(|v| *v < 0.95)
        .collect();
    assert!(under.len() >= 10, "{}", under.len());
    let worst = under.iter().copied().fold(f64::INFINITY, f64::min);
    let eps = between(verdict, "Violation episodes", "</table>");
    let uv_rows: Vec<&str> = eps
        .split("<tr>")
        .filter(|r| r.contains(">undervoltage<"))
        .collect();
    assert_eq!(uv_rows.len(), 1, "{eps}");
    assert!(
        uv_rows[0].contains(&format!(">{worst:.4} pu<")),
        "{}",
        uv_rows[0]
    );
    assert!(
        uv_rows[0].contains(&format!("<td>{}</td>", under.len())),
        "{}",
        uv_rows[0]
    );
    assert!(
        uv_rows[0].contains("far-end undervoltage at node"),
        "{}",
        uv_rows[0]
    );
    // The inverter's overloads within its short-time allowance are events, not
    // violations: the verdict lists them with the allowance left.
    let events = std::fs::read_to_string(out.join("events.csv")).unwrap();
    let overloads = column(&events, "kind")
        .iter()
        .filter(|k| *k == "overload")
        .count();
    assert!(overloads >= 1, "{events}");
    assert!(
        verdict.contains("overload") && verdict.contains("short-time overload left"),
        "{verdict}"
    );
    // What was done, why, limits: the figures are there, with their units and limits.
    let done = between(&html, "id=\"done\"", "id=\"why\"");
    assert!(done.contains(">shed (kW)<") && done.contains(">P (kW)<"));
    // The shed layers' legend swatches (the only filled swatches here) differ in colour.
    let fills: Vec<&str> = done
        .split("height=\"10\" fill=\"")
        .skip(1)
        .map(|x| x.split('"').next().unwrap())
        .collect();
    let mut distinct = fills.clone();
    distinct.sort_unstable();
    distinct.dedup();
    assert!(
        !fills.is_empty() && distinct.len() == fills.len(),
        "{fills:?}"
    );
    let why = between(&html, "id=\"why\"", "id=\"limits\"");
    assert!(why.contains(">real time: rating<") && why.contains("<title>"));
    // The real-time plans' own multipliers, from the dispatch records.
    let records = std::fs::read_to_string(out.join("journal.jsonl")).unwrap();
    assert!(
        records.contains("\"max_dual\""),
        "no binding in the journal"
    );
    assert!(
        why.contains("shadow price"),
        "no shadow price in the timeline"
    );
    let limits = between(&html, "id=\"limits\"", "id=\"fig6\"");
    for label in [
        ">ANSI A 0.95-1.05 pu<",
        ">ANSI B 0.917-1.058 pu<",
        ">VUF limit 3 %<",
        ">rating 667 kVA per phase<",
        ">planning min 10 %<",
        ">BMS cutoff 5 %<",
        ">limit 59.5 Hz<",
    ] {
        assert!(limits.contains(label), "{label}");
    }
    assert!(
        limits.contains(&format!(">lowest {v_min:.4} pu at node")),
        "voltage note"
    );
    // Every axis has a unit; every figure a size.
    for y in html.split("rotate(-90)\" text-anchor=\"middle\">").skip(1) {
        let label = &y[..y.find('<').unwrap()];
        assert!(
            label.contains('(') && label.ends_with(')'),
            "y axis without a unit: {label}"
        );
    }
    for svg in html.split("<svg ").skip(1) {
        let attr = |k: &str| -> f64 {
            let a = svg.find(&format!("{k}=\"")).unwrap() + k.len() + 2;
            svg[a..].split('"').next().unwrap().parse().unwrap()
        };
        assert!(attr("width") > 100.0 && attr("height") > 100.0);
    }
    // fig6.svg: the BESS rating and the SOC limits; the two PV series differ in colour
    // and dash.
    let fig6 = std::fs::read_to_string(out.join("fig6.svg")).unwrap();
    assert!(fig6.contains(">rating 667 kVA per phase<") && fig6.contains(">planning max 90 %<"));
    let legend = |name: &str| -> String {
        let at = fig6.find(&format!(">{name}</text>")).unwrap();
        let line = fig6[..at].rfind("<line").unwrap();
        fig6[line..at].to_string()
    };
    let (a, b) = (legend("PV available"), legend("PV output"));
    assert_ne!(a, b);
    assert!(
        a.contains("stroke-dasharray") && !b.contains("stroke-dasharray"),
        "{a} / {b}"
    );
}
