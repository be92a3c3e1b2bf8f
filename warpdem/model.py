"""Model (static device data) and State (what changes), as built by :class:`ModelBuilder`."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .contacts import ContactList, row_slots
from .device_arrays import host_arrays, lane_view, load_host_arrays
from .kernels.bonds import BondState
from .kernels.integration import MeshPaths
from .materials import CONVENTION_CHOICES, CONVENTIONS, Conventions, Interaction, Material

__all__ = ["Model", "MotionSegment", "ParticleRows", "ParticleViews", "State", "rayleigh_time_step"]


@dataclass
class MotionSegment:
    """From ``start`` (s) until the next segment the body moves with ``linear_velocity`` (m/s)
    and rotates about its own origin with world-frame ``angular_velocity`` (rad/s)."""

    start: float
    linear_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)


def rayleigh_time_step(radius: float, density: float, shear_modulus: float, poisson_ratio: float) -> float:
    """Rayleigh time step pi R sqrt(rho/G) / (0.1631 nu + 0.8766) (s) of a particle of radius R (m)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


@dataclass(eq=False, repr=False)
class Model:
    """Everything that does not change during a run, on one device; :meth:`ModelBuilder.finalize`
    fills every field declared here. Each particle touches only the particles and boundaries of
    its own world (:meth:`ModelBuilder.add_builder`); boundary ids are the planes' first, then the
    meshes'. Arrays are on ``device`` unless marked host; N particles, B multi-sphere bodies,
    P planes, M tool meshes, K materials.
    """

    device: wp.context.Device | None = None
    """The device of every device array."""
    gravity: wp.vec3 = field(default_factory=lambda: wp.vec3(0.0, 0.0, -9.81))
    """Gravitational acceleration (m/s^2), world frame."""
    restitution_model: str = "exact"
    """How damping follows from restitution: "exact" or "edem" (:mod:`warpdem.materials`)."""
    default_conventions: Conventions = field(default_factory=lambda: CONVENTIONS["warpdem"])
    """The builder's contact-model conventions (:data:`warpdem.materials.CONVENTIONS`), which
    every pair runs with unless its interaction overrides a choice (host)."""
    pair_conventions: dict[tuple[int, int], Conventions] = field(default_factory=dict)
    """The conventions each ordered pair of material ids runs with (host, K^2 entries)."""
    materials: list[Material] = field(default_factory=list)
    """The K materials (host); a material id indexes them."""
    interactions: dict[tuple[int, int], Interaction] = field(default_factory=dict)
    """The interaction of every ordered pair of material ids (host, K^2 entries)."""
    pair_params: wp.array | None = None
    """The interactions as the kernels read them (:class:`~warpdem.kernels.contact_laws.PairParams`,
    K^2: pair a-b at a * K + b)."""
    world_count: int = 1
    """Independent worlds."""

    particle_properties: wp.array | None = None
    """Radius (m), inverse mass (1/kg, 0 for fixed particles), inverse moment of inertia
    (1/(kg m^2)) and the material id's bits, one ``wp.vec4`` per particle (N; read through the
    views ``particle_radius``, ``particle_inv_mass``, ``particle_inv_inertia``,
    ``particle_material``; see :mod:`warpdem.kernels.packed`)."""
    particle_mass: np.ndarray | None = None
    """Mass (kg, float32, N; host: analysis and writers read it, no kernel); a component of a
    multi-sphere body has its body's mass."""
    particle_volume: np.ndarray | None = None
    """Solid volume (m^3, float64, N; host: the analysis reads it): a free sphere's own; each
    component of a multi-sphere body an equal share of its body's union volume, so that a sum over
    particles (voidage, bulk density) counts a body once and its overlap not at all."""
    particle_tag: np.ndarray | None = None
    """Layer or tracer tag (int32, N; host)."""
    particle_world: wp.array | None = None
    """World of each particle (int32, N)."""
    particle_body: wp.array | None = None
    """Body of each particle (int32, N; -1 for a free sphere)."""
    particle_offset: wp.array | None = None
    """Each component's offset (m, vec3, N) in its body's principal frame; one zero entry when
    there are no bodies."""
    initial_particle_q: np.ndarray | None = None
    """Initial centre of each particle (m, float32, (N, 3); host)."""
    initial_particle_qd: np.ndarray | None = None
    """Initial velocity (m/s, float32, (N, 3); host)."""
    initial_particle_omega: np.ndarray | None = None
    """Initial angular velocity (rad/s, float32, (N, 3); host)."""
    max_radius: float = 0.0
    """The largest particle radius (m)."""
    min_radius: float = 0.0
    """The smallest particle radius (m)."""
    max_tension_range: float = 0.0
    """How far beyond touching a cohesive (JKR) contact reaches in tension (m); 0 if none."""
    rayleigh_time_step: float = math.inf
    """Rayleigh time step (s): the smallest over the materials present, each at its smallest
    particle (:func:`rayleigh_time_step`); where multi-sphere bodies touch, shortened by the
    square root of how much faster their stiffest contact mode oscillates than free spheres' of
    the components' radii (several contacts a pair, the body's mass and lever arms: docs/physics.md,
    "Time step and failure")."""
    critical_time_step: float = math.inf
    """2/omega (s) of the stiffest pair in contact at rest (cohesive laws, bonds; bodies with all
    pairs of their components touching); inf if no pair has a spring at rest."""

    body_templates: list[str] = field(default_factory=list)
    """Names of the multi-sphere templates in use (host, sorted)."""
    body_first: wp.array | None = None
    """First component particle of each body (int32, B)."""
    body_components: wp.array | None = None
    """Component particles of each body (int32, B)."""
    body_mass: wp.array | None = None
    """Mass of each body (kg, float32, B)."""
    body_inv_mass: wp.array | None = None
    """Inverse mass of each body (1/kg, float32, B)."""
    body_inertia: wp.array | None = None
    """Principal moments of inertia of each body (kg m^2, vec3, B)."""
    body_inv_inertia: wp.array | None = None
    """Their inverses (1/(kg m^2), vec3, B)."""
    initial_body: dict[str, np.ndarray] = field(default_factory=dict)
    """Initial state of the bodies (host, float32): ``q`` (centre of mass, m, (B, 3)), ``rot``
    (principal frame to world, quaternion xyzw, (B, 4)), ``qd`` (m/s, (B, 3)),
    ``angular_momentum`` (kg m^2/s, world, (B, 3)), ``omega`` (rad/s, (B, 3))."""

    plane_point: wp.array | None = None
    """A point of each plane (m, vec3, P)."""
    plane_normal: wp.array | None = None
    """Each plane's unit normal, into the domain (vec3, P)."""
    plane_material: wp.array | None = None
    """Material id of each plane (int32, P)."""
    plane_world: wp.array | None = None
    """World of each plane (int32, P)."""

    meshes: list[wp.Mesh] = field(default_factory=list)
    """The M rigid tool meshes, in their own frames (m)."""
    mesh_names: list[str] = field(default_factory=list)
    """Name of each mesh (host)."""
    mesh_vertices: list[np.ndarray] = field(default_factory=list)
    """Vertices of each mesh (m, (V, 3), its own frame; host: writers read them)."""
    mesh_indices: list[np.ndarray] = field(default_factory=list)
    """Triangle vertex indices of each mesh (host)."""
    mesh_id: wp.array | None = None
    """Warp id of each mesh (uint64, M)."""
    mesh_material: wp.array | None = None
    """Material id of each mesh (int32, M)."""
    mesh_world: wp.array | None = None
    """World of each mesh (int32, M)."""
    mesh_lower: wp.array | None = None
    """Lower corner of each mesh's bounding box in its own frame (m, vec3, M)."""
    mesh_upper: wp.array | None = None
    """Upper corner of each mesh's bounding box in its own frame (m, vec3, M)."""
    mesh_radius: wp.array | None = None
    """How far a vertex of each mesh lies from its origin at most (m, float32, M): bounds the
    motion of any mesh point under a rotation (the rebuild trigger)."""
    mesh_motion: list[list[MotionSegment]] = field(default_factory=list)
    """Each mesh's prescribed motion as given (host)."""
    mesh_paths: MeshPaths | None = None
    """The same motion as the kernels read it (:class:`~warpdem.kernels.integration.MeshPaths`)."""

    @property
    def particle_count(self) -> int:
        """Particles (N)."""
        return 0 if self.particle_properties is None else self.particle_properties.shape[0]

    @property
    def num_materials(self) -> int:
        """Materials (K)."""
        return len(self.materials)

    @property
    def body_count(self) -> int:
        """Multi-sphere bodies (B)."""
        return 0 if self.body_first is None else self.body_first.shape[0]

    @property
    def plane_count(self) -> int:
        """Planes (P)."""
        return 0 if self.plane_point is None else self.plane_point.shape[0]

    @property
    def mesh_count(self) -> int:
        """Tool meshes (M)."""
        return len(self.meshes)

    @property
    def conventions(self) -> str:
        """The name of the convention set (:data:`warpdem.materials.CONVENTIONS`) every material
        pair runs with, or ``"custom"`` where the pairs' choices match no one set."""
        used = set(self.pair_conventions.values()) or {self.default_conventions}
        for name, c in CONVENTIONS.items():
            if used == {c}:
                return name
        return "custom"

    @property
    def bonded(self) -> bool:
        """Whether any material pair has bond parameters (bonds can be formed)."""
        return any(it.bonded for it in self.interactions.values())

    @property
    def boundary_count(self) -> int:
        """Boundaries: planes, then meshes."""
        return self.plane_count + self.mesh_count

    @property
    def particle_radius(self) -> wp.array:
        """Radius of each particle (m): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 0, float)

    @property
    def particle_inv_mass(self) -> wp.array:
        """Inverse mass of each particle (1/kg, 0 for fixed particles): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 1, float)

    @property
    def particle_inv_inertia(self) -> wp.array:
        """Inverse moment of inertia of each particle (1/(kg m^2)): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 2, float)

    @property
    def particle_material(self) -> wp.array:
        """Material id of each particle: a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 3, wp.int32)

    def state(self) -> State:
        """A new :class:`State` at the builder's initial conditions."""
        return State(self)

    def describe(self) -> dict:
        """JSON-ready record of every physical setting of this model (what was switched on)."""
        names = [m.name for m in self.materials]
        return {
            "gravity_m_per_s2": [float(g) for g in self.gravity],
            "conventions": self.conventions,
            "restitution_model": self.restitution_model,
            "materials": [
                {
                    "name": m.name,
                    "density_kg_per_m3": m.density,
                    "poisson_ratio": m.poisson_ratio,
                    "shear_modulus_Pa": m.shear_modulus,
                    "youngs_modulus_Pa": m.youngs_modulus,
                }
                for m in self.materials
            ],
            "interactions": [
                {
                    "materials": [names[a], names[b]],
                    "law": it.law,
                    "restitution": it.restitution,
                    "static_friction": it.static_friction,
                    "rolling_friction": it.rolling_friction,
                    **{name: getattr(self.pair_conventions[(a, b)], name) for name in CONVENTION_CHOICES},
                    **it.params,
                }
                for (a, b), it in sorted(self.interactions.items())
                if a <= b
            ],
            "particle_count": self.particle_count,
            "world_count": self.world_count,
            "multi_sphere_bodies": self.body_count,
            "multi_sphere_templates": self.body_templates,
            "plane_count": self.plane_count,
            "mesh_count": self.mesh_count,
            "rayleigh_time_step_s": self.rayleigh_time_step,
            "critical_time_step_s": None if math.isinf(self.critical_time_step) else self.critical_time_step,
        }


