"""Reporting an :class:`~deepksoc.evaluation.monte_carlo.Evaluation`: medians with their
intervals (:mod:`deepksoc.evaluation.intervals`), paired per-seed comparisons, the summary,
results.csv and the figures."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from deepksoc import streams
from deepksoc._atomic import atomic_write
from deepksoc.evaluation.intervals import (
    CONFIDENCE,
    MEDIAN_INTERVAL,
    median_interval,
    percentile_mean,
)
from deepksoc.evaluation.metrics import METRICS
from deepksoc.evaluation.monte_carlo import Evaluation

COLUMNS = ("policy", "filter", "seed") + METRICS


def paired(ev: Evaluation, a: str, b: str, metric: str = "realised_cost") -> dict[str, float]:
    """Per-seed difference a − b of ``metric`` (common random numbers: the same noise per seed):
    its median with a 95% interval, and the fraction of seeds on which a is lower."""
    d = ev.column(a, metric) - ev.column(b, metric)
    med, lo, hi = median_interval(d)
    ok = d[np.isfinite(d)]
    return {"median": med, "low": lo, "high": hi,
            "fraction_lower": float(np.mean(ok < 0)) if ok.size else float("nan")}


def paired_text(ev: Evaluation, a: str, b: str, metric: str = "realised_cost") -> str:
    p = paired(ev, a, b, metric)
    return (f"paired, per seed: {metric} {a} − {b} median {p['median']:+.3g} "
            f"[{p['low']:+.3g}, {p['high']:+.3g}]; {a} lower on {p['fraction_lower']:.0%} of the seeds")


def paired_mean(ev: Evaluation, a: str, b: str, metric: str = "realised_cost",
                n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Per-seed difference a − b of ``metric`` over the seeds where both are finite: its mean
    and 95% percentile bootstrap interval (:func:`~deepksoc.evaluation.intervals.percentile_mean`:
    heavy-tailed differences of diverging controllers have no BCa interval worth the cost)."""
    return percentile_mean(ev.column(a, metric) - ev.column(b, metric), n_boot, seed)


