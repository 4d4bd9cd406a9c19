"""Batched rollouts of the filters: certainty-equivalence datasets and closed-loop runs.

* CE mode (eq. 9, zero innovation; :mod:`.ce`): the information state η = [x, vech(L)]
  evolves deterministically; :func:`rollout` under given inputs, :func:`rollout_policy`
  under a feedback policy. The training data of every lifted model (Fig. 1), drawn by a
  dataset recipe (:mod:`.recipes`) from input signals and initial conditions (:mod:`.signals`).
* Measured mode (Fig. 2; :mod:`.closed_loop`): the true plant with process and measurement
  noise (:mod:`.noise`), the filter on the real measurements, and a policy (:mod:`.policy`:
  the contract every policy keeps).

All trajectories are stepped together by one kernel per step (:mod:`.kernels`). Randomness
enters only through explicit ``torch.Generator`` objects, so a seed fixes a dataset bit for bit.

``python -m deepksoc.simulate`` (Hydra, :mod:`deepksoc.cli.simulate`) writes a dataset under ``data/``.
"""

from deepksoc.simulate import kernel_cache
from deepksoc.simulate.ce import Rollout, rollout, rollout_policy, sample_ce_inputs
from deepksoc.simulate.closed_loop import ClosedLoop, closed_loop, closed_loops
from deepksoc.simulate.kernels import AUTO_COMPILE_MIN_WORK, CompileMode
from deepksoc.simulate.noise import Noise, sample_noise, seed_noise
from deepksoc.simulate.policy import AffineGain, FunctionPolicy, Policy, PolicyRecord, as_policy
from deepksoc.simulate.recipes import ClosedLoopStates, RandomInputs
from deepksoc.simulate.signals import (
    DiagUniformCov,
    GaussianInput,
    GaussianMean,
    ScaledInput,
    ScaledPriorCov,
    UniformInput,
)

__all__ = [
    "rollout", "rollout_policy", "closed_loop", "closed_loops", "sample_noise", "seed_noise",
    "sample_ce_inputs", "kernel_cache",
    "Rollout", "ClosedLoop", "Noise", "Policy", "PolicyRecord", "AffineGain", "FunctionPolicy", "as_policy",
    "CompileMode", "AUTO_COMPILE_MIN_WORK", "RandomInputs", "ClosedLoopStates", "ScaledInput",
    "GaussianInput", "UniformInput", "GaussianMean", "DiagUniformCov", "ScaledPriorCov",
]
