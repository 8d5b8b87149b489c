"""Shared by the bench scripts: store a run's result in bench/results/."""

import json


def write_result(path, script, packages, problem_path, fields):
    """Stores this run's result (`bench/results/<script>.json` by default): the date, the
    Python and package versions, the problem file and the figures, so the peer check is
    kept between sessions (and read by `ems/tests/integration/problem_peer_lp.rs`)."""
    import datetime
    import importlib.metadata
    import os
    import platform

    versions = {"python": platform.python_version()}
    for p in packages:
        try:
            versions[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            versions[p] = None
    out = {
        "script": script,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "versions": versions,
        "problem": os.path.basename(problem_path),
        "problem_bytes": os.path.getsize(problem_path),
    }
    out.update(fields)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=2)
        f.write("\n")

