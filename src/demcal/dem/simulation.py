"""Simulation: steps a Model's State with Warp kernels (CPU by default, CUDA graphs when present).

One step = one contact kernel (sphere-sphere and sphere-wall Hertz-Mindlin with friction and
rolling friction; bonded models also adopt float32 values written from outside into their float64
kinematics there), the parallel-bond kernel, one integration kernel (with the bond forces
gathered per sphere and Cundall's local damping, where on), the wall translation; the scatter
form of the forces (the CPU default) adds a clearing pass first. The kernels are specialised for
the simulation's settings at compile time (``demcal.dem.contact``).

The Verlet lists are rebuilt when the integrator flags a displacement larger than the skin
allows. The host checks that flag after every step, or, in batched mode (the CUDA default: one
CUDA graph per batch), after every batch of K steps: K is chosen from the measured largest speed
so that no sphere can move past the skin's safe share inside a batch, the threshold keeps room
for the batch, and the integrator records the largest displacement and speed, so a batch that
overran the skin anyway (contacts possibly missed) is reported as an error, never passed over.
"""

from __future__ import annotations

import contextlib

import math
import time as _time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from demcal.dem import bonds as _bonds
from demcal.dem import contact
from demcal.dem.materials import BondParameters, rayleigh_time_step
from demcal.dem.launch import ReplayLaunch
from demcal.dem.neighbours import NeighbourLists
from demcal.dem.state import Model, bond_param_row, sphere_block
from demcal.errors import DemcalError


FORCE_MODES = ("scatter", "gather")
# measured skin: factor of the largest radius in [0.25, 1.0] in steps of 1.25, widened while rebuilds come
# more often than every 10 steps on average, narrowed while rarer than every 40 (repose-quick: 0.25 r
# rebuilt every ~6.5 steps and cost 0.62 ms a step, 0.6 r every ~14 steps and 0.51 ms; a settling bed
# rebuilt every few hundred steps keeps 0.25 r, the cheapest per step)
SKIN_FACTOR_MIN = 0.25
SKIN_STEP = 1.25
SKIN_STEPS_MAX = 6   # 0.25 x 1.25^6 = 0.95
SKIN_INTERVAL_LOW = 10.0
SKIN_INTERVAL_HIGH = 40.0
# displacement a batch of K steps may use up: this share of the skin (the rest is the threshold)
BATCH_SKIN_SHARE = 0.25
# bound on any sphere's speed inside a batch: this factor times the largest speed measured (a struck
# sphere, or one pushed by a moving wall, may move faster than anything did before), plus g K dt
BATCH_SPEED_FACTOR = 2.0


@dataclass(frozen=True)
class BatchRecord:
    """The last batch of steps between two host checks (``Simulation.last_batch``)."""

    steps: int
    max_displacement: float   # m, largest displacement of a sphere since the last neighbour build (batched mode)
    max_speed: float          # m/s, largest speed in the batch (batched mode)
    skin: float               # m; a list stays valid while 2 x displacement <= skin (pairs)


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


def _bond_state_from_vectors(arrays) -> dict:
    """A checkpoint of version 1 or 2 (bond normal force and twist moment as vectors) in this version's bond
    state: the normal of each bond from the saved centres, the signed magnitudes along it (what the bond
    kernel of those versions took from the vectors at its next update)."""
    from demcal.dem.state import bond_normals

    out = dict(arrays)
    pos = arrays["state_position64"] if len(arrays["state_position64"]) == len(arrays["state_position"]) \
        else arrays["state_position"]
    n = bond_normals(np.asarray(pos), np.asarray(arrays["state_bond_pairs"], dtype=np.int64))
    out["state_bond_normal"] = n
    for vec, scalar in (("bond_normal_force", "bond_normal_force_s"), ("bond_twist_moment", "bond_twist_moment_s")):
        u = np.asarray(arrays[f"state_{vec}"], dtype=np.float32)
        m = np.linalg.norm(u, axis=1)
        out[f"state_{scalar}"] = np.where(np.sum(u * n, axis=1) < 0.0, -m, m).astype(np.float32)
    return out


