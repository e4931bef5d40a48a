"""The virtual cylinder-lifting repose test (seed paper section 2.6).

A PVC hollow cylinder stands on a horizontal plate; a particle plant above it generates
leaf templates (or spheres) at given mass rates until the total mass is reached; the
particles settle, the cylinder is lifted at constant speed until its bottom clears the
pile, the pile comes to rest, and its repose angle is measured along +X and +Y (and all
round) by :func:`demcal.measure.measure_repose_angle`.

Phases: fill -> settle -> lift -> rest -> measure. "Settled" and "at rest" mean the
configured criterion (kinetic energy per unit mass, or the fastest sphere's speed) holds
at ``hold_checks`` consecutive checks; a phase past its time limit raises DemcalError
and leaves the partial state on disk.

    from demcal.rigs.repose import load_repose_config, run_repose_test
    cfg = load_repose_config("repose-quick", overrides={"tea_tea_static_friction": 0.9})
    res = run_repose_test(cfg, seed=0)
    res.angle_deg, res.to_dict()
"""

from __future__ import annotations

import json
import math
import tempfile
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from demcal.dem.materials import Material, rayleigh_time_step
from demcal.errors import DemcalError, refield, warn
from demcal.rigs.factory import FactoryRegion, ParticleFactory, Species, species_from_arrays, sphere_species
from demcal.dem.walls import WallMesh, cylinder_mesh
from demcal.dem.walls import square_plate_mesh as plate_mesh
from demcal.rigs.repose_config import (
    INTERACTION_PARAMETERS,
    ReposeConfig,
    load_repose_config,
    repose_config_from_dict,
)

__all__ = [
    "ReposeConfig",
    "ReposeProgress",
    "ReposeResult",
    "load_repose_config",
    "repose_config_from_dict",
    "run_repose_test",
    "build_species",
]

GRAVITY = 9.81
PHASES = ("fill", "settle", "lift", "rest", "measure")


@dataclass(frozen=True)
class ReposeProgress:
    """What a progress callback receives, once per check interval."""

    phase: str
    simulated_time_s: float
    phase_time_s: float
    phase_limit_s: float
    estimated_total_s: float  # current estimate of the whole run's simulated time
    n_spheres: int
    criterion_value: float | None = None  # kinetic energy per mass (J/kg) or max speed (m/s)


ProgressCallback = Callable[[ReposeProgress], None]


@dataclass(frozen=True, eq=False)
class ReposeResult:
    """One virtual repose test: the measured pile and how the run went."""

    measurement: Any  # demcal.measure.ReposeMeasurement (of the first pile when there are several)
    angle_deg: float  # the paper's +X/+Y reading (the mean over the piles)
    n_particles: int  # spheres on the plate at the end (what the measurement saw)
    n_bodies: int  # leaves (bonded templates) or spheres generated
    wall_time_s: float
    simulated_time_s: float
    phase_times: dict[str, float]  # simulated seconds per phase
    phase_wall_times: dict[str, float]
    final_positions: np.ndarray
    final_radii: np.ndarray
    final_body_ids: np.ndarray
    seed: int
    dt: float
    step_count: int
    generated_mass_kg: float
    lost_spheres: int  # spheres that left the domain (off the plate)
    intact_bonds: int
    broken_bonds: int
    parameters: dict[str, float]  # the six interaction parameters of this run
    config_name: str
    device: str
    files: dict[str, str] = field(default_factory=dict)
    pile_measurements: tuple = ()  # every pile's ReposeMeasurement (rig.n_piles of them)
    pile_phase_times: tuple = ()  # several piles: each pile's own settle / lift / rest durations, s
    unstable_reruns: tuple = ()  # the steps (s) of the attempts that blew up before this run, and why

    def to_dict(self) -> dict[str, Any]:
        piles = [pm.to_dict() for pm in (self.pile_measurements or (self.measurement,)) if hasattr(pm, "to_dict")]
        out: dict[str, Any] = {
            "angle_deg": _json_float(self.angle_deg),
            **{key: _pile_mean(piles, key) for key in PILE_READINGS if key != "angle_deg"},
            # spread round one pile (over its sectors / wedges), averaged over the piles; the spread
            # between the piles of the run is pile_sd_deg
            "angle_all_round_sd_deg": _pile_mean(piles, "angle_all_round_sd_deg"),
            "angle_cone_sd_deg": _pile_mean(piles, "angle_cone_sd_deg"),
            "n_rejected_sectors": sum(p.get("n_rejected_sectors") or 0 for p in piles),
            "n_piles": len(piles),
            "n_particles": self.n_particles,
            "n_bodies": self.n_bodies,
            "wall_time_s": round(self.wall_time_s, 3),
            "simulated_time_s": round(self.simulated_time_s, 6),
            "phase_times_s": {k: round(v, 6) for k, v in self.phase_times.items()},
            "phase_wall_times_s": {k: round(v, 3) for k, v in self.phase_wall_times.items()},
            "seed": self.seed,
            "dt_s": self.dt,
            "unstable_reruns": [dict(r) for r in self.unstable_reruns],
            "step_count": self.step_count,
            "generated_mass_g": round(self.generated_mass_kg * 1e3, 6),
            "lost_spheres": self.lost_spheres,
            "intact_bonds": self.intact_bonds,
            "broken_bonds": self.broken_bonds,
            "parameters": self.parameters,
            "config": self.config_name,
            "device": self.device,
            "files": self.files,
            "measurement": piles[0] if piles else {},
        }
        if len(piles) > 1:
            # each pile's readings; the sd over piles is the run's own replicate spread
            out["piles"] = [{key: p.get(key) for key in (*PILE_READINGS, "n_particles", "pile_height_m",
                                                         "n_rejected_sectors")} for p in piles]
            out["pile_sd_deg"] = {key: _pile_sd(piles, key) for key in PILE_READINGS}
            out["pile_phase_times_s"] = [{k: round(v, 6) for k, v in t.items()} for t in self.pile_phase_times]
        return out


