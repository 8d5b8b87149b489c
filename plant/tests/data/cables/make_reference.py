#!/usr/bin/env python3
"""OpenDSS's cable constants for cables.dss (DSS C-API 0.14.5 through dss-python 0.15.7):
writes opendss_cables.csv (line, i, j, r_ohm_per_km, x_ohm_per_km, c_nf_per_km).

    pip install dss-python==0.15.7
    python3 plant/tests/data/cables/make_reference.py
"""
import csv
import os

from dss import DSS

HERE = os.path.dirname(os.path.abspath(__file__))
t = DSS.Text
c = DSS.ActiveCircuit
t.Command = "clear"
t.Command = f'compile "{os.path.join(HERE, "cables.dss")}"'
with open(os.path.join(HERE, "opendss_cables.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["line", "i", "j", "r_ohm_per_km", "x_ohm_per_km", "c_nf_per_km"])
    for name in c.Lines.AllNames:
        c.Lines.Name = name
        n = c.Lines.Phases
        r, x, cap = c.Lines.Rmatrix, c.Lines.Xmatrix, c.Lines.Cmatrix
        for i in range(n):
            for j in range(n):
                k = i * n + j
                w.writerow([name, i + 1, j + 1, f"{r[k]:.9e}", f"{x[k]:.9e}", f"{cap[k]:.9e}"])
print("lines:", c.Lines.AllNames)
