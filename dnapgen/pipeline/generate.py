"""Generation: profile + tasks + seed -> population chunks (streamed)."""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from .. import __version__
from ..components import check_plant, check_stiffness, make_corrector, make_plant  # noqa: F401
from ..engine import simulate
from ..errors import DnapgenError, PluginError, ProfileError, option  # noqa: F401
from ..plugins import Manager, get_manager  # noqa: F401
from ..population import Chunk, Population
from ..profile import Profile, load_profile
from ..validate import whole
from ..rng import correlated_uniform, subject_key, truncnorm_from_uniform, uniforms

N_OWN_UNIFORMS = 2  # eps_alpha, eps_lambda; the corrector's come after


STALL_WARN_SHARE = 0.05
"""Share of stalled trials above which generate and fit warn (the report's hand-over check
holds a population to fewer than 5 %)."""


def _unlikely_at_share(k: int, n: int, p: float = STALL_WARN_SHARE) -> bool:
    """Whether ``k`` or more stalls in ``n`` trials would be unlikely (< 1 %) if the true
    share were ``p``: one stall in a handful of trials is no evidence of a stalling plant."""
    from scipy.special import bdtrc
    return bool(k >= 1 and bdtrc(k - 1, n, p) < 0.01)


_PLANT_CONTRACT = ("docs/plant-contract.md: at rest at theta = 0 with zero torque, no force "
                   "pulling back")


def warn_if_stalling(n_stalled: int, n: int, profile_name: str, plant_name: str,
                     advice: str = "", own_plant: bool = False, stacklevel: int = 3) -> None:
    """Warn when the profile stalls often: the ballistic phase stops before alpha, so the
    corrector, not the DNAP, makes the movement. Through the plant the profile was fitted
    with (``own_plant``) that is the profile's slow trials; through another plant, most
    likely the plant (docs/plant-contract.md). ``advice`` ends the message (``"; ..."``)."""
    if n and n_stalled / n > STALL_WARN_SHARE and _unlikely_at_share(n_stalled, n):
        head = f"{n_stalled} of {n} trials ({n_stalled / n:.0%}) stalled: "
        if own_plant:
            msg = (f"profile {profile_name!r} often stops before alpha with its own plant "
                   f"{plant_name!r}: its slowest trials brake to rest short of alpha and the "
                   "corrector finishes the movement (a subject fitted from recordings whose "
                   "primary movements end near rest does; the fit's warning gives the share "
                   "expected at its slowest calibrated task), or the plant pulls back (check it "
                   f"against {_PLANT_CONTRACT}{advice})")
        else:
            msg = (f"with plant {plant_name!r} the DNAP of profile {profile_name!r} often stops "
                   f"before alpha (check the plant against {_PLANT_CONTRACT}; refit through the "
                   f"plant you generate with{advice})")
        warnings.warn(head + msg, stacklevel=stacklevel)


def warn_if_plan_stalls(plan, n_stalled: int) -> None:
    """:func:`warn_if_stalling` for the ``n_stalled`` of a plan's trials, through the plant
    the plan generates with (its manifest's)."""
    used = plan.manifest()["plant"]
    warn_if_stalling(n_stalled, plan.n_trials, plan.profile.name, used["name"],
                     own_plant=same_plant(plan.profile.plant, used), stacklevel=4)


def same_plant(fitted: dict, used: dict) -> bool:
    """Whether the plant ``used`` (a manifest's ``{"name", "params"}``) is the one the
    profile was fitted through (its ``plant`` field): the same name and parameters."""
    if fitted.get("name") != used.get("name"):
        return False
    fp = fitted.get("params", {})
    return all(np.isclose(float(v), float(fp.get(k, np.nan)), rtol=1e-12)
               for k, v in used.get("params", {}).items())


