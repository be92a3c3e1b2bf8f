#!/usr/bin/env python
"""Registers, stack and spills of the pair kernel (or the bond kernel) for sm_90 at several register caps,
without a GPU; JSON out.

Warp's NVRTC writes the kernel's PTX; ``ptxas -v`` (on the PATH, e.g. from a CUDA toolkit) assembles
it at each cap given (0: none). The cap is the PTX's ``.maxnreg`` directive, which ``--registers`` rewrites,
or for a kernel without one ptxas's ``--maxrregcount``.
A ptxas older than NVRTC refuses the newer PTX version; ``--ptx-version`` lowers the version line
to what that ptxas reads. On the development VM that is ptxas 13.0 and ``--ptx-version 9.0``.

    python benchmarks/kernel_registers.py --registers 64 72 80 96 --ptx-version 9.0
    python benchmarks/kernel_registers.py --kernel bond --registers 64 72 80 96 --ptx-version 9.0
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import emit, run_header  # noqa: E402


def ptxas_report(ptx: Path, entry: str, registers: int, ptx_version: str | None) -> dict:
    """ptxas -v's figures for the forward entry (the one launched; a module holds the adjoints'
    too) of the kernel whose name contains ``entry``, capped at ``registers`` (0: uncapped)."""
    text = ptx.read_text().rstrip("\x00\n") + "\n"
    if ptx_version:
        text = re.sub(r"^\.version \d+\.\d+", f".version {ptx_version}", text, flags=re.M)
    # a kernel's own cap is its .maxnreg directive; ptxas's option caps one without
    text = re.sub(r"\.maxnreg \d+\n?", f".maxnreg {registers}\n" if registers else "", text)
    option = ["--maxrregcount", str(registers)] if registers else []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "kernel.ptx"
        src.write_text(text)
        out = subprocess.run(["ptxas", "-arch=sm_90", "-v", *option, str(src), "-o", str(Path(tmp) / "kernel.cubin")],
                             capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"ptxas failed: {out.stderr.strip()[:500]}")
    for block in out.stderr.split("Compiling entry function")[1:]:
        header = block.splitlines()[0]
        if entry not in header or "forward" not in header:
            continue
        numbers = {
            "registers": r"Used (\d+) registers",
            "stack_frame_bytes": r"(\d+) bytes stack frame",
            "spill_store_bytes": r"(\d+) bytes spill stores",
            "spill_load_bytes": r"(\d+) bytes spill loads",
        }
        return {key: int(m.group(1)) for key, pattern in numbers.items() if (m := re.search(pattern, block))}
    raise RuntimeError(f"no entry containing {entry!r} in ptxas's report")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--registers", type=int, nargs="+", default=[64, 72, 80, 96],
                    help="register caps to assemble at, 0 for none (the engine's own cap is always included)")
    ap.add_argument("--kernel", choices=["pair", "bond"], default="pair")
    ap.add_argument("--pairs", choices=["once", "gather"], default="once", help="the pair kernel's scheme")
    ap.add_argument("--ptx-version", default=None, help="rewrite the PTX's .version line to this (e.g. 9.0)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if shutil.which("ptxas") is None:
        print("ptxas is not on the PATH", file=sys.stderr)
        return 2
    wp.config.quiet = True
    wp.init()
    from warpdem.kernels import bonds, contact
    from warpdem.kernels.contact_laws import LAW_HERTZ_MINDLIN

    if args.kernel == "pair":
        kernel = contact.contact_kernel(frozenset({LAW_HERTZ_MINDLIN}), args.pairs == "once")
        name = "pair kernel (Hertz-Mindlin), pairs " + args.pairs
        cap, block = contact.CONTACT_KERNEL_REGISTERS, contact.CONTACT_KERNEL_BLOCK
    else:
        kernel = bonds.compute_bond_forces
        name, cap, block = "bond kernel", bonds.BOND_KERNEL_REGISTERS, bonds.BOND_KERNEL_BLOCK
    with tempfile.TemporaryDirectory() as tmp:
        (ptx,) = wp.compile_aot_module(kernel.module, arch=90, module_dir=tmp, use_ptx=True)
        caps = sorted(set(args.registers) | {cap or 0})
        forward = {str(c): ptxas_report(ptx, f"{kernel.key}_", c, args.ptx_version) for c in caps}
    doc = {
        **run_header(),
        "benchmark": "kernel_registers",
        "kernel": name,
        "arch": "sm_90",
        "engine_cap": cap,
        "engine_block": block,
        "forward_entry_by_cap": forward,
    }
    for cap, r in forward.items():
        print(f"cap {cap}: {r}", file=sys.stderr)
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
