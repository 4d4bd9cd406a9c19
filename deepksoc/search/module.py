"""Lightning wiring of the policy search: the loss of a training step is the realised cost of
a window of the batched closed loop, validation the realised cost of fixed held-out seeds.

Per optimiser step: the batch of closed loops, carried over from the previous step (detached:
truncated backpropagation through time), runs ``window`` steps on fresh noise with gradients;
every ``episode`` steps the batch restarts from the prior and first runs ``burn_in`` steps
without gradients, so that the windows see the states the loop visits rather than only its
start. Each optimiser step's noise comes from a generator seeded by (seed, step), and the
carried loops are saved in the checkpoint: a resumed run continues the same sequence.
"""

from __future__ import annotations

import lightning as L
import torch
from torch.utils.data import DataLoader

from deepksoc import checks, filters, systems
from deepksoc.costs import Cost
from deepksoc.options import InitialState
from deepksoc.policies.common import StepCounted
from deepksoc.policies.searched import (
    KIND,
    BeliefPolicy,
    SearchedPolicy,
    base_policy,
    feature_map,
    policy_class,
)
from deepksoc.search import loop
from deepksoc.simulate.policy import PolicyRecord

# hyper-parameters a resumed run must share with its checkpoint
RESUME_KEYS = ("state_dim", "input_dim", "policy", "width", "depth", "n_seeds", "window",
               "burn_in", "episode", "seed", "features", "base")


