"""``dnapgen report``: the validation report of a population and/or recordings."""

from __future__ import annotations

import sys

from ..errors import DnapgenError

def run(args, manager, command) -> int:
    from ..generate import Progress
    from ..report import make_report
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


def _check_report(args, manager):
    """The report holds its simulated population (and the variance figure's) in memory."""
    from pathlib import Path
    from ..generate import Plan
    from ..validate import check_resources
    run = args.run
    from ..profile import shipped_profiles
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
