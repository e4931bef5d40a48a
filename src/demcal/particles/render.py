"""PNG pictures of a template: spheres (left) and bonds (right), like the paper's Figures 6-7."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from demcal.errors import prepare_output_file, write_atomic
from demcal.particles.template import Template

_COLOURS = ["#7a5c2e", "#9bc53d", "#3f8f29", "#2d6a1f", "#5aa02c", "#1e4d14"]


def render_template(template: Template, path: str | Path, *, dpi: int = 130) -> Path:
    """Write a two-panel top view (spheres to scale coloured by part; bond network) as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection, LineCollection

    c = template.centres * 1e3
    r = template.radii * 1e3
    size = template.bounding_size * 1e3
    aspect = max(size[1], 1e-9) / max(size[0], 1e-9)
    fig, axes = plt.subplots(1, 2, figsize=(11, max(2.2, 5.2 * aspect + 1.0)), constrained_layout=True)
    colours = [_COLOURS[k % len(_COLOURS)] for k in template.part_ids]
    ax = axes[0]
    ax.add_collection(EllipseCollection(2 * r, 2 * r, np.zeros_like(r), offsets=c[:, :2], units="x",
                                        offset_transform=ax.transData, facecolors=colours,
                                        edgecolors="k", linewidths=0.15))
    ax.set_title(f"{template.name}: {template.n_spheres} spheres, r = {r.max():g} mm")
    ax = axes[1]
    segs = c[template.bonds][:, :, :2]
    ax.add_collection(LineCollection(segs, colors="#1f4e79", linewidths=0.5))
    ax.plot(c[:, 0], c[:, 1], ".", ms=1.0, color="#555555")
    ax.set_title(f"{template.n_bonds} bonds (contact radius {template.contact_radius * 1e3:g} mm)")
    lo = (c[:, :2] - r[:, None]).min(axis=0) - 0.5
    hi = (c[:, :2] + r[:, None]).max(axis=0) + 0.5
    for ax in axes:
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    handles = [plt.Line2D([], [], marker="o", ls="", color=_COLOURS[k % len(_COLOURS)], label=n)
               for k, n in enumerate(template.part_names)]
    axes[0].legend(handles=handles, loc="best", fontsize=7, framealpha=0.8)
    path = prepare_output_file(path, field="png")
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return write_atomic(path, buffer.getvalue())
