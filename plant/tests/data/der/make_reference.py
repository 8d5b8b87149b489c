#!/usr/bin/env python3
"""Solves der_feeder.dss with OpenDSS (DSS C-API through dss-python) and writes
opendss_der.csv (bus,phase,vmag_v,vang_deg) and opendss_der_powers.csv (element,p_kw,q_kvar
delivered, and the load powers drawn) beside this script.

    pip install dss-python==0.15.7   # DSS C-API 0.14.5, as ../feeders
    python3 plant/tests/data/der/make_reference.py
"""
import csv
import os

from dss import DSS

HERE = os.path.dirname(os.path.abspath(__file__))
t = DSS.Text
c = DSS.ActiveCircuit
t.Command = "clear"
t.Command = f'compile "{os.path.join(HERE, "der_feeder.dss")}"'
assert c.Solution.Converged, "OpenDSS did not converge"
with open(os.path.join(HERE, "opendss_der.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["bus", "phase", "vmag_v", "vang_deg"])
    for b in c.AllBusNames:
        c.SetActiveBus(b)
        bus = c.ActiveBus
        va = bus.VMagAngle
        for k, node in enumerate(bus.Nodes):
            w.writerow([b.lower(), node, f"{va[2 * k]:.6f}", f"{va[2 * k + 1]:.6f}"])
with open(os.path.join(HERE, "opendss_der_powers.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["element", "p_kw", "q_kvar"])
    for el in ["PVSystem.pv1", "PVSystem.pv2", "PVSystem.pv3", "Storage.b1", "Storage.b2",
               "Generator.g3", "Generator.g3b", "Generator.g4", "Generator.g5", "Generator.g7"]:
        c.SetActiveElement(el)
        p = c.ActiveCktElement.TotalPowers  # drawn, kW and kvar
        w.writerow([el.lower(), f"{-p[0]:.6f}", f"{-p[1]:.6f}"])
    for el in ["Load.ua", "Load.ub"]:
        c.SetActiveElement(el)
        p = c.ActiveCktElement.TotalPowers
        w.writerow([el.lower(), f"{p[0]:.6f}", f"{p[1]:.6f}"])
print("iterations", c.Solution.Iterations)
