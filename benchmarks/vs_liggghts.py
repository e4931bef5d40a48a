#!/usr/bin/env python
"""demcal vs LIGGGHTS-PUBLIC 3.8 on the same settling bed, one core each, back to back.

The case is exactly benchmarks/throughput.py's (same initial positions, written to a
LIGGGHTS data file; same materials, dt, steps). LIGGGHTS runs serially (no MPI) with
``pair_style gran model hertz tangential history rolling_friction cdt`` and primitive
plane walls (``fix wall/gran ... primitive``) where demcal uses a 10-triangle box mesh;
LIGGGHTS' own loop time (``Loop time of ...``) is used, which, like demcal's timing,
excludes set-up. The demcal side runs in a subprocess per N (as in throughput.py).

    python benchmarks/vs_liggghts.py --sizes 10000 50000 --steps 1000

prints JSON: per N both rates (particle-steps/s; with ``--repeats k`` the two codes alternate k
times and the best and the median of each are reported; also per CPU second: demcal's process
time of the timed steps, LIGGGHTS' process CPU time less that of the same deck with one timed
step, so a shared machine's load cancels), contacts per particle at the end for
both (counted from final positions by the same k-d tree function), and the ratio
demcal / LIGGGHTS (> 1: demcal faster). Needs ``liggghts`` on PATH (Debian package
``liggghts``: ``apt-get install -y liggghts``).

Rolling friction: demcal follows EDEM (torque mu_r |Fn| R_i, R_i the centre-to-contact
distance), LIGGGHTS' cdt uses the effective radius R* (half of R between equal spheres), so
the particle-particle coefficient is doubled in the deck to give the same torque.

LIGGGHTS pitfalls handled here: restitution must be > 0.05 strictly (0.0501 is used on
both sides), random seeds must be primes > 10000 (none is needed: the data file carries
the positions), ``newton off`` and ``communicate single vel yes`` for granular pairs; ``hard_particles yes``
because LIGGGHTS refuses Young's moduli > 1 GPa in SI units without it (PVC: 52 GPa).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import throughput as tp  # noqa: E402

LIGGGHTS_NAMES = ("liggghts", "lmp_serial", "lmp_auto")


def find_liggghts() -> str:
    for name in LIGGGHTS_NAMES:
        path = shutil.which(name)
        if path:
            return path
    raise SystemExit("LIGGGHTS not found on PATH (tried %s); install it: apt-get install -y liggghts"
                     % ", ".join(LIGGGHTS_NAMES))


# E = 2 G (1 + nu): LIGGGHTS takes Young's modulus
def youngs_modulus(mat: dict) -> float:
    return 2.0 * mat["shear_modulus"] * (1.0 + mat["poisson_ratio"])


def write_data_file(path: Path, positions: np.ndarray, radius: float, density: float,
                    lower: np.ndarray, upper: np.ndarray, n_types: int = 2) -> None:
    """LAMMPS/LIGGGHTS data file, atom_style granular: id type diameter density x y z."""
    n = positions.shape[0]
    with open(path, "w") as fh:
        fh.write("LIGGGHTS data file written by demcal benchmarks\n\n")
        fh.write(f"{n} atoms\n{n_types} atom types\n\n")
        fh.write(f"{lower[0]:.9g} {upper[0]:.9g} xlo xhi\n{lower[1]:.9g} {upper[1]:.9g} ylo yhi\n")
        fh.write(f"{lower[2]:.9g} {upper[2]:.9g} zlo zhi\n\nAtoms\n\n")
        ids = np.arange(1, n + 1)
        block = np.column_stack([ids, np.ones(n), np.full(n, 2 * radius), np.full(n, density), positions])
        np.savetxt(fh, block, fmt=["%d", "%d", "%.9g", "%.9g", "%.12g", "%.12g", "%.12g"])


# EDEM (demcal) rolling friction type A: tau = mu_r |Fn| R_i (R_i: centre to contact, = R for equal
# spheres); LIGGGHTS cdt (Ai et al. 2011 model A): tau = mu_r |Fn| R* with R* = R_i R_j/(R_i + R_j),
# = R/2 between equal spheres and = R against a wall. The same torque needs mu_r x 2 particle-particle.
EDEM_TO_LIGGGHTS_ROLLING_PARTICLE = 2.0
EDEM_TO_LIGGGHTS_ROLLING_WALL = 1.0


def material_block(tea: dict, wall: dict, tea_tea: dict, tea_wall: dict) -> str:
    """fix property/global lines for two atom types (1 = particles, 2 = wall material).

    Rolling friction coefficients are given in demcal's (EDEM's) convention and converted so that
    LIGGGHTS applies the same torque between equal spheres (see EDEM_TO_LIGGGHTS_ROLLING_*)."""
    def pair(key):
        a, b = tea_tea[key], tea_wall[key]
        if key == "rolling_friction":
            a, b = a * EDEM_TO_LIGGGHTS_ROLLING_PARTICLE, b * EDEM_TO_LIGGGHTS_ROLLING_WALL
        return f"2 {a:.6g} {b:.6g} {b:.6g} {b:.6g}"
    for inter in (tea_tea, tea_wall):
        if inter["restitution"] <= 0.05:
            raise ValueError("LIGGGHTS needs restitution > 0.05 strictly")
    return "\n".join([
        f"fix m1 all property/global youngsModulus peratomtype {youngs_modulus(tea):.9g} {youngs_modulus(wall):.9g}",
        f"fix m2 all property/global poissonsRatio peratomtype {tea['poisson_ratio']:.6g} {wall['poisson_ratio']:.6g}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair {pair('restitution')}",
        f"fix m4 all property/global coefficientFriction peratomtypepair {pair('static_friction')}",
        f"fix m5 all property/global coefficientRollingFriction peratomtypepair {pair('rolling_friction')}",
    ])


PAIR_MODEL = "model hertz tangential history rolling_friction cdt"


def bed_deck(data_file: str, steps: int, warmup: int, dump_file: str, lower, upper, skin: float) -> str:
    walls = [("zlo", "zplane", lower[2]), ("xlo", "xplane", lower[0]), ("xhi", "xplane", upper[0]),
             ("ylo", "yplane", lower[1]), ("yhi", "yplane", upper[1])]
    wall_lines = "\n".join(f"fix w_{tag} all wall/gran {PAIR_MODEL} primitive type 2 {plane} {val:.9g}"
                           for tag, plane, val in walls)
    return f"""# settling bed, generated by benchmarks/vs_liggghts.py
atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
hard_particles yes
read_data {data_file}
neighbor {skin:.6g} bin
neigh_modify delay 0
{material_block(tp.TEA, tp.PVC, tp.TEA_TEA, tp.TEA_PVC)}
pair_style gran {PAIR_MODEL}
pair_coeff * *
timestep {tp.DT:.9g}
fix gravi all gravity {tp.GRAVITY:.6g} vector 0.0 0.0 -1.0
{wall_lines}
fix integr all nve/sphere
thermo_style custom step atoms ke
thermo {max(steps, 1)}
run {warmup}
dump dfinal all custom {steps} {dump_file} id x y z radius
dump_modify dfinal sort id
run {steps}
"""


def parse_loop_time(log: str) -> tuple[float, int, int]:
    """The last 'Loop time of T on P procs for S steps with N atoms' line."""
    hits = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", log)
    if not hits:
        raise RuntimeError("no 'Loop time' line in the LIGGGHTS log:\n" + log[-2000:])
    t, procs, steps, atoms = hits[-1]
    return float(t), int(steps), int(atoms)


def read_last_dump_frame(path: Path) -> np.ndarray:
    """Positions (N,3) of the last frame of a LAMMPS custom dump with columns id x y z radius."""
    lines = path.read_text().splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")]
    if not starts:
        raise RuntimeError(f"no ATOMS frame in {path}")
    rows = np.loadtxt(lines[starts[-1] + 1:], ndmin=2)
    rows = rows[np.argsort(rows[:, 0])]
    return rows[:, 1:4]


def run_liggghts_bed(n: int, steps: int, warmup: int, workdir: Path, baseline_cpu_s: float | None = None) -> dict:
    exe = find_liggghts()
    bed = tp.make_bed(n)
    data = workdir / f"bed_{n}.data"
    write_data_file(data, bed.positions, bed.radius, tp.TEA["density"], bed.box_lower, bed.box_upper)
    deck = workdir / f"in.bed_{n}"
    dump = workdir / f"bed_{n}.dump"
    # skin: 0.1 R x 2, the usual LIGGGHTS choice for mono-sized beds
    deck.write_text(bed_deck(data.name, steps, warmup, dump.name, bed.box_lower, bed.box_upper, 0.2 * bed.radius))
    t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([exe, "-in", deck.name, "-echo", "none", "-log", "log.liggghts"], cwd=workdir,
                          capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_process = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise RuntimeError(f"LIGGGHTS failed (rc {proc.returncode}):\n{log[-3000:]}")
    loop, s, atoms = parse_loop_time(log)
    pos = read_last_dump_frame(dump)
    contacts = tp.count_contacts(pos, bed.radius, bed.box_lower, bed.box_upper)
    out = {"engine": "LIGGGHTS", "executable": exe, "n_spheres": n, "n_atoms_end": atoms, "steps": s,
           "warmup_steps": warmup, "dt_s": tp.DT, "wall_time_s": loop, "process_wall_time_s": wall,
           "process_cpu_time_s": cpu_process, "particle_steps_per_s": n * s / loop,
           "time_per_particle_step_s": loop / (n * s), **contacts}
    if baseline_cpu_s is not None:
        # the timed run's CPU time: the process's, less that of the same deck with no timed steps
        out["cpu_time_s"] = max(cpu_process - baseline_cpu_s, 1e-9)
        out["particle_steps_per_cpu_s"] = n * s / out["cpu_time_s"]
    return out


def liggghts_version() -> str:
    exe = find_liggghts()
    with tempfile.TemporaryDirectory() as d:
        Path(d, "in.v").write_text("units si\n")
        out = subprocess.run([exe, "-in", "in.v", "-log", "none"], cwd=d, capture_output=True, text=True)
    first = (out.stdout or out.stderr).strip().splitlines()
    return first[0] if first else "unknown"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000, 200_000])
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--steps-large", type=int, default=None, help="timed steps for sizes >= 100k")
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=1, help="alternate demcal/LIGGGHTS runs this many times per N")
    p.add_argument("--keep", default=None, help="directory to keep the LIGGGHTS decks, data and logs in")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="vs_liggghts_"))
    workdir.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for n in args.sizes:
            steps = args.steps_large if (args.steps_large and n >= 100_000) else args.steps
            # alternate the two codes; on a shared machine the best of the repeats is the least disturbed
            dems, ligs = [], []
            # LIGGGHTS' CPU time of set-up, warm-up and output alone: the same deck with 1 timed step
            baseline = min(run_liggghts_bed(n, 1, args.warmup, workdir)["process_cpu_time_s"] for _ in range(2))
            for _ in range(args.repeats):
                dems.append(tp.run_in_subprocess(n, steps, args.warmup, args.device))
                ligs.append(run_liggghts_bed(n, steps, args.warmup, workdir, baseline))
            dem = max(dems, key=lambda r: r["particle_steps_per_s"])
            lig = max(ligs, key=lambda r: r["particle_steps_per_s"])
            ratio = dem["particle_steps_per_s"] / lig["particle_steps_per_s"]
            med = (float(np.median([r["particle_steps_per_s"] for r in dems]))
                   / float(np.median([r["particle_steps_per_s"] for r in ligs])))
            med_cpu = (float(np.median([r["particle_steps_per_cpu_s"] for r in dems]))
                       / float(np.median([r["particle_steps_per_cpu_s"] for r in ligs])))
            rows.append({"n_spheres": n, "steps": steps, "repeats": args.repeats, "demcal": dem, "liggghts": lig,
                         "demcal_rates_all": [r["particle_steps_per_s"] for r in dems],
                         "liggghts_rates_all": [r["particle_steps_per_s"] for r in ligs],
                         "demcal_cpu_rates_all": [r["particle_steps_per_cpu_s"] for r in dems],
                         "liggghts_cpu_rates_all": [r["particle_steps_per_cpu_s"] for r in ligs],
                         "liggghts_baseline_cpu_s": baseline,
                         "ratio_demcal_over_liggghts": ratio, "ratio_of_medians": med,
                         "ratio_of_medians_cpu": med_cpu, "load_average_1min": os.getloadavg()[0]})
            print(f"# N={n}: demcal {dem['particle_steps_per_s'] / 1e6:.3f} M/s, LIGGGHTS "
                  f"{lig['particle_steps_per_s'] / 1e6:.3f} M/s (best of {args.repeats}), ratio {ratio:.3f}, "
                  f"ratio of medians {med:.3f}; per CPU second: ratio of medians {med_cpu:.3f} "
                  f"(load {os.getloadavg()[0]:.1f})", file=sys.stderr)
    finally:
        if not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps({"benchmark": "settling bed, demcal vs LIGGGHTS, one core each", "liggghts": liggghts_version(),
                      "machine": tp.machine_info(), "results": rows,
                      "demcal_time_per_particle_step_growth": tp.growth([r["demcal"] for r in rows]),
                      "liggghts_time_per_particle_step_growth": tp.growth([r["liggghts"] for r in rows])}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
