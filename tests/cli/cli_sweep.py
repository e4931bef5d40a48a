"""The bad-input sweep of every `demcal` command: a table of cases, the fixture files they use,
an in-process runner through the console entry point, and a classifier.

    python tests/cli/cli_sweep.py          # prints the counts as JSON (and each case that is not clean)

Each case runs `demcal.cli.main(args)` in a fresh folder and is classified:

- ``clear error``: exit 2, exactly one stderr line, starting ``error:``, containing the expected words,
  not the top-level fallback (``[ValueError; rerun with --debug ...]``), no partial output left;
- ``named warning``: exit 0 and a ``warning:`` line with the expected words;
- ``fallback``: one line, but from the top-level safety net (an exception no check named);
- ``traceback``: an exception escaped ``main`` (what a user sees as a Python traceback);
- ``silent wrong``: exit 0 without the expected warning (a wrong or meaningless result);
- ``unclear``: any other outcome (wrong words, several lines, partial output).

The study cases (`demcal calibrate`, `demcal study status|report|rebuild`) are held to the same rule:
bad study TOMLs, --dask and --dir values, non-finite configs, and each kind of store damage.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import math
import os
import sys
import tempfile
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
FALLBACK_TAG = "rerun with --debug for the traceback"


@dataclass(frozen=True)
class Case:
    id: str
    args: tuple[str, ...]          # "{d}" is the fixture folder
    needle: str                    # words the error / warning line must contain
    expect: str = "error"          # "error" or "warning"
    absent: tuple[str, ...] = ()   # outputs that must not exist afterwards (no partial output)

    def argv(self, d: Path) -> list[str]:
        return [a.replace("{d}", str(d)) for a in self.args]


@dataclass
class Outcome:
    case: Case
    code: int | None
    stdout: str
    stderr: str
    exception: str = ""
    leftovers: list[str] = field(default_factory=list)

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]

    @property
    def verdict(self) -> str:
        if self.exception or "Traceback (most recent call last)" in self.stderr + self.stdout:
            return "traceback"
        lines = self.lines
        if self.case.expect == "warning":
            if self.code == 0 and any(ln.startswith("warning:") and self.case.needle in ln for ln in lines):
                return "named warning"
            return "silent wrong" if self.code == 0 else "unclear"
        if self.code == 0:
            warned = any(ln.startswith("warning:") for ln in lines)
            return "unclear" if warned else "silent wrong"
        if len(lines) == 1 and lines[0].startswith("error:") and FALLBACK_TAG in lines[0]:
            return "fallback"
        if (self.code == 2 and len(lines) == 1 and lines[0].startswith("error:") and self.case.needle in lines[0]
                and not self.leftovers):
            return "clear error"
        return "unclear"


def run_case(case: Case, fixtures: Path, workdir: Path) -> Outcome:
    """`demcal ARGS` in-process through the console entry point, in ``workdir``."""
    from demcal.cli import main

    out, err = io.StringIO(), io.StringIO()
    code: int | None = None
    exception = ""
    old = os.getcwd()
    os.chdir(workdir)
    saved_debug = os.environ.pop("DEMCAL_DEBUG", None)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                if inspect.signature(main).parameters:
                    main(case.argv(fixtures))
                else:  # an older demcal whose main() reads sys.argv (to measure the "before" counts)
                    saved_argv, sys.argv = sys.argv, ["demcal", *case.argv(fixtures)]
                    try:
                        main()
                    finally:
                        sys.argv = saved_argv
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except Exception:  # noqa: BLE001 - escaping main is exactly what the sweep looks for
                exception = traceback.format_exc()
    finally:
        os.chdir(old)
        if saved_debug is not None:
            os.environ["DEMCAL_DEBUG"] = saved_debug
    leftovers = [p for p in case.absent if Path(p.replace("{d}", str(fixtures))).exists()]
    return Outcome(case, code, out.getvalue(), err.getvalue(), exception, leftovers)


# --- fixture files ---------------------------------------------------------------------------------

JUNK = bytes((i * 7919 + 13) % 256 for i in range(4000))  # random-looking bytes with NULs
DENSITY = "sample,mass_g,water_volume_ml,total_volume_ml\n"
COMPRESSION = "diameter_mm,length_mm,force_n,length_change_mm,diameter_change_mm\n"


def cone_pile(angle_deg: float = 32.0, radius: float = 1e-3, base: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Spheres on a cubic lattice filling a cone of the given flank angle on the plate z = 0."""
    d = 2 * radius
    height = base * math.tan(math.radians(angle_deg))
    g = np.arange(-base, base + d, d)
    x, y, z = np.meshgrid(g, g, np.arange(radius, height, d), indexing="ij")
    keep = z <= height - np.hypot(x, y) * math.tan(math.radians(angle_deg))
    pos = np.column_stack([x[keep], y[keep], z[keep]])
    return pos, np.full(len(pos), radius)