def resolve_plant(manager, profile: Profile, plant=None, plant_params=None,
                  allow_plant_mismatch=False):
    """The plant to generate with; a plant other than the profile's is an error unless
    ``allow_plant_mismatch`` (the DNAP is plant-specific: refit through the new plant)."""
    name = plant or profile.plant["name"]
    params = dict(profile.plant.get("params", {})) if name == profile.plant["name"] else {}
    params.update(plant_params or {})
    obj = make_plant(manager, name, params)
    same = same_plant(profile.plant, {"name": name, "params": obj.params()})
    if not same and not allow_plant_mismatch:
        raise DnapgenError(
            f"profile {profile.name!r} was fitted through plant {profile.plant['name']} "
            f"{profile.plant.get('params', {})}, not {name} {obj.params()}; its DNAP is "
            "plant-specific: refit with `dnapgen fit --plant ...` or pass "
            f"{option('--allow-plant-mismatch', 'allow_plant_mismatch=True')} to use it anyway")
    return obj


MAX_ID_BITS = 16
"""Largest index of difficulty accepted (bits): pointing studies reach about 10; beyond 16
the target is narrower than 1/30,000 of the distance, which no movement resolves."""


def parse_tasks(tasks, profile: Profile) -> list[tuple[float, float]]:
    if tasks is None or len(tasks) == 0:
        tasks = profile.calibrated_tasks
        if not tasks:
            raise DnapgenError(f"profile {profile.name!r} has no calibrated tasks; give "
                                 f"{option('--task D,W', 'tasks=[(D, W)]')}")
    out = []
    for t in tasks:
        try:
            D, W = (float(x) for x in t)
        except (TypeError, ValueError):
            raise DnapgenError(f"task {t!r} must be a pair D,W of numbers") from None
        if not (np.isfinite(D) and np.isfinite(W)) or D <= 0:
            raise DnapgenError(f"task D={D} W={W}: D must be a positive number ({profile.unit})")
        if W <= 0:
            raise DnapgenError(f"task D={D} W={W}: W must be > 0 ({profile.unit})")
        if W >= 2 * D:
            raise DnapgenError(f"task D={D} W={W}: W must be < 2 D (ID = log2(2D/W) > 0)")
        if np.log2(2 * D / W) > MAX_ID_BITS:
            raise DnapgenError(f"task D={D:g} W={W:g}: ID {np.log2(2 * D / W):.1f} bits is beyond "
                               f"any aimed movement (at most {MAX_ID_BITS}); W is too small for D")
        out.append((D, W))
    rng = profile.tasks
    for D, W in out:
        ID = np.log2(2 * D / W)
        msgs = []
        if "D_range" in rng:
            lo, hi = rng["D_range"]
            if not lo / RANGE_D_FACTOR <= D <= hi * RANGE_D_FACTOR:
                from ..units import unit_hint
                raise DnapgenError(
                    f"task D={D:g} W={W:g}: D is outside the range this profile generates, "
                    f"{lo / RANGE_D_FACTOR:.3g}..{hi * RANGE_D_FACTOR:.3g} {profile.unit} "
                    f"({RANGE_D_FACTOR:g}x beyond its calibrated {lo:g}..{hi:g})"
                    f"{unit_hint(profile, D)}")
            if not lo * 0.999 <= D <= hi * 1.001:
                msgs.append(f"D outside calibrated range {lo:g}..{hi:g} {profile.unit}")
        if "ID_range" in rng:
            lo, hi = rng["ID_range"]
            if not lo - 1e-6 <= ID <= hi + 1e-6:
                msgs.append(f"ID {ID:.2f} outside calibrated range {lo:.2f}..{hi:.2f} bits")
        if msgs:
            warnings.warn(f"task D={D:g} W={W:g}: " + "; ".join(msgs) + " (extrapolating: "
                          "the difficulty model is held at its value on the calibrated range's "
                          "edge, the amplitude and timing laws are extended)", stacklevel=3)
    return out


RANGE_D_FACTOR = 4.0
"""Tasks are generated for D up to this factor beyond the calibrated distances (either
side), with a warning outside the calibrated range; further out is an error (most often
a task in another unit)."""


