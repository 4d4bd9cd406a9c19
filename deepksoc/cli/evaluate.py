"""``python -m deepksoc.evaluate``: closed-loop Monte Carlo of CE-LQR, SOC-LQR(s) and yardsticks."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from deepksoc import design, evaluate, filters, mpc, policies, schemas, systems
from deepksoc.cli import _entry as entry
from deepksoc.config import compile_kwargs, config_dir, plain, require_complete
from deepksoc.costs import weight_matrix
from deepksoc.errors import ConfigError

BUILTIN = ("ce_lqr", "full_information", "zero", "mpc")
log = logging.getLogger("deepksoc.evaluate")


def build_policies(system, cfg, filt) -> dict:
    """The configured policies: built-ins from the plant (the MPC from the ``mpc`` node, planning
    with the loop's filter ``filt``), SOC-LQR and searched policies from their files."""
    e = cfg.eval
    Q, R = plain(e.Q), plain(e.R)
    unknown = [p for p in e.policies if p not in BUILTIN]
    if unknown:
        raise ConfigError(f"eval.policies: unknown policy {unknown[0]!r}; built-ins are {BUILTIN}, "
                          f"SOC-LQR policies go in eval.model / eval.models")
    out = {}
    if {"ce_lqr", "full_information"} & set(e.policies):
        K = design.ce_gain(system, Q, R).K
    for name in e.policies:
        if name == "ce_lqr":
            out[name] = policies.CELQR(K, Q, R)
        elif name == "full_information":
            out[name] = policies.FullInformationLQR(K, Q, R)
        elif name == "mpc":
            out[name] = mpc.from_config(cfg.mpc, system, filt, Q, R)
        else:
            out[name] = policies.ZeroInput(system.input_dim)
    named = dict(e.models)
    if e.model:
        named = {"soc_lqr": e.model, **named}
    for name, path in named.items():
        if name in out:
            raise ConfigError(f"eval.models: name {name!r} is already a built-in policy")
        policy = policies.load(path)
        if policy.state_dim != system.state_dim:
            raise ConfigError(
                f"eval.models.{name}: {path} was made for state dimension {policy.state_dim}, "
                f"system '{system.name}' has {system.state_dim}")
        systems.check_recorded(policy.recorded_system, system, f"eval.models.{name}: {path}",
                               allow=bool(cfg.allow_system_mismatch))
        if e.uncertainty_weight is not None and isinstance(policy, policies.SOCLQR):
            policy = policies.soc_lqr(policy.model, {**policy.design,
                                                     "uncertainty_weight": float(e.uncertainty_weight)})
        out[name] = policy
    return out


def run(cfg: DictConfig, out_dir: str | Path | None = None):
    require_complete(cfg, "deepksoc.evaluate")
    system = systems.from_config(cfg.system)
    filt = filters.resolve(cfg.filter, system, closed_loop=True)
    e = cfg.eval
    # checked here so that a bad weight is named by its key before any policy is built
    weight_matrix("eval.Q", plain(e.Q), system.state_dim)
    weight_matrix("eval.R", plain(e.R), system.input_dim, definite=True)
    pols = build_policies(system, cfg, filt)
    out_dir = Path(out_dir or cfg.get("out_dir") or HydraConfig.get().runtime.output_dir)
    # results.csv marks a finished run: an older one must not vouch for this run if it dies
    (out_dir / "results.csv").unlink(missing_ok=True)
    log.info("evaluate: system %s, %s, policies %s, seeds %d..%d x %d steps, true x0 %s, "
             "posterior %s", system.name, filters.describe(filt), ", ".join(pols), e.seed,
             e.seed + e.n_seeds - 1, e.horizon, e.x0.value, e.posterior.value)
    start = time.perf_counter()
    progress = entry.on_terminal() if e.progress is None else bool(e.progress)
    ev = evaluate.evaluate(
        system, pols, n_seeds=int(e.n_seeds), horizon=int(e.horizon), seed=int(e.seed),
        filter=filt, progress=progress, **evaluate.run_settings(e), **compile_kwargs(cfg))
    log.info("closed loops done in %.1f s; diverged: %s", time.perf_counter() - start,
             {k: len(v) for k, v in ev.diverged.items()})
    threshold = getattr(system, "threshold", None)
    paths = evaluate.write_results(ev, out_dir, threshold=threshold,
                                   title=f"{system.name}, {filters.describe(filt)}: {e.n_seeds} "
                                         f"seeds x {e.horizon} steps")
    log.info("wrote %s", ", ".join(str(p) for p in paths.values()))
    return ev, paths


schemas.register()


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="evaluate")
@entry.task("deepksoc.evaluate")
def hydra_main(cfg: DictConfig) -> float:
    ev, paths = run(cfg)
    print(evaluate.summary_table(ev))
    print("\n" + evaluate.consistency_table(ev))
    print("\n" + "\n".join(f"{k}: {v}" for k, v in paths.items()))
    # for sweepers: the median realised cost of the last policy listed
    return float(evaluate.bootstrap_median(ev.column(ev.policies[-1], "realised_cost"))[0])


def main() -> None:
    """The command line (``python -m deepksoc.evaluate``, ``deepksoc-evaluate``)."""
    entry.run(hydra_main)
