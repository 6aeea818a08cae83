"""Example data shipped with dnapgen.

``P50``: path of a GoFitts ``.sd3`` trace recording (one participant, 81 mouse trials of
the ISO 9241-9 task, MIT licence; see ``gofitts-p50/README.md`` and ``LICENSE`` beside it).
It is the recording the shipped ``default`` profile was fitted from.
"""

from pathlib import Path

HERE = Path(__file__).resolve().parent
P50 = HERE / "gofitts-p50" / "FittsTask-P50-C00-S00-G00-2D-MB-B02.sd3"

__all__ = ["P50"]
