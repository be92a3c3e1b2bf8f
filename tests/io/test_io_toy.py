"""The toy experiment of tests/toy.py builds, steps and rebuilds from its configuration."""
from toy import ToyExperiment


def test_toy_experiment_builds_and_steps():
    exp = ToyExperiment(nx=4, ny=4, nz=2)
    model, state, solver = exp.prepare("cpu")
    assert model.particle_count == 32
    assert exp.dt <= 0.4 * model.rayleigh_time_step
    solver.step(state, exp.dt)
    assert ToyExperiment.from_config(exp.config).config == exp.config
