"""Orchestration of the cell grid of :mod:`warpdem.kernels.grid` (launches only, capturable)."""
from __future__ import annotations

import math

import numpy as np
import warp as wp

from .kernels import grid as k


def _padded(size: int) -> int:
    return max(1, math.ceil(size / k.SCAN_TILE)) * k.SCAN_TILE


class CellGrid:
    """Buckets of particles by cell, rebuilt by :meth:`build` from device launches alone.

    After a build, the particles of bucket b are ``sorted_particles[bucket_start[b] :
    bucket_start[b] + bucket_count[b]]``, their centres and radii ``sorted_sphere`` at the same
    places; ``sorted_particles`` is also a cell order of all particles (neighbours in space are
    near in it)."""

    def __init__(self, particle_count: int, dims: tuple[int, int, int], device: wp.context.Device) -> None:
        if any(d < 4 or d & (d - 1) for d in dims):
            raise ValueError(f"cell grid dims = {tuple(dims)}: each must be a power of two >= 4")
        self.dims = wp.vec3i(*(int(d) for d in dims))
        self.device = device
        buckets = int(np.prod(dims))
        n = particle_count
        self.bucket_count = wp.zeros(_padded(buckets), dtype=wp.int32, device=device)
        self.bucket_start = wp.zeros(_padded(buckets), dtype=wp.int32, device=device)
        self.particle_rank = wp.zeros(n, dtype=wp.int32, device=device)
        self.sorted_particles = wp.zeros(n, dtype=wp.int32, device=device)
        self.sorted_sphere = wp.zeros(n, dtype=wp.vec4, device=device)
        # one (scanned, totals) pair per level of the recursive scan
        self._levels = []
        size = self.bucket_count.size
        while size > k.SCAN_TILE:
            tiles = size // k.SCAN_TILE
            totals = wp.zeros(_padded(tiles), dtype=wp.int32, device=device)
            self._levels.append((totals, wp.zeros(_padded(tiles), dtype=wp.int32, device=device)))
            size = totals.size
        self._last = wp.zeros(k.SCAN_TILE, dtype=wp.int32, device=device)

    def _scan(self, values: wp.array, scanned: wp.array, level: int) -> None:
        tiles = values.size // k.SCAN_TILE
        if level < len(self._levels):
            totals, totals_scanned = self._levels[level]
        else:
            totals, totals_scanned = self._last, None
        wp.launch_tiled(k.scan_tiles, dim=[tiles], inputs=[values], outputs=[scanned, totals],
                        block_dim=256, device=self.device)
        if totals_scanned is not None:
            self._scan(totals, totals_scanned, level + 1)
            wp.launch(k.add_tile_offsets, dim=scanned.size, inputs=[scanned, totals_scanned], device=self.device)

    def build(self, particle_sphere: wp.array, particle_world: wp.array, cell: float) -> None:
        """Bucket every particle (``particle_sphere``: centre and radius, m) by its cell of edge
        ``cell`` (m)."""
        n = particle_sphere.shape[0]
        self.bucket_count.zero_()
        wp.launch(k.count_cells, dim=n, device=self.device,
                  inputs=[particle_sphere, particle_world, 1.0 / cell, self.dims],
                  outputs=[self.particle_rank, self.bucket_count])
        self._scan(self.bucket_count, self.bucket_start, 0)
        wp.launch(k.scatter_particles, dim=n, device=self.device,
                  inputs=[particle_sphere, particle_world, 1.0 / cell, self.dims, self.particle_rank,
                          self.bucket_start],
                  outputs=[self.sorted_particles, self.sorted_sphere])
        wp.launch(k.order_buckets, dim=self.bucket_count.size, device=self.device,
                  inputs=[self.bucket_start, self.bucket_count], outputs=[self.sorted_particles, self.sorted_sphere])


# buckets of the cell table are 8 bytes each (start, count): at most two per particle, where four
# gave the 4 M-particle bin of benchmarks/bench_soil_bin.py 2.1 (17 of its 306 B/particle on an
# H100); its particles fill about one cell in three
MAX_BUCKETS_PER_PARTICLE = 2


def table_dims(points: np.ndarray, cell: float, particle_count: int) -> tuple[int, int, int]:
    """Buckets per axis (powers of two) for cells of edge ``cell`` (m).

    Enough to cover the extent of ``points`` (m, the particles as built) without two cells
    sharing a bucket, then grown to at least one bucket per particle (doubling the axis the
    particles fill most), so that a bed that spreads beyond where it was built still finds few
    strangers in a bucket; at most ``MAX_BUCKETS_PER_PARTICLE`` buckets per particle (halving
    the longest axis first). Particles outside the covered extent wrap around the table:
    correct, at the cost of extra candidates."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    extent = p.max(axis=0) - p.min(axis=0) if len(p) else np.zeros(3)
    cells = extent / cell + 3.0  # +3 cells: the stencil's rims
    # at least 4 per axis, so that the 3 x 3 x 3 cells around any cell fall in 27 different
    # buckets (a query never visits a bucket twice)
    dims = [max(4, 2 ** math.ceil(math.log2(c))) for c in cells]
    while int(np.prod(dims)) < particle_count:
        a = int(np.argmax(cells / np.array(dims)))
        dims[a] *= 2
    budget = max(64, MAX_BUCKETS_PER_PARTICLE * particle_count)
    while int(np.prod(dims)) > budget and max(dims) > 4:
        dims[int(np.argmax(dims))] //= 2
    return dims[0], dims[1], dims[2]


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Insert two zero bits between the low 21 bits of v (for a 3-D Morton code)."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def spatial_order(points: np.ndarray, cell: float) -> np.ndarray:
    """Permutation that puts points (m, (n, 3)) in Morton (Z-curve) order of cells of edge
    ``cell`` (m): particles stored in this order have their neighbours near in memory, which the
    contact kernels read far faster than a random order. The physics does not depend on it."""
    p = np.asarray(points, dtype=np.float64)
    c = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    key = _spread_bits(c[:, 0]) | (_spread_bits(c[:, 1]) << np.uint64(1)) | (_spread_bits(c[:, 2]) << np.uint64(2))
    return np.argsort(key, kind="stable")
