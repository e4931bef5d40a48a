"""Readers for pile files: CSV (x, y, z, radius in metres) and npz state files."""

from __future__ import annotations

import csv
import io
import zipfile
from pathlib import Path

import numpy as np

from demcal.errors import DemcalError, check_input_file, read_text

CSV_COLUMNS = ("x", "y", "z", "radius")
# Largest radius / median radius accepted in one pile (DEM size ratios of one bulk material: < 10).
MAX_RADIUS_OVER_MEDIAN = 100.0


def read_pile(path) -> tuple[np.ndarray, np.ndarray]:
    """Read sphere positions (N, 3) and radii (N,) in metres from a .csv or .npz file.

    CSV: a header row naming at least the columns x, y, z, radius (any order, case and
    surrounding spaces ignored, other columns ignored). npz: arrays ``positions`` (N, 3)
    and ``radii`` (N,), or 1-D arrays ``x``, ``y``, ``z``, ``radius``, or a
    ``demcal.dem`` checkpoint (`Simulation.save_checkpoint`; its active spheres).
    """
    path = check_input_file(path, field="file", what=".csv or .npz pile file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        positions, radii = _read_csv(path)
    elif suffix == ".npz":
        positions, radii = _read_npz(path)
    else:
        raise DemcalError(f"unknown pile file type {path.suffix!r} ({path}); use .csv or .npz", field="file")
    if positions.shape[0] == 0:
        raise DemcalError(f"{path} holds no particles", field="file")
    check_pile_values(positions, radii, path)
    return positions, radii


def check_pile_values(positions: np.ndarray, radii: np.ndarray, path) -> None:
    """Finite positions, finite radii > 0, and no radius out of all proportion to the pile.

    The measurement links spheres within twice the largest radius and grids the pile by the
    median diameter, so one absurd radius (1e300, or 100 x the median) would exhaust the memory
    instead of giving an angle.
    """
    bad = np.nonzero(~np.all(np.isfinite(positions), axis=1))[0]
    if bad.size:
        raise DemcalError(f"{path}: particle {int(bad[0]) + 1} has a non-finite position "
                          f"{positions[bad[0]].tolist()}; every x, y, z must be a number", field="file")
    bad = np.nonzero(~(np.isfinite(radii) & (radii > 0)))[0]
    if bad.size:
        raise DemcalError(f"{path}: particle {int(bad[0]) + 1} has radius {radii[bad[0]]:g}; every radius must be a "
                          "finite number > 0 (metres)", field="column radius")
    median = float(np.median(radii))
    i = int(np.argmax(radii))
    if radii[i] > MAX_RADIUS_OVER_MEDIAN * median:
        raise DemcalError(f"{path}: particle {i + 1} has radius {radii[i]:.3g}, {radii[i] / median:.3g} x the median "
                          f"{median:.3g}; a pile of one material spans far less (at most {MAX_RADIUS_OVER_MEDIAN:g} x "
                          "here): check that value and the radius column's unit", field="column radius")


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = list(csv.reader(io.StringIO(read_text(path, field="file", what="pile CSV"), newline="")))
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if not rows:
        raise DemcalError(f"{path} is empty; expected a header x,y,z,radius and one row per sphere", field="file")
    header = [cell.strip().lower() for cell in rows[0]]
    repeated = sorted({name for name in CSV_COLUMNS if header.count(name) > 1})
    if repeated:
        raise DemcalError(f"{path}: the header names {', '.join(repeated)} more than once; which column is meant "
                          "is ambiguous: keep one", field=f"column {repeated[0]}")
    missing = [name for name in CSV_COLUMNS if name not in header]
    if missing:
        raise DemcalError(
            f"{path}: missing column(s) {', '.join(missing)} (found: {', '.join(header) or 'none'}); "
            "the header must name x, y, z, radius (metres)",
            field=f"column {missing[0]}",
        )
    index = [header.index(name) for name in CSV_COLUMNS]
    data = np.empty((len(rows) - 1, 4))
    for line_no, row in enumerate(rows[1:], start=2):
        for k, (name, col) in enumerate(zip(CSV_COLUMNS, index)):
            try:
                data[line_no - 2, k] = float(row[col])
            except (IndexError, ValueError):
                value = row[col] if col < len(row) else "<missing>"
                raise DemcalError(
                    f"{path} line {line_no}: {value!r} is not a number; every row needs numeric x, y, z, radius",
                    field=f"column {name}",
                ) from None
    return data[:, :3].copy(), data[:, 3].copy()


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not zipfile.is_zipfile(path):  # numpy would take other bytes for a pickle and suggest allow_pickle
        raise DemcalError(f"{path} is not an .npz archive (not a zip file); give a pile .npz or .csv", field="file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: np.asarray(archive[key]) for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        reason = "it holds Python objects, which a pile file never needs" if "pickle" in str(exc) else exc
        raise DemcalError(f"cannot read {path} as an npz archive ({reason})", field="file") from None
    try:
        if "positions" in arrays and "radii" in arrays:
            positions = np.asarray(arrays["positions"], dtype=float)
            radii = np.asarray(arrays["radii"], dtype=float).reshape(-1)
        elif all(key in arrays for key in CSV_COLUMNS):
            positions = np.column_stack([np.asarray(arrays[k], dtype=float).reshape(-1) for k in "xyz"])
            radii = np.asarray(arrays["radius"], dtype=float).reshape(-1)
        elif {"meta", "state_position", "state_radius", "state_active"} <= set(arrays):
            positions, radii = _checkpoint_spheres(path, arrays)
        else:
            raise DemcalError(
                f"{path} has arrays {sorted(arrays)[:12] or 'none'}; need 'positions' (N,3) and 'radii' (N,), "
                "or 'x', 'y', 'z', 'radius', or a demcal.dem checkpoint",
                field="file",
            )
    except (TypeError, ValueError) as exc:
        raise DemcalError(f"{path}: arrays are not numeric ({exc})", field="file") from None
    if positions.ndim != 2 or positions.shape[1] != 3 or radii.shape[0] != positions.shape[0]:
        raise DemcalError(
            f"{path}: positions must be (N, 3) and radii (N,), got {positions.shape} and {radii.shape}",
            field="file",
        )
    return positions, radii


def _checkpoint_spheres(path: Path, arrays: dict) -> tuple[np.ndarray, np.ndarray]:
    """Active spheres of a `Simulation.save_checkpoint` file (slots beyond n_used are unused)."""
    import json

    try:
        n_used = int(json.loads(str(arrays["meta"]))["n_used"])
    except (ValueError, KeyError, TypeError) as exc:
        raise DemcalError(f"{path}: checkpoint metadata unreadable ({exc})", field="file") from None
    active = np.asarray(arrays["state_active"])[:n_used] != 0
    positions = np.asarray(arrays["state_position"], dtype=float)[:n_used][active]
    radii = np.asarray(arrays["state_radius"], dtype=float).reshape(-1)[:n_used][active]
    return positions, radii
