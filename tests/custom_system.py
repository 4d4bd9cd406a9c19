"""A user-defined plant, as a researcher would add one: a class (this file) and a YAML file."""

import torch

from deepksoc.systems import System


class DampedPendulum(System):
    """x = (angle, rate); x+ = x + dt·(rate, −sin(angle) − c·rate + u); y = sin(angle)."""

    def __init__(self, name="pendulum", dt=0.1, damping=0.5, process_var=0.01,
                 measurement_var=0.05):
        super().__init__(name=name, state_dim=2, input_dim=1, output_dim=1,
                         process_cov=process_var, measurement_cov=[[measurement_var]],
                         initial_mean=[0.5, 0.0], initial_cov=[[0.1, 0.0], [0.0, 0.1]])
        self.dt, self.damping = dt, damping

    def f(self, x, u):
        angle, rate = x[:, 0], x[:, 1]
        acc = -torch.sin(angle) - self.damping * rate + u[:, 0]
        return torch.stack([angle + self.dt * rate, rate + self.dt * acc], -1)

    def h(self, x, u):
        return torch.sin(x[:, :1])


class BrokenPendulum(DampedPendulum):
    """A plant with a bug: f raises (the command line must keep the traceback)."""

    def f(self, x, u):
        raise RuntimeError("a bug in f")
