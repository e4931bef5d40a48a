"""Every Warp module of the engine compiles for CUDA (sm_80: A100, sm_90: H100) on a machine without
a GPU, and the kernels a GPU run spends its time in fit a register budget (issues 12 and 15)."""

from __future__ import annotations

import pytest
import warp as wp

from demcal.dem import aot, bonds, contact

# 65536 registers per SM on sm_80/sm_90: <= 128 per thread keeps two 256-thread blocks resident
REGISTER_BUDGET = 128


@pytest.mark.slow
def test_every_engine_module_compiles_for_sm80_and_sm90(tmp_path):
    modules = aot.engine_modules()
    # the fixed modules, every rolling model's specialisation, the integrator and the bond kernels
    assert {"contact", "bonds", "neighbours", "contact_gather_C_all", "contact_gather_cdt_all",
            "integrate_all", "bonds_gather_damped"} <= set(modules)
    out = aot.compile_for_cuda(tmp_path, archs=(80, 90), use_ptx=True, modules=modules)
    for name, paths in out.items():
        assert [p.name.rsplit(".", 2)[-2] for p in paths] == ["sm80", "sm90"], name
        for path in paths:
            text = path.read_text()
            assert ".target sm_" in text and ".entry" in text, name


@pytest.mark.slow
def test_gpu_kernels_fit_the_register_budget(tmp_path):
    wp.init()
    gpu_kernels = {
        "contact, type A": contact.contact_kernel(contact.ROLLING_TYPE_A, False, True, False, False, True, True),
        "contact, type A, energy, float64 sync, wall totals": contact.contact_kernel(
            contact.ROLLING_TYPE_A, True, True, True, True, True, True),
        "contact, type C, all options": contact.contact_kernel(contact.ROLLING_TYPE_C, True, True, True, True, True, True),
        "contact, cdt, all options": contact.contact_kernel(contact.ROLLING_CDT, True, True, True, True, True, True),
        "bonds, gather, damped": bonds.bond_kernel(True, True, True),
        "integrate, all options": contact.integrate_kernel(True, True, True, True, True, True),
    }
    counts = {}
    for name, kernel in gpu_kernels.items():
        (cubin,) = wp.compile_aot_module(kernel.module, arch=90, module_dir=str(tmp_path), use_ptx=False)
        (regs,) = aot.register_counts(cubin)
        counts[name] = regs
    print("registers per thread (sm_90):", counts)
    assert all(0 < r <= REGISTER_BUDGET for r in counts.values()), counts
    # fixing the rolling model and the energy tracking at compile time is what keeps the common case lean
    assert counts["contact, type A"] < counts["contact, type A, energy, float64 sync, wall totals"]
