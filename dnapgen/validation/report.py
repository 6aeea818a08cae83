"""Validation report: is this population human? (method note, section 1; paper Figs. 2, 6-8).

A population (generated, or read back through an exporter's ``read``) and/or recorded trials
(read through the reader components, preprocessed by :func:`dnapgen.fit.preprocess`) are put
on a common representation, :class:`TraceSet`: arrays ``(n_trials, n_samples)`` (population
axis first) of displacement, velocity and acceleration on a uniform 500 Hz grid from movement
onset (``t = 0``), NaN after each trial's end, plus per-trial quantities (task, MT, end of the
ballistic phase ``t_b``, ballistic limit ``alpha``, velocity at the hand-over). Every metric is
a vectorised function of a TraceSet, so the same code measures simulated and real trials.

Characteristics (method note, section 1) and how they are measured here:

C1 acceleration: per trial the largest jump of acceleration between consecutive 500 Hz samples
   relative to the trial's peak |acceleration| (whole movement); the correlation of the
   acceleration over the ballistic phase ``[0, t_b]`` with the least-squares one-period sine
   ``A sin(2 pi t / t_b) + B cos(2 pi t / t_b) + C``; the ratio of the acceleration period
   (onset to peak velocity) to the deceleration period (peak velocity to ``t_b``).
C2 uniqueness: per task, pairwise RMS distance between displacement trajectories (each held
   at its final value after it ends), the minimum relative to D, and the count of exactly
   identical trials.
C3 positional variance: per task, the variance over trials of the position at time t (each
   trial held at its end point after it ends; for recordings the position along the axis
   with the target centre at D, since their start points scatter around the previous
   target); its peak over its endpoint value (the variance of the final positions) and the
   peak time over the task's median MT.
C4 velocity (ballistic phase ``[0, t_b]``): share of single-peaked traces (no rise or fall
   against the trend larger than 5 % of the peak velocity), skewness of v(t) read as a
   distribution over t, time-to-peak over ``t_b``.
C5 Fitts' law: least squares of the per-task mean MT on ID (a, b, r^2), throughput (mean over
   tasks of ID / mean MT, bit/s), relative spread of the mean MT across D at equal ID.
C6 temporal variability: coefficient of variation of MT per task, MT percentiles.
Energy: the balance of method note section 5 along every ballistic phase (the profile's psi
   from the manifest; plants that give their stored energy and dissipated power, see
   :class:`dnapgen.interfaces.Plant`).
Hand-over: velocity at the end of the ballistic phase over ``alpha / t_b``; share of stalled
   trials.

MT is the trial's movement time as the generator defines it (onset to selection, the
recorded latency before onset included as a dwell) and, for recordings, the trial duration
(GoFitts: selection to selection), the quantity the profile's timing was calibrated on; the
timing metrics (C5, C6, MT tests) use every recorded trial read, also those whose k_f could
not be detected. ``t_b`` is the engine's ballistic phase for simulated trials and onset to
k_f (:func:`dnapgen.fit.preprocess`, robust rules) for recorded ones.

Every threshold, with the reason for its value, is in :data:`THRESHOLDS`; each
characteristic's object in ``metrics.json`` repeats the threshold it was held to.

This module runs the report (:func:`make_report`); the parts live beside it in
:mod:`dnapgen.validation`: ``thresholds``, ``traces`` (TraceSet and its adapters),
``metrics``, ``inputs`` (reading or generating the population), ``nominal``, ``figures`` and
``markdown``. Their public names are importable from here too (``dnapgen.report``).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DnapgenError, RecordingError
from ..validate import positive, whole
from .figures import (_plt, _save, _task_order, fig_dnap, fig_fitts, fig_mt_hist,  # noqa: F401
                      fig_speed_traces, fig_trajectories, fig_variance, fig_velocity)
from .inputs import _manifest_profile, load_run  # noqa: F401
from .markdown import (_motion_markdown, key_figures, recording_sampling,  # noqa: F401
                       sampling_note, threshold_text, verdict_lines, write_markdown)
from .metrics import (c1_per_trial, c4_per_trial, characteristics, comparison,  # noqa: F401
                      energy_residual, fitts, handover_ratio, metric_c1, metric_c2, metric_c3,
                      metric_c4, metric_c5, metric_c6, metric_energy, metric_handover,
                      pairwise_min_distance, variance_curve)
from .nominal import eps_traces, nominal_trajectories  # noqa: F401
from .thresholds import CHARACTERISTICS, MAX_PER_TASK, RATE, THRESHOLDS  # noqa: F401
from .traces import (REQUIRED_SAMPLE_COLS, REQUIRED_TRIAL_COLS, TraceSet,  # noqa: F401
                     _population_traces, from_population, recorded_traceset, task_index,
                     task_label)



REPORT_STEPS = 10  # progress units of make_report: its stages, weighted by their usual cost


REPORT_FORMAT = "dnapgen-report"
"""``metrics.json``'s ``format``: how ``report --force`` recognises a report directory."""


