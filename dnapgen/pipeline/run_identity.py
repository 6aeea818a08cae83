"""What identifies a distributed run: the plan shipped as its parameters, the run key of
everything that determines the partitions, and the code that computes the numbers (sha256
per source file of dnapgen and of the run's plugins, numpy and scipy versions).

Same parameters on other code (another build, or an editable install edited since a worker
started) would give other numbers: a worker compares the files of the modules it has loaded
with the client's table and refuses to compute on a difference; each sidecar records them,
and --resume reuses a partition only if they still match the code on disk.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

def plan_spec(plan) -> dict:
    """Keyword arguments that rebuild ``plan`` (profiles as objects, tasks parsed)."""
    plant, plant_params, allow = plan.plant_override
    spec = dict(profile=plan.profile, tasks=[list(t) for t in plan.tasks],
                trials=plan.trials_per_task, seed=plan.seed, rate=plan.rate, plant=plant,
                plant_params=dict(plant_params or {}), corrector=plan.corrector_name,
                allow_plant_mismatch=bool(allow))
    if plan.n_subjects > 1 or plan.subject_profiles[0] is not plan.profile:
        spec["subject_profiles"] = list(plan.subject_profiles)
    spec["first_subject"] = plan.first_subject
    return spec


def run_key(manifest: dict, n_trials: int, chunk_size: int, exporter: str,
            exporter_version: str, options: dict | None = None) -> str:
    """Hash of everything that determines the partitions (not the command line); the
    exporter options the user gave count only when there are some."""
    m = {k: v for k, v in manifest.items() if k != "command"}
    what = {"manifest": m, "n_trials": n_trials, "chunk_size": chunk_size,
            "exporter": exporter, "exporter_version": exporter_version}
    if options:
        what["exporter_options"] = options
    blob = json.dumps(what, sort_keys=True, allow_nan=False, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


# Same parameters on other code (another build, or an editable install edited since a worker
# started) would give other numbers. Sources are hashed per file: ``dnapgen/engine/batch.py`` or
# ``<plugin>/<file>.py`` -> sha256. A worker compares the files of the modules it has loaded
# with the client's table and refuses to compute on a difference; each sidecar records them,
# and --resume reuses a partition only if they still match the code on disk.

def _package_files(init: Path, prefix: str) -> dict[str, Path]:
    if init.name == "__init__.py":
        base = init.parent
        return {f"{prefix}/{q.relative_to(base).as_posix()}": q for q in sorted(base.rglob("*.py"))}
    return {f"{prefix}/{init.name}": init}


def _hash_file(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return "unreadable"


_CORE_FILES = _package_files(Path(__file__).parents[1] / "__init__.py", "dnapgen")
_CODE: dict[str, str] = {rel: _hash_file(p) for rel, p in _CORE_FILES.items()}
"""Hashes taken when this module is imported (on a worker: with dnapgen, at its first task)."""


def _libraries() -> dict[str, str]:
    """Versions of the numerical libraries the engine computes with (``lib/numpy`` ...)."""
    import numpy
    import scipy
    return {"lib/numpy": numpy.__version__, "lib/scipy": scipy.__version__}


def _component_plugins(manager, manifest: dict, exporter: str) -> dict[str, Path]:
    """name -> module file of the plugins providing the run's plant, corrector, exporter."""
    out = {}
    for kind, name in (("plant", manifest["plant"]["name"]),
                       ("corrector", manifest["corrector"]["name"]), ("exporter", exporter)):
        comp = manager.components[kind].get(name)
        module = manager.pm.get_plugin(comp.plugin) if comp is not None else None
        f = getattr(module, "__file__", None)
        if f:
            out[comp.plugin] = Path(f)
    return out


def code_table(manager, manifest: dict, exporter: str) -> dict[str, str]:
    """sha256 per source file of dnapgen and of the plugins the run uses, and the numpy and
    scipy versions (client side)."""
    table = dict(_CODE)
    table.update(_libraries())
    for plugin, f in _component_plugins(manager, manifest, exporter).items():
        for rel, p in _package_files(f, plugin).items():
            table.setdefault(rel, _hash_file(p))
            _CODE.setdefault(rel, table[rel])
    return table


def loaded_code(manager, manifest: dict, exporter: str) -> dict[str, str]:
    """sha256 of the source files of the dnapgen and plugin modules loaded in this process,
    and the numpy and scipy versions."""
    roots = {"dnapgen": Path(__file__).parents[1]}
    for plugin, f in _component_plugins(manager, manifest, exporter).items():
        roots[plugin] = f.parent if f.name == "__init__.py" else f
    out = {}
    for mod in list(sys.modules.values()):
        f = getattr(mod, "__file__", None)
        if not f:
            continue
        f = Path(f)
        for prefix, root in roots.items():
            if f == root:
                rel = f"{prefix}/{f.name}"
            elif root.is_dir() and root in f.parents:
                rel = f"{prefix}/{f.relative_to(root).as_posix()}"
            else:
                continue
            if rel not in _CODE:
                _CODE[rel] = _hash_file(f)
            out[rel] = _CODE[rel]
    out.update(_libraries())
    return out


def code_differences(recorded: dict, current: dict) -> list[str]:
    return sorted(rel for rel, h in recorded.items() if current.get(rel) != h)
