"""The inclined-plane (tilting-table) test of particle-wall static friction.

A body -- a flat clump of bonded spheres, or a leaf template laid flat -- rests on a plate of
the wall material; the plate tilts slowly from ``tilt.start_angle_deg`` at ``tilt.rate_deg_s``
until the body slides. For a block that cannot roll, Coulomb's law gives the sliding angle

    # Coulomb friction on a slope: the block slides when tan(theta) = mu_s
    tan(theta_s) = particle-wall static friction

which is how such tables measure mu_s in the lab (and what the test checks the rig against).

The tilt is done in the plate's frame: the plate stays horizontal and gravity turns about the
y axis, g = g (sin theta, 0, -cos theta) -- the same forces as a tilted plate, without the
centrifugal terms of a rotating wall (omega^2 r ~ 1e-4 m/s^2 at 10 deg/s), so downhill is +x.

Reading the angle: a body counts as sliding once its centre has moved ``detect.slide_distance_mm``
downhill of where it rested. Past the onset theta_0 the acceleration grows with the angle,

    # a = g (sin theta - mu cos theta) ~ g omega tau / cos(theta_0), tau = t - t_0, so s = g omega tau^3 / (6 cos theta_0)

so the reading at the threshold lags the onset by omega tau; ``sliding_angle_deg`` is the onset
back-extrapolated with this law, ``detected_angle_deg`` the angle at the threshold (what an
observer sees), both reported.
"""

from __future__ import annotations

import json
import math
import time as _time
from pathlib import Path
from typing import Any, ClassVar, Literal, Mapping

import numpy as np
from pydantic import Field, ValidationError, model_validator

from demcal.dem.materials import BondParameters, Interaction, pair_parameter_names, rayleigh_time_step
from demcal.errors import DemcalError, refield, unknown_name
from demcal.rigs.config_io import ConfigSection, MaterialConfig, bounded, deep_merge, dotted_paths, read_toml
from demcal.rigs.config_io import set_dotted, validation_error
from demcal.rigs.contract import Response, Rig, RigResult

GRAVITY = 9.81
_ANGLE = "degrees; a plate tilts between level (0) and vertical (90)"
_SIZE = "mm; a lab tilting table holds bodies of millimetres to centimetres"
_SIM_TIME = "simulated seconds; a tilt to the sliding angle takes seconds"
_FRICTION = "static friction coefficients lie between 0 and ~2 (tan 63 deg); a body on a steeper plate falls off"


def _particle() -> MaterialConfig:
    return MaterialConfig(name="tea", density=851.4, shear_modulus=3.3e6, poisson_ratio=0.4)


def _wall() -> MaterialConfig:
    return MaterialConfig(name="pvc", density=1200.0, shear_modulus=1.8e10, poisson_ratio=0.45)


class MaterialsSection(ConfigSection):
    """``particle`` is the body's material, ``wall`` the plate's; the contact parameters are named
    after their names (``tea_pvc_static_friction``)."""

    particle: MaterialConfig = Field(default_factory=_particle)
    wall: MaterialConfig = Field(default_factory=_wall)


class InteractionsSection(ConfigSection):
    """Hertz-Mindlin contact parameters; particle-wall is what the test measures. Particle-particle
    only acts between bodies that meet (they start apart)."""

    particle_particle_restitution: float = Field(0.3, gt=0, le=1)
    particle_particle_static_friction: float = bounded(0.5, ge=0, le=10.0, why=_FRICTION)
    particle_particle_rolling_friction: float = bounded(0.0, ge=0, le=1.0, why="a lever arm in sphere radii")
    particle_wall_restitution: float = Field(0.3, gt=0, le=1)
    particle_wall_static_friction: float = bounded(0.5, ge=0, le=2.0, why=_FRICTION)
    particle_wall_rolling_friction: float = bounded(0.0, ge=0, le=1.0, why="a lever arm in sphere radii")


class BodySection(ConfigSection):
    """What rests on the plate: ``count`` bodies side by side (each alone; the angle is their mean)."""

    # "clump": ``spheres`` spheres of ``sphere_radius_mm`` in a flat ring, each touching its neighbours,
    # bonded (it slides, it cannot roll); "template": a leaf template (built-in name or file), laid flat.
    kind: Literal["clump", "template"] = "clump"
    spheres: int = bounded(3, ge=3, le=12, why="a flat ring of 3-12 spheres (3: a triangle)")
    sphere_radius_mm: float = bounded(5.0, gt=0, le=50.0, why=_SIZE)
    template: str = "one_bud_one_leaf"
    template_file: str | None = None
    template_sphere_radius_mm: float = bounded(1.0, gt=0, le=50.0, why=_SIZE)
    count: int = bounded(1, ge=1, le=100, why="bodies on one plate")
    spacing_mm: float = bounded(40.0, gt=0, le=1000.0, why=_SIZE)


