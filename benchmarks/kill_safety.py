"""SIGKILL at random points of ``dnapgen generate`` across exporters (run by hand; the test
suite runs a short version of it).

Each case, in a fresh directory holding a user's file: optionally an old complete output of
``N_OLD`` trials (seed 1); then ``dnapgen generate --trials N_NEW --seed 2 --force`` to the
same name, killed with SIGKILL at a random point: when the hidden temporary reaches a random
fraction (0 to 1.2) of the expected output size, or once the final name changed (the
commit). The final name must then hold nothing (only if there was no old output), the old
complete output or the new complete output, each validated by reading it back; the next run
to that name (run in this process: another pid, as a new command) must succeed and leave
no temporary or lock behind; the user's file must be byte-identical.

Usage::

    python benchmarks/kill_safety.py               # 40 kills, table on stdout
    python benchmarks/kill_safety.py --kills 10 --seed 3
"""

from __future__ import annotations

import argparse
import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DNAPGEN = Path(sys.executable).with_name("dnapgen")
NAMES = {"csv": "run", "parquet": "run.parquet", "mcap": "run.mcap", "bvh": "run.bvh"}
N_OLD, N_NEW = 60, 240
CHUNK = 20


def _gen_here(cwd, fmt, trials, seed, force) -> int:
    """The same command in this process (a run of another pid, like a new command)."""
    from dnapgen.cli import main
    here = os.getcwd()
    os.chdir(cwd)
    try:
        return main(["generate", "--task", "0.5,0.1", "--trials", str(trials), "--seed",
                     str(seed), "--chunk-size", str(CHUNK), "--out", NAMES[fmt], "--format",
                     fmt, "--quiet", *(["--force"] if force else [])])
    finally:
        os.chdir(here)


def _gen(cwd, fmt, trials, seed, force, wait=True):
    cmd = [str(DNAPGEN), "generate", "--task", "0.5,0.1", "--trials", str(trials), "--seed",
           str(seed), "--chunk-size", str(CHUNK), "--out", NAMES[fmt], "--format", fmt,
           "--quiet", *(["--force"] if force else [])]
    if wait:
        return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    return subprocess.Popen(cmd, cwd=cwd, stderr=subprocess.DEVNULL)


def _size(p: Path) -> int:
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return p.stat().st_size if p.exists() else 0


def read_trials(fmt: str, path: Path) -> int:
    """Trials of a complete dnapgen output (frames for BVH), read back; raises otherwise."""
    if fmt == "csv":
        import dnapgen_csv
        tr, sa, _ = dnapgen_csv.read(path)
        if set(sa["trial"]) != set(tr["trial"]):
            raise ValueError("samples and trials disagree")
        return len(tr)
    if fmt == "parquet":
        import dnapgen_parquet
        tr, sa, _ = dnapgen_parquet.read(path, verify=True)
        if set(sa["trial"]) != set(tr["trial"]):
            raise ValueError("samples and trials disagree")
        return len(tr)
    if fmt == "mcap":
        from mcap.reader import make_reader
        with open(path, "rb") as f:
            s = make_reader(f).get_summary()
        if s is None:
            raise ValueError("no summary: incomplete")
        topics = {c.id: c.topic for c in s.channels.values()}
        return sum(n for c, n in s.statistics.channel_message_counts.items()
                   if topics[c] == "/trials")
    text = path.read_text()
    frames = int(text.split("Frames:", 1)[1].split()[0])
    body = text.split("Frame Time:", 1)[1].rstrip("\n").split("\n")[1:]
    if len(body) != frames:
        raise ValueError("frame count does not match the header")
    return frames


def _state(fmt, final: Path, expect: dict) -> str:
    if not os.path.lexists(final):
        return "nothing"
    try:
        n = read_trials(fmt, final)
    except Exception as exc:  # an incomplete output under the final name
        return f"BROKEN ({type(exc).__name__})"
    for label, want in expect.items():
        if n == want:
            return label
    return f"BROKEN ({n} trials)"