def lam_inputs(profile: Profile, D, ID):
    """D and ID at which the difficulty model is evaluated: the task's own inside the
    calibrated range, its nearest edge outside it. The fitted law ``d ID^e + f D`` is a
    local fit (with f < 0 it turns negative a little beyond the calibrated distances), so
    outside the range the factor is held at the edge value instead of extrapolated."""
    rng = profile.tasks
    D = np.asarray(D, float)
    ID = np.asarray(ID, float)
    if "D_range" in rng:
        D = np.clip(D, *rng["D_range"])
    if "ID_range" in rng:
        ID = np.clip(ID, *rng["ID_range"])
    return D, ID


MAX_ACCEL_PER_ALPHA = 1e12  # 1 / s^2: a ballistic time scale of 1 microsecond


def _check_range(prof, plant, alpha, lam, rate):
    """Trial factors the integrator can represent: alpha > 0 finite, lam finite, and the
    peak DNAP acceleration small enough that (omega / alpha)^2 cannot overflow within
    max_duration; the plant's own time scale must be resolved by the fixed RK4 step (a
    stiff plant, e.g. beta / J >> rate, diverges). Out-of-range models or plant
    parameters are a clear error, not NaNs."""
    check_stiffness(plant, rate)
    with np.errstate(all="ignore"):
        ok = np.isfinite(alpha) & (alpha > 0) & np.isfinite(lam)
        acc = np.asarray(plant.forward(np.zeros_like(alpha), np.zeros_like(alpha), lam * alpha),
                         dtype=float)
        # time scale of the ballistic phase, sqrt(alpha / peak accel): below 1 us it is no
        # movement any more, and far below it the integrator overflows (lam ~ 1e90 did)
        ok &= np.abs(acc) / alpha <= MAX_ACCEL_PER_ALPHA
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise ProfileError(
            f"profile {prof.name!r}: trial factors alpha={alpha[i]:.4g}, lam={lam[i]:.4g} are "
            f"outside the range the integrator can represent with plant {plant.params()} (the "
            "ballistic phase would last less than a microsecond); check the profile's "
            "alpha_model, lam_model and noise and the plant parameters")


