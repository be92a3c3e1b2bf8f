"""ModelBuilder: collects materials, particles and boundaries, then ``finalize(device)``."""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import warp as wp

from .errors import ConfigError, check_positive, check_range, check_vec3
from .kernels.contact_laws import PairParams
from .kernels.integration import MeshPaths
from .materials import (
    BOND_PARAMETERS,
    CONTACT_LAWS,
    EDEM_JKR_CUTOFF_RATIO,
    Interaction,
    Material,
    check_conventions,
    check_restitution_model,
    damping_ratio,
    default_interaction,
    effective_shear_modulus,
    effective_youngs_modulus,
    hysteretic_spring_stiffness,
    jkr_separation_overlap,
    resting_contact_stiffness,
)
from .model import Model, MotionSegment, rayleigh_time_step
from .shapes import MultiSphereTemplate, contact_inverse_masses, quat_from_matrix

Vec3 = Sequence[float]

_FLOAT32_MAX = float(np.finfo(np.float32).max)


class _ContactInertia(NamedTuple):
    """What one contact on each particle moves, for the time steps (host, float64, N each)."""

    radius: np.ndarray
    """Radius (m)."""
    material: np.ndarray
    """Material id."""
    normal: np.ndarray
    """Largest inverse effective mass along a contact normal (1/kg): 1/m of a free sphere, its
    body's for a component (:func:`~warpdem.shapes.contact_inverse_masses`); 0 if fixed."""
    tangential: np.ndarray
    """The same along a tangent, the turn included (1/kg): 1/m + R^2/I of a free sphere."""
    inverse_inertia: np.ndarray
    """1/I (1/(kg m^2)); of the body's smallest principal moment for a component; 0 if fixed."""
    components: np.ndarray
    """Component spheres of the particle's body (1 for a free sphere)."""


