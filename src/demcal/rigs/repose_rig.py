"""The cylinder-lifting repose test behind the Rig contract (an adapter over rigs.repose).

The test itself (phases, factory, measurement) lives in :mod:`demcal.rigs.repose` and its
config in :mod:`demcal.rigs.repose_config`; this module only says what the contract needs:
how a study's materials and templates reach the config, which responses the run measured
(with units) and which contact parameters it used, by their study names.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Mapping

from demcal.dem.materials import pair_parameter_names
from demcal.rigs.contract import Response, Rig, RigResult
from demcal.rigs.repose_config import (BUILTIN_PRESETS, INTERACTION_PARAMETERS, ReposeConfig, load_repose_config,
                                       repose_config_from_dict)

# The paper's mean of the +X and +Y angles: the rig's own record calls it "angle_deg".
_RECORD_KEYS = {"angle_xy_deg": "angle_deg"}


class ReposeRig(Rig):
    name: ClassVar[str] = "repose"
    description: ClassVar[str] = "cylinder-lifting repose test (seed paper section 2.6)"
    config_model = ReposeConfig
    presets: ClassVar[dict[str, str]] = {name: f"data/rigs/{name}.toml" for name in BUILTIN_PRESETS}
    responses: ClassVar[dict[str, tuple[str, str]]] = {
        "angle_xy_deg": ("deg", "repose angle, mean of the +X and +Y directions (the paper's reading)"),
        "angle_x_deg": ("deg", "repose angle along +X"),
        "angle_y_deg": ("deg", "repose angle along +Y"),
        "angle_all_round_deg": ("deg", "repose angle, mean over the azimuthal sectors"),
        "angle_cone_deg": ("deg", "repose angle, mean over the wedges of the fitted cone (whole surface)"),
        "angle_level_deg": ("deg", "repose angle of the equal-area profile (whole surface)"),
    }
    default_response: ClassVar[str] = "angle_xy_deg"
    material_roles: ClassVar[tuple[str, str]] = ("tea", "pvc")  # the config's sections, named before other materials
    # names an older study config may give its response by (runner_options.response)
    response_aliases: ClassVar[dict[str, str]] = {"angle_deg": "angle_xy_deg"}

    def load_config(self, reference=None, overrides: Mapping[str, Any] | None = None) -> ReposeConfig:
        if isinstance(reference, Mapping):
            return repose_config_from_dict(reference, overrides)
        return load_repose_config(reference, overrides)

    def config_to_dict(self, config: ReposeConfig) -> dict[str, Any]:
        return config.to_toml_dict()

    def parameter_names(self, config: ReposeConfig) -> list[str]:
        particle, wall = config.materials.tea.name, config.materials.pvc.name
        return pair_parameter_names(particle, (particle, wall))

    def with_study(self, data: dict[str, Any], materials: Mapping[str, Mapping[str, float]], particle: str,
                   wall: str, templates: list[dict[str, Any]]) -> dict[str, Any]:
        """The study's particle material fills the ``tea`` role, its wall material the ``pvc`` role
        (names and, where the study gives them, values); its templates replace the rig's."""
        merged = self.with_study_materials(data, materials, particle, wall)
        if templates:
            merged.setdefault("particles", {})["kind"] = "templates"
            merged["particles"]["templates"] = [dict(t) for t in templates]
        return merged

    def run(self, config: ReposeConfig, params: Mapping[str, float] | None = None, seed: int = 0,
            out_dir: str | Path | None = None, progress: Any = None) -> RigResult:
        from demcal.rigs.repose import run_repose_test

        config = self.with_params(config, params)
        native = run_repose_test(config, seed=seed, out_dir=out_dir, progress=progress)
        record = dict(native.to_dict())
        for name, key in _RECORD_KEYS.items():
            record[name] = record.pop(key)
        responses: dict[str, Response] = {
            name: self.response(name, record[name]) for name in self.responses if name in record}
        # the six parameters under the names of this config's materials (tea_pvc_*, maize_steel_*, ...)
        study_names = dict(zip(INTERACTION_PARAMETERS, self.parameter_names(config)))
        parameters = {study_names.get(k, k): float(v) for k, v in native.parameters.items()}
        record["parameters"] = parameters
        pictures = tuple(sorted(p.name for p in Path(out_dir).glob("*.png"))) if out_dir is not None else ()
        return RigResult(
            rig=self.name, responses=responses, parameters=parameters, seed=int(seed),
            counts={"n_particles": native.n_particles, "n_bodies": native.n_bodies, "step_count": native.step_count,
                    "lost_spheres": native.lost_spheres, "intact_bonds": native.intact_bonds,
                    "broken_bonds": native.broken_bonds},
            timings={"wall_time_s": native.wall_time_s, "simulated_time_s": native.simulated_time_s, "dt_s": native.dt},
            pictures=pictures, files=dict(native.files), record=record, native=native)
