"""Closed-loop Monte Carlo evaluation of policies against the real plant and the real eKF.

Every policy runs on the same seeds with the same noise (common random numbers):
seed s draws its true x0, process and measurement noise from its own generator
(``base_seed + s``), so a seed's numbers do not depend on how many seeds run.

Per seed, time-averaged over k = 0..N−1 (eq. 3 and eq. 4 add the terminal term /N):

    realised_cost              (1/N)[x_NᵀQx_N + Σ x_kᵀQx_k + u_kᵀRu_k]   true state (eq. 3)
    wide_sense_cost            (1/N)[terminal + Σ x̂ᵀQx̂ + tr(QΣ) + uᵀRu]  filter's view (eq. 4)
    reference_cost             (1/N) Σ tr(QΣ_{k|k-1}) + uᵀRu         Table 1's "achieved cost"
    estimation_error           (1/N) Σ ‖x_{k|k-1} − x_k‖²
    estimation_error_per_entry estimation_error / n                   the authors' ε
    trace_cov                  (1/N) Σ tr Σ_{k|k-1}
    frac_observable            fraction of steps with the true state in the system's
                               informative region (paper: Σx ≥ 3); NaN if it has none

A diverged run (non-finite or non-PD filter) gets NaN metrics and is counted in the
summary's ``diverged`` column, never folded into a median.

``python -m deepksoc.evaluate`` (Hydra) writes results.csv, summary.md, fig3.png, fig4.png.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from deepksoc import simulate
from deepksoc._atomic import atomic_write
from deepksoc.design import weight_matrix
from deepksoc.errors import ConfigError

METRICS = (
    "realised_cost",
    "wide_sense_cost",
    "reference_cost",
    "estimation_error",
    "estimation_error_per_entry",
    "trace_cov",
    "frac_observable",
)
COLUMNS = ("policy", "seed") + METRICS


def seed_noise(system, seeds, horizon: int, *, truncation=None, x0: str = "prior") -> simulate.Noise:
    """Noise of each seed from its own generator, stacked along the batch."""
    if x0 not in ("prior", "zero"):
        raise ConfigError(f"eval.x0 must be 'prior' or 'zero', got {x0!r}")
    parts = []
    for s in seeds:
        g = torch.Generator().manual_seed(int(s))
        kwargs = {}
        if x0 == "zero":
            kwargs = dict(x0_mean=torch.zeros(system.state_dim, dtype=system.dtype),
                          x0_cov=torch.zeros(system.state_dim, system.state_dim,
                                             dtype=system.dtype))
        parts.append(simulate.sample_noise(system, 1, horizon, g, truncation=truncation, **kwargs))
    return simulate.Noise(
        x0=torch.cat([p.x0 for p in parts], 0),
        w=torch.cat([p.w for p in parts], 2),
        v=torch.cat([p.v for p in parts], 2),
    )


def run_metrics(system, run: simulate.ClosedLoop, Q: Tensor, R: Tensor) -> dict[str, Tensor]:
    """Per-seed metrics (B,) of a closed-loop run; NaN for diverged seeds."""
    x, u = run.x, run.u
    N = u.shape[1]
    n = system.state_dim
    mean, cov = run.mean, run.cov
    quad = lambda v, M: torch.einsum("bti,ij,btj->bt", v, M, v)  # noqa: E731
    tr_q = torch.einsum("ij,btji->bt", Q, cov)
    state = quad(x, Q)
    est = quad(mean, Q) + tr_q
    control = quad(u, R)
    err = ((mean[:, :N] - x[:, :N]) ** 2).sum(-1)
    out = {
        "realised_cost": (state[:, :N].sum(1) + control.sum(1) + state[:, N]) / N,
        "wide_sense_cost": (est[:, :N].sum(1) + control.sum(1) + est[:, N]) / N,
        "reference_cost": (tr_q[:, :N] + control).mean(1),
        "estimation_error": err.mean(1),
        "estimation_error_per_entry": err.mean(1) / n,
        "trace_cov": torch.diagonal(cov[:, :N], dim1=-2, dim2=-1).sum(-1).mean(1),
    }
    region = system.informative(x[:, :N].reshape(-1, n))
    if region is None:
        out["frac_observable"] = torch.full((x.shape[0],), float("nan"), dtype=x.dtype)
    else:
        out["frac_observable"] = region.reshape(x.shape[0], N).to(x.dtype).mean(1)
    bad = run.diverged >= 0
    for k in out:
        out[k] = torch.where(bad, torch.full_like(out[k], float("nan")), out[k])
    return out


@dataclass
class Evaluation:
    """rows: one dict per (policy, seed); traces: a few seeds' trajectories per policy for figures."""

    rows: list[dict]
    diverged: dict[str, list[int]]
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def column(self, policy: str, metric: str) -> np.ndarray:
        return np.array([r[metric] for r in self.rows if r["policy"] == policy], dtype=float)

    @property
    def policies(self) -> list[str]:
        return list(dict.fromkeys(r["policy"] for r in self.rows))


