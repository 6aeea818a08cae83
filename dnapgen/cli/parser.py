"""The command line's argument parser: every command, its options and their types."""

from __future__ import annotations

import argparse

from .. import __version__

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


def _whole_at_least(lo):
    """An argparse type: a whole number >= ``lo``, with a one-line message otherwise."""
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {lo}")
        return v
    return parse


_posint = _whole_at_least(1)
_nonneg = _whole_at_least(0)


def add_subject_args(g, *, alone, per):
    """``--subjects/--subject/--source/--spread``, shared by the commands that generate
    synthetic subjects; ``alone`` says what subject K alone reproduces, ``per`` what
    ``--trials`` counts per subject."""
    g.add_argument("--subjects", type=_posint, default=None, metavar="N",
                   help="N synthetic subjects drawn from the profile's knot statistics "
                        f"(subject seeds derive from --seed); {per}")
    g.add_argument("--subject", type=_nonneg, default=None, metavar="K",
                   help=f"synthetic subject K alone, with exactly the {alone} it has in the "
                        "--subjects population of the same --seed (trial ids included)")
    g.add_argument("--source", default=None,
                   help="subject source with --subjects (default: the registry's default source)")
    g.add_argument("--spread", type=float, default=1.0,
                   help="with --subjects: factor on the between-subject knot SDs (default 1)")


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

    from .point import add_point_parser
    add_point_parser(sub, _task, _posint, _nonneg, _rate, add_subject_args)

    g = sub.add_parser("generate", help="generate a population and export it")
    g.add_argument("--profile", default="default", help="shipped profile name or JSON path")
    g.add_argument("--task", action="append", type=_task, metavar="D,W",
                   help="target distance and width in the profile unit (repeatable); "
                        "default: the profile's calibrated tasks")
    g.add_argument("--unit", default=None,
                   help="displacement unit of --task and of the output: the profile's own "
                        "(default; rad for the shipped default), another of its family "
                        "(angles rad, deg, mrad, turn; lengths m, cm, mm), or "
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
    add_subject_args(g, alone="trials", per="--trials per subject per task")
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
    f.add_argument("--cutoff", type=float, default=18.0, help="low-pass cut-off, Hz (default 18)")
    f.add_argument("--order", type=int, default=9, help="Butterworth order (default 9)")
    f.add_argument("--onset-frac", type=float, default=0.05, help="onset threshold, share of the peak acceleration (default 0.05)")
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