# the readings a run reports, each the mean over its piles (demcal.measure.ReposeMeasurement.to_dict keys)
PILE_READINGS = ("angle_deg", "angle_x_deg", "angle_y_deg", "angle_all_round_deg", "angle_cone_deg", "angle_level_deg")


def _pile_values(piles: list[dict], key: str) -> np.ndarray:
    v = np.array([np.nan if p.get(key) is None else p[key] for p in piles], dtype=float)
    return v[np.isfinite(v)]


def _pile_mean(piles: list[dict], key: str) -> float | None:
    """Mean of a reading over the piles that have it (an unmeasured pile is left out)."""
    v = _pile_values(piles, key)
    return float(v.mean()) if v.size else None


def _pile_sd(piles: list[dict], key: str) -> float | None:
    v = _pile_values(piles, key)
    return float(v.std(ddof=1)) if v.size > 1 else None


def _json_float(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


# --------------------------------------------------------------------------------------
# Building blocks (pure)


def build_species(cfg: ReposeConfig) -> list[Species]:
    """The generation streams: leaf templates (demcal.particles) or plain spheres.

    Templates bring their own density and bond parameters unless the config says otherwise
    (``particles.density_source``, ``bonds.source``).
    """
    p = cfg.particles
    density = cfg.materials.tea.density
    if p.kind == "spheres":
        s = p.spheres
        return [
            sphere_species(
                s.radius_mm * 1e-3, s.mass_rate, density, s.distribution, s.radius_spread_mm * 1e-3,
                name=cfg.materials.tea.name,
            )
        ]
    from demcal.dem import BondParameters

    bc = cfg.bonds
    config_bonds = BondParameters(
        bc.normal_stiffness_per_area, bc.shear_stiffness_per_area, bc.critical_normal_stress,
        bc.critical_shear_stress, bc.radius_scale,
    )
    out = []
    for k, stream in enumerate(p.templates):
        tpl = _load_template(stream, p.sphere_radius_mm * 1e-3, p.contact_radius_mm * 1e-3, f"particles.templates.{k}")
        rho = float(tpl.density) if p.density_source == "template" else density
        bonds = tpl.bond_parameters() if bc.source == "template" else config_bonds
        out.append(species_from_arrays(stream.name, tpl.centres, tpl.radii, tpl.bonds, stream.mass_rate, rho, bonds))
    return out


def _load_template(stream, sphere_radius: float, contact_radius: float, field_name: str):
    from demcal.particles import Template, load_builtin_template

    if stream.file:
        path = Path(stream.file)
        if not path.exists():
            raise DemcalError(f"template file {stream.file!r} not found", field=f"{field_name}.file")
        if path.suffix.lower() == ".csv":
            return Template.from_edem_csv(path)
        return Template.load(path)
    try:
        return load_builtin_template(stream.name, sphere_radius=sphere_radius, contact_radius=contact_radius)
    except DemcalError as exc:  # the builder's radius is this config's particles.sphere_radius_mm
        raise refield(exc, {"sphere_radius": "particles.sphere_radius_mm"}, f"{field_name}.name") from None


def factory_region(cfg: ReposeConfig, species: list[Species]) -> FactoryRegion:
    """Where body centres are generated: a disc (plane) or slab (box) above the cylinder top
    (or inside it, for a negative height), within ``radius_fraction`` of the inner radius."""
    f, rig = cfg.factory, cfg.rig
    reach = max(sp.max_extent for sp in species)
    z = rig.cylinder_height + f.height_above_cylinder_mm * 1e-3
    # The lowest sphere of a body must stay above the plate.
    z = max(z, reach * 1.05)
    z_high = z + (f.box_height_mm * 1e-3 if f.region == "box" else 0.0)
    return FactoryRegion(z_low=z, z_high=z_high, radius=f.radius_fraction * rig.cylinder_inner_radius)


def rig_walls(cfg: ReposeConfig) -> tuple[WallMesh, WallMesh]:
    rig = cfg.rig
    cyl = cylinder_mesh(
        rig.cylinder_inner_radius, rig.cylinder_height, rig.cylinder_segments, rig.cylinder_height_segments
    )
    plate = plate_mesh(rig.plate_size_mm * 1e-3, z=0.0)
    return cyl, plate


def pile_offsets(cfg: ReposeConfig) -> np.ndarray:
    """(n_piles, 3) centre of each pile's cylinder and plate square: a row along x, one plate apart."""
    n, side = cfg.rig.n_piles, cfg.rig.plate_size_mm * 1e-3
    x = (np.arange(n) - 0.5 * (n - 1)) * side
    return np.column_stack([x, np.zeros(n), np.zeros(n)])


def pile_seed(seed: int, pile: int) -> int:
    """The plant seed of one pile: the run's seed for the first (a one-pile run is unchanged), an
    independent stream (numpy SeedSequence of (seed, pile)) for the others."""
    if pile == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(pile)]).generate_state(1)[0])


