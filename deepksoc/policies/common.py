"""What several controller families share: a policy that acts by the step of its run, and how a
gain is shown."""

from __future__ import annotations

from torch import Tensor

from deepksoc.errors import ConfigError
from deepksoc.simulate.policy import Policy


class StepCounted(Policy):
    """A policy that acts by the step of its run, counted from :meth:`reset` (a finite
    horizon's gains, a backward recursion's values), over at most a horizon."""

    def reset(self) -> None:
        self._step = 0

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
