"""Dataset recipes: how the CE trajectories of a dataset are drawn (built by ``_target_`` from
the data config's ``recipe`` key, recorded in the dataset's metadata).

* :class:`RandomInputs` — the paper's data: sampled (x0, Σ0), open-loop inputs from the input
  signal, CE rollouts.
* :class:`ClosedLoopStates` — "train where the controller lives": the information states a
  measured-mode closed loop visits under a policy start CE trajectories under the same policy,
  the input signal added as exploration.

A recipe is called as ``recipe(system, n_traj=, horizon=, input_signal=, initial_mean=,
initial_cov=, generator=, filter=, compile=)`` and returns a :class:`~deepksoc.simulate.ce.Rollout`.
"""

from __future__ import annotations

import os

import torch

from deepksoc import filters, info_state
from deepksoc.errors import ConfigError, FilterDivergenceError
from deepksoc.simulate.ce import Rollout, check_counts, rollout, rollout_policy, sample_ce_inputs
from deepksoc.simulate.closed_loop import closed_loop
from deepksoc.simulate.noise import sample_noise


class RandomInputs:
    """N CE trajectories from (x0, Σ0) ~ (initial_mean, initial_cov) under u ~ input_signal."""

    def __call__(self, system, *, n_traj, horizon, input_signal, initial_mean, initial_cov,
                 generator, filter, compile) -> Rollout:
        mean0, cov0, u = sample_ce_inputs(system, n_traj, horizon, input_signal=input_signal,
                                          initial_mean=initial_mean, initial_cov=initial_cov,
                                          generator=generator)
        return rollout(system, mean0, cov0, u, filter=filter, compile=compile)


class ClosedLoopStates:
    """CE continuations from the states of measured-mode closed loops.

    ``n_traj / starts`` closed loops run the real plant and the real filter under ``policy``, the
    true x0 drawn from ``initial_mean``, the filter's prior (system mean, Σ0 from
    ``initial_cov``). At steps ``first, first + every, ...`` (``starts`` of them) each loop's
    η starts a CE trajectory of ``horizon`` steps under u = policy(η) + input_signal.

    Args:
        policy: a policy ``(mean, cov) -> u``, or the path of a model / gain file for
            :func:`deepksoc.policies.load` (its recorded system must be the simulated one, its
            filter the dataset's).
        first, every, starts: where in each closed loop the CE trajectories start.
        allow_system_mismatch: use a model file recorded for another system (with a warning).
    """

    def __init__(self, *, policy, first: int, every: int, starts: int,
                 allow_system_mismatch: bool):
        if not (isinstance(first, int) and first >= 0):
            raise ConfigError(f"data.recipe.first must be an integer >= 0, got {first!r}")
        check_counts("data.recipe", every=every, starts=starts)
        self.policy, self.first, self.every, self.starts = policy, first, every, starts
        self.allow_system_mismatch = bool(allow_system_mismatch)

    def _policy(self, system, filt):
        if isinstance(self.policy, (str, os.PathLike)):
            # policies sit downstream of the simulator: a recipe that names its policy by file
            # is the one place the simulator reads one
            from deepksoc import policies

            policy = policies.load(self.policy, system=system,
                                   allow_system_mismatch=self.allow_system_mismatch)
            filters.check_recorded(policy.filter, filt, f"data.recipe.policy {self.policy}")
            return policy
        if not callable(self.policy):
            raise ConfigError(f"data.recipe.policy: a policy or a model file, got {self.policy!r}")
        return self.policy

    def __call__(self, system, *, n_traj, horizon, input_signal, initial_mean, initial_cov,
                 generator, filter, compile) -> Rollout:
        check_counts(n_traj=n_traj, horizon=horizon)
        filt = filters.resolve(filter, system)
        if n_traj % self.starts:
            raise ConfigError(f"data.n_traj={n_traj} is not a multiple of data.recipe.starts="
                              f"{self.starts} (each closed loop gives that many trajectories)")
        policy = self._policy(system, filt)
        loops, n, dtype = n_traj // self.starts, system.state_dim, system.dtype
        if hasattr(initial_cov, "bind"):
            initial_cov.bind(system)
        x0 = initial_mean.sample(loops, n, generator, dtype)
        cov0 = initial_cov.sample(loops, n, generator, dtype)
        at = [self.first + i * self.every for i in range(self.starts)]
        noise = sample_noise(system, loops, at[-1] + 1, generator,
                             x0_mean=torch.zeros(n, dtype=dtype), x0_cov=torch.zeros(n, n, dtype=dtype))
        noise.x0 = x0
        run = closed_loop(system, policy, noise, mean0=system.initial_mean.expand(loops, n),
                          cov0=cov0, filter=filt, compile=compile)
        bad = (run.diverged >= 0).nonzero().flatten().tolist()
        if bad:
            raise FilterDivergenceError(
                f"data recipe ClosedLoopStates: closed loops {bad[:10]} diverged under the policy",
                trajectories=bad, steps=run.diverged[bad].tolist())
        mean, cov = info_state.decode(torch.cat([run.eta[:, k] for k in at]))
        exploration = input_signal.sample(n_traj, horizon, system.input_dim, generator, dtype)
        return rollout_policy(system, policy, mean, cov, horizon, exploration=exploration,
                              filter=filt, compile=compile)


class ScaledInput:
    """An input signal times ``scale`` (held-out sets at other input amplitudes; 0: autonomous)."""

    def __init__(self, signal, scale: float):
        self.signal, self.scale = signal, float(scale)

    def sample(self, *args, **kwargs):
        return self.scale * self.signal.sample(*args, **kwargs)
