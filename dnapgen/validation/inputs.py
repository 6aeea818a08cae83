"""The report's inputs: a population read back through its exporter or generated from a
profile, checked, and the profile its manifest names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DnapgenError
from .thresholds import RATE



def _exporter_reader(path: Path, fmt, manager):
    """The ``read`` of the exporter that wrote ``path`` (``fmt``, else by suffix; a plain
    directory is the exporter registered for ``/``)."""
    table = manager.components["exporter"]
    if fmt:
        comp = manager.get("exporter", fmt)
    else:
        suffix = path.suffix.lower()
        cands = [c for c in table.values() if suffix and suffix in c.suffixes]
        if not cands and path.is_dir():
            cands = [c for c in table.values() if "/" in c.suffixes]
        if not cands:
            known = ", ".join(f"{c.name} ({' '.join(c.suffixes)})" for c in table.values())
            raise DnapgenError(f"cannot tell which exporter wrote {str(path)!r}; pass --format "
                               f"(known: {known})")
        comp = cands[0]
    read = getattr(comp.obj, "read", None)
    if not callable(read):
        raise DnapgenError(f"exporter {comp.name!r} cannot read its output back (no read()); "
                           "report on a CSV or Parquet population instead")
    return comp.name, read


def load_run(run, *, trials=200, seed=0, tasks=None, rate=RATE, fmt=None, manager=None,
             unit=None):
    """(trials, samples, manifest, description) of RUN: an exported population (read back
    through its exporter) or a profile name/path generated with the given options."""
    from ..generate import generate
    from ..plugins import get_manager

    manager = manager or get_manager()
    p = Path(str(run))
    if p.exists() and not (p.is_file() and p.suffix.lower() == ".json"):
        name, read = _exporter_reader(p, fmt, manager)
        try:
            tr, sa, manifest = read(p)
        except DnapgenError:
            raise
        except (OSError, ValueError, KeyError, TypeError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DnapgenError(f"cannot read population {str(p)!r} with the {name} exporter's "
                               f"reader ({type(exc).__name__}: {msg}); is it a complete dnapgen "
                               "output?") from None
        _check_population(tr, sa, p)
        return tr, sa, manifest or {}, f"population {p} ({name})"
    from ..profile import shipped_profiles
    if not p.exists() and str(run) not in shipped_profiles():
        shipped = ", ".join(sorted(shipped_profiles())) or "none"
        raise DnapgenError(f"{str(run)!r} does not exist: RUN is an exported population (a CSV "
                           "directory, a .parquet dataset, ...), a profile JSON file or a "
                           f"shipped profile name ({shipped})")
    pop = generate(str(run), tasks=tasks, trials=trials, seed=seed, rate=rate, manager=manager,
                   unit=unit)
    desc = (f"profile {run!r}, {trials} trials per task x {len(pop.manifest['tasks'])} tasks, "
            f"seed {seed}")
    return pop.trials, pop.samples, pop.manifest, desc


def _check_population(tr, sa, p):
    """A population read back must be whole: the columns of the export, finite numbers,
    unique trials, and samples for exactly the trials listed (an edited or truncated file
    otherwise yields silently wrong metrics or a crash deep in a metric)."""
    from ..population import SAMPLE_COLUMNS, TRIAL_COLUMNS

    def bad(why):
        return DnapgenError(f"population {str(p)!r} is damaged: {why}; regenerate it "
                            "(dnapgen writes complete outputs only)")
    for frame, cols, what in ((tr, TRIAL_COLUMNS, "trials"), (sa, SAMPLE_COLUMNS, "samples")):
        if not isinstance(frame, pd.DataFrame):
            raise bad(f"its {what} are not a table")
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise bad(f"{what} lack column(s) {', '.join(missing)}")
        num = [c for c in cols if c not in ("phase", "status", "hit")]
        vals = frame[num].apply(pd.to_numeric, errors="coerce").to_numpy(float)
        if not np.all(np.isfinite(vals)):
            r, c = np.argwhere(~np.isfinite(vals))[0]
            raise bad(f"{what} row {int(r)}: {num[c]} is missing or not a finite number")
    if tr["trial"].duplicated().any():
        raise bad(f"trial {tr['trial'][tr['trial'].duplicated()].iloc[0]} is listed twice")
    have, listed = set(pd.unique(sa["trial"])), set(tr["trial"])
    if have != listed:
        odd = sorted(have ^ listed)[:3]
        raise bad(f"samples and trials disagree on trial(s) {odd} (truncated file?)")


def _manifest_profile(manifest):
    from ..profile import Profile

    prof = (manifest or {}).get("profile")
    if isinstance(prof, list):
        prof = prof[0] if prof else None
    if not isinstance(prof, dict):
        return None
    try:
        return Profile.from_dict(prof, "manifest profile")
    except DnapgenError:
        return None
