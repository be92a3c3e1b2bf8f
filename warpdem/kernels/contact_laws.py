"""Contact laws as ``@wp.func`` with one signature.

Every law has the signature::

    law(p: PairParams, overlap, normal, v_rel, w_rel, radius_eff, mass_eff, inertia_eff,
        history: ContactHistory, dt) -> ContactResult

- ``overlap`` delta (m), positive when the bodies interpenetrate (may be negative for a
  contact that a cohesive law keeps alive in tension);
- ``normal`` unit vector from the other body towards this one;
- ``v_rel`` velocity of this body's contact point relative to the other's (m/s);
- ``w_rel`` angular velocity of this body relative to the other (rad/s);
- ``radius_eff`` R* (m), ``mass_eff`` m* (kg), ``inertia_eff`` I* (kg m^2);
- ``history`` what the contact remembered from the previous step;
- returns the force on this body (N) applied at the contact point, an extra torque on this
  body (N m, rolling resistance), and the updated history (``active = 0`` ends the contact).

The pair loop in :mod:`warpdem.kernels.contact` calls :func:`evaluate_contact`, which dispatches
on ``PairParams.law``; a new law is one ``@wp.func`` here plus one branch there.
"""
import warp as wp

# Law identifiers: keep in sync with warpdem.materials.CONTACT_LAWS.
LAW_HERTZ_MINDLIN = wp.constant(0)


@wp.struct
class PairParams:
    """Interaction properties of one material pair (SI units)."""

    law: wp.int32
    youngs_modulus_eff: wp.float32  # E* (Pa)
    shear_modulus_eff: wp.float32  # G* (Pa)
    damping_ratio: wp.float32  # beta >= 0, dimensionless, solved from the restitution
    static_friction: wp.float32  # mu_s (-)
    rolling_friction: wp.float32  # mu_r (-)


@wp.struct
class ContactHistory:
    """Per-contact memory carried between steps."""

    tangential_displacement: wp.vec3  # accumulated tangential spring displacement (m)
    active: wp.int32  # 1 while the contact exists


@wp.struct
class ContactResult:
    force: wp.vec3  # on this body, at the contact point (N)
    torque: wp.vec3  # additional torque on this body (N m)
    history: ContactHistory


# 2*sqrt(5/6): EDEM's damping prefactor for Hertz-Mindlin
DAMPING_PREFACTOR = wp.constant(1.8257418583505538)


@wp.func
def rotate_onto_tangent_plane(xi: wp.vec3, normal: wp.vec3) -> wp.vec3:
    """Project the tangential spring onto the current tangent plane keeping its length."""
    length_before = wp.length(xi)
    xi_t = xi - wp.dot(xi, normal) * normal
    length_after = wp.length(xi_t)
    if length_after > 0.0:
        xi_t = xi_t * (length_before / length_after)
    return xi_t


@wp.func
def tangential_coulomb(
    kt: float, eta_t: float, xi_prev: wp.vec3, v_t: wp.vec3, normal: wp.vec3, limit: float, dt: float
) -> ContactResult:
    """Mindlin tangential spring-dashpot with the Coulomb limit on spring + damper.

    Sliding resets the spring so that it alone carries the limiting force: the total tangential
    force never exceeds ``limit`` for any slip speed or damping. ``result.force`` is the
    tangential force; ``result.history`` carries the spring.
    """
    out = ContactResult()
    xi = rotate_onto_tangent_plane(xi_prev, normal) + v_t * dt
    ft = -kt * xi - eta_t * v_t
    ft_mag = wp.length(ft)
    if ft_mag > limit:
        if ft_mag > 0.0:
            ft = ft * (limit / ft_mag)
        if kt > 0.0:
            xi = -ft / kt
    out.force = ft
    out.history.tangential_displacement = xi
    out.history.active = 1
    return out


@wp.func
def rolling_resistance_cdt(
    mu_r: float, normal_force: float, radius_eff: float, w_rel: wp.vec3, inertia_eff: float, dt: float
) -> wp.vec3:
    """Constant directional torque: M = -mu_r |F_n| R* w_rel/|w_rel|.

    Capped at the torque that stops the relative rotation within one step, which removes the
    step-to-step reversal CDT is known for once the rotation is nearly stopped.
    """
    w_mag = wp.length(w_rel)
    torque = wp.vec3(0.0)
    if w_mag > 1.0e-12 and mu_r > 0.0:
        tau = wp.min(mu_r * normal_force * radius_eff, inertia_eff * w_mag / dt)
        torque = -tau / w_mag * w_rel
    return torque


@wp.func
def hertz_mindlin(
    p: PairParams,
    overlap: float,
    normal: wp.vec3,
    v_rel: wp.vec3,
    w_rel: wp.vec3,
    radius_eff: float,
    mass_eff: float,
    inertia_eff: float,
    history: ContactHistory,
    dt: float,
) -> ContactResult:
    """Hertz-Mindlin (no slip) as EDEM defines it.

    F_n = 4/3 E* sqrt(R*) d^1.5 - 2 sqrt(5/6) beta sqrt(S_n m*) v_n,   S_n = 2 E* sqrt(R* d)
    F_t = -S_t xi - 2 sqrt(5/6) beta sqrt(S_t m*) v_t,                  S_t = 8 G* sqrt(R* d)
    with |F_t| <= mu_s F_n, F_n >= 0 (no tension) and CDT rolling resistance.
    """
    out = ContactResult()
    if overlap <= 0.0:
        return out  # separated: zero force, history cleared (active = 0)
    sqrt_rd = wp.sqrt(radius_eff * overlap)
    kn = 2.0 * p.youngs_modulus_eff * sqrt_rd
    kt = 8.0 * p.shear_modulus_eff * sqrt_rd
    vn = wp.dot(v_rel, normal)
    v_t = v_rel - vn * normal
    eta_n = DAMPING_PREFACTOR * p.damping_ratio * wp.sqrt(kn * mass_eff)
    eta_t = DAMPING_PREFACTOR * p.damping_ratio * wp.sqrt(kt * mass_eff)
    fn = wp.max(kn * overlap * (2.0 / 3.0) - eta_n * vn, 0.0)
    out = tangential_coulomb(kt, eta_t, history.tangential_displacement, v_t, normal, p.static_friction * fn, dt)
    out.force = out.force + fn * normal
    out.torque = rolling_resistance_cdt(p.rolling_friction, fn, radius_eff, w_rel, inertia_eff, dt)
    return out


@wp.func
def evaluate_contact(
    p: PairParams,
    overlap: float,
    normal: wp.vec3,
    v_rel: wp.vec3,
    w_rel: wp.vec3,
    radius_eff: float,
    mass_eff: float,
    inertia_eff: float,
    history: ContactHistory,
    dt: float,
) -> ContactResult:
    """Dispatch to the law of this material pair (one branch per law)."""
    if p.law == LAW_HERTZ_MINDLIN:
        return hertz_mindlin(p, overlap, normal, v_rel, w_rel, radius_eff, mass_eff, inertia_eff, history, dt)
    return ContactResult()
