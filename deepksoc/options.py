"""The option types of the configs: every choice a config key makes among named values.

A leaf: it imports nothing of deepksoc, so that the structured schemas (:mod:`deepksoc.schemas`)
and every module that takes one of these choices can import it without importing each other.
OmegaConf checks an Enum field by name when a config is composed; a value that reaches a
library function another way is coerced, with the key named, by :func:`deepksoc.checks.option`.
"""

from __future__ import annotations

from enum import Enum


class Weighting(str, Enum):
    """Which lifted cost the design minimises (``cost.weighting``): ``paper`` weights η with
    Q** (xᵀQx + w·tr(QΣ)), ``reference`` only vech(L) with w·I (the authors' code)."""

    paper = "paper"
    reference = "reference"


class InitialState(str, Enum):
    """Where the true state of a closed loop starts: at 0 (the authors' runs) or from the prior."""

    zero = "zero"
    prior = "prior"


class Posterior(str, Enum):
    """The posterior yardstick run beside the policy's filter: none, or the bootstrap particle
    filter (``eval.posterior=pf``)."""

    none = "none"
    pf = "pf"


class Terminal(str, Enum):
    """The belief MPC's terminal cost: the CE-LQR cost-to-go, a lifted model's, or none."""

    ce_lqr = "ce_lqr"
    lifted = "lifted"
    none = "none"


class Start(str, Enum):
    """An initialisation of the belief MPC's plan: the previous plan shifted by one (at the
    first step of a run: the CE-LQR rollout), the CE-LQR gain rolled out along the CE dynamics,
    or zero."""

    warm = "warm"
    ce_lqr = "ce_lqr"
    zero = "zero"


class BatchBy(str, Enum):
    """What a training batch gathers (``datamodule.batch_by``): windows drawn one by one, or
    whole trajectories, every window of each, their states encoded once."""

    window = "window"
    trajectory = "trajectory"


class PolicyClass(str, Enum):
    """The class the direct policy search searches (``search_policy.policy``)."""

    affine = "affine"
    mlp = "mlp"


ACTIVATIONS = ("elu", "tanh", "relu", "gelu", "silu")
Activation = Enum("Activation", {name: name for name in ACTIVATIONS}, type=str)
Activation.__doc__ = "The deep model's MLP activation (``model.activation``)."


class ReadoutKind(str, Enum):
    """How a lifted model becomes a policy (``design.readout``): the stationary LQR gain, the
    Riccati equation solved at every step's belief (``sdre``), receding-horizon iterative LQR
    (``ilqr``), or the time-varying gains of a finite-horizon problem."""

    lqr = "lqr"
    sdre = "sdre"
    ilqr = "ilqr"
    finite_horizon = "finite_horizon"


class Fallback(str, Enum):
    """What an online read-out does on a trajectory whose frozen pair has no stabilising
    Riccati solution (``design.sdre.fallback``): the frozen-point gain, the trajectory's
    previous gain, or refuse."""

    frozen = "frozen"
    previous = "previous"
    error = "error"
