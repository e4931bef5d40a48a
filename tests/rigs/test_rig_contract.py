"""The Rig contract's seams: the registry (entry points), presets, the study and the CLI finding a
rig by name, and the second rig written without the first rig's files."""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from demcal.errors import DemcalError
from demcal.rigs import registry
from demcal.rigs.contract import Rig

SRC = Path(__file__).resolve().parents[2] / "src" / "demcal"


def test_the_registry_finds_both_rigs_and_one_list_of_presets():
    assert {"repose", "inclined-plane"} <= set(registry.rig_names())
    for name in registry.rig_names():
        rig = registry.get_rig(name)
        assert isinstance(rig, Rig) and rig.name == name and rig.default_response in rig.responses
        for preset in rig.presets:
            assert registry.preset_path(preset).is_file()
    assert registry.presets()["repose-quick"] == "repose"
    assert registry.resolve("repose-tiny")[0].name == "repose"
    assert registry.resolve("inclined-plane") == (registry.get_rig("inclined-plane"), None)
    with pytest.raises(DemcalError, match="no rig named 'drum'; installed rigs: ") as err:
        registry.get_rig("drum")
    assert err.value.field == "rig"


def test_the_inclined_plane_imports_nothing_of_the_repose_rig():
    tree = ast.parse((SRC / "rigs" / "inclined_plane.py").read_text())
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    assert not [m for m in imported if m and ("repose" in m or m.startswith("demcal.study"))], imported


def test_a_study_runs_the_rig_it_names(tmp_path):
    """rig = "inclined-plane" (the rig's defaults): one run through the study's runner and executor."""
    from demcal.study.config import parse_study_config
    from demcal.study.context import simulation_context
    from demcal.study.runners import RunTask, execute_run

    cfg = parse_study_config({
        "rig": "inclined-plane", "target": {"angle_deg": 25.0},
        "factors": [{"name": "tea_pvc_static_friction", "low": 0.3, "high": 0.6},
                    {"name": "tea_pvc_restitution", "low": 0.2, "high": 0.5}]})
    options, context = simulation_context(cfg)
    assert options["rig_name"] == "inclined-plane" and context["runner_options"]["rig"]["materials"]["wall"]["name"] == "pvc"
    options["rig"]["tilt"]["start_angle_deg"] = 20.0  # a short tilt for the test
    task = RunTask("r1", "screening", 1, 1, {"tea_pvc_static_friction": 0.45}, 0, str(tmp_path / "r1"), cfg.runner,
                   options)
    outcome = execute_run(task)
    assert outcome.ok, outcome.error
    record = outcome.result
    assert record["rig"] == "inclined-plane" and record["response"] == "sliding_angle_deg"
    assert math.tan(math.radians(record["angle_deg"])) == pytest.approx(0.45, rel=0.01)
    assert record["responses"]["sliding_angle_deg"]["unit"] == "deg"
    assert json.loads((tmp_path / "r1" / "result.json").read_text())["sliding_angle_deg"] == pytest.approx(record["angle_deg"])


def test_a_repose_study_keeps_its_context():
    """The repose test is the runner's default rig: its options carry no rig_name, so stored studies'
    run ids (hashes of the context) are what they were."""
    from demcal.study.config import parse_study_config
    from demcal.study.context import simulation_context

    cfg = parse_study_config({
        "rig": "repose-tiny", "runner_options": {"response": "angle_all_round_deg"}, "target": {"angle_deg": 25.0},
        "factors": [{"name": "tea_tea_static_friction", "low": 0.8, "high": 1.0},
                    {"name": "tea_pvc_static_friction", "low": 0.6, "high": 0.8}]})
    options, context = simulation_context(cfg)
    assert set(options) == {"rig", "response"} and context["runner"] == "demcal.study.runners:repose_runner"
    assert options["rig"]["materials"]["tea"]["name"] == "tea" and options["rig"]["name"] == "repose-tiny"


def test_the_cli_lists_and_runs_rigs(tmp_path):
    demcal = [str(Path(sys.executable).parent / "demcal")]
    listed = json.loads(subprocess.run([*demcal, "rig", "list", "--json"], capture_output=True, text=True,
                                       check=True).stdout)
    assert {row["name"] for row in listed} >= {"repose", "inclined-plane"}
    run = subprocess.run([*demcal, "rig", "run", "inclined-plane", "--set", "tea_pvc_static_friction=0.3",
                          "--set", "tilt.start_angle_deg=12", "--json", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert math.tan(math.radians(result["responses"]["sliding_angle_deg"]["value"])) == pytest.approx(0.3, rel=0.01)
    assert (tmp_path / "out" / "result.json").is_file()
    bad = subprocess.run([*demcal, "rig", "run", "drum"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: RIG: no rig or preset named 'drum'")