class Plan:
    """Everything fixed for a run: profile(s), plant, corrector, tasks, seed, rate.

    ``subjects=N`` draws N synthetic subjects from the profile's knot statistics (through
    the subject ``source``, with ``spread``), as ``dnapgen generate --subjects N``;
    ``subject=K`` generates subject K of that population alone, with exactly the trials it
    has among N (trial ids, seeds and values). ``subject_profiles`` gives the subject
    profiles directly. A single profile written by ``dnapgen subjects`` keeps its subject
    index, so its trials with the population's seed are the ones it has in the population.
    Stream with :meth:`iter_chunks` and :func:`dnapgen.write_chunks`.
    """

    def __init__(self, profile="default", tasks=None, trials=10, seed=0, rate=500.0,
                 plant=None, plant_params=None, corrector=None, allow_plant_mismatch=False,
                 manager=None, subjects=None, subject_profiles=None, *, subject=None,
                 source=None, spread=1.0, first_subject=None, unit=None,
                 source_options=None):
        from ..units import in_unit
        self.manager = manager or get_manager()
        self.profile = in_unit(load_profile(profile), unit, self.manager)
        self.trials_per_task = whole(trials, "trials")
        try:
            self.seed = int(seed)
        except (TypeError, ValueError):
            raise DnapgenError(f"seed must be an integer, got {seed!r}") from None
        if self.seed < 0:
            raise DnapgenError(f"seed must be >= 0, got {seed}")
        try:
            self.rate = float(rate)
        except (TypeError, ValueError):
            raise DnapgenError(f"rate must be a number (Hz), got {rate!r}") from None
        if not (np.isfinite(self.rate) and 1.0 <= self.rate <= 100_000):
            raise DnapgenError(f"rate must be between 1 and 100000 Hz, got {rate}")
        self.tasks = parse_tasks(tasks, self.profile)
        self.first_subject = 0
        if subjects is not None or subject is not None:
            if subject_profiles:
                raise DnapgenError("give subjects/subject or subject_profiles, not both")
            from ..subjects import make_subjects
            if subject is not None:
                k = whole(subject, "subject index", minimum=0)
                if subjects is not None and k >= whole(subjects, "number of subjects"):
                    raise DnapgenError(f"subject {k} is not among {subjects} subjects (0..{subjects - 1})")
                subject_profiles = make_subjects(self.profile, 1, self.seed, source=source,
                                                 manager=self.manager, spread=spread, first=k,
                                                 **(source_options or {}))
                self.first_subject = k
            else:
                subject_profiles = make_subjects(self.profile, whole(subjects, "number of subjects"),
                                                 self.seed, source=source, manager=self.manager,
                                                 spread=spread, **(source_options or {}))
        elif not subject_profiles and isinstance((self.profile.subject or {}).get("index"), int):
            self.first_subject = int(self.profile.subject["index"])
        if first_subject is not None:  # the index of subject_profiles[0] in its population
            self.first_subject = whole(first_subject, "first subject", minimum=0)
        self.subject_profiles = ([in_unit(p, unit, self.manager) for p in subject_profiles] if subject_profiles
                                 else [self.profile])
        self.plant_override = (plant, plant_params, allow_plant_mismatch)
        self.corrector_name = corrector
        self._built = [self._build(p) for p in self.subject_profiles]

    def _build(self, profile):
        plant, params, allow = self.plant_override
        plant_obj = resolve_plant(self.manager, profile, plant, params, allow)
        cname = self.corrector_name or profile.corrector["name"]
        settings = profile.corrector.get("settings", {}) if cname == profile.corrector["name"] else {}
        if cname != profile.corrector["name"]:
            warnings.warn(f"corrector {cname!r} is not the profile's ({profile.corrector['name']!r}); "
                          "using its default settings, not calibrated on this subject", stacklevel=3)
        corr = make_corrector(self.manager, cname, settings)
        return profile, plant_obj, corr

    @property
    def n_subjects(self) -> int:
        return len(self.subject_profiles)

    @property
    def trials_per_subject(self) -> int:
        return len(self.tasks) * self.trials_per_task

    @property
    def n_trials(self) -> int:
        return self.n_subjects * self.trials_per_subject

    def manifest(self, command=None) -> dict:
        prof, plant, corr = self._built[0]
        return {
            "dnapgen_version": __version__,
            "profile": prof.to_dict() if self.n_subjects == 1 else [p.to_dict() for p in self.subject_profiles],
            "plant": {"name": plant.name, "params": plant.params()},
            "corrector": {"name": corr.name, "settings": corr.settings()},
            "seed": self.seed,
            "tasks": [list(t) for t in self.tasks],
            "trials_per_task": self.trials_per_task,
            "subjects": self.n_subjects,
            "rate": self.rate,
            "unit": prof.unit,
            "command": command,
            **({"first_subject": self.first_subject} if self.first_subject else {}),
        }

    def chunk(self, start: int, stop: int) -> Chunk:
        """Trials ``start..stop-1`` of this plan (0 .. n_trials - 1); depends on nothing
        else. Their ``trial`` ids count from ``first_subject * trials_per_subject``."""
        gid = np.arange(start, stop, dtype=np.int64)
        per = self.trials_per_subject
        subj = gid // per
        off = self.first_subject * per
        parts = []
        for s in np.unique(subj):
            sel = gid[subj == s]
            parts.append(self._chunk_subject(int(s), sel - s * per, sel + off))
        if len(parts) == 1:
            return parts[0]
        return Chunk({k: np.concatenate([p.trials[k] for p in parts]) for k in parts[0].trials},
                     {k: np.concatenate([p.samples[k] for p in parts]) for k in parts[0].samples})

    def _chunk_subject(self, subject, local, gid) -> Chunk:
        prof, plant, corr = self._built[subject]
        subject += self.first_subject
        key = subject_key(self.seed, subject)
        n_u = N_OWN_UNIFORMS + int(corr.n_uniforms)
        u = uniforms(key, local, n_u)
        task = local // self.trials_per_task
        Dt = np.array([t[0] for t in self.tasks])
        Wt = np.array([t[1] for t in self.tasks])
        D, W = Dt[task], Wt[task]
        ID = np.log2(2 * Dt / Wt)[task]
        alpha_hat = prof.alpha_hat(Dt, Wt)[task]
        lam_hat = np.asarray(prof.lam_model(*lam_inputs(prof, Dt, np.log2(2 * Dt / Wt))),
                             float)[task]
        if np.any(~np.isfinite(alpha_hat)) or np.any(alpha_hat <= 0):
            raise ProfileError(f"profile {prof.name!r}: alpha model gives a non-positive ballistic "
                               "limit for some task; use tasks inside the calibrated range")
        if np.any(~np.isfinite(lam_hat)) or np.any(lam_hat <= 0):
            raise ProfileError(f"profile {prof.name!r}: lambda model gives a non-positive "
                               "difficulty factor for some task; use tasks inside the calibrated range")
        nz = prof.noise
        # each task at its distance's SD (Noise.alpha_sd_exponent)
        eps_a = truncnorm_from_uniform(u[:, 0], prof.sigma_alpha_at(Dt)[task], *nz.alpha_bounds)
        eps_l = truncnorm_from_uniform(correlated_uniform(u[:, 0], u[:, 1], nz.rho_alpha_lambda),
                                       nz.sigma_lambda, *nz.lambda_bounds)
        alpha = alpha_hat * (1 + eps_a)
        lam = lam_hat * nz.lam_factor(eps_l)
        _check_range(prof, plant, alpha, lam, self.rate)
        tr, sa = simulate(plant=plant, psi=prof.dnap.psi, corrector=corr, D=D, W=W, alpha=alpha,
                          lam=lam, uniforms=u[:, N_OWN_UNIFORMS:], rate=self.rate,
                          t_max=prof.max_duration)
        trials = dict(trial=gid, subject=np.full(gid.size, subject, np.int64), task=task,
                      D=D, W=W, ID=ID, alpha=alpha, lam=lam, eps_alpha=eps_a, eps_lambda=eps_l,
                      t_ballistic=tr["t_ballistic"], latency=tr["latency"], mt=tr["mt"],
                      theta_end=tr["theta_end"],
                      hit=tr["hit"], status=tr["status"],
                      # when the motion comes to rest (s; inf: the corrector does not say),
                      # independent of the output grid (2-D paths end their correction there)
                      t_rest=tr["t_rest"])
        samples = dict(trial=gid[sa["trial_local"]], t=sa["t"], theta=sa["theta"],
                       omega=sa["omega"], accel=sa["accel"], torque=sa["torque"],
                       phase=sa["phase"])
        return Chunk(trials, samples)

    def iter_chunks(self, chunk_size=2000, progress=None):
        """Yield the plan's trials as :class:`~dnapgen.population.Chunk` objects of
        ``chunk_size`` consecutive trials (the last one shorter), in trial order.

        Memory is bounded by one chunk; the chunk size never changes the values. Pass the
        iterator to :func:`dnapgen.write_chunks` with :meth:`manifest` to stream a
        population larger than memory to disk. ``progress``: an object with
        ``update(done, total)`` (e.g. :class:`Progress`), called after each chunk.
        """
        chunk_size = whole(chunk_size, "chunk size")
        n = self.n_trials
        for a in range(0, n, chunk_size):
            b = min(n, a + chunk_size)
            c = self.chunk(a, b)
            if progress is not None:
                progress.update(b, n)
            yield c


