"""Command-line interface: ``dnapgen generate | fit | subjects | pool-knots | profiles | plugins | report``.

Bad input: one line on stderr naming the problem and the fix, exit status 2, no traceback.
SIGINT / SIGTERM: outputs under temporary names are removed, exit status 130 / 143.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import sys
import warnings

import numpy as np

from . import __version__
from .errors import _ON_CLI, DnapgenError, on_cli


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"dnapgen: error: {message} (see `{self.prog} --help`)\n")


def _task(text):
    try:
        D, W = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"task {text!r} must be D,W (two numbers)") from None
    return (D, W)


def _param(text):
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"plant parameter {text!r} must be NAME=VALUE")
    k, v = text.split("=", 1)
    try:
        return k.strip(), float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"plant parameter {text!r}: value must be a number") from None


def _option(text):
    if "=" not in text or not text.split("=", 1)[0].strip():
        raise argparse.ArgumentTypeError(f"option {text!r} must be NAME=VALUE")
    k, v = text.split("=", 1)
    return k.strip(), v.strip()


def _posint(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return v


def _nonneg(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return v


def _rate(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (Hz)") from None
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dnapgen", description="Human-like aimed movements (DNAP method).")
    p.add_argument("--version", action="version", version=f"dnapgen {__version__}")
    p.add_argument("--plugins-dir", metavar="DIR",
                   help="also load plugin .py files from DIR (or set DNAPGEN_PLUGINS_DIR)")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    from .pointing_cli import add_point_parser
    add_point_parser(sub, _task, _posint, _nonneg, _rate)

    g = sub.add_parser("generate", help="generate a population and export it")
    g.add_argument("--profile", default="default", help="shipped profile name or JSON path")
    g.add_argument("--task", action="append", type=_task, metavar="D,W",
                   help="target distance and width in the profile unit (repeatable); "
                        "default: the profile's calibrated tasks")
    g.add_argument("--unit", default=None,
                   help="displacement unit of --task and of the output: the profile's own "
                        "(default; rad for the shipped default), deg, mrad, m, cm, mm, or "
                        "'recording' (the unit the profile was fitted from, e.g. pixels); "
                        "conversions are exact")
    g.add_argument("--trials", type=_posint, default=10, help="trials per task (default 10)")
    g.add_argument("--seed", type=_nonneg, default=0, help="population seed (default 0)")
    g.add_argument("--rate", type=_rate, default=500.0, help="output rate, Hz (default 500)")
    g.add_argument("--chunk-size", type=_posint, default=2000,
                   help="trials per batch; bounds memory, never changes the output")
    g.add_argument("--plant", help="plant name (default: the profile's)")
    g.add_argument("--plant-param", action="append", type=_param, default=[], metavar="NAME=VALUE")
    g.add_argument("--allow-plant-mismatch", action="store_true",
                   help="generate with a plant other than the one the profile's DNAP was fitted "
                        "through (the DNAP is plant-specific; normally refit instead)")
    g.add_argument("--corrector", help="corrector name (default: the profile's)")
    g.add_argument("--out", required=True, help="output path: DIR/ (CSV) or a file/dir whose "
                                                "suffix names the format")
    g.add_argument("--format", help="exporter name, overriding the --out suffix")
    g.add_argument("--exporter-option", action="append", type=_option, default=[],
                   metavar="NAME=VALUE",
                   help="an option of the exporter (repeatable); `dnapgen plugins` lists "
                        "each exporter's options")
    g.add_argument("--force", action="store_true", help="replace an existing output")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    dg = g.add_mutually_exclusive_group()  # distributed runs (dnapgen.distributed, [dask] extra)
    dg.add_argument("--workers", type=_posint, metavar="N",
                    help="generate on a local Dask cluster of N worker processes, one "
                         "partition per --chunk-size trials (an exporter with partitions; "
                         "see `dnapgen plugins`)")
    dg.add_argument("--scheduler", metavar="ADDRESS",
                    help="generate on a running Dask cluster (e.g. tcp://HOST:8786); --out "
                         "must be on a filesystem shared with the workers")
    g.add_argument("--subjects", type=_posint, default=None, metavar="N",
                   help="generate over N synthetic subjects drawn from the profile's knot "
                        "statistics (subject seeds derive from --seed); trials per subject per task")
    g.add_argument("--subject", type=_nonneg, default=None, metavar="K",
                   help="generate synthetic subject K alone, with exactly the trials it has in "
                        "the --subjects population of the same --seed (trial ids included)")
    g.add_argument("--source", default=None,
                   help="subject source with --subjects (default: the registry's default source)")
    g.add_argument("--spread", type=float, default=1.0,
                   help="with --subjects: factor on the between-subject knot SDs (default 1)")
    g.add_argument("--accept-long-run", action="store_true",
                   help="start a run whose time estimate exceeds 24 h (memory and disk "
                        "limits still apply)")
    g.add_argument("--source-option", action="append", type=_option, default=[],
                   metavar="NAME=VALUE", help="with --subjects: an option of the source (repeatable)")
    g.add_argument("--resume", action="store_true",
                   help="with --workers/--scheduler: continue an interrupted run, reusing "
                        "partitions already written with the same seed and parameters")

    f = sub.add_parser("fit", help="fit a subject profile from recordings")
    f.add_argument("recordings", nargs="+", metavar="RECORDING")
    f.add_argument("--out", required=True, help="profile JSON to write")
    f.add_argument("--name", default=None, help="profile name (default: the --out stem)")
    f.add_argument("--plant", default=None, help="plant name (default: the registry's default plant)")
    f.add_argument("--plant-param", action="append", type=_param, default=[], metavar="NAME=VALUE")
    f.add_argument("--scale", type=float, default=None,
                   help="multiply recorded displacements by this (e.g. 0.0025: px -> rad); "
                        "without it the profile is in the recordings' own unit (with a warning)")
    f.add_argument("--unit", default=None, help="name of the unit after --scale (e.g. rad)")
    f.add_argument("--reader", default=None, help="reader name (default: by file suffix)")
    f.add_argument("--rules", choices=("robust", "literal"), default="robust",
                   help="onset and k_f detection rules (default robust)")
    f.add_argument("--cutoff", type=float, default=18.0, help="low-pass cut-off, Hz")
    f.add_argument("--order", type=int, default=9, help="Butterworth order")
    f.add_argument("--onset-frac", type=float, default=0.05, help="onset threshold / peak accel")
    f.add_argument("--dnap", choices=("knots", "mean"), default="knots",
                   help="DNAP recipe: the eight-knot spline through the landmarks of the "
                        "smoothed mean (default) or the smoothed mean itself")
    f.add_argument("--smooth", type=int, default=6,
                   help="binomial smoothing passes of the mean DNAP in zeta (default 6)")
    f.add_argument("--corrector", default=None,
                   help="corrector to calibrate (its plugin's calibrate); default: the registry's default corrector")
    f.add_argument("--strict", action="store_true", help="a bad trial is an error, not a skip")
    f.add_argument("--force", action="store_true", help="replace an existing profile")
    f.add_argument("--quiet", action="store_true", help="no progress bar")

    _add_subject_parsers(sub)
    sub.add_parser("profiles", help="list shipped profiles")
    pl = sub.add_parser("plugins", help="JSON of plugins, their hooks and components "
                                        "(problems also on stderr)")
    pl.add_argument("--check", action="store_true",
                    help="exit with status 1 when any plugin is broken or an allow-list name "
                         "matches no plugin (for CI and install scripts)")
    _add_report_parser(sub)
    # also after the command, where a user adds it on the hint of an error message (the
    # value given before the command stays unless repeated after it)
    for cmd in sub.choices.values():
        cmd.add_argument("--plugins-dir", metavar="DIR", default=argparse.SUPPRESS,
                         help="also load plugin .py files from DIR (or set DNAPGEN_PLUGINS_DIR)")
    return p


def _add_subject_parsers(sub):
    s = sub.add_parser("subjects", help="write N synthetic subject profiles")
    s.add_argument("--from", dest="from_profile", default="default", metavar="PROFILE",
                   help="profile with knot statistics (shipped name or JSON path)")
    s.add_argument("--n", type=_posint, required=True, help="number of subjects")
    s.add_argument("--seed", type=_nonneg, default=0, help="population seed (default 0)")
    s.add_argument("--first", type=_nonneg, default=0, help="index of the first subject (default 0)")
    s.add_argument("--out", required=True, help="directory to write subject-KKK.json into")
    s.add_argument("--source", default=None,
                   help="subject source (default: the registry's default source)")
    s.add_argument("--spread", type=float, default=1.0,
                   help="factor on the knot SDs (widen > 1, narrow < 1; default 1)")
    s.add_argument("--source-option", action="append", type=_option, default=[],
                   metavar="NAME=VALUE",
                   help="an option of the subject source (repeatable), e.g. the knot "
                        "statistics it draws from; see the source's documentation")
    s.add_argument("--force", action="store_true", help="replace an existing directory")
    k = sub.add_parser("pool-knots", help="pool profiles' knot statistics across subjects")
    k.add_argument("profiles", nargs="+", metavar="PROFILE")
    k.add_argument("--out", required=True, help="pooled profile JSON to write")
    k.add_argument("--name", default=None, help="profile name (default: the --out stem)")
    k.add_argument("--force", action="store_true", help="replace an existing file")


def _add_report_parser(sub):
    r = sub.add_parser("report", help="validation report: metrics C1-C6, figures, summary")
    r.add_argument("run", nargs="?", metavar="RUN",
                   help="exported population (CSV dir, .parquet, ...) or a profile name/path")
    r.add_argument("--out", required=True, help="output directory (metrics.json, report.md, PNGs)")
    r.add_argument("--recordings", nargs="+", default=[], metavar="FILE",
                   help="recorded trials to report side by side (or alone, without RUN)")
    r.add_argument("--trials", type=_posint, default=200, help="trials per task when RUN is a profile")
    r.add_argument("--seed", type=_nonneg, default=0, help="seed when RUN is a profile")
    r.add_argument("--task", action="append", type=_task, metavar="D,W",
                   help="tasks when RUN is a profile (default: its calibrated tasks)")
    r.add_argument("--rate", type=_rate, default=500.0, help="rate when RUN is a profile, Hz")
    r.add_argument("--unit", default=None,
                   help="when RUN is a profile: its displacement unit for --task, the population "
                        "and the recordings (as `generate --unit`)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--format", help="exporter that wrote RUN (default: by suffix)")
    r.add_argument("--reader", help="recording reader (default: by file suffix)")
    r.add_argument("--scale", type=float, default=None,
                   help="multiply recorded displacements by this (default: the profile's fit scale)")
    r.add_argument("--fig-trials", type=_nonneg, default=2000,
                   help="simulated trials for the variance figure (default 2000)")
    r.add_argument("--force", action="store_true", help="replace an existing report directory")
    r.add_argument("--accept-long-run", action="store_true",
                   help="start a report whose time estimate exceeds 24 h")


def _on_signal(signum, frame):
    raise KeyboardInterrupt(signum)


def _interrupt_behind(exc):
    """The KeyboardInterrupt (SIGINT/SIGTERM) an exception was raised from, if any: a signal
    arriving inside C code that calls back into Python (numba loading its cache, say)
    surfaces as a SystemError, or as a PluginError wrapping one, raised from the interrupt."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _redeliver_swallowed_interrupt(hook, previous):
    """An interrupt raised inside a C callback (numba loading its cache calls back through
    ctypes) is printed as "Exception ignored" and lost; send the signal again so that it
    is raised once the callback has returned."""
    exc = hook.exc_value
    if (isinstance(exc, KeyboardInterrupt) and exc.args and isinstance(exc.args[0], int)
            and not isinstance(exc.args[0], bool)):
        os.kill(os.getpid(), exc.args[0])
        return
    previous(hook)


