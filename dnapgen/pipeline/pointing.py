"""2-D pointing: tasks between points on a screen (or a table), cursor paths.

A 2-D task is a start point, a target centre and a target width in an output unit (screen
pixels, metres: whatever the points are given in). The movement along the line start ->
target is the 1-D engine's, run on the task ``D = |target - start| * scale``,
``W = width * scale`` with ``scale`` the profile unit per output unit (explicit; by default
the profile's fit scale, e.g. 0.0025 rad per px for the shipped default fitted from a
GoFitts recording in pixels). The perpendicular deviation is the profile's ``lateral``
channel (:mod:`dnapgen.lateral`). Samples gain ``x``, ``y`` (output unit) and ``along``,
``perp`` (output unit, in the frame of the line start -> target; ``perp`` positive to the
left of the direction of movement when y points up, i.e. to the right on a y-down screen).
"""

from __future__ import annotations

import math

import attrs
import numpy as np
import pandas as pd

from .. import lateral
from ..errors import DnapgenError, ProfileError
from ..generate import Plan
from ..population import Chunk, Population, PHASES, SAMPLE_COLUMNS, TRIAL_COLUMNS
from ..engine import STATUS
from ..profile import load_profile
from ..rng import subject_key
from ..validate import positive

MIN_BLEND_S = 0.05  # s: the shortest perpendicular correction (a trial with no corrective phase)
SAMPLE_COLUMNS_2D = ("x", "y", "along", "perp")
TRIAL_COLUMNS_2D = ("start_x", "start_y", "target_x", "target_y", "width", "end_x", "end_y",
                    "end_along", "end_perp")


@attrs.frozen
class Task2D:
    """A start point, a target centre and the target's width (one output unit)."""

    start: tuple = attrs.field(converter=lambda p: tuple(float(v) for v in p))
    target: tuple = attrs.field(converter=lambda p: tuple(float(v) for v in p))
    width: float = attrs.field(converter=float)

    @property
    def distance(self) -> float:
        return math.hypot(self.target[0] - self.start[0], self.target[1] - self.start[1])


