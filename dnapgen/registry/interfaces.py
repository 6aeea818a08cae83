"""The contracts that plugin components follow, and the one function that checks them.

Every component the core uses goes through :func:`check_component` when it is built (see
:mod:`dnapgen.components`): a missing required method is a one-line
:class:`~dnapgen.errors.PluginError` naming the component and its plugin, and an exception
raised later inside one of its methods becomes such an error too (not a traceback from deep
inside the engine). The conformance kit :mod:`dnapgen.testing` exercises a component
against these contracts with independent expectations.

Notation (method note): ``theta`` displacement (profile unit), ``omega`` its rate (unit/s),
``accel`` (unit/s^2), ``tau`` actuation (the plant's actuation unit, N m for a rotational
joint), ``zeta = theta / alpha`` normalized displacement. Arrays are population-axis first.

Options: a component may declare typed options (:class:`Option`), given on the command line
as ``--exporter-option NAME=VALUE`` and in the Python API as ``options={...}``;
:func:`resolve_options` converts and validates them against the declaration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import attrs
import numpy as np

from ..errors import DnapgenError, PluginError


# --------------------------------------------------------------------------------------------
# Plants
# --------------------------------------------------------------------------------------------

@runtime_checkable
class Plant(Protocol):
    """The mechanism the actuation drives: ``accel = forward(theta, omega, tau)``.

    Required: ``name``; ``forward`` and ``inverse`` vectorised over arrays of any equal shape
    (``inverse(theta, omega, forward(theta, omega, tau)) == tau`` to rounding); ``params()``
    returning a dict name -> number such that ``factory(**plant.params())`` rebuilds the
    plant.

    Optional attributes (defaults in :data:`PLANT_DEFAULTS`):

    ``linear`` (default False)
        True when ``forward`` is linear in ``(theta, omega, tau)`` with no offset
        (``forward(a x + b y) == a forward(x) + b forward(y)``): the engine then integrates
        the ballistic phase normalized (``alpha = 1``) on its compiled path, and a stall
        threshold found for one ``alpha`` holds for all.
    ``dof`` (default 1)
        Degrees of freedom of the state. The engine integrates one DOF; a plant with
        ``dof > 1`` is rejected by :func:`check_component` until the engine supports it.

    Optional methods (the energy-balance check of ``dnapgen report`` uses them and is not
    applicable without them):

    ``energy(theta, omega)``
        Stored mechanical energy (actuation unit x displacement unit, J for N m and rad)
        with ``energy(0, 0) == 0``.
    ``dissipation(theta, omega)``
        Power (energy unit / s) the plant dissipates at that state; with ``energy`` it
        satisfies ``int tau omega dt = energy + int dissipation dt`` along any motion.
    """

    name: str

    def forward(self, theta, omega, tau):
        """Acceleration (unit/s^2) from displacement, velocity and actuation."""

    def inverse(self, theta, omega, accel):
        """Actuation that produces ``accel`` at (``theta``, ``omega``) (method eq. 2)."""

    def params(self) -> dict[str, float]:
        """JSON-able parameters; ``factory(**plant.params())`` rebuilds the plant."""


PLANT_DEFAULTS = {"linear": False, "dof": 1}


# --------------------------------------------------------------------------------------------
# Correctors
# --------------------------------------------------------------------------------------------

@runtime_checkable
class Corrector(Protocol):
    """The controller of the corrective phase: a closed-form reference or a feedback law.

    Required:

    ``plan(*, t_switch, theta, omega, accel, D, W, uniforms, plant, t_max)``
        For every trial that leaves the ballistic phase: the state at the switch (arrays, one
        per trial), the task, ``n_uniforms`` uniforms per trial (shape ``(trials,
        n_uniforms)``), the plant and the longest movement (s). Returns an opaque dict of
        arrays, one row per trial (the plan).
    ``reference(plan, trial, t)`` (``closed_form = True``)
        (theta, omega, accel) of plan rows ``trial`` at absolute times ``t`` (s), flat arrays
        of equal length. The tracking loop is exact on the planning model, so the engine
        evaluates the reference in closed form and applies ``plant.inverse`` of it as the
        actuation.
    ``torque(plan, trial, t, theta_obs, omega_obs)`` (``closed_form = False``)
        A feedback law: the actuation of plan rows ``trial`` at times ``t`` from the state
        observed ``delay`` s earlier (attribute, default 0), which the engine integrates with
        the plant from the switch state until ``end_time`` (:mod:`dnapgen.engine.feedback`).
    ``end_time(plan)``
        The time (s) at which each trial's movement ends.
    ``settings()``
        JSON-able settings; ``factory(**corrector.settings())`` rebuilds the corrector.
    ``name``, ``closed_form``, ``n_uniforms`` (how many uniforms per trial ``plan``
    consumes).

    Optional:

    ``rest(plan)``
        ``(t_rest, theta_rest)``, one value per plan row, when the reference ends at rest:
        for every ``t >= t_rest[i]``, ``reference(plan, i, t)`` is exactly ``(theta_rest[i],
        0.0, 0.0)``. The engine then fills those samples (actuation ``plant.inverse(
        theta_rest, 0, 0)``) instead of calling ``reference`` for them, so the output is
        bit-identical either way; ``t_rest`` may be later than the true start of the rest
        and ``inf`` (or NaN) where a row never rests.
    ``calibrate(data: CalibrationData) -> dict`` (classmethod or static)
        The corrector's settings (and diagnostics) from recorded trials, used by ``dnapgen
        fit``; see :class:`CalibrationData`. A ``"diagnostics"`` entry's ``"warnings"``
        (one line each, about this corrector's own settings: implausible or capped values)
        are printed by ``dnapgen fit`` with its other warnings.
    ``for_subject(*, tempo, timing, aim, timing_max, aim_max)``
        The settings of a synthetic subject derived from this one (used by subject sources):
        every duration multiplied by ``tempo``; the trial-to-trial spreads of the timing
        through ``timing`` and the spread of the aim point through ``aim``, the source's
        between-subject laws for this subject (callables ``law(value, lo=0, hi=inf) ->
        float``, e.g. :class:`dnapgen.rng.LognormalSpread`: the parent's value varied and
        held inside ``[lo, hi]`` by truncation, never clipped onto a bound). A relative
        timing spread stays below ``timing_max``, an aim spread (target widths) below
        ``aim_max``; the corrector adds its own limits as ``hi``. Without it a subject keeps
        the settings.
    ``summary(diagnostics) -> list[str]``
        Lines describing the fitted settings that ``dnapgen fit`` prints (``diagnostics``:
        the corrector's fit diagnostics).
    ``latency(plan)``
        Rest (s per trial) before the movement's onset, added to its movement time.
    ``length_settings`` (class attribute, tuple of setting names)
        Settings that are lengths in the profile's unit (the others are in target widths or
        seconds); re-expressing a profile in another unit multiplies them by the same factor.
    """

    name: str
    closed_form: bool
    n_uniforms: int

    def plan(self, *, t_switch, theta, omega, accel, D, W, uniforms, plant, t_max) -> dict:
        ...

    def reference(self, plan, trial, t):
        ...

    def end_time(self, plan):
        ...

    def settings(self) -> dict[str, Any]:
        ...


# --------------------------------------------------------------------------------------------
# Sources, readers
# --------------------------------------------------------------------------------------------

@runtime_checkable
class Source(Protocol):
    """Where subjects' profiles come from.

    ``subjects(profile, n, seed, *, first=0, spread=1.0, manager=None, **options)`` returns
    ``n`` profiles (subjects ``first .. first + n - 1``), the k-th depending only on
    ``profile``, ``seed``, ``k`` and the options. ``spread`` is a factor on the
    between-subject variation (1: as calibrated); ``manager`` is the plugin manager, to build
    the profile's plant through :func:`dnapgen.components.make_plant`.
    """

    def subjects(self, profile, n: int, seed: int, **options) -> list:
        ...


SOURCE_KEYWORDS = ("first", "spread", "manager")
"""Keywords of ``Source.subjects`` that the contract itself defines."""


class Reader(Protocol):
    """``read(path) -> list[RecordedTrial | RecordingError]`` (a callable, registered with the
    file suffixes it reads). An unreadable file raises
    :class:`~dnapgen.errors.RecordingError` naming it; a single corrupt trial in a readable
    file is a ``RecordingError`` returned in its place, so that ``fit`` can skip it."""

    def __call__(self, path) -> list:
        ...


# --------------------------------------------------------------------------------------------
# Exporters
# --------------------------------------------------------------------------------------------

@runtime_checkable
class Writer(Protocol):
    """Receives population chunks (:class:`dnapgen.population.Chunk`) in trial order.
    ``close`` makes the output appear under its final name; ``abort`` removes everything
    written."""

    def write(self, chunk) -> None: ...
    def close(self) -> None: ...
    def abort(self) -> None: ...


@runtime_checkable
class Exporter(Protocol):
    """Where a population goes. ``factory()`` returns it.

    Required: ``open(path, manifest, *, force=False, options=None) -> Writer``. ``options`` is
    passed only when the exporter declared options (``register.exporter(..., options=...)``):
    a dict with every declared option, converted and validated (:func:`resolve_options`).

    Optional:

    ``read(path) -> (trials, samples, manifest)``
        pandas frames equal to :class:`~dnapgen.population.Population`'s and the manifest;
        used by ``dnapgen report`` and by the conformance kit's round trip.
    ``write_partition(directory, index, chunk, **options) -> dict`` and
    ``finalize(directory, manifest, partitions)``
        The partition API of distributed runs: each partition is written atomically by a
        worker and returns its record ``{"index", "files", ...}``; ``finalize`` writes the
        dataset's index last. ``options`` are the options the user gave.
    ``owns(path) -> bool``
        Whether an existing ``path`` is an output of this exporter (and nothing else), so
        that ``--force`` may replace it (:mod:`dnapgen.outputs`).
    """

    def open(self, path, manifest: dict, *, force: bool = False, options=None) -> Writer: ...


# --------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Option:
    """One declared option of a component.

    ``type`` converts a value (a string from the command line, or a Python value): ``str``,
    ``int``, ``float`` or ``bool`` (``true/false/1/0/yes/no``). ``choices`` restricts the
    value (after ``str.lower()`` for strings); ``low``/``high`` bound numbers (inclusive).
    """

    type: type
    default: Any
    doc: str
    choices: tuple = ()
    low: float | None = None
    high: float | None = None

    def convert(self, name: str, value, who: str):
        fix = self.describe()
        try:
            v = _convert(self.type, value)
            if self.choices and isinstance(v, str):
                v = v.lower()
        except (TypeError, ValueError):
            raise DnapgenError(f"{who}: option {name}={value!r} is not a {self.type.__name__}; "
                               f"give {name}={fix}") from None
        if self.choices and v not in self.choices:
            raise DnapgenError(f"{who}: option {name}={value!r} is not one of "
                               f"{', '.join(map(str, self.choices))}")
        if self.type in (int, float):
            if not math.isfinite(v) or (self.low is not None and v < self.low) or (
                    self.high is not None and v > self.high):
                raise DnapgenError(f"{who}: option {name}={value!r} is out of range; "
                                   f"give {name}={fix}")
        return v

    def describe(self) -> str:
        if self.choices:
            return "|".join(map(str, self.choices))
        if self.low is not None or self.high is not None:
            lo = "-inf" if self.low is None else f"{self.low:g}"
            hi = "inf" if self.high is None else f"{self.high:g}"
            return f"{self.type.__name__} in {lo}..{hi}"
        return self.type.__name__


def _convert(typ, value):
    if typ is bool:
        if isinstance(value, bool):
            return value
        s = str(value).strip().lower()
        if s in ("1", "true", "yes", "on"):
            return True
        if s in ("0", "false", "no", "off"):
            return False
        raise ValueError(value)
    if typ is str:
        if not isinstance(value, str):
            raise TypeError(value)
        return value.strip()
    if typ is int:
        if isinstance(value, bool):
            raise TypeError(value)
        if isinstance(value, str):
            return int(value.strip())
        if float(value) != int(value):
            raise ValueError(value)
        return int(value)
    if typ is float:
        if isinstance(value, bool):
            raise TypeError(value)
        return float(value)
    return typ(value)


def check_options_spec(spec, who: str) -> dict[str, Option]:
    """A component's declared options: a mapping name -> :class:`Option` (or a tuple
    ``(type, default, doc)``), with valid names and defaults that pass their own check."""
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise PluginError(f"{who}: options must be a dict name -> Option, got {type(spec).__name__}")
    out = {}
    for name, opt in spec.items():
        if not (isinstance(name, str) and name.isidentifier()):
            raise PluginError(f"{who}: option name {name!r} is not a Python identifier")
        if isinstance(opt, tuple) and len(opt) == 3:
            opt = Option(*opt)
        if not isinstance(opt, Option):
            raise PluginError(f"{who}: option {name!r} must be a dnapgen.interfaces.Option or "
                              "(type, default, doc)")
        try:
            opt.convert(name, opt.default, who)
        except DnapgenError as exc:
            raise PluginError(f"{who}: the default of option {name!r} fails its own check ({exc})") from None
        out[name] = opt
    return out


def resolve_options(spec: Mapping[str, Option], given, who: str) -> dict[str, Any]:
    """Every declared option: the given value converted and checked, else its default.
    An unknown name is a one-line error listing the valid ones."""
    given = dict(given or {})
    unknown = sorted(set(given) - set(spec))
    if unknown:
        valid = ", ".join(f"{n} ({o.describe()})" for n, o in spec.items()) or "none"
        raise DnapgenError(f"{who} has no option {', '.join(unknown)}; valid options: {valid}")
    return {name: opt.convert(name, given[name] if name in given else opt.default, who)
            for name, opt in spec.items()}


def parse_option(text: str) -> tuple[str, str]:
    """``NAME=VALUE`` of the command line as (name, value text)."""
    if "=" not in text:
        raise ValueError(f"option {text!r} must be NAME=VALUE")
    k, v = text.split("=", 1)
    return k.strip(), v.strip()


# --------------------------------------------------------------------------------------------
# The check
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Contract:
    """What the core requires of one kind of object: methods that must be callable,
    attributes that must exist, optional methods and attribute defaults."""

    kind: str
    methods: tuple[str, ...]
    optional: tuple[str, ...] = ()
    attributes: tuple[str, ...] = ()
    defaults: dict = field(default_factory=dict)


CONTRACTS = {
    "plant": Contract("plant", ("forward", "inverse", "params"),
                      ("energy", "dissipation"), ("name",), PLANT_DEFAULTS),
    "corrector": Contract("corrector", ("plan", "end_time", "reference", "settings"),
                          ("rest", "calibrate", "for_subject", "summary", "torque", "latency"),
                          ("name", "closed_form", "n_uniforms")),
    "source": Contract("source", ("subjects",)),
    "reader": Contract("reader", ("__call__",)),
    "exporter": Contract("exporter", ("open",), ("read", "write_partition", "finalize", "owns")),
    "writer": Contract("writer", ("write", "close", "abort")),
}


class Guarded:
    """A component seen through its contract's methods: an exception raised inside one of
    them becomes a :class:`PluginError` naming the component and its plugin (a
    ``DnapgenError`` passes unchanged: it is already the one-line error). Other attributes
    pass through; a missing optional attribute of the contract reads as its default."""

    __slots__ = ("_obj", "_who", "_methods", "_defaults", "_cache")

    def __init__(self, obj, who, methods, defaults=None):
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_who", who)
        object.__setattr__(self, "_methods", frozenset(methods))
        object.__setattr__(self, "_defaults", dict(defaults or {}))
        object.__setattr__(self, "_cache", {})

    def __getattr__(self, name):
        if name in Guarded.__slots__:
            raise AttributeError(name)
        if name in self._cache:
            return self._cache[name]
        try:
            attr = getattr(self._obj, name)
        except AttributeError:
            if name in self._defaults:
                return self._defaults[name]
            raise
        if name not in self._methods or not callable(attr):
            return attr
        who = self._who

        def call(*args, **kwargs):
            try:
                return attr(*args, **kwargs)
            except DnapgenError:
                raise
            except SystemExit as exc:  # a plugin may not end the process (nor fake success)
                raise PluginError(f"{who}: {name}() called sys.exit({exc.code!r}); the plugin "
                                  "is broken") from None
            except Exception as exc:
                raise PluginError(f"{who}: {name}() raised {type(exc).__name__}: {exc}") from exc
        self._cache[name] = call
        return call

    def __repr__(self):
        return repr(self._obj)

    @property
    def unwrapped(self):
        """The component itself."""
        return self._obj


def unwrap(obj):
    """The component behind a :class:`Guarded` view (or ``obj`` itself)."""
    return obj._obj if isinstance(obj, Guarded) else obj


def check_component(kind: str, obj, who: str, *, produced_by: str = "its factory returned",
                    guard: bool = True):
    """``obj`` checked against the contract of ``kind`` and wrapped in :class:`Guarded`
    (``guard=False``: returned as it is, for callers that translate errors themselves).

    A missing required method or attribute is a one-line PluginError naming ``who`` and what
    is missing."""
    c = CONTRACTS[kind]
    obj = unwrap(obj)
    methods = c.methods
    if kind == "corrector" and getattr(obj, "closed_form", True) is False:
        methods = tuple("torque" if m == "reference" else m for m in methods)  # a feedback law
    miss = [m for m in methods if not callable(getattr(obj, m, None))]
    miss += [a for a in c.attributes if not hasattr(obj, a)]
    if miss:
        need = ", ".join(methods + c.attributes)
        article = "an" if kind[0] in "aeiou" else "a"
        raise PluginError(f"{who}: {produced_by} {type(obj).__name__!r}, which lacks "
                          f"{', '.join(miss)} ({article} {kind} needs {need})")
    if kind == "corrector" and getattr(obj, "closed_form") not in (True, False):
        raise PluginError(f"{who}: closed_form must be True (a reference in closed form) or "
                          "False (a feedback law with torque())")
    if kind == "plant":
        dof = getattr(obj, "dof", 1)
        if dof != 1:
            raise PluginError(f"{who}: dof = {dof!r} degrees of freedom; the 1-D engine "
                              "needs a 1-DOF plant (a multi-DOF plant follows 2-D paths: "
                              "dnapgen.multidof)")
    return Guarded(obj, who, c.methods + c.optional, c.defaults) if guard else obj


def optional(obj, name: str) -> Callable | None:
    """The optional method ``name`` of a (possibly guarded) component, or None."""
    if not callable(getattr(unwrap(obj), name, None)):
        return None
    return getattr(obj, name)


@attrs.frozen(kw_only=True)
class CalibrationData:
    """What ``dnapgen fit`` hands to a corrector factory's ``calibrate(data) -> dict``.

    ``trials``: one dict per usable recorded trial, as the fit's preprocessing builds it
    (task ``D``, ``W``, ``target``; ``alpha``, ``t_b`` (s), ``t_on`` (s), ``v_b``, ``end``,
    ``duration`` (s, the trial's MT); ``grid_theta``: the filtered displacement on the
    ``fs`` grid from the trial's first sample, with ``i_on``/``i_kf`` the grid indices of the
    ballistic onset and switch; the unit is the profile's). ``durations``: rows (D, W, MT) of
    every trial read, also those not usable for the DNAP. ``even``/``odd``: index arrays
    into ``trials`` (fit / validation halves). ``lam``: the per-trial fitted lam; ``psi`` the
    DNAP table; ``plant`` the plant object."""

    trials: list
    alpha_model: Any
    even: np.ndarray
    odd: np.ndarray
    durations: np.ndarray
    plant: Any
    fs: float
    unit: str
    psi: np.ndarray | None = None
    lam: np.ndarray | None = None
