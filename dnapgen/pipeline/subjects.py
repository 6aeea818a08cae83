"""Populations of subjects: drawing subject profiles from a source, writing them, pooling
knot statistics (``dnapgen subjects``, ``dnapgen generate --subjects``, ``dnapgen
pool-knots``).

The source is a registered component (the registry's default source unless one is named,
see :mod:`dnapgen.hookspecs`); core code reaches it through the plugin manager only.
"""

from __future__ import annotations

import json
from pathlib import Path

import attrs

from .. import __version__
from .. import knots as knotlib
from ..validate import whole
from ..errors import DnapgenError
from ..components import get_source
from ..outputs import Output, only_files
from ..plugins import get_manager
from ..profile import Profile, load_profile


def make_subjects(profile, n, seed, *, source=None, manager=None, **options) -> list[Profile]:
    """Subject profiles ``0 .. n-1`` of population ``seed`` from ``source``.

    Subject ``k`` depends only on (``profile``, ``seed``, ``k``, options): the same whether
    drawn alone (``first=k, n=1``) or among ``n``.
    """
    manager = manager or get_manager()
    prof = load_profile(profile)
    n = whole(n, "number of subjects")
    comp, src = get_source(manager, source)
    subs = src.subjects(prof, n, int(seed), manager=manager, **options)
    if not isinstance(subs, list) or len(subs) != n or not all(isinstance(s, Profile) for s in subs):
        raise DnapgenError(f"source {comp.name!r} (plugin {comp.plugin!r}) did not return {n} profiles")
    return subs


def owns_subjects(path) -> bool:
    """Whether directory ``path`` holds nothing but ``subject-K.json`` profile files (what
    :func:`write_subjects` writes)."""
    import re
    from ..profile import owns_profile_file
    try:
        names = [e.name for e in Path(path).iterdir()]
    except OSError:
        return False
    return (all(re.fullmatch(r"subject-\d+\.json", n) for n in names)
            and only_files(path, names)
            and all(owns_profile_file(Path(path) / n) for n in names))


def write_subjects(subjects, out, *, force=False) -> list[Path]:
    """Write each subject as ``OUT/subject-KKK.json`` (``KKK`` its index), atomically: the
    directory appears complete or not at all."""
    atomic = Output(out, is_dir=True, force=force, owned=owns_subjects)
    names = []
    try:
        width = max(3, len(str(max((s.subject or {}).get("index", i) for i, s in enumerate(subjects)))))
        for i, s in enumerate(subjects):
            k = (s.subject or {}).get("index", i)
            name = f"subject-{k:0{width}d}.json"
            (atomic.tmp / name).write_text(s.to_json())
            names.append(name)
        atomic.commit()
    except BaseException:
        atomic.abort()
        raise
    return [Path(out) / n for n in names]


def pool_profiles(paths, *, name="pooled", command=None) -> Profile:
    """One profile whose knot statistics pool those of ``paths`` (:func:`dnapgen.knots.pool`):
    the population-level statistic, across subjects. Everything else (plant, models, noise,
    corrector, tasks, DNAP) is the first profile's; ``knots.between`` is the pooled
    covariance itself, which already is a between-subject spread."""
    if len(paths) < 2:
        raise DnapgenError("pool-knots needs at least 2 profiles")
    profs = [load_profile(p) for p in paths]
    plants = {(p.plant["name"], json.dumps(p.plant.get("params", {}), sort_keys=True)) for p in profs}
    if len(plants) > 1:
        raise DnapgenError("profiles to pool were fitted through different plants "
                           f"({', '.join(sorted(n for n, _ in plants))}); DNAPs are plant-specific")
    labels = [str(p) for p in paths]
    pooled = knotlib.pool([p.knots for p in profs], labels)
    pooled["between"] = {"cov": pooled["cov"], "source": pooled["source"]}
    first = profs[0]
    prov = {"command": command or "dnapgen.subjects.pool_profiles(...)",
            "dnapgen_version": __version__,
            "pooled_from": [{"profile": lab, "name": p.name, "knots_source": (p.knots or {}).get("source")}
                            for lab, p in zip(labels, profs)],
            "knots_source": pooled["source"],
            "other_fields_from": labels[0]}
    out = attrs.evolve(first, name=name, knots=pooled, provenance=prov,
                       description=f"knot statistics pooled across {len(profs)} subjects; "
                                   f"other fields from {first.name!r}")
    Profile.from_dict(out.to_dict())  # validates the pooled statistics like any profile
    return out