_OPEN_LINE = [None]  # the stream a progress line was left unfinished on, if any


def end_progress_line() -> None:
    """End an unfinished progress line, so that a message printed after an interrupt or an
    error starts on its own line."""
    stream, _OPEN_LINE[0] = _OPEN_LINE[0], None
    if stream is not None:
        stream.write("\n")
        stream.flush()


class Progress:
    """A progress line on stderr, shown only once a run has taken more than ``after`` s."""

    def __init__(self, label="generating", after=2.0, stream=None, enabled=True, what="trials"):
        self.label, self.after, self.enabled, self.what = label, after, enabled, what
        self.note = ""
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.shown = False

    def update(self, done, total, note=None):
        """``done`` of ``total`` units of work; ``note`` names the current stage."""
        if note is not None:
            self.note = f" {note}"
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        if el < self.after and done < total:
            return
        if el < self.after and not self.shown:
            return
        self.shown = True
        frac = done / total if total else 1.0
        bar = "#" * int(30 * frac)
        eta = el / frac - el if frac > 0 else 0
        self.stream.write(f"\r{self.label} [{bar:<30}] {done}/{total} {self.what} "
                          f"{el:5.1f}s eta {eta:5.1f}s{self.note}\x1b[K")
        if done >= total:
            self.stream.write("\n")
        _OPEN_LINE[0] = None if done >= total else self.stream
        self.stream.flush()


