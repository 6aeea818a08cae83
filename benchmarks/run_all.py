"""All benchmarks in one table (run by hand, never a timed test).

    python benchmarks/run_all.py            # full: ~10+ min (exporters too)
    python benchmarks/run_all.py --quick    # ~2 min
    python benchmarks/run_all.py --no-export

Runs ``bench_engine.run`` (accuracy against the per-trial solve_ivp reference, engine
throughput, ratio to the reference measured in the same run, peak RSS against trials) and,
when ``benchmarks/bench_export.py`` is present, its ``main`` (exporters against their bare
libraries, peak RSS of streamed Parquet runs), then prints ONE markdown table with every
figure, its target and whether it is met. ``--json FILE`` also saves the raw results;
``--from-json FILE`` renders a saved run again; ``--docs`` writes the table into
``docs/benchmarks.md``, so the published figures are always one run's output.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib.util  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks import bench_engine  # noqa: E402

QUICK_EXPORT = "--rss-trials 2000 20000 --throughput-trials 50 --repeat 2"


def run_export(args_str: str | None):
    path = HERE / "bench_export.py"
    if not path.exists():
        return None, "benchmarks/bench_export.py not present"
    spec = importlib.util.spec_from_file_location("bench_export", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            res = mod.main(shlex.split(args_str) if args_str else [])
    except Exception as exc:  # report, do not lose the engine figures
        return None, f"bench_export failed: {type(exc).__name__}: {exc}"
    return res, None


def fmt(x, unit=""):
    if isinstance(x, str):
        return x
    if abs(x) >= 1e6:
        return f"{x / 1e6:,.2f} M{unit}"
    if abs(x) >= 1e4:
        return f"{x:,.0f}{unit}"
    if abs(x) >= 100:
        return f"{x:,.0f}{unit}"
    if abs(x) >= 0.01:
        return f"{x:.3g}{unit}"
    return f"{x:.2e}{unit}"


def table(eng, exp, exp_note):
    rows = []

    def add(group, figure, value, target="", met=None):
        rows.append((group, figure, value, target, "" if met is None else ("yes" if met else "NO")))

    a = eng["accuracy"]
    add("accuracy", f"max abs(theta err)/alpha, ballistic ({a['trials']} trials)",
        fmt(a["max_err_ballistic"]), "<= 1e-5", a["max_err_ballistic"] <= 1e-5)
    add("accuracy", "max abs(theta err)/alpha, corrective", fmt(a["max_err_corrective"]),
        "<= 1e-5", a["max_err_corrective"] <= 1e-5)
    add("accuracy", "max abs(t_ballistic err)", fmt(a["max_err_t_ballistic_s"], " s"))
    add("accuracy", "max abs(omega err)/alpha at the switch", fmt(a["max_err_omega_switch"], " /s"))
    if a["mismatched_sample_counts"]:
        add("accuracy", "trials with a different sample count (skipped)",
            str(a["mismatched_sample_counts"]))
    add("reference", "per-trial solve_ivp DOP853 rtol 1e-12", fmt(a["ref_ms_per_trial"], " ms/trial"))
    add("reference", "trials/s (CPU)", fmt(a["ref_trials_per_s"]))
    add("reference", "samples/s (CPU)", fmt(a["ref_samples_per_s"]))
    add("reference", "mean RHS evaluations per trial", fmt(a["ref_mean_nfev"]))
    for name, r in eng["engine"].items():
        if name == "split":
            continue
        add("engine", f"{name}: {r['trials']} trials, {r['samples']:,} samples, CPU best / median",
            f"{r['cpu_best_s']:.3f} s / {r['cpu_median_s']:.3f} s")
        add("engine", f"{name}: trials/s (best; median)",
            f"{fmt(r['trials_per_s'])} ({fmt(r['trials_per_s_median'])})")
        add("engine", f"{name}: output samples/s, 500 Hz, 7 columns (best; median)",
            f"{fmt(r['samples_per_s'])} ({fmt(r['samples_per_s_median'])})", ">= 20 M",
            r["samples_per_s"] >= 20e6)
    sp = eng["engine"]["split"]
    b = eng["engine"]["batch"]
    tot = b["cpu_best_s"]
    add("engine", "parts, alone: ballistic integration (engine.ballistic, no samples)",
        f"{sp['ballistic_cpu_s']:.3f} s ({100 * sp['ballistic_cpu_s'] / tot:.0f} %)")
    add("engine", f"parts, alone: corrector reference on the {sp['reference_samples']:,} "
        "corrective samples (plugin)",
        f"{sp['reference_cpu_s']:.3f} s ({100 * sp['reference_cpu_s'] / tot:.0f} %; "
        f"{1e9 * sp['reference_cpu_s'] / sp['reference_samples']:.0f} ns/sample)")
    add("engine", "parts, alone: first touch of the fresh output columns (page faults)",
        f"{sp['alloc_cpu_s']:.3f} s ({100 * sp['alloc_cpu_s'] / tot:.0f} %)")
    rest = tot - sp["ballistic_cpu_s"] - sp["reference_cpu_s"] - sp["alloc_cpu_s"]
    add("engine", "parts: the rest (ballistic samples, plan, torque, assembly)",
        f"{rest:.3f} s ({100 * rest / tot:.0f} %)")
    g = eng["generate"]
    add("generate", f"Plan.iter_chunks in memory ({g['trials']} trials, chunks of "
        f"{bench_engine.CHUNK}): trials/s; samples/s",
        f"{fmt(g['trials_per_s'])}; {fmt(g['samples_per_s'])}")
    add("ratio", "engine / reference trials/s (batch)", fmt(eng["ratio_trials_per_s"], "x"),
        ">= 1000x", eng["ratio_trials_per_s"] >= 1000)
    add("ratio", f"engine / reference trials/s (chunks of {bench_engine.CHUNK})",
        fmt(eng["ratio_trials_per_s_chunked"], "x"), ">= 1000x",
        eng["ratio_trials_per_s_chunked"] >= 1000)
    for r in eng["rss"]:
        add("memory", f"peak RSS, generate {r['mode']} ({r['trials']:,} trials, "
            f"{r['samples']:,} samples; after imports {r['rss_after_import_mb']:.0f} MB)", f"{r['peak_rss_mb']:.0f} MB")
    if exp is None:
        add("export", "exporters", exp_note or "not run")
    else:
        for r in exp.get("rss", []):
            add("export", f"peak RSS, streamed Parquet ({r['trials']:,} trials, "
                f"{r['samples']:,} samples)", f"{r['peak_rss_mb']:.0f} MB", "<= 1 GB (1 M trials)",
                r["peak_rss_mb"] <= 1024)
        for r in exp.get("throughput", []):
            bare = r.get("bare_samples_per_s")
            if not r.get("bare") or bare is None or bare != bare:  # no bare library (NaN)
                add("export", f"{r['exporter']}: samples/s", fmt(r["exporter_samples_per_s"]))
                continue
            add("export", f"{r['exporter']}: samples/s (bare {r['bare']}: "
                f"{fmt(bare)})", fmt(r["exporter_samples_per_s"]),
                ">= 80 % of bare", r["ratio"] >= 0.8)
            add("export", f"{r['exporter']}: exporter / bare", f"{100 * r['ratio']:.0f} %")
    out = ["| group | figure | value | target | met |", "|---|---|---|---|---|"]
    out += [f"| {g} | {f} | {v} | {t} | {m} |" for g, f, v, t, m in rows]
    return "\n".join(out)


DOCS = HERE.parent / "docs" / "benchmarks.md"
BEGIN, END = "<!-- run_all:begin -->", "<!-- run_all:end -->"


def render(res: dict) -> str:
    """The heading line and the table of one run's raw results (``--json`` output)."""
    m = res["engine"]["machine"]
    head = (f"`{res['command']}` ({res.get('date', 'undated')}) - {m['cpus']} CPUs, Python "
            f"{m['python']}, numpy {m['numpy']}, load average at start {m['load_avg'][0]:.1f}, "
            f"one thread, CPU-time rates, {res['wall_s']:.0f} s")
    return head + "\n\n" + table(res["engine"], res["export"], res.get("export_note"))