def tail_and_paired_table(ev: Evaluation, policies, against: str | None) -> str:
    """Per policy: the seeds whose realised cost is finite, its mean, median and max over them,
    the fraction diverged, the mean fraction of steps on a fallback gain, the median online
    compute, and the :func:`paired_mean` difference against ``against``."""
    lines = ["| policy | finite seeds | mean | median | max | diverged | fallback steps | "
             "online compute (s) | paired mean difference |", "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for policy in policies:
        cost = ev.column(policy, "realised_cost")
        ok = np.isfinite(cost)
        paired_cell = "–"
        if against and policy != against:
            mean, lo, hi = paired_mean(ev, policy, against)
            if np.isfinite(mean):
                paired_cell = f"{mean:+.3g} [{lo:+.3g}, {hi:+.3g}]"
        lines.append(
            f"| {policy} | {ok.sum()} | {np.mean(cost[ok]):.4g} | {np.median(cost[ok]):.4g} | "
            f"{np.max(cost[ok]):.4g} | {1 - ok.mean():.3f} | "
            f"{np.nanmean(ev.column(policy, 'fallback_steps')):.3f} | "
            f"{np.nanmedian(ev.column(policy, 'online_compute')):.2e} | {paired_cell} |")
    return "\n".join(lines)


def chi2_band(dof_per_term: int, terms: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The two-sided band of the mean of ``terms`` independent χ²(dof) values: K·mean ~ χ²(K·dof)
    (Bar-Shalom, Li & Kirubarajan, §5.4)."""
    # χ²(k).ppf(q) = 2·P⁻¹(k/2, q): scipy.special's, not scipy.stats' (whose import is seconds)
    from scipy.special import gammaincinv

    k = terms * dof_per_term
    lo, hi = (2.0 * gammaincinv(k / 2.0, q) for q in ((1 - confidence) / 2, (1 + confidence) / 2))
    return float(lo / terms), float(hi / terms)


def consistency_table(ev: Evaluation) -> str:
    """Per policy: the mean NEES and NIS over seeds and steps, each with the 95% χ² band a
    consistent filter's mean would fall in (seeds × steps terms, taken as independent), and
    whether it does; and the mean error-to-trace ratio."""
    lines = [f"| policy | mean NEES | χ² band (n = {ev.state_dim}) | inside | mean NIS | χ² band "
             f"(p = {ev.output_dim}) | inside | error / trace |", "|---|---:|---|---|---:|---|---|---:|"]
    for p in ev.policies:
        cells = []
        for metric, dof in (("nees", ev.state_dim), ("nis", ev.output_dim)):
            v = ev.column(p, metric)
            v = v[np.isfinite(v)]
            if not v.size:
                cells += ["–", "–", "–"]
                continue
            lo, hi = chi2_band(dof, v.size * ev.horizon)
            mean = float(v.mean())
            cells += [f"{mean:.3g}", f"[{lo:.3g}, {hi:.3g}]", "yes" if lo <= mean <= hi else "no"]
        ratio = ev.column(p, "error_to_trace")
        ratio = ratio[np.isfinite(ratio)]
        cells.append(f"{ratio.mean():.3g}" if ratio.size else "–")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


COMPARISON_COLUMNS = ("realised_cost", "wide_sense_cost", "design_objective", "estimation_error",
                      "posterior_error", "frac_observable")


def comparison_table(evaluations: dict, columns=COMPARISON_COLUMNS) -> str:
    """Markdown, one row per (filter, policy) of ``evaluations`` ({filter name: Evaluation}):
    medians with 95% intervals, the mean NEES and whether it lies in its 95% χ² band."""
    lines = ["| filter | policy | " + " | ".join(columns) + " | mean NEES (band) |",
             "|---|---|" + "---|" * (len(columns) + 1)]
    for ev in evaluations.values():
        for p in ev.policies:
            cells = []
            for m in columns:
                med, lo, hi = median_interval(ev.column(p, m))
                if not np.isfinite(med):
                    cells.append("–")  # no seed has it (no informative region, all diverged)
                    continue
                cells.append(f"{med:.3g}" if lo == hi == med else f"{med:.3g} [{lo:.3g}, {hi:.3g}]")
            nees = ev.column(p, "nees")
            nees = nees[np.isfinite(nees)]
            if nees.size:
                lo, hi = chi2_band(ev.state_dim, nees.size * ev.horizon)
                mean = float(nees.mean())
                inside = "inside" if lo <= mean <= hi else "outside"
                cells.append(f"{mean:.3g} ([{lo:.3g}, {hi:.3g}], {inside})")
            else:
                cells.append("–")
            lines.append(f"| {ev.filter_label} | {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def labelled_table(evaluations: dict, table) -> str:
    """``table(ev)`` (a markdown table, one row per policy) of every evaluation of
    ``evaluations`` ({filter: Evaluation}) under one header, the rows labelled 'policy (filter)'."""
    blocks = {name: (ev, table(ev).splitlines()) for name, ev in evaluations.items()}
    rows = next(iter(blocks.values()))[1][:2]
    for ev, block in blocks.values():
        rows += [line.replace(" |", f" ({ev.filter_label}) |", 1) for line in block[2:]]
    return "\n".join(rows)


# the console's table: these metrics, the last dropped first until its lines fit WIDTH
CONSOLE_METRICS = ("realised_cost", "estimation_error", "trace_cov", "online_compute",
                   "design_objective")
WIDTH = 120


def console_table(ev: Evaluation) -> str:
    """:func:`summary_table` of as many :data:`CONSOLE_METRICS` as fit in :data:`WIDTH`
    columns (at least the realised cost); summary.md holds every metric."""
    for n in range(len(CONSOLE_METRICS), 0, -1):
        table = summary_table(ev, CONSOLE_METRICS[:n])
        if max(map(len, table.splitlines())) <= WIDTH:
            break
    return table


def summary_table(ev: Evaluation, metrics=METRICS) -> str:
    """Markdown: one row per policy, median [95% CI] per metric, and the diverged count."""
    head = "| policy | " + " | ".join(metrics) + " | diverged |"
    lines = [head, "|---" * (len(metrics) + 2) + "|"]
    for p in ev.policies:
        cells = []
        for m in metrics:
            med, lo, hi = median_interval(ev.column(p, m))
            if not np.isfinite(med):
                cells.append("–")
            elif lo == hi == med:
                cells.append(f"{med:.3g}")
            else:
                cells.append(f"{med:.3g} [{lo:.3g}, {hi:.3g}]")
        n = len(ev.column(p, metrics[0]))
        lines.append(f"| {p} | " + " | ".join(cells) + f" | {len(ev.diverged.get(p, []))}/{n} |")
    return "\n".join(lines)


def diverged_note(ev: Evaluation) -> str:
    """What the diverged column counts."""
    bound = ("" if ev.divergence_bound is None else
             f", or whose true state or estimate passed ±{ev.divergence_bound:g} "
             f"(eval.divergence_bound)")
    return f"diverged: seeds whose run became non-finite{bound}; their metrics are left out."


def design_check_table(ev: Evaluation) -> str:
    """Each lifted policy's design check (:mod:`deepksoc.design_check`): the wide-sense cost its
    model predicted for it against its certainty-equivalence rollout's."""
    lines = ["| policy | predicted (lifted model) | CE rollout | gap | allowed | beliefs × steps |",
             "|---|---:|---:|---:|---:|---|"]
    for name, c in ev.design_checks.items():
        flag = " (flagged)" if c.get("flagged") else ""
        lines.append(f"| {name} | {c['predicted']:.4g} | {c['rollout']:.4g} | {c['gap']:+.3g}{flag} "
                     f"| ±{c.get('max_gap', float('nan')):g} | {c['beliefs']} × {c['horizon']} |")
    return "\n".join(lines)


def write_results(ev: Evaluation, out_dir: str | os.PathLike, *, threshold: float | None = None,
                  title: str = "", figures: bool = False) -> dict[str, Path]:
    """summary.md and, with ``figures``, fig3.png and fig4.png first, results.csv last: its
    presence marks a finished run."""
    out = Path(out_dir)
    paths = {"summary": out / "summary.md", **result_figures(out, figures),
             "results": out / "results.csv"}
    n_seeds = len(ev.column(ev.policies[0], METRICS[0]))
    text = (f"# {title or 'closed-loop evaluation'}\n\n{n_seeds} seeds (noise draws "
            f"{streams.draws_of(ev.meta)}: deepksoc.streams); {MEDIAN_INTERVAL}\n\n")
    text += summary_table(ev) + "\n\n" + diverged_note(ev)
    text += "\n\n## Filter consistency\n\n" + consistency_table(ev) + "\n"
    if ev.design_checks:
        text += "\n## Design checks\n\n" + design_check_table(ev) + "\n"
    atomic_write(paths["summary"], lambda fh: fh.write(text), "w")
    if figures:
        draw_figures(ev, paths["fig3"], paths["fig4"], threshold=threshold)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS)
    writer.writeheader()
    for r in ev.rows:
        writer.writerow({k: (r[k] if isinstance(r[k], str) else repr(r[k])) for k in COLUMNS})
    atomic_write(paths["results"], lambda fh: fh.write(buf.getvalue()), "w")
    return paths


EVALUATION_FILE = "evaluation.json"


def save_evaluation(ev: Evaluation, path: str | os.PathLike) -> Path:
    """An evaluation's rows, divergences, sizes and filter as JSON (atomically; no traces:
    the figures that need them are written beside it)."""
    blob = {"rows": ev.rows, "diverged": ev.diverged, "state_dim": ev.state_dim,
            "output_dim": ev.output_dim, "horizon": ev.horizon, "filter": ev.filter,
            "filter_label": ev.filter_label, "divergence_bound": ev.divergence_bound,
            "design_checks": ev.design_checks, "meta": ev.meta}
    return atomic_write(path, lambda fh: fh.write(json.dumps(blob)), "w")


def load_evaluation(path: str | os.PathLike) -> Evaluation:
    """The evaluation :func:`save_evaluation` wrote (without traces)."""
    blob = json.loads(Path(path).read_text())
    return Evaluation(rows=blob["rows"], diverged=blob["diverged"], state_dim=blob["state_dim"],
                      output_dim=blob["output_dim"], horizon=blob["horizon"],
                      filter=blob["filter"], filter_label=blob.get("filter_label", blob["filter"]),
                      divergence_bound=blob.get("divergence_bound"),
                      design_checks=blob.get("design_checks", {}), meta=blob.get("meta", {}))


FIG3_LABELS = (r"filtered $\sum_i x^i_{k|k}$", r"predicted tr $\Sigma_{k|k-1}$")
FIG4_LABELS = (r"true $\sum_i x^i_k$", r"predicted $\sum_i x^i_{k|k-1}$")


def figure3(ev: Evaluation, threshold: float | None = None):
    """Fig. 3: the filtered Σx_{k|k} and the predicted tr Σ_{k|k-1} over time, per controller
    (first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for name, tr in ev.traces.items():
        axes[0].plot(tr["mean_filt"][0].sum(-1), label=name, lw=0.8)
        axes[1].plot(tr["trace_cov"][0], label=name, lw=0.8)
    if threshold is not None:
        axes[0].axhline(threshold, color="k", ls="--", lw=0.6, label="informative boundary")
    for ax, label in zip(axes, FIG3_LABELS):
        ax.set_ylabel(label)
    axes[1].set_yscale("log")
    axes[1].set_xlabel("step k")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def figure4(ev: Evaluation):
    """Fig. 4: the true Σx_k and the filter's prediction Σx_{k|k-1}, per controller (first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(ev.traces)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.8 * len(names) + 0.5), sharex=True,
                             squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        tr = ev.traces[name]
        ax.plot(tr["x"][0].sum(-1), lw=0.8, label=FIG4_LABELS[0])
        ax.plot(tr["mean"][0].sum(-1), lw=0.8, ls="--", label=FIG4_LABELS[1])
        ax.set_title(name, fontsize=8)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("step k")
    fig.tight_layout()
    return fig


def result_figures(out: Path, figures: bool) -> dict[str, Path]:
    """{"fig3": …, "fig4": …} in ``out`` where ``figures`` are drawn, else nothing."""
    return {"fig3": out / "fig3.png", "fig4": out / "fig4.png"} if figures else {}


def draw_figures(ev: Evaluation, fig3: Path, fig4: Path, threshold: float | None = None) -> None:
    """Write :func:`figure3` and :func:`figure4` (atomically)."""
    import matplotlib.pyplot as plt

    for fig, path in ((figure3(ev, threshold), fig3), (figure4(ev), fig4)):
        _save_fig(fig, path)
        plt.close(fig)


def _save_fig(fig, path: Path) -> None:
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=110, format="png"))