def evaluate(
    system,
    policies: dict,
    *,
    n_seeds: int,
    horizon: int,
    seed: int = 0,
    Q=None,
    R=None,
    truncation: float | None = None,
    x0: str = "prior",
    compile="auto",
    progress: bool = False,
    trace_seeds: int = 3,
) -> Evaluation:
    """Run every policy on seeds seed..seed+n_seeds−1 for ``horizon`` steps; metrics per seed."""
    for key, val in (("n_seeds", n_seeds), ("horizon", horizon)):
        if not isinstance(val, int) or isinstance(val, bool) or val < 1:
            raise ConfigError(f"eval.{key} must be a positive integer, got {val!r}")
    if not policies:
        raise ConfigError("eval: no policies to evaluate")
    Qm = weight_matrix("Q", Q, system.state_dim)
    Rm = weight_matrix("R", R, system.input_dim, definite=True)
    seeds = list(range(seed, seed + n_seeds))
    noise = seed_noise(system, seeds, horizon, truncation=truncation, x0=x0)
    rows, diverged, traces = [], {}, {}
    for name, policy in policies.items():
        run = simulate.closed_loop(system, policy, noise, compile=compile, progress=progress)
        per_seed = run_metrics(system, run, Qm, Rm)
        for i, s in enumerate(seeds):
            rows.append({"policy": name, "seed": s,
                         **{k: float(per_seed[k][i]) for k in METRICS}})
        diverged[name] = [seeds[i] for i in (run.diverged >= 0).nonzero().flatten().tolist()]
        k = min(trace_seeds, n_seeds)
        traces[name] = {
            "x": run.x[:k].numpy(), "mean": run.mean[:k].numpy(),
            "mean_filt": run.mean_filt[:k].numpy(),
            "trace_cov": torch.diagonal(run.cov[:k], dim1=-2, dim2=-1).sum(-1).numpy(),
            "u": run.u[:k].numpy(),
        }
    return Evaluation(rows=rows, diverged=diverged, traces=traces)


# -- reporting ------------------------------------------------------------------------------
def bootstrap_median(values: np.ndarray, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Median and its 95% percentile-bootstrap interval, ignoring NaN (diverged) entries."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n_boot, v.size))
    meds = np.median(v[idx], axis=1)
    return float(np.median(v)), float(np.quantile(meds, 0.025)), float(np.quantile(meds, 0.975))


def summary_table(ev: Evaluation, metrics=METRICS) -> str:
    """Markdown: one row per policy, median [95% CI] per metric, and the diverged count."""
    head = "| policy | " + " | ".join(metrics) + " | diverged |"
    lines = [head, "|---" * (len(metrics) + 2) + "|"]
    for p in ev.policies:
        cells = []
        for m in metrics:
            med, lo, hi = bootstrap_median(ev.column(p, m))
            cells.append("–" if not np.isfinite(med) else f"{med:.3g} [{lo:.3g}, {hi:.3g}]")
        n = len(ev.column(p, metrics[0]))
        lines.append(f"| {p} | " + " | ".join(cells) + f" | {len(ev.diverged.get(p, []))}/{n} |")
    return "\n".join(lines)


def write_results(ev: Evaluation, out_dir: str | os.PathLike, *, threshold: float | None = None,
                  title: str = "") -> dict[str, Path]:
    """summary.md and the figures first, results.csv last: its presence marks a finished run."""
    out = Path(out_dir)
    paths = {"summary": out / "summary.md", "fig3": out / "fig3.png", "fig4": out / "fig4.png",
             "results": out / "results.csv"}
    n_seeds = len(ev.column(ev.policies[0], METRICS[0]))
    text = f"# {title or 'closed-loop evaluation'}\n\n{n_seeds} seeds; median [95% bootstrap CI]\n\n"
    atomic_write(paths["summary"], lambda fh: fh.write(text + summary_table(ev) + "\n"), "w")
    figures(ev, paths["fig3"], paths["fig4"], threshold=threshold)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS)
    writer.writeheader()
    for r in ev.rows:
        writer.writerow({k: (r[k] if isinstance(r[k], str) else repr(r[k])) for k in COLUMNS})
    atomic_write(paths["results"], lambda fh: fh.write(buf.getvalue()), "w")
    return paths


def figures(ev: Evaluation, fig3: Path, fig4: Path, threshold: float | None = None) -> None:
    """Fig. 3: Σx_{k|k} and tr Σ_{k|k-1} over time per controller; Fig. 4: true vs estimated Σx."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name, tr in ev.traces.items():
        axes[0].plot(tr["mean_filt"][0].sum(-1), label=name, lw=0.8)
        axes[1].plot(tr["trace_cov"][0], label=name, lw=0.8)
    if threshold is not None:
        axes[0].axhline(threshold, color="k", ls="--", lw=0.6, label="informative boundary")
    axes[0].set_ylabel(r"$\sum_i x^i_{k|k}$")
    axes[1].set_ylabel(r"tr $\Sigma_{k|k-1}$")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("step k")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save_fig(fig, fig3)
    plt.close(fig)

    names = list(ev.traces)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.8 * len(names) + 0.5), sharex=True,
                             squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        tr = ev.traces[name]
        ax.plot(tr["x"][0].sum(-1), lw=0.8, label="true Σx")
        ax.plot(tr["mean"][0].sum(-1), lw=0.8, ls="--", label=r"estimate $\sum x_{k|k-1}$")
        ax.set_title(name, fontsize=8)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("step k")
    fig.tight_layout()
    _save_fig(fig, fig4)
    plt.close(fig)


def _save_fig(fig, path: Path) -> None:
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=110, format="png"))


if __name__ == "__main__":  # pragma: no cover - exercised through the CLI tests
    from deepksoc.cli.evaluate import main

    main()
