"""Conformance kit: exercise a plugin component against its contract
(:mod:`dnapgen.interfaces`) with expectations that do not come from the component itself.

Plain functions (no pytest needed); each raises :class:`ConformanceError` naming the failed
property and returns a list of the properties it checked. A plugin's own tests call them::

    from dnapgen.testing import check_plant, check_corrector, check_exporter
    def test_my_plant():
        check_plant(MyPlant, {"J": 0.1})

What is checked:

``check_plant``
    the contract's methods; ``params()`` rebuilds an equal plant; vectorised calls equal
    element-wise calls (bit for bit) and keep the input shape; ``inverse(forward(tau)) ==
    tau``; ``linear = True`` only when superposition holds; ``energy``/``dissipation`` (if
    given) balance the actuation power along a motion.
``check_corrector``
    the contract; settings rebuild an equal corrector and are JSON; ``plan`` on a batch of
    switch states gives end times after the switch; the reference starts from the switch
    state, its velocity and acceleration are the time derivatives of its displacement
    (central differences), a batch call equals per-trial calls bit for bit, and ``rest``
    (if given) holds exactly; ``for_subject`` (if given) keeps the settings at tempo 1 and
    keeps them inside the corrector's own limits in the far tail of a wide law.
``check_exporter``
    the contract; an output appears only on ``close`` and is complete, ``abort`` leaves
    nothing, an existing output is not replaced without ``force``; the bytes do not depend
    on the chunk size; ``read`` (if given) returns the population bit for bit.
``check_source``
    ``n`` profiles; subject ``k`` alone equals subject ``k`` among ``n``; the same seed gives
    the same subjects.
``check_reader``
    a recording reads as trials (time increasing, finite displacement, a positive task);
    a missing file, an empty file and truncated copies are a ``RecordingError`` (raised, or
    returned in place of a trial), never another exception.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from .errors import DnapgenError
from .interfaces import check_component, resolve_options

__all__ = ["ConformanceError", "check_plant", "check_corrector", "check_exporter",
           "check_source", "check_reader", "sample_population"]


class ConformanceError(AssertionError):
    """A component does not meet its contract (the message names the property)."""


def _require(ok, what: str, detail: str = ""):
    if not ok:
        raise ConformanceError(f"{what}{': ' + detail if detail else ''}")


def _rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)
    return float(np.max(np.abs(a - b))) / scale if a.size else 0.0


# --------------------------------------------------------------------------------------------
# Plants
# --------------------------------------------------------------------------------------------

def _states(rng, n, theta=1.0, omega=5.0, tau=1.0):
    return (rng.uniform(-theta, theta, n), rng.uniform(-omega, omega, n),
            rng.uniform(-tau, tau, n))


def check_plant(factory, params=None, *, seed=0, theta_range=1.0, omega_range=5.0,
                tau_range=1.0, rtol=1e-9) -> list[str]:
    """Check the plant ``factory(**params)`` (ranges: the states and actuations probed, in
    the plant's units; ``rtol`` the relative tolerance of the round trips)."""
    done = []
    plant = factory(**(params or {}))
    check_component("plant", plant, f"plant {type(plant).__name__}")
    done.append("contract")
    p = plant.params()
    _require(isinstance(p, dict) and all(isinstance(k, str) for k in p),
             "params() returns a dict of names", repr(p))
    json.dumps(p, allow_nan=False)
    again = factory(**p)
    _require(again.params() == p, "factory(**params()) rebuilds the plant",
             f"{again.params()} != {p}")
    done.append("params round trip")

    rng = np.random.default_rng(seed)
    th, om, tau = _states(rng, 60, theta_range, omega_range, tau_range)
    acc = np.asarray(plant.forward(th, om, tau), float)
    _require(acc.shape == th.shape and np.all(np.isfinite(acc)),
             "forward() returns a finite array of the input shape", f"shape {acc.shape}")
    grid = np.asarray(plant.forward(th.reshape(6, 10), om.reshape(6, 10), tau.reshape(6, 10)))
    _require(grid.shape == (6, 10) and np.array_equal(grid.reshape(-1), acc),
             "forward() on a 2-D array equals forward() on the flat array")
    one = np.array([float(np.asarray(plant.forward(th[i:i + 1], om[i:i + 1], tau[i:i + 1]))[0])
                    for i in range(th.size)])
    _require(np.array_equal(one, acc), "forward() vectorised equals element by element")
    done.append("vectorised")

    back = np.asarray(plant.inverse(th, om, acc), float)
    err = _rel_err(back, tau)
    _require(err <= rtol * max(1.0, tau_range), "inverse(theta, omega, forward(theta, omega, "
             "tau)) == tau", f"relative error {err:.3g}")
    done.append("inverse(forward) round trip")

    dof = getattr(plant, "dof", 1)
    _require(dof == 1, "dof is 1 (the engine integrates one degree of freedom)", repr(dof))

    if getattr(plant, "linear", False):
        x = _states(rng, 40, theta_range, omega_range, tau_range)
        y = _states(rng, 40, theta_range, omega_range, tau_range)
        a, b = 0.7, -1.9
        fx, fy = (np.asarray(plant.forward(*v), float) for v in (x, y))
        fz = np.asarray(plant.forward(*(a * u + b * w for u, w in zip(x, y))), float)
        f0 = np.asarray(plant.forward(np.zeros(1), np.zeros(1), np.zeros(1)), float)
        scale = max(1.0, float(np.max(np.abs(fz))))
        _require(float(np.max(np.abs(fz - (a * fx + b * fy)))) <= 1e-10 * scale
                 and abs(float(f0[0])) <= 1e-12 * scale,
                 "linear = True: forward(a x + b y) == a forward(x) + b forward(y), forward(0) == 0")
        done.append("linear superposition")

    if callable(getattr(plant, "energy", None)) and callable(getattr(plant, "dissipation", None)):
        th, om, tau = _states(rng, 40, theta_range, omega_range, tau_range)
        acc = np.asarray(plant.forward(th, om, tau), float)
        h = 1e-6
        e_plus = np.asarray(plant.energy(th + om * h, om + acc * h), float)
        e_minus = np.asarray(plant.energy(th - om * h, om - acc * h), float)
        de_dt = (e_plus - e_minus) / (2 * h)
        power_in = tau * om
        diss = np.asarray(plant.dissipation(th, om), float)
        e0 = np.asarray(plant.energy(np.zeros(1), np.zeros(1)), float)
        err = _rel_err(de_dt + diss, power_in)
        _require(err <= 1e-5, "dE/dt + dissipation == tau omega (energy balance)",
                 f"relative error {err:.3g}")
        _require(abs(float(e0[0])) <= 1e-12, "energy(0, 0) == 0", repr(e0))
        _require(np.all(diss >= -1e-12 * max(1.0, float(np.max(np.abs(diss))))),
                 "dissipation >= 0")
        done.append("energy balance")
    return done


# --------------------------------------------------------------------------------------------
# Correctors
# --------------------------------------------------------------------------------------------

def _default_plant():
    from .components import make_plant
    from .plugins import get_manager

    return make_plant(get_manager(), None, {})


def check_corrector(factory, settings=None, *, plant=None, D=0.5, W=0.05, trials=40, seed=0,
                    t_max=10.0) -> list[str]:
    """Check the corrector ``factory(**settings)`` on ``trials`` switch states near a task
    ``D``, ``W`` (profile unit) through ``plant`` (default: the registry's default plant)."""
    done = []
    corr = factory(**(settings or {}))
    check_component("corrector", corr, f"corrector {type(corr).__name__}")
    _require(corr.closed_form in (True, False), "closed_form is True or False")
    n_u = corr.n_uniforms
    _require(isinstance(n_u, int) and n_u >= 0, "n_uniforms is a whole number >= 0", repr(n_u))
    st = corr.settings()
    json.dumps(st, allow_nan=False)
    _require(factory(**st).settings() == st, "factory(**settings()) rebuilds the corrector")
    done.append("contract and settings round trip")

    plant = plant or _default_plant()
    rng = np.random.default_rng(seed)
    n = int(trials)
    t_s = rng.uniform(0.15, 0.5, n)
    theta = D * rng.uniform(0.6, 1.15, n)
    omega = rng.uniform(-0.2, 2.0, n) * D
    accel = rng.uniform(-40.0, 5.0, n) * D
    U = rng.uniform(0.0, 1.0, (n, n_u))
    U = np.clip(U, 1e-12, 1 - 1e-12)
    Dv, Wv = np.full(n, D), np.full(n, W)
    plan = corr.plan(t_switch=t_s, theta=theta, omega=omega, accel=accel, D=Dv, W=Wv,
                     uniforms=U, plant=plant, t_max=t_max)
    _require(isinstance(plan, dict), "plan() returns a dict of arrays")
    end = np.asarray(corr.end_time(plan), float)
    _require(end.shape == (n,) and np.all(np.isfinite(end)) and np.all(end >= t_s),
             "end_time(plan) is finite, one per trial and not before the switch")
    done.append("plan and end time")

    rows = np.arange(n)
    if corr.closed_form is False:  # a feedback law: the engine integrates its torque
        tau = np.asarray(corr.torque(plan, rows, t_s, theta, omega), float)
        _require(tau.shape == (n,) and np.all(np.isfinite(tau)),
                 "torque(plan, trial, t, theta_obs, omega_obs) is finite, one per sample")
        done.append("feedback torque")
        return done
    th0, om0, _ = (np.asarray(x, float) for x in corr.reference(plan, rows, t_s))
    _require(_rel_err(th0, theta) <= 1e-9 and _rel_err(om0, omega) <= 1e-9,
             "the reference starts from the switch state (theta, omega)",
             f"theta error {_rel_err(th0, theta):.3g}, omega error {_rel_err(om0, omega):.3g}")
    done.append("continuity at the switch")

    # kinematic consistency: omega = d theta / dt, accel = d omega / dt (central differences
    # at times well inside the corrective phase)
    frac = rng.uniform(0.05, 0.95, n)
    tt = t_s + frac * (end - t_s)
    h = 1e-5
    thp, omp, _ = corr.reference(plan, rows, tt + h)
    thm, omm, _ = corr.reference(plan, rows, tt - h)
    _, om, ac = corr.reference(plan, rows, tt)
    dth = (np.asarray(thp) - np.asarray(thm)) / (2 * h)
    dom = (np.asarray(omp) - np.asarray(omm)) / (2 * h)
    scale_om = max(1e-9, float(np.max(np.abs(om))))
    scale_ac = max(1e-9, float(np.max(np.abs(ac))))
    # samples within h of a kink (e.g. the end of a submovement) are excused
    smooth = np.abs(np.asarray(dth) - np.asarray(om)) <= 1e-4 * scale_om
    _require(np.mean(smooth) >= 0.9, "omega of the reference is d theta / dt",
             f"{np.mean(~smooth):.0%} of samples off")
    smooth_a = np.abs(dom - np.asarray(ac)) <= 1e-3 * scale_ac
    _require(np.mean(smooth_a) >= 0.9, "accel of the reference is d omega / dt",
             f"{np.mean(~smooth_a):.0%} of samples off")
    done.append("kinematic consistency")

    T = np.linspace(0.0, 1.0, 17)
    t_all = (t_s[:, None] + T[None, :] * (end - t_s)[:, None] * 1.2).reshape(-1)
    r_all = np.repeat(rows, T.size)
    batch = [np.asarray(x, float) for x in corr.reference(plan, r_all, t_all)]
    for i in (0, n // 2, n - 1):
        sel = r_all == i
        single = [np.asarray(x, float) for x in corr.reference(plan, r_all[sel], t_all[sel])]
        _require(all(np.array_equal(b[sel], s) for b, s in zip(batch, single)),
                 "reference() on a batch equals reference() per trial, bit for bit")
    done.append("batch equals per trial")

    rest = getattr(corr, "rest", None)
    if callable(rest):
        t_rest, th_rest = (np.asarray(x, float) for x in rest(plan))
        _require(t_rest.shape == (n,) and th_rest.shape == (n,), "rest(plan) gives one value per trial")
        ok = np.isfinite(t_rest)
        if ok.any():
            k = np.flatnonzero(ok)
            t_after = np.concatenate([t_rest[k], t_rest[k] + 0.37])
            r_after = np.concatenate([k, k])
            th, om, ac = (np.asarray(x, float) for x in corr.reference(plan, r_after, t_after))
            _require(np.array_equal(th, th_rest[r_after]) and not np.any(om) and not np.any(ac),
                     "after t_rest the reference is exactly (theta_rest, 0, 0)")
        done.append("rest")

    vary = getattr(corr, "for_subject", None)
    if callable(vary):
        from .rng import LognormalSpread
        still = LognormalSpread(0.0, 0.5)  # no between-subject spread
        same = vary(tempo=1.0, timing=still, aim=still, timing_max=math.inf, aim_max=math.inf)
        _require(same == st, "for_subject at tempo 1 and factors 1 keeps the settings",
                 f"{same} != {st}")
        factory(**vary(tempo=1.3, timing=LognormalSpread(0.2, 0.9),
                       aim=LognormalSpread(0.1, 0.2), timing_max=math.inf, aim_max=math.inf))
        # the far tail of a wide law: the corrector's own limits keep its settings valid
        far = LognormalSpread(5.0, 1.0 - 1e-12)
        try:
            factory(**vary(tempo=1.0, timing=far, aim=far, timing_max=math.inf,
                           aim_max=math.inf))
        except (ValueError, TypeError) as exc:
            _require(False, "for_subject holds its settings inside the corrector's own limits "
                     "(pass them as the laws' hi)", str(exc))
        done.append("for_subject")
    summary = getattr(corr, "summary", None)
    if callable(summary):
        lines = summary({})
        _require(isinstance(lines, list) and all(isinstance(s, str) for s in lines),
                 "summary(diagnostics) returns a list of lines")
        done.append("summary")
    return done


# --------------------------------------------------------------------------------------------
# Exporters
# --------------------------------------------------------------------------------------------

def sample_population(trials=3, seed=5, profile="default"):
    """A small population (two tasks of ``profile``, built-in components) for exporter checks."""
    from .generate import generate

    return generate(profile, tasks=[(0.4, 0.08), (0.8, 0.05)], trials=trials, seed=seed)


def _tree(path: Path) -> dict[str, bytes]:
    if path.is_file():
        return {"": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _write(exporter, path, pop, chunk, options, force=False):
    kw = {} if options is None else {"options": options}
    w = exporter.open(path, pop.manifest, force=force, **kw)
    check_component("writer", w, f"writer of {type(exporter).__name__}", produced_by="open() returned",
                    guard=False)
    for c in pop.chunks(chunk):
        w.write(c)
    w.close()


def _same_frame(got, want, what):
    import pandas as pd

    for col in want.columns:
        _require(col in got.columns, f"read() returns the {what} column {col!r}")
        a, b = got[col], want[col]
        if isinstance(b.dtype, pd.CategoricalDtype):
            eq = np.array_equal(a.astype(str).to_numpy(), b.astype(str).to_numpy())
        elif b.dtype == bool:
            eq = np.array_equal(a.astype(bool).to_numpy(), b.to_numpy())
        else:
            eq = np.array_equal(a.to_numpy(), b.to_numpy(), equal_nan=b.dtype.kind == "f")
        _require(eq and len(a) == len(b), f"read() returns {what}.{col} bit for bit")


def check_exporter(factory, *, suffix="", options=None, spec=None, population=None,
                   directory=None) -> list[str]:
    """Check the exporter ``factory()`` writing to ``NAME + suffix`` in ``directory`` (a new
    temporary directory when None). ``options`` are passed to ``open`` as the core would
    (converted against ``spec``, the declared options, when given)."""
    done = []
    exporter = factory()
    check_component("exporter", exporter, f"exporter {type(exporter).__name__}", guard=False)
    if spec is not None:
        options = resolve_options(spec, options, f"exporter {type(exporter).__name__}")
    pop = population if population is not None else sample_population()
    tmp = tempfile.TemporaryDirectory() if directory is None else None
    root = Path(directory if directory is not None else tmp.name)
    try:
        a = root / f"a{suffix}"
        _write(exporter, a, pop, 1, options)
        _require(a.exists(), "close() makes the output appear under its name")
        left = [p.name for p in root.iterdir() if p.name.startswith(".")]
        _require(not left, "close() leaves no temporary next to the output", ", ".join(left))
        done.append("write and close")

        b = root / f"b{suffix}"
        _write(exporter, b, pop, 10_000, options)
        _require(_tree(a) == _tree(b), "the output bytes do not depend on the chunk size")
        done.append("chunk size invariance")

        before = _tree(a)
        try:
            _write(exporter, a, pop, 10_000, options)
        except DnapgenError:
            pass
        else:
            raise ConformanceError("open() without force refuses to replace an existing output")
        _require(_tree(a) == before, "a refused open() leaves the existing output as it was")
        _write(exporter, a, pop, 2, options, force=True)
        _require(_tree(a) == before, "force=True replaces the output (same population: same bytes)")
        done.append("existing output and force")

        c = root / f"c{suffix}"
        kw = {} if options is None else {"options": options}
        w = exporter.open(c, pop.manifest, force=False, **kw)
        w.write(next(iter(pop.chunks(1))))
        w.abort()
        _require(not c.exists(), "abort() leaves no output")
        left = [p.name for p in root.iterdir() if p.name.startswith(".")]
        _require(not left, "abort() leaves no temporary", ", ".join(left))
        done.append("abort")

        read = getattr(exporter, "read", None)
        if callable(read):
            trials, samples, manifest = read(a)
            _same_frame(trials, pop.trials, "trials")
            _same_frame(samples, pop.samples, "samples")
            want = json.loads(json.dumps(pop.manifest))
            _require(all(manifest.get(k) == v for k, v in want.items()),
                     "read() returns the manifest written")
            done.append("read round trip")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return done


# --------------------------------------------------------------------------------------------
# Sources
# --------------------------------------------------------------------------------------------

def check_source(source, profile="default", *, n=3, seed=11, manager=None, **options) -> list[str]:
    """Check a subject source on ``n`` subjects of ``profile``."""
    from .profile import Profile, load_profile

    done = []
    check_component("source", source, f"source {type(source).__name__}", produced_by="it is")
    prof = load_profile(profile)
    subs = source.subjects(prof, n, seed, manager=manager, **options)
    _require(isinstance(subs, list) and len(subs) == n and all(isinstance(s, Profile) for s in subs),
             f"subjects(profile, {n}, seed) returns {n} profiles")
    for s in subs:
        Profile.from_dict(s.to_dict())
    done.append("n valid profiles")
    again = source.subjects(prof, n, seed, manager=manager, **options)
    _require([s.to_json() for s in again] == [s.to_json() for s in subs],
             "the same seed gives the same subjects")
    alone = source.subjects(prof, 1, seed, first=n - 1, manager=manager, **options)
    _require(alone[0].to_json() == subs[-1].to_json(),
             "subject k drawn alone equals subject k among n")
    done.append("reproducible, subject k independent of n")
    return done


# --------------------------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------------------------

def check_reader(read, recording, *, directory=None) -> list[str]:
    """Check the reader ``read`` on the recording file ``recording`` (and on damaged copies
    of it written to ``directory``, a new temporary directory when None)."""
    from .errors import RecordingError
    from .recording import RecordedTrial

    done = []
    trials = read(recording)
    _require(isinstance(trials, list) and trials, "read() returns a non-empty list")
    good = [t for t in trials if isinstance(t, RecordedTrial)]
    _require(all(isinstance(t, (RecordedTrial, RecordingError)) for t in trials),
             "read() returns RecordedTrial objects (or RecordingError in place of a bad trial)")
    _require(len(good) >= 1, "the recording has readable trials")
    for t in good:
        _require(t.t.size == t.theta.size >= 2 and np.all(np.diff(t.t) >= 0)
                 and np.all(np.isfinite(t.theta)) and t.D > 0 and t.W > 0,
                 f"trial {t.label!r}: time non-decreasing, finite theta, D > 0, W > 0")
    done.append("trials")
    tmp = tempfile.TemporaryDirectory() if directory is None else None
    root = Path(directory if directory is not None else tmp.name)
    try:
        raw = Path(recording).read_bytes()
        suffix = Path(recording).suffix
        cases = {"missing": None, "empty": b"", "half": raw[: len(raw) // 2],
                 "head": raw[: min(len(raw), 200)]}
        for name, data in cases.items():
            f = root / f"{name}{suffix}"
            if data is not None:
                f.write_bytes(data)
            try:
                out = read(f)
            except RecordingError:
                continue
            except Exception as exc:
                raise ConformanceError(f"read() of a {name} file raised {type(exc).__name__}: "
                                       f"{exc} (a RecordingError naming the file is expected)")
            _require(name != "missing", "a missing file is a RecordingError")
            _require(isinstance(out, list), f"read() of a {name} file returns a list")
        done.append("damaged files")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return done
