"""Small argument checks shared by the commands: one-line errors naming the argument."""

from __future__ import annotations

import math
import os
import shutil

from .errors import DnapgenError


def whole(value, what: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``, else a DnapgenError naming ``what``."""
    try:
        v = int(value)
    except (TypeError, ValueError, OverflowError):
        raise DnapgenError(f"{what} must be a whole number, got {str(value)[:40]!r}") from None
    if isinstance(value, float) and value != v:
        raise DnapgenError(f"{what} must be a whole number, got {value!r}")
    if v < minimum:
        raise DnapgenError(f"{what} must be >= {minimum}, got {value}")
    return v


def positive(value, what: str) -> float:
    """``value`` as a finite float > 0, else a DnapgenError naming ``what``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DnapgenError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise DnapgenError(f"{what} must be a positive number, got {value}")
    return v


# -- resources a run implies ------------------------------------------------------------------
# A size argument (trials, subjects, chunk size, workers, rate, a profile's max_duration) is
# checked against what it implies before any work starts: memory per process, disk for the
# output and a time estimate. Cheap bounds first (no simulation): a run that is refused even
# at 2 samples per trial, or accepted even at the profile's longest movement, needs no pilot;
# only in between are a few trials per task simulated to measure samples and time per trial.

BYTES_PER_SAMPLE_IN_MEMORY = 200
"""Peak bytes per sample of a chunk being generated and exported (the 7 columns, the
engine's scratch and the exporter's table; benchmarks/bench_export.py measured ~488 MB peak
RSS for 2000-trial chunks of ~1.6e6 samples, ~180 B per sample above the interpreter)."""
PROCESS_BYTES = 300 << 20
"""Resident size of one dnapgen process before any chunk (Python, numpy, numba, pyarrow)."""
DEFAULT_BYTES_PER_SAMPLE_ON_DISK = 100
"""For an exporter that does not declare ``bytes_per_sample``."""
MIN_SECONDS_PER_TRIAL = 2e-6
"""Faster than the engine has ever run one trial (about 3e-5 s measured): a lower bound."""
MAX_SECONDS_PER_TRIAL = 1e-3
"""Slower than the engine and any exporter take per trial: an upper bound."""
LONG_RUN_SECONDS = 24 * 3600.0
"""Longer than this needs --accept-long-run."""
MEMORY_SHARE = 0.8
"""Share of the available memory a run may plan to use."""


def _mem_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _disk_free(path) -> int | None:
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} PB"


def human_seconds(s: float) -> str:
    for unit, k in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= k:
            return f"{s / k:.3g} {unit}"
    return f"{s:.3g} s"


def pilot(plan, per_task: int = 16) -> tuple[float, float]:
    """(samples per trial, seconds per trial) measured on up to ``per_task`` trials of each
    task of ``plan`` (after a warm-up trial, which loads the compiled kernels)."""
    import time
    plan.chunk(0, 1)
    k = max(1, min(per_task, plan.trials_per_task))
    samples, t0 = 0, time.perf_counter()
    for i in range(len(plan.tasks)):
        a = i * plan.trials_per_task
        samples += plan.chunk(a, a + k).n_samples
    n = k * len(plan.tasks)
    return samples / n, (time.perf_counter() - t0) / n


def check_resources(plan, *, chunk_trials: int, what: str, out_dir=None,
                    bytes_per_sample=None, workers: int = 0, accept_long: bool = False,
                    long_option: str = "--accept-long-run",
                    memory_hint: str = "lower --chunk-size") -> None:
    """Refuse (one-line DnapgenError with the estimate) a run of ``plan`` whose memory
    (``chunk_trials`` trials at once per process; ``workers`` extra worker processes), output
    disk (``bytes_per_sample`` on disk in ``out_dir``) or time is beyond this machine."""
    n = plan.n_trials
    chunk = max(1, min(int(chunk_trials), n))
    rate = float(plan.rate)
    longest = max(float(p.max_duration) for p in plan.subject_profiles)
    procs = 1 + max(0, int(workers))
    mem_avail = _mem_available()
    free = _disk_free(out_dir) if out_dir is not None and bytes_per_sample else None

    def verdict(spt, sec_per_trial, bound):
        mem = procs * (PROCESS_BYTES + chunk * spt * BYTES_PER_SAMPLE_IN_MEMORY)
        disk = n * spt * bytes_per_sample if free is not None else 0.0
        secs = n * sec_per_trial / max(1, int(workers) or 1)
        bad = []
        if mem_avail is not None and mem > MEMORY_SHARE * mem_avail:
            per = (f"{procs} processes x " if procs > 1 else "")
            bad.append(f"{bound}{human_bytes(mem)} of memory ({per}{chunk} trials at once; "
                       f"{human_bytes(mem_avail)} available): {memory_hint}"
                       + (" or --workers" if procs > 1 else ""))
        if free is not None and disk > free:
            bad.append(f"{bound}{human_bytes(disk)} of disk for the output "
                       f"({human_bytes(free)} free)")
        if secs > LONG_RUN_SECONDS and not accept_long:
            bad.append(f"{bound}{human_seconds(secs)} (pass {long_option} to start a run "
                       f"over {LONG_RUN_SECONDS / 3600:g} h)")
        return bad, (mem, disk, secs)

    bad, _ = verdict(2.0, MIN_SECONDS_PER_TRIAL, "at least ")
    if bad:
        raise DnapgenError(f"{what} ({n} trials) needs " + "; and ".join(bad))
    upper, _ = verdict(rate * longest + 2.0, MAX_SECONDS_PER_TRIAL, "")
    if not upper:
        return
    spt, sec = pilot(plan)
    bad, _ = verdict(spt * 1.25, sec * 2.0, "about ")  # margins: chunk spread, export
    if bad:
        raise DnapgenError(f"{what} ({n} trials, ~{spt:.0f} samples each) needs "
                           + "; and ".join(bad))


def check_items(n: int, *, memory_each: int, disk_each: int, what: str, out_dir=None) -> None:
    """Refuse ``n`` items (e.g. subject profiles, all held in memory and written to
    ``out_dir``) whose memory or disk is beyond this machine (one line, with the estimate)."""
    mem_avail = _mem_available()
    free = _disk_free(out_dir) if out_dir is not None else None
    bad = []
    if mem_avail is not None and PROCESS_BYTES + n * memory_each > MEMORY_SHARE * mem_avail:
        bad.append(f"about {human_bytes(PROCESS_BYTES + n * memory_each)} of memory "
                   f"({human_bytes(mem_avail)} available)")
    if free is not None and n * disk_each > free:
        bad.append(f"about {human_bytes(n * disk_each)} of disk ({human_bytes(free)} free)")
    if bad:
        raise DnapgenError(f"{what} ({n}) needs " + "; and ".join(bad))