def _translated(mesh: WallMesh, offset: np.ndarray, name: str) -> WallMesh:
    return WallMesh(name=name, vertices=mesh.vertices + offset[None, :], faces=mesh.faces)


def default_time_step(cfg: ReposeConfig, species: list[Species]) -> float:
    """rayleigh_fraction x the Rayleigh step of the smallest sphere (tea is far softer than PVC)."""
    tea = cfg.materials.tea
    steps = []
    for sp in species:
        radii = sp.radii if sp.radius_sampler is None else sp.radius_sampler(np.random.default_rng(0), 1000)
        # Rayleigh time step of the stream's smallest sphere at its own density
        steps.append(rayleigh_time_step(Material(tea.name, sp.density, tea.shear_modulus, tea.poisson_ratio),
                                        float(np.min(radii))))
    return cfg.solver.rayleigh_fraction * min(steps)


def measure_options(cfg: ReposeConfig) -> dict[str, Any]:
    """Keyword arguments for measure_repose_angle from the [measure] section (SI)."""
    mc = cfg.measure
    opts: dict[str, Any] = {"n_sectors": mc.n_sectors, "min_points": mc.min_points, "min_r2": mc.min_r2,
                            "min_span_fraction": mc.min_span_fraction, "n_wedges": mc.n_wedges}
    if mc.bin_width_mm is not None:
        opts["bin_width"] = mc.bin_width_mm * 1e-3
    if mc.strip_half_width_mm is not None:
        opts["strip_half_width"] = mc.strip_half_width_mm * 1e-3
    return opts


def sphere_masses(radii: np.ndarray, density: float) -> np.ndarray:
    # sphere mass m = rho 4/3 pi r^3
    return density * 4.0 / 3.0 * math.pi * np.asarray(radii) ** 3


# --------------------------------------------------------------------------------------
# The run


