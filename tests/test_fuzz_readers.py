"""Fuzzing the recording readers.

Every hostile input ends in one of two ways: a RecordingError naming the file (and the
trial, when the problem is a trial's) and the problem, or the bad trial is skipped by
``fit`` and counted in the profile's diagnostics (``--strict`` turns a skip into an error).
No other exception escapes, and the CLI answers with exit status 2 and one error line.
"""

import json
import random
import time
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from dnapgen.cli import main
from dnapgen.errors import RecordingError
from dnapgen.recording import RecordedTrial
from dnapgen.fit import DEFAULTS, MAX_TRIAL_SECONDS, preprocess
from dnapgen.plugins import get_manager
from dnapgen_recorded.readers import read_csv, read_sd3

PLANT = get_manager().get("plant", "rotary").obj()
OPTS = {k: DEFAULTS[k] for k in ("fs", "order", "cutoff", "onset_frac", "decel_frac", "rules")}


@pytest.fixture(scope="module")
def small_sd3(sd3):
    """Header and the first 8 trials of the shared GoFitts recording (bytes)."""
    lines = sd3.read_bytes().splitlines(keepends=True)
    return b"".join(lines[:2 + 3 * 8])


@pytest.fixture(scope="module")
def trials(sd3):
    return read_sd3(sd3)


def _csv_bytes(trials, n=8, extra=None):
    rows = ["trial,t,displacement,D,W"]
    for j, tr in enumerate(trials[:n]):
        rows += [f"{j},{float(t)!r},{float(x)!r},{tr.D},{tr.W}" for t, x in zip(tr.t, tr.theta)]
    return ("\n".join(rows) + "\n").encode()


@pytest.fixture(scope="module")
def small_csv(trials):
    return _csv_bytes(trials)


TOKENS = [b"nan", b"NaN", b"inf", b"-inf", b"1e400", b"", b"x", b"-5", b"0", b"1e-400",
          b"99999999999", b"\x00", b"\xff\xfe", b",,", b"\n"]
OPS = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("flip"), st.floats(0, 1), st.integers(0, 7)),
    st.tuples(st.just("token"), st.floats(0, 1), st.sampled_from(TOKENS)),
    st.tuples(st.just("drop_line"), st.floats(0, 1)),
    st.tuples(st.just("dup_line"), st.floats(0, 1)),
    st.tuples(st.just("swap_fields"), st.floats(0, 1), st.floats(0, 1)),
)


def _mutate(data: bytes, ops) -> bytes:
    for op in ops:
        kind, a = op[0], op[1]
        if not data:
            break
        if kind == "truncate":
            data = data[: int(a * len(data))]
        elif kind == "flip":
            i = min(int(a * len(data)), len(data) - 1)
            data = data[:i] + bytes([data[i] ^ (1 << op[2])]) + data[i + 1:]
        elif kind == "token":
            f = data.split(b",")
            f[min(int(a * len(f)), len(f) - 1)] = op[2]
            data = b",".join(f)
        elif kind in ("drop_line", "dup_line"):
            ln = data.split(b"\n")
            i = min(int(a * len(ln)), len(ln) - 1)
            ln[i:i + 1] = [] if kind == "drop_line" else [ln[i], ln[i]]
            data = b"\n".join(ln)
        else:
            f = data.split(b",")
            i, j = (min(int(x * len(f)), len(f) - 1) for x in (a, op[2]))
            f[i], f[j] = f[j], f[i]
            data = b",".join(f)
    return data


OUTCOMES = {"file_error": 0, "trial_ok": 0, "trial_skipped": 0, "trial_unreadable": 0}


def _read_and_preprocess(reader, path, scale):
    """The fuzz oracle: RecordingError naming the file, or a list of trials that preprocess
    or raise RecordingError naming file and trial, and RecordingErrors naming file and trial
    in the place of unreadable trials. Anything else propagates and fails the test."""
    try:
        trs = reader(path)
    except RecordingError as exc:
        assert str(path) in str(exc), exc
        OUTCOMES["file_error"] += 1
        return
    assert isinstance(trs, list)
    for tr in trs:
        if isinstance(tr, RecordingError):
            msg = str(tr)
            assert str(path) in msg and "trial" in msg, msg
            OUTCOMES["trial_unreadable"] += 1
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                p = preprocess(tr, PLANT, scale=scale, **OPTS)
        except RecordingError as exc:
            msg = str(exc)
            assert str(path) in msg and "trial" in msg, msg
            OUTCOMES["trial_skipped"] += 1
            continue
        assert np.isfinite(p["alpha"]) and p["alpha"] > 0 and np.isfinite(p["t_b"])
        assert np.all(np.isfinite(p["tau_bar"]))
        OUTCOMES["trial_ok"] += 1