def write_fixtures(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    for name in ("binary.csv", "binary.toml", "binary.stl", "binary.npz", "binary.png", "binary.obj"):
        (d / name).write_bytes(JUNK)
    for name in ("folder.csv", "folder.toml", "folder.stl", "folder.npz", "folder.png", "outdir"):
        (d / name).mkdir(exist_ok=True)
    (d / "afile").write_text("a file where a folder is expected\n")
    (d / "latin1.csv").write_bytes((DENSITY + "caf\xe9,1.15,20,21\n").encode("latin-1"))
    (d / "latin1.toml").write_bytes("name = 'caf\xe9'\n".encode("latin-1"))
    (d / "empty.csv").write_text("")
    (d / "empty.toml").write_text("")
    (d / "keyless.toml").write_text("# my rig\n[rig]\n[solver]\n")
    (d / "syntax.toml").write_text("[rig\nlift_speed = 0.2\n")
    (d / "mesh.txt").write_text("not a mesh\n")
    (d / "nan.stl").write_text("solid x\n" + "".join(
        f"facet normal 0 0 1\nouter loop\nvertex {a}\nvertex {b}\nvertex {c}\nendloop\nendfacet\n"
        for a, b, c in (("0 0 0", "1 0 0", "nan 1 0"), ("0 0 0", "0 1 0", "0 0 1"), ("1 0 0", "0 1 0", "0 0 1"),
                        ("0 0 0", "1 0 0", "0 0 1"))) + "endsolid x\n")
    if not (d / "fifo.csv").exists():
        os.mkfifo(d / "fifo.csv")
    (d / "pile.txt").write_text("x,y,z,radius\n")
    # lab sheets
    (d / "mass-1e308.csv").write_text(DENSITY + "1,1e308,20,21\n")
    (d / "dv-1e-13.csv").write_text(DENSITY + "1,1.15,20,20.0000000000001\n")
    (d / "negative-v0.csv").write_text(DENSITY + "1,1.15,-20,21\n")
    (d / "dup-column.csv").write_text("sample,mass_g,mass_g,water_volume_ml,total_volume_ml\n1,1,1.15,20,20.1\n")
    (d / "lead.csv").write_text(DENSITY + "1,11.5,20,21\n")
    (d / "inf-cell.csv").write_text(DENSITY + "1,inf,20,21\n")
    (d / "header-only.csv").write_text(DENSITY)
    (d / "huge-force.csv").write_text(COMPRESSION + "1.5,3,1e300,0.1,0.01\n")
    # piles
    pos, rad = cone_pile()
    header = "x,y,z,radius"
    np.savetxt(d / "pile.csv", np.column_stack([pos, rad]), delimiter=",", header=header, comments="")
    big = rad.copy()
    big[5] = 1e300
    np.savetxt(d / "radius-1e300.csv", np.column_stack([pos, big]), delimiter=",", header=header, comments="")
    (d / "dup-x.csv").write_text("x,y,z,radius,x\n0,0,0,0.001,5\n")
    (d / "nan-position.csv").write_text(header + "\n0,0,nan,0.001\n" + "0,0,0.002,0.001\n" * 20)
    (d / "negative-radius.csv").write_text(header + "\n0,0,0.001,-0.001\n" + "0,0,0.002,0.001\n" * 20)
    (d / "three.csv").write_text(header + "\n0,0,0.001,0.001\n0.002,0,0.001,0.001\n0,0.002,0.001,0.001\n")
    np.savez(d / "objects.npz", positions=np.array([object()], dtype=object))
    # photos
    from PIL import Image

    rng = np.random.default_rng(1)
    Image.fromarray((rng.random((240, 320)) * 255).astype(np.uint8)).save(d / "noise.png")
    # designs and results
    text = (EXAMPLES / "paper-box-behnken.csv").read_text()
    (d / "bbd-1e308.csv").write_text(text.replace("33.21", "1e308"))
    lines = text.splitlines()
    head = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    cols = lines[head].split(",")
    j = cols.index("angle")
    const = [",".join(c if k != j else "30" for k, c in enumerate(ln.split(","))) for ln in lines[head + 1:]]
    (d / "bbd-constant.csv").write_text("\n".join(lines[:head + 1] + const) + "\n")
    return d


def _t(*args: str) -> tuple[str, ...]:
    return tuple(args)


BBD = str(EXAMPLES / "paper-box-behnken.csv")
STEEPEST = str(EXAMPLES / "paper-steepest-ascent.csv")
MESH = str(ROOT / "src" / "demcal" / "data" / "meshes" / "single_bud.stl")

CASES: tuple[Case, ...] = (
    # top level
    Case("top-unknown-command", _t("nosuch"), "No such command"),
    Case("top-unknown-option", _t("--bogus"), "No such option"),
    # demcal lab properties
    Case("lab-binary-csv", _t("lab", "properties", "{d}/binary.csv"), "binary file"),
    Case("lab-latin1-csv", _t("lab", "properties", "{d}/latin1.csv"), "not UTF-8"),
    Case("lab-directory", _t("lab", "properties", "{d}/folder.csv"), "is a directory"),
    Case("lab-missing", _t("lab", "properties", "{d}/missing.csv"), "no such file"),
    Case("lab-empty", _t("lab", "properties", "{d}/empty.csv"), "no header row"),
    Case("lab-header-only", _t("lab", "properties", "{d}/header-only.csv"), "no data rows"),
    Case("lab-mass-1e308", _t("lab", "properties", "{d}/mass-1e308.csv", "--json"), "denser than osmium"),
    Case("lab-dv-1e-13-ml", _t("lab", "properties", "{d}/dv-1e-13.csv"), "denser than osmium"),
    Case("lab-negative-v0", _t("lab", "properties", "{d}/negative-v0.csv"), "water volume before"),
    Case("lab-duplicated-column", _t("lab", "properties", "{d}/dup-column.csv"), "more than once"),
    Case("lab-inf-cell", _t("lab", "properties", "{d}/inf-cell.csv"), "finite number"),
    Case("lab-stiffer-than-diamond", _t("lab", "properties", "{d}/huge-force.csv"), "stiffer than diamond"),
    Case("lab-not-a-lab-sheet", _t("lab", "properties", str(EXAMPLES / "paper-verification.csv")),
         "a density sheet needs"),
    Case("lab-two-density-sheets", _t("lab", "properties", str(EXAMPLES / "lab-density.csv"),
                                      str(EXAMPLES / "lab-density.csv")), "one density sheet"),
    Case("lab-density-of-lead", _t("lab", "properties", "{d}/lead.csv"), "range of agricultural materials",
         expect="warning"),
    # demcal lab repose-photo
    Case("photo-noise-image", _t("lab", "repose-photo", "{d}/noise.png"), "no pile found"),
    Case("photo-binary", _t("lab", "repose-photo", "{d}/binary.png"), "cannot read"),
    Case("photo-directory", _t("lab", "repose-photo", "{d}/folder.png"), "is a directory"),
    Case("photo-bad-shade", _t("lab", "repose-photo", "{d}/noise.png", "--pile", "grey"), "auto, dark or light"),
    Case("photo-scale-inf", _t("lab", "repose-photo", "{d}/noise.png", "--metres-per-pixel", "inf"), "finite"),
    Case("photo-plot-is-a-directory", _t("lab", "repose-photo", "{d}/noise.png", "--plot", "{d}/outdir"),
         "is a directory"),
    # demcal particles
    Case("particles-fill-random-bytes-stl", _t("particles", "fill", "{d}/binary.stl"), "is not an STL"),
    Case("particles-fill-random-bytes-obj", _t("particles", "fill", "{d}/binary.obj"), "cannot read"),
    Case("particles-fill-directory", _t("particles", "fill", "{d}/folder.stl"), "is a directory"),
    Case("particles-fill-not-a-mesh", _t("particles", "fill", "{d}/mesh.txt"), "not a mesh file"),
    Case("particles-fill-contact-factor-0.5", _t("particles", "fill", MESH, "--radius-mm", "0.5",
                                                 "--contact-factor", "0.5"), "bonds no two spheres"),
    Case("particles-fill-radius-inf", _t("particles", "fill", MESH, "--radius-mm", "inf"), "finite number"),
    Case("particles-fill-radius-negative", _t("particles", "fill", MESH, "--radius-mm", "-1"), "finite number > 0"),
    Case("particles-fill-density-inf", _t("particles", "fill", MESH, "--density", "inf"), "--density"),
    Case("particles-fill-unit", _t("particles", "fill", MESH, "--mesh-unit", "km"), "unknown length unit"),
    Case("particles-fill-lattice", _t("particles", "fill", MESH, "--lattice", "fcc"), "unknown lattice"),
    Case("particles-fill-out-directory", _t("particles", "fill", MESH, "--out", "{d}/outdir"), "is a directory"),
    Case("particles-fill-out-suffix", _t("particles", "fill", MESH, "--out", "{d}/t.txt"), "should end in .npz",
         absent=("{d}/t.txt",)),
    Case("particles-builtin-unknown", _t("particles", "builtin", "three_buds"), "unknown built-in template"),
    Case("particles-builtin-png-under-a-file", _t("particles", "builtin", "single_bud", "--out", "{d}/t1.npz",
                                                  "--png", "{d}/afile/p.png"), "--png", absent=("{d}/t1.npz",)),
    Case("particles-builtin-png-unwritable", _t("particles", "builtin", "single_bud", "--out", "{d}/t2.npz",
                                                "--png", "/proc/demcal-sweep/p.png"), "--png", absent=("{d}/t2.npz",)),
    Case("particles-builtin-csv-equals-out", _t("particles", "builtin", "single_bud", "--out", "{d}/t3.npz",
                                                "--csv", "{d}/t3.npz"), "different files", absent=("{d}/t3.npz",)),
    Case("particles-builtin-radius-1e300", _t("particles", "builtin", "single_bud", "--radius-mm", "1e300"),
         "more than twice the single_bud's width 3.8 mm"),
    # a 40 mm sphere on a 3.8 mm bud was one sphere of density 0.37 kg/m^3, reported as a template
    Case("particles-builtin-radius-20-mm", _t("particles", "builtin", "single_bud", "--radius-mm", "20"),
         "--radius-mm: sphere diameter 40 mm is more than twice"),
    Case("particles-builtin-radius-0", _t("particles", "builtin", "single_bud", "--radius-mm", "0"),
         "--radius-mm: must be a finite number of millimetres > 0"),
    Case("particles-info-random-bytes-npz", _t("particles", "info", "{d}/binary.npz"), "not an .npz archive"),
    Case("particles-info-object-npz", _t("particles", "info", "{d}/objects.npz"), "Python objects"),
    Case("particles-info-binary-csv", _t("particles", "info", "{d}/binary.csv"), "binary file"),
    Case("particles-info-directory", _t("particles", "info", "{d}/folder.npz"), "is a directory"),
    Case("particles-info-other-type", _t("particles", "info", "{d}/mesh.txt"), "neither a .npz"),
    Case("particles-info-csv-without-unit", _t("particles", "info", "{d}/three.csv"), "length unit"),
    # demcal measure repose
    Case("measure-binary-csv", _t("measure", "repose", "{d}/binary.csv"), "binary file"),
    Case("measure-random-bytes-npz", _t("measure", "repose", "{d}/binary.npz"), "not an .npz archive"),
    Case("measure-object-npz", _t("measure", "repose", "{d}/objects.npz"), "Python objects"),
    Case("measure-directory", _t("measure", "repose", "{d}/folder.csv"), "is a directory"),
    Case("measure-missing", _t("measure", "repose", "{d}/missing.csv"), "no such file"),
    Case("measure-other-type", _t("measure", "repose", "{d}/pile.txt"), "unknown pile file type"),
    Case("measure-empty-csv", _t("measure", "repose", "{d}/empty.csv"), "is empty"),
    Case("measure-radius-1e300", _t("measure", "repose", "{d}/radius-1e300.csv"), "x the median"),
    Case("measure-duplicated-column", _t("measure", "repose", "{d}/dup-x.csv"), "more than once"),
    Case("measure-nan-position", _t("measure", "repose", "{d}/nan-position.csv"), "non-finite position"),
    Case("measure-negative-radius", _t("measure", "repose", "{d}/negative-radius.csv"), "finite number > 0"),
    Case("measure-too-few-spheres", _t("measure", "repose", "{d}/three.csv"), "at least 10 particles"),
    Case("measure-plot-under-a-file", _t("measure", "repose", "{d}/pile.csv", "--plot", "{d}/afile/side.png"),
         "--plot"),
    Case("measure-plot-unwritable", _t("measure", "repose", "{d}/pile.csv", "--plot", "/proc/demcal-sweep/s.png"),
         "--plot"),
    Case("measure-height-map-directory", _t("measure", "repose", "{d}/pile.csv", "--height-map", "{d}/outdir"),
         "is a directory"),
    Case("measure-height-map-jpg", _t("measure", "repose", "{d}/pile.csv", "--height-map", "{d}/top.jpg"),
         "should end in .png"),
    Case("measure-sectors-0", _t("measure", "repose", "{d}/pile.csv", "--sectors", "0"), "sectors"),
    Case("measure-plate-inf", _t("measure", "repose", "{d}/pile.csv", "--plate-z", "inf"), "plate"),
    # demcal doe
    Case("doe-analyze-binary", _t("doe", "analyze", "{d}/binary.csv", "--factors", "X2", "--response", "y"),
         "binary file"),
    Case("doe-analyze-directory", _t("doe", "analyze", "{d}/folder.csv", "--factors", "X2", "--response", "y"),
         "is a directory"),
    Case("doe-analyze-response-1e308", _t("doe", "analyze", "{d}/bbd-1e308.csv", "--factors", "X2,X3,X5",
                                          "--response", "angle"), "overflow"),
    Case("doe-analyze-constant-response", _t("doe", "analyze", "{d}/bbd-constant.csv", "--factors", "X2,X3,X5",
                                             "--response", "angle"), "same response"),
    Case("doe-analyze-repeated-factor", _t("doe", "analyze", BBD, "--factors", "X2,X2,X5", "--response", "angle"),
         "repeat"),
    Case("doe-analyze-missing-column", _t("doe", "analyze", BBD, "--factors", "X2,X9", "--response", "angle"),
         "no column 'X9'"),
    Case("doe-design-duplicated-factor", _t("doe", "design", "bbd", "--factors",
                                            "X2=0.85:0.95,X2=0.05:0.15,X5=0.65:0.75"), "given twice"),
    Case("doe-design-out-directory", _t("doe", "design", "pb", "--paper", "--out", "{d}/outdir"), "is a directory"),
    Case("doe-design-out-under-a-file", _t("doe", "design", "pb", "--paper", "--out", "{d}/afile/pb.csv"), "--out"),
    Case("doe-design-out-unwritable", _t("doe", "design", "pb", "--paper", "--out", "/proc/demcal-sweep/pb.csv"),
         "--out"),
    Case("doe-design-seed-negative", _t("doe", "design", "pb", "--paper", "--seed", "-1"), "--seed"),
    Case("doe-design-alpha-nan", _t("doe", "design", "ccd", "--factors", "A=0:1,B=0:1", "--alpha", "nan"),
         "finite"),
    Case("doe-design-alpha-empty", _t("doe", "design", "ccd", "--factors", "A=0:1,B=0:1", "--alpha", ""),
         "comma-separated numbers"),
    Case("doe-design-bounds-inf", _t("doe", "design", "bbd", "--factors", "A=0:inf,B=0:1,C=0:1"), "finite"),
    Case("doe-design-bounds-reversed", _t("doe", "design", "bbd", "--factors", "A=1:0,B=0:1,C=0:1"),
         "greater than low"),
    Case("doe-design-steps-nan", _t("doe", "design", "steepest", "--factors", "A=0:1,B=0:1", "--effects", "1,1",
                                    "--steps", "nan,0.1"), "finite"),
    Case("doe-design-pb-7-runs", _t("doe", "design", "pb", "--paper", "--runs", "7"), "multiple of 4"),
    Case("doe-optimize-target-inf", _t("doe", "optimize", BBD, "--factors", "X2,X3,X5", "--response", "angle",
                                       "--target", "inf"), "finite"),
    Case("doe-optimize-zero-confirmation-runs", _t("doe", "optimize", BBD, "--factors", "X2,X3,X5", "--response",
                                                   "angle", "--target", "32.62", "--confirmation-runs", "0"),
         "--confirmation-runs"),
    Case("doe-optimize-negative-starts", _t("doe", "optimize", BBD, "--factors", "X2,X3,X5", "--response", "angle",
                                            "--target", "32.62", "--starts", "-1"), "--starts"),
    Case("doe-verify-alpha-0", _t("doe", "verify", "--values", "32,33,34", "--target", "32.6", "--alpha", "0"),
         "--alpha"),
    Case("doe-verify-values-text", _t("doe", "verify", "--values", "a,b", "--target", "32.6"),
         "comma-separated numbers"),
    Case("doe-verify-one-value", _t("doe", "verify", "--values", "32", "--target", "32.6"), "at least 2"),
    Case("doe-verify-file-and-values", _t("doe", "verify", BBD, "--values", "1,2"), "either"),
    Case("doe-relative-error-target-0", _t("doe", "relative-error", STEEPEST, "--response", "angle", "--target", "0"),
         "non-zero"),
    Case("doe-relative-error-target-nan", _t("doe", "relative-error", STEEPEST, "--response", "angle", "--target",
                                             "nan"), "finite"),
    # demcal repose
    Case("repose-binary-toml", _t("repose", "{d}/binary.toml"), "binary file"),
    Case("repose-latin1-toml", _t("repose", "{d}/latin1.toml"), "not UTF-8"),
    Case("repose-directory-toml", _t("repose", "{d}/folder.toml"), "is a directory"),
    Case("repose-missing-toml", _t("repose", "{d}/missing.toml"), "no such file"),
    Case("repose-empty-toml", _t("repose", "{d}/empty.toml"), "sets no keys"),
    Case("repose-keyless-toml", _t("repose", "{d}/keyless.toml"), "sets no keys"),
    Case("repose-toml-syntax", _t("repose", "{d}/syntax.toml"), "not valid TOML"),
    Case("repose-template-index-99", _t("repose", "repose-tiny", "--set", "particles.templates.99.mass_rate=1"),
         "only 3 entries"),
    Case("repose-seed-negative", _t("repose", "repose-tiny", "--seed", "-1"), "--seed"),
    Case("repose-lift-speed-inf", _t("repose", "repose-tiny", "--set", "rig.lift_speed=inf"), "finite"),
    Case("repose-density-inf", _t("repose", "repose-tiny", "--set", "materials.tea.density=inf"), "finite"),
    Case("repose-time-limit-inf", _t("repose", "repose-tiny", "--set", "phases.rest_time_limit_s=inf"), "finite"),
    Case("repose-time-limit-1e9", _t("repose", "repose-tiny", "--set", "phases.fill_time_limit_s=1e9"),
         "simulated seconds"),
    Case("repose-dt-1", _t("repose", "repose-tiny", "--set", "solver.dt=1"), "Rayleigh step"),
    Case("repose-cylinder-segments-1e9", _t("repose", "repose-tiny", "--set", "rig.cylinder_segments=1000000000"),
         "<= 4096"),
    Case("repose-friction-inf", _t("repose", "repose-tiny", "--set", "tea_tea_static_friction=inf"),
         "finite number"),
    Case("repose-friction-negative", _t("repose", "repose-tiny", "--set", "tea_pvc_static_friction=-0.1"), ">= 0"),
    Case("repose-material-name-injection", _t("repose", "repose-tiny", "--set",
                                              'materials.tea.name="zz\\nshell touch PWNED\\n#"'), "a letter, then"),
    Case("repose-unknown-key", _t("repose", "repose-tiny", "--set", "rig.radius=1"), "unknown override"),
    Case("repose-set-without-equals", _t("repose", "repose-tiny", "--set", "rig.lift_speed"), "KEY=VALUE"),
    Case("repose-set-below-a-value", _t("repose", "repose-tiny", "--set", "rig.lift_speed.x=1"), "unknown override"),
    Case("repose-out-is-a-file", _t("repose", "repose-tiny", "--out", "{d}/afile"), "is a file"),
    Case("repose-out-under-a-file", _t("repose", "repose-tiny", "--out", "{d}/afile/run"), "--out"),
    Case("repose-out-unwritable", _t("repose", "repose-tiny", "--out", "/proc/demcal-sweep/run"), "--out"),
    # sizes that would exhaust the memory or run for hours instead of failing
    Case("particles-fill-radius-1-um", _t("particles", "fill", MESH, "--radius-mm", "0.001"), "lattice columns"),
    Case("particles-fill-nan-vertex", _t("particles", "fill", "{d}/nan.stl"), "non-finite coordinates"),
    Case("doe-design-pb-100000-runs", _t("doe", "design", "pb", "--paper", "--runs", "100000"), "--runs"),
    Case("doe-design-1e6-centre-points", _t("doe", "design", "bbd", "--paper", "--center", "1000000"), "--center"),
    Case("measure-1e8-sectors", _t("measure", "repose", "{d}/pile.csv", "--sectors", "100000000"), "--sectors"),
    Case("repose-1e10-spheres", _t("repose", "repose-paper", "--set", "particles.sphere_radius_mm=0.01", "--set",
                                   "particles.contact_radius_mm=0.012"), "spheres, more than"),
    # not files at all
    Case("lab-fifo", _t("lab", "properties", "{d}/fifo.csv"), "not a regular file"),
    Case("repose-dev-zero", _t("repose", "/dev/zero"), "not a regular file"),
    Case("doe-analyze-response-is-a-factor", _t("doe", "analyze", BBD, "--factors", "X2,X3,X5", "--response", "X2"),
         "also a factor column"),
    # demcal calibrate: the study config, the options, the study folder, all before any run
    Case("study-calibrate-binary-toml", _t("calibrate", "{d}/binary.toml", "--dir", "{d}/s1"), "binary file",
         absent=("{d}/s1",)),
    Case("study-calibrate-latin1-toml", _t("calibrate", "{d}/latin1.toml", "--dir", "{d}/s2"), "not UTF-8",
         absent=("{d}/s2",)),
    Case("study-calibrate-directory-toml", _t("calibrate", "{d}/folder.toml", "--dir", "{d}/s3"), "is a directory",
         absent=("{d}/s3",)),
    Case("study-calibrate-missing-toml", _t("calibrate", "{d}/missing.toml", "--dir", "{d}/s3"), "does not exist",
         absent=("{d}/s3",)),
    Case("study-calibrate-dask-not-a-url", _t("calibrate", "--dask", "not a url", "--dir", "{d}/s4", "--quiet"),
         "--dask: 'not a url' is not HOST:PORT", absent=("{d}/s4",)),
    Case("study-calibrate-dask-http", _t("calibrate", "{d}/study.toml", "--dask", "http://host:8786", "--dir",
                                         "{d}/s4"), "unknown scheme", absent=("{d}/s4",)),
    Case("study-calibrate-dask-port", _t("calibrate", "{d}/study.toml", "--dask", "tcp://host:99999", "--dir",
                                         "{d}/s4"), "port '99999'", absent=("{d}/s4",)),
    Case("study-calibrate-dask-host", _t("calibrate", "{d}/study.toml", "--dask", "tcp://a host:8786", "--dir",
                                         "{d}/s4"), "not a host name", absent=("{d}/s4",)),
    Case("study-calibrate-dir-is-a-file", _t("calibrate", "{d}/study.toml", "--dir", "{d}/afile"), "--dir"),
    Case("study-calibrate-dir-under-a-file", _t("calibrate", "{d}/study.toml", "--dir", "{d}/afile/sub"), "is a file"),
    Case("study-calibrate-dir-unwritable", _t("calibrate", "{d}/study.toml", "--dir", "/proc/demcal-sweep/s"),
         "cannot write"),
    Case("study-calibrate-density-inf", _t("calibrate", "{d}/density-inf.toml", "--dir", "{d}/s5"),
         "materials.tea.density_kg_m3: Input should be a finite number", absent=("{d}/s5",)),
    Case("study-calibrate-density-1e9", _t("calibrate", "{d}/density-1e9.toml", "--dir", "{d}/s5"), "osmium",
         absent=("{d}/s5",)),
    Case("study-calibrate-target-nan", _t("calibrate", "{d}/target-nan.toml", "--dir", "{d}/s5"),
         "target.angle_deg: Input should be a finite number", absent=("{d}/s5",)),
    Case("study-calibrate-replicates-inf", _t("calibrate", "{d}/replicates-inf.toml", "--dir", "{d}/s5"),
         "finite number", absent=("{d}/s5",)),
    Case("study-calibrate-step-size-inf", _t("calibrate", "{d}/step-inf.toml", "--dir", "{d}/s5"),
         "steepest_ascent.step_sizes", absent=("{d}/s5",)),
    Case("study-calibrate-material-name-injection", _t("calibrate", "{d}/material-injection.toml", "--dir",
                                                       "{d}/s5"), "not a valid material name", absent=("{d}/s5",)),
    Case("study-calibrate-particle-material-name", _t("calibrate", "{d}/particle-material.toml", "--dir", "{d}/s5"),
         "study.particle_material", absent=("{d}/s5",)),
    Case("study-calibrate-damaged-store", _t("calibrate", "{d}/study.toml", "--dir", "{d}/mid-way", "--quiet"),
         "is damaged"),
    Case("study-calibrate-store-lost-runs-kept", _t("calibrate", "{d}/study.toml", "--dir", "{d}/zero-with-runs"),
         "this is not a new study"),
    # demcal study status / report / rebuild
    Case("study-status-random-bytes-store", _t("study", "status", "{d}/damaged"), "not an SQLite database"),
    Case("study-report-random-bytes-store", _t("study", "report", "{d}/damaged"), "not an SQLite database"),
    Case("study-status-truncated-store", _t("study", "status", "{d}/truncated"), "truncated"),
    Case("study-report-truncated-store", _t("study", "report", "{d}/truncated"), "truncated"),
    Case("study-status-damaged-mid-way", _t("study", "status", "{d}/mid-way"), "is damaged (PRAGMA quick_check: Page"),
    Case("study-status-overwritten-store", _t("study", "status", "{d}/overwritten"), "overwritten"),
    Case("study-status-zero-byte-store-with-runs", _t("study", "status", "{d}/zero-with-runs"), "is empty, but"),
    Case("study-status-another-database", _t("study", "status", "{d}/foreign"), "not a demcal study store"),
    Case("study-status-no-study", _t("study", "status", "{d}/outdir"), "holds no study"),
    Case("study-report-no-study", _t("study", "report", "{d}/outdir"), "holds no study"),
    Case("study-rebuild-intact-store", _t("study", "rebuild", "{d}/intact"), "is intact"),
    Case("study-rebuild-no-study", _t("study", "rebuild", "{d}/outdir"), "holds no study"),
    Case("study-rebuild-a-file", _t("study", "rebuild", "{d}/afile"), "is not a folder"),
)


def _study_toml(material: str = "tea", density: str = "851.4", target: str = "angle_deg = 32.62",
                extra: str = "", particle: str = "") -> str:
    factors = "".join(f'\n[[factors]]\nname = "{n}"\nlow = {lo}\nhigh = {hi}\n' for n, lo, hi in (
        ("tea_tea_restitution", 0.01, 0.09), ("tea_tea_static_friction", 0.8, 1.0),
        ("tea_tea_rolling_friction", 0.01, 0.2), ("tea_pvc_restitution", 0.01, 0.2),
        ("tea_pvc_static_friction", 0.6, 0.8), ("tea_pvc_rolling_friction", 0.01, 0.05)))
    return (f'runner = "demcal.study.runners:planted_response"\n\n[study]\nname = "sweep"\n{particle}\n'
            f'[materials.{material}]\ndensity_kg_m3 = {density}\nshear_modulus_pa = 3.3e6\npoisson_ratio = 0.4\n\n'
            '[materials.pvc]\ndensity_kg_m3 = 1200.0\nshear_modulus_pa = 1.8e10\npoisson_ratio = 0.45\n\n'
            f'[target]\n{target}\n{extra}{factors}')


def _fake_store(directory: Path, runs: int = 40) -> None:
    """A genuine study store with runs, a stage and meta rows (and their run folders)."""
    from demcal.study.store import StudyStore

    with StudyStore(directory) as store:
        for i in range(runs):
            run_id = f"{i:04d}" + "ab" * 14
            store.mark_queued(run_id, stage="screening", point=i + 1, replicate=0, param_hash="h" * 64,
                              params={"tea_tea_static_friction": 0.8 + i / 1000}, seed=i,
                              out_dir=f"runs/screening/p{i + 1:03d}-r0-{run_id[:8]}")
            store.record_finished(run_id, result={"angle_deg": 30.0 + i / 10, "note": "x" * 200},
                                  started_at=1.0 + i, finished_at=2.0 + i, wall_time_s=1.0, engine_version="e",
                                  host="h")
            (directory / "runs" / "screening" / f"p{i + 1:03d}-r0-{run_id[:8]}").mkdir(parents=True, exist_ok=True)
        store.save_stage("screening", 0, "done", {"significant": ["tea_tea_static_friction"], "runs": []})
        store.set_meta("status", "running")


def add_study_fixtures(d: Path) -> None:
    import random
    import shutil
    import sqlite3
    from contextlib import closing

    (d / "damaged").mkdir(exist_ok=True)
    (d / "damaged" / "study.sqlite").write_bytes(JUNK)
    (d / "study.toml").write_text(_study_toml())
    (d / "density-inf.toml").write_text(_study_toml(density="inf"))
    (d / "density-1e9.toml").write_text(_study_toml(density="1e9"))
    (d / "target-nan.toml").write_text(_study_toml(target="angle_deg = nan"))
    (d / "replicates-inf.toml").write_text(_study_toml(target="replicates_deg = [32.1, inf, 33.0]"))
    (d / "step-inf.toml").write_text(_study_toml(extra="\n[steepest_ascent]\nstep_sizes = {tea_tea_static_friction = inf}\n"))
    (d / "material-injection.toml").write_text(_study_toml(material='"zz\\nshell touch PWNED\\n#"'))
    (d / "particle-material.toml").write_text(_study_toml(particle='particle_material = "tea leaf"'))
    intact = d / "intact"
    if not intact.exists():
        _fake_store(intact)
        with closing(sqlite3.connect(intact / "study.sqlite", isolation_level=None)) as conn:
            conn.execute("VACUUM")  # no free pages: damage below lands on records
    for name in ("truncated", "mid-way", "overwritten", "zero-with-runs", "foreign"):
        if not (d / name).exists():
            shutil.copytree(intact, d / name)
    store = lambda name: d / name / "study.sqlite"  # noqa: E731
    size = store("intact").stat().st_size
    os.truncate(store("truncated"), size // 2)
    data = bytearray(store("intact").read_bytes())
    page = size // 4096 // 2
    data[page * 4096:(page + 1) * 4096] = bytes(random.Random(3).randrange(256) for _ in range(4096))
    store("mid-way").write_bytes(bytes(data))
    store("overwritten").write_text("sample,mass_g\n1,1.15\n")
    store("zero-with-runs").write_bytes(b"")
    store("foreign").unlink()
    with closing(sqlite3.connect(store("foreign"))) as conn, conn:
        conn.execute("CREATE TABLE readings (mass_g REAL)")


def sweep(cases=CASES) -> list[Outcome]:
    with tempfile.TemporaryDirectory(prefix="demcal-sweep-") as tmp:
        fixtures = write_fixtures(Path(tmp) / "files")
        add_study_fixtures(fixtures)
        outcomes = []
        for i, case in enumerate(cases):
            work = Path(tmp) / f"run{i}"
            work.mkdir()
            outcomes.append(run_case(case, fixtures, work))
        return outcomes


GROUPS = ("lab", "particles", "measure", "doe", "study")


def command_of(case: Case) -> str:
    """``demcal lab properties``, ``demcal repose``, ``demcal`` (top level) for a case."""
    first = case.args[0] if case.args else ""
    if first in GROUPS and len(case.args) > 1:
        return f"demcal {first} {case.args[1]}"
    return f"demcal {first}" if first in ("repose", "calibrate") else "demcal"


def counts(outcomes: list[Outcome]) -> dict:
    tally = lambda verdict: sum(o.verdict == verdict for o in outcomes)  # noqa: E731
    return {
        "cases": len(outcomes),
        "cases_per_command": {c: sum(command_of(o.case) == c for o in outcomes)
                              for c in sorted({command_of(o.case) for o in outcomes})},
        "clear_errors": tally("clear error"),
        "named_warnings": tally("named warning"),
        "tracebacks": tally("traceback"),
        "fallback_lines": tally("fallback"),
        "silent_wrong_results": tally("silent wrong"),
        "unclear": tally("unclear"),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "src"))
    results = sweep()
    for o in results:
        if o.verdict not in ("clear error", "named warning"):
            print(f"{o.case.id}: {o.verdict} (exit {o.code}) {o.stderr.strip()[:300]} {o.exception[-300:]}",
                  file=sys.stderr)
    print(json.dumps(counts(results), indent=2))
