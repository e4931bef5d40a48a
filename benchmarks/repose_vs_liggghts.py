#!/usr/bin/env python
"""Glass-bead cylinder-lifting repose test: demcal's rig vs LIGGGHTS-PUBLIC 3.8 (issue 5).

One case, the same parameters in both codes: mono-sized spheres R 1 mm ("glass beads" with
a reduced shear modulus, as is usual to afford the time step: density 2500 kg/m^3,
G 5 MPa, Poisson 0.25), PVC cylinder and plate (1200 kg/m^3, 18 GPa, 0.45); Hertz-Mindlin
with constant-torque rolling friction. By default both codes run the SAME rolling model,
LIGGGHTS' ``rolling_friction cdt`` (demcal rig config ``solver.rolling_model = "cdt"``: torque
against the pair's relative spin, lever R* = R/2 between equal spheres, R - d/2 against a
wall), with the same coefficients, and without demcal's cap against reversing the relative
spin within a step (``solver.rolling_reversal_cap = false``; ``--rolling-cap`` turns it on;
LIGGGHTS has none). ``--rolling-model A``
runs demcal with EDEM's type A instead (torque against each sphere's own spin, lever R_i) and doubles LIGGGHTS'
particle-particle coefficient so the torque between equal spheres has the same size (the
two models still differ: type A also resists rigid co-rotation, cdt does not);
bead-bead e 0.6, mu_s 0.5, mu_r 0.1; bead-PVC e 0.5, mu_s 0.5, mu_r 0.1; dt 1e-5 s
(13 % of the Rayleigh step). Rig scaled to the bead size: cylinder inner diameter 40 mm,
height 100 mm (64 facets, the SAME triangle mesh in both codes: demcal's rig mesh is
written to an STL for LIGGGHTS' ``fix mesh/surface`` and moved with ``fix move/mesh linear
0 0 0.2``), plate z = 0 (LIGGGHTS: ``wall/gran primitive zplane``), 5000 beads.

Sequence. demcal: ``demcal.rigs.repose.run_repose_test`` (factory fill inside the cylinder,
settle, lift at 0.2 m/s until the cylinder clears the pile top by 5 mm, rest; its own
kinetic-energy criteria). LIGGGHTS: ``insert/pack`` of all beads at once inside the
cylinder (seeds: primes > 10000; benchmark seed k -> the k-th primes after three fixed
bases, see ``liggghts_seeds``), settle for a fixed time, lift by (pile top + 5 mm)
at 0.2 m/s, rest for a fixed time, dump. Both piles are measured by the same function,
``demcal.measure.measure_repose_angle`` (mean of +X and +Y; all round).

    python benchmarks/repose_vs_liggghts.py [--n-spheres 5000] [--rolling-model cdt|A]
        [--seeds 0 1 2 | --seed K] [--skip-demcal] [--skip-liggghts] [--keep DIR]
        [--rolling-friction MU] [--out FILE]

prints JSON with both angles per seed, wall times, and per code the mean and sd over the
seeds of the paper metric (mean of +X/+Y) and of the all-round mean, plus the difference
of means demcal - LIGGGHTS with its standard error sqrt(sd_d^2/n_d + sd_L^2/n_L) (issue 5
target: within 2 deg). Seed k drives both codes (demcal rig seed k; LIGGGHTS insertion
primes of k). All runs go back to back in one invocation, LIGGGHTS then demcal for each
seed (2 shared cores: never in parallel); ``--out`` rewrites the JSON after every run so a
failure keeps what has finished.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:  # keep Warp's start-up banner off stdout (the JSON goes there)
    import warp

    warp.config.quiet = True
except ImportError:  # pragma: no cover
    pass

sys.path.insert(0, str(Path(__file__).resolve().parent))
import vs_liggghts as vl  # noqa: E402

BEAD_RADIUS = 1e-3
BEAD = dict(name="glass", density=2500.0, shear_modulus=5e6, poisson_ratio=0.25)
PVC = dict(name="pvc", density=1200.0, shear_modulus=1.8e10, poisson_ratio=0.45)
BEAD_BEAD = dict(restitution=0.6, static_friction=0.5, rolling_friction=0.1)
BEAD_PVC = dict(restitution=0.5, static_friction=0.5, rolling_friction=0.1)
DT = 1e-5
CYLINDER_DIAMETER_MM, CYLINDER_HEIGHT_MM, CYLINDER_SEGMENTS = 40.0, 100.0, 64
PLATE_SIZE_MM, LIFT_SPEED, CLEARANCE_MM = 220.0, 0.2, 5.0
# LIGGGHTS schedule (fixed durations; demcal uses its kinetic-energy criteria instead)
LIGGGHTS_SETTLE_S, LIGGGHTS_REST_S = 0.45, 0.5
N_SECTORS = 36
# random seeds for LIGGGHTS: primes > 10000 (its requirement)
SEED_TEMPLATE, SEED_DISTRIBUTION, SEED_INSERT = 15485863, 32452843, 49979687


def _is_prime(n: int) -> bool:
    if n < 2 or n % 2 == 0:
        return n == 2
    f = 3
    while f * f <= n:
        if n % f == 0:
            return False
        f += 2
    return True


def _kth_prime_from(base: int, k: int) -> int:
    """base (a prime) for k = 0, else the k-th prime above it."""
    n = base
    for _ in range(k):
        n += 1
        while not _is_prime(n):
            n += 1
    return n


def liggghts_seeds(k: int) -> tuple[int, int, int]:
    """LIGGGHTS seeds (template, distribution, insertion) of benchmark seed k >= 0: the k-th
    primes after the three bases (k = 0: the bases, the seeds of the single-seed runs).
    The bases lie ~17e6 apart, so seeds of different k and roles never coincide."""
    if k < 0:
        raise ValueError(f"seed {k}: use seeds >= 0")
    return tuple(_kth_prime_from(b, k) for b in (SEED_TEMPLATE, SEED_DISTRIBUTION, SEED_INSERT))


def bead_mass() -> float:
    # sphere mass m = rho 4/3 pi R^3
    return BEAD["density"] * 4.0 / 3.0 * math.pi * BEAD_RADIUS ** 3


def repose_config(n_spheres: int, rolling_model: str = "cdt", reversal_cap: bool = False):
    """demcal rig config of the glass-bead case (plain spheres)."""
    from demcal.rigs.repose import ReposeConfig

    total_mass_g = n_spheres * bead_mass() * 1e3
    data = {
        "name": "glass-beads-vs-liggghts",
        "rig": {"cylinder_inner_diameter_mm": CYLINDER_DIAMETER_MM, "cylinder_height_mm": CYLINDER_HEIGHT_MM,
                "cylinder_segments": CYLINDER_SEGMENTS, "plate_size_mm": PLATE_SIZE_MM,
                "lift_speed": LIFT_SPEED, "lift_clearance_mm": CLEARANCE_MM},
        "materials": {"tea": dict(BEAD), "pvc": dict(PVC)},
        "interactions": {
            "tea_tea_restitution": BEAD_BEAD["restitution"], "tea_tea_static_friction": BEAD_BEAD["static_friction"],
            "tea_tea_rolling_friction": BEAD_BEAD["rolling_friction"],
            "tea_pvc_restitution": BEAD_PVC["restitution"], "tea_pvc_static_friction": BEAD_PVC["static_friction"],
            "tea_pvc_rolling_friction": BEAD_PVC["rolling_friction"]},
        "particles": {"kind": "spheres", "total_mass_g": total_mass_g,
                      "spheres": {"radius_mm": BEAD_RADIUS * 1e3, "distribution": "mono",
                                  "mass_rate": total_mass_g * 1e-3 / 0.3}},
        # the plant: a 40 mm slab inside the cylinder's upper part (beads fall <= 95 mm, as in LIGGGHTS)
        "factory": {"region": "box", "height_above_cylinder_mm": -45.0, "box_height_mm": 40.0},
        "phases": {"criterion": "kinetic_energy", "kinetic_energy_per_mass": 1e-4, "fill_time_limit_s": 1.5,
                   "settle_min_time_s": 0.1, "settle_time_limit_s": 1.5, "rest_min_time_s": LIGGGHTS_REST_S,
                   "rest_time_limit_s": 2.0},
        "solver": {"dt": DT, "rolling_model": rolling_model, "rolling_reversal_cap": reversal_cap},
        "measure": {"n_sectors": N_SECTORS},
        "output": {"pictures": False, "vtu": False},
    }
    return ReposeConfig(**data)


def write_ascii_stl(path: Path, vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> None:
    with open(path, "w") as fh:
        fh.write(f"solid {name}\n")
        for f in faces:
            a, b, c = vertices[f[0]], vertices[f[1]], vertices[f[2]]
            n = np.cross(b - a, c - a)
            n = n / (np.linalg.norm(n) or 1.0)
            fh.write(f"facet normal {n[0]:.9g} {n[1]:.9g} {n[2]:.9g}\n outer loop\n")
            for p in (a, b, c):
                fh.write(f"  vertex {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n")
            fh.write(" endloop\nendfacet\n")
        fh.write(f"endsolid {name}\n")


def cylinder_mesh_of_rig(n_spheres: int):
    """The cylinder triangle mesh demcal's rig uses (so both codes see the same facets)."""
    from demcal.rigs.repose import rig_walls

    cyl, _plate = rig_walls(repose_config(n_spheres))
    return np.asarray(cyl.vertices), np.asarray(cyl.faces)


