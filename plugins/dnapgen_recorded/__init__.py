"""Built-in recorded-subject source and recording readers.

Source ``recorded``: the subject of a fitted profile, as recorded (every subject is the
profile itself). Readers: ``sd3`` (GoFitts trace files) and ``csv`` (long format, see
:func:`read_csv`).
"""

from __future__ import annotations

import dnapgen

from .readers import read_csv, read_sd3

__version__ = dnapgen.__version__


class RecordedSource:
    """Every subject is the recorded one."""

    name = "recorded"

    def subjects(self, profile, n, seed, **options):
        return [profile] * int(n)


@dnapgen.hookimpl
def dnapgen_register_sources(register):
    register.source("recorded", RecordedSource())


@dnapgen.hookimpl
def dnapgen_register_readers(register):
    register.reader("sd3", read_sd3, suffixes=(".sd3",))
    register.reader("csv", read_csv, suffixes=(".csv",))
