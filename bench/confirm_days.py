#!/usr/bin/env python3
"""Closed-loop days that the plant must confirm (issue "Plans the plant confirms").

Runs `gfems run` on:
  - the default days (scenarios/default.toml and default-pf08c.toml), both limits;
  - every shipped PV profile as the actual day against the clear-sky forecast of its
    season (summer profiles against the clear summer day, winter against the winter);
  - the default day with a PV forecast 40 % above the actual (the actual is the clear
    summer day divided by 1.4; the forecast stays the clear day);
  - perfect foresight: the forecast equal to the actual, for the default days;
and prints, per day, the plant's violations by kind, unplanned shedding, blackouts, the
lowest SOC, served energy and the wall time.

    python3 bench/confirm_days.py [--gfems target/release/gfems] [--limit puf sequence]

Standard library only; writes its outputs under a temporary folder.
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROF = os.path.join(ROOT, "profiles")


def scaled_profile(src, dst, factor):
    with open(src, newline="") as f, open(dst, "w", newline="") as g:
        r = csv.reader(f)
        w = csv.writer(g)
        for i, row in enumerate(r):
            if i == 0 or not row or row[0].startswith("#"):
                w.writerow(row)
                continue
            w.writerow([row[0]] + [f"{float(x) * factor:.6f}" for x in row[1:]])


def run(gfems, scenario, limit, out, forecast_pv=None, actual_pv=None, forecast_load=None):
    cmd = [gfems, "run", "--scenario", scenario, "--limit", limit, "--out", out]
    if forecast_pv:
        cmd += ["--forecast-pv", forecast_pv]
    if actual_pv:
        cmd += ["--actual-pv", actual_pv]
    if forecast_load:
        cmd += ["--forecast-load", forecast_load]
    t0 = time.time()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.time() - t0
    if p.returncode not in (0, 3):
        print(f"FAILED ({p.returncode}): {' '.join(cmd)}\n{p.stderr}", file=sys.stderr)
        return None
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    s["_wall"] = wall
    return s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gfems", default=os.path.join(ROOT, "target/release/gfems"))
    ap.add_argument("--limit", nargs="+", default=["puf", "sequence"])
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="gfems-days-")
    clear_s = os.path.join(PROF, "pv_tmy3_greensboro_clear_summer.csv")
    clear_w = os.path.join(PROF, "pv_tmy3_greensboro_clear_winter.csv")
    opt40 = os.path.join(tmp, "pv_clear_summer_div1.4.csv")
    scaled_profile(clear_s, opt40, 1.0 / 1.4)
    default = os.path.join(ROOT, "scenarios/default.toml")
    pf08c = os.path.join(ROOT, "scenarios/default-pf08c.toml")
    cloudy = os.path.join(PROF, "pv_opendss_1day_1s_solar2_1min.csv")
    days = [
        ("default", default, {}),
        ("default-pf08c", pf08c, {}),
        ("solar2 1 min vs clear", default, {"forecast_pv": clear_s, "actual_pv": cloudy}),
        ("solar2 1 s vs clear", default,
         {"forecast_pv": clear_s, "actual_pv": os.path.join(PROF, "pv_opendss_1day_1s_solar2_1s.csv")}),
        ("clear summer vs clear", default, {"forecast_pv": clear_s, "actual_pv": clear_s}),
        ("clear winter vs clear", default, {"forecast_pv": clear_w, "actual_pv": clear_w}),
        ("forecast 40 % above", default, {"forecast_pv": clear_s, "actual_pv": opt40}),
        ("perfect foresight default", default, {"forecast_pv": cloudy, "actual_pv": cloudy}),
        ("perfect foresight pf08c", pf08c, {"forecast_pv": cloudy, "actual_pv": cloudy}),
    ]
    hdr = ("day", "limit", "vuf", "voltage", "loading", "soc", "unpl. shed kWh", "blackouts",
           "SOC min %", "served kWh", "wall s")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for name, sc, kw in days:
        for limit in a.limit:
            out = os.path.join(tmp, f"{name.replace(' ', '_')}-{limit}")
            s = run(a.gfems, sc, limit, out, **kw)
            if s is None:
                continue
            v = s.get("violations_by_kind", {})
            row = (name, limit, v.get("vuf", 0), v.get("voltage", 0), v.get("loading", 0),
                   v.get("soc", 0), f"{s['unplanned_shed_kwh']:.1f}", s["blackouts"],
                   f"{s['soc_min_pct']:.2f}", f"{s['served_kwh']:.0f}", f"{s['_wall']:.1f}")
            print("| " + " | ".join(str(x) for x in row) + " |", flush=True)
    print(f"\noutputs in {tmp}")


if __name__ == "__main__":
    main()
