"""Simulation: steps a Model's State with Warp kernels (CPU by default, CUDA graph when present).

One step = reset force/torque, one contact kernel (sphere-sphere and sphere-wall Hertz-Mindlin
with friction and rolling friction), the parallel-bond hook, one integration kernel, the wall
translation. The Verlet lists are rebuilt only when the integrator flags a displacement larger
than the skin allows.
"""

from __future__ import annotations

import ctypes
import math
import time as _time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from demcal.dem import contact
from demcal.dem.materials import BondParameters, rayleigh_time_step
from demcal.dem.neighbours import NeighbourLists
from demcal.dem.state import Model, bond_param_row, sphere_block
from demcal.errors import DemcalError

try:  # the parallel-bond kernel is written separately; the engine works without it
    from demcal.dem import bonds as _bonds
except ImportError as _exc:  # pragma: no cover - depends on the checkout
    if "bonds" not in str(_exc):
        raise
    _bonds = None

class _ReplayLaunch:
    """A recorded launch replayed with its packed arguments.

    On the CPU, ``warp.Launch.launch`` still rebuilds the ctypes argument struct each call
    (~50 us for the contact kernel); after the first launch the struct is built once and the
    kernel entry point is called directly. Falls back to ``Launch.launch`` if Warp's internals differ.
    """

    def __init__(self, cmd):
        self.cmd = cmd
        self._fast = None
        self._tried = not cmd.device.is_cpu

    def launch(self) -> None:
        if self._fast is not None:
            self._fast(*self._refs)
            return
        self.cmd.launch()
        if not self._tried:
            self._tried = True
            try:
                params = self.cmd.params
                key = (tuple(type(p) for p in params[1:]), False)
                ArgsStruct, fields = self.cmd.kernel._invoke_cache[key]
                args = ArgsStruct()
                for i, field in enumerate(fields):
                    setattr(args, field[0], params[1 + i])
                self._args = args
                self._refs = (ctypes.byref(params[0]), ctypes.byref(args))
                self._fast = self.cmd.hooks.forward
            except Exception:  # pragma: no cover - depends on the Warp version
                self._fast = None


_ROLLING = {"none": contact.ROLLING_NONE, "A": contact.ROLLING_TYPE_A, "C": contact.ROLLING_TYPE_C,
            "cdt": contact.ROLLING_CDT}


@dataclass(frozen=True)
class ProgressInfo:
    """What a progress hook receives during ``Simulation.run``."""

    simulated_time: float
    end_time: float
    step_count: int
    steps_per_second: float
    particle_steps_per_second: float
    eta_seconds: float
    n_active: int


