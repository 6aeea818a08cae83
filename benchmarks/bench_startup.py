"""Start-up time of the CLI (run by hand, not a test).

Target: ``dnapgen --help``, ``dnapgen profiles`` and ``dnapgen plugins`` in under 0.3 s of
wall time. Each command runs ``--repeat`` times in a fresh interpreter (``python -m
dnapgen.cli ...``, the same code path as the console script); the table shows the median
and best wall time, the median CPU time (user + system, of the child: less sensitive to
other load on the machine than wall time), and which heavy libraries the command imported
(it should import none of scipy, pandas, numba and pyarrow). ``--importtime`` prints the
slowest imports of each command (``python -X importtime``).

Usage::

    python benchmarks/bench_startup.py                  # 15 runs each
    python benchmarks/bench_startup.py --repeat 30 --importtime --json startup.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

COMMANDS = {"--help": ["--help"], "profiles": ["profiles"], "plugins": ["plugins"]}
HEAVY = ("scipy", "pandas", "numba", "pyarrow", "numpy")
TARGET_S = 0.3

PROBE = r"""
import sys, io, contextlib
sys.argv = ["dnapgen"] + sys.argv[1:]
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        from dnapgen.cli import main
        main(sys.argv[1:])
    except SystemExit:
        pass
print(",".join(m for m in %r if m in sys.modules), file=sys.stderr)
""" % (HEAVY,)


def run_once(args):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dnapgen.cli", *args], stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def imported(args):
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True)
    return proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""


def importtime(args, top=8):
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "dnapgen.cli", *args],
                          capture_output=True, text=True)
    rows = []
    for line in proc.stderr.splitlines():
        if line.startswith("import time:") and "|" in line and "self" not in line:
            _, cum, name = (x.strip() for x in line.split(":", 1)[1].split("|"))
            if not name.startswith(" "):
                rows.append((int(cum), name.strip()))
    return sorted(rows, reverse=True)[:top]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--importtime", action="store_true")
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args(argv)
    results = {}
    print(f"load average {os.getloadavg()[0]:.2f}; {a.repeat} runs each; target {TARGET_S} s")
    print(f"{'command':10s} {'median wall':>12s} {'best wall':>10s} {'median cpu':>11s}  imported")
    for label, args in COMMANDS.items():
        run_once(args)  # warm the file cache and the bytecode cache
        walls, cpus = zip(*(run_once(args) for _ in range(a.repeat)))
        heavy = imported(args)
        results[label] = {"median_wall_s": statistics.median(walls), "best_wall_s": min(walls),
                          "median_cpu_s": statistics.median(cpus), "heavy_imports": heavy,
                          "runs": a.repeat}
        r = results[label]
        print(f"{label:10s} {r['median_wall_s']:12.3f} {r['best_wall_s']:10.3f} "
              f"{r['median_cpu_s']:11.3f}  {heavy or 'none'}")
        if a.importtime:
            for cum, name in importtime(args):
                print(f"    {cum / 1e3:8.1f} ms  {name}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"load_average": os.getloadavg()[0], "target_s": TARGET_S,
                       "commands": results}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