def reference_sizes(root: Path) -> dict:
    """Per format: size of a complete N_NEW output, its trial count and an old output's as
    read back, and the path of that old output (copied into the cases)."""
    out = {}
    for fmt in NAMES:
        d = root / f"ref-{fmt}"
        d.mkdir()
        assert _gen_here(d, fmt, N_NEW, 2, False) == 0
        out[fmt] = (_size(d / NAMES[fmt]), read_trials(fmt, d / NAMES[fmt]))
        assert _gen_here(d, fmt, N_OLD, 1, True) == 0
        out[fmt] += (read_trials(fmt, d / NAMES[fmt]), d / NAMES[fmt])
    return out


def kill_case(root: Path, i: int, rng: random.Random, refs: dict) -> dict:
    fmt = sorted(NAMES)[i % len(NAMES)]
    old = rng.random() < 0.6
    frac = rng.uniform(0.0, 1.2)
    d = root / f"case-{i:03d}"
    d.mkdir()
    user = d / "thesis.tex"
    user.write_bytes(os.urandom(4096))
    digest = hashlib.sha256(user.read_bytes()).hexdigest()
    final = d / NAMES[fmt]
    size_new, n_new, n_old, old_copy = refs[fmt]
    if old:  # a copy of a complete old output written by dnapgen
        (shutil.copytree if old_copy.is_dir() else shutil.copy2)(old_copy, final)
    ino = os.stat(final).st_ino if old else None
    proc = _gen(d, fmt, N_NEW, 2, True, wait=False)
    target = frac * size_new
    prefix = f".{final.name}.partial-"
    while proc.poll() is None:
        temps = [p for p in d.iterdir() if p.name.startswith(prefix)]
        grown = sum(_size(p) for p in temps) >= target and (temps or target == 0)
        committed = os.path.lexists(final) and os.stat(final).st_ino != ino
        if grown or (frac > 1.0 and committed):
            break
        try:
            proc.wait(timeout=0.005)
        except subprocess.TimeoutExpired:
            pass
    killed = proc.poll() is None
    if killed:
        proc.send_signal(signal.SIGKILL)
    proc.wait()
    expect = {"new complete": n_new, **({"old complete": n_old} if old else {})}
    state = _state(fmt, final, expect)
    ok = not state.startswith("BROKEN") and not (old and state == "nothing")
    left_after_kill = sorted(p.name for p in d.iterdir() if p.name.startswith(f".{final.name}."))
    rc = _gen_here(d, fmt, 2, 3, os.path.lexists(final))
    stale = sorted(p.name for p in d.iterdir() if p.name.startswith(f".{final.name}."))
    lost = 0 if (user.exists() and hashlib.sha256(user.read_bytes()).hexdigest() == digest) \
        else 4096
    return {"case": i, "exporter": fmt, "old output": old, "kill at": round(frac, 2),
            "killed": killed, "after kill": state, "ok": ok and rc == 0 and not stale,
            "left by kill": len(left_after_kill), "stale after next run": len(stale),
            "next run rc": rc, "user bytes lost": lost}


def run(kills: int, seed: int, root: Path) -> list[dict]:
    rng = random.Random(seed)
    refs = reference_sizes(root)
    return [kill_case(root, i, rng, refs) for i in range(kills)]


def table(rows) -> str:
    cols = ["case", "exporter", "old output", "kill at", "killed", "after kill",
            "left by kill", "stale after next run", "next run rc", "user bytes lost", "ok"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", default=None, help="parent of the temporary directory")
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(dir=a.workdir) as tmp:
        rows = run(a.kills, a.seed, Path(tmp))
    print(table(rows))
    bad = [r["case"] for r in rows if not r["ok"]]
    outcomes = {}
    for r in rows:
        outcomes[r["after kill"]] = outcomes.get(r["after kill"], 0) + 1
    print(f"\n{len(rows)} kills in {time.monotonic() - t0:.0f} s; outcomes {outcomes}; "
          f"user bytes lost {sum(r['user bytes lost'] for r in rows)}; failed cases {bad or 'none'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