def owns_report(path) -> bool:
    """Whether directory ``path`` is a report (metrics.json of this format) holding nothing
    but metrics.json, report.md and the figures metrics.json lists."""
    from ..outputs import only_files, read_json_marker
    m = read_json_marker(Path(path) / "metrics.json")
    if m is None or m.get("format") != REPORT_FORMAT:
        return False
    figs = m.get("figures", [])
    if not (isinstance(figs, list) and all(isinstance(f, str) and "/" not in f for f in figs)):
        return False
    return only_files(path, {"metrics.json", "report.md", *figs})


def make_report(out, run=None, *, recordings=(), trials=200, seed=0, tasks=None, rate=RATE,
                fmt=None, reader=None, scale=None, unit=None, fig_trials=2000, force=False,
                manager=None, command=None, population=None, run_unit=None,
                progress=None) -> dict:
    """Write ``metrics.json``, ``report.md`` and the PNG figures to the directory ``out``.

    ``run``: an exported population (CSV directory, Parquet dataset, ... read back through
    its exporter's ``read``) or a profile name/path generated with ``trials`` per task,
    ``seed``, ``tasks`` and ``rate``; or ``population=(trials, samples, manifest)`` directly.
    ``recordings``: recording files (read with the reader components, preprocessed by
    :func:`dnapgen.fit.preprocess`, displacement times ``scale``: by default the run's
    profile's fit scale, else 1). Returns the metrics dictionary.
    """
    from ..fit import DEFAULTS, read_recordings
    from ..outputs import Output
    from ..components import make_corrector, make_plant
    from ..generate import generate
    from ..plugins import get_manager

    plt = _plt()
    manager = manager or get_manager()
    recordings = list(recordings or ())
    if run is None and population is None and not recordings:
        raise DnapgenError("nothing to report on: give a population/profile RUN and/or "
                           "--recordings FILE")
    for f in recordings:  # fail before generating anything
        if not Path(f).is_file():
            raise RecordingError(f"recording {str(f)!r} does not exist or is not a file")
    fig_trials = whole(fig_trials, "fig_trials", minimum=0)
    atomic = Output(out, is_dir=True, force=force, owned=owns_report,
                    inputs=[run, *recordings] if run is not None else recordings)
    tick = progress.update if callable(getattr(progress, "update", None)) else (lambda *a: None)
    steps = REPORT_STEPS
    try:
        desc = None
        tick(0, steps, "reading or generating the population")
        if population is not None:
            tr_df, sa_df, manifest = population
            desc = "population given in memory"
        elif run is not None:
            tr_df, sa_df, manifest, desc = load_run(run, trials=trials, seed=seed, tasks=tasks,
                                                    rate=rate, fmt=fmt, manager=manager,
                                                    unit=run_unit)
        else:
            tr_df = sa_df = manifest = None
        prof = _manifest_profile(manifest) if manifest else None
        plant_spec = (manifest or {}).get("plant") or {"name": manager.default("plant").name,
                                                        "params": {}}
        sim = (from_population(tr_df, sa_df, manifest, label="simulated", max_per_task=MAX_PER_TASK)
               if tr_df is not None else None)

        rec = None
        rec_info = None
        tick(1, steps, "reading the recordings")
        if recordings:
            plant = make_plant(manager, plant_spec["name"], plant_spec.get("params", {}))
            prov = prof.provenance if prof is not None else {}
            if scale is None:
                scale = float(prov.get("scale", 1.0))
            scale = positive(scale, "scale")
            unit = unit or (prof.unit if prof is not None and scale != 1.0 else
                            ("recording unit" if scale == 1.0 else "scaled unit"))
            opts = {k: v for k, v in (prov.get("options") or {}).items() if k in DEFAULTS}
            files = read_recordings(recordings, manager, reader)
            rec = recorded_traceset(files, plant, scale=scale, unit=unit, options=opts)
            rec_info = {"files": [str(f[0]) for f in files], "readers": [f[1] for f in files],
                        "trials_used": rec.n, "trials_skipped": rec.skipped,
                        "skipped": rec.skipped_messages[:20], "scale": scale, "unit": unit,
                        "plant": plant_spec, "sampling": recording_sampling(files, scale),
                        "cutoff_hz": float(opts.get("cutoff", DEFAULTS["cutoff"]))}
            if sim is not None and not np.any(task_index(rec.tasks, np.array([t[0] for t in sim.tasks]),
                                                         np.array([t[1] for t in sim.tasks])) >= 0):
                warnings.warn("no recorded task matches a simulated task (D, W); check --scale "
                              f"(used {scale:g})", stacklevel=2)

        tick(2, steps, "metrics")
        result = {"dnapgen_version": __version__, "command": command, "run": desc,
                  "recordings": rec_info, "grid_rate_hz": RATE, "thresholds": THRESHOLDS,
                  "trajectories_per_task_max": MAX_PER_TASK,
                  "population_trials": getattr(sim, "n_total", None),
                  "population_trials_with_trajectories": sim.n if sim is not None else None}
        ref_iqr = ref_src = jump_ref = jump_src = None
        rec_metrics = None
        if rec is not None:
            jump_ref = float(np.nanmax(c1_per_trial(rec)["max_jump_rel"]))
            jump_src = "recordings"
            rec_metrics = characteristics(rec, None, None, None, jump_ref, jump_src)
            ref_iqr, ref_src = rec_metrics["handover"]["iqr"], "recordings"
        elif prof is not None:
            h = prof.diagnostics.get("handover_velocity_ratio", {})
            if h.get("recorded_iqr"):
                ref_iqr, ref_src = list(h["recorded_iqr"]), "profile fit diagnostics"
            j = prof.diagnostics.get("recorded_accel_jump", {})
            if isinstance(j, dict) and j.get("max") is not None:
                jump_ref, jump_src = float(j["max"]), "profile fit diagnostics"
        if sim is not None:
            result["population"] = characteristics(sim, (tr_df, sa_df, manifest), ref_iqr, ref_src,
                                                   jump_ref, jump_src, manager=manager)
        result["recorded"] = rec_metrics
        nominal = plant_obj = corr = None
        if sim is not None and prof is not None:
            plant_obj = make_plant(manager, plant_spec["name"], plant_spec.get("params", {}))
            corr = make_corrector(manager, prof.corrector["name"], prof.corrector.get("settings", {}))
            nominal = nominal_trajectories(prof, plant_obj, corr, sim.tasks)
        result["comparison"] = (comparison(sim, rec, nominal)
                                if (sim is not None and rec is not None) else None)
        if sim is not None:
            failed = [k for k, v in result["population"].items() if v.get("pass") is False]
            result["summary"] = {"population_pass": not failed, "failed": failed}
        mo = _motion(tr_df, sa_df, files if recordings else None, scale)
        result["motion"] = mo["result"]
        if rec_metrics is not None:
            rfailed = [k for k, v in rec_metrics.items() if v.get("pass") is False]
            result.setdefault("summary", {}).update(recorded_pass=not rfailed,
                                                    recorded_failed=rfailed)
        result["verdict"] = verdict_lines(result)

        # figures
        tick(4, steps, "figures")
        tmp = atomic.tmp
        figures = []
        L = (prof.dnap.psi.size - 1) if prof is not None else int(DEFAULTS["L"])
        if prof is not None or rec is not None:
            fig_dnap(plt, tmp / "dnap.png", prof.dnap.psi if prof is not None else None, rec, L)
            figures.append(("dnap.png", "DNAP"))
        fig_trajectories(plt, tmp / "trajectories.png", sim, rec, nominal)
        figures.append(("trajectories.png", "Mean trajectories per task"))
        base = sim if sim is not None else rec
        # Figs. 7 and 8 on one task: the highest-ID task (recorded too, if any)
        ks = _task_order(base)
        if rec is not None and sim is not None:
            ks = [k for k in ks if task_index(rec.tasks, np.array([base.tasks[k][0]]),
                                              np.array([base.tasks[k][1]]))[0] >= 0] or ks
        kf = max(ks, key=lambda k: (np.log2(2 * base.tasks[k][0] / base.tasks[k][1]), base.tasks[k][0]))
        task = base.tasks[kf]
        sim_var, n_var = None, 0
        traces = None
        if sim is not None:
            if prof is not None and fig_trials > 0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    big = generate(prof, tasks=[task], trials=fig_trials,
                                   seed=int((manifest or {}).get("seed", seed)),
                                   plant=plant_spec["name"], plant_params=plant_spec.get("params", {}),
                                   allow_plant_mismatch=True, manager=manager)
                bts = from_population(big.trials, big.samples, big.manifest)
                sim_var, n_var = variance_curve(bts, np.ones(bts.n, bool)), bts.n
                traces = eps_traces(prof, plant_obj, corr, task)
            else:
                sel = sim.task == kf
                sim_var, n_var = variance_curve(sim, sel), int(sel.sum())
                traces = _population_traces(sim, sel)
            result["figure_7"] = {"task": task_label(*task), "simulated_trials": n_var,
                                  "simulated_peak_variance": float(sim_var.max()),
                                  "simulated_peak_time": float(np.argmax(sim_var) / RATE),
                                  "simulated_endpoint_variance": float(sim_var[-1])}
        tick(6, steps, "figures")
        fig_variance(plt, tmp / "variance.png", task, sim_var, n_var, rec, sim)
        figures.append(("variance.png", "Positional variance"))
        fig_velocity(plt, tmp / "velocity.png", task, traces, rec, base.unit)
        figures.append(("velocity.png", "Velocity traces"))
        tick(8, steps, "figures")
        fig_fitts(plt, tmp / "fitts.png", sim, rec)
        figures.append(("fitts.png", "Fitts' law"))
        fig_mt_hist(plt, tmp / "mt_hist.png", sim, rec)
        figures.append(("mt_hist.png", "MT histograms"))
        fig_speed_traces(plt, tmp / "speed_traces.png", mo)
        figures.append(("speed_traces.png", "Speed traces, recorded vs generated"))
        from ..report2d import markdown as markdown_2d, report_section
        sec2d = report_section(prof, files if recordings else None, scale if recordings else 1.0,
                               int((manifest or {}).get("seed", seed)))
        if sec2d is not None:
            result["pointing_2d"] = sec2d
        result["figures"] = [f[0] for f in figures]
        result["format"] = REPORT_FORMAT
        (tmp / "metrics.json").write_text(json.dumps(_jsonable(result), indent=1, allow_nan=False) + "\n")
        write_markdown(tmp / "report.md", result, figures)
        with open(tmp / "report.md", "a") as fh:  # the motion section, after the rest
            fh.write("\n" + _motion_markdown(result["motion"]))
        if sec2d is not None:
            with open(tmp / "report.md", "a") as f:
                f.write("\n" + markdown_2d(sec2d))
        atomic.commit()
        tick(steps, steps, "done")
    except BaseException:
        atomic.abort()
        raise
    return result