def main(argv=None) -> int:
    for s in (signal.SIGINT, signal.SIGTERM):  # from here on an interrupt cleans up outputs
        try:
            signal.signal(s, _on_signal)
        except ValueError:  # not the main thread: the caller's handlers stay
            pass
    if not getattr(sys.unraisablehook, "_dnapgen", False):
        previous = sys.unraisablehook

        def hook(h, previous=previous):
            _redeliver_swallowed_interrupt(h, previous)
        hook._dnapgen = True
        sys.unraisablehook = hook
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:
        return _interrupted(exc)


def _interrupted(exc) -> int:
    sig = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
    print("dnapgen: interrupted; no partial output was left", file=sys.stderr)
    return 128 + int(sig)


def _main(argv) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage errors exit 2, --help/--version exit 0
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return 2
    warnings.simplefilter("default")
    warnings.formatwarning = lambda m, c, *a, **k: f"dnapgen: warning: {m}\n"
    token = on_cli()
    from .export import COMMITTED
    n_committed = len(COMMITTED)
    try:
        try:
            return _run(args, argv)
        except Exception as exc:
            ki = _interrupt_behind(exc)
            if ki is None:
                raise
            raise ki from None
    except DnapgenError as exc:
        _end_progress_line()
        print(f"dnapgen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        _end_progress_line()
        sig = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
        done = COMMITTED[n_committed:]
        if done:  # the signal came after the output was renamed into place: it is whole
            print(f"dnapgen: output complete at {', '.join(str(p) for p in done)}; interrupted "
                  f"after it was written ({signal.Signals(sig).name}), so the exit status "
                  "says so, but the output stands complete", file=sys.stderr)
        else:
            print("dnapgen: interrupted; no partial output was left", file=sys.stderr)
        return 128 + int(sig)
    except BrokenPipeError:
        return 1
    except RecursionError:
        print("dnapgen: error: an input is nested too deeply to process; simplify it",
              file=sys.stderr)
        return 2
    except OverflowError as exc:
        print(f"dnapgen: error: a number is too large ({exc}); use values of a sensible size",
              file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, permission denied, ...: outputs were aborted
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"dnapgen: error: cannot write{where}: {exc.strerror or exc}; free space or "
              "choose another --out", file=sys.stderr)
        return 2
    finally:
        _ON_CLI.reset(token)


def _end_progress_line():
    gen = sys.modules.get("dnapgen.generate")  # a bar exists only if generate was imported
    if gen is not None:
        gen.end_progress_line()


def _inputs(args) -> list:
    """Paths the command reads, which no output of it may be, contain or lie inside."""
    found = [getattr(args, "plugins_dir", None)]
    for name in ("profile", "from_profile", "run"):
        found.append(getattr(args, name, None))
    for name in ("recordings", "profiles"):
        found.extend(getattr(args, name, None) or [])
    return [p for p in found if p is not None]


def _run(args, argv) -> int:
    from .outputs import reading

    with reading(*_inputs(args)):
        return _run_command(args, argv)


def _run_command(args, argv) -> int:
    from .plugins import get_manager

    command = "dnapgen " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    if args.command == "plugins":
        m = _lenient_manager(args.plugins_dir)
        desc = m.describe()
        print(json.dumps(desc, indent=1))
        problems = [f"plugin {d['name']!r} ({d['origin']}) is broken: {d['error']}"
                    for d in desc if d["status"] != "ok"]
        from .plugins import ENV_ALLOW
        problems += [f"{ENV_ALLOW} names {n!r}, which no installed plugin or plugin file has"
                     for n in m.unknown_allowed]
        for line in problems:
            print(f"dnapgen: {line}", file=sys.stderr)
        if problems:
            print(f"dnapgen: {len(problems)} plugin problem(s); the broken plugins' components "
                  "are not available", file=sys.stderr)
        return 1 if problems and args.check else 0
    if args.command == "profiles":  # reads the shipped files: no plugin is needed
        from .profile import load_profile, shipped_profiles
        for name, path in shipped_profiles().items():
            try:
                p = load_profile(path)
                print(f"{name:12s} {p.plant['name']:8s} {p.unit:5s} {p.description}")
            except DnapgenError as exc:
                print(f"{name:12s} INVALID: {exc}")
        return 0
    manager = get_manager(args.plugins_dir)
    if args.command == "fit":
        from pathlib import Path
        from .fit import fit_profile
        from .outputs import Output
        from .profile import owns_profile_file
        out = Path(args.out)
        atomic = Output(out, is_dir=False, force=args.force, owned=owns_profile_file,
                        inputs=args.recordings)
        scale, unit, unit_note = args.scale, args.unit, None
        if scale is None:
            from .units import RECORDING
            scale, unit = 1.0, unit or RECORDING
            unit_note = ("no --scale: fitted in the recordings' own displacement unit (pixels "
                         f"for GoFitts traces), named {unit!r}: this profile's D, W, alpha and "
                         "theta are in that unit; pass --scale K --unit NAME (e.g. --scale "
                         "0.0025 --unit rad) to fit in another unit")
        elif unit is None:
            unit = "rad"
            unit_note = (f"--scale {scale:g} without --unit: the profile's unit is named 'rad'; "
                         "pass --unit NAME if the scaled displacements are in another unit")
        try:
            profile = fit_profile(args.recordings, plant=args.plant,
                                  plant_params=dict(args.plant_param), scale=scale,
                                  unit=unit, name=args.name or out.stem, reader=args.reader,
                                  strict=args.strict, manager=manager, command=command,
                                  rules=args.rules, cutoff=args.cutoff, order=args.order,
                                  onset_frac=args.onset_frac, dnap=args.dnap, smooth=args.smooth,
                                  progress=not args.quiet,
                                  **({"corrector": args.corrector} if args.corrector else {}))
            if unit_note:  # said once the fit stands, so that a bad input stays one line
                warnings.warn(unit_note)
            atomic.tmp.write_text(profile.to_json())
            atomic.commit()
        except BaseException:
            atomic.abort()
            raise
        _print_fit(profile, manager)
        _check_fit_stalls(profile, manager)
        return 0
    if args.command == "point":
        from .pointing_cli import run_point
        return run_point(args, manager, command)
    if args.command == "generate":
        from .export import write_chunks
        from .generate import Plan, Progress
        if args.subjects:
            _check_subject_count(args.subjects, None)
        plan = Plan(args.profile, args.task, args.trials, args.seed, args.rate, args.plant,
                    dict(args.plant_param), args.corrector, args.allow_plant_mismatch, manager,
                    subjects=args.subjects, subject=args.subject, source=args.source,
                    spread=args.spread, unit=args.unit,
                    source_options=_options(args.source_option, "--source-option"))
        _check_generate(args, plan, manager)
        if args.workers or args.scheduler or args.resume:
            return _generate_distributed(args, plan, command, manager)
        prog = Progress(enabled=not args.quiet)
        counts = {}
        name = write_chunks(_count_status(plan.iter_chunks(args.chunk_size, prog), counts),
                            args.out, plan.manifest(command), fmt=args.format,
                            force=args.force, manager=manager,
                            options=_options(args.exporter_option) or None)
        _print_written(args, plan, name, counts)
        from .generate import warn_if_stalling
        warn_if_stalling(counts.get("stalled", 0), plan.n_trials, plan.profile.name,
                         plan.manifest()["plant"]["name"])
        return 0
    if args.command == "subjects":
        from .subjects import make_subjects, write_subjects
        _check_subject_count(args.n, args.out)
        subs = make_subjects(args.from_profile, args.n, args.seed, source=args.source,
                             manager=manager, spread=args.spread,
                             **_options(args.source_option, "--source-option"),
                             first=args.first)
        paths = write_subjects(subs, args.out, force=args.force)
        print(f"dnapgen: wrote {len(paths)} subject profiles to {args.out}", file=sys.stderr)
        return 0
    if args.command == "pool-knots":
        from pathlib import Path
        from .outputs import Output
        from .profile import owns_profile_file
        from .subjects import pool_profiles
        out = Path(args.out)
        atomic = Output(out, is_dir=False, force=args.force, owned=owns_profile_file,
                        inputs=args.profiles)
        try:
            pooled = pool_profiles(args.profiles, name=args.name or out.stem, command=command)
            atomic.tmp.write_text(pooled.to_json())
            atomic.commit()
        except BaseException:
            atomic.abort()
            raise
        print(f"dnapgen: pooled knot statistics of {len(args.profiles)} profiles into {out}",
              file=sys.stderr)
        return 0
    if args.command == "report":
        from .generate import Progress
        from .report import make_report
        run, recordings = _report_inputs(args.run, args.recordings, manager)
        args.run = run
        _check_report(args, manager)
        res = make_report(args.out, run, recordings=recordings, trials=args.trials,
                          seed=args.seed, tasks=args.task, rate=args.rate, fmt=args.format,
                          reader=args.reader, scale=args.scale, fig_trials=args.fig_trials,
                          force=args.force, manager=manager, command=command,
                          run_unit=args.unit,
                          progress=Progress("report", what="steps", enabled=not args.quiet))
        print(f"dnapgen: report in {args.out}: {' '.join(res['verdict'])}", file=sys.stderr)
        return 0
    return 2


def _out_dir(out):
    """The directory an output goes into, if it is one this process may write (else None:
    the output seam reports what is wrong with it)."""
    from pathlib import Path
    d = Path(os.path.abspath(str(out).rstrip("/") or str(out))).parent
    return d if d.is_dir() and os.access(d, os.W_OK | os.X_OK) else None


def _check_generate(args, plan, manager):
    """Memory, disk and time of the run, before any work (one line with the estimate)."""
    from .export import choose_exporter
    from .validate import DEFAULT_BYTES_PER_SAMPLE_ON_DISK, check_resources
    comp = choose_exporter(args.out, args.format, manager)
    check_resources(plan, chunk_trials=args.chunk_size, what="this run", out_dir=_out_dir(args.out),
                    bytes_per_sample=getattr(comp.obj, "bytes_per_sample",
                                             DEFAULT_BYTES_PER_SAMPLE_ON_DISK),
                    workers=args.workers or 0, accept_long=args.accept_long_run)


def _check_subject_count(n, out):
    from .validate import check_items
    # measured: a drawn subject profile is ~6.6 kB of JSON, ~210 kB of peak memory while
    # the subjects are drawn and held
    check_items(n, memory_each=250_000, disk_each=8_000, what="subjects",
                out_dir=_out_dir(out) if out is not None else None)


def _check_report(args, manager):
    """The report holds its simulated population (and the variance figure's) in memory."""
    from pathlib import Path
    from .generate import Plan
    from .validate import check_resources
    run = args.run
    from .profile import shipped_profiles
    is_profile = run is not None and (
        (Path(run).is_file() and Path(run).suffix.lower() == ".json")
        or (not Path(run).exists() and str(run) in shipped_profiles()))
    prof = run if is_profile else "default"
    if is_profile:
        plan = Plan(prof, args.task, args.trials, args.seed, args.rate, manager=manager)
        check_resources(plan, chunk_trials=plan.n_trials, what="the report's population",
                        accept_long=args.accept_long_run, memory_hint="lower --trials")
    if args.fig_trials:
        fig = Plan(prof, (args.task or None) and args.task[:1], args.fig_trials, args.seed,
                   args.rate, manager=manager)
        fig.trials_per_task = args.fig_trials
        fig.tasks = fig.tasks[:1]
        check_resources(fig, chunk_trials=args.fig_trials, what="--fig-trials",
                        accept_long=args.accept_long_run, memory_hint="lower --fig-trials")


def _options(pairs, flag="--exporter-option"):
    """NAME=VALUE pairs of ``flag`` as a dict; a name given twice is an error."""
    from .interfaces import SOURCE_KEYWORDS
    out = {}
    for k, v in pairs:
        if flag == "--source-option" and k in SOURCE_KEYWORDS:
            raise DnapgenError(f"{k!r} is not a source option; use --{k}")
        if k in out:
            raise DnapgenError(f"option {k!r} is given twice; give it once with {flag}")
        out[k] = v
    return out


def _check_fit_stalls(profile, manager, trials=40):
    """Simulate the fitted profile on its calibrated tasks (seed 0) and warn when it stalls
    often through its plant."""
    import warnings as _w
    from .generate import Plan, warn_if_stalling
    with _w.catch_warnings():
        _w.simplefilter("ignore")  # the plant's own warnings were shown by the fit
        plan = Plan(profile, trials=trials, seed=0, manager=manager)
        status = np.concatenate([c.trials["status"] for c in plan.iter_chunks(2000)])
    from .engine import STATUS
    warn_if_stalling(int(np.sum(status == STATUS.index("stalled"))), status.size, profile.name,
                     profile.plant["name"], advice=f"; {trials} trials per calibrated task, seed 0")


def _report_inputs(run, recordings, manager):
    """RUN and the recordings of `dnapgen report`, when RUN was written after
    --recordings (which takes every following word): the one word that is no recording
    (a directory, a profile .json, a file with an exporter's suffix) is RUN."""
    from pathlib import Path
    if run is not None or not recordings:
        return run, recordings
    out_suffixes = {sfx for c in manager.components["exporter"].values() for sfx in c.suffixes}
    rec_suffixes = {sfx for c in manager.components["reader"].values() for sfx in c.suffixes}

    def is_run(word):
        p = Path(word)
        suffix = p.suffix.lower()
        return (p.is_dir() or suffix == ".json" or suffix in out_suffixes - rec_suffixes)
    runs = [w for w in recordings if is_run(w)]
    if len(runs) > 1:
        raise DnapgenError(f"more than one population among --recordings ({', '.join(runs)}); "
                           "give one RUN, before --recordings")
    if runs:
        return runs[0], [w for w in recordings if w != runs[0]]
    return run, recordings


def _print_written(args, plan, name, counts):
    if not args.quiet:
        print(f"dnapgen: wrote {plan.n_trials} trials ({name}) to {args.out}", file=sys.stderr)
        print("dnapgen: trials by status: " + ", ".join(f"{k} {v}" for k, v in counts.items()),
              file=sys.stderr)


def _count_status(chunks, counts):
    """Pass chunks through, counting trials per status (ok, miss, stalled, timeout)."""
    from .engine import STATUS
    import numpy as np
    tally = np.zeros(len(STATUS), np.int64)
    for c in chunks:
        tally += np.bincount(np.asarray(c.trials["status"], np.int64), minlength=len(STATUS))[:len(STATUS)]
        counts.update(zip(STATUS, tally.tolist()))
        yield c
    counts.update(zip(STATUS, tally.tolist()))


def _generate_distributed(args, plan, command, manager) -> int:
    from .distributed import generate_distributed, partial_dir
    if not (args.workers or args.scheduler):
        raise DnapgenError("--resume continues a distributed run; give --workers N or "
                           "--scheduler ADDRESS as well")
    try:
        rep = generate_distributed(plan, args.out, workers=args.workers,
                                   scheduler=args.scheduler, chunk_size=args.chunk_size,
                                   fmt=args.format, force=args.force, resume=args.resume,
                                   plugins_dir=args.plugins_dir, command=command,
                                   quiet=args.quiet, manager=manager,
                                   options=_options(args.exporter_option) or None)
    except KeyboardInterrupt as exc:
        sig = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
        part = partial_dir(str(args.out).rstrip("/") or args.out)
        kept = (f"; partitions written so far are kept in {str(part)!r}: rerun with --resume"
                if part.exists() else "")
        print(f"dnapgen: interrupted{kept}", file=sys.stderr)
        return 128 + int(sig)
    if not args.quiet:
        print(f"dnapgen: wrote {rep.n_trials} trials ({rep.exporter}, {rep.partitions} "
              f"partitions: {len(rep.computed)} computed, {len(rep.reused)} reused) to "
              f"{args.out} in {rep.seconds:.1f} s", file=sys.stderr)
        print("dnapgen: trials by status: " + ", ".join(f"{k} {v}" for k, v in rep.status.items()),
              file=sys.stderr)
    return 0


def _lenient_manager(plugins_dir):
    """For `dnapgen plugins`: list healthy plugins even when one is broken."""
    from .plugins import Manager
    return Manager(plugins_dir, strict=False)


def _err(heldout):
    """Held-out ballistic-duration error, or why there is none."""
    e = heldout.get("median_abs_rel_error_t_ballistic")
    if e is None or e != e or e == float("inf"):
        return f"none ({heldout.get('stalled_share', 1):.0%} of held-out trials stall)"
    return f"{e:.3f}"


def _print_fit(p, manager):
    from .components import make_corrector
    from .interfaces import optional

    d = p.diagnostics
    c = d.get("corrector", {})
    print(f"profile {p.name!r}: {d['trials_used']} trials used, {d['trials_skipped']} skipped; "
          f"displacements in {p.unit!r}")
    print(f"  alpha_hat = {p.alpha_model.a:.4g} D^{p.alpha_model.b:.4g} + {p.alpha_model.c:.4g} ID"
          f"   r2 even {d['alpha_model']['r2_even']:.3f} odd {d['alpha_model']['r2_odd']:.3f}")
    print(f"  lam_hat   = {p.lam_model.d:.4g} ID^{p.lam_model.e:.4g} + {p.lam_model.f:.4g} D"
          f"   held-out t_ballistic error {_err(d['lam_model']['heldout'])}"
          f" (max tau / alpha: {_err(d['lam_model_alternative']['heldout'])})")
    print(f"  sigma_alpha {p.noise.sigma_alpha:.3f}  sigma_lambda {p.noise.sigma_lambda:.3f}"
          f"  (the subject's; {len(d.get('warnings', []))} warning(s) on stderr)")
    corrector = make_corrector(manager, p.corrector["name"], p.corrector["settings"])
    summary = optional(corrector, "summary")
    if summary is not None:
        for line in summary(c):
            print(f"  {line}")
    else:
        s = p.corrector["settings"]
        if s:
            items = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                              for k, v in s.items())
            print(f"  corrector {p.corrector['name']}: {items}")
    h = d["handover_velocity_ratio"]
    print(f"  hand-over velocity ratio: recorded median {h['recorded_median']:.2f} "
          f"IQR {h['recorded_iqr'][0]:.2f}-{h['recorded_iqr'][1]:.2f}, simulated {h['simulated_median']:.2f}")


if __name__ == "__main__":
    sys.exit(main())