class _Run:
    """Holds the simulation and bookkeeping of one repose test."""

    def __init__(self, cfg: ReposeConfig, seed: int, out_dir: Path | None, progress: ProgressCallback | None):
        self.cfg = cfg
        self.seed = int(seed)
        self.out_dir = out_dir
        self.progress = progress
        self.phase_times: dict[str, float] = {}
        self.phase_wall: dict[str, float] = {}
        self.files: dict[str, str] = {}
        self.vtu_index = 0
        self._next_vtu_time = 0.0
        self.pile_phase_times: list[dict[str, float]] = []

    # -- setup ------------------------------------------------------------------------
    def build(self) -> None:
        from demcal.dem import Interaction, Material, ModelBuilder, Simulation

        cfg = self.cfg
        self.species = build_species(cfg)
        self.region = factory_region(cfg, self.species)
        self.offsets = pile_offsets(cfg)
        self.factories: list[ParticleFactory] = []
        for k in range(cfg.rig.n_piles):
            first = sum(f.planned_bodies for f in self.factories)
            self.factories.append(ParticleFactory(
                self.species,
                self.region,
                cfg.particles.total_mass,
                schedule_kind=cfg.factory.schedule,
                seed=pile_seed(self.seed, k),
                clearance_radii=cfg.factory.clearance_radii,
                max_attempts=cfg.factory.max_attempts,
                initial_speed=cfg.factory.initial_speed,
                first_body_id=first,
            ))
        self.factory = self.factories[0]
        tea_c, pvc_c = cfg.materials.tea, cfg.materials.pvc
        self.tea, self.pvc = tea_c.name, pvc_c.name
        if self.tea == self.pvc:
            raise DemcalError("particle and wall materials need different names", field="materials.pvc.name")
        b = ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
        # One particle material per distinct stream density (coarse templates carry their own);
        # all of them share the tea-tea and tea-pvc interactions.
        densities = sorted({sp.density for sp in self.species})
        self.material_names = {
            rho: (self.tea if len(densities) == 1 else f"{self.tea}@{rho:.6g}") for rho in densities
        }
        self.species_material = [self.material_names[sp.density] for sp in self.species]
        for rho, name in self.material_names.items():
            b.add_material(Material(name, rho, tea_c.shear_modulus, tea_c.poisson_ratio))
        b.add_material(Material(pvc_c.name, pvc_c.density, pvc_c.shear_modulus, pvc_c.poisson_ratio))
        it = cfg.interactions
        tea_tea = Interaction(it.tea_tea_restitution, it.tea_tea_static_friction, it.tea_tea_rolling_friction)
        tea_pvc = Interaction(it.tea_pvc_restitution, it.tea_pvc_static_friction, it.tea_pvc_rolling_friction)
        names = list(self.material_names.values())
        for i, a in enumerate(names):
            b.set_interaction(a, self.pvc, tea_pvc)
            for c in names[i:]:
                b.set_interaction(a, c, tea_tea)
        self.cylinder, self.plate = rig_walls(cfg)
        n = len(self.offsets)
        self.cylinder_names = ["cylinder"] if n == 1 else [f"cylinder{k}" for k in range(n)]
        for name, offset in zip(self.cylinder_names, self.offsets):
            cyl = _translated(self.cylinder, offset, name)
            b.add_wall(name, cyl.vertices, cyl.faces, material=self.pvc)
        # one plate wall: the squares of the piles side by side
        nv = self.plate.vertices.shape[0]
        plate_v = np.concatenate([self.plate.vertices + o[None, :] for o in self.offsets])
        plate_f = np.concatenate([self.plate.faces + k * nv for k in range(n)])
        b.add_wall("plate", plate_v, plate_f, material=self.pvc)
        b.reserve(self.planned_spheres)
        if self.planned_bonds:
            b.reserve_bonds(self.planned_bonds)
        half = cfg.rig.plate_size_mm * 0.5e-3
        margin = cfg.solver.domain_margin_mm * 1e-3
        reach = max(sp.max_extent for sp in self.species)
        top = self.region.z_high + reach + margin
        x_lo, x_hi = float(self.offsets[0, 0]) - half, float(self.offsets[-1, 0]) + half
        b.set_domain((x_lo - margin, -half - margin, -margin), (x_hi + margin, half + margin, top))
        model = b.finalize(device=cfg.solver.device)
        dt = cfg.solver.dt if cfg.solver.dt is not None else default_time_step(cfg, self.species)
        self.sim = Simulation(model, dt=dt, rayleigh_fraction=cfg.solver.rayleigh_fraction, seed=self.seed,
                              rolling_model=cfg.solver.rolling_model,
                              rolling_reversal_cap=cfg.solver.rolling_reversal_cap)
        self.total_estimate = self._estimate_total()

    @property
    def planned_spheres(self) -> int:
        return sum(f.planned_spheres for f in self.factories)

    @property
    def planned_bonds(self) -> int:
        return sum(f.planned_bonds for f in self.factories)

    @property
    def generated_mass(self) -> float:
        return sum(f.generated_mass for f in self.factories)

    @property
    def generated_bodies(self) -> int:
        return sum(f.generated_bodies for f in self.factories)

    def pile_index(self, positions: np.ndarray) -> np.ndarray:
        """Which pile's plate square each position lies over (nearest pile centre along x)."""
        return np.argmin(np.abs(positions[:, 0, None] - self.offsets[None, :, 0]), axis=1)

    def _estimate_total(self) -> float:
        cfg = self.cfg
        fall = math.sqrt(2.0 * max(self.region.z_low, 1e-3) / GRAVITY)
        fill = self.factory.last_arrival_time + fall
        settle = max(cfg.phases.settle_min_time_s, 0.1)
        lift = (0.5 * cfg.rig.cylinder_height + cfg.rig.lift_clearance_mm * 1e-3) / cfg.rig.lift_speed
        rest = max(cfg.phases.rest_min_time_s, 0.2)
        return fill + settle + lift + rest

    # -- helpers ----------------------------------------------------------------------
    def report(self, phase: str, t_phase: float, limit: float, value: float | None = None) -> None:
        if self.progress is not None:
            self.progress(
                ReposeProgress(phase, self.sim.time, t_phase, limit, max(self.total_estimate, self.sim.time), int(self.sim.n_active), value)
            )

    def criterion_value(self) -> float:
        """The rest criterion's value: the fastest sphere's speed, or the kinetic energy per unit
        mass -- of the pile furthest from rest when there are several (an average over the piles
        would let one pile still slumping pass for at rest)."""
        ph = self.cfg.phases
        if ph.criterion == "max_speed":
            return float(self.sim.max_speed())
        masses = self.sim.masses()
        if len(self.offsets) == 1 or masses.size == 0:
            mass = float(np.sum(masses))
            # kinetic energy per unit mass, J/kg (translational + rotational)
            return float(self.sim.kinetic_energy()) / mass if mass > 0 else 0.0
        return float(np.max(self.pile_criterion_values()))

    def pile_criterion_values(self) -> np.ndarray:
        """The criterion of each pile on its own: its fastest sphere, or its kinetic energy per mass."""
        n = len(self.offsets)
        v = self.sim.velocities()
        owner = self.pile_index(self.sim.positions())
        if self.cfg.phases.criterion == "max_speed":
            speed = np.sqrt(np.sum(v * v, axis=1))
            out = np.zeros(n)
            np.maximum.at(out, owner, speed)
            return out
        masses, w, r = self.sim.masses(), self.sim.angular_velocities(), self.sim.radii()
        # kinetic energy of each sphere: 1/2 m v^2 + 1/2 I w^2, solid sphere I = 2/5 m r^2
        energy = 0.5 * masses * (np.sum(v * v, axis=1) + 0.4 * r * r * np.sum(w * w, axis=1))
        pile_energy = np.bincount(owner, weights=energy, minlength=n)
        pile_mass = np.bincount(owner, weights=masses, minlength=n)
        return np.where(pile_mass > 0, pile_energy / np.where(pile_mass > 0, pile_mass, 1.0), 0.0)

    def criterion_threshold(self) -> float:
        ph = self.cfg.phases
        return ph.max_speed if ph.criterion == "max_speed" else ph.kinetic_energy_per_mass

    def _maybe_vtu(self) -> None:
        every = self.cfg.output.vtu_every_s
        if self.out_dir is None or every <= 0 or self.sim.n_active == 0:  # no empty frames (meshio cannot read them)
            return
        if self.sim.time + 1e-12 >= self._next_vtu_time:
            self.sim.write_vtu(self.out_dir / "vtu", self.vtu_index)
            self.vtu_index += 1
            # the next multiple of vtu_every_s: one frame per interval, however long the chunks run
            self._next_vtu_time = (math.floor(self.sim.time / every + 1e-9) + 1) * every

    def fail(self, phase: str, field_name: str, message: str) -> None:
        """Save the partial state, then raise a DemcalError naming the limit to change."""
        where = self.out_dir if self.out_dir is not None else Path(tempfile.mkdtemp(prefix="demcal-repose-"))
        where.mkdir(parents=True, exist_ok=True)
        saved = []
        try:
            self.sim.save_checkpoint(where / f"partial-{phase}.checkpoint")
            saved.append(str(where / f"partial-{phase}.checkpoint"))
        except Exception:  # noqa: BLE001 - a failed checkpoint must not hide the real error
            pass
        np.savez(where / f"partial-{phase}.npz", positions=self.sim.positions(), radii=self.sim.radii(),
                 body_ids=self.sim.body_ids(), time=self.sim.time)
        saved.append(str(where / f"partial-{phase}.npz"))
        raise DemcalError(f"{message}; partial state saved to {', '.join(saved)}", field=field_name)

    # -- phases -----------------------------------------------------------------------
    def _insert(self, batch, offset: np.ndarray | None = None) -> None:
        """Insert a batch (shifted by its pile's ``offset``), one engine call per stream (material
        and bond parameters differ)."""
        if batch.n_spheres == 0:
            return
        shift = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        for k in np.unique(batch.sphere_species):
            mask = batch.sphere_species == k
            local = np.cumsum(mask) - 1  # batch index -> index within this stream's block
            keep = mask[batch.bonds[:, 0]] if batch.bonds.shape[0] else np.zeros(0, dtype=bool)
            bonds = local[batch.bonds[keep]] if np.any(keep) else None
            self.sim.insert_spheres(
                batch.positions[mask] + shift[None, :],
                batch.radii[mask],
                self.species_material[k],
                velocities=batch.velocities[mask],
                body_ids=batch.body_ids[mask],
                bonds=bonds,
                bond_params=self.species[k].bond_params if bonds is not None else None,
            )

    def fill(self) -> None:
        ph, f = self.cfg.phases, self.cfg.factory
        t0 = self.sim.time
        limit = ph.fill_time_limit_s
        while not all(fac.done for fac in self.factories):
            positions = self.sim.positions() if self.sim.n_active else np.zeros((0, 3))
            radii = self.sim.radii() if self.sim.n_active else np.zeros(0)
            owner = self.pile_index(positions)
            for k, (fac, offset) in enumerate(zip(self.factories, self.offsets)):
                if fac.done:
                    continue
                # each plant sees its own pile, in its own frame (cylinder axis at the origin)
                mine = owner == k
                batch = fac.insert_due(self.sim.time, positions[mine] - offset[None, :], radii[mine])
                self._insert(batch, offset)
            if all(fac.done for fac in self.factories):
                break
            if self.sim.time - t0 >= limit:
                planned = sum(fac.planned_mass for fac in self.factories)
                pending = sum(fac.pending_count() for fac in self.factories)
                self.fail(
                    "fill", "phases.fill_time_limit_s",
                    f"only {self.generated_mass * 1e3:.4g} of {planned * 1e3:.4g} g "
                    f"generated in {limit:g} s ({pending} bodies found no free place "
                    "in the factory region); raise the limit, enlarge the region (factory.box_height_mm, "
                    "factory.region='box') or lower the mass rates",
                )
            self.sim.run(f.insert_interval_s)
            self._maybe_vtu()
            self.report("fill", self.sim.time - t0, limit)
        self.phase_times["fill"] = self.sim.time - t0

    def wait_until_still(self, phase: str, min_time: float, limit: float, limit_field: str) -> None:
        ph = self.cfg.phases
        t0 = self.sim.time
        threshold = self.criterion_threshold()
        held = 0
        value = float("nan")
        while True:
            self.sim.run(ph.check_interval_s)
            self._maybe_vtu()
            elapsed = self.sim.time - t0
            value = self.criterion_value()
            held = held + 1 if value <= threshold else 0
            self.report(phase, elapsed, limit, value)
            if held >= ph.hold_checks and elapsed >= min_time:
                break
            if elapsed >= limit:
                unit = "m/s (max speed)" if ph.criterion == "max_speed" else "J/kg (kinetic energy per mass)"
                key = "phases.max_speed" if ph.criterion == "max_speed" else "phases.kinetic_energy_per_mass"
                self.fail(
                    phase, limit_field,
                    f"the particles were not {'settled' if phase == 'settle' else 'at rest'} after {limit:g} s "
                    f"of the {phase} phase: {value:.3g} {unit} > {key} = {threshold:g}; raise the time "
                    "limit or the threshold",
                )
        self.phase_times[phase] = self.sim.time - t0

    def pile_top(self) -> float:
        """Highest sphere top near any cylinder (within 1.5 inner radii of its axis)."""
        pos, rad = self.sim.positions(), self.sim.radii()
        rel = pos[:, None, :2] - self.offsets[None, :, :2]
        inside = np.min(np.hypot(rel[..., 0], rel[..., 1]), axis=1) <= self.cfg.rig.cylinder_inner_radius * 1.5
        if not np.any(inside):
            return 0.0
        return float(np.max(pos[inside, 2] + rad[inside]))

    def cylinder_bottom(self) -> float:
        return min(float(np.min(self.sim.wall_vertices(name)[:, 2])) for name in self.cylinder_names)

    def pile_tops(self) -> np.ndarray:
        """Highest sphere top near each cylinder (within 1.5 inner radii of its axis); 0 if none."""
        pos, rad = self.sim.positions(), self.sim.radii()
        rel = pos[:, None, :2] - self.offsets[None, :, :2]
        near = np.hypot(rel[..., 0], rel[..., 1]) <= self.cfg.rig.cylinder_inner_radius * 1.5
        top = np.where(near, (pos[:, 2] + rad)[:, None], 0.0)
        return top.max(axis=0) if len(pos) else np.zeros(len(self.offsets))

    def piles_in_step(self) -> None:
        """Settle, lift and rest each pile on its own (several piles): a pile's cylinder lifts as soon
        as that pile has settled and stops when it clears that pile; the run ends when every pile is
        at rest. So each pile goes through the protocol of a one-pile run whatever the others do
        (a shared lift time would give every pile of a run the same settling history)."""
        ph, rig = self.cfg.phases, self.cfg.rig
        n = len(self.offsets)
        clearance = rig.lift_clearance_mm * 1e-3
        state = ["settle"] * n
        started = np.full(n, self.sim.time)
        held = np.zeros(n, dtype=int)
        lift_limit = np.zeros(n)
        durations = {phase: np.zeros(n) for phase in ("settle", "lift", "rest")}
        limits = {"settle": (ph.settle_min_time_s, ph.settle_time_limit_s, "phases.settle_time_limit_s"),
                  "rest": (ph.rest_min_time_s, ph.rest_time_limit_s, "phases.rest_time_limit_s")}
        threshold = self.criterion_threshold()
        while any(st != "done" for st in state):
            self.sim.run(ph.check_interval_s)
            self._maybe_vtu()
            now = self.sim.time
            values = self.pile_criterion_values()
            tops = self.pile_tops()
            for k in range(n):
                st, elapsed = state[k], now - started[k]
                if st in limits:
                    min_time, limit, field_name = limits[st]
                    held[k] = held[k] + 1 if values[k] <= threshold else 0
                    if held[k] >= ph.hold_checks and elapsed >= min_time:
                        durations[st][k] = elapsed
                        state[k], started[k], held[k] = ("lift" if st == "settle" else "done"), now, 0
                        if st == "settle":
                            lift_limit[k] = (tops[k] + clearance) / rig.lift_speed + ph.lift_time_margin_s
                            self.set_cylinder_speed(rig.lift_speed, pile=k)
                    elif elapsed >= limit:
                        self.fail(st, field_name,
                                  f"pile {k} was not {'settled' if st == 'settle' else 'at rest'} after {limit:g} s "
                                  f"of the {st} phase: {values[k]:.3g} > {threshold:g}; raise the time limit "
                                  "or the threshold")
                elif st == "lift":
                    bottom = float(np.min(self.sim.wall_vertices(self.cylinder_names[k])[:, 2]))
                    if bottom >= tops[k] + clearance:
                        self.set_cylinder_speed(0.0, pile=k)
                        durations["lift"][k] = elapsed
                        state[k], started[k] = "rest", now
                    elif elapsed >= lift_limit[k]:
                        self.fail("lift", "phases.lift_time_margin_s",
                                  f"cylinder {k}'s bottom ({bottom * 1e3:.1f} mm) did not clear its pile top "
                                  f"({tops[k] * 1e3:.1f} mm) + rig.lift_clearance_mm within {lift_limit[k]:.3g} s; "
                                  "particles may be stuck in the cylinder (wall friction) -- raise the margin")
            slowest = min(state, key=("settle", "lift", "rest", "done").index)
            self.report(slowest if slowest != "done" else "rest", now - started.min(), 0.0, float(values.max()))
        # the longest of each phase over the piles; each pile's own in pile_phase_times
        for phase, d in durations.items():
            self.phase_times[phase] = float(d.max())
        self.pile_phase_times = [{phase: float(durations[phase][k]) for phase in durations} for k in range(n)]

    def set_cylinder_speed(self, speed: float, pile: int | None = None) -> None:
        """Lift speed of one pile's cylinder (or of all); the others go on as they are."""
        names = self.cylinder_names if pile is None else [self.cylinder_names[pile]]
        for name in names:
            self.sim.set_wall_velocity(name, (0.0, 0.0, speed))

    def lift(self) -> None:
        rig, ph = self.cfg.rig, self.cfg.phases
        t0 = self.sim.time
        top = self.pile_top()
        clearance = rig.lift_clearance_mm * 1e-3
        distance = top + clearance
        nominal = distance / rig.lift_speed
        limit = nominal + ph.lift_time_margin_s
        # the estimate now knows the real lift distance
        self.total_estimate = self.sim.time + nominal + max(ph.rest_min_time_s, 0.2)
        self.set_cylinder_speed(rig.lift_speed)
        # lift in check-sized chunks until the cylinder bottom clears the pile as it is now (a pile
        # that slumps during the lift is cleared early; beyond that the cylinder touches nothing)
        while True:
            self.sim.run(ph.check_interval_s)
            self._maybe_vtu()
            self.report("lift", self.sim.time - t0, limit)
            bottom = self.cylinder_bottom()
            if bottom >= self.pile_top() + clearance:
                break
            if self.sim.time - t0 >= limit:
                self.fail(
                    "lift", "phases.lift_time_margin_s",
                    f"the cylinder bottom ({bottom * 1e3:.1f} mm) did not clear the pile top "
                    f"({self.pile_top() * 1e3:.1f} mm) + rig.lift_clearance_mm within {limit:.3g} s; "
                    "particles may be stuck in the cylinder (wall friction) -- raise the margin",
                )
        self.set_cylinder_speed(0.0)
        self.phase_times["lift"] = self.sim.time - t0
        self.total_estimate = self.sim.time + max(ph.rest_min_time_s, 0.2)

    # -- output -----------------------------------------------------------------------
    def write_outputs(self, measurement) -> None:
        out = self.out_dir
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        pos, rad = self.sim.positions(), self.sim.radii()
        np.savez(out / "final_state.npz", positions=pos, radii=rad, body_ids=self.sim.body_ids())
        self.files["final_state"] = str(out / "final_state.npz")
        if self.cfg.output.vtu or self.cfg.output.vtu_every_s > 0:
            try:
                written = self.sim.vtu_series.get("particles", [])
                if not written or written[-1][0] < self.sim.time:  # the final state, unless just written
                    self.sim.write_vtu(out / "vtu", self.vtu_index)
                self.files["vtu"] = str(out / "vtu")
                self.files["vtu_series"] = str(out / "vtu" / "particles.pvd")
            except Exception as exc:  # noqa: BLE001 - pictures must not lose a finished run
                self.files["vtu_error"] = repr(exc)
        if self.cfg.output.pictures:
            from demcal.rigs.pictures import write_pile_pictures

            measurements = measurement if isinstance(measurement, (list, tuple)) else [measurement]
            for k, m in enumerate(measurements):
                where = out if k == 0 else out / f"pile{k}"
                files = write_pile_pictures(m, pos, rad, where, title=self.cfg.name if k == 0 else f"{self.cfg.name}, pile {k}")
                self.files.update(files if k == 0 else {f"pile{k}_{key}": v for key, v in files.items()})
        (out / "config.json").write_text(json.dumps(self.cfg.to_toml_dict(), indent=2))
        self.files["config"] = str(out / "config.json")