def _motion(tr_df, sa_df, files, scale):
    """Motion metrics (:mod:`dnapgen.motion`) of the population and of the recordings,
    side by side per task and overall (thresholds relative to the recorded subject), and
    the speed traces for the figure."""
    from .. import motion

    out = {"result": None, "sim": None, "rec": None}
    res = {}
    if tr_df is not None:
        X, nv, D, W, tg = motion.from_population(tr_df, sa_df)
        per = motion.measure(X, nv, D=D, W=W, target=tg)
        res["generated"] = motion.summary(per, D, W)
        out["sim"] = (per, D, W)
    if files:
        trials = [t for f in files for t in f[2]]
        X, nv, D, W, tg = motion.from_recorded(trials, float(scale or 1.0))
        per = motion.measure(X, nv, D=D, W=W, target=tg)
        res["recorded"] = motion.summary(per, D, W)
        out["rec"] = (per, D, W)
    if "generated" in res and "recorded" in res:
        res["comparison"] = motion.compare(res["recorded"], res["generated"])
    for k in ("generated", "recorded"):  # JSON: task keys as "D,W"
        if k in res:
            res[k] = {"overall": res[k]["overall"],
                      "tasks": {f"{d:g},{w:g}": v for (d, w), v in res[k]["tasks"].items()}}
    out["result"] = res or None
    return out

def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x
