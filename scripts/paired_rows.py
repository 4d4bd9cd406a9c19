"""Paired differences between two rows of a benchmark run: per filter, each pair a:b's per-seed
difference of the realised cost (the same seeds and noise), its mean with a 95% percentile
bootstrap interval (deepksoc.evaluation.report.paired_mean) and the share of seeds where a is
lower — what a "beats" in docs/benchmarks.md rests on. ``--worst K`` adds the K seeds of the
largest a − b and their share of the summed difference: whether a gap is every seed's or a few's.

    python scripts/paired_rows.py outputs/benchmark/unknown_pole soc_lqr_deep:ce_lqr soc_lqr_deep:soc_lqr_dmd
    python scripts/paired_rows.py outputs/benchmark/unknown_gain --worst 5 belief_ilqg:ce_sdre
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from deepksoc import evaluation
from deepksoc.evaluation.monte_carlo import Evaluation


def pair(folder: Path, a: str, b: str) -> Evaluation:
    """The rows of controllers ``a`` and ``b`` saved in ``folder`` (a filter's subfolder of a
    benchmark's out_dir) on the seeds both ran (the planners run on the first of the
    evaluation's seeds), in the same seed order, as one evaluation."""
    rows = {name: {r["seed"]: r for r in evaluation.load_evaluation(folder / f"{name}.json").rows
                   if r["policy"] == name} for name in (a, b)}
    seeds = sorted(rows[a].keys() & rows[b].keys())
    return Evaluation(rows=[rows[name][k] for name in (a, b) for k in seeds],
                      diverged={name: [] for name in (a, b)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path, help="a benchmark's out_dir (its <filter>/ subfolders)")
    ap.add_argument("pairs", nargs="+", help="a:b, the controllers' names as in summary.csv")
    ap.add_argument("--worst", type=int, default=0, metavar="K",
                    help="also the K seeds of the largest a − b and their share of its sum (default 0: none)")
    args = ap.parse_args()
    if args.worst < 0:
        ap.error(f"--worst: a number of seeds, 0 or more, got {args.worst}")
    for text in args.pairs:
        if text.count(":") != 1 or "" in text.split(":"):
            ap.error(f"pairs: each a:b (two controllers' names), got {text!r}")
    if not args.out_dir.is_dir():
        ap.error(f"out_dir: {args.out_dir} is no folder (a benchmark's out_dir)")
    extra = (f" the {args.worst} largest a − b (seed: difference) | their share of the sum |"
             if args.worst else "")
    print("| filter | a − b | mean [95%] | seeds | a lower on |" + extra)
    print("|---|---|---:|---:|---:|" + ("---|---:|" if args.worst else ""))
    found = set()
    for folder in sorted(p for p in args.out_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for text in args.pairs:
            a, b = text.split(":")
            if not ((folder / f"{a}.json").is_file() and (folder / f"{b}.json").is_file()):
                continue
            found.add(text)
            ev = pair(folder, a, b)
            mean, lo, hi = evaluation.report.paired_mean(ev, a, b)
            d = ev.column(a, "realised_cost") - ev.column(b, "realised_cost")
            seeds = np.asarray(ev.column(a, "seed"))[np.isfinite(d)]
            d = d[np.isfinite(d)]
            line = (f"| {folder.name} | {a} − {b} | {mean:+.4g} [{lo:+.4g}, {hi:+.4g}] | {d.size} | "
                    f"{np.mean(d < 0):.1%} |")
            if args.worst:
                top = np.argsort(-d, kind="stable")[:args.worst]
                listed = ", ".join(f"{int(seeds[i])}: {d[i]:+.3g}" for i in top)
                share = f"{d[top].sum() / d.sum():.0%}" if d.sum() > 0 else "–"  # no gap to share
                line += f" {listed} | {share} |"
            print(line)
    missing = [text for text in args.pairs if text not in found]
    if missing:
        raise SystemExit(f"paired_rows: no filter folder of {args.out_dir} holds both rows of "
                         f"{', '.join(missing)} (a name as in summary.csv, a:b)")


if __name__ == "__main__":
    main()
