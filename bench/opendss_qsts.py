#!/usr/bin/env python3
"""OpenDSS (DSS C-API through dss-python) and gfems side by side on the same loop.

The loop: IEEE 123 with the regulator taps fixed at Kersting's positions
(scenarios/ieee123/run_fixedtaps.dss), ControlMode=OFF, then N quasi-static steps, each
setting the load multiplier to m(k) = 0.75 + 0.25 sin(2 pi k/N) + 0.05 sin(2 pi 60 k/N)
(the formula of `gfems bench powerflow`) and re-solving from the previous solution.
Both run at the same tolerance (1e-4 pu, OpenDSS's default). Prints both rates and the
ratio gfems / OpenDSS.

    python3 bench/opendss_qsts.py [--steps 43200] [--gfems target/release/gfems]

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
SCRIPT = os.path.join(ROOT, "scenarios", "ieee123", "run_fixedtaps.dss")


def multiplier(k, n):
    x = k / n
    return 0.75 + 0.25 * math.sin(2 * math.pi * x) + 0.05 * math.sin(2 * math.pi * 60 * x)


def opendss(steps, tol):
    try:
        import dss  # noqa: F401
    except ImportError:
        subprocess.check_call([sys.executable, "-m", "pip", "install", "-q", "dss-python"])
    from dss import DSS as engine

    text = engine.Text
    text.Command = "clear"
    text.Command = f'redirect "{SCRIPT}"'
    sol = engine.ActiveCircuit.Solution
    sol.Tolerance = tol
    text.Command = "set controlmode=off"
    # snapshot timing: re-solve from the present state
    t0 = time.perf_counter()
    reps = 200
    for _ in range(reps):
        sol.Solve()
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
        "snapshot_us": snap_us,
        "steps": steps,
        "qsts_s": dt,
        "solves_per_s": steps / dt,
        "iterations_per_step": iters / steps,
    }


def gfems(binary, steps, tol):
    out = subprocess.check_output(
        [binary, "bench", "powerflow", SCRIPT, "--steps", str(steps), "--tolerance-pu", str(tol), "--json"],
        text=True,
    )
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=43200)
    ap.add_argument("--tolerance", type=float, default=1e-4)
    ap.add_argument("--gfems", default=os.path.join(ROOT, "target", "release", "gfems"))
    a = ap.parse_args()
    if not os.path.exists(a.gfems):
        subprocess.check_call(["cargo", "build", "--release"], cwd=ROOT)
    o = opendss(a.steps, a.tolerance)
    g = gfems(a.gfems, a.steps, a.tolerance)
    print(json.dumps(o))
    print(json.dumps(g))
    print(
        f"time series, {a.steps} steps at tolerance {a.tolerance}: OpenDSS {o['solves_per_s']:.0f} solves/s "
        f"({o['iterations_per_step']:.2f} it/step), gfems {g['solves_per_s']:.0f} solves/s "
        f"({g['iterations_per_step']:.2f} it/step): ratio gfems/OpenDSS = {g['solves_per_s'] / o['solves_per_s']:.2f}"
    )


if __name__ == "__main__":
    main()
