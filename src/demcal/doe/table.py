"""Reading design/result tables (CSV) with user-named columns.

A table is a CSV with a header row. Lines starting with ``#`` are comments; a comment
``# bounds: X2=0.85:0.95, X3=0.05:0.15`` records each factor's low (coded -1) and high
(coded +1) so actual levels can be coded and results reported in actual units.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demcal.doe.factors import Factor, parse_bounds
from demcal.errors import DemcalError, read_text

LEVELS = ("auto", "coded", "actual")


@dataclass(frozen=True)
class Table:
    path: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    bounds: dict

    @property
    def n_rows(self) -> int:
        return len(self.rows)

    def column(self, name: str) -> np.ndarray:
        """A numeric column; a missing column or a non-numeric cell is a DemcalError."""
        if name not in self.header:
            raise DemcalError(f"no column {name!r} in {self.path}; columns are {', '.join(self.header)}",
                              field=f"column {name}")
        j = self.header.index(name)
        out = np.empty(len(self.rows))
        for i, row in enumerate(self.rows):
            cell = row[j].strip() if j < len(row) else ""
            try:
                out[i] = float(cell)
            except ValueError:
                what = "is empty" if cell == "" else f"holds {cell!r}, not a number"
                raise DemcalError(f"data row {i + 1} {what} in {self.path}; put a number in every row",
                                  field=f"column {name}") from None
            if not math.isfinite(out[i]):
                raise DemcalError(f"data row {i + 1} holds {cell!r}; put a finite number in every row",
                                  field=f"column {name}")
        return out


def read_table(path) -> Table:
    """Read a CSV with a header row; ``#`` lines are comments (``# bounds:`` is parsed)."""
    p = Path(path)
    text = read_text(p, field="file", what="CSV table")
    bounds: dict = {}
    data_lines = []
    for line in text.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s.lstrip("#").strip()
            if body.lower().startswith("bounds:"):
                bounds.update(parse_bounds(body.split(":", 1)[1]))
            continue
        data_lines.append(line)
    if not data_lines:
        raise DemcalError(f"{p} has no header row; the first non-comment line must name the columns",
                          field="file")
    reader = list(csv.reader(data_lines))
    header = tuple(h.strip() for h in reader[0])
    if len(header) == 1:
        for sep, name in ((";", "semicolons"), ("\t", "tabs")):
            if sep in header[0]:
                raise DemcalError(f"{p} is separated by {name}, not commas (header {header[0]!r}); save it as "
                                  "comma-separated CSV, with '.' as the decimal point", field="file")
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise DemcalError(f"{p} names the column(s) {', '.join(map(repr, repeated))} more than once; "
                          "give every column its own name", field="file")
    rows = tuple(tuple(r) for r in reader[1:])
    if not rows:
        raise DemcalError(f"{p} has a header but no data rows", field="file")
    for i, row in enumerate(rows):
        # a cell beyond the header's columns: the row is shifted (an extra comma, a decimal comma) and
        # every value after it would be read from the wrong column
        if len(row) > len(header) and any(cell.strip() for cell in row[len(header):]):
            raise DemcalError(f"data row {i + 1} has {len(row)} cells but the header names {len(header)} columns "
                              f"in {p}; remove the extra cells (a decimal comma? use '.')", field="file")
    return Table(path=str(p), header=header, rows=rows, bounds=bounds)


@dataclass(frozen=True)
class TableDesign:
    """Coded levels (n, k) of the named factor columns, with the Factor coding if known."""

    labels: tuple[str, ...]
    coded: np.ndarray
    factors: tuple[Factor, ...] | None
    levels: str
    message: str


def max_coded_level(k: int) -> float:
    """Largest |coded level| a standard design uses: rotatable CCD (2^k)^(1/4) or sqrt(k)."""
    return max((2.0**k) ** 0.25, math.sqrt(k), 1.0)


def table_design(table: Table, labels, levels: str = "auto", bounds: dict | None = None) -> TableDesign:
    """Coded levels of the factor columns ``labels``.

    ``levels``: ``coded``, ``actual`` or ``auto`` (coded when every factor column holds both
    -1 and +1 and nothing beyond the largest axial distance; otherwise actual). Actual
    levels are coded with ``bounds`` (or the table's ``# bounds:`` line, or, failing both,
    each column's min/max). A level outside the design's range is a DemcalError.
    """
    labels = tuple(labels)
    if not labels:
        raise DemcalError("name at least one factor column", field="factors")
    if len(set(labels)) != len(labels):
        raise DemcalError(f"factor columns repeat: {labels}", field="factors")
    if levels not in LEVELS:
        raise DemcalError(f"unknown levels {levels!r}; use auto, coded or actual", field="levels")
    values = np.column_stack([table.column(lab) for lab in labels])
    k = len(labels)
    amax = max_coded_level(k)
    all_bounds = dict(table.bounds)
    all_bounds.update(bounds or {})
    have_bounds = all(lab in all_bounds for lab in labels)
    factors = tuple(Factor(lab, *all_bounds[lab]) for lab in labels) if have_bounds else None

    def looks_coded(col):
        return (np.any(np.isclose(col, -1.0)) and np.any(np.isclose(col, 1.0))
                and np.all(np.abs(col) <= amax + 1e-9))

    msg = ""
    if levels == "auto":
        if all(looks_coded(values[:, j]) for j in range(k)):
            levels = "coded"
            msg = ("levels: read as CODED (every factor column holds -1 and +1); "
                   "pass --levels actual if they are actual values")
        else:
            levels = "actual"
            msg = "levels: read as ACTUAL (not every factor column holds -1 and +1); pass --levels coded to override"
    if levels == "coded":
        coded = values
        if factors is None:
            msg += ("; factor bounds unknown, so results are in coded units only "
                    "(give --bounds X2=LOW:HIGH,... or a '# bounds:' line for actual units)")
    else:
        if factors is None:
            lows, highs = values.min(axis=0), values.max(axis=0)
            for j, lab in enumerate(labels):
                if highs[j] <= lows[j]:
                    raise DemcalError(f"column holds one value only ({lows[j]:g}); a factor must vary, "
                                      "or give its bounds with --bounds", field=f"column {lab}")
            factors = tuple(Factor(lab, lo, hi) for lab, lo, hi in zip(labels, lows, highs))
            msg += ("; bounds taken from each column's min/max (coded -1/+1); give --bounds for a "
                    "central composite design with axial points")
        coded = np.column_stack([f.to_coded(values[:, j]) for j, f in enumerate(factors)])
    for j, lab in enumerate(labels):
        bad = np.nonzero(np.abs(coded[:, j]) > amax + 1e-9)[0]
        if bad.size:
            i = int(bad[0])
            rng = (f"{factors[j].low:g}..{factors[j].high:g}" if factors is not None else "-1..+1")
            raise DemcalError(
                f"data row {i + 1} has {values[i, j]:g} (coded {coded[i, j]:+.3g}), outside the factor's "
                f"levels {rng} (at most +/-{amax:.3g} coded); fix the value, --bounds or --levels",
                field=f"column {lab}")
    return TableDesign(labels=labels, coded=coded, factors=factors, levels=levels, message=msg)
