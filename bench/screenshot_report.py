#!/usr/bin/env python3
"""Open a gfems report.html in headless Chromium, check it, and screenshot it.

Checks: the page loads with no console errors or script errors, and every figure (SVG)
has a non-empty size on the page. Writes <out>/report_top.png (the first screen, what an
operator sees first) and <out>/report_full.png (the whole page).

Needs Debian's `chromium` (apt-get install chromium); uses nothing else.

    python3 bench/screenshot_report.py out/run/report.html [--out bench/results]

Exit code 0 when every check passes, 1 otherwise, 2 when Chromium is missing.
"""

import argparse
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]

# Injected first in <head>: records console errors and script errors, then (on load)
# writes the size of every <svg> that is not nested in another into <pre id=check>.
PROBE = """<script>
window.__errors = [];
const __e = console.error;
console.error = function (...a) { window.__errors.push(a.join(' ')); __e.apply(console, a); };
window.addEventListener('error', e => window.__errors.push(String(e.message)));
window.addEventListener('load', () => {
  const figs = [...document.querySelectorAll('svg')].filter(s => !s.parentElement.closest('svg'));
  const sizes = figs.map(s => { const r = s.getBoundingClientRect(); return [r.width, r.height]; });
  const pre = document.createElement('pre');
  pre.id = 'check';
  pre.textContent = JSON.stringify({errors: window.__errors, sizes: sizes,
                                    height: document.documentElement.scrollHeight});
  document.body.appendChild(pre);
});
</script>"""


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def run(browser, args, profile):
    cmd = [browser, *FLAGS, f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=pathlib.Path)
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("bench/results"))
    ap.add_argument("--width", type=int, default=1100)
    ap.add_argument("--top-height", type=int, default=1300)
    a = ap.parse_args()
    browser = chromium()
    if browser is None:
        print("chromium not found: apt-get install chromium", file=sys.stderr)
        return 2
    if not a.report.is_file():
        print(f"{a.report}: no such file", file=sys.stderr)
        return 1
    a.out.mkdir(parents=True, exist_ok=True)
    html = a.report.read_text(encoding="utf-8")
    with tempfile.TemporaryDirectory() as tmp:
        probe = pathlib.Path(tmp) / "probe.html"
        probe.write_text(html.replace("<head>", "<head>" + PROBE, 1), encoding="utf-8")
        prof = pathlib.Path(tmp) / "profile"
        r = run(browser, ["--enable-logging=stderr", "--v=0", "--dump-dom",
                          probe.as_uri()], prof)
        m = re.search(r'<pre id="check">(.*?)</pre>', r.stdout, re.S)
        if not m:
            print("the page did not finish loading:\n" + r.stderr[-2000:], file=sys.stderr)
            return 1
        check = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
        console = [ln for ln in r.stderr.splitlines()
                   if "CONSOLE" in ln and ("ERROR" in ln or ":ERROR:" in ln)]
        errors = check["errors"] + console
        empty = [i for i, (w, h) in enumerate(check["sizes"]) if w <= 0 or h <= 0]
        page = a.report.resolve().as_uri()
        top = a.out / "report_top.png"
        full = a.out / "report_full.png"
        run(browser, [f"--screenshot={top}", f"--window-size={a.width},{a.top_height}", page],
            prof)
        height = min(int(check["height"]) + 20, 16000)
        run(browser, [f"--screenshot={full}", f"--window-size={a.width},{height}", page], prof)
    print(f"figures: {len(check['sizes'])}, empty: {len(empty)}; page height {check['height']} px;"
          f" console/script errors: {len(errors)}")
    for e in errors:
        print(f"  error: {e}")
    for p in (top, full):
        print(f"wrote {p} ({os.path.getsize(p) if p.exists() else 0} bytes)")
    ok = not errors and not empty and check["sizes"] and top.exists() and full.exists()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
