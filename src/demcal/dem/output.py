"""Output: VTU series of spheres and walls (meshio, with .pvd collections ParaView opens) and npz
checkpoint files. A checkpoint is plain data, ``Simulation.checkpoint()`` -> (meta, arrays), from
which ``Simulation.from_checkpoint`` continues the same trajectory; this module only writes and
reads it (and reads a simulation only through its public methods)."""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from demcal.errors import DemcalError

CHECKPOINT_VERSION = 3   # 3: bonds store their last normal and the normal force / twist moment along it
SUPPORTED_VERSIONS = (1, 2, 3)


def _write_pvd(path: Path, entries: list[tuple[float, str]]) -> None:
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    for t, name in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(name)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    path.write_text("\n".join(lines))


def write_vtu(sim, directory, index: int) -> list[str]:
    """Write spheres (points with radius, velocity, ...) and walls (triangles) for one frame."""
    import meshio

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    pos = sim.positions()
    n = len(pos)
    point_data = {"radius": sim.radii(), "velocity": sim.velocities(), "angular_velocity": sim.angular_velocities(),
                  "material": sim.material_ids().astype(np.int32), "body_id": sim.body_ids().astype(np.int32),
                  "force": sim.forces()}
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))] if n else [("vertex", np.zeros((0, 1), np.int64))]
    name = f"particles_{int(index):06d}.vtu"
    meshio.write(str(out / name), meshio.Mesh(pos if n else np.zeros((0, 3)), cells, point_data=point_data))
    files.append(str(out / name))
    series = sim.vtu_series
    series["particles"] = [e for e in series.get("particles", []) if e[1] != name] + [(sim.time, name)]
    _write_pvd(out / "particles.pvd", series["particles"])
    if sim.model.n_walls:
        verts, faces, wall_id = [], [], []
        off = 0
        for k, wall in enumerate(sim.model.walls):
            verts.append(sim.wall_vertices(wall.name))
            faces.append(wall.faces + off)
            wall_id.append(np.full(len(wall.faces), k, dtype=np.int32))
            off += len(wall.vertices)
        name = f"walls_{int(index):06d}.vtu"
        meshio.write(str(out / name), meshio.Mesh(np.concatenate(verts), [("triangle", np.concatenate(faces))],
                                                  cell_data={"wall": [np.concatenate(wall_id)]}))
        files.append(str(out / name))
        series["walls"] = [e for e in series.get("walls", []) if e[1] != name] + [(sim.time, name)]
        _write_pvd(out / "walls.pvd", series["walls"])
    return files


# ------------------------------------------------------------------------------------ checkpoints
def write_checkpoint(path, meta: dict, arrays: dict) -> None:
    """Write a checkpoint's plain data (``Simulation.checkpoint()``) to a compressed .npz file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps({"version": CHECKPOINT_VERSION, **meta})), **arrays)


def read_checkpoint(path) -> tuple[dict, dict]:
    """(meta, arrays) of a checkpoint file written by ``write_checkpoint``."""
    path = Path(path)
    if not path.is_file():
        raise DemcalError(f"checkpoint {str(path)!r} does not exist", field="checkpoint")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {k: data[k] for k in data.files if k != "meta"}
    except Exception as exc:
        raise DemcalError(f"{str(path)!r} is not a demcal checkpoint ({exc})", field="checkpoint") from exc
    if meta.get("version") not in SUPPORTED_VERSIONS:
        raise DemcalError(f"checkpoint version {meta.get('version')} is not supported (this demcal reads "
                          f"{', '.join(map(str, SUPPORTED_VERSIONS))})", field="checkpoint")
    return meta, arrays
