"""Factors of a designed experiment and the coding between actual and coded levels.

Design-Expert convention: the coded level -1 is a factor's ``low`` and +1 its ``high``
(for a central composite design these are the factorial points; axial points sit at
+/-alpha outside them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demcal.errors import DemcalError


@dataclass(frozen=True)
class Factor:
    """One factor in actual units: ``low`` is coded -1, ``high`` coded +1.

    ``code`` is the short label used in tables and CSV columns (the paper's ``X2``);
    without it the ``name`` is the label.
    """

    name: str
    low: float
    high: float
    code: str | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise DemcalError("a factor needs a non-empty name", field="factor.name")
        lo, hi = float(self.low), float(self.high)
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise DemcalError(f"low and high must be finite numbers, got low={self.low}, high={self.high}",
                              field=f"factor.{self.name}")
        if hi <= lo:
            raise DemcalError(
                f"high must be greater than low, got low={self.low}, high={self.high}; "
                "give the factor's range as low < high",
                field=f"factor.{self.name}",
            )
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    @property
    def label(self) -> str:
        """The column/term label: ``code`` if given, else ``name``."""
        return self.code or self.name

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.high - self.low)

    def to_coded(self, actual):
        """Coded level of actual value(s): (x - centre) / half_range."""
        return (np.asarray(actual, dtype=float) - self.centre) / self.half_range

    def to_actual(self, coded):
        """Actual value(s) of coded level(s): centre + coded * half_range."""
        return self.centre + np.asarray(coded, dtype=float) * self.half_range


def coded_to_actual(coded: np.ndarray, factors) -> np.ndarray:
    """(n, k) coded levels -> (n, k) actual values, column j by ``factors[j]``."""
    coded = np.atleast_2d(np.asarray(coded, dtype=float))
    return np.column_stack([f.to_actual(coded[:, j]) for j, f in enumerate(factors)])


def actual_to_coded(actual: np.ndarray, factors) -> np.ndarray:
    """(n, k) actual values -> (n, k) coded levels."""
    actual = np.atleast_2d(np.asarray(actual, dtype=float))
    return np.column_stack([f.to_coded(actual[:, j]) for j, f in enumerate(factors)])


def parse_bounds(text: str) -> dict[str, tuple[float, float]]:
    """Parse ``"X2=0.85:0.95,X3=0.05:0.15"`` into ``{"X2": (0.85, 0.95), ...}``."""
    out: dict[str, tuple[float, float]] = {}
    for item in [s.strip() for s in text.split(",") if s.strip()]:
        try:
            name, rng = item.split("=", 1)
            lo, hi = rng.split(":", 1)
            name, low, high = name.strip(), float(lo), float(hi)
        except ValueError:
            raise DemcalError(
                f"cannot read {item!r}; write bounds as NAME=LOW:HIGH, e.g. X2=0.85:0.95",
                field="bounds",
            ) from None
        if not name:
            raise DemcalError(f"{item!r} has no factor name; write NAME=LOW:HIGH", field="bounds")
        if name in out:
            raise DemcalError(f"factor {name} is given twice; give each factor once", field="bounds")
        if not (np.isfinite(low) and np.isfinite(high)):
            raise DemcalError(f"{item!r}: low and high must be finite numbers", field=f"bounds.{name}")
        out[name] = (low, high)
    return out
