"""What several controller families share: a policy that acts by the step of its run, how a
gain is shown, and how a ``conf/policy`` node is built into a policy (:func:`build`)."""

from __future__ import annotations

from torch import Tensor

from deepksoc import config
from deepksoc.costs import Cost
from deepksoc.errors import ConfigError
from deepksoc.filters import BeliefFilter
from deepksoc.simulate.policy import Policy


class StepCounted(Policy):
    """A policy that acts by the step of its run, counted from :meth:`reset` (a finite
    horizon's gains, a backward recursion's values), over at most a horizon."""

    def reset(self) -> None:
        self._step = 0

    def counted(self) -> int:
        """The steps taken since :meth:`reset`."""
        return self._step

    def resume_at(self, step: int) -> None:
        """Go on from ``step`` (a caller that ran other loops in between: the policy search)."""
        self._step = int(step)

    def _take_step(self, horizon: int, setting: str, *, made: str = "designed",
                   hint: str = "") -> int:
        """This call's step k (then counted); ConfigError naming ``setting`` past ``horizon``."""
        if self._step >= horizon:
            raise ConfigError(f"policy {self.name}: {made} for a horizon of {horizon} steps "
                              f"({setting}), asked for step {self._step + 1}{hint}")
        self._step += 1
        return self._step - 1


def shown(K: Tensor) -> str:
    """A small gain in full, a large one by its shape."""
    return str([[round(float(v), 4) for v in row] for row in K]) if K.numel() <= 6 else \
        f"{K.shape[0]}x{K.shape[1]}"


def build(node, *, system, filter: BeliefFilter, cost: Cost, name: str = "policy") -> Policy:
    """The policy of a ``conf/policy/<name>.yaml`` node (``_target_``), for ``system``, the
    loop's ``filter`` and ``cost``; ConfigError naming ``policy.<name>`` if it builds no Policy."""
    # partial: Hydra would turn the filter and the cost (dataclasses) passed to it into configs
    make = config.instantiate(node, f"policy.{name}", _partial_=True, _convert_="all")
    try:
        policy = make(system=system, filter=filter, cost=cost)
    except TypeError as exc:  # a key added to the node that the class does not take
        raise ConfigError(f"policy.{name}: cannot build {node['_target_']}: {exc}") from exc
    if not isinstance(policy, Policy):
        raise ConfigError(f"policy.{name}: {node['_target_']} built a {type(policy).__name__}, "
                          f"not a deepksoc Policy")
    return policy
