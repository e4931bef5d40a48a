"""Output: VTU series of spheres and walls (meshio, with .pvd collections ParaView opens) and npz
checkpoints from which a run continues the same trajectory."""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from demcal.errors import DemcalError

CHECKPOINT_VERSION = 1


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
    sim._vtu_series.setdefault("particles", [])
    sim._vtu_series["particles"] = [e for e in sim._vtu_series["particles"] if e[1] != name] + [(sim.time, name)]
    _write_pvd(out / "particles.pvd", sim._vtu_series["particles"])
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
        sim._vtu_series.setdefault("walls", [])
        sim._vtu_series["walls"] = [e for e in sim._vtu_series["walls"] if e[1] != name] + [(sim.time, name)]
        _write_pvd(out / "walls.pvd", sim._vtu_series["walls"])
    return files


# ------------------------------------------------------------------------------------ checkpoints
_SETTINGS = ("rolling_model", "rolling_damping_ratio", "rolling_reversal_cap", "same_body_contacts", "track_energy",
             "max_rayleigh_fraction", "skin", "check_every", "speed_limit", "seed", "bond_damping_ratio",
             "bond_local_damping")


def save_checkpoint(sim, path) -> None:
    """Everything needed to continue bit for bit: model description, state, lists with history."""
    m, st, L = sim.model, sim.state, sim.lists
    meta = {
        "version": CHECKPOINT_VERSION, "time": sim.time, "step_count": sim.step_count, "dt": sim.dt,
        "gravity": list(m.gravity), "capacity": m.capacity, "bond_capacity": m.bond_capacity,
        "n_used": st.n_used, "n_bonds_used": st.n_bonds_used, "max_radius": sim.max_radius,
        "rayleigh_step": sim.rayleigh_step, "max_nbr": L.max_nbr, "max_wall": L.max_wall, "list_cur": L.cur,
        "materials": [[x.name, x.density, x.shear_modulus, x.poisson_ratio] for x in m.materials],
        "interactions": [[a, b, i.restitution, i.static_friction, i.rolling_friction]
                         for (a, b), i in m.interactions.items()],
        "walls": [[w.name, w.material] for w in m.walls],
        "domain": [list(map(float, m.domain[0])), list(map(float, m.domain[1]))],
        "settings": {k: getattr(sim, k) for k in _SETTINGS},
    }
    arrays = {f"state_{k}": getattr(st, k).numpy() for k in st.array_names()}
    for k in ("rolling_torque", "energy", "reference_position", "rebuild_flag", "removed_count",
              "max_overlap_ratio", "threshold_sq", "wall_force", "wall_base", "wall_velocity", "wall_steps",
              "wall_offset"):
        arrays[f"sim_{k}"] = getattr(sim, k).numpy()
    for k, v in L.pair.items():
        arrays[f"pair_{k}"] = v.numpy()
    for k, v in L.wall.items():
        arrays[f"wall_{k}"] = v.numpy()
    for w, wall in enumerate(m.walls):
        arrays[f"wallmesh_{w}_vertices"] = wall.vertices
        arrays[f"wallmesh_{w}_faces"] = wall.faces
    arrays["wall_base"], arrays["wall_vel"], arrays["wall_steps"] = sim._wall_base, sim._wall_vel, sim._wall_steps
    arrays["wall_offset_at_build"] = sim._wall_offset_at_build
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)


def load_checkpoint(path, device: str | None = None):
    """Rebuild the model and the simulation from a checkpoint written by save_checkpoint."""
    import warp as wp

    from demcal.dem.materials import Interaction, Material
    from demcal.dem.simulation import Simulation
    from demcal.dem.state import ModelBuilder

    path = Path(path)
    if not path.is_file():
        raise DemcalError(f"checkpoint {str(path)!r} does not exist", field="checkpoint")
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
    except Exception as exc:
        raise DemcalError(f"{str(path)!r} is not a demcal checkpoint ({exc})", field="checkpoint") from exc
    if meta.get("version") != CHECKPOINT_VERSION:
        raise DemcalError(f"checkpoint version {meta.get('version')} is not supported", field="checkpoint")
    b = ModelBuilder(gravity=meta["gravity"])
    for name, rho, g, nu in meta["materials"]:
        b.add_material(Material(name, rho, g, nu))
    names = [x[0] for x in meta["materials"]]
    for a, c, e, mu, mr in meta["interactions"]:
        b.set_interaction(names[a], names[c], Interaction(e, mu, mr))
    for w, (name, mat) in enumerate(meta["walls"]):
        b.add_wall(name, data[f"wallmesh_{w}_vertices"], data[f"wallmesh_{w}_faces"], mat)
    b.reserve(meta["capacity"])
    b.reserve_bonds(meta["bond_capacity"])
    b.set_domain(*meta["domain"])
    model = b.finalize(device=device or "cpu")
    s = meta["settings"]
    sim = Simulation(model, dt=meta["dt"], seed=s["seed"], rolling_model=s["rolling_model"],
                     rolling_damping_ratio=s["rolling_damping_ratio"],
                     rolling_reversal_cap=s.get("rolling_reversal_cap", True), same_body_contacts=s["same_body_contacts"],
                     track_energy=s["track_energy"], max_rayleigh_fraction=s["max_rayleigh_fraction"],
                     skin=s["skin"], check_every=s["check_every"], speed_limit=s["speed_limit"],
                     max_neighbours=meta["max_nbr"], max_wall_candidates=meta["max_wall"],
                     bond_damping_ratio=s.get("bond_damping_ratio", 0.0),
                     bond_local_damping=s.get("bond_local_damping", 0.0), _restoring=True)
    st = sim.state
    for k in st.array_names():
        getattr(st, k).assign(data[f"state_{k}"])
    st.n_used, st.n_bonds_used = meta["n_used"], meta["n_bonds_used"]
    for k in ("rolling_torque", "energy", "reference_position", "rebuild_flag", "removed_count",
              "max_overlap_ratio", "threshold_sq", "wall_force", "wall_base", "wall_velocity", "wall_steps",
              "wall_offset"):
        getattr(sim, k).assign(data[f"sim_{k}"])
    L = sim.lists
    L.cur = meta["list_cur"]
    for k, v in L.pair.items():
        v.assign(data[f"pair_{k}"])
    for k, v in L.wall.items():
        v.assign(data[f"wall_{k}"])
    sim._wall_base = np.array(data["wall_base"])
    sim._wall_vel = np.array(data["wall_vel"])
    sim._wall_steps = np.array(data["wall_steps"])
    sim._wall_offset_at_build = np.array(data["wall_offset_at_build"])
    sim.time, sim.step_count = meta["time"], meta["step_count"]
    sim.max_radius, sim.rayleigh_step = meta["max_radius"], meta["rayleigh_step"]
    wp.synchronize_device(model.device)
    return sim