# -- several evaluations side by side (the comparison scripts' tables and plot) ---------------

def realised_costs(ev: Evaluation, policy: str) -> np.ndarray:
    """Realised costs per seed, a diverged seed as +inf (the worst), not left out."""
    c = ev.column(policy, "realised_cost")
    return np.where(np.isfinite(c), c, np.inf)


def tail_table(evaluations: dict) -> str:
    """Per (filter, policy): the median, mean and upper quantiles of the realised cost (what a
    median hides where some seeds blow up)."""
    lines = ["| filter | policy | median | mean | 90% quantile | 99% quantile | max |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for ev in evaluations.values():
        for p in ev.policies:
            c = realised_costs(ev, p)
            q = np.quantile(c, [0.5, 0.9, 0.99])
            lines.append(f"| {ev.filter_label} | {p} | {q[0]:.3g} | {np.mean(c):.3g} | "
                         f"{q[1]:.3g} | {q[2]:.3g} | {np.max(c):.3g} |")
    return "\n".join(lines)


def ceiling_of(ev: Evaluation, candidates) -> str:
    """The candidate policy with the lowest mean realised cost (the policy search's objective)."""
    return min(candidates, key=lambda p: float(np.mean(realised_costs(ev, p))))


def paired_table(evaluations: dict, pairs_of) -> str:
    """Paired per-seed differences of the realised cost: for each evaluation the pairs
    ``pairs_of(ev)`` [(a, b), ...], the median of a − b [95%] and how often a is lower."""
    lines = ["| filter | comparison | median difference [95%] | first lower on |",
             "|---|---|---|---:|"]
    for ev in evaluations.values():
        for a, b in pairs_of(ev):
            d = paired(ev, a, b)
            lines.append(f"| {ev.filter_label} | {a} − {b} | {d['median']:+.3g} "
                         f"[{d['low']:+.3g}, {d['high']:+.3g}] | {d['fraction_lower']:.0%} |")
    return "\n".join(lines)


def ratio_table(evaluations: dict, reference_of, label: str = "reference") -> str:
    """Each policy's realised cost over the reference policy's (``reference_of(ev)``, headed
    ``label``), of the medians and of the means."""
    names = next(iter(evaluations.values())).policies
    lines = [f"| filter | {label} | statistic | " + " | ".join(names) + " |",
             "|---|---|---|" + "---:|" * len(names)]
    for ev in evaluations.values():
        top = reference_of(ev)
        for stat, fn in (("median", np.median), ("mean", np.mean)):
            vals = {p: float(fn(realised_costs(ev, p))) for p in ev.policies}
            lines.append(f"| {ev.filter_label} | {top} | {stat} | "
                         + " | ".join(f"{vals[p] / vals[top]:.3g}" for p in names) + " |")
    return "\n".join(lines)


def _cell(ev: Evaluation, policy: str, metric: str) -> str:
    med, lo, hi = median_interval(ev.column(policy, metric))
    if not np.isfinite(med):
        return "–"
    if metric == "online_compute":
        return f"{med:.2g}"
    return f"{med:.3g}" if lo == hi == med else f"{med:.3g} [{lo:.3g}, {hi:.3g}]"


def _nees(ev: Evaluation, policy: str) -> str:
    v = ev.column(policy, "nees")
    v = v[np.isfinite(v)]
    if not v.size:
        return "–"
    lo, hi = chi2_band(ev.state_dim, v.size * ev.horizon)
    mean = float(v.mean())
    return f"{mean:.3g} ({'inside' if lo <= mean <= hi else 'outside'})"


def controllers_table(rows, columns) -> str:
    """One line per (system, evaluation, policy, label) of ``rows``: the medians [95%] of
    ``columns``, the mean realised cost, the mean NEES with its band, the diverged count."""
    lines = ["| system | filter | policy | seeds × steps | " + " | ".join(columns)
             + " | mean realised_cost | mean NEES (95% band) | diverged |",
             "|---|---|---|---|" + "---|" * (len(columns) + 3)]
    for system, ev, policy, label in rows:
        n = len(ev.column(policy, "realised_cost"))
        cells = [_cell(ev, policy, m) for m in columns]
        lines.append(f"| {system} | {ev.filter_label} | {label} | {n} × {ev.horizon} | "
                     + " | ".join(cells) + f" | {np.mean(realised_costs(ev, policy)):.3g} | "
                     f"{_nees(ev, policy)} | {len(ev.diverged.get(policy, []))}/{n} |")
    return "\n".join(lines)


def against_table(rows, policy: str, others) -> str:
    """For each (system, evaluation) of ``rows``: ``policy`` − each of ``others``, paired per
    seed, in realised and in wide-sense cost."""
    lines = [f"| system | filter | {policy} − | median difference of realised cost [95%] | "
             f"{policy} lower on | {policy} wide-sense cost − | median difference [95%] |",
             "|---|---|---|---|---:|---|---|"]
    for system, ev in rows:
        for other in others:
            d = paired(ev, policy, other)
            w = paired(ev, policy, other, "wide_sense_cost")
            lines.append(f"| {system} | {ev.filter_label} | {other} | {d['median']:+.3g} "
                         f"[{d['low']:+.3g}, {d['high']:+.3g}] | {d['fraction_lower']:.0%} | "
                         f"{other} | {w['median']:+.3g} [{w['low']:+.3g}, {w['high']:+.3g}] |")
    return "\n".join(lines)


def cost_against_compute(points, path: Path) -> Path:
    """Realised cost (median) against online compute, one panel per system: ``points`` are
    (system, evaluation, policy, label, hollow), one point each (hollow: a run of fewer seeds
    and steps); the marker tells the filter apart. Written atomically."""
    panels: dict = {}
    for name, *point in points:
        panels.setdefault(name, []).append(tuple(point))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels) + 2.5, 4), squeeze=False)
    markers = {"ekf": "o", "ukf": "s"}
    for ax, (name, points) in zip(axes[0], panels.items()):
        colours = {}
        for ev, policy, label, hollow in points:
            colour = colours.setdefault(policy.split(" ")[0], f"C{len(colours)}")
            cost = median_interval(ev.column(policy, "realised_cost"))[0]
            compute = median_interval(ev.column(policy, "online_compute"))[0]
            if not (np.isfinite(cost) and np.isfinite(compute)):
                continue
            ax.scatter(compute, cost, marker=markers.get(ev.filter, "^"),
                       facecolors="none" if hollow else colour, edgecolors=colour,
                       label=f"{label} ({ev.filter_label})")
        ax.set_xscale("log")
        ax.set_xlabel("online compute per step per trajectory (s)")
        ax.set_ylabel("realised cost (median)")
        ax.set_title(name)
    handles, labels = axes[0, -1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=6, loc="center right")
    fig.tight_layout(rect=(0, 0, 1 - 2.4 / fig.get_figwidth(), 1))
    _save_fig(fig, Path(path))
    plt.close(fig)
    return Path(path)