class BondsSection(ConfigSection):
    """Bonds that hold a clump together (stiff and unbreakable by default: the clump is a rigid body)."""

    normal_stiffness_per_area: float = bounded(2e8, gt=0, le=1e16, why="N/m^3")
    shear_stiffness_per_area: float = bounded(2e8, gt=0, le=1e16, why="N/m^3")
    critical_normal_stress: float = bounded(1e12, gt=0, le=1e13, why="Pa")
    critical_shear_stress: float = bounded(1e12, gt=0, le=1e13, why="Pa")


class TiltSection(ConfigSection):
    start_angle_deg: float = bounded(0.0, ge=0, lt=89.0, why=_ANGLE)
    rate_deg_s: float = bounded(10.0, gt=0, le=90.0, why="deg/s; a tilt faster than 90 deg/s throws the body "
                                "(lab tables tilt at ~1-5 deg/s)")
    max_angle_deg: float = bounded(60.0, gt=0, le=89.0, why=_ANGLE)
    settle_time_s: float = bounded(0.1, ge=0, le=60.0, why=_SIM_TIME)

    @model_validator(mode="after")
    def _order(self) -> "TiltSection":
        if self.max_angle_deg <= self.start_angle_deg:
            raise ValueError(f"max_angle_deg = {self.max_angle_deg} is not above start_angle_deg = "
                             f"{self.start_angle_deg}; raise it")
        return self


class DetectSection(ConfigSection):
    slide_distance_mm: float = bounded(0.5, gt=0, le=100.0, why=_SIZE)


class SolverSection(ConfigSection):
    dt: float | None = bounded(None, gt=0, le=0.01, why="seconds; leave dt out for rayleigh_fraction of the Rayleigh step")
    rayleigh_fraction: float = Field(0.2, gt=0, le=0.5)
    check_interval_s: float = bounded(0.001, gt=0, le=1.0, why=_SIM_TIME)
    device: str = "cpu"


class InclinedPlaneConfig(ConfigSection):
    name: str = "inclined-plane"
    plate_size_mm: float = bounded(300.0, gt=0, le=10000.0, why=_SIZE)
    materials: MaterialsSection = Field(default_factory=MaterialsSection)
    interactions: InteractionsSection = Field(default_factory=InteractionsSection)
    body: BodySection = Field(default_factory=BodySection)
    bonds: BondsSection = Field(default_factory=BondsSection)
    tilt: TiltSection = Field(default_factory=TiltSection)
    detect: DetectSection = Field(default_factory=DetectSection)
    solver: SolverSection = Field(default_factory=SolverSection)

    @model_validator(mode="after")
    def _names_differ(self) -> "InclinedPlaneConfig":
        if self.materials.particle.name == self.materials.wall.name:
            raise ValueError("the particle and wall materials need different names (materials.wall.name)")
        return self


def parameter_paths(particle: str, wall: str) -> dict[str, str]:
    """Study names of the six contact parameters -> their dotted path in the config."""
    slots = pair_parameter_names("particle", ("particle", "wall"))
    return {name: f"interactions.{slot}" for name, slot in zip(pair_parameter_names(particle, (particle, wall)), slots)}