def write_docs(text: str, path: Path = DOCS) -> None:
    """Replace the generated block of ``docs/benchmarks.md`` (between its markers) by ``text``."""
    doc = path.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{path}: markers {BEGIN} / {END} not found")
    pre, rest = doc.split(BEGIN, 1)
    post = rest.split(END, 1)[1]
    path.write_text(f"{pre}{BEGIN}\n{text}\n{END}{post}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-export", action="store_true")
    ap.add_argument("--export-args", default=None,
                    help=f"arguments for bench_export.py (default: its own; --quick: {QUICK_EXPORT!r})")
    ap.add_argument("--json", default=None, help="also write the raw results to this file")
    ap.add_argument("--from-json", default=None,
                    help="render the table of an earlier run's --json file instead of running")
    ap.add_argument("--docs", action="store_true",
                    help="write the table into docs/benchmarks.md (between its markers)")
    args = ap.parse_args(argv)
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
    else:
        t0 = time.perf_counter()
        eng = bench_engine.run(quick=args.quick,
                               log=lambda *a: print(*a, file=sys.stderr, flush=True))
        if args.no_export:
            exp, note = None, "skipped (--no-export)"
        else:
            print("exporters: benchmarks/bench_export.py ...", file=sys.stderr, flush=True)
            exp, note = run_export(args.export_args if args.export_args is not None
                                   else (QUICK_EXPORT if args.quick else None))
        given = [a for a in (argv if argv is not None else sys.argv[1:])
                 if a not in ("--docs",)]
        res = dict(engine=eng, export=exp, export_note=note, wall_s=time.perf_counter() - t0,
                   command=("python benchmarks/run_all.py " + " ".join(given)).strip(),
                   date=time.strftime("%Y-%m-%d"))
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=1, default=float))
    text = render(res)
    print(text)
    if args.docs:
        write_docs(text)


if __name__ == "__main__":
    main()
