"""Small model factories shared by the tests."""
import math

import numpy as np

import warpdem as wd


def soft_material(name="soil", restitution=0.5, friction=0.5, rolling=0.0, density=2500.0, shear=1.0e6,
                  poisson=0.3):
    return wd.Material(name, density=density, poisson_ratio=poisson, shear_modulus=shear,
                       restitution=restitution, static_friction=friction, rolling_friction=rolling)


def hertz_impact(m_eff, r_eff, e_eff, v):
    """Analytic elastic Hertz impact: peak overlap (m), peak force (N), duration (s)."""
    d_max = (15.0 * m_eff * v * v / (16.0 * e_eff * math.sqrt(r_eff))) ** 0.4
    f_max = 4.0 / 3.0 * e_eff * math.sqrt(r_eff) * d_max**1.5
    # duration = 2 * d_max/v * integral_0^1 dx / sqrt(1 - x^2.5) = 2.9432 d_max / v
    return d_max, f_max, 2.94320 * d_max / v


def run(solver, state, dt, steps, record=None):
    out = []
    for _ in range(steps):
        solver.step(state, dt)
        if record is not None:
            out.append(record(state))
    return np.array(out)


def box_mesh(lo, hi):
    """Closed, outward-wound box (12 triangles)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    f = [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
         [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]]
    return v, np.array(f).reshape(-1)


BOND_R = 0.002  # m, radius of the bonded-particle tests' spheres
BOND = dict(bond_radius=0.001, bond_normal_stiffness=2.0e10, bond_shear_stiffness=1.0e10,
            bond_critical_normal_stress=5.0e4, bond_critical_shear_stress=2.5e4)


def bonded_cluster(gather: bool, jitter: float = 0.0, speed: float = 0.0):
    """A 6 x 5 x 4 block of particles 1 % of a diameter apart (each moved by up to ``jitter``
    radii, some then overlapping), in random motion of up to ``speed`` (m/s, and speed / R rad/s),
    no gravity; its solver, with a time step a tenth of the bonds' axial time sqrt(m / (S_n A))."""
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(np.arange(6), np.arange(5), np.arange(4), indexing="ij"), -1).reshape(-1, 3)
    q = g * 2.0 * BOND_R * 1.01 + rng.uniform(-jitter, jitter, g.shape) * BOND_R
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=BOND))
    b.add_particles(q, BOND_R, "soil", velocities=rng.uniform(-speed, speed, q.shape),
                    angular_velocities=rng.uniform(-speed / BOND_R, speed / BOND_R, q.shape))
    model = b.finalize("cpu")
    state, solver = model.state(), wd.Solver(model, gather_pairs=gather, max_rayleigh_fraction=1.0)
    dt = 0.1 * math.sqrt(model.particle_mass[0] / (BOND["bond_normal_stiffness"] * math.pi * BOND["bond_radius"] ** 2))
    return state, solver, dt


def one_line_error(capsys, rc: int, code: int = 2) -> str:
    """The one line a refused command wrote to stderr (``warpdem: error: ...``, no traceback),
    after checking that it exited with ``code``."""
    out, err = capsys.readouterr()
    assert rc == code, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warpdem: error: "), err
    assert "Traceback" not in err
    return lines[0]
