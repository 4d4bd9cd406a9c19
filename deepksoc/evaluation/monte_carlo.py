"""Closed-loop Monte Carlo: every policy on the same seeds with the same noise (common random
numbers). Seed s draws its true x0, process and measurement noise from its own generator, so a
seed's numbers do not depend on how many seeds run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from deepksoc import checks, filters, pf, simulate, streams
from deepksoc.costs import Cost
from deepksoc.errors import ConfigError
from deepksoc.evaluation.metrics import METRICS, run_metrics
from deepksoc.options import InitialState, Posterior


@dataclass
class Evaluation:
    """rows: one dict per (policy, seed); traces: a few seeds' trajectories per policy for
    figures; the run's sizes (state and output dimensions, steps) for the consistency bands; the
    filter that ran (its name, as in the rows, and its label for tables); the bound past which
    a seed counted as diverged."""

    rows: list[dict]
    diverged: dict[str, list[int]]
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    state_dim: int = 0
    output_dim: int = 0
    horizon: int = 0
    filter: str = ""
    filter_label: str = ""
    divergence_bound: float | None = None
    # policy -> its design's CE check (deepksoc.design_check), for the policies that have one
    design_checks: dict[str, dict] = field(default_factory=dict)
    # what a saved evaluation records of how it was made (its cache key: deepksoc.pipeline.cache)
    meta: dict = field(default_factory=dict)

    def column(self, policy: str, metric: str) -> np.ndarray:
        return np.array([r[metric] for r in self.rows if r["policy"] == policy], dtype=float)

    @property
    def policies(self) -> list[str]:
        return list(dict.fromkeys(r["policy"] for r in self.rows))


def run_settings(e) -> dict:
    """The keyword arguments of :func:`evaluate` that an ``eval`` config node holds (all but
    the sizes, the seed, the filter and the cost, which are groups of their own)."""
    return dict(truncation=e.truncation, x0=e.x0,
                allow_filter_mismatch=bool(e.allow_filter_mismatch), posterior=e.posterior,
                particles=posterior_particles(e), divergence_bound=e.divergence_bound,
                kernel_cache=e.kernel_cache)


def posterior_particles(e) -> int:
    """The posterior yardstick's particles per seed: ``eval.particles``, or where it is null the
    particle filter's own (``conf/filter/pf.yaml``, their one home)."""
    return e.particles if e.particles is not None else filters.build("pf").particles


def evaluate(
    system,
    policies: dict,
    *,
    n_seeds: int,
    horizon: int,
    seed: int,
    cost: Cost,
    truncation: float | None,
    x0: InitialState | str,
    filter: filters.BeliefFilter,
    allow_filter_mismatch: bool,
    posterior: Posterior | str,
    particles: int,
    divergence_bound: float | None,
    compile: simulate.CompileMode = "auto",
    progress: bool = False,
    trace_seeds: int = 3,
    fuse: bool = True,
    kernel_cache: str | None = None,
) -> Evaluation:
    """Run every policy on seeds seed..seed+n_seeds−1 for ``horizon`` steps; metrics per seed.

    The run settings (``conf/eval/default.yaml`` is their home) have no defaults here; ``cost``
    (``conf/cost/``) weighs the metrics. Every policy runs with ``filter``; a policy that
    records another one (an SOC-LQR model of another filter's data) is refused unless
    ``allow_filter_mismatch``. ``posterior='pf'`` runs the particle filter of
    :mod:`deepksoc.pf` (``particles`` per seed) on each policy's measurements. A seed whose
    run became non-finite, or whose state or estimate passed ``divergence_bound``, is
    reported as diverged (its metrics NaN), not folded into the statistics. ``fuse``: compute
    an affine policy inside the closed loop's fused step (:func:`deepksoc.simulate.closed_loop`);
    ``kernel_cache``: a directory that keeps the compiled closed-loop kernels across processes
    (:mod:`deepksoc.simulate.kernel_cache`).
    """
    checks.positive_int("eval.n_seeds", n_seeds)
    checks.positive_int("eval.horizon", horizon)
    checks.count("eval.seed", seed)  # the first seed: a stream's key (deepksoc.streams)
    if not policies:
        raise ConfigError("eval: no policies to evaluate")
    filt = filters.require(filter)
    cost.state_weight(system.state_dim), cost.input_weight(system.input_dim)  # shapes, by key
    posterior = checks.option(Posterior, "eval.posterior", posterior)
    if posterior is Posterior.pf:
        checks.integer("eval.particles", particles, minimum=2)
    policies = {name: simulate.as_policy(p) for name, p in policies.items()}
    for name, policy in policies.items():
        source = policy.record.source
        what = f"policy {name!r}" + (f" (model {source})" if source else "")
        filters.check_recorded(policy.record.filter, filt, what,
                               allow=allow_filter_mismatch, key="eval.allow_filter_mismatch")
    kernel_cache = simulate.kernel_cache.directory(kernel_cache, "eval.kernel_cache")
    seeds = list(range(seed, seed + n_seeds))
    noise = simulate.seed_noise(system, seeds, horizon, truncation=truncation, x0=x0)
    rows, diverged, traces = [], {}, {}
    runs = simulate.closed_loops(system, policies, noise, filter=filt, compile=compile,
                                 progress=progress, divergence_bound=divergence_bound, fuse=fuse,
                                 kernel_cache=kernel_cache)
    for name, policy in policies.items():
        run = runs[name]
        moments = None
        if posterior is Posterior.pf:
            moments = pf.bootstrap(system, run.u, run.y, particles=particles, seeds=seeds,
                                   progress=progress, compile=compile)
        per_seed = run_metrics(system, run, cost, policy.objective, moments)
        columns = {k: torch.as_tensor(per_seed[k], dtype=torch.float64).tolist() for k in METRICS}
        for i, s in enumerate(seeds):
            rows.append({"policy": name, "filter": filt.name, "seed": s,
                         **{k: columns[k][i] for k in METRICS}})
        diverged[name] = [seeds[i] for i in (run.diverged >= 0).nonzero().flatten().tolist()]
        k = min(trace_seeds, n_seeds)
        traces[name] = {
            "x": run.x[:k].numpy(), "mean": run.mean[:k].numpy(),
            "mean_filt": run.mean_filt[:k].numpy(),
            "trace_cov": sum(run.cov_entries[i, i][:, :k] for i in range(system.state_dim)).T.numpy(),
            "u": run.u[:k].numpy(),
        }
    design_checks = {name: dict(p.report["ce_check"]) for name, p in policies.items()
                     if "ce_check" in p.report}
    return Evaluation(rows=rows, diverged=diverged, traces=traces, state_dim=system.state_dim,
                      output_dim=system.output_dim, horizon=horizon, filter=filt.name,
                      filter_label=filt.label, divergence_bound=divergence_bound,
                      design_checks=design_checks, meta={streams.META_KEY: streams.DRAWS})