def _point(text, what):
    if isinstance(text, str):
        parts = text.split(",")
    else:
        parts = list(text)
    try:
        x, y = (float(v) for v in parts)
    except (TypeError, ValueError):
        raise DnapgenError(f"{what} {text!r} must be a point X,Y (two numbers)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise DnapgenError(f"{what} {text!r} must be finite")
    return x, y


def tasks_2d(starts, targets, widths) -> list[Task2D]:
    """Tasks from parallel sequences of start points, target points and widths (a single
    width applies to all)."""
    starts, targets = list(starts), list(targets)
    if len(starts) != len(targets) or not starts:
        raise DnapgenError(f"give as many --from as --to points (got {len(starts)} and "
                           f"{len(targets)}), at least one of each")
    widths = list(np.broadcast_to(np.asarray(widths, dtype=object), (len(starts),)))
    out = []
    for s, t, w in zip(starts, targets, widths):
        s, t = _point(s, "--from"), _point(t, "--to")
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise DnapgenError(f"--width {w!r} must be a number") from None
        task = Task2D(s, t, w)
        if not task.distance > 0:
            raise DnapgenError(f"task from {s} to {t}: the points coincide; give distinct "
                               "--from and --to points")
        if not (math.isfinite(w) and 0 < w < 2 * task.distance):
            raise DnapgenError(f"task from {s} to {t}: --width {w} must be > 0 and < twice "
                               f"the distance {task.distance:g}")
        out.append(task)
    return out


def ring(n: int, diameter: float, width: float, centre=(0.0, 0.0)) -> list[Task2D]:
    """The ISO 9241-9 multi-directional task: ``n`` (odd) targets equally spaced on a
    circle of ``diameter``, visited across the circle (target k -> k + (n+1)/2), so that
    every movement has the length of a chord close to the diameter and all directions occur."""
    n = int(n)
    if n < 3 or n % 2 == 0:
        raise DnapgenError(f"ring of {n} targets: ISO 9241-9 uses an odd number >= 3 of "
                           "targets (e.g. 9, 13), so consecutive targets lie across the circle")
    if not (diameter > 0 and width > 0 and width < diameter):
        raise DnapgenError(f"ring diameter {diameter} and width {width} must be > 0 with "
                           "width < diameter")
    cx, cy = _point(centre, "ring centre")
    ang = 2 * np.pi * np.arange(n) / n
    px = cx + 0.5 * diameter * np.sin(ang)
    py = cy + 0.5 * diameter * np.cos(ang)
    order = (np.arange(n + 1) * ((n + 1) // 2)) % n
    return [Task2D((px[a], py[a]), (px[b], py[b]), width) for a, b in zip(order[:-1], order[1:])]


def profile_scale(profile, scale=None) -> float:
    """Profile unit per output unit: ``scale`` if given, else the profile's fit scale."""
    if scale is None:
        scale = profile.provenance.get("scale")
        if scale is None:
            raise DnapgenError(f"profile {profile.name!r} has no fit scale; give the profile "
                               f"unit ({profile.unit}) per output unit with --scale")
    return positive(scale, f"scale ({profile.unit} per output unit)")


class Plan2D:
    """A 1-D :class:`~dnapgen.generate.Plan` on the tasks' lengths plus the geometry and the
    perpendicular channel; ``chunk`` depends only on (seed, trial), as in 1-D."""

    def __init__(self, profile="default", tasks=(), trials=10, seed=0, rate=500.0, scale=None,
                 **plan_options):
        prof = load_profile(profile)
        if prof.lateral is None:
            raise ProfileError(f"profile {prof.name!r} has no perpendicular channel (field "
                               "lateral); refit it with `dnapgen fit` from a 2-D recording")
        self.tasks2d = list(tasks)
        if not self.tasks2d:
            raise DnapgenError("no 2-D task; give --from X,Y --to X,Y --width W or --ring N")
        self.scale = profile_scale(prof, scale)
        t1d = [(t.distance * self.scale, t.width * self.scale) for t in self.tasks2d]
        self.plan = Plan(prof, t1d, trials, seed, rate, **plan_options)
        self.profile = prof
        # each subject's own perpendicular channel (a subject source may vary it)
        self.laterals = [p.lateral for p in self.plan.subject_profiles]
        if any(lat is None for lat in self.laterals):
            k = next(i for i, lat in enumerate(self.laterals) if lat is None)
            raise ProfileError(f"subject {k + self.plan.first_subject} has no perpendicular "
                               "channel (field lateral); use a subject source that keeps the "
                               "parent's lateral block")
        st = np.array([t.start for t in self.tasks2d], float)
        tg = np.array([t.target for t in self.tasks2d], float)
        d = tg - st
        self._start, self._dir = st, d / np.hypot(d[:, 0], d[:, 1])[:, None]
        self._width = np.array([t.width for t in self.tasks2d], float)

    @property
    def n_trials(self) -> int:
        return self.plan.n_trials

    def manifest(self, command=None) -> dict:
        m = self.plan.manifest(command)
        m["tasks_2d"] = [{"from": list(t.start), "to": list(t.target), "width": t.width}
                         for t in self.tasks2d]
        m["scale"] = self.scale
        m["scale_meaning"] = f"{self.profile.unit} per output unit"
        return m

    def chunk(self, start: int, stop: int) -> Chunk:
        c = self.plan.chunk(start, stop)
        tr, sa = c.trials, c.samples
        gid = tr["trial"]
        subj = tr["subject"]
        per = self.plan.trials_per_subject
        e, f = np.empty(gid.size), np.empty(gid.size)
        shp = None
        for s in np.unique(subj):  # one block of trials per subject: its own channel
            m = subj == s
            lat = self.laterals[int(s) - self.plan.first_subject]
            u = lateral.stream_uniforms(subject_key(self.plan.seed, int(s)), gid[m] - s * per,
                                        lateral.STREAM0, lateral.n_uniforms(lat))
            e[m], sm, f[m] = lateral.draw(lat, tr["D"][m], tr["W"][m], u)
            if shp is None:
                shp = np.empty((gid.size, sm.shape[1]))
            shp[m] = sm
        if shp is None:
            shp = np.empty((0, lateral.K_SHAPE))
        first = np.searchsorted(sa["trial"], gid)
        end = np.r_[first[1:], sa["trial"].size]
        last = end - 1
        task = tr["task"]
        k = 1.0 / self.scale
        x, y, along, perp, theta_max, t_a, t_s, delta = lateral.paths(
            first, end, sa["t"], sa["theta"], sa["omega"], tr["t_ballistic"], tr["D"], e, f,
            shp, self._start[task], self._dir[task], k, MIN_BLEND_S,
            tr.get("t_rest"), sa["accel"])
        sa = dict(sa, x=x, y=y, along=along, perp=perp)
        st, dr = self._start[task], self._dir[task]
        ea, ep = along[last], perp[last]
        tr = dict(tr, start_x=st[:, 0], start_y=st[:, 1],
                  target_x=st[:, 0] + dr[:, 0] * tr["D"] * k,
                  target_y=st[:, 1] + dr[:, 1] * tr["D"] * k, width=self._width[task],
                  end_x=x[last], end_y=y[last], end_along=ea, end_perp=ep,
                  theta_max=theta_max, lateral_offset=e, lateral_shape=shp, blend_start=t_a,
                  blend_stop=t_s, lateral_correction=delta)
        return Chunk(tr, sa)

    def derivatives(self, chunk: Chunk):
        """Exact hand velocity and acceleration (output unit/s, /s^2) of a chunk from
        :meth:`chunk`: vx, vy, ax, ay per sample."""
        tr, sa = chunk.trials, chunk.samples
        row = np.searchsorted(tr["trial"], sa["trial"])
        return self._velocity(tr, row, sa["t"], sa["theta"], sa["omega"], sa["accel"])

    def _velocity(self, tr, row, t, theta, omega, accel):
        dr = self._dir[tr["task"]]
        vx, vy, ax, ay = lateral.path_derivatives(row, theta, omega, accel, tr["theta_max"],
                                                  tr["D"], tr["lateral_offset"],
                                                  tr["lateral_shape"], dr, 1.0 / self.scale)
        d1, d2 = lateral.blend_derivatives(row, t, tr["blend_start"], tr["blend_stop"],
                                           tr["lateral_correction"])
        ux, uy = dr[row, 0], dr[row, 1]
        return vx - d1 * uy, vy + d1 * ux, ax - d2 * uy, ay + d2 * ux

    def path_state(self, chunk: Chunk, row, t, theta, omega, accel):
        """The 2-D path of the trials of ``chunk`` (rows ``row`` of its trials) at any
        along-axis state (``theta``, ``omega``, ``accel`` at times ``t``, e.g. between the
        samples): x, y, vx, vy, ax, ay (output unit, /s, /s^2)."""
        tr = chunk.trials
        along, perp = lateral.path_position(row, t, theta, tr["theta_max"], tr["D"],
                                            tr["lateral_offset"], tr["lateral_shape"],
                                            tr["blend_start"], tr["blend_stop"],
                                            tr["lateral_correction"], 1.0 / self.scale)
        dr = self._dir[tr["task"]][row]
        st = self._start[tr["task"]][row]
        x = st[:, 0] + along * dr[:, 0] - perp * dr[:, 1]
        y = st[:, 1] + along * dr[:, 1] + perp * dr[:, 0]
        return (x, y) + self._velocity(tr, row, t, theta, omega, accel)

    def iter_chunks(self, chunk_size=2000):
        n = self.n_trials
        for a in range(0, n, int(chunk_size)):
            yield self.chunk(a, min(n, a + int(chunk_size)))


def population_2d(chunks, manifest) -> Population:
    """A :class:`~dnapgen.population.Population` whose tables carry the 2-D columns too."""
    tfs, sfs = [], []
    for c in chunks:
        t = pd.DataFrame({k: c.trials[k] for k in TRIAL_COLUMNS + TRIAL_COLUMNS_2D})
        t["status"] = pd.Categorical.from_codes(c.trials["status"], categories=list(STATUS))
        s = pd.DataFrame({k: c.samples[k] for k in SAMPLE_COLUMNS + SAMPLE_COLUMNS_2D})
        s["phase"] = pd.Categorical.from_codes(c.samples["phase"], categories=list(PHASES))
        tfs.append(t)
        sfs.append(s)
    return Population(trials=pd.concat(tfs, ignore_index=True),
                      samples=pd.concat(sfs, ignore_index=True), manifest=manifest)


def generate_2d(profile="default", tasks=(), trials=10, seed=0, rate=500.0, scale=None,
                chunk_size=2000, **plan_options) -> Population:
    """Generate 2-D pointing movements in memory (see module docstring); ``tasks`` a list of
    :class:`Task2D` (e.g. from :func:`tasks_2d` or :func:`ring`)."""
    plan = Plan2D(profile, tasks, trials, seed, rate, scale, **plan_options)
    return population_2d(plan.iter_chunks(chunk_size), plan.manifest())


@attrs.define
class Paths:
    """Cursor paths of a batch: ``trials`` and ``samples`` dicts of arrays (the columns of
    the population tables and the 2-D ones); ``paths[i]`` is path ``i`` as a dict of its
    sample arrays (t in s from its onset, x, y, along, perp in the output unit)."""

    trials: dict
    samples: dict
    offsets: np.ndarray

    def __len__(self):
        return self.offsets.size - 1

    def __getitem__(self, i):
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        a, b = self.offsets[i], self.offsets[i + 1]
        return {k: v[a:b] for k, v in self.samples.items() if k != "trial"}


def paths(starts, targets, widths, *, profile="default", seed=0, rate=500.0, scale=None,
          **plan_options) -> Paths:
    """One cursor path per (start, target, width) triple, in one batch (vectorised: tens of
    microseconds per path). Same seed, same paths bit for bit."""
    tasks = tasks_2d(starts, targets, widths)
    plan = Plan2D(profile, tasks, 1, seed, rate, scale, **plan_options)
    c = plan.chunk(0, plan.n_trials)
    offsets = np.searchsorted(c.samples["trial"], np.arange(plan.n_trials + 1))
    return Paths(c.trials, c.samples, offsets)


def path(start, target, width, *, profile="default", seed=0, rate=500.0, scale=None,
         **plan_options) -> dict:
    """The cursor path of one movement from ``start`` to ``target`` (points X, Y) onto a
    target of ``width`` (same unit): dict of arrays t (s), x, y, along, perp, theta, omega,
    accel, torque, phase."""
    return paths([start], [target], [width], profile=profile, seed=seed, rate=rate,
                 scale=scale, **plan_options)[0]