@contextlib.contextmanager
def _progress_bar(start_time: float, end_time: float, console=None):
    """A rich progress bar over simulated time for ``Simulation.run(progress=True)``; yields the
    ProgressInfo hook, or None (no bar, no output) when the console is not a terminal."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    console = console or Console(stderr=True)
    if not console.is_terminal:
        yield None
        return
    columns = (TextColumn("t = {task.completed:.4g} / {task.total:.4g} s simulated"), BarColumn(),
               TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("run", total=max(end_time - start_time, 1e-12), rate="")

        def hook(p: ProgressInfo) -> None:
            bar.update(task, completed=p.simulated_time - start_time,
                       rate=f"{p.steps_per_second:,.0f} steps/s, {p.n_active} spheres")

        yield hook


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
        skin: Verlet skin in m; default (None) a measured skin: 0.25 of the largest radius, widened
            up to ~1 radius while the lists must be rebuilt more often than every 10 steps.
        bond_damping_ratio: viscous damping of each parallel-bond spring, fraction of critical (0 = off,
            the default; see ``demcal.dem.bonds``).
        bond_local_damping: Cundall local damping coefficient of bonded spheres in [0, 1) (0 = off).
        force_mode: "scatter" (half lists, reactions added to the partner: the CPU default, the
            cheapest on one core) or "gather" (full lists, each sphere sums its own force: no float
            atomics, bitwise repeatable on a GPU: the CUDA default).
        batched: advance batches of up to ``graph_steps`` steps between host checks (the CUDA
            default, one CUDA graph per batch length) instead of checking after every step (the
            CPU default). The batch length is chosen from the measured speed.
        graph_steps: the longest batch (rounded down to a power of two).
        fixed_batch: always use batches of ``graph_steps`` steps, whatever the speed (for tests of
            the overrun detection; a batch that overruns the skin raises).
        use_cuda_graph: on CUDA, capture each batch as a graph (else launch its kernels one by one).
        cell_order: launch the per-sphere kernels in the cell order of the last neighbour build
            (neighbouring threads on neighbouring spheres; the CUDA default).
        per_slot_lists: store list slot k of all spheres together (the default: coalesced reads on a
            GPU, and on the CPU ~10-30 % faster at 50k-200k spheres than each sphere's slots together,
            since slot k of consecutive spheres fills whole cache lines).
        track_wall_forces: sum the force on each wall every step (``wall_force_on``; off by default).
        block_dim: CUDA threads per block (default: 256, fewer for small systems so every SM works).
    """

    def __init__(self, model: Model, dt: float | None = None, rayleigh_fraction: float = 0.2, seed: int = 0, *,
                 rolling_model: str = "A", rolling_damping_ratio: float = 0.3, rolling_reversal_cap: bool = True,
                 same_body_contacts: bool = False,
                 track_energy: bool = False, max_rayleigh_fraction: float = 0.5, skin: float | None = None,
                 reference_radius: float | None = None, check_every: int = 200, speed_limit: float | None = None,
                 use_cuda_graph: bool = True, graph_steps: int = 32, max_neighbours: int = 16,
                 max_wall_candidates: int = 8, bond_damping_ratio: float = 0.0, bond_local_damping: float = 0.0,
                 force_mode: str | None = None, batched: bool | None = None, fixed_batch: bool = False,
                 cell_order: bool | None = None, per_slot_lists: bool | None = None,
                 track_wall_forces: bool = False, block_dim: int | None = None, _restoring: bool = False):
        if rolling_model not in contact.ROLLING_MODELS:
            raise DemcalError(f"unknown rolling model {rolling_model!r}; use 'A', 'cdt', 'C' or 'none'",
                              field="rolling_model")
        if not 0.0 < rayleigh_fraction <= 1.0:
            raise DemcalError(f"must lie in (0, 1], got {rayleigh_fraction}; EDEM's default is 0.2",
                              field="rayleigh_fraction")
        cuda = wp.get_device(model.device).is_cuda
        force_mode = force_mode or ("gather" if cuda else "scatter")
        if force_mode not in FORCE_MODES:
            raise DemcalError(f"unknown force mode {force_mode!r}; use 'scatter' or 'gather'", field="force_mode")
        if int(graph_steps) < 1:
            raise DemcalError(f"must be >= 1, got {graph_steps}", field="graph_steps")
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
        self.force_mode = force_mode
        self.batched = bool(cuda if batched is None else batched)
        self.graph_steps = 1 << (int(graph_steps).bit_length() - 1)   # a power of two
        self.fixed_batch = bool(fixed_batch)
        self.use_cuda_graph = bool(use_cuda_graph)
        self.cell_order = bool(cuda if cell_order is None else cell_order)
        self.per_slot_lists = True if per_slot_lists is None else bool(per_slot_lists)
        self.track_wall_forces = bool(track_wall_forces)
        self.block_dim = int(block_dim) if block_dim else None
        self._launch_cache: dict = {}
        self._graphs: dict = {}
        self._bond_damping_ratio = 0.0
        self._bond_local_damping = 0.0
        self.bond_damping_ratio = bond_damping_ratio
        self.bond_local_damping = bond_local_damping
        self.time = 0.0
        self.step_count = 0
        self.wall_time_s = 0.0
        self.vtu_series: dict[str, list[tuple[float, str]]] = {}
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
        # measured skin (skin=None): its factor of the largest radius, adapted to the rebuild interval
        self.skin_factor = SKIN_FACTOR_MIN
        self._built_skin = None
        self._last_build_step = 0
        self._interval_average = None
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
        # recorded by the integrator: the largest squared displacement from the reference positions (since
        # the last build) and the largest squared speed (since the last host check)
        self.max_displacement_sq = wp.zeros(1, dtype=wp.float32, device=d)
        self.max_speed_sq = wp.zeros(1, dtype=wp.float32, device=d)
        # per-bond results and each sphere's bond list (gather)
        gather_bonds = self.force_mode == "gather" and model.bond_capacity > 0
        bcap = max(model.bond_capacity, 1) if gather_bonds else 1
        self.bond_force, self.bond_torque_i, self.bond_torque_j = (wp.zeros(bcap, dtype=wp.vec3, device=d)
                                                                   for _ in range(3))
        self.bond_start = wp.zeros(cap + 1 if gather_bonds else 1, dtype=wp.int32, device=d)
        self.bond_entries = wp.zeros(max(2 * model.bond_capacity, 1) if gather_bonds else 1, dtype=wp.int32,
                                     device=d)
        self.lists = NeighbourLists(d, cap, int(max_neighbours), int(max_wall_candidates), rolling_model == "C",
                                    full=self.force_mode == "gather", per_slot=self.per_slot_lists,
                                    ordered=self.cell_order)
        # host views of the flag and the motion record (zero-copy on the CPU, pinned copies on CUDA)
        monitored = (self.rebuild_flag, self.max_displacement_sq, self.max_speed_sq)
        if self.device.is_cuda:
            self._monitor_host = [wp.zeros(1, dtype=a.dtype, device="cpu", pinned=True) for a in monitored]
        else:
            self._monitor_host = list(monitored)
        self._monitor_views = [a.numpy() for a in self._monitor_host]
        self._threshold_key = None
        self._speed = 0.0
        self._speed_known = False
        self.batches = 0
        self.last_batch: BatchRecord | None = None
        self.batch_hook: Callable[[BatchRecord], None] | None = None   # called after every batch (diagnostics)
        v0 = float(np.linalg.norm(model.initial.velocities, axis=1).max()) if len(radii) else 0.0
        lo, hi = model.domain
        drop = math.sqrt(2.0 * float(np.linalg.norm(model.gravity)) * float(np.max(hi - lo)))
        self.speed_limit = float(speed_limit) if speed_limit else 10.0 * (v0 + drop) + 10.0
        if gather_bonds and self.state.n_bonds_used:
            self._update_bond_lists()
        if not _restoring:
            self._rebuild()

    # ------------------------------------------------------------------ settings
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
        self._invalidate_launches()  # the kernels hold the old value (and its specialisation)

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
        self._invalidate_launches()

    def _invalidate_launches(self) -> None:
        """Forget the recorded launches and captured graphs (sizes, buffers or settings changed)."""
        self._launch_cache = {}
        self._graphs = {}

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
        """The skin the current lists were built with."""
        return self._built_skin if self._built_skin is not None else self._next_skin()

    def _next_skin(self) -> float:
        """The skin of the next build: the one given, or the measured one (``skin_factor`` x r_max)."""
        return self.skin if self.skin is not None else self.skin_factor * max(self.max_radius, 1e-12)

    def _measure_skin(self) -> None:
        """A rebuild flagged by the motion: adapt the skin factor to the rebuild interval (steps since the
        last build, averaged over the last few): frequent rebuilds (fast flow) widen the skin, rare ones
        narrow it again; the factor moves in steps of 1.25 within [0.25, 1.0] of the largest radius.
        Deterministic: it depends on step counts only."""
        if self.skin is not None:
            return
        interval = self.step_count - self._last_build_step
        self._interval_average = (interval if self._interval_average is None
                                  else 0.75 * self._interval_average + 0.25 * interval)
        k = int(round(math.log(self.skin_factor / SKIN_FACTOR_MIN) / math.log(SKIN_STEP)))
        if self._interval_average < SKIN_INTERVAL_LOW:
            k += 1
        elif self._interval_average > SKIN_INTERVAL_HIGH:
            k -= 1
        k = max(0, min(k, SKIN_STEPS_MAX))
        self.skin_factor = SKIN_FACTOR_MIN * SKIN_STEP ** k

    def _rebuild(self) -> None:
        st = self.state
        if st.n_used == 0:
            return
        sizes = (self.lists.max_nbr, self.lists.max_wall)
        skin = self._next_skin()
        self.lists.rebuild(self.model, st, st.n_used, skin, self.max_radius, self.same_body_contacts,
                           self.wall_offset)
        self._built_skin = skin
        self._last_build_step = self.step_count
        wp.copy(self.reference_position, st.position)
        self._wall_offset_at_build = self._wall_offsets_host().copy()
        self.rebuild_flag.zero_()
        self.max_displacement_sq.zero_()
        self._threshold_key = None
        if sizes != (self.lists.max_nbr, self.lists.max_wall):
            self._invalidate_launches()   # the lists grew: new buffers

    def _wall_offsets_host(self) -> np.ndarray:
        return self._wall_base + self._wall_vel * (self._wall_steps[:, None] * np.float32(self.dt))

    def _batch_allowance(self, k: int) -> float:
        """How far a sphere may move in k steps: (factor x the largest measured speed, or a moving
        wall's) k dt + g (k dt)^2 / 2."""
        v = BATCH_SPEED_FACTOR * max(self._speed, float(np.max(np.linalg.norm(self._wall_vel, axis=1))))
        t = k * self.dt
        return v * t + 0.5 * float(np.linalg.norm(self.model.gravity)) * t * t

    def _batch_length(self, remaining: int) -> int:
        """Steps in the next batch: 1 without batching; else the longest power of two (<= graph_steps,
        <= remaining) whose motion fits the batch's share of the skin."""
        if not self.batched:
            return 1
        k = self.graph_steps
        if not self.fixed_batch:
            if not self._speed_known:
                k = 1  # measure the speed first
            else:
                budget = BATCH_SKIN_SHARE * self._skin()
                while k > 1 and self._batch_allowance(k) > budget:
                    k //= 2
        while k > max(remaining, 1):
            k //= 2
        return max(k, 1)

    def _update_threshold(self, k: int) -> None:
        """Rebuild threshold for the next k steps: a sphere flags a rebuild past it, and the list is
        still valid after k more steps of motion (pairs: 2 x displacement <= skin; walls:
        displacement + wall motion <= skin)."""
        moving = bool(np.any(self._wall_vel != 0.0))
        # static walls and a check after every step: the threshold is the same for any k
        key = (k, self._speed) if self.batched else "checked every step"
        if not moving and self._threshold_key == key:
            return
        skin = self._skin()
        wall_move = float(np.max(np.linalg.norm(self._wall_offsets_host() - self._wall_offset_at_build, axis=1)))
        wall_ahead = float(np.max(np.linalg.norm(self._wall_vel, axis=1))) * self.dt * (k + 1)
        allowance = self._batch_allowance(k) if self.batched else 0.0
        thr = min(0.5 * skin, skin - wall_move - wall_ahead) - allowance
        if thr <= 0.0:
            self._rebuild()
            thr = min(0.5 * skin, skin - wall_ahead) - allowance
        self.threshold_sq.fill_(float(max(thr, 0.0) ** 2))
        self._threshold_key = key

    # ------------------------------------------------------------------ one step
    def _kernel_config(self) -> dict:
        m, gather = self.model, self.force_mode == "gather"
        return dict(rolling=contact.ROLLING_MODELS[self.rolling_model], track_energy=self.track_energy,
                    gather=gather, kinematics64=bool(self.state.kinematics64), wall_totals=self.track_wall_forces,
                    rolling_cap=self.rolling_reversal_cap, ordered=self.cell_order,
                    bonds=m.bond_capacity > 0 and self.state.n_bonds_used > 0)

    def _launch_dims(self, n: int) -> dict:
        """Launch options: on CUDA a block size that spreads a small system over every SM."""
        rec = dict(device=self.device, record_cmd=True)
        if self.device.is_cuda:
            bd = self.block_dim
            if bd is None:
                per_sm = max(1, n // (2 * max(self.device.sm_count, 1)))
                bd = max(32, min(256, 1 << max(per_sm - 1, 1).bit_length()))
            rec["block_dim"] = int(bd)
        return rec

    def _record_launches(self, cur: int) -> list:
        """The kernels of one step with their arguments packed (list buffer ``cur``)."""
        m, st, L = self.model, self.state, self.lists
        cfg = self._kernel_config()
        n = st.n_used
        p, w, order = L.pairs[cur], L.walls[cur], L.orders[cur]
        lo, hi = m.domain
        rec = self._launch_dims(n)
        out = []
        if not cfg["gather"]:
            out.append(wp.launch(contact.clear_forces, dim=n, inputs=[
                st.force, st.torque, self.rolling_torque, self.wall_force,
                m.n_walls if self.track_wall_forces else 0], **rec))
        elif self.track_wall_forces:
            out.append(wp.launch(contact.clear_forces, dim=1, inputs=[
                st.force, st.torque, self.rolling_torque, self.wall_force, m.n_walls], **rec))
        kernel = contact.contact_kernel(cfg["rolling"], cfg["track_energy"], cfg["gather"], cfg["kinematics64"],
                                        cfg["wall_totals"], cfg["rolling_cap"], cfg["ordered"])
        prs, pss = L.strides(L.max_nbr)
        wrs, wss = L.strides(L.max_wall)
        out.append(wp.launch(kernel, dim=n, inputs=[
            order, st.position, st.velocity, st.angular_velocity, m.radius, m.mass, m.inv_mass, m.inv_inertia,
            m.material, st.active, st.position64, st.velocity64, st.angular_velocity64,
            p["count"], p["j"], prs, pss, p["shear"], p["roll"],
            w["count"], w["tri"], wrs, wss, w["shear"], w["roll"], w["flag"], w["closest"],
            m.wall_vertices, m.wall_faces, m.wall_barycentric, m.wall_face_wall, m.wall_face_edges, m.wall_edge_start,
            m.wall_edge_faces, m.wall_vertex_start, m.wall_vertex_faces, m.wall_coplanar_start,
            m.wall_coplanar_faces, m.wall_material, self.wall_offset, self.wall_velocity,
            m.pair_parameters, m.n_materials, float(self.dt), self.rolling_damping_ratio,
            st.force, st.torque, self.rolling_torque, self.wall_force, self.energy, self.max_overlap_ratio], **rec))
        gather_bonds = cfg["bonds"] and cfg["gather"]
        if cfg["bonds"]:
            bk, bdim, binputs = _bonds.bond_launch(self, gather_bonds,
                                                   (self.bond_force, self.bond_torque_i, self.bond_torque_j))
            out.append(wp.launch(bk, dim=bdim, inputs=binputs, **self._launch_dims(bdim)))
        ik = contact.integrate_kernel(cfg["rolling"] == contact.ROLLING_TYPE_A, cfg["track_energy"],
                                      cfg["kinematics64"], self.bond_local_damping > 0.0, gather_bonds, self.batched)
        out.append(wp.launch(ik, dim=n, inputs=[
            st.position, st.velocity, st.angular_velocity, st.force, st.torque, self.rolling_torque, m.mass,
            m.inv_mass, m.inv_inertia, m.body, st.active, self.reference_position, wp.vec3(*m.gravity),
            float(self.dt), wp.vec3(*lo), wp.vec3(*hi), self.threshold_sq, self.rebuild_flag, self.removed_count,
            self.energy, self.max_displacement_sq, self.max_speed_sq, st.position64, st.velocity64, st.angular_velocity64, self.bond_start,
            self.bond_entries, self.bond_force, self.bond_torque_i, self.bond_torque_j,
            self.bond_local_damping], **rec))
        if m.n_walls:
            out.append(wp.launch(contact.advance_walls, dim=m.n_walls, inputs=[
                self.wall_base, self.wall_velocity, self.wall_steps, float(self.dt), self.wall_offset], **rec))
        return out

    def _launches(self) -> list:
        """The step's launches for the current list buffer (recorded once per buffer)."""
        cur = self.lists.cur
        out = self._launch_cache.get(cur)
        if out is None:
            out = self._launch_cache[cur] = [ReplayLaunch(cmd) for cmd in self._record_launches(cur)]
        return out

    def _substep(self) -> None:
        if self.state.n_used == 0:
            if self.model.n_walls:   # walls keep moving while the model is still empty
                wp.launch(contact.advance_walls, dim=self.model.n_walls, device=self.device, inputs=[
                    self.wall_base, self.wall_velocity, self.wall_steps, float(self.dt), self.wall_offset])
            return
        for cmd in self._launches():
            cmd.launch()

    def _advance(self, k: int) -> None:
        """k steps without host checks: a CUDA graph (captured once per batch length and list buffer)
        or the kernels launched k times."""
        if self.device.is_cuda and self.use_cuda_graph and self.state.n_used > 0:
            key = (k, self.lists.cur)
            graph = self._graphs.get(key)
            if graph is None:
                self._launches()   # kernels loaded and arguments packed before the capture
                with wp.ScopedCapture(device=self.device) as capture:
                    for _ in range(k):
                        self._substep()
                graph = self._graphs[key] = capture.graph
            wp.capture_launch(graph)
            return
        for _ in range(k):
            self._substep()

    def _read_monitor(self) -> tuple[int, float, float]:
        """(rebuild flag, largest displacement since the build, largest speed since the last check)."""
        if self.device.is_cuda:   # through pinned host buffers: one synchronisation per batch
            for host, dev in zip(self._monitor_host, (self.rebuild_flag, self.max_displacement_sq, self.max_speed_sq)):
                wp.copy(host, dev)
            wp.synchronize_device(self.device)
        flag, disp, speed = (v[0] for v in self._monitor_views)
        return int(flag), math.sqrt(max(float(disp), 0.0)), math.sqrt(max(float(speed), 0.0))

    def _check_overrun(self, k: int, displacement: float) -> None:
        """A batch must not carry a sphere past the skin's safe share: else contacts may have been missed."""
        skin = self._skin()
        wall_move = float(np.max(np.linalg.norm(self._wall_offsets_host() - self._wall_offset_at_build, axis=1)))
        limit = min(0.5 * skin, skin - wall_move)
        if displacement > limit:
            raise DemcalError(
                f"at t = {self.time:.6g} s a sphere moved {displacement * 1e3:.3g} mm from its position at the last "
                f"neighbour build within a batch of {k} steps, more than the skin allows ({limit * 1e3:.3g} mm): "
                "contacts may have been missed; lower graph_steps (or fixed_batch=False) or raise the skin",
                field="graph_steps")

    def _steps_checked(self, m: int) -> int:
        """Up to m steps, the rebuild flag read after each (zero-copy on the CPU): the number done."""
        launches = self._launches()
        flag = self._monitor_views[0]
        done = 0
        while done < m:
            for cmd in launches:
                cmd.launch()
            done += 1
            if flag[0] != 0:
                break
        return done

    def _steps_per_check_run(self, remaining: int) -> int:
        """Steps the per-step mode runs under one threshold: up to the next stability check, and few
        enough that a moving wall uses at most an eighth of the skin meanwhile."""
        m = min(remaining, self.check_every - self.step_count % self.check_every)
        v_wall = float(np.max(np.linalg.norm(self._wall_vel, axis=1)))
        if v_wall > 0.0:
            m = min(m, max(1, int(0.125 * self._skin() / (v_wall * self.dt))))
        return max(m, 1)

    def step(self, n_steps: int = 1) -> None:
        """Advance n_steps time steps."""
        t0 = _time.perf_counter()
        remaining = int(n_steps)
        while remaining > 0:
            flag = 0
            if self.state.n_used == 0:
                k = 1
                self._substep()
            elif self.batched:
                k = self._batch_length(remaining)
                self._update_threshold(k)
                self._advance(k)
            elif self.device.is_cpu:
                m = self._steps_per_check_run(remaining)
                self._update_threshold(m)
                k = self._steps_checked(m)
            else:
                k = 1
                self._update_threshold(k)
                self._advance(k)
            remaining -= k
            self.step_count += k
            self.time = self.step_count * self.dt
            self._wall_steps += k
            self.batches += 1
            if self.state.n_used:
                flag, displacement, speed = self._read_monitor()
                self.last_batch = BatchRecord(k, displacement, speed, self._skin())
                if self.batch_hook is not None:
                    self.batch_hook(self.last_batch)
                if self.batched:
                    self._check_overrun(k, displacement)
                    self._speed, self._speed_known = speed, True
                    self.max_speed_sq.zero_()
            if flag != 0:
                self._measure_skin()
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

    def run(self, duration: float, progress: Callable[[ProgressInfo], None] | bool | None = None,
            stop_when: Callable[["Simulation"], bool] | None = None, check_every: int | None = None) -> None:
        """Run for ``duration`` seconds of simulated time (or until ``stop_when(sim)`` is true).

        ``progress=True`` shows a rich progress bar on stderr (simulated time, steps/s, ETA) when
        stderr is a terminal, and nothing otherwise (logs, pipes, CI); a callable receives a
        :class:`ProgressInfo` after every chunk of steps instead."""
        if duration < 0:
            raise DemcalError(f"must be >= 0, got {duration}", field="duration")
        if progress is True:
            with _progress_bar(self.time, self.time + duration) as hook:
                return self.run(duration, hook, stop_when, check_every)
        if progress is False:
            progress = None
        # whole steps covering the duration (a duration shorter than one step still takes one)
        n_total = int(math.ceil(duration / self.dt - 1e-6)) if duration > 0 else 0
        chunk = int(check_every) if check_every else max(1, min(2000, n_total // 100 or 1))
        if self.batched:   # whole batches: a multiple of the longest one
            chunk = -(-chunk // self.graph_steps) * self.graph_steps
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
            st.write_bonds(m, st.n_bonds_used, (pairs + idx[0]).astype(np.int32),
                           np.tile(bond_param_row(bond_params), (len(pairs), 1)))
        v = float(np.linalg.norm(blk.velocities, axis=1).max())
        self.speed_limit = max(self.speed_limit, 10.0 * v + 10.0)
        self._invalidate_launches()   # new sizes
        if self.force_mode == "gather" and st.n_bonds_used:
            self._update_bond_lists()
        self._speed_known = False     # measure the new spheres' speed before a long batch
        self._rebuild()
        return idx

    def _update_bond_lists(self) -> None:
        """Each sphere's bond list (gather): the integrator sums its bond forces in this order."""
        st = self.state
        start, entries = _bonds.bond_lists(self.model.bond_pairs.numpy()[: st.n_bonds_used], self.model.capacity)
        self.bond_start.assign(start)
        buf = np.zeros(len(self.bond_entries), dtype=np.int32)
        buf[: len(entries)] = entries
        self.bond_entries.assign(buf)

    # ------------------------------------------------------------------ walls
    def set_wall_velocity(self, name: str, velocity) -> None:
        """Rigid prescribed translation of a wall at ``velocity`` (m/s) from now on.

        Only this wall's motion restarts (offset = where it is now + v (k dt)); every other wall
        stays where it is and keeps moving as before."""
        w = self.model.wall_index(name)
        vel = np.asarray(velocity, dtype=np.float64).reshape(3)
        self._wall_base[w] = self._wall_offsets_host()[w]
        self._wall_vel[w] = vel
        self._wall_steps[w] = 0
        for arr, val in ((self.wall_base, self._wall_base), (self.wall_velocity, self._wall_vel)):
            arr.assign(val.astype(np.float32))
        self.wall_steps.assign(self._wall_steps.astype(np.int32))
        # the offsets the next step's contacts see: every wall where it is now (not at its base)
        self.wall_offset.assign(self._wall_offsets_host().astype(np.float32))
        v = float(np.linalg.norm(vel))
        self.speed_limit = max(self.speed_limit, 10.0 * v + 10.0)
        self._threshold_key = None

    def set_gravity(self, gravity) -> None:
        """Gravity (m/s^2, a 3-vector) from the next step on: a rig that tilts its bed turns
        gravity in the bed's frame instead of rotating the walls (a tilting table)."""
        g = tuple(float(x) for x in np.asarray(gravity, dtype=np.float64).reshape(3))
        if not all(math.isfinite(x) for x in g):
            raise DemcalError(f"gravity must be finite, got {g}; give a vector in m/s^2", field="gravity")
        self.model.gravity = g
        self._invalidate_launches()   # the step's launches carry gravity as a constant

    def wall_offset_of(self, name: str) -> np.ndarray:
        return self._wall_offsets_host()[self.model.wall_index(name)].copy()

    def wall_vertices(self, name: str) -> np.ndarray:
        """Current vertices of a wall (rest vertices + its translation)."""
        w = self.model.wall_index(name)
        return self.model.walls[w].vertices + self._wall_offsets_host()[w]

    def wall_force_on(self, name: str) -> np.ndarray:
        """Force (N) the spheres exerted on a wall during the last step (needs track_wall_forces=True)."""
        if not self.track_wall_forces:
            raise DemcalError("wall forces are not summed in this simulation; create it with "
                              "Simulation(..., track_wall_forces=True)", field="track_wall_forces")
        return self.wall_force.numpy()[self.model.wall_index(name)].astype(np.float64)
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
        return self._get(self.model.radius)

    def masses(self) -> np.ndarray:
        return self._get(self.model.mass)

    def body_ids(self) -> np.ndarray:
        return self.model.body.numpy()[: self.state.n_used][self._active()].copy()

    def material_ids(self) -> np.ndarray:
        return self.model.material.numpy()[: self.state.n_used][self._active()].copy()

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
        mod = self.model
        m = mod.mass.numpy()[:n][act].astype(np.float64)
        inv_m = mod.inv_mass.numpy()[:n][act].astype(np.float64)
        inv_i = mod.inv_inertia.numpy()[:n][act].astype(np.float64)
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
        r = self._get(mod.radius)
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
        out["bond_elastic"] = float(_bonds.bond_elastic_energy(self)) if self.state.n_bonds_used else 0.0
        out["mechanical"] = (out["kinetic"] + out["rotational"] + out["gravitational"] + out["elastic"]
                             + out["bond_elastic"])
        out["total"] = (out["mechanical"] + out["dissipated_normal_damping"] + out["dissipated_tangential"]
                        + out["dissipated_rolling"])
        return out

    def contact_count(self) -> int:
        """Number of sphere-sphere pairs currently overlapping."""
        st = self.state
        n = st.n_used
        ii, jj = self.lists.pairs_of_rows(n)
        if self.lists.full:   # a full list holds each pair twice
            keep = ii < jj
            ii, jj = ii[keep], jj[keep]
        pos = st.position.numpy()[:n].astype(np.float64)
        rad = self.model.radius.numpy()[:n].astype(np.float64)
        act = st.active.numpy()[:n] != 0
        d = np.linalg.norm(pos[ii] - pos[jj], axis=1)
        return int(((d < rad[ii] + rad[jj]) & act[ii] & act[jj]).sum())

    # ------------------------------------------------------------------ output
    def write_vtu(self, directory, index: int) -> list[str]:
        """Write spheres and walls of this instant as VTU files (``vtu_series`` keeps the .pvd entries)."""
        from demcal.dem.output import write_vtu
        return write_vtu(self, directory, index)

    # ------------------------------------------------------------------ checkpoints
    SETTINGS = ("rolling_model", "rolling_damping_ratio", "rolling_reversal_cap", "same_body_contacts",
                "track_energy", "max_rayleigh_fraction", "skin", "check_every", "speed_limit", "seed",
                "bond_damping_ratio", "bond_local_damping", "force_mode", "batched", "graph_steps", "fixed_batch",
                "use_cuda_graph", "cell_order", "per_slot_lists", "track_wall_forces", "block_dim")
    _SIM_ARRAYS = ("rolling_torque", "energy", "reference_position", "rebuild_flag", "removed_count",
                   "max_overlap_ratio", "threshold_sq", "wall_force", "wall_base", "wall_velocity", "wall_steps",
                   "wall_offset", "max_displacement_sq", "max_speed_sq", "bond_start", "bond_entries")

    def checkpoint(self) -> tuple[dict, dict[str, np.ndarray]]:
        """Everything needed to continue bit for bit, as plain data: (meta: JSON-able dict of the model
        description, settings and counters; arrays: name -> numpy array of the state, the lists with
        their contact history and the wall motion). ``Simulation.from_checkpoint`` takes it back."""
        m, st, L = self.model, self.state, self.lists
        meta = {
            "time": self.time, "step_count": self.step_count, "dt": self.dt, "gravity": list(m.gravity),
            "capacity": m.capacity, "bond_capacity": m.bond_capacity, "n_used": st.n_used,
            "n_bonds_used": st.n_bonds_used, "max_radius": self.max_radius, "rayleigh_step": self.rayleigh_step,
            "max_nbr": L.max_nbr, "max_wall": L.max_wall, "list_cur": L.cur, "list_n_built": L.n_built,
            "list_builds": L.builds, "speed": self._speed, "speed_known": self._speed_known,
            "skin_factor": self.skin_factor, "built_skin": self._built_skin, "last_build_step": self._last_build_step,
            "interval_average": self._interval_average,
            "materials": [[x.name, x.density, x.shear_modulus, x.poisson_ratio] for x in m.materials],
            "interactions": [[a, b, i.restitution, i.static_friction, i.rolling_friction]
                             for (a, b), i in m.interactions.items()],
            "walls": [[w.name, w.material] for w in m.walls],
            "domain": [list(map(float, m.domain[0])), list(map(float, m.domain[1]))],
            "settings": {k: getattr(self, k) for k in self.SETTINGS},
        }
        arrays = {f"state_{k}": getattr(st, k).numpy() for k in st.array_names()}
        # the per-sphere and per-bond constants keep their file names of version 1 (readers such as
        # demcal.measure take the spheres from state_position, state_radius and state_active)
        arrays.update({f"state_{k}": getattr(m, k).numpy() for k in m.SPHERE_CONSTANTS + m.BOND_CONSTANTS})
        arrays.update({f"sim_{k}": getattr(self, k).numpy() for k in self._SIM_ARRAYS})
        arrays.update({f"pair_{k}": v.numpy() for k, v in L.pair.items()})
        arrays.update({f"wall_{k}": v.numpy() for k, v in L.wall.items() if k != "closest"})   # (scratch)
        arrays["list_order"], arrays["list_rank"] = L.orders[L.cur].numpy(), L.ranks[L.cur].numpy()
        for w, wall in enumerate(m.walls):
            arrays[f"wallmesh_{w}_vertices"] = wall.vertices
            arrays[f"wallmesh_{w}_faces"] = wall.faces
        arrays["wall_base"], arrays["wall_vel"], arrays["wall_steps"] = self._wall_base, self._wall_vel, self._wall_steps
        arrays["wall_offset_at_build"] = self._wall_offset_at_build
        return meta, arrays

    @classmethod
    def from_checkpoint(cls, meta: dict, arrays, device: str | None = None) -> "Simulation":
        """A simulation rebuilt from ``checkpoint()``'s data (on ``device``, default the CPU)."""
        from demcal.dem.materials import Interaction, Material
        from demcal.dem.state import ModelBuilder

        b = ModelBuilder(gravity=meta["gravity"])
        for name, rho, g, nu in meta["materials"]:
            b.add_material(Material(name, rho, g, nu))
        names = [x[0] for x in meta["materials"]]
        for a, c, e, mu, mr in meta["interactions"]:
            b.set_interaction(names[a], names[c], Interaction(e, mu, mr))
        for w, (name, mat) in enumerate(meta["walls"]):
            b.add_wall(name, arrays[f"wallmesh_{w}_vertices"], arrays[f"wallmesh_{w}_faces"], mat)
        b.reserve(meta["capacity"])
        b.reserve_bonds(meta["bond_capacity"])
        b.set_domain(*meta["domain"])
        model = b.finalize(device=device or "cpu")
        settings = {k: v for k, v in meta["settings"].items() if k in cls.SETTINGS}
        sim = cls(model, dt=meta["dt"], max_neighbours=meta["max_nbr"], max_wall_candidates=meta["max_wall"],
                  _restoring=True, **settings)
        st, L = sim.state, sim.lists
        if "state_bond_normal" not in arrays:
            arrays = _bond_state_from_vectors(arrays)
        for k in st.array_names():
            getattr(st, k).assign(arrays[f"state_{k}"])
        for k in model.SPHERE_CONSTANTS + model.BOND_CONSTANTS:
            getattr(model, k).assign(arrays[f"state_{k}"])
        st.n_used, st.n_bonds_used = meta["n_used"], meta["n_bonds_used"]
        for k in cls._SIM_ARRAYS:
            if f"sim_{k}" in arrays:   # (older checkpoints lack the newer ones: they start at zero)
                getattr(sim, k).assign(arrays[f"sim_{k}"])
        L.cur = meta["list_cur"]
        for k, v in L.pair.items():
            v.assign(arrays[f"pair_{k}"])
        for k, v in L.wall.items():
            if f"wall_{k}" in arrays:
                v.assign(arrays[f"wall_{k}"])
        if "list_order" in arrays:
            L.orders[L.cur].assign(arrays["list_order"])
            L.ranks[L.cur].assign(arrays["list_rank"])
        L.n_built = meta.get("list_n_built", meta["n_used"])
        L.builds = meta.get("list_builds", 0)
        sim._wall_base = np.array(arrays["wall_base"])
        sim._wall_vel = np.array(arrays["wall_vel"])
        sim._wall_steps = np.array(arrays["wall_steps"])
        sim._wall_offset_at_build = np.array(arrays["wall_offset_at_build"])
        sim._speed, sim._speed_known = meta.get("speed", 0.0), meta.get("speed_known", False)
        sim.skin_factor = meta.get("skin_factor", SKIN_FACTOR_MIN)
        sim._built_skin = meta.get("built_skin")
        sim._last_build_step = meta.get("last_build_step", 0)
        sim._interval_average = meta.get("interval_average")
        sim.time, sim.step_count = meta["time"], meta["step_count"]
        sim.max_radius, sim.rayleigh_step = meta["max_radius"], meta["rayleigh_step"]
        wp.synchronize_device(model.device)
        return sim

    def save_checkpoint(self, path) -> None:
        """Write ``checkpoint()`` to an .npz file."""
        from demcal.dem.output import write_checkpoint
        write_checkpoint(path, *self.checkpoint())

    @classmethod
    def load_checkpoint(cls, path, device: str | None = None) -> "Simulation":
        """A simulation continued from an .npz checkpoint written by ``save_checkpoint``."""
        from demcal.dem.output import read_checkpoint
        meta, arrays = read_checkpoint(path)
        return cls.from_checkpoint(meta, arrays, device)
