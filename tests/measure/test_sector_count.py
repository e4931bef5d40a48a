"""One sector count everywhere (issue 13): the measurement, the rig's [measure] table, the CLI,
the presets and the docs agree, so re-measuring a run's final_state.npz reproduces its result.json."""

import inspect
import re
import tomllib
from pathlib import Path

from demcal.measure.cli import repose as measure_repose_command
from demcal.measure.repose import DEFAULT_N_SECTORS, measure_repose_angle
from demcal.rigs.repose_config import MeasureConfig, load_repose_config

ROOT = Path(__file__).resolve().parents[2]


def test_measurement_config_and_cli_share_one_default():
    assert inspect.signature(measure_repose_angle).parameters["n_sectors"].default == DEFAULT_N_SECTORS
    assert MeasureConfig().n_sectors == DEFAULT_N_SECTORS
    option = inspect.signature(measure_repose_command).parameters["sectors"].default
    assert option.default == DEFAULT_N_SECTORS


def test_every_preset_measures_with_the_default():
    for preset in ("repose-tiny", "repose-quick", "repose-paper"):
        assert load_repose_config(preset).measure.n_sectors == DEFAULT_N_SECTORS, preset
    for toml in sorted((ROOT / "examples").glob("repose-*.toml")):
        measure = tomllib.loads(toml.read_text()).get("measure", {})
        assert measure.get("n_sectors", DEFAULT_N_SECTORS) == DEFAULT_N_SECTORS, toml.name


def test_the_docs_quote_the_default():
    text = "\n".join(p.read_text() for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])
    quoted = {int(n) for n in re.findall(r"(?:n_sectors\s*=\s*|--sectors\s+|`n_sectors` \()(\d+)", text)}
    assert quoted <= {DEFAULT_N_SECTORS}, f"docs quote sector counts {sorted(quoted)}"