def liggghts_material_block(rolling_model: str) -> str:
    """LIGGGHTS property lines; vs_liggghts.material_block doubles the particle-particle mu_r
    (EDEM type A -> cdt lever conversion), which is only wanted when demcal runs type A."""
    bead_bead = dict(BEAD_BEAD)
    bead_pvc = dict(BEAD_PVC)
    if rolling_model == "cdt":   # same model in both codes: the same coefficients
        bead_bead["rolling_friction"] /= vl.EDEM_TO_LIGGGHTS_ROLLING_PARTICLE
        bead_pvc["rolling_friction"] /= vl.EDEM_TO_LIGGGHTS_ROLLING_WALL
    return vl.material_block(BEAD, PVC, bead_bead, bead_pvc)


def liggghts_deck(n_spheres: int, stl_name: str, dump_name: str, rolling_model: str = "cdt", seed: int = 0) -> str:
    seed_template, seed_distribution, seed_insert = liggghts_seeds(seed)
    r_cyl = CYLINDER_DIAMETER_MM * 0.5e-3
    h_cyl = CYLINDER_HEIGHT_MM * 1e-3
    half_plate = PLATE_SIZE_MM * 0.5e-3
    pair = vl.PAIR_MODEL
    settle_steps = int(round(LIGGGHTS_SETTLE_S / DT))
    rest_steps = int(round(LIGGGHTS_REST_S / DT))
    return f"""# glass-bead repose test, generated by benchmarks/repose_vs_liggghts.py (seed {seed})
atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
hard_particles yes
region domain block {-half_plate:.6g} {half_plate:.6g} {-half_plate:.6g} {half_plate:.6g} -0.005 {2.2 * h_cyl + 0.02:.6g} units box
create_box 2 domain
neighbor {0.2 * BEAD_RADIUS:.6g} bin
neigh_modify delay 0
{liggghts_material_block(rolling_model)}
pair_style gran {pair}
pair_coeff * *
timestep {DT:.9g}
fix gravi all gravity 9.81 vector 0.0 0.0 -1.0
fix cyl all mesh/surface file {stl_name} type 2
fix walls all wall/gran {pair} mesh n_meshes 1 meshes cyl
fix plate all wall/gran {pair} primitive type 2 zplane 0.0
fix pts all particletemplate/sphere {seed_template} atom_type 1 density constant {BEAD['density']:.6g} radius constant {BEAD_RADIUS:.6g}
fix pdd all particledistribution/discrete {seed_distribution} 1 pts 1.0
region fill cylinder z 0 0 {r_cyl - 1.5 * BEAD_RADIUS:.6g} {1.5 * BEAD_RADIUS:.6g} {h_cyl - 1.5 * BEAD_RADIUS:.6g} units box
fix ins all insert/pack seed {seed_insert} distributiontemplate pdd insert_every once overlapcheck yes all_in yes particles_in_region {n_spheres} region fill
fix integr all nve/sphere
compute ztop all reduce max z
thermo_style custom step atoms ke c_ztop
thermo 1000
thermo_modify lost ignore norm no
run {settle_steps}
unfix ins
variable lift_steps equal ceil((c_ztop+{BEAD_RADIUS + CLEARANCE_MM * 1e-3:.6g})/{LIFT_SPEED:.6g}/{DT:.9g})
print "LIFT_STEPS ${{lift_steps}}"
fix lift all move/mesh mesh cyl linear 0.0 0.0 {LIFT_SPEED:.6g}
run ${{lift_steps}}
unfix lift
run {rest_steps}
write_dump all custom {dump_name} id x y z radius
"""


