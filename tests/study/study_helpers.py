"""Helpers of tests/study: study configs with the analytic plug-in runner (planted effects + seeded noise)."""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import pytest


# The paper's Table 2 (the six contact parameters and their ranges).
TABLE2 = [
    ("tea_tea_restitution", 0.01, 0.09),
    ("tea_tea_static_friction", 0.8, 1.0),
    ("tea_tea_rolling_friction", 0.01, 0.2),
    ("tea_pvc_restitution", 0.01, 0.2),
    ("tea_pvc_static_friction", 0.6, 0.8),
    ("tea_pvc_rolling_friction", 0.01, 0.05),
]

# Planted surface (coded units, Eq. 6 form): X2, X3, X5 matter; X1, X4, X6 hardly.
PLANTED = {
    "intercept": 33.0,
    "linear": {"tea_tea_restitution": 0.08, "tea_tea_static_friction": 0.96, "tea_tea_rolling_friction": 0.80,
               "tea_pvc_restitution": 0.05, "tea_pvc_static_friction": 0.45, "tea_pvc_rolling_friction": -0.04},
    "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 0.15},
    "quadratic": {"tea_pvc_static_friction": -0.2},
    "noise_sd": 0.12,
}


def study_dict(**changes) -> dict:
    data = {
        "runner": "demcal.study.runners:planted_response",
        "runner_options": copy.deepcopy(PLANTED),
        "study": {"name": "planted", "seed": 11},
        "materials": {
            "tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
            "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45},
        },
        "target": {"angle_deg": 32.62},
        "factors": [{"name": n, "low": lo, "high": hi} for n, lo, hi in TABLE2],
    }
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in value.items()) + "}"
    raise TypeError(type(value))


def write_toml(data: dict, path: Path) -> Path:
    """Minimal TOML writer for the test configs (top-level scalars, tables, arrays of tables)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, (dict, list)) or
             (isinstance(v, dict) and k == "runner_options")]
    for key, value in data.items():
        if key == "runner_options" or not isinstance(value, (dict, list)):
            continue
        if isinstance(value, list):
            for item in value:
                lines += ["", f"[[{key}]]"] + [f"{k} = {_toml_value(v)}" for k, v in item.items()]
        elif key == "materials":
            for name, table in value.items():
                lines += ["", f"[materials.{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        else:
            lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in value.items()]
    path.write_text("\n".join(lines) + "\n")
    return path




def run_demcal(capsys, *args) -> tuple[int, str, str]:
    """`demcal ARGS` in this process through the console entry point: (exit code, stdout, stderr)."""
    import pytest

    from demcal.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return info.value.code, out, err


def run_cli(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    """`demcal ARGS` in this process: (exit code, stderr)."""
    from demcal import cli

    monkeypatch.setattr(sys, "argv", ["demcal", *args])
    with pytest.raises(SystemExit) as info:
        cli.main()
    return info.value.code, capsys.readouterr().err


def calibrate_error_line(data: dict, tmp_path: Path, monkeypatch, capsys) -> str:
    """`demcal calibrate` of the config `data`: exit 2 with one stderr line and no study folder
    made (nothing started); returns that line."""
    path = write_toml(data, tmp_path / "bad.toml")
    study_dir = tmp_path / "study"
    code, err = run_cli(monkeypatch, capsys, "calibrate", str(path), "--dir", str(study_dir), "--quiet")
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert "Traceback" not in err and not study_dir.exists(), err
    return lines[0]