class PolicySearchModule(L.LightningModule):
    """Trains a :class:`BeliefPolicy` by backpropagation through the closed loop.

    Hyper-parameters are primitives without defaults (``conf/search_policy/*.yaml`` and the
    ``search`` node of ``conf/search.yaml`` are their home), saved in the checkpoint so that
    :func:`deepksoc.policies.searched.load_policy` rebuilds the policy with ``weights_only``. ``plant`` is
    the :class:`~deepksoc.systems.base.System` to train on (not saved: ``system`` records its
    ``params()``, ``filter`` the filter's, ``cost`` the cost's ``record()``). ``features``: the
    MLP's feature map node (``_target_``; None: η); ``base``: the composed ``conf/policy`` node
    of the policy the search adds its terms to (None: the CE-LQR gain is the affine term's
    start).
    """

    def __init__(self, state_dim: int, input_dim: int, *, policy: str, width: int, depth: int,
                 lr: float, n_seeds: int, window: int, burn_in: int, episode: int,
                 steps_per_epoch: int, val_seeds: int, val_horizon: int, val_seed: int,
                 seed: int, x0: str, truncation: float | None, cost: dict, cost_cap: float, gain0,
                 eta_mean=None, eta_std=None, system: dict | None = None,
                 filter: dict | None = None, kind: str = KIND, features: dict | None = None,
                 base: dict | None = None, plant=None):
        super().__init__()
        for key, value in (("n_seeds", n_seeds), ("window", window), ("episode", episode),
                           ("steps_per_epoch", steps_per_epoch), ("val_seeds", val_seeds),
                           ("val_horizon", val_horizon)):
            checks.positive_int(f"search.{key}", value)
        checks.finite_number("search.cost_cap", cost_cap, minimum=0.0, strict=True)
        checks.integer("search.burn_in", burn_in, minimum=0)
        # plain values in the hyper-parameters: the checkpoint loads with weights_only
        x0 = checks.option(InitialState, "search.x0", x0).value
        policy = policy_class(policy).value
        Cost.from_record(cost)  # refused here, by key, rather than at the first step
        self.save_hyperparameters(ignore=["plant"])
        self.plant = plant
        start = None
        if base is not None:
            on = plant if plant is not None else systems.from_record(system, "search hparams")
            start = base_policy(base, system=on, filter=filters.from_record(filter),
                                cost=Cost.from_record(cost))
        self.policy = BeliefPolicy(state_dim, input_dim, policy=policy, width=width, depth=depth,
                                   gain0=gain0, eta_mean=eta_mean, eta_std=eta_std,
                                   features=feature_map(features), base=start)
        self.loop_state: loop.LoopState | None = None
        # each validated epoch's per-seed costs (from 0, this process's): the search's end
        # judges its best checkpoint on its epoch's, without running the validation again
        self.validated: dict[int, torch.Tensor] = {}

    # -- the pieces of a step ----------------------------------------------------------------
    def _plant(self):
        if self.plant is None:
            raise RuntimeError("PolicySearchModule was built without its plant (a module loaded "
                               "for inference); build it with plant=<the System> to train")
        return self.plant

    def _filter(self):
        return filters.from_record(self.hparams.filter)

    def _cost(self) -> Cost:
        return Cost.from_record(self.hparams.cost)

    def _weights(self):
        h, cost = self.hparams, self._cost()
        return cost.state_weight(h.state_dim), cost.input_weight(h.input_dim)

    def _generator(self, salt: int) -> torch.Generator:
        return torch.Generator().manual_seed(int(self.hparams.seed) * 1_000_003 + salt)

    def _restart(self, generator, *, whole: bool = True) -> loop.LoopState:
        """Fresh loops from the prior (burnt in); ``whole``: the batch's episode restarts (a
        base that counts its steps starts again), else only some loops are replaced and the
        batch's step count is kept."""
        h = self.hparams
        plant = self._plant()
        base = self.policy.base
        counted = base.counted() if isinstance(base, StepCounted) else None
        if base is not None:
            base.reset()
        state = loop.reset(plant, h.n_seeds, generator, x0=h.x0, truncation=h.truncation)
        if h.burn_in:
            Q, R = self._weights()
            with torch.no_grad():
                state, _ = loop.run(plant, self._filter(), self.policy, state, h.burn_in,
                                    generator, Q, R, truncation=h.truncation)
            state.steps = 0
        if not whole and counted is not None:
            base.resume_at(counted)
        return state

    # -- Lightning ---------------------------------------------------------------------------
    def train_dataloader(self):
        return DataLoader(range(self.hparams.steps_per_epoch), batch_size=None)

    def val_dataloader(self):
        return DataLoader([0], batch_size=None)

    def training_step(self, batch, batch_idx):
        h = self.hparams
        gen = self._generator(2 * self.global_step + 1)
        state = self.loop_state
        if state is None or state.steps >= h.episode:
            state = self._restart(gen)
        Q, R = self._weights()
        steps = min(h.window, h.episode - state.steps)
        state, costs = loop.run(self._plant(), self._filter(), self.policy, state, steps, gen,
                                Q, R, truncation=h.truncation)
        per_loop = costs.mean(0)
        bad = loop.broken(state) | ~torch.isfinite(per_loop)
        self.loop_state = state.detached()
        if bool(bad.any()):  # a loop that blew up leaves the loss and restarts
            fresh = self._restart(self._generator(2 * self.global_step + 2), whole=False)
            for name in ("x", "mean", "cov"):
                getattr(self.loop_state, name)[bad] = getattr(fresh, name)[bad]
        self.log("train/broken_loops", bad.sum().to(per_loop.dtype), on_step=True, on_epoch=False)
        if bool(bad.all()):
            return None  # nothing to learn from: Lightning skips the step
        loss = per_loop[~bad].mean()
        self.log("train/realised_cost", loss, on_step=True, on_epoch=True, prog_bar=True,
                 batch_size=int((~bad).sum()))
        return loss

    def validation_costs(self, policy=None):
        """Each validation seed's capped realised cost of ``policy`` (default: the current
        searched policy)."""
        h = self.hparams
        return loop.validation_costs(self._plant(), policy or self.searched_policy(),
                                     seeds=range(int(h.val_seed), int(h.val_seed) + int(h.val_seeds)),
                                     horizon=int(h.val_horizon), x0=h.x0, truncation=h.truncation,
                                     cost=self._cost(), cap=float(h.cost_cap))

    def validation_cost(self) -> float:
        """The searched policy's capped mean realised cost on the validation seeds."""
        return float(self.validation_costs().mean())

    def validation_step(self, batch, batch_idx):
        costs = self.validated[self.current_epoch] = self.validation_costs()
        self.log("val/realised_cost", float(costs.mean()), prog_bar=True, batch_size=1)

    def on_before_optimizer_step(self, optimizer) -> None:
        # A loop that blew up is left out of the loss, but its NaN can still reach the gradient
        # through the batched operations (0 · NaN); such a step is skipped, not taken.
        grads = [p.grad for p in self.policy.parameters() if p.grad is not None]
        finite = all(bool(torch.isfinite(g).all()) for g in grads)
        if not finite:
            for g in grads:
                g.zero_()
        self.log("train/skipped_steps", float(not finite), on_step=False, on_epoch=True,
                 reduce_fx="sum", batch_size=1)

    def configure_optimizers(self):
        return torch.optim.Adam(self.policy.parameters(), lr=self.hparams.lr)

    def on_save_checkpoint(self, checkpoint) -> None:
        s = self.loop_state
        if s is not None:
            checkpoint["search_loop"] = {"x": s.x, "mean": s.mean, "cov": s.cov, "steps": s.steps}

    def on_load_checkpoint(self, checkpoint) -> None:
        s = checkpoint.get("search_loop")
        if s is not None:
            self.loop_state = loop.LoopState(s["x"], s["mean"], s["cov"], int(s["steps"]))

    def searched_policy(self) -> SearchedPolicy:
        """The current policy as the evaluator runs it (a deep copy: training goes on)."""
        import copy

        h = self.hparams
        return SearchedPolicy(copy.deepcopy(self.policy), cost=self._cost(),
                              record=PolicyRecord(filter=self._filter(), system=h.system))