class Simulation:
    """Explicit DEM time stepping of a :class:`~demcal.dem.state.Model`.

    Args:
        model: from ``ModelBuilder.finalize``.
        dt: time step in s; ``None`` takes ``rayleigh_fraction`` of the Rayleigh step of the
            smallest sphere (or ``reference_radius`` when the model starts empty).
        rayleigh_fraction: fraction of the Rayleigh step used when dt is None (EDEM: 0.2).
        seed: kept for run-time randomness of callers (the engine itself is deterministic).
        rolling_model: "A" (EDEM's default: constant torque against each sphere's own spin),
            "cdt" (LIGGGHTS' ``rolling_friction cdt``: constant torque against the pair's relative
            spin, lever R* between spheres), "C" (elastic-plastic spring dashpot) or "none".
        rolling_reversal_cap: cdt only: cap each contact's torque so it cannot reverse the pair's
            relative spin within a step (default); False = LIGGGHTS as it is (full torque, chatter).
        same_body_contacts: compute Hertz-Mindlin between spheres of one bonded body.
        track_energy: accumulate elastic energy and dissipation per sphere (costs a little).
        max_rayleigh_fraction: an explicit dt above this fraction of the Rayleigh step is refused.
        skin: Verlet skin in m (default 0.25 of the largest radius).
        bond_damping_ratio: viscous damping of each parallel-bond spring, fraction of critical (0 = off,
            the default; see ``demcal.dem.bonds``).
        bond_local_damping: Cundall local damping coefficient of bonded spheres in [0, 1) (0 = off).
    """

    def __init__(self, model: Model, dt: float | None = None, rayleigh_fraction: float = 0.2, seed: int = 0, *,
                 rolling_model: str = "A", rolling_damping_ratio: float = 0.3, rolling_reversal_cap: bool = True,
                 same_body_contacts: bool = False,
                 track_energy: bool = False, max_rayleigh_fraction: float = 0.5, skin: float | None = None,
                 reference_radius: float | None = None, check_every: int = 200, speed_limit: float | None = None,
                 use_cuda_graph: bool = True, graph_steps: int = 20, max_neighbours: int = 16,
                 max_wall_candidates: int = 8, bond_damping_ratio: float = 0.0, bond_local_damping: float = 0.0,
                 _restoring: bool = False):
        if rolling_model not in _ROLLING:
            raise DemcalError(f"unknown rolling model {rolling_model!r}; use 'A', 'cdt', 'C' or 'none'",
                              field="rolling_model")
        if not 0.0 < rayleigh_fraction <= 1.0:
            raise DemcalError(f"must lie in (0, 1], got {rayleigh_fraction}; EDEM's default is 0.2",
                              field="rayleigh_fraction")
        self.model = model
        self.device = model.device
        self.state = model.state()
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.rolling_model = rolling_model
        self.rolling_damping_ratio = float(rolling_damping_ratio)
        self.rolling_reversal_cap = bool(rolling_reversal_cap)
        self.same_body_contacts = bool(same_body_contacts)
        self.track_energy = bool(track_energy)
        self.max_rayleigh_fraction = float(max_rayleigh_fraction)
        self.check_every = max(1, int(check_every))
        self._bond_damping_ratio = 0.0
        self._bond_local_damping = 0.0
        self.bond_damping_ratio = bond_damping_ratio
        self.bond_local_damping = bond_local_damping
        self.time = 0.0
        self.step_count = 0
        self.wall_time_s = 0.0
        self._vtu_series: dict[str, list[tuple[float, str]]] = {}
        st, d = self.state, self.device
        radii = model.initial.radii
        self.rayleigh_step = self._rayleigh_step(radii if len(radii) else
                                                 (np.array([reference_radius]) if reference_radius else None))
        if dt is None:
            if self.rayleigh_step is None:
                raise DemcalError("the model has no spheres to derive the Rayleigh time step from; pass dt "
                                  "or reference_radius (the smallest radius to be inserted)", field="dt")
            dt = rayleigh_fraction * self.rayleigh_step
        self.dt = float(dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise DemcalError(f"must be > 0, got {dt!r}; give the time step in seconds or dt=None", field="dt")
        if not _restoring:
            self._check_dt(self.rayleigh_step, "the smallest sphere")
        self.max_radius = float(radii.max()) if len(radii) else float(reference_radius or 0.0)
        self.skin = float(skin) if skin is not None else None
        # wall motion: offset(t) = base + v * (k dt)
        nw = max(model.n_walls, 1)
        self._wall_base = np.zeros((nw, 3))
        self._wall_vel = np.zeros((nw, 3))
        self._wall_steps = np.zeros(nw, dtype=np.int64)
        self.wall_base = wp.zeros(nw, dtype=wp.vec3, device=d)
        self.wall_velocity = wp.zeros(nw, dtype=wp.vec3, device=d)
        self.wall_steps = wp.zeros(nw, dtype=wp.int32, device=d)
        self.wall_offset = wp.zeros(nw, dtype=wp.vec3, device=d)
        self.wall_force = wp.zeros(nw, dtype=wp.vec3, device=d)
        self._wall_offset_at_build = np.zeros((nw, 3))
        # per-step work arrays
        cap = model.capacity
        self.rolling_torque = wp.zeros(cap, dtype=wp.float32, device=d)
        self.energy = wp.zeros(4 * cap if self.track_energy else 4, dtype=wp.float64, device=d)
        self.reference_position = wp.zeros(cap, dtype=wp.vec3, device=d)
        self.rebuild_flag = wp.zeros(1, dtype=wp.int32, device=d)
        self.removed_count = wp.zeros(1, dtype=wp.int32, device=d)
        self.max_overlap_ratio = wp.zeros(1, dtype=wp.float32, device=d)
        self.threshold_sq = wp.zeros(1, dtype=wp.float32, device=d)
        self.lists = NeighbourLists(d, cap, int(max_neighbours), int(max_wall_candidates),
                                    rolling_model == "C")
        self._graph = None
        self._launches = None
        self._threshold_walls = None
        self._flag_host = self.rebuild_flag.numpy() if not self.device.is_cuda else None
        self._graph_steps = max(1, int(graph_steps))
        self._use_graph = bool(use_cuda_graph) and self.device.is_cuda
        v0 = float(np.linalg.norm(model.initial.velocities, axis=1).max()) if len(radii) else 0.0
        lo, hi = model.domain
        drop = math.sqrt(2.0 * float(np.linalg.norm(model.gravity)) * float(np.max(hi - lo)))
        self.speed_limit = float(speed_limit) if speed_limit else 10.0 * (v0 + drop) + 10.0
        if not _restoring:
            self._rebuild()

    # ------------------------------------------------------------------ bond settings
    @property
    def bond_damping_ratio(self) -> float:
        """Viscous damping of each parallel-bond spring, fraction of critical (0 = off)."""
        return self._bond_damping_ratio

    @bond_damping_ratio.setter
    def bond_damping_ratio(self, value: float) -> None:
        r = float(value)
        if not (0.0 <= r <= 1.0):
            raise DemcalError(f"must lie in [0, 1], got {value}; 0 switches bond damping off",
                              field="bond_damping_ratio")
        self._bond_damping_ratio = r
        self._graph = None  # a captured CUDA graph holds the old value

    @property
    def bond_local_damping(self) -> float:
        """Cundall local damping coefficient of bonded spheres (0 = off)."""
        return self._bond_local_damping

    @bond_local_damping.setter
    def bond_local_damping(self, value: float) -> None:
        a = float(value)
        if not (0.0 <= a < 1.0):
            raise DemcalError(f"must lie in [0, 1), got {value}; 0 switches local damping off, 0.7 is usual",
                              field="bond_local_damping")
        self._bond_local_damping = a
        self._graph = None

    # ------------------------------------------------------------------ time step checks
    def _rayleigh_step(self, radii) -> float | None:
        if radii is None or len(radii) == 0:
            return None
        m = self.model
        wall_only = {m.material_index[w.material] for w in m.walls} - set(np.unique(m.initial.material).tolist())
        mats = [mat for k, mat in enumerate(m.materials) if k not in wall_only] or m.materials
        return min(rayleigh_time_step(mat, float(np.min(radii))) for mat in mats)

    def _check_dt(self, rayleigh: float | None, what: str) -> None:
        if rayleigh is None:
            return
        if self.dt > self.max_rayleigh_fraction * rayleigh:
            raise DemcalError(
                f"dt = {self.dt:.3g} s is {100 * self.dt / rayleigh:.0f}% of the Rayleigh step of {what} "
                f"({rayleigh:.3g} s), above the {100 * self.max_rayleigh_fraction:.0f}% an explicit Hertz-Mindlin "
                f"integration tolerates; use dt <= {self.max_rayleigh_fraction * rayleigh:.3g} s, or dt=None for "
                f"20% of the Rayleigh step", field="dt")

    # ------------------------------------------------------------------ neighbour lists
    @property
    def n_used(self) -> int:
        return self.state.n_used

    def _skin(self) -> float:
        return self.skin if self.skin is not None else 0.25 * max(self.max_radius, 1e-12)

    def _rebuild(self) -> None:
        st = self.state
        if st.n_used == 0:
            return
        self.lists.rebuild(self.model, st, st.n_used, self._skin(), self.max_radius, self.same_body_contacts,
                           self.wall_offset)
        wp.copy(self.reference_position, st.position)
        self._wall_offset_at_build = self._wall_offsets_host().copy()
        self.rebuild_flag.zero_()
        self._graph = None
        self._launches = None
        self._threshold_walls = None

    def _wall_offsets_host(self) -> np.ndarray:
        return self._wall_base + self._wall_vel * (self._wall_steps[:, None] * np.float32(self.dt))

    def _update_threshold(self, steps_ahead: int) -> None:
        if self._threshold_walls == "static":
            return
        moving = bool(np.any(self._wall_vel != 0.0))
        skin = self._skin()
        wall_move = float(np.max(np.linalg.norm(self._wall_offsets_host() - self._wall_offset_at_build, axis=1)))
        wall_ahead = float(np.max(np.linalg.norm(self._wall_vel, axis=1))) * self.dt * (steps_ahead + 1)
        thr = min(0.5 * skin, skin - wall_move - wall_ahead)
        if self._use_graph:
            thr *= 0.5  # checked once per graph launch: keep a margin for the steps in between
        if thr <= 0.0:
            self._rebuild()
            thr = min(0.5 * skin, skin - wall_ahead)
        self.threshold_sq.fill_(float(thr * thr))
        self._threshold_walls = "moving" if moving else "static"

    # ------------------------------------------------------------------ one step
    def _record_launches(self) -> list:
        """Pack the kernel arguments once; replaying a recorded launch skips Python argument packing."""
        m, st, L = self.model, self.state, self.lists
        n = st.n_used
        p, w = L.pair, L.wall
        lo, hi = m.domain
        rec = dict(device=self.device, record_cmd=True)
        clear = wp.launch(contact.clear_forces, dim=n, inputs=[st.force, st.torque, self.rolling_torque,
                                                               self.wall_force, m.n_walls], **rec)
        forces = wp.launch(contact.contact_forces, dim=n, inputs=[
            st.position, st.velocity, st.angular_velocity, st.radius, st.mass, st.inv_mass, st.inv_inertia, st.material,
            st.active, p["count"], p["j"], L.max_nbr, p["shear"], p["roll"],
            w["count"], w["tri"], L.max_wall, w["shear"], w["roll"], w["flag"],
            m.wall_vertices, m.wall_faces, m.wall_face_wall, m.wall_face_edges, m.wall_edge_start,
            m.wall_edge_faces, m.wall_vertex_start, m.wall_vertex_faces, m.wall_material,
            self.wall_offset, self.wall_velocity,
            m.pair_youngs, m.pair_shear, m.pair_damping, m.pair_damping_tangential, m.pair_friction, m.pair_rolling,
            m.n_materials,
            float(self.dt), _ROLLING[self.rolling_model], self.rolling_damping_ratio, int(self.rolling_reversal_cap),
            int(self.track_energy),
            st.force, st.torque, self.rolling_torque, self.wall_force, self.energy, self.max_overlap_ratio], **rec)
        integ = wp.launch(contact.integrate, dim=n, inputs=[
            st.position, st.velocity, st.angular_velocity, st.force, st.torque, self.rolling_torque,
            st.inv_mass, st.inv_inertia, st.active, self.reference_position, wp.vec3(*m.gravity),
            float(self.dt), wp.vec3(*lo), wp.vec3(*hi), self.threshold_sq, int(self.track_energy),
            self.rebuild_flag, self.removed_count, self.energy, int(st.kinematics64), st.position64, st.velocity64,
            st.angular_velocity64], **rec)
        walls = None
        if m.n_walls:
            walls = wp.launch(contact.advance_walls, dim=m.n_walls, inputs=[
                self.wall_base, self.wall_velocity, self.wall_steps, float(self.dt), self.wall_offset], **rec)
        return [clear, forces, integ, walls]

    def _replay_launches(self) -> list:
        return [None if cmd is None else _ReplayLaunch(cmd) for cmd in self._record_launches()]

    def _substep(self) -> None:
        if self.state.n_used == 0:
            if self.model.n_walls:   # walls keep moving while the model is still empty
                wp.launch(contact.advance_walls, dim=self.model.n_walls, device=self.device, inputs=[
                    self.wall_base, self.wall_velocity, self.wall_steps, float(self.dt), self.wall_offset])
            return
        if self._launches is None:
            self._launches = self._replay_launches()
        clear, forces, integ, walls = self._launches
        clear.launch()
        forces.launch()
        if self.model.bond_capacity > 0 and _bonds is not None:
            _bonds.accumulate_bond_forces(self)   # adds into force/torque arrays
        integ.launch()
        if walls is not None:
            walls.launch()

    def step(self, n_steps: int = 1) -> None:
        """Advance n_steps time steps."""
        t0 = _time.perf_counter()
        remaining = int(n_steps)
        while remaining > 0:
            if self._use_graph and remaining >= self._graph_steps:
                self._update_threshold(self._graph_steps)
                if self._graph is None:
                    # kernels loaded and arguments packed before the capture (no loading inside it)
                    if self._launches is None:
                        self._launches = self._replay_launches()
                    with wp.ScopedCapture(device=self.device) as capture:
                        for _ in range(self._graph_steps):
                            self._substep()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)
                k = self._graph_steps
            else:
                self._update_threshold(1)
                self._substep()
                k = 1
            remaining -= k
            self.step_count += k
            self.time = self.step_count * self.dt
            self._wall_steps += k
            flag = self._flag_host[0] if self._flag_host is not None else self.rebuild_flag.numpy()[0]
            if flag != 0:
                self._rebuild()
            if self.step_count % self.check_every < k:
                self.check_stability()
        self.wall_time_s += _time.perf_counter() - t0

    def check_stability(self) -> None:
        """Stop with a diagnosis when the run went unstable (NaN, runaway speed, huge overlap)."""
        st, n = self.state, self.state.n_used
        act = st.active.numpy()[:n] != 0
        vel = st.velocity.numpy()[:n][act]
        pos = st.position.numpy()[:n][act]
        worst = float(self.max_overlap_ratio.numpy()[0])
        self.max_overlap_ratio.zero_()
        if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(pos))):
            raise DemcalError(f"the run became unstable at t = {self.time:.6g} s (step {self.step_count}): "
                              "NaN in positions or velocities; reduce dt (rayleigh_fraction) or check that "
                              "spheres were not inserted overlapping", field="dt")
        vmax = float(np.sqrt((vel.astype(np.float64) ** 2).sum(axis=1).max())) if len(vel) else 0.0
        if vmax > self.speed_limit:
            raise DemcalError(f"the run became unstable at t = {self.time:.6g} s: a sphere reached {vmax:.3g} m/s, "
                              f"above the plausible {self.speed_limit:.3g} m/s (energy blow-up); reduce dt or "
                              "raise Simulation(speed_limit=...) if such speeds are real", field="dt")
        if worst > 0.5:
            raise DemcalError(f"the run became unstable at t = {self.time:.6g} s: an overlap reached "
                              f"{100 * worst:.0f}% of a radius; reduce dt, lower the impact speed or raise the "
                              "shear modulus", field="dt")

    def run(self, duration: float, progress: Callable[[ProgressInfo], None] | None = None,
            stop_when: Callable[["Simulation"], bool] | None = None, check_every: int | None = None) -> None:
        """Run for ``duration`` seconds of simulated time (or until ``stop_when(sim)`` is true)."""
        if duration < 0:
            raise DemcalError(f"must be >= 0, got {duration}", field="duration")
        # whole steps covering the duration (a duration shorter than one step still takes one)
        n_total = int(math.ceil(duration / self.dt - 1e-6)) if duration > 0 else 0
        chunk = int(check_every) if check_every else max(1, min(2000, n_total // 100 or 1))
        end_time = self.time + n_total * self.dt
        t_start, done = _time.perf_counter(), 0
        while done < n_total:
            k = min(chunk, n_total - done)
            self.step(k)
            done += k
            elapsed = max(_time.perf_counter() - t_start, 1e-9)
            if progress is not None:
                sps = done / elapsed
                progress(ProgressInfo(self.time, end_time, self.step_count, sps, sps * self.n_active,
                                      (n_total - done) / sps, self.n_active))
            if stop_when is not None and stop_when(self):
                break

    # ------------------------------------------------------------------ insertion
    def insert_spheres(self, positions, radii, material, velocities=None, angular_velocities=None, body_ids=None,
                       bonds=None, bond_params: BondParameters | None = None) -> np.ndarray:
        """Put spheres (and bonds between them, local indices) into free reserved slots."""
        m, st = self.model, self.state
        blk = sphere_block(m.material_index, m.materials, positions, radii, material, velocities,
                           angular_velocities, body_ids)
        n = len(blk.radii)
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        if st.n_used + n > m.capacity:
            raise DemcalError(f"no free sphere slots: {st.n_used} used + {n} new > capacity {m.capacity}; call "
                              "ModelBuilder.reserve(capacity) with the total number of spheres", field="capacity")
        ray = self._rayleigh_step(blk.radii)
        self._check_dt(ray, "the inserted spheres")
        idx = st.write_spheres(m, st.n_used, blk)
        self.max_radius = max(self.max_radius, float(blk.radii.max()))
        if bonds is not None and len(np.asarray(bonds)):
            if bond_params is None:
                raise DemcalError("bonds were given without bond_params", field="bond_params")
            pairs = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
            if pairs.min() < 0 or pairs.max() >= n:
                raise DemcalError("bond indices must be local indices into the inserted block", field="bonds")
            if st.n_bonds_used + len(pairs) > m.bond_capacity:
                raise DemcalError(f"no free bond slots ({st.n_bonds_used} used + {len(pairs)} new > "
                                  f"{m.bond_capacity}); call ModelBuilder.reserve_bonds(capacity)",
                                  field="bond_capacity")
            st.write_bonds(st.n_bonds_used, (pairs + idx[0]).astype(np.int32),
                           np.tile(bond_param_row(bond_params), (len(pairs), 1)))
        v = float(np.linalg.norm(blk.velocities, axis=1).max())
        self.speed_limit = max(self.speed_limit, 10.0 * v + 10.0)
        self._rebuild()
        return idx

    # ------------------------------------------------------------------ walls
    def set_wall_velocity(self, name: str, velocity) -> None:
        """Rigid prescribed translation of a wall at ``velocity`` (m/s) from now on."""
        w = self.model.wall_index(name)
        vel = np.asarray(velocity, dtype=np.float64).reshape(3)
        self._wall_base[w] = self._wall_offsets_host()[w]
        self._wall_vel[w] = vel
        self._wall_steps[w] = 0
        for arr, val in ((self.wall_base, self._wall_base), (self.wall_velocity, self._wall_vel)):
            arr.assign(val.astype(np.float32))
        self.wall_steps.assign(self._wall_steps.astype(np.int32))
        self.wall_offset.assign(self._wall_base.astype(np.float32))
        v = float(np.linalg.norm(vel))
        self.speed_limit = max(self.speed_limit, 10.0 * v + 10.0)
        self._threshold_walls = None

    def wall_offset_of(self, name: str) -> np.ndarray:
        return self._wall_offsets_host()[self.model.wall_index(name)].copy()

    def wall_vertices(self, name: str) -> np.ndarray:
        """Current vertices of a wall (rest vertices + its translation)."""
        w = self.model.wall_index(name)
        return self.model.walls[w].vertices + self._wall_offsets_host()[w]

    def wall_force_on(self, name: str) -> np.ndarray:
        """Force (N) the spheres exerted on a wall during the last step."""
        return self.wall_force.numpy()[self.model.wall_index(name)].astype(np.float64)

    # ------------------------------------------------------------------ read-out
    def _active(self) -> np.ndarray:
        return self.state.active.numpy()[: self.state.n_used] != 0

    def _get(self, arr) -> np.ndarray:
        return arr.numpy()[: self.state.n_used][self._active()].astype(np.float64)

    @property
    def n_active(self) -> int:
        return int(self._active().sum())

    def active_indices(self) -> np.ndarray:
        return np.nonzero(self._active())[0]

    def positions(self) -> np.ndarray:
        return self._get(self.state.position)

    def velocities(self) -> np.ndarray:
        return self._get(self.state.velocity)

    def angular_velocities(self) -> np.ndarray:
        return self._get(self.state.angular_velocity)

    def radii(self) -> np.ndarray:
        return self._get(self.state.radius)

    def masses(self) -> np.ndarray:
        return self._get(self.state.mass)

    def body_ids(self) -> np.ndarray:
        return self.state.body.numpy()[: self.state.n_used][self._active()].copy()

    def material_ids(self) -> np.ndarray:
        return self.state.material.numpy()[: self.state.n_used][self._active()].copy()

    def forces(self) -> np.ndarray:
        """Contact (+bond) force on each active sphere during the last step, N."""
        return self._get(self.state.force)

    def max_speed(self) -> float:
        v = self.velocities()
        return float(np.sqrt((v ** 2).sum(axis=1).max())) if len(v) else 0.0

    def kinetic_energy(self) -> float:
        e = self.energies()
        return e["kinetic"] + e["rotational"]

    def bond_count(self) -> int:
        n = self.state.n_bonds_used
        return int(self.state.bond_active.numpy()[:n].sum()) if n else 0

    def broken_bond_count(self) -> int:
        return self.state.n_bonds_used - self.bond_count()

    def energies(self) -> dict:
        """Energy bookkeeping at the time of the last force evaluation (J).

        Velocities are taken back half a step (leapfrog) so kinetic and potential energies refer
        to the same instant. elastic/dissipated_* need ``track_energy=True`` (else 0); bond_elastic
        is the energy stored in intact parallel bonds.
        """
        st, n, act = self.state, self.state.n_used, self._active()
        dt, g = self.dt, np.asarray(self.model.gravity, dtype=np.float64)
        f = st.force.numpy()[:n][act].astype(np.float64)
        tq = st.torque.numpy()[:n][act].astype(np.float64)
        m = st.mass.numpy()[:n][act].astype(np.float64)
        inv_m = st.inv_mass.numpy()[:n][act].astype(np.float64)
        inv_i = st.inv_inertia.numpy()[:n][act].astype(np.float64)
        v = self._get(st.velocity)
        w = self._get(st.angular_velocity)
        x = self._get(st.position)
        x_n = x - dt * v
        # kinematic spheres (inverse mass / inertia 0) keep their set velocity: no half-step correction
        free = (inv_m > 0.0)[:, None]
        v_n = v - free * 0.5 * dt * (f * inv_m[:, None] + g)
        w_n = w - 0.5 * dt * tq * inv_i[:, None]
        # moment of inertia of each sphere; a rotation-kinematic one (1/I = 0) counts with its
        # solid-sphere value I = 2/5 m r^2, so its (constant) spin energy is finite
        r = self._get(st.radius)
        inertia = np.where(inv_i > 0.0, 1.0 / np.where(inv_i > 0.0, inv_i, 1.0), 0.4 * m * r * r)
        out = {"kinetic": float(0.5 * (m * (v_n ** 2).sum(axis=1)).sum()),
               "rotational": float(0.5 * (inertia * (w_n ** 2).sum(axis=1)).sum()),
               "gravitational": float(-(m * (x_n @ g)).sum())}
        if self.track_energy:
            e = self.energy.numpy().reshape(-1, 4)[:n]
            out["elastic"] = float(e[act, 0].sum())
            out["dissipated_normal_damping"] = float(e[:, 1].sum())
            out["dissipated_tangential"] = float(e[:, 2].sum())
            out["dissipated_rolling"] = float(e[:, 3].sum())
        else:
            out.update(elastic=0.0, dissipated_normal_damping=0.0, dissipated_tangential=0.0,
                       dissipated_rolling=0.0)
        # elastic energy of the intact parallel bonds (demcal.dem.bonds), 0 without bonds
        out["bond_elastic"] = (float(_bonds.bond_elastic_energy(self))
                               if _bonds is not None and hasattr(_bonds, "bond_elastic_energy")
                               and self.state.n_bonds_used else 0.0)
        out["mechanical"] = (out["kinetic"] + out["rotational"] + out["gravitational"] + out["elastic"]
                             + out["bond_elastic"])
        out["total"] = (out["mechanical"] + out["dissipated_normal_damping"] + out["dissipated_tangential"]
                        + out["dissipated_rolling"])
        return out

    def contact_count(self) -> int:
        """Number of sphere-sphere pairs currently overlapping."""
        st, L = self.state, self.lists
        n = st.n_used
        cnt = L.pair["count"].numpy()[:n]
        js = L.pair["j"].numpy().reshape(-1, L.max_nbr)[:n]
        pos = st.position.numpy()[:n].astype(np.float64)
        rad = st.radius.numpy()[:n].astype(np.float64)
        mask = np.arange(L.max_nbr)[None, :] < cnt[:, None]
        ii = np.repeat(np.arange(n)[:, None], L.max_nbr, axis=1)[mask]
        jj = js[mask]
        d = np.linalg.norm(pos[ii] - pos[jj], axis=1)
        return int((d < rad[ii] + rad[jj]).sum())

    # ------------------------------------------------------------------ output
    def write_vtu(self, directory, index: int) -> list[str]:
        from demcal.dem.output import write_vtu
        return write_vtu(self, directory, index)

    def save_checkpoint(self, path) -> None:
        from demcal.dem.output import save_checkpoint
        save_checkpoint(self, path)

    @classmethod
    def load_checkpoint(cls, path, device: str | None = None) -> "Simulation":
        from demcal.dem.output import load_checkpoint
        return load_checkpoint(path, device)
