"""A tiny experiment with the ``warpdem.scenes.Experiment`` interface, for the run/io/cli tests.

A few hundred particles on a jittered lattice in a box, and a box-shaped tool that enters from
-x and ploughs through the top layers at 0.5 m/s. ``ToyExperiment.from_config`` rebuilds it from
its ``config``: registered as the builder "toy", it is what ``warpdem resume`` calls.
"""
from __future__ import annotations

import copy
import os
import signal

import numpy as np
from helpers import box_mesh

import warpdem as wd
from warpdem.run import register_builder

R = 0.0025
SPACING = 2.05 * R


BOND = dict(bond_radius=0.5 * R, bond_normal_stiffness=1.0e8, bond_shear_stiffness=5.0e7,
            bond_critical_normal_stress=5.0e3, bond_critical_shear_stress=5.0e3)
DEFAULT = {"name": "toy", "nx": 16, "ny": 8, "nz": 3, "duration": 0.04, "speed": 0.5, "seed": 0,
           "dt_fraction": 0.3, "tools": 1, "bonds": False}


class HookedSolver(wd.Solver):
    """A Solver that records the state after every step (``record[step_count] = (positions,
    velocities, mesh forces)``) and sends itself ``signum`` once ``step_count`` reaches
    ``interrupt_at`` -- an interruption at a known step."""

    def __init__(self, model, record=None, interrupt_at=None, signum=signal.SIGINT):
        super().__init__(model)
        # in a dict: checkpoints restore the solver's scalars, not its containers
        self.hooks = {"record": record, "interrupt_at": interrupt_at, "signum": int(signum)}

    def advance(self, state, dt, steps, log=None):
        for k in range(steps):  # one step at a time, each with its hooks
            one = wd.BoundaryLog(self.model, 1) if log is not None else None
            super().advance(state, dt, 1, one)
            if log is not None:
                log.force.numpy()[k] = one.force.numpy()[0]
                log.torque.numpy()[k] = one.torque.numpy()[0]
            h = self.hooks
            if h["record"] is not None:
                h["record"][state.step_count] = snapshot(self.model, state)
            if h["interrupt_at"] is not None and state.step_count == h["interrupt_at"]:
                os.kill(os.getpid(), h["signum"])
                return  # the runner answers the signal once this call returns


def snapshot(model, state):
    return (np.array(state.particle_q.numpy(), copy=True), np.array(state.particle_qd.numpy(), copy=True),
            np.array(state.mesh_force(model), copy=True))


class ToyExperiment:
    builder_name = "toy"

    def __init__(self, record=None, interrupt_at=None, signum=signal.SIGINT, **overrides):
        self.record, self.interrupt_at, self.signum = record, interrupt_at, signum
        cfg = copy.deepcopy(DEFAULT)
        cfg.update(overrides)
        self.config = cfg
        self.name = cfg["name"]
        self.duration = float(cfg["duration"])
        self.tool_names = ["blade"] + [f"blade{k}" for k in range(1, cfg["tools"])]
        self.prepare_calls = 0
        # the Rayleigh step of the soil at R (the model recomputes the same number)
        self.dt = cfg["dt_fraction"] * wd.rayleigh_time_step(R, 2550.0, 1.0e6, 0.38)

    @classmethod
    def from_config(cls, config):
        return cls(**config)

    @property
    def size(self):
        c = self.config
        return c["nx"] * SPACING, c["ny"] * SPACING, c["nz"] * SPACING

    def builder(self):
        c = self.config
        rng = np.random.default_rng(c["seed"])
        g = np.stack(np.meshgrid(np.arange(c["nx"]), np.arange(c["ny"]), np.arange(c["nz"]), indexing="ij"),
                     -1).reshape(-1, 3)
        q = (g + 0.5) * SPACING + rng.uniform(-0.02, 0.02, g.shape) * SPACING
        length, width, height = self.size
        b = wd.ModelBuilder(gravity=(0, 0, -9.81))
        b.add_material(wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6))
        b.add_material(wd.Material("steel", density=7865.0, poisson_ratio=0.3, shear_modulus=7.9e10))
        bonds = BOND if c["bonds"] else {}
        b.set_interaction("soil", "soil", wd.Interaction(restitution=0.6, static_friction=0.6, rolling_friction=0.4,
                                                         params=bonds))
        b.set_interaction("soil", "steel", wd.Interaction(restitution=0.6, static_friction=0.6, rolling_friction=0.05))
        b.add_particles(q, R, "soil", tags=np.where(q[:, 2] < 1.5 * SPACING, 2, 1),
                        velocities=rng.normal(0.0, 0.01, q.shape))
        b.add_box((0, 0, 0), (length, width, 1.0), "steel")
        v, f = box_mesh((-0.005, -0.006, 0.0), (0.005, 0.006, 0.05))
        for k, name in enumerate(self.tool_names):
            y = width * (k + 1) / (len(self.tool_names) + 1)
            b.add_mesh(v, f, "steel", position=(-0.006, y, height - 1.2 * SPACING), name=name,
                       motion=[wd.MotionSegment(0.0, (c["speed"], 0.0, 0.0))])
        return b

    def prepare(self, device="cpu", cache_dir=None, log=None):
        self.prepare_calls += 1
        model = self.builder().finalize(device)
        state = model.state()
        solver = HookedSolver(model, self.record, self.interrupt_at, self.signum)
        if self.config["bonds"]:  # weak bonds between touching soil particles, broken by the tool
            solver.form_bonds(state, gap=0.2 * R)
        if self.record is not None:
            self.record[state.step_count] = snapshot(model, state)
        return model, state, solver

    def analysis_parameters(self):
        length, width, height = self.size
        return {
            "y_edges": np.linspace(0.0, width, 9),
            "x_range": (0.2 * length, 0.5 * length),
            "surface_z": height,
            "opener_width": 0.012,
            "y_center": 0.5 * width,
            "cell_width": 2.0 * SPACING,
            "force_window": (0.25 * self.duration, 0.9 * self.duration),
        }

    def describe(self):
        return {"scene": "toy", **self.config}


register_builder("toy", ToyExperiment.from_config)


def quiet(_msg):
    """A ``log`` that says nothing."""
