"""Calibration strategies: what to run next, and when the calibrated set is found.

A strategy is one module of this package that defines

    class Options(pydantic.BaseModel):   # its own [strategy] keys, name = Literal["its name"]
    class Strategy(demcal.study.strategies.Strategy):
        name = "its name"; Options = Options; default_test = "equivalence" | "t-test"
        stages = ("screening", ...)      # the stage records it writes, in order
        def calibrate(self) -> Calibration: ...   # asks core.evaluate(stage, points) for runs

and is chosen by `[strategy] name = "..."` in the study config. The core (demcal.study.core)
owns the store, the executors, the seeds and the verification; a strategy only decides which
design points to run and which setting is the calibrated one, and says why (Decisions).

Shipped: `paper` (Plackett-Burman -> steepest ascent -> Box-Behnken -> optimum, the seed paper's
chain) and `surrogate` (screening -> Gaussian-process batches aimed at the target contour).
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ValidationError

from demcal.errors import DemcalError

if TYPE_CHECKING:
    from demcal.study.config import StudyConfig
    from demcal.study.core import StudyCore
    from demcal.study.records import Calibration, VerificationDesign, VerificationRecord


class Strategy:
    """Base of a calibration strategy (see the package docstring)."""

    name: ClassVar[str]
    Options: ClassVar[type[BaseModel]]
    default_test: ClassVar[str] = "equivalence"
    stages: ClassVar[tuple[str, ...]] = ()

    def __init__(self, core: "StudyCore", options: BaseModel):
        self.core = core
        self.cfg = core.cfg
        self.options = options

    @classmethod
    def check(cls, cfg: "StudyConfig", options: BaseModel) -> None:
        """Semantic checks of the options against the rest of the config (before any run)."""

    def calibrate(self) -> "Calibration":  # pragma: no cover - abstract
        raise NotImplementedError

    def revise(self, calibration: "Calibration", verification: "VerificationRecord") -> "Calibration | None":
        """After a verification that did not pass: the strategy's best set given every run, the
        verification's included, reported as the calibrated set (not verified; the verification
        record keeps the tested set and its verdict). None keeps the tested set (the paper's chain:
        its optimum is Eq. 6's, whatever the verification says)."""
        return None

    def search_again(self, verification: "VerificationRecord") -> "Calibration":
        """After a verification stopped at its noise check (`VerificationDesign.check`, asked for
        only by a strategy that defines this): the calibrated set found again with the check's runs
        (fresh seeds at the tested set) among the strategy's own."""
        raise NotImplementedError(f"strategy '{self.name}' asks for no noise check")

    def verification_budget(self) -> int | None:
        """Runs the strategy's budget leaves for verification (None: no limit of its own)."""
        return None

    def verification_design(self) -> "VerificationDesign | None":
        """The verification's first look and number of looks, planned from what the strategy
        measured before the verification began (None: verification.runs and verification.looks).
        A first look sized from the seed noise the search measured does not spend error on a look
        with little power, and one look at every run left is the most powerful test those runs
        allow; fixed before any verification run, either keeps the test valid."""
        return None


_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def available_strategies() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def strategy_class(name: str) -> type[Strategy]:
    """The Strategy class of demcal.study.strategies.NAME; a DemcalError naming strategy.name."""
    choices = available_strategies()
    if not isinstance(name, str) or not _NAME.match(name) or name not in choices:
        raise DemcalError(f"unknown strategy {name!r}; use one of: {', '.join(choices)}", field="strategy.name")
    module = importlib.import_module(f"{__name__}.{name}")
    return module.Strategy


def parse_strategy_options(cfg: "StudyConfig") -> BaseModel:
    """Validate the [strategy] table with the chosen strategy's own Options model."""
    from demcal.study.config import _from_validation_error

    table = dict(cfg.strategy)
    table.setdefault("name", "paper")
    cls = strategy_class(table["name"])
    try:
        return cls.Options.model_validate(table)
    except ValidationError as error:
        inner = _from_validation_error(error, table, cls.Options)
        message = str(inner).removeprefix(f"{inner.field}: ") if inner.field else str(inner)
        raise DemcalError(message, field=f"strategy.{inner.field}" if inner.field and inner.field != "config"
                          else "strategy") from None


# Top-level sections that only the paper's chain reads.
PAPER_SECTIONS = ("steepest_ascent", "box_behnken", "optimum")


def check_strategy(cfg: "StudyConfig") -> Any:
    """Options validated, the strategy's own semantic checks, and no section of another strategy."""
    options = cfg.strategy_options
    cls = strategy_class(cfg.strategy_name)
    if cls.name != "paper":
        given = [s for s in PAPER_SECTIONS if s in cfg.model_fields_set]
        if given:
            raise DemcalError(f"[{given[0]}] belongs to the paper strategy, not '{cls.name}'; remove it or set "
                              "strategy.name = 'paper'", field=given[0])
    cls.check(cfg, options)
    return options
