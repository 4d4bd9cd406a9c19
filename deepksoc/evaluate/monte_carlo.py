"""Closed-loop Monte Carlo: every policy on the same seeds with the same noise (common random
numbers). Seed s draws its true x0, process and measurement noise from its own generator, so a
seed's numbers do not depend on how many seeds run."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import torch

from deepksoc import filters, pf, simulate
from deepksoc.costs import weight_matrix
from deepksoc.errors import ConfigError
from deepksoc.evaluate.metrics import METRICS, run_metrics


class Posterior(str, Enum):
    """The posterior yardstick run beside the policy's filter: none, or the bootstrap particle
    filter of :mod:`deepksoc.pf` (``eval.posterior=pf``)."""

    none = "none"
    pf = "pf"


@dataclass
class Evaluation:
    """rows: one dict per (policy, seed); traces: a few seeds' trajectories per policy for
    figures; the run's sizes (state and output dimensions, steps) for the consistency bands."""

    rows: list[dict]
    diverged: dict[str, list[int]]
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    state_dim: int = 0
    output_dim: int = 0
    horizon: int = 0
    filter: str = ""

    def column(self, policy: str, metric: str) -> np.ndarray:
        return np.array([r[metric] for r in self.rows if r["policy"] == policy], dtype=float)

    @property
    def policies(self) -> list[str]:
        return list(dict.fromkeys(r["policy"] for r in self.rows))


def run_settings(e) -> dict:
    """The keyword arguments of :func:`evaluate` that an ``eval`` config node holds (all but
    the sizes, the seed and the filter, which is a group of its own)."""
    from deepksoc.config import plain

    return dict(Q=plain(e.Q), R=plain(e.R), truncation=e.truncation, x0=e.x0,
                allow_filter_mismatch=bool(e.allow_filter_mismatch), posterior=e.posterior,
                particles=int(e.particles))


def evaluate(
    system,
    policies: dict,
    *,
    n_seeds: int,
    horizon: int,
    seed: int,
    Q,
    R,
    truncation: float | None,
    x0: simulate.InitialState | str,
    filter: filters.Filter | str,
    allow_filter_mismatch: bool,
    posterior: Posterior | str,
    particles: int,
    compile: simulate.CompileMode = "auto",
    progress: bool = False,
    trace_seeds: int = 3,
) -> Evaluation:
    """Run every policy on seeds seed..seed+n_seeds−1 for ``horizon`` steps; metrics per seed.

    The run settings (``conf/eval/default.yaml`` is their home) have no defaults here; Q and R
    are the metrics' weights (None or 'identity': I). Every policy runs with ``filter``; a
    policy that records another one (an SOC-LQR model of another filter's data) is refused
    unless ``allow_filter_mismatch``. ``posterior='pf'`` runs the particle filter of
    :mod:`deepksoc.pf` (``particles`` per seed) on each policy's measurements.
    """
    simulate.ce.check_counts("eval", n_seeds=n_seeds, horizon=horizon)
    if not policies:
        raise ConfigError("eval: no policies to evaluate")
    filt = filters.resolve(filter, system, closed_loop=True)
    try:
        posterior = Posterior(getattr(posterior, "value", posterior))
    except ValueError:
        raise ConfigError(f"eval.posterior must be one of {[p.value for p in Posterior]}, "
                          f"got {posterior!r}") from None
    if posterior is Posterior.pf:
        simulate.ce.check_counts("eval", particles=particles)
    for name, policy in policies.items():
        if getattr(policy, "filter", None) is not None:
            source = getattr(policy, "source", None)
            what = f"policy {name!r}" + (f" (model {source})" if source else "")
            filters.check_recorded(policy.filter, filt, what,
                                   allow=allow_filter_mismatch, key="eval.allow_filter_mismatch")
    Qm = weight_matrix("eval.Q", Q, system.state_dim)
    Rm = weight_matrix("eval.R", R, system.input_dim, definite=True)
    seeds = list(range(seed, seed + n_seeds))
    noise = simulate.seed_noise(system, seeds, horizon, truncation=truncation, x0=x0)
    rows, diverged, traces = [], {}, {}
    for name, policy in policies.items():
        run = simulate.closed_loop(system, policy, noise, filter=filt, compile=compile,
                                   progress=progress)
        moments = None
        if posterior is Posterior.pf:
            moments = pf.bootstrap(system, run.u, run.y, particles=particles, seeds=seeds,
                                   progress=progress)
        per_seed = run_metrics(system, run, Qm, Rm, getattr(policy, "objective", None), moments)
        for i, s in enumerate(seeds):
            rows.append({"policy": name, "filter": filt.name, "seed": s,
                         **{k: float(per_seed[k][i]) for k in METRICS}})
        diverged[name] = [seeds[i] for i in (run.diverged >= 0).nonzero().flatten().tolist()]
        k = min(trace_seeds, n_seeds)
        traces[name] = {
            "x": run.x[:k].numpy(), "mean": run.mean[:k].numpy(),
            "mean_filt": run.mean_filt[:k].numpy(),
            "trace_cov": torch.diagonal(run.cov[:k], dim1=-2, dim2=-1).sum(-1).numpy(),
            "u": run.u[:k].numpy(),
        }
    return Evaluation(rows=rows, diverged=diverged, traces=traces, state_dim=system.state_dim,
                      output_dim=system.output_dim, horizon=horizon, filter=filt.name)
