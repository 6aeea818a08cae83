"""Every built-in component passes the conformance kit (dnapgen.testing), and the kit
catches components that break their contract."""

import math
from pathlib import Path

import numpy as np
import pytest

from dnapgen.plugins import get_manager
from dnapgen.examples import P50
from dnapgen.testing import (ConformanceError, check_corrector, check_exporter, check_plant,
                             check_reader, check_source, sample_population)

from plants import Gravity


@pytest.fixture(scope="module")
def pop():
    return sample_population()


def _comp(kind, name):
    return get_manager().get(kind, name)


def test_builtin_plants():
    rotary = _comp("plant", "rotary").obj
    done = check_plant(rotary)
    assert {"inverse(forward) round trip", "linear superposition", "energy balance"} <= set(done)
    check_plant(rotary, {"J": 0.05, "beta": 0.0})
    assert "linear superposition" not in check_plant(Gravity)


def test_builtin_correctors():
    minjerk = _comp("corrector", "minjerk").obj
    done = check_corrector(minjerk)
    assert {"kinematic consistency", "rest", "for_subject", "continuity at the switch"} <= set(done)
    from dnapgen import load_profile
    check_corrector(minjerk, load_profile("p50-minjerk").corrector["settings"], D=0.8, W=0.02)
    # the default corrector with the shipped default's settings
    default = load_profile("default").corrector
    check_corrector(_comp("corrector", default["name"]).obj, default["settings"], D=0.8, W=0.02)


@pytest.mark.parametrize("name,suffix,options", [
    ("csv", "/", None), ("parquet", ".parquet", None),
    ("parquet", ".parquet", {"compression": "zstd", "checksum": "sha256"}),
    ("mcap", ".mcap", None), ("mcap", ".mcap", {"gap": "0"}), ("bvh", ".bvh", None),
])
def test_builtin_exporters(pop, tmp_path, name, suffix, options):
    comp = _comp("exporter", name)
    spec = comp.options if comp.options else None
    done = check_exporter(comp.obj, suffix=suffix.rstrip("/"), options=options, spec=spec,
                          population=pop, directory=tmp_path)
    assert "chunk size invariance" in done and "abort" in done
    if name in ("csv", "parquet"):
        assert "read round trip" in done


@pytest.mark.parametrize("name", ["spline8", "recorded"])
def test_builtin_sources(name):
    check_source(_comp("source", name).obj, manager=get_manager())


def test_builtin_reader(tmp_path):
    assert check_reader(_comp("reader", "sd3").obj, P50, directory=tmp_path) == \
        ["trials", "damaged files"]


def test_kit_catches_a_reader_that_crashes(tmp_path):
    sd3 = _comp("reader", "sd3").obj

    def brittle(path):
        p = Path(path)
        return sd3(p) if not p.exists() or p.stat().st_size > 1000 else 1 / 0

    with pytest.raises(ConformanceError, match="raised ZeroDivisionError"):
        check_reader(brittle, P50, directory=tmp_path)


# -- the kit fails components that break the contract -------------------------------------

class _BadInverse(Gravity):
    def inverse(self, theta, omega, accel):
        return super().inverse(theta, omega, accel) * 1.001


class _FalselyLinear(Gravity):
    linear = True


class _LeakyEnergy(Gravity):
    def energy(self, theta, omega):
        return 0.5 * self.J * omega ** 2  # misses the potential energy m g l (1 - cos theta)

    def dissipation(self, theta, omega):
        return self.beta * omega ** 2


class _Energetic(Gravity):
    def energy(self, theta, omega):
        return 0.5 * self.J * omega ** 2 + self.mgl * (1 - np.cos(theta))

    def dissipation(self, theta, omega):
        return self.beta * omega ** 2


@pytest.mark.parametrize("plant,needle", [
    (_BadInverse, "inverse(theta, omega, forward"),
    (_FalselyLinear, "linear = True"),
    (_LeakyEnergy, "energy balance"),
])
def test_kit_catches_bad_plants(plant, needle):
    with pytest.raises(ConformanceError, match=needle.replace("(", r"\(")):
        check_plant(plant)


def test_kit_accepts_a_correct_energy():
    assert "energy balance" in check_plant(_Energetic)


def _minjerk():
    return _comp("corrector", "minjerk").obj


def test_kit_catches_bad_correctors():
    base = _minjerk()

    class Jumpy(base):
        def reference(self, plan, trial, t):
            th, om, ac = super().reference(plan, trial, t)
            return th + 1e-3, om, ac

    class Sloppy(base):
        def reference(self, plan, trial, t):
            th, om, ac = super().reference(plan, trial, t)
            late = np.asarray(t) > plan["t0"][trial]  # continuous at the switch
            return th, np.where(late, om * 1.05, om), ac

    class Restless(base):
        def rest(self, plan):
            t, th = super().rest(plan)
            return t - 0.05, th

    class Unbounded(base):  # a subject's spread multiplied, past the setting's own limit
        def for_subject(self, *, tempo, timing, aim, timing_max, aim_max):
            st = super().for_subject(tempo=tempo, timing=timing, aim=aim,
                                     timing_max=timing_max, aim_max=aim_max)
            return dict(st, mt_sigma=self.mt_sigma * timing(1.0, hi=math.inf))

    for cls, needle in ((Jumpy, "starts from the switch state"),
                        (Sloppy, "omega of the reference is d theta / dt"),
                        (Restless, "after t_rest"),
                        (Unbounded, "inside the corrector's own limits")):
        with pytest.raises(ConformanceError, match=needle):
            check_corrector(cls)


def test_kit_catches_bad_exporters(pop, tmp_path):
    csv = _comp("exporter", "csv").obj

    class Lossy(csv):
        @staticmethod
        def read(path):
            tr, sa, m = csv.read(path)
            sa["theta"] = sa["theta"].round(6)
            return tr, sa, m

    with pytest.raises(ConformanceError, match=r"samples.theta bit for bit"):
        check_exporter(Lossy, population=pop, directory=_mk(tmp_path / "a"))

    class Clobbering(csv):
        def open(self, path, manifest, force=False):
            return super().open(path, manifest, force=True)

    with pytest.raises(ConformanceError, match="refuses to replace"):
        check_exporter(Clobbering, population=pop, directory=_mk(tmp_path / "b"))


def _mk(p):
    p.mkdir()
    return p


def test_kit_catches_a_source_that_depends_on_n():
    spline8 = _comp("source", "spline8").obj

    class Shifty(type(spline8)):
        def subjects(self, profile, n, seed, **options):
            return super().subjects(profile, n, seed + n, **options)

    with pytest.raises(ConformanceError, match="subject k drawn alone"):
        check_source(Shifty(), manager=get_manager())