def config_from_dict(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> InclinedPlaneConfig:
    """Defaults, the TOML dict over them, then overrides (contact parameters by their study names,
    or dotted paths) -> a validated config, or one DemcalError naming the field."""
    merged = deep_merge(InclinedPlaneConfig().model_dump(mode="python"), json.loads(json.dumps(dict(data))))
    valid = set(dotted_paths(InclinedPlaneConfig))
    overrides = dict(overrides or {})
    for key in [k for k in overrides if k in valid]:  # dotted paths first: they may rename the materials
        set_dotted(merged, key, overrides.pop(key), key)
    names = parameter_paths(str(merged["materials"]["particle"]["name"]), str(merged["materials"]["wall"]["name"]))
    for key, value in overrides.items():
        if key not in names:
            raise DemcalError(unknown_name("override", key, [*names, *sorted(valid)]), field=key)
        set_dotted(merged, names[key], value, key)
    try:
        return InclinedPlaneConfig.model_validate(merged)
    except ValidationError as exc:
        raise validation_error(exc, InclinedPlaneConfig) from None


# --------------------------------------------------------------------------------------
# the bodies


def clump_body(n: int, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres, radii, bonds) of ``n`` spheres on a ring in the xy plane, neighbours touching.

    # regular n-gon with side 2r: circumradius R = r / sin(pi/n)
    """
    ring = radius / math.sin(math.pi / n)
    phi = 2.0 * math.pi * np.arange(n) / n
    centres = np.column_stack([ring * np.cos(phi), ring * np.sin(phi), np.zeros(n)])
    bonds = np.array([(i, (i + 1) % n) for i in range(n)] + ([(i, i + n // 2) for i in range(n // 2)] if n > 3 else []))
    return centres, np.full(n, radius), bonds


def lay_flat(centres: np.ndarray) -> np.ndarray:
    """Rotate a body so its thinnest principal axis is vertical (a leaf lies on its face)."""
    c = centres - centres.mean(axis=0)
    _, _, axes = np.linalg.svd(c, full_matrices=False)  # rows: principal axes, largest spread first
    rot = np.array([axes[0], axes[1], np.cross(axes[0], axes[1])])
    return c @ rot.T


def body_geometry(cfg: InclinedPlaneConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, BondParameters]:
    b = cfg.body
    if b.kind == "clump":
        centres, radii, bonds = clump_body(b.spheres, b.sphere_radius_mm * 1e-3)
        bc = cfg.bonds
        params = BondParameters(bc.normal_stiffness_per_area, bc.shear_stiffness_per_area,
                                bc.critical_normal_stress, bc.critical_shear_stress, 1.0)
        return centres, radii, bonds, params
    from demcal.particles import Template, load_builtin_template

    if b.template_file:
        path = Path(b.template_file)
        if not path.is_file():
            raise DemcalError(f"template file {b.template_file!r} not found", field="body.template_file")
        tpl = Template.from_edem_csv(path) if path.suffix.lower() == ".csv" else Template.load(path)
    else:
        r = b.template_sphere_radius_mm * 1e-3
        try:
            tpl = load_builtin_template(b.template, sphere_radius=r, contact_radius=1.2 * r)
        except DemcalError as exc:  # the builder's radius is body.template_sphere_radius_mm here
            raise refield(exc, {"sphere_radius": "body.template_sphere_radius_mm"}, "body.template") from None
    return lay_flat(np.asarray(tpl.centres)), np.asarray(tpl.radii), np.asarray(tpl.bonds), tpl.bond_parameters()


def turned(centres: np.ndarray, angle: float) -> np.ndarray:
    """A body's sphere centres turned by ``angle`` (rad) about the vertical through their mean."""
    c, s = math.cos(angle), math.sin(angle)
    mean = centres.mean(axis=0)
    return (centres - mean) @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + mean


def gravity_at(angle_deg: float) -> tuple[float, float, float]:
    # gravity in the frame of a plate tilted by theta about y: g (sin theta, 0, -cos theta)
    th = math.radians(angle_deg)
    return (GRAVITY * math.sin(th), 0.0, -GRAVITY * math.cos(th))


def onset_angle_deg(detected_deg: float, distance: float, rate_deg_s: float) -> float:
    """The sliding onset back-extrapolated from the angle at which the body had slid ``distance``.

    # s = g omega tau^3 / (6 cos theta_0)  ->  tau = (6 s cos theta / (g omega))^(1/3), theta_0 = theta - omega tau
    """
    omega = math.radians(rate_deg_s)
    tau = (6.0 * distance * math.cos(math.radians(detected_deg)) / (GRAVITY * omega)) ** (1.0 / 3.0)
    return detected_deg - math.degrees(omega * tau)


# --------------------------------------------------------------------------------------
# the run


def run_inclined_plane(cfg: InclinedPlaneConfig, seed: int = 0, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Settle the bodies at the start angle, tilt until each slides; the record as a dict."""
    from demcal.dem import Material, ModelBuilder, Simulation

    wall0 = _time.perf_counter()
    pm, wm = cfg.materials.particle, cfg.materials.wall
    it = cfg.interactions
    centres, radii, bonds, bond_params = body_geometry(cfg)
    n_body, count = len(radii), cfg.body.count
    half = cfg.plate_size_mm * 0.5e-3
    # bodies in a row across the slope (along y), each alone; resting a hair above the plate
    offsets = np.column_stack([np.zeros(count), (np.arange(count) - 0.5 * (count - 1)) * cfg.body.spacing_mm * 1e-3,
                               np.zeros(count)])
    lift = float(np.max(radii)) * 1.01 - float(np.min(centres[:, 2]))
    extent = float(np.max(np.abs(centres[:, :2]))) + float(np.max(radii))
    if np.max(np.abs(offsets[:, 1])) + extent > half:
        raise DemcalError(f"{count} bodies {cfg.body.spacing_mm:g} mm apart do not fit on a {cfg.plate_size_mm:g} mm "
                          "plate; widen plate_size_mm or lower body.count / body.spacing_mm", field="plate_size_mm")

    b = ModelBuilder(gravity=gravity_at(cfg.tilt.start_angle_deg))
    b.add_material(Material(pm.name, pm.density, pm.shear_modulus, pm.poisson_ratio))
    b.add_material(Material(wm.name, wm.density, wm.shear_modulus, wm.poisson_ratio))
    b.set_interaction(pm.name, pm.name, Interaction(it.particle_particle_restitution, it.particle_particle_static_friction,
                                                    it.particle_particle_rolling_friction))
    b.set_interaction(pm.name, wm.name, Interaction(it.particle_wall_restitution, it.particle_wall_static_friction,
                                                    it.particle_wall_rolling_friction))
    from demcal.dem.walls import square_plate_mesh

    plate = square_plate_mesh(2.0 * half, z=0.0, divisions=2)
    b.add_wall("plate", plate.vertices, plate.faces, material=wm.name)
    b.reserve(n_body * count)
    b.reserve_bonds(len(bonds) * count)
    margin = 4.0 * float(np.max(radii)) + 0.01
    b.set_domain((-half - margin, -half - margin, -margin), (half + margin, half + margin, lift + extent + margin))
    model = b.finalize(device=cfg.solver.device)
    dt = cfg.solver.dt or cfg.solver.rayleigh_fraction * rayleigh_time_step(pm.to_material(), float(np.min(radii)))
    sim = Simulation(model, dt=dt, rayleigh_fraction=cfg.solver.rayleigh_fraction, seed=int(seed))
    # placed as a hand would: each body at a random turn about the plate normal (the seed's)
    rng = np.random.default_rng(seed)
    for k in range(count):
        sim.insert_spheres(turned(centres, rng.uniform(0.0, 2.0 * math.pi)) + offsets[k] + (0.0, 0.0, lift), radii,
                           pm.name, body_ids=np.full(n_body, k), bonds=bonds, bond_params=bond_params)

    def body_centres() -> np.ndarray:
        return sim.positions().reshape(count, n_body, 3).mean(axis=1)

    sim.run(cfg.tilt.settle_time_s)
    rest = body_centres()
    threshold = cfg.detect.slide_distance_mm * 1e-3
    angle = cfg.tilt.start_angle_deg
    detected = np.full(count, np.nan)
    moved_at = np.full(count, np.nan)
    slid_at_start = np.max(np.abs(rest[:, 0] - (offsets[:, 0] + centres[:, 0].mean()))) > threshold
    step_angle = cfg.tilt.rate_deg_s * cfg.solver.check_interval_s
    while not slid_at_start and np.any(np.isnan(detected)) and angle < cfg.tilt.max_angle_deg:
        angle = min(angle + step_angle, cfg.tilt.max_angle_deg)
        sim.set_gravity(gravity_at(angle))
        sim.run(cfg.solver.check_interval_s)
        downhill = body_centres()[:, 0] - rest[:, 0]
        new = np.isnan(detected) & (downhill > threshold)
        detected[new], moved_at[new] = angle, downhill[new]

    onset = np.array([onset_angle_deg(d, s, cfg.tilt.rate_deg_s) if np.isfinite(d) else np.nan
                      for d, s in zip(detected, moved_at)])
    reason = None
    if slid_at_start:
        reason = (f"the bodies slid while settling at the start angle {cfg.tilt.start_angle_deg:g} deg; "
                  "lower tilt.start_angle_deg")
    elif np.any(np.isnan(detected)):
        reason = (f"{int(np.isnan(detected).sum())} of {count} bodies did not slide up to tilt.max_angle_deg = "
                  f"{cfg.tilt.max_angle_deg:g} deg; raise it (or the friction is above tan(max angle))")
    mean = float(np.mean(onset)) if reason is None else float("nan")
    record = {
        "sliding_angle_deg": mean,
        "detected_angle_deg": float(np.mean(detected)) if reason is None else float("nan"),
        "tan_sliding_angle": math.tan(math.radians(mean)) if reason is None else float("nan"),
        "sliding_angles_deg": [float(x) for x in onset], "detected_angles_deg": [float(x) for x in detected],
        "sliding_angle_sd_deg": float(np.std(onset, ddof=1)) if count > 1 and reason is None else None,
        "why_no_angle": reason,
        "n_bodies": count, "n_spheres": n_body * count, "seed": int(seed), "dt_s": float(sim.dt),
        "step_count": int(sim.step_count), "simulated_time_s": float(sim.time),
        "wall_time_s": _time.perf_counter() - wall0, "config": cfg.name, "device": cfg.solver.device,
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.model_dump(mode="json", exclude_none=True), indent=2))
        (out / "result.json").write_text(json.dumps(_strict(record), indent=2))
    return record


def _strict(record: dict[str, Any]) -> dict[str, Any]:
    """NaN -> None (JSON has no NaN)."""
    def fix(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v
    return {k: fix(v) for k, v in record.items()}


class InclinedPlaneRig(Rig):
    name: ClassVar[str] = "inclined-plane"
    description: ClassVar[str] = "tilting-table test of particle-wall static friction (tan theta = mu_s)"
    config_model = InclinedPlaneConfig
    presets: ClassVar[dict[str, str]] = {}
    responses: ClassVar[dict[str, tuple[str, str]]] = {
        "sliding_angle_deg": ("deg", "plate angle at the onset of sliding (back-extrapolated from the threshold)"),
        "detected_angle_deg": ("deg", "plate angle when the body had slid detect.slide_distance_mm"),
        "tan_sliding_angle": ("1", "tan of the sliding angle: the static friction a lab table reads"),
    }
    default_response: ClassVar[str] = "sliding_angle_deg"

    def load_config(self, reference=None, overrides: Mapping[str, Any] | None = None) -> InclinedPlaneConfig:
        if reference is None:
            data: Mapping[str, Any] = {}
        elif isinstance(reference, Mapping):
            data = reference
        else:
            from demcal.rigs.registry import preset_path

            path = Path(reference)
            if not path.exists() and str(reference).removesuffix(".toml") in self.presets:
                path = preset_path(str(reference))
            data = read_toml(path, what="inclined-plane TOML")
        return config_from_dict(data, overrides)

    def parameter_names(self, config: InclinedPlaneConfig) -> list[str]:
        return list(parameter_paths(config.materials.particle.name, config.materials.wall.name))

    def with_study(self, data: dict[str, Any], materials: Mapping[str, Mapping[str, float]], particle: str,
                   wall: str, templates: list[dict[str, Any]]) -> dict[str, Any]:
        merged = self.with_study_materials(data, materials, particle, wall)
        if templates:  # the study's first template is the body laid on the plate
            first = templates[0]
            body = merged.setdefault("body", {})
            body.update({"kind": "template", "template": first["name"]})
            if first.get("file"):
                body["template_file"] = first["file"]
        return merged

    def run(self, config: InclinedPlaneConfig, params: Mapping[str, float] | None = None, seed: int = 0,
            out_dir: str | Path | None = None, progress: Any = None) -> RigResult:
        config = self.with_params(config, params)
        record = run_inclined_plane(config, seed=seed, out_dir=out_dir)
        responses: dict[str, Response] = {name: self.response(name, record[name]) for name in self.responses}
        it = config.interactions
        parameters = {name: float(getattr(it, path.split(".")[1]))
                      for name, path in parameter_paths(config.materials.particle.name, config.materials.wall.name).items()}
        record["parameters"] = parameters
        return RigResult(rig=self.name, responses=responses, parameters=parameters, seed=int(seed),
                         counts={"n_bodies": record["n_bodies"], "n_spheres": record["n_spheres"],
                                 "step_count": record["step_count"]},
                         timings={"wall_time_s": record["wall_time_s"], "simulated_time_s": record["simulated_time_s"],
                                  "dt_s": record["dt_s"]},
                         files={"result": str(Path(out_dir) / "result.json")} if out_dir is not None else {},
                         record=_strict(record), native=record)
