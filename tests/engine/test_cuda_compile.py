"""Every kernel of the engine compiles for an H100 (sm_90) with NVRTC, which Warp's wheel
carries even where no GPU or driver is present: code that only the CUDA backend builds (tile
reductions, the pair kernel's register cap, uint8 flags, the sparse-block launches) is thus
compiled in CI too. Whether it runs correctly is for the GPU-marked tests."""
import re

import pytest
import warp as wp

from warpdem.kernels import bodies, bonds, broadphase, contact, grid, integration
from warpdem.kernels.contact_laws import LAW_HERTZ_MINDLIN, LAW_HYSTERETIC_SPRING, LAW_JKR


def _nvrtc_archs() -> set:
    wp.init()
    from warp._src import context  # no public query of NVRTC's architectures in Warp 1.19

    return set(getattr(context.runtime, "nvrtc_supported_archs", None) or ())


def _forward_entry(ptx_text: str, kernel: str) -> str:
    """The PTX of ``kernel``'s forward entry (the one launched; a module also holds the adjoint's)."""
    start = re.search(rf"\.entry \w*{kernel}_\w+_cuda_kernel_forward\(", ptx_text).start()
    end = ptx_text.find(".entry", start + 1)
    return ptx_text[start:end if end > 0 else len(ptx_text)]


@pytest.fixture(scope="module")
def bond_kernel_ptx(tmp_path_factory) -> str:
    """The bond kernel's forward entry for sm_90, compiled once for the tests that read it."""
    (ptx,) = wp.compile_aot_module(bonds, arch=90, module_dir=tmp_path_factory.mktemp("bonds"), use_ptx=True)
    return _forward_entry(ptx.read_text(), "compute_bond_forces")


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_every_kernel_module_compiles_for_sm90(tmp_path):
    laws = frozenset({LAW_HERTZ_MINDLIN, LAW_JKR, LAW_HYSTERETIC_SPRING})
    modules = [bodies, bonds, broadphase, contact, grid, integration,
               contact.contact_kernel(laws, False).module, contact.contact_kernel(laws, True).module,
               contact.mesh_contact_kernel(laws).module]
    for module in modules:
        built = wp.compile_aot_module(module, arch=90, module_dir=tmp_path, use_ptx=True)
        assert built and all(p.stat().st_size > 0 for p in built)


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_rebuild_kernel_is_not_unrolled(tmp_path):
    """Unrolled, the 3 x 3 cell columns put nine copies of the mover's code (each with its
    atomics) in the rebuild kernel, which then runs 2.8x slower on an H100 (benchmarks/profile_step.py);
    the CPU cannot show it. One copy has one atomic (a resting row's count)."""
    (ptx,) = wp.compile_aot_module(broadphase, arch=90, module_dir=tmp_path, use_ptx=True)
    body = _forward_entry(ptx.read_text(), "rebuild_contact_list")
    atomics = len(re.findall(r"^\s*atom\.", body, flags=re.M))
    assert atomics <= 1, f"{atomics} atomic instructions in the rebuild kernel: its loops are unrolled again"


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_pairs_once_add_wrenches_by_vector_reductions(tmp_path):
    """On sm_90 the pair kernel that evaluates each pair once adds a wrench (force and torque,
    six floats) to a particle with one 16-byte and one 8-byte vector reduction, in either order by
    the wrench's alignment (kernels.contact.add_wrench): two wrenches per pair loop (the
    partner's, the particle's own), each written out for both alignments; none gathering."""
    laws = frozenset({LAW_HERTZ_MINDLIN})
    reductions = {}
    for pairs_once in (True, False):
        (ptx,) = wp.compile_aot_module(contact.contact_kernel(laws, pairs_once).module, arch=90,
                                       module_dir=tmp_path / str(pairs_once), use_ptx=True)
        entry = _forward_entry(ptx.read_text(), "compute_contact_forces")
        reductions[pairs_once] = (entry.count("red.global.add.v4.f32"), entry.count("red.global.add.v2.f32"))
    assert reductions == {True: (4, 4), False: (0, 0)}


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_bonds_held_once_add_wrenches_by_vector_reductions(bond_kernel_ptx):
    """The bond kernel adds a bond's share to the partner, and the holder's sum to itself, with
    the pair kernel's vector reductions (kernels.contact.add_wrench): a 16-byte and an 8-byte one
    per wrench, for each of the two alignments."""
    entry = bond_kernel_ptx
    assert (entry.count("red.global.add.v4.f32"), entry.count("red.global.add.v2.f32")) == (4, 4)


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_bond_state_moves_in_16_byte_accesses(bond_kernel_ptx):
    """The bond kernel reads the two spheres and a bond's state (two halves) with 16-byte vector
    loads and stores the state with two 16-byte stores (kernels.bonds.load_bond_state; on an
    H100 these and the wrench's vector reductions take the bond kernel from 0.43 to 0.33 ms,
    benchmarks/probe_bond_kernel.py)."""
    entry = bond_kernel_ptx
    assert (entry.count("ld.global.v4.f32"), entry.count("st.global.v4.f32")) == (4, 2)


@pytest.mark.skipif(90 not in _nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")
def test_packed_particle_data_moves_in_16_byte_accesses(tmp_path):
    """The pair kernel reads a particle's sphere and properties, its partner's, and a contact's
    history (pairs and planes) with 16-byte vector loads, and stores the history with 16-byte
    stores; integration moves sphere and properties so too (kernels.packed; on an H200 the pair
    kernel runs 1.12x faster than with Warp's scalar accesses, benchmarks/profile_step.py)."""
    (ptx,) = wp.compile_aot_module(contact.contact_kernel(frozenset({LAW_HERTZ_MINDLIN}), True).module, arch=90,
                                   module_dir=tmp_path / "pairs", use_ptx=True)
    pairs = _forward_entry(ptx.read_text(), "compute_contact_forces")
    assert (pairs.count("ld.global.v4.f32"), pairs.count("st.global.v4.f32")) == (6, 2)
    (ptx,) = wp.compile_aot_module(integration, arch=90, module_dir=tmp_path / "integration", use_ptx=True)
    step = _forward_entry(ptx.read_text(), "integrate_particles")
    assert (step.count("ld.global.v4.f32"), step.count("st.global.v4.f32")) == (2, 1)