# the step of a rerun after a blow-up, x the step that blew up
UNSTABLE_STEP_FACTOR = 0.7


def run_repose_test(
    cfg: ReposeConfig,
    seed: int = 0,
    out_dir: str | Path | None = None,
    progress: ProgressCallback | None = None,
) -> ReposeResult:
    """Run fill -> settle -> lift -> rest -> measure once; return the measured pile.

    ``out_dir`` (optional) receives result.json, final_state.npz, VTU of the final state
    and the pictures (side view with fitted lines, height map).

    A run that becomes unstable (the engine's energy blow-up check) is run again from the start
    at UNSTABLE_STEP_FACTOR x the step, up to ``solver.unstable_retries`` times, with a warning;
    the result lists the attempts (``unstable_reruns``).
    """
    if not isinstance(cfg, ReposeConfig):
        raise DemcalError("expected a ReposeConfig (use load_repose_config)", field="config")
    failed: list[dict[str, Any]] = []
    attempt_cfg = cfg
    while True:
        try:
            result = _run_repose_once(attempt_cfg, seed, out_dir, progress)
        except DemcalError as err:
            if not _is_blow_up(err) or len(failed) >= cfg.solver.unstable_retries:
                if failed:
                    steps = ", ".join(f"{f['dt_s']:.3g} s" for f in failed)
                    raise DemcalError(f"{_message(err)} (also at the larger steps {steps}; lower solver.rayleigh_"
                                      "fraction or set solver.dt)", field=err.field) from err
                raise
            dt = err.dt_s
            failed.append({"dt_s": dt, "error": _message(err)})
            warn(f"the run became unstable at dt = {dt:.3g} s ({_message(err)}); running it again from the start "
                 f"at {UNSTABLE_STEP_FACTOR:g} x the step", field="solver.dt")
            attempt_cfg = _with_time_step(attempt_cfg, UNSTABLE_STEP_FACTOR * dt)
            continue
        if failed:
            result = _replace(result, unstable_reruns=tuple(failed))
            if out_dir is not None:
                (Path(out_dir) / "result.json").write_text(json.dumps(result.to_dict(), indent=2))
        return result


