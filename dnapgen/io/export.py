"""Choosing an exporter and streaming chunks to it; the atomic-output seam itself is
:mod:`dnapgen.outputs` (re-exported here for exporters: ``AtomicPath``, ``write_file_atomic``,
``write_json_atomic``)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from ..errors import DnapgenError, PluginError, option
from ..outputs import COMMITTED, Output, signals_held, write_file_atomic, write_json_atomic  # noqa: F401
from ..plugins import Manager, get_manager


# The output seam lives in dnapgen.outputs; exporters import these names from here.
AtomicPath = Output
_signals_held = signals_held


def sha256_file(path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def label_codes(values, labels, what: str):
    """A chunk's int8 label codes (``phase``, ``status``) as an int8 array, checked to index
    ``labels``: exporters write them as dictionary columns over ``labels``."""
    import numpy as np

    codes = np.asarray(values)
    if codes.size and (codes.min() < 0 or codes.max() >= len(labels)):
        raise DnapgenError(f"{what} code out of range 0..{len(labels) - 1} in a chunk; "
                           "chunks must come from dnapgen.generate or Population.chunks")
    return codes.astype(np.int8, copy=False)


def warn_if_not_radians(manifest: dict, what: str) -> None:
    """Animation exporters show theta as an angle: warn when the profile unit is not rad."""
    import warnings
    unit = manifest.get("unit")
    if unit not in (None, "rad"):
        warnings.warn(f"profile unit is {unit!r}, not 'rad': the {what} rotation shows theta "
                      "as if it were radians", stacklevel=4)


def choose_exporter(path, fmt: str | None, manager: Manager):
    """Exporter component for ``--format`` or, without it, for the suffix of ``--out``."""
    if fmt:
        return manager.get("exporter", fmt)
    s = str(path)
    table = manager.components["exporter"]
    if s.endswith(("/", os.sep)) or Path(s).suffix == "":
        for c in table.values():
            if "/" in c.suffixes:
                return c
    suffix = Path(s).suffix.lower()
    for c in table.values():
        if suffix and suffix in c.suffixes:
            return c
    known = ", ".join(f"{c.name} ({' '.join(c.suffixes)})" for c in table.values())
    raise DnapgenError(f"cannot tell the output format of {s!r}; pass "
                      f"{option('--format', 'format=NAME')} (known: {known})")


def declare_exporter_outputs(manager) -> None:
    """Tell the output seam how every registered exporter recognises its outputs (their
    optional ``owns(path)``), so that --force may replace one format's output with another's."""
    from ..outputs import exporter_recognisers
    exporter_recognisers(getattr(c.obj, "owns", None) for c in manager.components["exporter"].values())


def write_chunks(chunks, path, manifest, *, fmt=None, force=False, manager=None, options=None):
    """Stream ``chunks`` to ``path`` through the chosen exporter; returns the exporter name.
    ``options`` are the exporter's options (name -> value, checked against what it declares)."""
    from ..components import check_exporter_obj, check_writer, exporter_options

    manager = manager or get_manager()
    comp = choose_exporter(path, fmt, manager)
    declare_exporter_outputs(manager)
    who = f"exporter {comp.name!r} of plugin {comp.plugin!r}"
    opts = exporter_options(comp, options)
    exporter = check_exporter_obj(_plugin_call(who, "factory", path, comp.obj), comp)
    extra = {} if opts is None else {"options": opts}
    writer = _plugin_call(who, "open", path, exporter.open,
                          Path(str(path).rstrip("/") or str(path)), manifest, force=force, **extra)
    try:
        check_writer(writer, comp)
    except PluginError:
        if callable(getattr(writer, "abort", None)):
            writer.abort()
        raise
    try:
        for c in chunks:  # errors while generating propagate unchanged
            _plugin_call(who, "write", path, writer.write, c)
        _plugin_call(who, "close", path, writer.close)
    except BaseException:
        try:
            writer.abort()
        except Exception as exc:  # keep the original error; say what may be left
            warnings.warn(f"{who}: abort() failed ({type(exc).__name__}: {exc}); remove any "
                          f"hidden temporary next to {str(path)!r}")
        raise
    return comp.name


def _plugin_call(who, what, path, fn, *args, **kw):
    """Call an exporter method: OS errors (disk full, permissions) become one clear
    DnapgenError, other failures of the plugin a PluginError naming it."""
    try:
        return fn(*args, **kw)
    except DnapgenError:
        raise
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise DnapgenError(f"cannot write output {str(path)!r}: {reason}"
                           f"{' (' + str(exc.filename) + ')' if getattr(exc, 'filename', None) else ''}; "
                           "nothing was left under that name") from None
    except SystemExit as exc:  # a plugin may not end the process (nor fake success)
        raise PluginError(f"{who}: {what} called sys.exit({exc.code!r}); the plugin is "
                          "broken") from None
    except Exception as exc:
        raise PluginError(f"{who}: {what} raised {type(exc).__name__}: {exc}") from None


def export(population, path, format: str | None = None, *, force=False, chunk_size=10_000,
           manager=None, options=None) -> str:
    """Write a :class:`~dnapgen.population.Population` to ``path`` (format from the
    suffix or ``format``; ``options`` the exporter's options, e.g. ``{"compression":
    "zstd"}``). Returns the exporter name."""
    return write_chunks(population.chunks(chunk_size), path, population.manifest, fmt=format,
                        force=force, manager=manager, options=options)
