"""Plugin manager: loads built-in and third-party plugins and holds their components.

Order of loading (explicit, as in tox): entry points of the group ``dnapgen`` (built-in
plugins come through this group too), then ``*.py`` files of a plugins directory
(``--plugins-dir`` or ``DNAPGEN_PLUGINS_DIR``), then ``check_pending()`` so that a
misspelled hook name is an error naming its plugin. ``DNAPGEN_LOAD_PLUGINS`` (comma
separated names) restricts loading to the named plugins.

A plugin that fails to import or whose hook raises is skipped with a warning and listed as
broken by ``dnapgen plugins``; so is one that calls ``sys.exit`` or prints to stdout while it
is imported or its hook runs (stdout is dnapgen's: ``dnapgen plugins`` writes JSON there), and
a plugin file whose name is already taken (``csv.py`` next to the built-in ``csv``). A
misspelled hook or a component name registered twice is a load-time
:class:`~dnapgen.errors.PluginError`.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import sys
import warnings
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import pluggy

from .. import hookspecs
from ..errors import PluginError

KINDS = ("plant", "source", "reader", "corrector", "exporter")
ENV_PLUGINS_DIR = "DNAPGEN_PLUGINS_DIR"
ENV_ALLOW = "DNAPGEN_LOAD_PLUGINS"


@dataclass(frozen=True)
class Component:
    """One named thing a plugin provides."""

    kind: str
    name: str
    obj: Any
    plugin: str
    suffixes: tuple[str, ...] = ()
    options: dict = field(default_factory=dict)
    """Declared options, name -> :class:`dnapgen.interfaces.Option` (exporters)."""
    default: bool = False
    """Marked by its plugin as the default of its kind (:meth:`Manager.default`)."""


class Register:
    """Passed to every ``dnapgen_register_*`` hook; records what one plugin provides."""

    def __init__(self, manager: "Manager", plugin: str):
        self._manager = manager
        self._plugin = plugin

    def _add(self, kind, name, obj, suffixes=(), *, options=None, default=False):
        if not isinstance(name, str) or not name.isidentifier():
            raise PluginError(
                f"plugin {self._plugin!r} registered a {kind} with an invalid name {name!r}; "
                "use a Python identifier"
            )
        table = self._manager.components[kind]
        if name in table:
            other = table[name].plugin
            raise PluginError(
                f"plugin {self._plugin!r} registers {kind} {name!r}, already registered by "
                f"plugin {other!r}; rename one of them or disable one with {ENV_ALLOW}"
            )
        from ..interfaces import check_options_spec
        spec = check_options_spec(options, f"plugin {self._plugin!r}, {kind} {name!r}")
        if default:
            for other in table.values():
                if other.default:
                    raise PluginError(
                        f"plugin {self._plugin!r} marks {kind} {name!r} as the default, but "
                        f"plugin {other.plugin!r} already marked {kind} {other.name!r}; "
                        f"disable one of them with {ENV_ALLOW}")
        table[name] = Component(kind, name, obj, self._plugin, tuple(suffixes), spec, bool(default))

    def plant(self, name: str, factory, *, default: bool = False) -> None:
        """Register a plant factory ``factory(**params) -> Plant``
        (:class:`dnapgen.interfaces.Plant`); ``default`` makes it the plant of commands
        that are given none."""
        self._add("plant", name, factory, default=default)

    def source(self, name: str, source, *, default: bool = False) -> None:
        """Register a subject source (:class:`dnapgen.interfaces.Source`)."""
        self._add("source", name, source, default=default)

    def reader(self, name: str, read, suffixes=()) -> None:
        """Register a recording reader ``read(path) -> list[RecordedTrial]``."""
        self._add("reader", name, read, suffixes)

    def corrector(self, name: str, factory, *, default: bool = False) -> None:
        """Register a corrector factory ``factory(**settings) -> Corrector``
        (:class:`dnapgen.interfaces.Corrector`)."""
        self._add("corrector", name, factory, default=default)

    def exporter(self, name: str, factory, suffixes=(), *, options=None) -> None:
        """Register an exporter factory ``factory() -> Exporter``
        (:class:`dnapgen.interfaces.Exporter`), chosen by the ``suffixes`` of ``--out``
        (``"/"``: a directory); ``options`` declares its options, name ->
        :class:`dnapgen.interfaces.Option`."""
        self._add("exporter", name, factory, suffixes, options=options)


class _PluginMisbehaved(Exception):
    """Plugin code called sys.exit or wrote to stdout."""


@contextlib.contextmanager
def _plugin_code(what: str):
    """Run plugin code: ``SystemExit`` and anything printed on stdout become
    :class:`_PluginMisbehaved` (the text is discarded, it never reaches dnapgen's stdout)."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    except SystemExit as exc:
        raise _PluginMisbehaved(f"{what} called sys.exit({exc.code!r})") from None
    text = buf.getvalue()
    if text:
        first = text.strip().splitlines()[0][:80] if text.strip() else repr(text[:20])
        raise _PluginMisbehaved(f"{what} printed to stdout ({first!r}), which is dnapgen's "
                                "output; plugins must log to stderr or use warnings")


@dataclass
class PluginInfo:
    name: str
    origin: str
    version: str
    hooks: list[str] = field(default_factory=list)
    error: str | None = None


class Manager:
    """Wraps ``pluggy.PluginManager("dnapgen")`` and the components registered through it."""

    def __init__(self, plugins_dir: str | os.PathLike | None = None, *, entry_points: bool = True,
                 extra: list[tuple[str, Any]] | None = None, strict: bool = True):
        self.strict = strict
        self.pm = pluggy.PluginManager("dnapgen")
        self.pm.add_hookspecs(hookspecs)
        self.components: dict[str, dict[str, Component]] = {k: {} for k in KINDS}
        self.infos: dict[str, PluginInfo] = {}
        allow = os.environ.get(ENV_ALLOW)
        self._allow = None if allow is None else {s.strip() for s in allow.split(",") if s.strip()}
        self.plugins_dir = None
        self.skipped: set[str] = set()  # plugins found but left out by the allow-list
        self.unknown_allowed: list[str] = []  # allow-list names no plugin has
        for name, module in extra or ():
            self._register(name, module, "inline", "")
        if entry_points:
            self._load_entry_points()
        if plugins_dir is None:
            plugins_dir = os.environ.get(ENV_PLUGINS_DIR) or None
        if plugins_dir is not None:
            self.plugins_dir = str(plugins_dir)
            self._load_dir(Path(plugins_dir))
        self._check_and_collect()
        if self._allow is not None:
            self._check_allow_list()

    def _check_allow_list(self) -> None:
        """A name in the allow-list that no entry point or plugin file has is a typo (or a
        plugin not installed): say so instead of silently loading less."""
        self.unknown_allowed = sorted(self._allow - set(self.infos) - self.skipped)
        if self.unknown_allowed:
            known = ", ".join(sorted(set(self.infos) | self.skipped)) or "none"
            warnings.warn(f"{ENV_ALLOW} names {', '.join(map(repr, self.unknown_allowed))}, "
                          f"which no installed plugin or plugin file has; known plugins: {known}",
                          stacklevel=3)

    # -- loading ---------------------------------------------------------------------------
    def _allowed(self, name: str) -> bool:
        if self._allow is None or name in self._allow:
            return True
        self.skipped.add(name)
        return False

    def _load_entry_points(self) -> None:
        for ep in sorted(metadata.entry_points(group="dnapgen"), key=lambda e: e.name):
            if not self._allowed(ep.name) or ep.name in self.infos:
                continue
            version = ep.dist.version if ep.dist is not None else ""
            try:
                with _plugin_code("its import"):
                    module = ep.load()
            except _PluginMisbehaved as exc:
                self._broken(ep.name, f"entry point {ep.value}", version, str(exc))
                continue
            except Exception as exc:  # a broken third-party plugin must not break dnapgen
                self._broken(ep.name, f"entry point {ep.value}", version,
                             f"import failed: {type(exc).__name__}: {exc}")
                continue
            self._register(ep.name, module, f"entry point {ep.value}", version)

    def _load_dir(self, directory: Path) -> None:
        if not directory.is_dir():
            raise PluginError(f"plugins directory {str(directory)!r} does not exist; "
                              f"pass an existing directory to --plugins-dir or {ENV_PLUGINS_DIR}")
        for path in sorted(directory.glob("*.py")):
            name = path.stem
            if not self._allowed(name) or name.startswith("_"):
                continue
            if name in self.infos:
                self._broken(path.name, f"file {path}", "", f"its name {name!r} is already "
                             "the name of a loaded plugin; rename the file")
                continue
            modname = f"dnapgen_plugins_dir.{name}"
            try:
                spec = importlib.util.spec_from_file_location(modname, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[modname] = module
                with _plugin_code("its import"):
                    spec.loader.exec_module(module)
            except _PluginMisbehaved as exc:
                sys.modules.pop(modname, None)
                self._broken(name, f"file {path}", "", str(exc))
                continue
            except Exception as exc:
                sys.modules.pop(modname, None)
                self._broken(name, f"file {path}", "", f"import failed: {type(exc).__name__}: {exc}")
                continue
            self._register(name, module, f"file {path}", "")

    def _broken(self, name, origin, version, message):
        self.infos[name] = PluginInfo(name, origin, version, [], message)
        warnings.warn(f"plugin {name!r} is broken and was skipped ({message})",
                      stacklevel=3)

    def _register(self, name, module, origin, version) -> None:
        try:
            self.pm.register(module, name=name)
        except Exception as exc:
            # a failed register() can leave a plugin half-registered (pluggy issue 733)
            try:
                self.pm.unregister(name=name)
            except Exception:
                pass
            msg = f"plugin {name!r} ({origin}) cannot be registered: {exc}"
            if self.strict:
                raise PluginError(msg) from None
            self.infos[name] = PluginInfo(name, origin, version, [], msg)
            return
        hooks = sorted(h.name for h in (self.pm.get_hookcallers(module) or []))
        self.infos[name] = PluginInfo(name, origin, version, hooks)

    def _check_and_collect(self) -> None:
        for name, info in self.infos.items():
            if info.error:
                continue
            plugin = self.pm.get_plugin(name)
            for attr in dir(plugin):
                if (attr.startswith("dnapgen_") and callable(getattr(plugin, attr))
                        and not hasattr(self.pm.hook, attr)):
                    self._fail(name, f"plugin {name!r} ({info.origin}) implements unknown hook "
                                     f"{attr!r}; known hooks: {', '.join(self.hook_names())}")
                    break
        try:
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            name = self.pm.get_name(exc.plugin) or "?"
            self._fail(name, f"plugin {name!r}: {exc}")
        for hook_name in self.hook_names():
            caller = getattr(self.pm.hook, hook_name)
            for impl in caller.get_hookimpls():
                info = self.infos[impl.plugin_name]
                if info.error:
                    continue
                try:
                    with _plugin_code(f"hook {hook_name}"):
                        impl.function(register=Register(self, impl.plugin_name))
                except PluginError as exc:
                    self._fail(impl.plugin_name, str(exc))
                except _PluginMisbehaved as exc:
                    info.error = str(exc)
                    self._drop(impl.plugin_name)
                    warnings.warn(f"plugin {impl.plugin_name!r} is broken and was "
                                  f"skipped ({info.error})", stacklevel=2)
                except Exception as exc:
                    info.error = f"hook {hook_name} raised {type(exc).__name__}: {exc}"
                    self._drop(impl.plugin_name)
                    warnings.warn(f"plugin {impl.plugin_name!r} is broken and was "
                                  f"skipped ({info.error})", stacklevel=2)

    def _fail(self, plugin: str, message: str) -> None:
        """A load-time error: raised when strict, else the plugin is marked broken."""
        if self.strict:
            raise PluginError(message)
        if plugin in self.infos:
            self.infos[plugin].error = message
        self._drop(plugin)

    def _drop(self, plugin: str) -> None:
        for table in self.components.values():
            for key in [k for k, c in table.items() if c.plugin == plugin]:
                del table[key]
        try:
            self.pm.unregister(name=plugin)
        except Exception:
            pass

    # -- queries ---------------------------------------------------------------------------
    @staticmethod
    def hook_names() -> list[str]:
        return sorted(n for n in dir(hookspecs) if n.startswith("dnapgen_register_"))

    def get(self, kind: str, name: str) -> Component:
        table = self.components[kind]
        if name not in table:
            known = ", ".join(sorted(table)) or "none"
            raise PluginError(f"unknown {kind} {name!r}; available: {known} "
                              f"(see `dnapgen plugins`){self._hint()}")
        return table[name]

    def default(self, kind: str) -> Component:
        """The component of ``kind`` that its plugin marked as the default; when none is
        marked, the only one registered. Otherwise a one-line error asking for a name."""
        table = self.components[kind]
        marked = [c for c in table.values() if c.default]
        if marked:
            return marked[0]
        if len(table) == 1:
            return next(iter(table.values()))
        known = ", ".join(sorted(table)) or "none"
        raise PluginError(f"no default {kind}: no plugin marks one as the default; name one "
                          f"(available: {known})")

    def _hint(self) -> str:
        """Why a component may be missing: plugins left out by the allow-list, or a plugin
        file in a directory that was not given."""
        if self._allow is not None and self.skipped:
            return (f"; {ENV_ALLOW}={','.join(sorted(self._allow))} left out the plugins "
                    f"{', '.join(sorted(self.skipped))}: add the one that provides it")
        if self.plugins_dir is None:
            return (f"; if a plugin file provides it, pass --plugins-dir DIR (or set "
                    f"{ENV_PLUGINS_DIR})")
        return ""

    def describe(self) -> list[dict]:
        out = []
        for name in sorted(self.infos):
            info = self.infos[name]
            provides = {k: sorted(c.name for c in self.components[k].values() if c.plugin == name)
                        for k in KINDS}
            mine = [c for k in KINDS for c in self.components[k].values() if c.plugin == name]
            options = {f"{c.kind} {c.name}": {o: f"{spec.describe()} (default {spec.default!r}): {spec.doc}"
                                              for o, spec in c.options.items()}
                       for c in mine if c.options}
            defaults = sorted(f"{c.kind} {c.name}" for c in mine if c.default)
            out.append({
                "name": name,
                "origin": info.origin,
                "version": info.version,
                "hooks": info.hooks,
                "provides": {k: v for k, v in provides.items() if v},
                **({"defaults": defaults} if defaults else {}),
                **({"options": options} if options else {}),
                "status": "broken" if info.error else "ok",
                **({"error": info.error} if info.error else {}),
            })
        return out


_default: dict[tuple, Manager] = {}


def get_manager(plugins_dir: str | os.PathLike | None = None) -> Manager:
    """The process-wide manager for ``plugins_dir`` and the plugin environment variables
    (created on first use; a changed allow-list or plugins directory gets its own)."""
    key = (None if plugins_dir is None else str(plugins_dir), os.environ.get(ENV_ALLOW),
           os.environ.get(ENV_PLUGINS_DIR))
    if key not in _default:
        _default[key] = Manager(plugins_dir)
    return _default[key]