def read_dump(path: Path) -> tuple[np.ndarray, np.ndarray]:
    lines = path.read_text().splitlines()
    start = [i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")][-1]
    rows = np.loadtxt(lines[start + 1:], ndmin=2)
    return rows[:, 1:4], rows[:, 4]


def run_liggghts(n_spheres: int, workdir: Path, rolling_model: str = "cdt", seed: int = 0) -> dict:
    from demcal.measure import measure_repose_angle

    exe = vl.find_liggghts()
    v, f = cylinder_mesh_of_rig(n_spheres)
    write_ascii_stl(workdir / "cylinder.stl", v, f, "cylinder")
    deck = workdir / "in.repose"
    deck.write_text(liggghts_deck(n_spheres, "cylinder.stl", "pile.dump", rolling_model, seed))
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "-in", deck.name, "-echo", "none", "-log", "log.repose"], cwd=workdir,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    log = proc.stdout + proc.stderr
    if proc.returncode != 0 or not (workdir / "pile.dump").exists():
        raise RuntimeError(f"LIGGGHTS failed (rc {proc.returncode}):\n{log[-3000:]}")
    pos, rad = read_dump(workdir / "pile.dump")
    on_plate = pos[:, 2] > -rad
    from demcal.errors import DemcalError
    try:
        m = measure_repose_angle(pos[on_plate], rad[on_plate], plate_z=0.0, n_sectors=N_SECTORS)
    except DemcalError as exc:  # e.g. the beads spread into a layer: no pile to measure
        m = None
        measure_error = str(exc)
    lift = [int(x) for x in __import__("re").findall(r"LIFT_STEPS (\d+)", log)]
    loops = [float(x) for x in __import__("re").findall(r"Loop time of ([0-9.eE+-]+)", log)]
    return {"engine": "LIGGGHTS", "executable": exe, "seed": seed, "liggghts_seeds": list(liggghts_seeds(seed)),
            "n_inserted": int(pos.shape[0]), "n_on_plate": int(on_plate.sum()),
            "angle_deg": float(m.angle_deg) if m else None, "measurement": m.to_dict() if m else measure_error,
            "pile_height_m": float(np.max(pos[on_plate, 2] + rad[on_plate])), "wall_time_s": wall,
            "loop_time_s": sum(loops), "simulated_time_s": LIGGGHTS_SETTLE_S + LIGGGHTS_REST_S + (lift[0] if lift else 0) * DT,
            "lift_steps": lift[0] if lift else None}


