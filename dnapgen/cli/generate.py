"""``dnapgen generate``: a population through an exporter, in-process or on a Dask cluster."""

from __future__ import annotations

import os
import signal
import sys

from ..errors import DnapgenError

def run(args, manager, command) -> int:
    from ..export import write_chunks
    from ..generate import Plan, Progress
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
    from ..generate import warn_if_plan_stalls
    warn_if_plan_stalls(plan, counts.get("stalled", 0))
    return 0


def _out_dir(out):
    """The directory an output goes into, if it is one this process may write (else None:
    the output seam reports what is wrong with it)."""
    from pathlib import Path
    d = Path(os.path.abspath(str(out).rstrip("/") or str(out))).parent
    return d if d.is_dir() and os.access(d, os.W_OK | os.X_OK) else None


def _check_generate(args, plan, manager):
    """Memory, disk and time of the run, before any work (one line with the estimate)."""
    from ..export import choose_exporter
    from ..validate import DEFAULT_BYTES_PER_SAMPLE_ON_DISK, check_resources
    comp = choose_exporter(args.out, args.format, manager)
    check_resources(plan, chunk_trials=args.chunk_size, what="this run", out_dir=_out_dir(args.out),
                    bytes_per_sample=getattr(comp.obj, "bytes_per_sample",
                                             DEFAULT_BYTES_PER_SAMPLE_ON_DISK),
                    workers=args.workers or 0, accept_long=args.accept_long_run)


def _check_subject_count(n, out):
    from ..validate import check_items
    # measured: a drawn subject profile is ~6.6 kB of JSON, ~210 kB of peak memory while
    # the subjects are drawn and held
    check_items(n, memory_each=250_000, disk_each=8_000, what="subjects",
                out_dir=_out_dir(out) if out is not None else None)


def _options(pairs, flag="--exporter-option"):
    """NAME=VALUE pairs of ``flag`` as a dict; a name given twice is an error."""
    from ..interfaces import SOURCE_KEYWORDS
    out = {}
    for k, v in pairs:
        if flag == "--source-option" and k in SOURCE_KEYWORDS:
            raise DnapgenError(f"{k!r} is not a source option; use --{k}")
        if k in out:
            raise DnapgenError(f"option {k!r} is given twice; give it once with {flag}")
        out[k] = v
    return out


def _print_written(args, plan, name, counts):
    if not args.quiet:
        print(f"dnapgen: wrote {plan.n_trials} trials ({name}) to {args.out}", file=sys.stderr)
        print("dnapgen: trials by status: " + ", ".join(f"{k} {v}" for k, v in counts.items()),
              file=sys.stderr)


def _count_status(chunks, counts):
    """Pass chunks through, counting trials per status (ok, miss, stalled, timeout)."""
    from ..engine import STATUS
    import numpy as np
    tally = np.zeros(len(STATUS), np.int64)
    for c in chunks:
        tally += np.bincount(np.asarray(c.trials["status"], np.int64), minlength=len(STATUS))[:len(STATUS)]
        counts.update(zip(STATUS, tally.tolist()))
        yield c
    counts.update(zip(STATUS, tally.tolist()))


def _generate_distributed(args, plan, command, manager) -> int:
    from ..distributed import generate_distributed, partial_dir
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
