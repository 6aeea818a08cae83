"""`--force` (and no `--force`) pointed at paths dnapgen did not write, for every exporter and
the other writers: exit status, message, and bytes of user data changed (run by hand; the
same cases are asserted by tests/test_safety_outputs.py).

Usage::

    python benchmarks/force_safety.py
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import sys
import tempfile
from pathlib import Path

EXPORTERS = {"csv": "", "parquet": ".parquet", "mcap": ".mcap", "bvh": ".bvh"}


def tree(root: Path) -> dict:
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for n in dirs + files:
            p = Path(dirpath) / n
            rel = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p), 0)
            elif p.is_file():
                b = p.read_bytes()
                out[rel] = ("file", hashlib.sha256(b).hexdigest(), len(b))
            else:
                out[rel] = ("dir", "", 0)
    return out


def lost(before: dict, after: dict) -> int:
    """Bytes of user files that changed or vanished."""
    return sum(size for rel, (kind, digest, size) in before.items()
               if kind == "file" and after.get(rel) != (kind, digest, size))


def main():
    from dnapgen.cli import main as cli
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        home = Path(tmp) / "home"
        work = home / "work"
        (work / "project" / "sub").mkdir(parents=True)
        (home / "thesis.tex").write_bytes(os.urandom(5000))
        (work / "project" / "notes.md").write_bytes(os.urandom(3000))
        (work / "project" / "sub" / "data.bin").write_bytes(os.urandom(7000))
        (work / "link").symlink_to(work / "project", target_is_directory=True)
        for suf in (".csv", ".parquet", ".mcap", ".bvh", ".json"):
            (work / f"data{suf}").write_bytes(os.urandom(2000))
        import dnapgen
        (work / "project" / "me.json").write_text(dnapgen.load_profile("default").to_json())
        os.environ["HOME"] = str(home)
        os.environ["MPLCONFIGDIR"] = str(Path(tmp) / "mpl")  # matplotlib's cache, not in HOME
        here = os.getcwd()
        os.chdir(work)
        try:
            gen = ["generate", "--task", "0.5,0.1", "--trials", "2", "--quiet"]
            cases = []
            for fmt, suf in EXPORTERS.items():
                for label, out in (("home", str(home)), ("cwd", "."), ("parent", ".."),
                                   ("subdir with files", "project"), ("subdir/", "project/"),
                                   ("symlink to dir", "link"), ("symlink/", "link/"),
                                   ("user file, same suffix", f"data{suf or '.csv'}"),
                                   ("user file, other kind", "data.json")):
                    for force in (True, False):
                        cases.append((f"generate --format {fmt}", label,
                                      gen + ["--format", fmt, "--out", out]
                                      + (["--force"] if force else [])))
            cases += [
                ("generate --workers 1", "subdir with files",
                 gen + ["--workers", "1", "--format", "parquet", "--out", "project", "--force"]),
                ("subjects", "subdir with files", ["subjects", "--n", "2", "--out", "project", "--force"]),
                ("pool-knots", "user file", ["pool-knots", "default", "default", "--out", "data.json", "--force"]),
                ("fit", "its own input", ["fit", "data.csv", "--out", "data.csv", "--force"]),
                ("report", "subdir with files", ["report", "default", "--trials", "2", "--out", "project", "--force"]),
                ("generate --profile", "dir holding the profile",
                 gen + ["--profile", "project/me.json", "--out", "project", "--force"]),
            ]
            for cmd, label, argv in cases:
                before = tree(home)
                err = io.StringIO()
                with contextlib.redirect_stderr(err):
                    rc = cli(argv)
                after = tree(home)
                msg = (err.getvalue().strip().splitlines() or [""])[-1]
                rows.append((cmd, label, "--force" in argv, rc, lost(before, after),
                             before == after, msg))
        finally:
            os.chdir(here)
    print("| command | --out | --force | rc | user bytes lost | tree unchanged | message |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(x) for x in r[:6]) + f" | {r[6][:110]} |")
    bad = [r for r in rows if r[3] != 2 or r[4] or not r[5]]
    print(f"\n{len(rows)} cases; exit 2 in {sum(r[3] == 2 for r in rows)}; user bytes lost "
          f"{sum(r[4] for r in rows)}; trees changed {sum(not r[5] for r in rows)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
