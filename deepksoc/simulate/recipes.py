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

import torch

from deepksoc import checks, filters, info_state
from deepksoc.errors import ConfigError, FilterDivergenceError
from deepksoc.simulate.ce import Rollout, rollout, rollout_policy, sample_ce_inputs
from deepksoc.simulate.closed_loop import closed_loop
from deepksoc.simulate.noise import sample_noise
from deepksoc.simulate.policy import as_policy
from deepksoc.systems.recorded import check as check_recorded_system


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
        policy: a :class:`~deepksoc.simulate.policy.Policy` (in ``conf/data/closed_loop.yaml``
            the node that loads one from a file, ``deepksoc.policies.load``); its record must
            name the simulated system and the dataset's filter.
        first, every, starts: where in each closed loop the CE trajectories start.
        allow_system_mismatch: use a policy recorded for another system (with a warning).
    """

    def __init__(self, *, policy, first: int, every: int, starts: int,
                 allow_system_mismatch: bool):
        checks.integer("data.recipe.first", first, minimum=0)
        checks.positive_int("data.recipe.every", every)
        checks.positive_int("data.recipe.starts", starts)
        self.policy = as_policy(policy)
        self.first, self.every, self.starts = first, every, starts
        self.allow_system_mismatch = bool(allow_system_mismatch)

    def __call__(self, system, *, n_traj, horizon, input_signal, initial_mean, initial_cov,
                 generator, filter, compile) -> Rollout:
        checks.positive_int("data.n_traj", n_traj)
        checks.positive_int("data.horizon", horizon)
        filt = filters.require(filter).certainty_equivalent()
        if n_traj % self.starts:
            raise ConfigError(f"data.n_traj={n_traj} is not a multiple of data.recipe.starts="
                              f"{self.starts} (each closed loop gives that many trajectories)")
        policy, record = self.policy, self.policy.record
        what = f"data.recipe.policy {record.source or policy.name}"
        if record.system is not None:
            check_recorded_system(record.system, system, what, allow=self.allow_system_mismatch,
                                  key="data.recipe.allow_system_mismatch")
        filters.check_recorded(record.filter, filt, what)
        loops, n, dtype = n_traj // self.starts, system.state_dim, system.dtype
        x0 = initial_mean.sample(system, loops, generator)
        cov0 = initial_cov.sample(system, loops, generator)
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
        exploration = input_signal.sample(system, n_traj, horizon, generator)
        return rollout_policy(system, policy, mean, cov, horizon, exploration=exploration,
                              filter=filt, compile=compile)