def run_demcal(n_spheres: int, seed: int, rolling_model: str = "cdt", reversal_cap: bool = False) -> dict:
    from demcal.rigs.repose import run_repose_test

    cfg = repose_config(n_spheres, rolling_model, reversal_cap)
    res = run_repose_test(cfg, seed=seed)
    d = res.to_dict()
    return {"engine": "demcal", "seed": seed, "rolling_model": rolling_model, "rolling_reversal_cap": reversal_cap, "angle_deg": d["angle_deg"], "n_on_plate": d["n_particles"],
            "n_generated": d["n_bodies"], "wall_time_s": d["wall_time_s"], "simulated_time_s": d["simulated_time_s"],
            "phase_times_s": d["phase_times_s"], "measurement": d["measurement"], "lost_spheres": d["lost_spheres"],
            "dt_s": d["dt_s"]}


def _metrics(run: dict | None) -> tuple[float | None, float | None]:
    """(paper metric: mean of +X/+Y, all-round mean) of one run, None where not measured."""
    if not run or run.get("angle_deg") is None or not isinstance(run.get("measurement"), dict):
        return None, None
    return run["angle_deg"], run["measurement"].get("angle_all_round_deg")


def _stats(values: list[float]) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = int(v.size)
    return {"n": n, "values": v.tolist(), "mean": float(v.mean()) if n else None,
            "sd": float(v.std(ddof=1)) if n > 1 else None}