def _is_blow_up(err: DemcalError) -> bool:
    """The engine's energy blow-up / overlap check (not a bad input or an unmet criterion)."""
    return err.field == "dt" and "became unstable" in str(err) and hasattr(err, "dt_s")


def _message(err: DemcalError) -> str:
    text = str(err)
    return text[len(err.field) + 2:] if err.field and text.startswith(f"{err.field}: ") else text


def _with_time_step(cfg: ReposeConfig, dt: float) -> ReposeConfig:
    return cfg.model_copy(update={"solver": cfg.solver.model_copy(update={"dt": float(dt)})})


def _run_repose_once(cfg: ReposeConfig, seed: int, out_dir: str | Path | None,
                     progress: ProgressCallback | None) -> ReposeResult:
    from demcal.measure import measure_repose_angle

    wall0 = _time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    run = _Run(cfg, seed, out, progress)
    run.build()
    ph = cfg.phases
    sim = run.sim

    def timed(phase: str, fn, *args) -> None:
        w = _time.perf_counter()
        fn(*args)
        run.phase_wall[phase] = _time.perf_counter() - w

    try:
        timed("fill", run.fill)
        if len(run.offsets) == 1:
            timed("settle", run.wait_until_still, "settle", ph.settle_min_time_s, ph.settle_time_limit_s,
                  "phases.settle_time_limit_s")
            timed("lift", run.lift)
            timed("rest", run.wait_until_still, "rest", ph.rest_min_time_s, ph.rest_time_limit_s,
                  "phases.rest_time_limit_s")
        else:
            timed("piles", run.piles_in_step)
    except DemcalError as err:
        err.dt_s = float(sim.dt)  # the step that blew up, for a rerun at a smaller one
        raise

    w = _time.perf_counter()
    positions, radii, body_ids = sim.positions(), sim.radii(), sim.body_ids()
    # spheres that rolled over the plate edge (below it, or outside its square) are not part of the pile
    half_plate = cfg.rig.plate_size_mm * 0.5e-3
    owner = run.pile_index(positions)
    local = positions[:, :2] - run.offsets[owner, :2]
    on_plate = (positions[:, 2] > -radii) & np.all(np.abs(local) <= half_plate + radii[:, None], axis=1)
    # each pile measured on its own plate square
    measurements = tuple(
        measure_repose_angle(positions[on_plate & (owner == k)], radii[on_plate & (owner == k)], plate_z=0.0,
                             **measure_options(cfg))
        for k in range(len(run.offsets))
    )
    measurement = measurements[0]
    paper = np.array([pm.angle_deg for pm in measurements], dtype=float)
    run.phase_wall["measure"] = _time.perf_counter() - w
    run.report("measure", 0.0, 0.0)

    it = cfg.interactions
    result = ReposeResult(
        measurement=measurement,
        # the paper's reading, the mean over the piles that have it
        angle_deg=float(np.mean(paper[np.isfinite(paper)])) if np.isfinite(paper).any() else float("nan"),
        n_particles=int(sum(pm.n_particles for pm in measurements)),
        n_bodies=int(run.generated_bodies),
        wall_time_s=0.0,
        simulated_time_s=float(sim.time),
        phase_times=dict(run.phase_times),
        phase_wall_times=dict(run.phase_wall),
        final_positions=positions,
        final_radii=radii,
        final_body_ids=body_ids,
        seed=int(seed),
        dt=float(sim.dt),
        step_count=int(sim.step_count),
        generated_mass_kg=float(run.generated_mass),
        lost_spheres=int(run.planned_spheres - np.count_nonzero(on_plate)),
        intact_bonds=int(sim.bond_count()),
        broken_bonds=int(sim.broken_bond_count()),
        parameters={name: float(getattr(it, name)) for name in INTERACTION_PARAMETERS},
        config_name=cfg.name,
        device=cfg.solver.device,
        files=run.files,
        pile_measurements=measurements,
        pile_phase_times=tuple(run.pile_phase_times),
    )
    if out is not None:
        run.write_outputs(measurements)
    wall = _time.perf_counter() - wall0
    result = _replace(result, wall_time_s=wall, files=dict(run.files))
    if out is not None:
        (out / "result.json").write_text(json.dumps(result.to_dict(), indent=2))
    return result


def _replace(result: ReposeResult, **changes) -> ReposeResult:
    import dataclasses

    return dataclasses.replace(result, **changes)