class ModelBuilder:
    """Collects everything a DEM model needs; :meth:`finalize` puts it on a device.

    Args:
        gravity: gravitational acceleration (m/s^2), world frame, z up by convention.
        conventions: the contact-model conventions, "warpdem" (default) or "edem" (EDEM's
            definitions: :data:`warpdem.materials.CONVENTIONS`); an :class:`Interaction` may
            override each choice for its pair.
        restitution_model: how damping follows from restitution, "exact" or "edem" (see
            :mod:`warpdem.materials`); None: the conventions' ("exact" for "warpdem").
    """

    def __init__(self, gravity: Vec3 = (0.0, 0.0, -9.81), restitution_model: str | None = None,
                 conventions: str = "warpdem") -> None:
        self.gravity = check_vec3("gravity", gravity)
        self.conventions = check_conventions(conventions)
        if restitution_model is not None:
            self.conventions = dataclasses.replace(self.conventions,
                                                   restitution_model=check_restitution_model(restitution_model))
        self.materials: list[Material] = []
        self._material_index: dict[str, int] = {}
        self._interactions: dict[tuple[int, int], Interaction] = {}
        self._q: list[np.ndarray] = []
        self._count = 0  # particles in _q: kept, so that adding many small blocks stays linear
        self._qd: list[np.ndarray] = []
        self._omega: list[np.ndarray] = []
        self._radius: list[np.ndarray] = []
        self._material: list[np.ndarray] = []
        self._tag: list[np.ndarray] = []
        self._fixed: list[np.ndarray] = []
        self._body: list[np.ndarray] = []  # body index per particle, -1 for free spheres
        self._offset: list[np.ndarray] = []  # component offset in its body's principal frame (m)
        self._bodies: list[dict] = []
        self._world: list[np.ndarray] = []  # world index per particle
        self._planes: list[tuple[np.ndarray, np.ndarray, int, int]] = []  # point, normal, material, world
        self._meshes: list[dict] = []
        self.world_count = 1  # what is added directly belongs to world 0
        self._current_world = 0

    @property
    def restitution_model(self) -> str:
        """How damping follows from restitution ("exact" or "edem"), from :attr:`conventions`."""
        return self.conventions.restitution_model

    # -- materials ---------------------------------------------------------------------------
    def add_material(self, material: Material) -> int:
        """Register a material; returns its index."""
        if material.name in self._material_index:
            raise ConfigError(f"material '{material.name}' is already defined")
        self._material_index[material.name] = len(self.materials)
        self.materials.append(material)
        return len(self.materials) - 1

    def material_index(self, material: str | int) -> int:
        """Index of a material given by name or index."""
        if isinstance(material, (int, np.integer)) and 0 <= int(material) < len(self.materials):
            return int(material)
        if isinstance(material, str) and material in self._material_index:
            return self._material_index[material]
        raise ConfigError(f"material = {material!r}: unknown; defined are {list(self._material_index)}")

    def material_indices(self, material: str | int | Sequence[str | int], n: int) -> np.ndarray:
        """Material indices (int32, shape (n,)) of one material for all, or one per particle."""
        if isinstance(material, (str, int, np.integer)):
            return np.full(n, self.material_index(material), dtype=np.int32)
        if len(material) != n:
            raise ConfigError(f"material: {len(material)} given for {n} particles; one, or one per particle")
        if isinstance(material, np.ndarray) and material.dtype.kind in "iuU":  # one type: map each value once
            values, inverse = np.unique(material, return_inverse=True)
            index = np.array([self.material_index(v.item()) for v in values], dtype=np.int32)
            return index[inverse.reshape(-1)]
        return np.array([self.material_index(m) for m in material], dtype=np.int32)

    def set_interaction(self, material_a: str | int, material_b: str | int, interaction: Interaction) -> None:
        """Set the properties of a material pair explicitly (symmetric): restitution, friction,
        contact law and its parameters, bond parameters (see :class:`Interaction`)."""
        a, b = self.material_index(material_a), self.material_index(material_b)
        if not isinstance(interaction, Interaction):
            raise ConfigError(f"interaction {self.materials[a].name}-{self.materials[b].name} = {interaction!r}: "
                              f"must be an Interaction")
        interaction.validate(f"interaction {self.materials[a].name}-{self.materials[b].name}")
        self._interactions[(a, b)] = interaction
        self._interactions[(b, a)] = interaction

    # -- particles ---------------------------------------------------------------------------
    def add_particles(
        self,
        positions: np.ndarray,
        radii: float | np.ndarray,
        material: str | int | Sequence[str | int],
        velocities: np.ndarray | None = None,
        angular_velocities: np.ndarray | None = None,
        tags: int | np.ndarray = 0,
        fixed: bool = False,
    ) -> range:
        """Add spheres: positions (m, shape (n, 3)), radii (m), material (one for all, or one
        per particle: the particles keep their order whatever their materials), velocities
        (m/s), angular velocities (rad/s), integer tags (layer or tracer). ``fixed`` particles
        are kinematic: they keep their initial velocity (zero by default) whatever the forces,
        which are still computed and reported on them.
        Returns the range of their indices."""
        q = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = len(q)
        if not np.all(np.isfinite(q)):
            raise ConfigError("particle positions: must be finite")
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,)).copy()
        check_positive("particle radius", r, "m")
        mat = self.material_indices(material, n)

        def vec_or_zero(key: str, v: np.ndarray | None) -> np.ndarray:
            if v is None:
                return np.zeros((n, 3))
            a = np.broadcast_to(np.asarray(v, dtype=np.float64), (n, 3)).copy()
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"particle {key}: must be finite")
            return a

        first = self._count
        self._q.append(q)
        self._count += len(q)
        self._qd.append(vec_or_zero("velocities", velocities))
        self._omega.append(vec_or_zero("angular_velocities", angular_velocities))
        self._radius.append(r)
        self._material.append(mat)
        self._tag.append(np.broadcast_to(np.asarray(tags, dtype=np.int32), (n,)).copy())
        self._fixed.append(np.full(n, bool(fixed)))
        self._body.append(np.full(n, -1, dtype=np.int32))
        self._offset.append(np.zeros((n, 3)))
        self._world.append(np.full(n, self._current_world, dtype=np.int32))
        return range(first, first + n)

    def add_particle(
        self,
        position: Vec3,
        radius: float,
        material: str | int,
        velocity: Vec3 = (0.0, 0.0, 0.0),
        angular_velocity: Vec3 = (0.0, 0.0, 0.0),
        tag: int = 0,
        fixed: bool = False,
    ) -> int:
        """Add one sphere; returns its index. Units as in :meth:`add_particles`."""
        return self.add_particles(
            [check_vec3("position", position)], radius, material, [check_vec3("velocity", velocity)],
            [check_vec3("angular_velocity", angular_velocity)], tag, fixed,
        ).start

    def add_bodies(
        self,
        template: MultiSphereTemplate,
        positions: np.ndarray,
        material: str | int,
        rotations: np.ndarray | None = None,
        velocities: np.ndarray | None = None,
        angular_velocities: np.ndarray | None = None,
        tags: int | np.ndarray = 0,
    ) -> range:
        """Add rigid multi-sphere bodies: the template's centre of mass at ``positions`` (m,
        (n, 3)), rotated by ``rotations`` (quaternions x, y, z, w, template frame to world),
        moving with ``velocities`` (m/s) and ``angular_velocities`` (rad/s). Their component
        spheres are appended to the particles (tags per body). Returns the body indices."""
        mat = self.material_index(material)
        props = template.mass_properties(self.materials[mat].density)
        inverse_normal, inverse_tangential = contact_inverse_masses(props, template.radii)
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = len(x)
        if not np.all(np.isfinite(x)):
            raise ConfigError(f"body positions of '{template.name}': must be finite")
        rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if rotations is None else np.asarray(rotations, float).reshape(n, 4)
        v = np.zeros((n, 3)) if velocities is None else np.broadcast_to(np.asarray(velocities, float), (n, 3))
        w = (np.zeros((n, 3)) if angular_velocities is None
             else np.broadcast_to(np.asarray(angular_velocities, float), (n, 3)))
        tag = np.broadcast_to(np.asarray(tags, dtype=np.int32), (n,))
        from scipy.spatial.transform import Rotation

        principal = Rotation.from_quat(quat_from_matrix(props.principal_axes))
        first = len(self._bodies)
        k = len(template.radii)
        for b in range(n):
            user = Rotation.from_quat(rot[b] / np.linalg.norm(rot[b]))
            body_rot = user * principal  # principal frame -> world
            world_offsets = body_rot.apply(props.principal_offsets)
            self.add_particles(x[b] + world_offsets, template.radii, mat,
                               velocities=v[b] + np.cross(w[b], world_offsets),
                               angular_velocities=w[b], tags=tag[b])
            self._body[-1][:] = first + b
            self._offset[-1][:] = props.principal_offsets
            R = body_rot.as_matrix()
            inertia_world = R @ np.diag(props.principal_moments) @ R.T
            self._bodies.append(dict(
                template=template.name, q=x[b], rot=body_rot.as_quat(), qd=v[b], omega=w[b],
                angular_momentum=inertia_world @ w[b],
                mass=props.mass, moments=props.principal_moments, components=k,
                normal_inverse_mass=inverse_normal, tangential_inverse_mass=inverse_tangential,
            ))
        return range(first, first + n)

    @property
    def particle_count(self) -> int:
        """Particles added so far."""
        return self._count

    # -- boundaries --------------------------------------------------------------------------
    def add_plane(self, point: Vec3, normal: Vec3, material: str | int) -> int:
        """Infinite plane through ``point`` (m) with ``normal`` pointing into the domain.
        Returns its boundary id."""
        n = check_vec3("plane normal", normal)
        length = np.linalg.norm(n)
        if length == 0.0:
            raise ConfigError(f"plane normal = {normal!r}: must be non-zero")
        self._planes.append((check_vec3("plane point", point), n / length, self.material_index(material),
                             self._current_world))
        return len(self._planes) - 1

    def add_box(self, lower: Vec3, upper: Vec3, material: str | int, top: bool = False) -> list[int]:
        """Floor and four side walls (and optionally a lid) of an axis-aligned box (m)."""
        lo, hi = check_vec3("box lower", lower), check_vec3("box upper", upper)
        if np.any(hi <= lo):
            raise ConfigError(f"box upper = {upper!r}: must exceed lower = {lower!r} on every axis")
        ids = [self.add_plane(lo, (0, 0, 1), material)]
        for axis in (0, 1):
            e = np.eye(3)[axis]
            ids.append(self.add_plane(lo, e, material))
            ids.append(self.add_plane(hi, -e, material))
        if top:
            ids.append(self.add_plane(hi, (0, 0, -1), material))
        return ids

    def add_mesh(
        self,
        vertices: np.ndarray,
        indices: np.ndarray,
        material: str | int,
        position: Vec3 = (0.0, 0.0, 0.0),
        rotation: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
        motion: Sequence[MotionSegment] = (),
        name: str = "",
    ) -> int:
        """Rigid triangle mesh boundary (a tool). Vertices (m) are in the mesh's own frame; the
        frame starts at ``position`` (m) with ``rotation`` (quaternion x, y, z, w) and moves with
        the piecewise-constant velocities of ``motion`` (none: it stays put). Returns its mesh
        index (its boundary id is ``plane_count + index``)."""
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        key = f"mesh '{name or len(self._meshes)}'"
        if idx.size == 0 or idx.size % 3:
            raise ConfigError(f"{key}: indices hold {idx.size} entries: need a positive multiple of 3 (triangles)")
        if not np.all(np.isfinite(v)):
            raise ConfigError(f"{key}: vertices must be finite")
        if idx.min() < 0 or idx.max() >= len(v):
            raise ConfigError(f"{key}: triangle index {int(idx.max())} out of range [0, {len(v) - 1}]")
        q = np.asarray(rotation, dtype=np.float64)
        if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) == 0:
            raise ConfigError(f"{key}: rotation = {rotation!r}: must be a non-zero quaternion (x, y, z, w)")
        segments = sorted(motion, key=lambda s: s.start)
        for s in segments:
            check_range(f"{key}: motion start", s.start, 0.0, None, unit="s")
            check_vec3(f"{key}: motion linear_velocity", s.linear_velocity)
            check_vec3(f"{key}: motion angular_velocity", s.angular_velocity)
        self._meshes.append(
            dict(
                vertices=v, indices=idx.astype(np.int32), material=self.material_index(material),
                position=check_vec3(f"{key}: position", position), rotation=q / np.linalg.norm(q),
                motion=segments or [MotionSegment(0.0)], name=name, world=self._current_world,
            )
        )
        return len(self._meshes) - 1

    # -- many worlds -------------------------------------------------------------------------
    def add_builder(self, other: ModelBuilder, offset: Vec3 = (0.0, 0.0, 0.0)) -> int:
        """Add everything ``other`` holds as a new, independent world, shifted by ``offset`` (m).

        Particles of different worlds never interact (the cell grid keeps worlds apart, so the
        worlds may even overlap in space) and a world's planes and meshes touch only its own
        particles: many small simulations (calibration runs, parameter sweeps) then run as one
        model. Materials are matched by name (an equal definition is shared, a different one is
        an error); ``other``'s interactions are added the same way. Returns the world index.
        The first world added to an empty builder is world 0. Prefer the default offset: worlds
        in the same place keep their coordinates where float32 resolves them best."""
        if other.world_count != 1:
            raise ConfigError("add_builder: the added builder holds several worlds already; add its worlds one by one")
        if not np.allclose(other.gravity, self.gravity):
            raise ConfigError(f"add_builder: gravity {tuple(other.gravity)} differs from {tuple(self.gravity)}")
        if other.conventions != self.conventions:
            raise ConfigError(f"add_builder: the conventions {other.conventions} differ from {self.conventions}")
        shift = check_vec3("add_builder offset", offset)
        empty = self.particle_count == 0 and not self._planes and not self._meshes
        world = 0 if empty else self.world_count
        remap = []
        for mat in other.materials:
            if mat.name in self._material_index:
                if self.materials[self._material_index[mat.name]] != mat:
                    raise ConfigError(f"add_builder: material '{mat.name}' is defined differently in the two builders")
                remap.append(self._material_index[mat.name])
            else:
                remap.append(self.add_material(mat))
        for (a, b), it in other._interactions.items():
            key = (remap[a], remap[b])
            if key in self._interactions and self._interactions[key] != it:
                raise ConfigError(f"add_builder: interaction {other.materials[a].name}-{other.materials[b].name} "
                                  "is set differently in the two builders")
            self._interactions[key] = it
        body_shift = len(self._bodies)
        for k in range(len(other._q)):
            self._q.append(other._q[k] + shift)
            self._count += len(other._q[k])
            self._qd.append(other._qd[k].copy())
            self._omega.append(other._omega[k].copy())
            self._radius.append(other._radius[k].copy())
            self._material.append(np.asarray(remap, dtype=np.int32)[other._material[k]])
            self._tag.append(other._tag[k].copy())
            self._fixed.append(other._fixed[k].copy())
            self._body.append(np.where(other._body[k] >= 0, other._body[k] + body_shift, -1).astype(np.int32))
            self._offset.append(other._offset[k].copy())
            self._world.append(np.full(len(other._q[k]), world, dtype=np.int32))
        for body in other._bodies:
            self._bodies.append({**body, "q": body["q"] + shift})
        for point, normal, mat, _ in other._planes:
            self._planes.append((point + shift, normal, remap[mat], world))
        for mesh in other._meshes:
            self._meshes.append({**mesh, "material": remap[mesh["material"]], "position": mesh["position"] + shift,
                                 "world": world})
        self.world_count = world + 1
        return world

    # -- finalize ----------------------------------------------------------------------------
    def _pair_interaction(self, a: int, b: int) -> Interaction:
        it = self._interactions.get((a, b))
        return it if it is not None else default_interaction(self.materials[a], self.materials[b])

    @staticmethod
    def _kinds(contact: _ContactInertia) -> list[tuple[int, int, float, float, float, float]]:
        """The kinds of particle present, a kind being a material and a number of component
        spheres (1: free spheres), in that order: (material id, components, smallest radius (m),
        largest w_n, 1/I and w_t over the kind, see :class:`_ContactInertia`)."""
        kinds = []
        for k, c in np.unique(np.stack([contact.material, contact.components], axis=1), axis=0):
            sel = (contact.material == k) & (contact.components == c)
            kinds.append((int(k), int(c), float(contact.radius[sel].min()), float(contact.normal[sel].max()),
                          float(contact.inverse_inertia[sel].max()), float(contact.tangential[sel].max())))
        return kinds

    def _critical_time_step(self, m: Model, contact: _ContactInertia) -> float:
        """2 / omega_max (s): the step beyond which symplectic Euler amplifies the fastest
        oscillation of one pair in contact at rest (:func:`resting_contact_stiffness`), inf if no
        pair has a spring at rest. For each pair of kinds of particle (:meth:`_kinds`) in contact,
        the smallest particles of each (the largest inverse effective masses and inverse inertia)
        at R* of the smallest radii; a boundary is immovable, R* = R_i. omega^2 is the largest of
        N S_n (w_n,i + w_n,j), N S_t (w_t,i + w_t,j) (the tangential spring turns the particles
        too: 3.5/m for a solid sphere) and N k_rot (1/I_i + 1/I_j), with w_n = 1/m and w_t = 1/m +
        R^2/I for a free sphere. N is the number of contacts the two can share: 1 for spheres,
        k_i k_j for bodies of k_i and k_j component spheres (every pair of their components can
        touch at once: two dual spheres crossed at their waists touch by four nearly parallel
        contacts) and k_i against a boundary."""
        kinds = self._kinds(contact)
        wall = {p[2] for p in self._planes} | {d["material"] for d in self._meshes}
        omega_sq = 0.0
        for i, (a, k_a, r_a, im_a, ii_a, it_a) in enumerate(kinds):
            partners = kinds[i:] + [(w, 1, math.inf, 0.0, 0.0, 0.0) for w in wall]
            for b, k_b, r_b, im_b, ii_b, it_b in partners:
                r_eff = r_a if math.isinf(r_b) else r_a * r_b / (r_a + r_b)
                kn, kt, kr = resting_contact_stiffness(m.interactions[(a, b)], effective_youngs_modulus(
                    self.materials[a], self.materials[b]), effective_shear_modulus(self.materials[a],
                                                                                   self.materials[b]), r_eff)
                pairs = k_a * k_b
                omega_sq = max(omega_sq, pairs * kn * (im_a + im_b), pairs * kt * (it_a + it_b),
                               pairs * kr * (ii_a + ii_b))
        return 2.0 / math.sqrt(omega_sq) if omega_sq > 0.0 else math.inf

    def _body_rayleigh_time_step(self, contact: _ContactInertia) -> float:
        """The Rayleigh step where multi-sphere bodies touch (s), inf without bodies. A body's
        components have Hertz contacts as stiff as free spheres' of their radius at the same
        overlap, but two bodies share up to k_i k_j of them (a body and a boundary k_i) and each
        moves the body's mass and turns it about its centre of mass (the inverse effective
        masses w_n, w_t of :class:`_ContactInertia`). For each pair of kinds of particle
        (:meth:`_kinds`) of which one is a body, the factor f = N max((w_n,i + w_n,j) / (1/m_i +
        1/m_j), (w_t,i + w_t,j) / (3.5/m_i + 3.5/m_j)), m the mass of a free solid sphere of the
        kind's smallest radius (of a boundary: 1/m = 0), says how much larger omega^2 of the
        pair's stiffest mode is than between free spheres of those radii; where f > 1 the pair's
        Rayleigh step, the shorter of its two kinds', is shortened by sqrt(f), so that a fraction
        of the Rayleigh step keeps omega dt where it stands between spheres."""
        if (contact.components == 1).all():
            return math.inf
        kinds = []  # (w_n, w_t, components, 1/m of a free sphere, its Rayleigh step)
        for k, c, r, w_n, _, w_t in self._kinds(contact):
            mat = self.materials[k]
            kinds.append((w_n, w_t, c, 1.0 / (4.0 / 3.0 * math.pi * r**3 * mat.density),
                          rayleigh_time_step(r, mat.density, mat.shear_modulus, mat.poisson_ratio)))
        walls = [(0.0, 0.0, 1, 0.0, math.inf)] if self._planes or self._meshes else []
        step = math.inf
        for i, (wn_a, wt_a, k_a, s_a, t_a) in enumerate(kinds):
            for wn_b, wt_b, k_b, s_b, t_b in kinds[i:] + walls:
                if k_a * k_b == 1:
                    continue  # free spheres: the Rayleigh step as it is
                f = k_a * k_b * max((wn_a + wn_b) / (s_a + s_b), (wt_a + wt_b) / (3.5 * (s_a + s_b)))
                if f > 1.0:
                    step = min(step, min(t_a, t_b) / math.sqrt(f))
        return step

    def finalize(self, device: str | None = None) -> Model:
        """Check everything and copy it to ``device`` ("cpu", "cuda:0", ...; None = Warp's
        default): every field of the returned :class:`Model`. Raises :class:`ConfigError` before
        any kernel runs."""
        n = self.particle_count
        if n == 0:
            raise ConfigError("model has no particles: add some with add_particles()")
        if not self.materials:
            raise ConfigError("model has no materials: add one with add_material()")
        try:
            dev = wp.get_device(device)
        except Exception as exc:  # Warp raises a bare RuntimeError/ValueError
            raise ConfigError(f"device = {device!r}: not available ({exc})") from None

        m = Model()
        m.device = dev
        m.gravity = wp.vec3(*self.gravity)
        m.restitution_model = self.restitution_model
        m.default_conventions = self.conventions
        m.materials = list(self.materials)
        m.world_count = self.world_count
        contact = self._finalize_particles(m)
        self._finalize_bodies(m)
        self._finalize_interactions(m)
        m.critical_time_step = self._critical_time_step(m, contact)
        self._finalize_planes(m)
        self._finalize_meshes(m)
        return m

    def _finalize_particles(self, m: Model) -> _ContactInertia:
        """The particle fields of ``m``, its radii and the Rayleigh time step; returns what one
        contact on each particle moves, for the critical time step."""
        dev = m.device
        n = self.particle_count
        q = np.concatenate(self._q)
        radius = np.concatenate(self._radius)
        mat = np.concatenate(self._material)
        fixed = np.concatenate(self._fixed)
        density = np.array([self.materials[k].density for k in mat])
        mass = 4.0 / 3.0 * math.pi * radius**3 * density
        inertia = 0.4 * mass * radius**2
        body = np.concatenate(self._body)
        if self._bodies:  # components contact with their body's mass and smallest inertia
            comp = body >= 0
            mass[comp] = np.array([d["mass"] for d in self._bodies])[body[comp]]
            inertia[comp] = np.array([d["moments"].min() for d in self._bodies])[body[comp]]
        inv_mass = np.where(fixed, 0.0, 1.0 / mass)
        inv_inertia = np.where(fixed, 0.0, 1.0 / inertia)
        normal, tangential = inv_mass, inv_mass + radius**2 * inv_inertia
        components = np.ones(n, dtype=np.int64)
        if self._bodies:  # a component's contact moves and turns its body about the centre of mass
            comp = body >= 0
            normal, tangential = normal.copy(), tangential.copy()
            for key, values in (("normal_inverse_mass", normal), ("tangential_inverse_mass", tangential),
                               ("components", components)):
                values[comp] = np.array([d[key] for d in self._bodies])[body[comp]]
            normal[comp & fixed] = tangential[comp & fixed] = 0.0
        contact = _ContactInertia(radius, mat, normal, tangential, inv_inertia, components)

        m.initial_particle_q = q.astype(np.float32)
        m.initial_particle_qd = np.concatenate(self._qd).astype(np.float32)
        m.initial_particle_omega = np.concatenate(self._omega).astype(np.float32)
        properties = np.column_stack([radius, inv_mass, inv_inertia, np.zeros(n)]).astype(np.float32)
        properties[:, 3] = np.asarray(mat, np.int32).view(np.float32)  # the id's bits
        m.particle_properties = wp.array(properties.reshape(n, 4), dtype=wp.vec4, device=dev)
        m.particle_mass = mass.astype(np.float32)
        # a body's components split its union volume: a sum over particles counts a body once
        m.particle_volume = mass / (density * components)
        m.particle_tag = np.concatenate(self._tag).astype(np.int32)
        m.particle_body = wp.array(body, dtype=wp.int32, device=dev)
        # component offsets are read for components only: no per-particle array without bodies
        offsets = np.concatenate(self._offset) if self._bodies else np.zeros((1, 3))
        m.particle_offset = wp.array(offsets, dtype=wp.vec3, device=dev)
        m.particle_world = wp.array(np.concatenate(self._world), dtype=wp.int32, device=dev)
        m.max_radius = float(radius.max())
        m.min_radius = float(radius.min())
        # Rayleigh step: the smallest over the materials present, each at its smallest particle,
        # shorter where bodies touch
        m.rayleigh_time_step = min(
            min(rayleigh_time_step(radius[mat == k].min(), self.materials[k].density,
                                   self.materials[k].shear_modulus, self.materials[k].poisson_ratio)
                for k in np.unique(mat)),
            self._body_rayleigh_time_step(contact),
        )
        return contact

    def _finalize_bodies(self, m: Model) -> None:
        """The multi-sphere body fields of ``m``."""
        dev = m.device
        body = np.concatenate(self._body)
        nb = len(self._bodies)
        m.body_templates = sorted({d["template"] for d in self._bodies})
        first = np.searchsorted(body, np.arange(nb)) if nb else np.zeros(0, int)
        m.body_first = wp.array(first.astype(np.int32), dtype=wp.int32, device=dev)
        m.body_components = wp.array(np.array([d["components"] for d in self._bodies], dtype=np.int32), dtype=wp.int32,
                                      device=dev)
        m.body_mass = wp.array(np.array([d["mass"] for d in self._bodies], dtype=np.float32), dtype=float, device=dev)
        m.body_inv_mass = wp.array(np.array([1.0 / d["mass"] for d in self._bodies], dtype=np.float32), dtype=float,
                                   device=dev)
        moments = np.array([d["moments"] for d in self._bodies]).reshape(-1, 3)
        m.body_inertia = wp.array(moments, dtype=wp.vec3, device=dev)
        m.body_inv_inertia = wp.array(1.0 / moments, dtype=wp.vec3, device=dev)
        m.initial_body = {key: np.array([d[key] for d in self._bodies]).reshape(nb, width).astype(np.float32)
                          for key, width in (("q", 3), ("rot", 4), ("qd", 3), ("angular_momentum", 3), ("omega", 3))}

    def _finalize_interactions(self, m: Model) -> None:
        """The interaction table of ``m`` (every ordered material pair) and the reach of its
        cohesive contacts; needs ``m.max_radius``."""
        nmat = len(self.materials)
        table = []
        for a in range(nmat):
            for b in range(nmat):
                it = self._pair_interaction(a, b)
                m.interactions[(a, b)] = it
                c = it.conventions(self.conventions)
                m.pair_conventions[(a, b)] = c
                p = PairParams()
                p.law = CONTACT_LAWS[it.law]
                p.youngs_modulus_eff = effective_youngs_modulus(self.materials[a], self.materials[b])
                p.shear_modulus_eff = effective_shear_modulus(self.materials[a], self.materials[b])
                # the tension matters to the damping only where Hertz-Mindlin's force is clamped
                tensile = c.tensile_normal_force and (it.law == "hertz_mindlin" or (
                    it.law == "jkr" and it.param("surface_energy") == 0.0))
                p.damping_ratio = damping_ratio(float(it.restitution), c.restitution_model, tensile)
                p.static_friction = it.static_friction
                p.rolling_friction = it.rolling_friction
                p.surface_energy = it.param("surface_energy")
                p.jkr_adhesion_length_cbrt = (math.pi * p.surface_energy / p.youngs_modulus_eff) ** (1.0 / 3.0)
                p.loading_stiffness = it.param("loading_stiffness")
                p.unloading_stiffness, p.tangential_stiffness = hysteretic_spring_stiffness(it, p.loading_stiffness)
                p.cohesion_energy_density = it.param("cohesion_energy_density")
                for name in BOND_PARAMETERS:
                    setattr(p, name, it.param(name))
                p.rolling_own_rotation = int(c.rolling_resistance == "own_rotation")
                p.rolling_twist_free = 0.0 if c.rolling_resists_twist else 1.0
                p.normal_force_min = -_FLOAT32_MAX if c.tensile_normal_force else 0.0
                p.jkr_release_ratio = EDEM_JKR_CUTOFF_RATIO if c.jkr_release == "edem_cutoff" else 1.0
                table.append(p)
                if it.law == "jkr":
                    # how far a JKR contact reaches in tension; a wall contact has R* = R_i
                    reach = -jkr_separation_overlap(m.max_radius, p.youngs_modulus_eff, p.surface_energy)
                    m.max_tension_range = max(m.max_tension_range, reach)
        m.pair_params = wp.array(table, dtype=PairParams, device=m.device)

    def _finalize_planes(self, m: Model) -> None:
        """The plane fields of ``m``."""
        dev = m.device
        pts = np.array([p[0] for p in self._planes]).reshape(-1, 3)
        nrm = np.array([p[1] for p in self._planes]).reshape(-1, 3)
        m.plane_point = wp.array(pts, dtype=wp.vec3, device=dev)
        m.plane_normal = wp.array(nrm, dtype=wp.vec3, device=dev)
        m.plane_material = wp.array(np.array([p[2] for p in self._planes], dtype=np.int32), dtype=wp.int32, device=dev)
        m.plane_world = wp.array(np.array([p[3] for p in self._planes], dtype=np.int32), dtype=wp.int32, device=dev)

    def _finalize_meshes(self, m: Model) -> None:
        """The tool-mesh fields of ``m``: geometry, bounds and prescribed motion."""
        dev = m.device
        m.meshes = [
            wp.Mesh(
                points=wp.array(d["vertices"], dtype=wp.vec3, device=dev),
                indices=wp.array(d["indices"], dtype=wp.int32, device=dev),
            )
            for d in self._meshes
        ]
        m.mesh_names = [d["name"] for d in self._meshes]
        m.mesh_id = wp.array(np.array([mesh.id for mesh in m.meshes], dtype=np.uint64), dtype=wp.uint64, device=dev)
        m.mesh_material = wp.array(np.array([d["material"] for d in self._meshes], dtype=np.int32), dtype=wp.int32,
                                   device=dev)
        m.mesh_lower = wp.array(np.array([d["vertices"].min(0) for d in self._meshes]).reshape(-1, 3), dtype=wp.vec3,
                                device=dev)
        m.mesh_upper = wp.array(np.array([d["vertices"].max(0) for d in self._meshes]).reshape(-1, 3), dtype=wp.vec3,
                                device=dev)
        m.mesh_world = wp.array(np.array([d["world"] for d in self._meshes], dtype=np.int32), dtype=wp.int32,
                                device=dev)
        # how far a mesh vertex lies from the mesh origin at most: bounds the motion of any
        # mesh point under a rotation (list-rebuild trigger)
        m.mesh_radius = wp.array(np.array([np.linalg.norm(d["vertices"], axis=1).max() for d in self._meshes],
                                          dtype=np.float32), dtype=float, device=dev)
        m.mesh_vertices = [d["vertices"] for d in self._meshes]
        m.mesh_indices = [d["indices"] for d in self._meshes]
        offsets, counts, starts, lin, ang = [], [], [], [], []
        for d in self._meshes:
            offsets.append(len(starts))
            counts.append(len(d["motion"]))
            for s in d["motion"]:
                starts.append(s.start)
                lin.append(s.linear_velocity)
                ang.append(s.angular_velocity)
        m.mesh_motion = [d["motion"] for d in self._meshes]
        paths = MeshPaths()
        paths.initial_position = wp.array(np.array([d["position"] for d in self._meshes]).reshape(-1, 3),
                                          dtype=wp.vec3d, device=dev)
        paths.initial_rotation = wp.array(np.array([d["rotation"] for d in self._meshes]).reshape(-1, 4),
                                          dtype=wp.quatd, device=dev)
        paths.segment_offset = wp.array(np.array(offsets, dtype=np.int32), dtype=wp.int32, device=dev)
        paths.segment_count = wp.array(np.array(counts, dtype=np.int32), dtype=wp.int32, device=dev)
        paths.segment_start = wp.array(np.array(starts, dtype=np.float64), dtype=wp.float64, device=dev)
        paths.segment_linear_velocity = wp.array(np.array(lin, dtype=np.float64).reshape(-1, 3), dtype=wp.vec3d,
                                                 device=dev)
        paths.segment_angular_velocity = wp.array(np.array(ang, dtype=np.float64).reshape(-1, 3), dtype=wp.vec3d,
                                                  device=dev)
        m.mesh_paths = paths
