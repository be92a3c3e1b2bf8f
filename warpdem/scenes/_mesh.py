"""Stand-in for the few parts of trimesh the parametric openers use, for machines without it.

:mod:`warpdem.scenes.openers` builds its meshes with ``trimesh.Trimesh(vertices, faces,
process=False)`` and checks ``is_watertight``, ``is_winding_consistent`` and ``volume``; scenes
then ``copy()``, ``apply_translation()`` and read ``vertices``/``faces``. Where trimesh is not
installed (the GPU machines), openers.py imports this module under the name ``trimesh``, so the
parametric openers still build. Reading mesh files (``load``) needs the real trimesh.
"""
from __future__ import annotations

import numpy as np

from ..errors import ConfigError


class Trimesh:
    """Triangle mesh: ``vertices`` (n, 3) float, ``faces`` (m, 3) int, outward winding."""

    def __init__(self, vertices, faces, process: bool = False) -> None:
        self.vertices = np.array(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.array(faces, dtype=np.int64).reshape(-1, 3)

    def _directed_edges(self) -> np.ndarray:
        f = self.faces
        return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])

    @property
    def is_watertight(self) -> bool:
        """Every undirected edge is shared by exactly two faces."""
        e = np.sort(self._directed_edges(), axis=1)
        _, counts = np.unique(e, axis=0, return_counts=True)
        return bool(len(counts)) and bool(np.all(counts == 2))

    @property
    def is_winding_consistent(self) -> bool:
        """Each directed edge occurs once (its neighbour runs it the other way)."""
        e = self._directed_edges()
        return len(np.unique(e, axis=0)) == len(e)

    @property
    def volume(self) -> float:
        """Enclosed volume (divergence theorem), positive for outward winding."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def copy(self) -> Trimesh:
        return Trimesh(self.vertices, self.faces)

    def apply_translation(self, translation) -> Trimesh:
        self.vertices = self.vertices + np.asarray(translation, dtype=np.float64).reshape(3)
        return self


def load(path, **_kwargs):
    raise ConfigError(f"opener mesh: reading {str(path)!r} needs trimesh, which is not installed here "
                      f"(pip install trimesh); the parametric openers work without it")
