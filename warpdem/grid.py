"""Orchestration of the cell grid of :mod:`warpdem.kernels.grid` (launches only, capturable)."""
from __future__ import annotations

import math

import warp as wp

from .kernels import grid as k


def _padded(size: int) -> int:
    return max(1, math.ceil(size / k.SCAN_TILE)) * k.SCAN_TILE


class CellGrid:
    """Buckets of particles by cell, rebuilt by :meth:`build` from device launches alone.

    After a build, the particles of bucket b are ``sorted_particles[bucket_start[b] :
    bucket_start[b] + bucket_count[b]]``; ``sorted_particles`` is also a cell order of all
    particles (neighbours in space are near in it)."""

    def __init__(self, particle_count: int, dim: int, device: wp.context.Device) -> None:
        self.dim = dim
        self.device = device
        buckets = dim**3
        n = particle_count
        self.bucket_count = wp.zeros(_padded(buckets), dtype=wp.int32, device=device)
        self.bucket_start = wp.zeros(_padded(buckets), dtype=wp.int32, device=device)
        self.particle_bucket = wp.zeros(n, dtype=wp.int32, device=device)
        self.particle_rank = wp.zeros(n, dtype=wp.int32, device=device)
        self.sorted_particles = wp.zeros(n, dtype=wp.int32, device=device)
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

    def build(self, particle_q: wp.array, particle_world: wp.array, cell: float) -> None:
        """Bucket every particle by its cell of edge ``cell`` (m)."""
        n = particle_q.shape[0]
        self.bucket_count.zero_()
        wp.launch(k.count_cells, dim=n, device=self.device,
                  inputs=[particle_q, particle_world, 1.0 / cell, self.dim],
                  outputs=[self.particle_bucket, self.particle_rank, self.bucket_count])
        self._scan(self.bucket_count, self.bucket_start, 0)
        wp.launch(k.scatter_particles, dim=n, device=self.device,
                  inputs=[self.particle_bucket, self.particle_rank, self.bucket_start],
                  outputs=[self.sorted_particles])