def summarise(runs: list[dict]) -> dict:
    """Per metric: mean and sd per code, difference of means demcal - LIGGGHTS and its
    standard error sqrt(sd_d^2/n_d + sd_L^2/n_L) (None with fewer than 2 seeds a side)."""
    out = {}
    for i, metric in enumerate(("paper_mean_x_y", "all_round")):
        lg = _stats([_metrics(r.get("liggghts"))[i] for r in runs])
        dm = _stats([_metrics(r.get("demcal"))[i] for r in runs])
        entry = {"liggghts": lg, "demcal": dm, "difference_of_means_deg": None, "difference_se_deg": None,
                 "within_2_deg": None}
        if lg["n"] and dm["n"]:
            diff = dm["mean"] - lg["mean"]
            entry["difference_of_means_deg"] = diff
            entry["within_2_deg"] = bool(abs(diff) <= 2.0)
            if lg["sd"] is not None and dm["sd"] is not None:
                entry["difference_se_deg"] = math.sqrt(dm["sd"] ** 2 / dm["n"] + lg["sd"] ** 2 / lg["n"])
        out[metric] = entry
    return out


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def print_table(runs: list[dict], summary: dict) -> None:
    """Human-readable per-seed angles and the statistics, on stderr (stdout carries the JSON)."""
    err = sys.stderr
    print("# seed | LIGGGHTS +X/+Y mean, all round | demcal +X/+Y mean, all round", file=err)
    for r in runs:
        lp, la = _metrics(r.get("liggghts"))
        dp, da = _metrics(r.get("demcal"))
        print(f"# {r['seed']:4d} | {_fmt(lp):>6} {_fmt(la):>6} | {_fmt(dp):>6} {_fmt(da):>6}", file=err)
    for metric, e in summary.items():
        lg, dm = e["liggghts"], e["demcal"]
        print(f"# {metric}: LIGGGHTS {_fmt(lg['mean'])} (sd {_fmt(lg['sd'])}, n {lg['n']}); demcal "
              f"{_fmt(dm['mean'])} (sd {_fmt(dm['sd'])}, n {dm['n']}); difference "
              f"{_fmt(e['difference_of_means_deg'], '+.2f')} +- {_fmt(e['difference_se_deg'])} (se) deg", file=err)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-spheres", type=int, default=5000)
    p.add_argument("--seed", type=int, default=0, help="one seed (demcal rig seed, LIGGGHTS primes of it)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                   help="several seeds, run one after another (overrides --seed)")
    p.add_argument("--skip-demcal", action="store_true", help="LIGGGHTS side only")
    p.add_argument("--skip-liggghts", action="store_true", help="demcal side only")
    p.add_argument("--keep", default=None, help="keep the LIGGGHTS deck, STL, dump and log here (seed_K/ per seed)")
    p.add_argument("--out", default=None, help="also write the JSON here, rewritten after every run")
    p.add_argument("--rolling-friction", type=float, default=None,
                   help="override mu_r of both pairs (the demcal value), e.g. 0 to compare sliding friction only")
    p.add_argument("--rolling-model", choices=("cdt", "A"), default="cdt",
                   help="demcal's rolling model: cdt = LIGGGHTS' own (default), A = EDEM's type A")
    p.add_argument("--rolling-cap", action="store_true",
                   help="cdt with demcal's cap against reversing the relative spin within a step (the engine's "
                        "default; off here, as in LIGGGHTS)")
    args = p.parse_args(argv)
    seeds = args.seeds if args.seeds is not None else [args.seed]
    if any(k < 0 for k in seeds) or len(set(seeds)) != len(seeds):
        p.error(f"--seeds {seeds}: use distinct seeds >= 0")
    if args.rolling_friction is not None:
        BEAD_BEAD["rolling_friction"] = BEAD_PVC["rolling_friction"] = args.rolling_friction
    out = {"benchmark": "glass-bead cylinder-lifting repose test, demcal vs LIGGGHTS",
           "n_spheres": args.n_spheres, "rolling_model": args.rolling_model, "rolling_reversal_cap": args.rolling_cap,
           "bead_bead": dict(BEAD_BEAD), "bead_pvc": dict(BEAD_PVC), "seeds": seeds, "runs": [], "summary": None}

    def save() -> None:
        out["summary"] = summarise(out["runs"])
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(out, indent=2, default=float))

    for k in seeds:
        run = {"seed": k, "liggghts": None, "demcal": None}
        out["runs"].append(run)
        if not args.skip_liggghts:
            keep = Path(args.keep) / f"seed_{k}" if args.keep else None
            workdir = keep if keep else Path(tempfile.mkdtemp(prefix=f"repose_liggghts_{k}_"))
            workdir.mkdir(parents=True, exist_ok=True)
            try:
                run["liggghts"] = run_liggghts(args.n_spheres, workdir, args.rolling_model, k)
            except Exception as exc:  # keep the other seeds going; the error goes into the JSON
                run["liggghts"] = {"engine": "LIGGGHTS", "seed": k, "angle_deg": None, "error": f"{type(exc).__name__}: {exc}"}
            finally:
                if not keep:
                    shutil.rmtree(workdir, ignore_errors=True)
            print(f"# seed {k}: LIGGGHTS angle {run['liggghts']['angle_deg']} deg "
                  f"({run['liggghts'].get('wall_time_s', 0):.0f} s) {run['liggghts'].get('error', '')}",
                  file=sys.stderr, flush=True)
            save()
        if not args.skip_demcal:
            try:
                run["demcal"] = run_demcal(args.n_spheres, k, args.rolling_model, args.rolling_cap)
            except Exception as exc:  # e.g. no pile to measure
                run["demcal"] = {"engine": "demcal", "seed": k, "angle_deg": None, "error": f"{type(exc).__name__}: {exc}"}
            print(f"# seed {k}: demcal angle {run['demcal']['angle_deg']} deg "
                  f"({run['demcal'].get('wall_time_s', 0):.0f} s) {run['demcal'].get('error', '')}",
                  file=sys.stderr, flush=True)
        lp, dp = _metrics(run["liggghts"])[0], _metrics(run["demcal"])[0]
        if lp is not None and dp is not None:
            run["angle_difference_deg"] = dp - lp
            run["within_2_deg"] = bool(abs(dp - lp) <= 2.0)
        save()
    print_table(out["runs"], out["summary"])
    print(json.dumps(out, indent=2, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