@settings(max_examples=70, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(ops=st.lists(OPS, min_size=1, max_size=4))
def test_fuzz_sd3(ops, small_sd3, tmp_path):
    p = tmp_path / "fuzz.sd3"
    p.write_bytes(_mutate(small_sd3, ops))
    _read_and_preprocess(read_sd3, p, 0.0025)


@settings(max_examples=70, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(ops=st.lists(OPS, min_size=1, max_size=4))
def test_fuzz_csv(ops, small_csv, tmp_path):
    p = tmp_path / "fuzz.csv"
    p.write_bytes(_mutate(small_csv, ops))
    _read_and_preprocess(read_csv, p, 0.0025)


def test_seeded_random_mutations_both_readers(small_sd3, small_csv, tmp_path):
    """A fixed, larger batch (seeded) on top of hypothesis' search: 200 inputs per reader."""
    rnd = random.Random(8)
    for reader, data, name in ((read_sd3, small_sd3, "r.sd3"), (read_csv, small_csv, "r.csv")):
        for _ in range(200):
            ops = []
            for _ in range(rnd.randint(1, 3)):
                k = rnd.choice(["truncate", "flip", "token", "drop_line", "dup_line", "swap_fields"])
                ops.append((k, rnd.random(), rnd.randrange(8)) if k == "flip" else
                           (k, rnd.random(), rnd.choice(TOKENS)) if k == "token" else
                           (k, rnd.random(), rnd.random()) if k == "swap_fields" else
                           (k, rnd.random()))
            p = tmp_path / name
            p.write_bytes(_mutate(data, ops))
            _read_and_preprocess(reader, p, 0.0025)
    assert OUTCOMES["file_error"] > 0 and OUTCOMES["trial_ok"] > 0


# --------------------------------------------------------------------- targeted cases

def _csv_rows(trials, n=6):
    rows = []
    for j, tr in enumerate(trials[:n]):
        rows += [[j, float(t), float(x), tr.D, tr.W] for t, x in zip(tr.t, tr.theta)]
    return rows


def _write(tmp_path, rows, header="trial,t,displacement,D,W", name="rec.csv"):
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return p


def _edit_trial(rows, j, fn):
    for r in rows:
        if r[0] == j:
            fn(r)
    return rows


def _trial_problem(p, j, needle, scale=0.0025):
    """Trial j of file p is rejected by preprocess with a message naming file, trial, problem."""
    trs = read_csv(p)
    bad = [tr for tr in trs if tr.index == j]
    assert len(bad) == 1
    with pytest.raises(RecordingError) as info:
        preprocess(bad[0], PLANT, scale=scale, **OPTS)
    msg = str(info.value)
    assert str(p) in msg and f"trial {j}" in msg and needle in msg, msg


def test_non_monotone_timestamps(trials, tmp_path):
    rows = _csv_rows(trials)
    idx = [i for i, r in enumerate(rows) if r[0] == 2]
    rows[idx[5]][1], rows[idx[9]][1] = rows[idx[9]][1], rows[idx[5]][1]
    _trial_problem(_write(tmp_path, rows), 2, "timestamps go backwards")


def test_duplicate_timestamps_are_averaged_not_fatal(trials, tmp_path):
    rows = _csv_rows(trials)
    dup = [r for r in rows for _ in (0, 1)]  # every sample twice
    p = _write(tmp_path, dup)
    a = preprocess(read_csv(p)[1], PLANT, scale=0.0025, **OPTS)
    b = preprocess(read_csv(_write(tmp_path, rows, name="orig.csv"))[1], PLANT, scale=0.0025, **OPTS)
    assert a["alpha"] == pytest.approx(b["alpha"], rel=1e-12)


def test_trial_with_no_movement(trials, tmp_path):
    rows = _edit_trial(_csv_rows(trials), 1, lambda r: r.__setitem__(2, 0.0))
    _trial_problem(_write(tmp_path, rows), 1, "no forward movement")


def test_trial_moving_backwards(trials, tmp_path):
    rows = _edit_trial(_csv_rows(trials), 3, lambda r: r.__setitem__(2, -r[2]))
    p = _write(tmp_path, rows)
    with pytest.raises(RecordingError, match="moves backwards|no forward movement") as info:
        preprocess([t for t in read_csv(p) if t.index == 3][0], PLANT, scale=0.0025, **OPTS)
    assert str(p) in str(info.value) and "trial 3" in str(info.value)


def test_milliseconds_read_as_seconds(trials, tmp_path):
    """t in ms: the trial 'lasts' far too long; refused before allocating a huge grid."""
    rows = _edit_trial(_csv_rows(trials), 0, lambda r: r.__setitem__(1, r[1] * 1000))
    _trial_problem(_write(tmp_path, rows), 0, f"more than {MAX_TRIAL_SECONDS:g} s")


def test_one_corrupt_huge_timestamp(trials, tmp_path):
    rows = _csv_rows(trials)
    last = max(i for i, r in enumerate(rows) if r[0] == 4)
    rows[last][1] = 1e7
    _trial_problem(_write(tmp_path, rows), 4, "timestamps must be in seconds")


def test_target_wider_than_twice_the_distance(trials, tmp_path):
    rows = _edit_trial(_csv_rows(trials), 5, lambda r: r.__setitem__(4, 3 * r[3]))
    _trial_problem(_write(tmp_path, rows), 5, "W < 2 D")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e400", "abc", ""])
def test_non_finite_values_name_file_trial_and_line(trials, tmp_path, value):
    rows = _csv_rows(trials)
    i = [k for k, r in enumerate(rows) if r[0] == 2][7]
    rows[i][2] = value
    p = _write(tmp_path, rows)
    got = read_csv(p)  # the corrupt trial's place holds its error; the others are read
    bad = [t for t in got if isinstance(t, RecordingError)]
    assert len(bad) == 1 and len(got) == len({r[0] for r in rows})
    assert sorted(t.index for t in got if not isinstance(t, RecordingError)) == \
        sorted({int(r[0]) for r in rows} - {2})
    msg = str(bad[0])
    assert str(p) in msg and "trial 2" in msg and f"line {i + 2}" in msg and "displacement" in msg


@pytest.mark.parametrize("header,missing", [
    ("trial,t,D,W", "displacement"), ("t,displacement,D,W", "trial"),
    ("trial,time,displacement,D,W", "t"), ("trial,t,displacement", "D, W"),
])
def test_missing_columns(trials, tmp_path, header, missing):
    rows = [r[: header.count(",") + 1] for r in _csv_rows(trials, 2)]
    p = _write(tmp_path, rows, header=header)
    with pytest.raises(RecordingError, match="missing column") as info:
        read_csv(p)
    assert str(p) in str(info.value) and missing in str(info.value)


@pytest.mark.parametrize("content,needle", [
    (b"", "not a GoFitts trace file"),
    (b"\x89PNG\r\n\x1a\n\x00\x00binary", "not a text file"),
    (b"TRACE DATA\nApp,Participant\n", "unexpected header"),
])
def test_sd3_whole_file_problems(tmp_path, content, needle):
    p = tmp_path / "bad.sd3"
    p.write_bytes(content)
    with pytest.raises(RecordingError, match=needle) as info:
        read_sd3(p)
    assert str(p) in str(info.value)


def _only_unreadable(trials):
    """The one RecordingError a reader returned in a corrupt trial's place."""
    bad = [t for t in trials if isinstance(t, RecordingError)]
    assert len(bad) == 1, bad
    assert all(isinstance(t, RecordedTrial) for t in trials if t is not bad[0])
    return str(bad[0])


def test_sd3_truncated_mid_trial_names_the_trial(small_sd3, tmp_path):
    lines = small_sd3.split(b"\n")
    lines[4] = lines[4][: len(lines[4]) // 2].rsplit(b",", 1)[0]  # y= line of trial 0 cut
    p = tmp_path / "cut.sd3"
    p.write_bytes(b"\n".join(lines))
    msg = _only_unreadable(read_sd3(p))
    assert str(p) in msg and "trial" in msg and ("values" in msg or "fields" in msg), msg


def test_sd3_nan_names_sequence_and_trial(small_sd3, tmp_path):
    lines = small_sd3.split(b"\n")
    f = lines[6].split(b",")  # x= line of trial 1
    f[30] = b"NaN"
    lines[6] = b",".join(f)
    p = tmp_path / "nan.sd3"
    p.write_bytes(b"\n".join(lines))
    msg = _only_unreadable(read_sd3(p))
    assert "NaN or infinite" in msg and str(p) in msg and "trial 1" in msg


def test_huge_files_read_in_bounded_time(trials, tmp_path):
    """A few-MB CSV (many trials) and a long sd3 line: read quickly, no blow-up."""
    base = _csv_rows(trials, 8)
    rows = []
    for rep in range(60):
        rows += [[r[0] + 8 * rep] + r[1:] for r in base]
    p = _write(tmp_path, rows, name="big.csv")
    assert p.stat().st_size > 2_000_000
    t0 = time.monotonic()
    trs = read_csv(p)
    assert len(trs) == 480 and time.monotonic() - t0 < 20
    # one absurdly long trial (200 k samples, 400 s): read, then refused by the duration guard
    n = 200_000
    q = tmp_path / "long.csv"
    t = np.arange(n) * 2e-3
    with open(q, "w") as f:
        f.write("trial,t,displacement,D,W\n")
        np.savetxt(f, np.c_[np.zeros(n), t, np.minimum(t, 1.0), np.full(n, 1.0), np.full(n, 0.1)],
                   fmt="%.6g", delimiter=",")
    assert q.stat().st_size < 8_000_000
    (tr,) = read_csv(q)
    with pytest.raises(RecordingError, match="timestamps must be in seconds"):
        preprocess(tr, PLANT, **OPTS)


# ------------------------------------------------------------------ through the CLI

def _one_error_line(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("dnapgen: error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("content", [b"", b"\xff\xfe\x00garbage", b"trial,t\n1,2\n",
                                     b"TRACE DATA\n" + b"x" * 1000])
def test_cli_fit_corrupt_file_one_line(tmp_path, capsys, content):
    rec = tmp_path / ("rec.csv" if content.startswith(b"trial") else "rec.sd3")
    rec.write_bytes(content)
    out = tmp_path / "p.json"
    assert main(["fit", str(rec), "--out", str(out)]) == 2
    assert str(rec) in _one_error_line(capsys)
    assert sorted(x.name for x in tmp_path.iterdir()) == [rec.name]


def test_cli_fit_skips_and_counts_bad_trials_strict_refuses(trials, tmp_path, capsys):
    rows = _csv_rows(trials, 9)  # 7 good trials give a valid DNAP
    rows = _edit_trial(rows, 1, lambda r: r.__setitem__(2, 0.0))  # no movement
    rows = _edit_trial(rows, 4, lambda r: r.__setitem__(1, r[1] * 1000))  # ms as s
    p = _write(tmp_path, rows)
    out = tmp_path / "p.json"
    # --strict: the first bad trial is an error naming file and trial; nothing written
    assert main(["fit", str(p), "--scale", "0.0025", "--out", str(out), "--strict"]) == 2
    line = _one_error_line(capsys)
    assert str(p) in line and "trial 1" in line and "no forward movement" in line
    assert not out.exists()
    # default: skipped, counted in the diagnostics, named in the profile
    assert main(["fit", str(p), "--scale", "0.0025", "--unit", "rad", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "skipped 2 trial(s)" in captured.err and "2 skipped" in captured.out
    d = json.loads(out.read_text())["diagnostics"]
    assert d["trials_used"] == 7 and d["trials_skipped"] == 2
    assert any("trial 1" in s for s in d["skipped"]) and any("trial 4" in s for s in d["skipped"])
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.json", "rec.csv"]


def test_cli_fit_directory_and_missing_file(tmp_path, capsys):
    d = tmp_path / "dir.sd3"
    d.mkdir()
    assert main(["fit", str(d), "--out", str(tmp_path / "p.json")]) == 2
    assert "dir.sd3" in _one_error_line(capsys)
    assert main(["fit", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "p.json")]) == 2
    assert "does not exist" in _one_error_line(capsys)
