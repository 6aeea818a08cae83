"""Import paths of modules that live in the package's folders under a shorter, public name:
``import dnapgen.report`` gives :mod:`dnapgen.validation.report` itself (one module object,
so attributes set on either name are the same), loaded on first import like any module.
docs/architecture.md lists the folders and what each module owns."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

PACKAGE = __name__.rpartition(".")[0]

# public name (dnapgen.NAME) -> the module's place in the folders
MOVED = {
    # the method: the DNAP and its knots, the profile, the building blocks of correctors, the lateral model
    "dnap": "method.dnap",
    "knots": "method.knots",
    "profile": "method.profile",
    "submovement": "method.submovement",
    "lateral": "method.lateral",
    # the pipeline: plan, seeds, population, subjects, distributed runs, 2-D and the arm
    "generate": "pipeline.generate",
    "population": "pipeline.population",
    "subjects": "pipeline.subjects",
    "distributed": "pipeline.distributed",
    "pointing": "pipeline.pointing",
    "multidof": "pipeline.multidof",
    "rng": "pipeline.rng",
    # I/O: atomic outputs, the exporters' common parts, recorded trials
    "outputs": "io.outputs",
    "export": "io.export",
    "recording": "io.recording",
    # the plugin side: hookspecs, the manager, the contracts, construction, conformance kit
    "hookspecs": "registry.hookspecs",
    "plugins": "registry.manager",
    "interfaces": "registry.interfaces",
    "components": "registry.components",
    "testing": "registry.testing",
    # validation
    "report": "validation.report",
    "motion": "validation.motion",
    "report2d": "validation.report2d",
}


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        parent, _, name = fullname.rpartition(".")
        if parent != PACKAGE or name not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        module = importlib.import_module(f"{PACKAGE}.{MOVED[spec.name.rpartition('.')[2]]}")
        spec.loader_state = module.__spec__
        return module

    def exec_module(self, module):
        # the import system gave the module the public name's spec: give it back its own
        module.__spec__ = module.__spec__.loader_state


def install():
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