def generate(profile="default", tasks=None, trials=10, seed=0, rate=500.0, plant=None,
             corrector=None, *, plant_params=None, allow_plant_mismatch=False, chunk_size=None,
             manager=None, subjects=None, subject=None, source=None,
             spread=1.0, unit=None) -> Population:
    """Generate a population in memory.

    Parameters
    ----------
    profile : str, path or Profile
        Shipped profile name or path to a profile JSON.
    tasks : list of (D, W), optional
        Target distance and width (in ``unit``); default: the profile's calibrated tasks.
    unit : str, optional
        Displacement unit of tasks and output (D, W, alpha, theta, ...): the profile's own
        by default; another converts exactly (:mod:`dnapgen.units`: ``deg``, ``recording``
        = the unit the profile was fitted from, ...).
    trials : int
        Trials per task.
    seed : int
        Population seed; same seed, same output bit for bit.
    rate : float
        Output sampling rate, Hz.
    plant, plant_params : str, dict, optional
        Plant override; a plant other than the profile's needs ``allow_plant_mismatch``.
    corrector : str, optional
        Corrector override (uses that corrector's default settings).
    subjects : int, optional
        Draw this many synthetic subjects from the profile's knot statistics (``source``,
        ``spread``, as ``dnapgen generate --subjects``); ``trials`` is then per subject per
        task and the trials table's ``subject`` column says whose trial it is.
    subject : int, optional
        Subject ``subject`` of that population alone, with exactly its trials there.
    chunk_size : int, optional
        Trials per engine batch; never changes the values. Default: all trials in one
        batch up to ``IN_MEMORY_BATCH`` trials (the result is in memory anyway, and one
        batch needs no concatenation: the DataFrames are built over the engine's own arrays
        without a copy), larger populations in batches of that size.

    For a population larger than memory, stream instead:
    ``plan = dnapgen.Plan(...)`` and
    ``dnapgen.write_chunks(plan.iter_chunks(2000), "run.parquet", plan.manifest())``.
    """
    plan = Plan(profile, tasks, trials, seed, rate, plant, plant_params, corrector,
                allow_plant_mismatch, manager, subjects=subjects, subject=subject,
                source=source, spread=spread, unit=unit)
    if chunk_size is None:
        chunk_size = max(1, min(plan.n_trials, IN_MEMORY_BATCH))
    pop = Population.from_chunks(plan.iter_chunks(chunk_size), plan.manifest())
    warn_if_plan_stalls(plan, int((pop.trials["status"] == "stalled").sum()))
    return pop


IN_MEMORY_BATCH = 10_000
"""Trials per engine batch of :func:`generate` by default (~450 MB of samples at 500 Hz for
the default profile): bounds the engine's temporaries beside the in-memory result."""
