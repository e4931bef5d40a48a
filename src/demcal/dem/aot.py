"""Ahead-of-time compilation of the engine's Warp modules for CUDA (no GPU needed).

``engine_modules()`` lists every Warp module of ``demcal.dem``: the fixed ones (neighbour
search, clearing, wall motion, the stand-alone bond passes) and the compile-time
specialisations of the contact, bond and integration kernels a run may use (each rolling
model with every option on, the leanest ones, the CPU's scatter forms).
``compile_for_cuda`` compiles them with ``warp.compile_aot_module`` (NVRTC, bundled with
Warp), and ``register_counts`` reads the registers per thread of each kernel from a compiled
cubin (the ``EIATTR_REGCOUNT`` attribute of its ``.nv.info`` section), which fixes how many
blocks of a kernel an SM holds at once.
"""

from __future__ import annotations

import struct
from pathlib import Path

import warp as wp

from demcal.dem import bonds, contact, neighbours


def engine_modules() -> dict[str, object]:
    """name -> Warp module of every kernel module of the engine (specialisations included)."""
    out = {"contact": wp.get_module(contact.__name__), "bonds": wp.get_module(bonds.__name__),
           "neighbours": wp.get_module(neighbours.__name__)}
    for name, model in contact.ROLLING_MODELS.items():
        # the GPU's form (gather, cell order) with every option on
        out[f"contact_gather_{name}_all"] = contact.contact_kernel(model, True, True, True, True, True, True).module
    out["contact_gather_A_lean"] = contact.contact_kernel(contact.ROLLING_TYPE_A, False, True, False, False).module
    out["contact_gather_none_lean"] = contact.contact_kernel(contact.ROLLING_NONE, False, True, False, False).module
    out["contact_scatter_A"] = contact.contact_kernel(contact.ROLLING_TYPE_A, False, False, True, False).module
    out["integrate_all"] = contact.integrate_kernel(True, True, True, True, True, True).module
    out["integrate_lean"] = contact.integrate_kernel(False, False, False, False, False, False).module
    out["bonds_gather_damped"] = bonds.bond_kernel(True, True, True).module
    out["bonds_scatter"] = bonds.bond_kernel(True, False, False).module
    return out


def compile_for_cuda(module_dir, archs=(80, 90), use_ptx: bool = True,
                     modules: dict | None = None) -> dict[str, list[Path]]:
    """Compile the engine's modules for the given CUDA architectures into module_dir."""
    wp.init()
    return {name: wp.compile_aot_module(mod, arch=list(archs), module_dir=str(module_dir), use_ptx=use_ptx)
            for name, mod in (modules or engine_modules()).items()}


def _sections(data: bytes) -> list[tuple[str, int, int]]:
    # (name, offset, size) of the sections of a 64-bit little-endian ELF file
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    heads = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + k * shentsize) for k in range(shnum)]
    strtab = heads[shstrndx][4]

    def name(off: int) -> str:
        return data[strtab + off: data.index(b"\0", strtab + off)].decode()

    return [(name(h[0]), h[4], h[5]) for h in heads]


EIFMT_SVAL = 0x04
EIATTR_REGCOUNT = 0x2F


def register_counts(cubin_path) -> list[int]:
    """Registers per thread of each kernel in a cubin."""
    data = Path(cubin_path).read_bytes()
    counts = []
    for name, off, size in _sections(data):
        if not name.startswith(".nv.info"):
            continue
        p = off
        while p + 4 <= off + size:
            fmt, attr = data[p], data[p + 1]
            if fmt == EIFMT_SVAL:
                length, = struct.unpack_from("<H", data, p + 2)
                if attr == EIATTR_REGCOUNT:
                    counts.append(struct.unpack_from("<II", data, p + 4)[1])
                p += 4 + length
            else:   # EIFMT_NVAL / BVAL / HVAL: a 4-byte record
                p += 4
    return counts