class ParticleViews:
    """The views of a holder of ``particle_sphere`` (centre, m, and radius, m) and
    ``particle_wrench`` (force, N, and torque, N m, side by side): :class:`State`, and
    :class:`ParticleRows` of one."""

    particle_sphere: wp.array
    particle_wrench: wp.array

    @property
    def particle_q(self) -> wp.array:
        """Position of each particle's centre (m): a view of ``particle_sphere``."""
        return lane_view(self.particle_sphere, 0, wp.vec3)

    @property
    def particle_f(self) -> wp.array:
        """Force on each particle in the last step (N): a view of ``particle_wrench``."""
        return self.particle_wrench[0::2]

    @property
    def particle_torque(self) -> wp.array:
        """Torque on each particle about its centre in the last step (N m): a view of
        ``particle_wrench``."""
        return self.particle_wrench[1::2]


class State(ParticleViews):
    """What changes during a run.

    Particles: ``particle_sphere`` (centre, m, and radius, m, in one 16-byte vector, so that the
    pair kernel reads a partner's in one load: the radius is the model's, copied when the state
    is made), read and written as positions through its view ``particle_q`` (m);
    ``particle_qd`` (m/s), ``particle_omega`` (rad/s),
    ``particle_wrench`` (force, N, and torque, N m, side by side: particle i's at 2i and 2i + 1;
    ``particle_f`` and ``particle_torque`` are its even and odd entries). Contacts:
    ``contact_list``, a :class:`~warpdem.contacts.ContactList` holding particle and boundary
    partners alike with their histories. Bonds: rows laid out as the contact list's
    (``bond_slice_start``, ``bond_count``, ``bond`` entries of partner and intact bit,
    ``bond_state``; each bond held once, by the particle that lists the pair, or by both,
    ``bonds_once``; empty until :meth:`Solver.form_bonds`, see :mod:`warpdem.kernels.bonds`) and
    ``bond_broken_count`` (bonds broken so far, on the device). Multi-sphere bodies: ``body_q``
    (centre of mass, m), ``body_rot`` (principal frame to world), ``body_qd`` (m/s),
    ``body_angular_momentum`` (kg m^2/s, world), ``body_omega`` (rad/s, derived), ``body_f``,
    ``body_torque`` (N, N m about the centre of mass, last step). Boundaries: pose
    (``mesh_transform``) and velocity (``mesh_linear_velocity``, m/s, ``mesh_angular_velocity``,
    rad/s) of each mesh at ``time`` (s), and the force (N) and torque (N m, about the boundary's
    origin) the particles exert on each boundary during the last step (``boundary_force``,
    ``boundary_torque``). ``step_count``: steps taken.
    """

    #: the device arrays :meth:`to_arrays` returns (with the contact list's)
    ARRAYS = ("particle_sphere", "particle_qd", "particle_omega", "particle_wrench", "boundary_force",
              "boundary_torque", "mesh_transform", "mesh_linear_velocity", "mesh_angular_velocity",
              "bond_slice_start", "bond_count", "bond", "bond_state", "bond_broken_count", "body_q", "body_rot",
              "body_qd", "body_angular_momentum", "body_omega", "body_f", "body_torque")
    #: the scalars :meth:`to_arrays` returns, with their types
    SCALARS = (("time", float), ("step_count", int), ("bonds_once", bool))

    def __init__(self, model: Model, initial_slots: int = 4) -> None:
        """``initial_slots``: each particle's row of the contact list until the first build
        sizes the rows to their counts (:class:`~warpdem.contacts.ContactList`)."""
        dev = model.device
        n = model.particle_count
        self.time = 0.0
        self.step_count = 0
        sphere = np.zeros((n, 4), np.float32)
        sphere[:, :3] = model.initial_particle_q
        sphere[:, 3] = model.particle_radius.numpy()
        self.particle_sphere = wp.array(sphere, dtype=wp.vec4, device=dev)
        self.particle_qd = wp.array(model.initial_particle_qd, dtype=wp.vec3, device=dev)
        self.particle_omega = wp.array(model.initial_particle_omega, dtype=wp.vec3, device=dev)
        # force and torque side by side, so that one atomic adds both (kernels.contact.add_wrench)
        self.particle_wrench = wp.zeros(2 * n, dtype=wp.vec3, device=dev)
        self.contact_list = ContactList(n, model.boundary_count, model.mesh_count, dev, initial_slots)
        nb = max(model.boundary_count, 1)
        self.boundary_force = wp.zeros(nb, dtype=wp.vec3, device=dev)
        self.boundary_torque = wp.zeros(nb, dtype=wp.vec3, device=dev)
        nm = max(model.mesh_count, 1)
        self.mesh_transform = wp.array([wp.transform_identity()] * nm, dtype=wp.transform, device=dev)
        self.mesh_linear_velocity = wp.zeros(nm, dtype=wp.vec3, device=dev)
        self.mesh_angular_velocity = wp.zeros(nm, dtype=wp.vec3, device=dev)
        # bonds: formed by Solver.form_bonds, then only ever broken
        self.bond_slice_start = wp.zeros(0, dtype=wp.int32, device=dev)  # their rows' layout
        self.bond_count = wp.zeros(0, dtype=wp.int32, device=dev)  # one per particle once bonds form
        self.bond = wp.zeros(0, dtype=wp.int32, device=dev)  # entries: partner, intact bit
        self.bond_state = wp.zeros(0, dtype=BondState, device=dev)
        self.bonds_once = True  # each bond held by one particle (else by both)
        self.bond_broken_count = wp.zeros(1, dtype=wp.int32, device=dev)
        # rigid multi-sphere bodies (their component spheres are particles above)
        nb = model.body_count
        init = model.initial_body
        self.body_q = wp.array(init["q"], dtype=wp.vec3, device=dev)
        self.body_rot = wp.array(init["rot"], dtype=wp.quat, device=dev)
        self.body_qd = wp.array(init["qd"], dtype=wp.vec3, device=dev)
        self.body_angular_momentum = wp.array(init["angular_momentum"], dtype=wp.vec3, device=dev)
        self.body_omega = wp.array(init["omega"], dtype=wp.vec3, device=dev)
        self.body_f = wp.zeros(nb, dtype=wp.vec3, device=dev)
        self.body_torque = wp.zeros(nb, dtype=wp.vec3, device=dev)

    # -- checkpoints -------------------------------------------------------------------------
    @classmethod
    def array_names(cls) -> tuple[str, ...]:
        """The names of the entries :meth:`to_arrays` gives (without copying anything)."""
        return (cls.ARRAYS + tuple(name for name, _kind in cls.SCALARS)
                + tuple(f"contact_list.{name}" for name in ContactList.array_names()))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Host copies of everything this state holds (:attr:`ARRAYS`, :attr:`SCALARS` as 0-d
        arrays, and the contact list's under ``contact_list.``); :meth:`load_arrays` puts them
        back bit for bit."""
        out = host_arrays(self, self.ARRAYS, self.SCALARS)
        out.update({f"contact_list.{k}": v for k, v in self.contact_list.to_arrays().items()})
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`to_arrays` gave (from a state of the same model, on any device).
        Raises KeyError naming a missing entry, ValueError naming one that does not fit."""
        load_host_arrays(self, arrays, self.ARRAYS, self.SCALARS)
        prefix = "contact_list."
        self.contact_list.load_arrays({k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})

    # -- contacts ----------------------------------------------------------------------------
    def contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contacts that exist, each once, on the host: ``(i, partner, history)`` with
        ``i < partner`` for particle pairs (history as particle i sees it: the tangential
        spring (m) and the largest overlap (m), shape (m, 4)); ``partner >= particle count`` is
        boundary ``partner - particle count``. Whichever way the solver evaluates pairs (both
        entries of a pair in contact, or only that of the particle that lists it), this is the
        same set."""
        return self.contact_list.contacts()

    def load_contacts(self, i: np.ndarray, partner: np.ndarray, history: np.ndarray) -> None:
        """Start the contact list from existing contacts, as :meth:`contacts` gives them (each
        once; for a particle pair the lower index first): both entries of a pair are written,
        the partner's with the tangential spring reversed, as the two particles of a pair see
        it. The next step's full rebuild keeps them with their history and lists every other
        partner. A bed settled under friction holds its weight partly by these springs: restarted
        without them it slumps until they have grown again."""
        self.contact_list.load_contacts(i, partner, history)

    @property
    def bond_total(self) -> int:
        """Bonds formed (intact or broken)."""
        held = int(self.bond_count.numpy().sum())
        return held if self.bonds_once else held // 2

    def bond_list(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The bonds on the host as their particles hold them: ``(i, partner, intact, state)``,
        one row per held bond (each bond once, or twice when both particles hold it,
        ``bonds_once``)."""
        start = self.bond_slice_start.numpy().astype(np.int64)
        i, slot = row_slots(start, np.zeros((max(len(start) - 1, 0), 2), np.int64), self.bond_count.numpy())
        e = self.bond.numpy()[slot]
        return i, e >> 1, (e & 1).astype(bool), np.array(self.bond_state.numpy()[slot], copy=True)

    @property
    def bonds_broken(self) -> int:
        """Bonds broken so far."""
        return int(self.bond_broken_count.numpy()[0])

    def mesh_force(self, model: Model) -> np.ndarray:
        """Force (N) the particles exert on each mesh during the last step, shape (meshes, 3)."""
        return self.boundary_force.numpy()[model.plane_count : model.boundary_count]

    def mesh_torque(self, model: Model) -> np.ndarray:
        """Torque (N m) on each mesh about its origin during the last step, shape (meshes, 3)."""
        return self.boundary_torque.numpy()[model.plane_count : model.boundary_count]


class ParticleRows(ParticleViews):
    """Particles ``start`` to ``stop`` of a :class:`State` (one world of a packed model, say):
    views of its rows of the particle arrays (``particle_sphere``, ``particle_qd``,
    ``particle_omega``, ``particle_wrench``), which read and write the state's, and its ``time``
    (s) and ``step_count`` as they were when made (whoever advances the state sets them
    again). It holds no contacts, bonds or bodies: the state does; its bond counts are those of
    the state's bond rows of these particles."""

    def __init__(self, state: State, start: int, stop: int) -> None:
        self.particle_sphere = state.particle_sphere[start:stop]
        self.particle_qd = state.particle_qd[start:stop]
        self.particle_omega = state.particle_omega[start:stop]
        self.particle_wrench = state.particle_wrench[2 * start:2 * stop]
        self.time, self.step_count = float(state.time), int(state.step_count)
        self._state, self._start, self._stop = state, int(start), int(stop)

    def _bonds(self) -> tuple[int, int]:
        """(formed, broken) bonds held by these particles' rows, each bond once."""
        if self._state.bond_count.shape[0] == 0:
            return 0, 0
        i, _partner, intact, _ = self._state.bond_list()
        own = (i >= self._start) & (i < self._stop)
        per = 1 if self._state.bonds_once else 2
        return int(own.sum()) // per, int((own & ~intact).sum()) // per

    @property
    def bond_total(self) -> int:
        """Bonds these particles formed (intact or broken), each once: bonds never join particles
        of two worlds, whose particles never touch."""
        return self._bonds()[0]

    @property
    def bonds_broken(self) -> int:
        """Bonds of these particles broken so far."""
        return self._bonds()[1]

    @property
    def bond_broken_count(self) -> wp.array:
        """:attr:`bonds_broken` as the one-element device array a state keeps it in."""
        return wp.array([self.bonds_broken], dtype=wp.int32, device=self.particle_sphere.device)
