"""Rigs by name: the entry-point group ``demcal.rigs``, and their presets.

demcal's own rigs are declared in its ``pyproject.toml``::

    [project.entry-points."demcal.rigs"]
    repose = "demcal.rigs.repose_rig:ReposeRig"
    inclined-plane = "demcal.rigs.inclined_plane:InclinedPlaneRig"

A user package declares its own the same way (``my-drum = "mypkg.drum:DrumRig"``); after
``pip install`` it is found by ``get_rig("my-drum")``, by ``demcal rig run my-drum`` and by a
study's ``rig = "my-drum"``.

One preset registry: every rig lists its presets (``Rig.presets``), so ``preset_owner("repose-quick")``
says which rig reads it and ``preset_path`` where its TOML is.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import metadata, resources
from pathlib import Path

from demcal.errors import DemcalError
from demcal.rigs.contract import Rig

GROUP = "demcal.rigs"


@lru_cache(maxsize=1)
def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=GROUP)}


def rig_names() -> list[str]:
    """The names of the installed rigs."""
    return sorted(_entry_points())


@lru_cache(maxsize=None)
def get_rig(name: str) -> Rig:
    """The rig registered as ``name`` (an instance), or one DemcalError listing the installed ones."""
    eps = _entry_points()
    if name not in eps:
        installed = ", ".join(rig_names()) or "none (reinstall demcal: pip install -e .)"
        raise DemcalError(f"no rig named {name!r}; installed rigs: {installed}", field="rig")
    rig_class = eps[name].load()
    if not (isinstance(rig_class, type) and issubclass(rig_class, Rig)):
        raise DemcalError(f"entry point {name!r} of group {GROUP!r} is {rig_class!r}, not a demcal.rigs.contract.Rig "
                          "subclass; fix the package that declares it", field="rig")
    return rig_class()


def presets() -> dict[str, str]:
    """Every preset of every installed rig: preset name -> rig name."""
    out: dict[str, str] = {}
    for name in rig_names():
        for preset in get_rig(name).presets:
            out[preset] = name
    return out


def preset_owner(name: str) -> str | None:
    """The rig that reads preset ``name`` (a trailing ``.toml`` is ignored), or None."""
    return presets().get(name.removesuffix(".toml"))


def preset_path(name: str) -> Path:
    """The TOML file of preset ``name`` inside the installed package."""
    name = name.removesuffix(".toml")
    owner = preset_owner(name)
    if owner is None:
        raise DemcalError(f"no preset {name!r}; presets: {', '.join(sorted(presets()))}", field="config")
    return Path(str(resources.files("demcal").joinpath(get_rig(owner).presets[name])))


def resolve(reference: str) -> tuple[Rig, str | None]:
    """A study's or the CLI's rig reference -> (rig, the config reference it reads or None).

    A registered rig name gives that rig with its defaults (None); a preset name gives its rig
    and the preset; anything else is a TOML path, read by the repose rig (the first rig; a TOML
    of another rig is named with ``[rig] kind = "..."`` in a study or ``demcal rig run KIND FILE``).
    """
    if reference in _entry_points():
        return get_rig(reference), None
    owner = preset_owner(reference)
    if owner is not None:
        return get_rig(owner), reference
    return get_rig("repose"), reference
