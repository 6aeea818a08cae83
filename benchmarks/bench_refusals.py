"""How fast oversized runs are refused (run by hand, not a test).

For each size argument beyond the machine, the time ``dnapgen.cli.main`` takes to refuse it
(in this process, after the imports, which every command pays first) and the wall time of
the whole ``dnapgen`` command in a subprocess; the one-line message with the estimate.

Usage::

    python benchmarks/bench_refusals.py
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = [
    ["generate", "--trials", str(10 ** 12), "--out", "o"],
    ["generate", "--trials", str(10 ** 12), "--workers", "1", "--out", "o.parquet"],
    ["generate", "--workers", "1000", "--trials", "10", "--out", "o.parquet"],
    ["generate", "--trials", "100000", "--chunk-size", str(10 ** 8), "--out", "o.parquet"],
    ["generate", "--trials", str(10 ** 8), "--out", "o.parquet"],
    ["report", "default", "--trials", str(10 ** 12), "--out", "r"],
    ["report", "default", "--fig-trials", str(10 ** 9), "--out", "r"],
    ["subjects", "--n", str(10 ** 9), "--out", "s"],
]


def main():
    from dnapgen.cli import main as cli
    exe = Path(sys.executable).with_name("dnapgen")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        here = os.getcwd()
        os.chdir(tmp)
        try:
            cli(["generate", "--trials", "1", "--out", "warm", "--quiet"])  # load the kernels
            for argv in CASES:
                err = io.StringIO()
                t0 = time.perf_counter()
                with contextlib.redirect_stderr(err):
                    rc = cli(argv)
                t_in = time.perf_counter() - t0
                t0 = time.perf_counter()
                p = subprocess.run([str(exe), *argv], capture_output=True, text=True)
                t_proc = time.perf_counter() - t0
                rows.append((" ".join(argv), rc, p.returncode, t_in, t_proc,
                             err.getvalue().strip().splitlines()[-1]))
        finally:
            os.chdir(here)
    t0 = time.perf_counter()
    subprocess.run([str(exe), "--version"], capture_output=True)
    t_start = time.perf_counter() - t0
    print("| arguments | rc (in process / command) | refusal in process, s | command wall, s | message |")
    print("|---|---|---|---|---|")
    for a, rc, rcp, ti, tp, msg in rows:
        print(f"| `{a}` | {rc} / {rcp} | {ti:.3f} | {tp:.2f} | {msg} |")
    print(f"\n`dnapgen --version` (start-up alone): {t_start:.2f} s")


if __name__ == "__main__":
    main()
