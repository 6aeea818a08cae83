"""Recordings read through the reader components, with one-line errors naming the file."""

from __future__ import annotations

from pathlib import Path

from ..errors import DnapgenError, PluginError, RecordingError
from ..recording import RecordedTrial, Trials

def read_recordings(paths, manager, reader=None, *, strict=False):
    """Read recording files with their readers: a list of ``(path, reader name, trials,
    unreadable)``, ``trials`` the readable :class:`RecordedTrial` objects, ``unreadable`` the
    messages of the file's corrupt trials (a reader returns a :class:`RecordingError` in a
    corrupt trial's place; ``strict`` raises the first). A file that cannot be read at all,
    or has no readable trial, is a :class:`RecordingError`."""
    out = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise RecordingError(f"recording {str(p)!r} does not exist")
        if reader:
            comp = manager.get("reader", reader)
        else:
            comps = [c for c in manager.components["reader"].values() if p.suffix.lower() in c.suffixes]
            if not comps:
                known = ", ".join(f"{c.name} ({' '.join(c.suffixes)})" for c in manager.components["reader"].values())
                raise RecordingError(f"{p}: no reader for suffix {p.suffix!r}; pass --reader (known: {known})")
            comp = comps[0]
        who = f"reader {comp.name!r} of plugin {comp.plugin!r}"
        try:
            trials = comp.obj(p)
        except DnapgenError:
            raise
        except OSError as exc:
            raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
        except Exception as exc:
            raise PluginError(f"{who} failed on {p}: {type(exc).__name__}: {exc}") from None
        if not trials:
            raise RecordingError(f"{p}: no trials")
        if not isinstance(trials, (list, tuple)) or not all(
                isinstance(t, (RecordedTrial, RecordingError)) for t in trials):
            raise PluginError(f"{who} returned {type(trials).__name__} for {p}; a reader must "
                              "return a list of dnapgen.recording.RecordedTrial (or "
                              "RecordingError in the place of a corrupt trial)")
        bad = [str(t) for t in trials if isinstance(t, RecordingError)]
        good = Trials((t for t in trials if isinstance(t, RecordedTrial)),
                      notes=[str(n) for n in getattr(trials, "notes", ())])
        if bad and (strict or not good):
            raise RecordingError(bad[0] if strict else
                                 f"{p}: no readable trial ({len(bad)} corrupt; first: {bad[0]})")
        out.append((p, comp.name, good, bad))
    return out
