"""Building components from the registry, checked against their contracts.

This module sits below both generation and fitting (it imports only the registry, the
contracts and the engine's step rule), so that every command builds its plant, corrector,
source and exporter the same way and data flows one way: CLI -> pipeline -> components ->
plugins. A component's default (``fit`` without ``--plant``, ``subjects`` without
``--source``) comes from the registry (:meth:`dnapgen.plugins.Manager.default`), never from
a name written here.
"""

from __future__ import annotations

import numpy as np

import warnings

from ..errors import DnapgenError, PluginError, ProfileError, option
from ..interfaces import check_component, resolve_options, unwrap
from ..plugins import Component, Manager


def _who(comp: Component) -> str:
    return f"{comp.kind} {comp.name!r} of plugin {comp.plugin!r}"


def _build(comp: Component, kwargs: dict, what: str):
    try:
        return comp.obj(**kwargs)
    except (TypeError, ValueError) as exc:
        hint = _valid_names(comp.obj, kwargs, "a setting" if what == "settings" else what)
        raise DnapgenError(f"{comp.kind} {comp.name!r}: bad {what}: {exc}{hint}") from None
    except Exception as exc:
        raise PluginError(f"{_who(comp)}: its factory raised {type(exc).__name__}: {exc}") from None


def check_plant(plant, name: str, plugin: str):
    """A plant built by a plugin factory, checked: its contract's methods exist, and
    forward/inverse/params work on arrays (finite, shape of the inputs; params a dict of
    numbers). Returns the guarded plant; otherwise a PluginError names the plugin."""
    who = f"plant {name!r} of plugin {plugin!r}"
    guarded = check_component("plant", plant, who)
    plant = unwrap(plant)
    x = np.array([0.0, 0.1, 0.5])
    try:
        params = plant.params()
        with np.errstate(all="ignore"):
            acc = np.asarray(plant.forward(x, x, x), dtype=float)
            tau = np.asarray(plant.inverse(x, x, x), dtype=float)
    except Exception as exc:
        raise PluginError(f"{who} failed when probed: {type(exc).__name__}: {exc}") from None
    if not isinstance(params, dict) or not all(
            isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool)
            for k, v in params.items()):
        raise PluginError(f"{who}: params() must return a dict of name -> number, got {params!r}")
    for what, arr in (("forward", acc), ("inverse", tau)):
        if arr.shape != x.shape or not np.all(np.isfinite(arr)):
            raise PluginError(f"{who}: {what}() must return a finite array of the shape of its "
                              f"inputs, got {arr!r}")
    with np.errstate(all="ignore"):
        a0 = float(np.asarray(plant.forward(np.zeros(1), np.zeros(1), np.zeros(1)), float)[0])
        a1 = float(np.asarray(plant.forward(np.zeros(1), np.zeros(1), np.ones(1)), float)[0])
    if np.isfinite(a0) and abs(a0) > 1e-9 * max(abs(a1), 1e-300):
        warnings.warn(f"{who} is not at rest at theta = 0 with zero torque (acceleration "
                      f"{a0:.3g} there, {params}): every movement starts at theta = 0 from rest, "
                      "so trials may start backwards or stall; see docs/plant-contract.md",
                      stacklevel=4)
    return guarded


def _valid_names(factory, given: dict, what: str) -> str:
    """``; valid names: J, beta`` when ``given`` has a name ``factory`` does not take."""
    import inspect
    try:
        ps = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return ""
    if any(p.kind is p.VAR_KEYWORD for p in ps):
        return ""
    names = [p.name for p in ps if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    bad = [k for k in given if k not in names]
    if not bad:
        return ""
    return (f" ({', '.join(map(repr, bad))} is not one; valid names for {what}: "
            f"{', '.join(names) or 'none'})")


def make_plant(manager: Manager, name: str | None, params: dict):
    """The plant ``name`` (the registry's default plant when None) built with ``params``."""
    comp = manager.get("plant", name) if name is not None else manager.default("plant")
    try:
        plant = comp.obj(**params)
    except (TypeError, ValueError) as exc:
        raise DnapgenError(f"plant {comp.name!r}: bad parameters {params}: {exc}"
                           f"{_valid_names(comp.obj, params, option('--plant-param', 'plant_params'))}") from None
    except Exception as exc:
        raise PluginError(f"{_who(comp)}: its factory raised {type(exc).__name__}: {exc}") from None
    return check_plant(plant, comp.name, comp.plugin)


def make_corrector(manager: Manager, name: str | None, settings: dict):
    """The corrector ``name`` (the registry's default when None) built with ``settings``."""
    comp = manager.get("corrector", name) if name is not None else manager.default("corrector")
    return check_component("corrector", _build(comp, dict(settings), "settings"), _who(comp))


def corrector_class(manager: Manager, name: str | None):
    """The corrector factory ``name`` (default when None), for its class-level hooks
    (e.g. ``calibrate``) before any settings exist: (component, factory)."""
    comp = manager.get("corrector", name) if name is not None else manager.default("corrector")
    return comp, comp.obj


def get_source(manager: Manager, name: str | None):
    """The source ``name`` (the registry's default when None), checked: (component, source)."""
    comp = manager.get("source", name) if name is not None else manager.default("source")
    return comp, check_component("source", comp.obj, _who(comp), produced_by="it registered")


def check_exporter_obj(exporter, comp: Component):
    """An exporter built by ``comp``'s factory, checked against its contract (returned
    unwrapped: the export path translates OS errors itself)."""
    return check_component("exporter", exporter, _who(comp), guard=False)


def check_writer(writer, comp: Component):
    """The writer an exporter's ``open`` returned, checked against its contract."""
    return check_component("writer", writer, _who(comp), produced_by="open() returned",
                           guard=False)


def exporter_options(comp: Component, given) -> dict | None:
    """Every declared option of exporter ``comp`` (given values checked, the rest defaults);
    None when it declares none and none were given (then ``open`` gets no ``options``)."""
    if not comp.options and not given:
        return None
    return resolve_options(comp.options, given, f"exporter {comp.name!r}")


def check_stiffness(plant, rate):
    """The plant's own time scale must be resolved by the engine's fixed RK4 step at this
    output rate (a stiff plant, e.g. a damping time constant far below the step, diverges
    to NaN)."""
    from ..engine import substeps

    h = 1.0 / (rate * substeps(rate))
    with np.errstate(all="ignore"):
        f0, fw, ft = (float(np.asarray(plant.forward(np.array([th]), np.array([om]),
                                                      np.zeros(1)), float)[0])
                      for th, om in ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0)))
        c_om, c_th = abs(fw - f0), abs(ft - f0)
        if not (np.isfinite(c_om) and np.isfinite(c_th)) or max(c_om * h, np.sqrt(c_th) * h) > 2.5:
            raise ProfileError(
                f"plant {plant.params()} is too stiff for the integration step {h:.3g} s "
                f"(|d accel/d omega| = {c_om:.3g} /s, |d accel/d theta| = {c_th:.3g} /s^2); "
                "use a higher --rate or check the plant parameters")
