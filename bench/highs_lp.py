#!/usr/bin/env python3
"""Independent LP check of the day-ahead dispatch (issue 5, section 6).

Rebuilds the *linear variant* of the dispatch problem (PUF limit, rating as the
inscribed polygon, L1 ramp, no cones) from the JSON inputs that
`DispatchProblem::to_json` writes, with its own formulation in physical units (kW, kWh;
variable bounds as column bounds, PUF as ranged rows), solves it with HiGHS (PyPI
`highspy`) and compares the optimum with the one gfems/clarabel reported.

    pip install highspy numpy
    cargo run --release -p ems --example day_ahead_bench -- --export /tmp/ems_bench
    python3 bench/highs_lp.py /tmp/ems_bench/ieee123_lp_300s.json [--tol 1e-6]

The result (versions, date, objectives) is stored in `bench/results/highs_lp.json`
(`--result`); the stored one is for `bench/results/ieee123_lp_3600s.json`, the 12-hour
LP at 1-hour intervals (`--interval-s 3600 --export bench/results`), which
`ems/tests/integration/problem_peer_lp.rs` solves with clarabel and compares.

The reference objective is read from the `<name>.objective.json` beside the problem
(written by the example: the relaxed optimum, before block rounding, which is what an LP
solver computes). If HiGHS finds the problem infeasible, the script solves the same
penalised-slack LP as gfems (slack on SOC bounds, terminal SOC, PUF and rating rows).
Exit code 0 when the optima agree to `--tol` relative, 1 otherwise.
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_result import write_result  # noqa: E402

try:
    import highspy
except ImportError:  # pragma: no cover
    sys.exit("highs_lp.py needs highspy: pip install highspy")

INF = highspy.kHighsInf


class Lp:
    """Columns with bounds and costs; rows with bounds; triplets."""

    def __init__(self):
        self.cost, self.lo, self.hi = [], [], []
        self.rlo, self.rhi = [], []
        self.ri, self.ci, self.v = [], [], []

    def col(self, cost, lo, hi):
        self.cost.append(cost)
        self.lo.append(lo)
        self.hi.append(hi)
        return len(self.cost) - 1

    def row(self, entries, lo, hi):
        r = len(self.rlo)
        for c, v in entries:
            if v != 0.0:
                self.ri.append(r)
                self.ci.append(c)
                self.v.append(v)
        self.rlo.append(lo)
        self.rhi.append(hi)
        return r


def slack_penalty(pr):
    w = pr["weights"]
    if w.get("slack_per_kwh") is not None:
        return w["slack_per_kwh"]
    m = max([g["priority"] for g in pr["groups"]] + [w["curtail_per_kwh"], w["throughput_per_kwh"], 1.0])
    return 1000.0 * m


def build(pr, slack):
    T = len(pr["pv_avail_kw"])
    dt_h = pr["dt_s"] / 3600.0
    b = pr["bess"]
    rating = pr["rating"]
    if rating["kind"] != "polygon":
        raise SystemExit("the linear variant needs rating = polygon (this problem uses a cone)")
    if pr.get("sequence"):
        raise SystemExit("the linear variant has no sequence cone")
    w = pr["weights"]
    ramp = w["ramp"]
    if ramp["kind"] == "quadratic":
        raise SystemExit("the linear variant needs an L1 (or no) ramp penalty")
    l1 = ramp["kind"] == "l1" and ramp["per_kw"] > 0
    pr_kva = b["s_kva"] / 3.0
    loss = pr.get("loss_kw") or [[0.0] * 3] * T
    qf = pr.get("q_feeder_kvar") or [[0.0] * 3] * T
    e_min = b["e_kwh"] * b["soc_min_pct"] / 100
    e_max = b["e_kwh"] * b["soc_max_pct"] / 100
    e_init = b["e_kwh"] * b["soc_initial_pct"] / 100
    term = b["terminal"]
    m = slack_penalty(pr)
    init = pr.get("initial_p_kw")

    lp = Lp()
    c = [lp.col(w["curtail_per_kwh"] * dt_h, 0.0, pr["pv_avail_kw"][t]) for t in range(T)]
    x = []
    for g in pr["groups"]:
        shed = g["shed"]
        hi = shed["max_fraction"] if shed["mode"] == "continuous" else sum(shed["sizes"])
        if g["critical"] or hi == 0.0:
            x.append(None)
            continue
        x.append([lp.col(g["priority"] * dt_h * sum(g["p_kw"][t]), 0.0, hi) for t in range(T)])
    p = [[lp.col(0.0, -INF, INF) for _ in range(3)] for _ in range(T)]
    q = [[lp.col(0.0, -INF, INF) for _ in range(3)] for _ in range(T)]
    ch = [lp.col(w["throughput_per_kwh"] * dt_h, 0.0, INF) for _ in range(T)]
    dis = [lp.col(w["throughput_per_kwh"] * dt_h, 0.0, INF) for _ in range(T)]
    # e[t] for boundaries 1..T; bounds as rows when slack is on, as column bounds otherwise.
    e = []
    for t in range(T):
        lo, hi = (-INF, INF) if slack else (e_min, e_max)
        if t == T - 1 and not slack and term["kind"] != "free":
            ef = b["e_kwh"] * term["soc_pct"] / 100
            lo = max(lo, ef)
            if term["kind"] == "exactly":
                hi = min(hi, ef)
        e.append(lp.col(0.0, lo, hi))
    first = 0 if init is not None else 1
    r = [[lp.col(ramp["per_kw"], 0.0, INF) for _ in range(3)] if (l1 and t >= first) else None for t in range(T)]

    for t in range(T):
        pv = pr["pv_avail_kw"][t]
        for k in range(3):
            ent = [(p[t][k], 1.0), (c[t], -1.0 / 3.0)]
            rhs = -pv / 3.0 + loss[t][k]
            entq = [(q[t][k], 1.0)]
            rhsq = qf[t][k]
            for gi, g in enumerate(pr["groups"]):
                d, dq = g["p_kw"][t][k], g["q_kvar"][t][k]
                rhs += d
                rhsq += dq
                if x[gi] is not None:
                    ent.append((x[gi][t], d))
                    entq.append((x[gi][t], dq))
            lp.row(ent, rhs, rhs)
            lp.row(entq, rhsq, rhsq)
        lp.row([(p[t][0], 1), (p[t][1], 1), (p[t][2], 1), (dis[t], -1), (ch[t], 1)], 0.0, 0.0)
        ent = [(e[t], 1.0), (ch[t], -dt_h * b["eta_charge"]), (dis[t], dt_h / b["eta_discharge"])]
        if t == 0:
            lp.row(ent, e_init, e_init)
        else:
            ent.append((e[t - 1], -1.0))
            lp.row(ent, 0.0, 0.0)
        if slack:
            smin = lp.col(m, 0.0, INF)
            smax = lp.col(m, 0.0, INF)
            lp.row([(e[t], 1.0), (smin, 1.0)], e_min, INF)
            lp.row([(e[t], 1.0), (smax, -1.0)], -INF, e_max)
        if pr.get("puf_max") is not None:
            lim = pr["puf_max"] * pr_kva
            s_puf = lp.col(m * dt_h * pr_kva, 0.0, INF) if slack else None
            for k in range(3):
                ent = [(p[t][j], (1.0 if j == k else 0.0) - 1.0 / 3.0) for j in range(3)]
                if s_puf is None:
                    lp.row(ent, -lim, lim)
                else:
                    # |dev| <= lim + pr_kva * s  (s in pu of PUF)
                    lp.row(ent + [(s_puf, -pr_kva)], -INF, lim)
                    lp.row(ent + [(s_puf, pr_kva)], -lim, INF)
        if r[t] is not None:
            for k in range(3):
                ent = [(p[t][k], 1.0), (r[t][k], -1.0)]
                ent2 = [(p[t][k], 1.0), (r[t][k], 1.0)]
                if t == 0:
                    lp.row(ent, -INF, init[k])
                    lp.row(ent2, init[k], INF)
                else:
                    lp.row(ent + [(p[t - 1][k], -1.0)], -INF, 0.0)
                    lp.row(ent2 + [(p[t - 1][k], -1.0)], 0.0, INF)
        n = rating["sides"]
        r_in = pr_kva * math.cos(math.pi / n)
        for k in range(3):
            s_rat = lp.col(m * dt_h, 0.0, INF) if slack else None
            for i in range(n):
                th = (2 * i + 1) * math.pi / n
                ent = [(p[t][k], math.cos(th)), (q[t][k], math.sin(th))]
                if s_rat is not None:
                    ent.append((s_rat, -1.0))
                lp.row(ent, -INF, r_in)
    if slack and term["kind"] != "free":
        ef = b["e_kwh"] * term["soc_pct"] / 100
        s_lo = lp.col(m, 0.0, INF)
        lp.row([(e[T - 1], 1.0), (s_lo, 1.0)], ef, INF)
        if term["kind"] == "exactly":
            s_hi = lp.col(m, 0.0, INF)
            lp.row([(e[T - 1], 1.0), (s_hi, -1.0)], -INF, ef)
    return lp


def solve(lp):
    n, mrows = len(lp.cost), len(lp.rlo)
    order = np.lexsort((np.array(lp.ri), np.array(lp.ci)))
    ci = np.array(lp.ci)[order]
    ri = np.array(lp.ri, dtype=np.int32)[order]
    v = np.array(lp.v)[order]
    start = np.searchsorted(ci, np.arange(n + 1)).astype(np.int32)
    model = highspy.HighsLp()
    model.num_col_ = n
    model.num_row_ = mrows
    model.col_cost_ = np.array(lp.cost)
    model.col_lower_ = np.array(lp.lo)
    model.col_upper_ = np.array(lp.hi)
    model.row_lower_ = np.array(lp.rlo)
    model.row_upper_ = np.array(lp.rhi)
    model.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    model.a_matrix_.start_ = start
    model.a_matrix_.index_ = ri
    model.a_matrix_.value_ = v
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("primal_feasibility_tolerance", 1e-9)
    h.setOptionValue("dual_feasibility_tolerance", 1e-9)
    h.passModel(model)
    t0 = time.perf_counter()
    h.run()
    elapsed = time.perf_counter() - t0
    status = h.modelStatusToString(h.getModelStatus())
    return status, h.getInfo().objective_function_value, elapsed, n, mrows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("problem", help="JSON from DispatchProblem::to_json")
    ap.add_argument("--reference", help="objective JSON (default: <problem>.objective.json)")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument(
        "--result",
        default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "highs_lp.json"),
        help="where to store this result (default bench/results/highs_lp.json)",
    )
    a = ap.parse_args()
    with open(a.problem) as f:
        pr = json.load(f)
    ref_path = a.reference or a.problem.removesuffix(".json") + ".objective.json"
    with open(ref_path) as f:
        ref = json.load(f)
    t0 = time.perf_counter()
    lp = build(pr, slack=False)
    t_build = time.perf_counter() - t0
    status, obj, t_solve, n, mrows = solve(lp)
    used_slack = False
    if status == "Infeasible":
        used_slack = True
        lp = build(pr, slack=True)
        status, obj, t_solve, n, mrows = solve(lp)
    if status != "Optimal":
        print(f"HiGHS status {status}")
        return 1
    rel = abs(obj - ref["objective"]) / max(abs(ref["objective"]), 1e-9)
    write_result(
        a.result,
        "highs_lp.py",
        ["highspy", "numpy"],
        a.problem,
        {
            "intervals": len(pr["pv_avail_kw"]),
            "columns": n,
            "rows": mrows,
            "with_slack": used_slack,
            "status": status,
            "objective": obj,
            "solve_s": t_solve,
            "gfems_objective": ref["objective"],
            "gfems_status": ref["status"],
            "relative_difference": rel,
            "tolerance": a.tol,
        },
    )
    T = len(pr["pv_avail_kw"])
    print(
        f"{a.problem}: T={T}, {n} columns x {mrows} rows{' (with slack)' if used_slack else ''}; "
        f"HiGHS {status} objective {obj:.10f} in {1e3 * t_solve:.1f} ms (build {1e3 * t_build:.1f} ms); "
        f"gfems/clarabel {ref['objective']:.10f} (status {ref['status']}, {1e3 * ref['solve_time_s']:.1f} ms); "
        f"relative difference {rel:.2e} (tolerance {a.tol:.0e})"
    )
    return 0 if rel <= a.tol else 1


if __name__ == "__main__":
    sys.exit(main())
