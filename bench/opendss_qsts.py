#!/usr/bin/env python3
"""OpenDSS (DSS C-API through dss-python) and gfems side by side on the same loop.

The loop, per feeder: the circuit with its regulator taps and capacitor states fixed
(IEEE 123 at Kersting's positions, scenarios/ieee123/run_fixedtaps.dss; IEEE 8500 and
EPRI ckt24 at OpenDSS's own final ones, ../shared/feeders/<name>/fixed_taps.dss),
ControlMode=OFF, then:

- warm re-solve: the converged circuit solved again (OpenDSS `Solve`, gfems
  `solve_power_flow` from the present voltages), the time of one;
- a time series of N quasi-static steps, each setting the load multiplier to
  m(k) = 0.75 + 0.25 sin(2 pi k/N) + 0.05 sin(2 pi 60 k/N) (the formula of
  `gfems bench powerflow`) and re-solving from the previous solution.

Each tool runs --repeat times (interleaved) and the best of each figure is kept: the
machine is shared. Both run at the same tolerance (1e-4 pu, OpenDSS's default; gfems's test, on the complex
voltage change, is the stricter). Prints both and the ratios gfems / OpenDSS, and with
--record writes them to bench/results/opendss_qsts.json.

    python3 bench/opendss_qsts.py [--feeders ieee123,ieee8500,ckt24] [--steps 1440]
                                  [--gfems target/release/gfems] [--record]

Installs dss-python with pip if it is missing. CI does not run this script.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "feeders")
FEEDERS = {
    "ieee123": os.path.join(ROOT, "scenarios", "ieee123", "run_fixedtaps.dss"),
    "ieee8500": os.path.join(SHARED, "ieee8500", "fixed_taps.dss"),
    "ckt24": os.path.join(SHARED, "epri-ckt24", "fixed_taps.dss"),
}


def multiplier(k, n):
    x = k / n
    return 0.75 + 0.25 * math.sin(2 * math.pi * x) + 0.05 * math.sin(2 * math.pi * 60 * x)


def opendss(script, steps, tol):
    try:
        import dss  # noqa: F401
    except ImportError:
        subprocess.check_call([sys.executable, "-m", "pip", "install", "-q", "dss-python"])
    from dss import DSS as engine

    text = engine.Text
    text.Command = "clear"
    text.Command = f'redirect "{script}"'
    sol = engine.ActiveCircuit.Solution
    sol.Tolerance = tol
    sol.MaxIterations = 100
    text.Command = "set controlmode=off"
    sol.Solve()
    # warm re-solve: solve the converged circuit again
    reps = 200
    warm_iters = 0
    t0 = time.perf_counter()
    for _ in range(reps):
        sol.Solve()
        warm_iters += sol.Iterations
    snap_us = (time.perf_counter() - t0) / reps * 1e6
    iters = 0
    t1 = time.perf_counter()
    for k in range(steps):
        sol.LoadMult = multiplier(k, steps)
        sol.Solve()
        iters += sol.Iterations
    dt = time.perf_counter() - t1
    return {
        "tool": "opendss",
        "engine": engine.Version.splitlines()[0],
        "nodes": engine.ActiveCircuit.NumNodes,
        "warm_us": snap_us,
        "warm_iterations": warm_iters / reps,
        "steps": steps,
        "qsts_s": dt,
        "solves_per_s": steps / dt,
        "iterations_per_step": iters / steps,
    }


def gfems(binary, script, steps, tol):
    out = subprocess.check_output(
        [binary, "bench", "powerflow", script, "--steps", str(steps), "--tolerance-pu", str(tol), "--json"],
        text=True,
    )
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--feeders", default="ieee123,ieee8500,ckt24")
    ap.add_argument("--steps", type=int, default=1440)
    ap.add_argument("--tolerance", type=float, default=1e-4)
    ap.add_argument("--gfems", default=os.path.join(ROOT, "target", "release", "gfems"))
    ap.add_argument("--repeat", type=int, default=3, help="runs of each tool; the best is kept (a shared machine)")
    ap.add_argument("--record", action="store_true", help="write bench/results/opendss_qsts.json")
    a = ap.parse_args()
    if not os.path.exists(a.gfems):
        subprocess.check_call(["cargo", "build", "--release"], cwd=ROOT)
    results = []
    for name in a.feeders.split(","):
        script = FEEDERS[name]
        if not os.path.exists(script):
            print(f"{name}: {script} not found, skipped")
            continue
        os_, gs = [], []
        for _ in range(a.repeat):  # interleaved, so that a load burst hits both
            os_.append(opendss(script, a.steps, a.tolerance))
            gs.append(gfems(a.gfems, script, a.steps, a.tolerance))
        o = min(os_, key=lambda r: r["qsts_s"])
        o["warm_us"] = min(r["warm_us"] for r in os_)
        g = min(gs, key=lambda r: r["qsts_s"])
        g["warm_us"] = min(r["warm_us"] for r in gs)
        r = {
            "feeder": name,
            "opendss": o,
            "gfems": g,
            "warm_ratio": o["warm_us"] / g["warm_us"],
            "qsts_ratio": g["solves_per_s"] / o["solves_per_s"],
        }
        results.append(r)
        print(json.dumps(r))
        print(
            f"{name} ({g['nodes']} nodes), tolerance {a.tolerance}: warm re-solve OpenDSS {o['warm_us']:.0f} us "
            f"({o['warm_iterations']:.2f} it), gfems {g['warm_us']:.0f} us ({g['warm_iterations']:.2f} it): "
            f"gfems {r['warm_ratio']:.2f}x faster; {a.steps}-step time series OpenDSS {o['solves_per_s']:.0f} solves/s "
            f"({o['iterations_per_step']:.2f} it/step), gfems {g['solves_per_s']:.0f} solves/s "
            f"({g['iterations_per_step']:.2f} it/step): gfems {r['qsts_ratio']:.2f}x"
        )
    if a.record:
        out = os.path.join(ROOT, "bench", "results", "opendss_qsts.json")
        with open(out, "w") as f:
            json.dump({"steps": a.steps, "tolerance_pu": a.tolerance, "results": results}, f, indent=1)
        print("wrote", out)


if __name__ == "__main__":
    main()
