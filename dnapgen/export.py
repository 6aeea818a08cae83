"""Choosing an exporter and writing outputs atomically (temporary name, rename when complete)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from .errors import DnapgenError
from .plugins import Manager, get_manager


class AtomicPath:
    """A temporary sibling of ``final`` that becomes ``final`` on :meth:`commit`.

    Nothing ever appears under the final name until the output is complete; :meth:`abort`
    removes the temporary. ``force`` allows replacing an existing output.
    """

    def __init__(self, final, *, is_dir: bool, force: bool = False):
        self.final = Path(final)
        self.is_dir = is_dir
        parent = self.final.parent
        if str(self.final).strip() == "" or self.final.name in ("", ".", ".."):
            raise DnapgenError(f"output path {str(final)!r} has no name; give e.g. --out run/")
        if not parent.exists():
            raise DnapgenError(f"output directory {str(parent)!r} does not exist; create it first")
        if not os.access(parent, os.W_OK):
            raise DnapgenError(f"output directory {str(parent)!r} is not writable; choose another --out")
        if self.final.exists() and not force:
            raise DnapgenError(f"output {str(self.final)!r} already exists; remove it or pass --force")
        self.tmp = parent / f".{self.final.name}.partial-{os.getpid()}"
        if self.tmp.exists():
            self._remove(self.tmp)
        try:
            if is_dir:
                self.tmp.mkdir()
        except OSError as exc:
            raise DnapgenError(f"cannot create output {str(self.tmp)!r}: {exc.strerror}") from None

    @staticmethod
    def _remove(p: Path):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        elif p.exists() or p.is_symlink():
            p.unlink()

    def commit(self):
        if self.final.exists():
            old = self.final.parent / f".{self.final.name}.old-{os.getpid()}"
            os.replace(self.final, old) if not self.final.is_dir() else self.final.rename(old)
            os.replace(self.tmp, self.final)
            self._remove(old)
        else:
            os.replace(self.tmp, self.final)

    def abort(self):
        self._remove(self.tmp)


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
    raise DnapgenError(f"cannot tell the output format of {s!r}; pass --format (known: {known})")


def write_chunks(chunks, path, manifest, *, fmt=None, force=False, manager=None):
    """Stream ``chunks`` to ``path`` through the chosen exporter; returns the exporter name."""
    manager = manager or get_manager()
    comp = choose_exporter(path, fmt, manager)
    exporter = comp.obj()
    writer = exporter.open(Path(str(path).rstrip("/") or str(path)), manifest, force=force)
    try:
        for c in chunks:
            writer.write(c)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return comp.name


def export(population, path, format: str | None = None, *, force=False, chunk_size=10_000,
           manager=None) -> str:
    """Write a :class:`~dnapgen.population.Population` to ``path`` (format from the
    suffix or ``format``). Returns the exporter name."""
    return write_chunks(population.chunks(chunk_size), path, population.manifest, fmt=format,
                        force=force, manager=manager)
