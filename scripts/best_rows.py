"""The best new controller against the best existing one, per problem and filter, from the
benchmark's tables (``<root>/<problem>/summary.csv``): each side's lowest mean realised cost
with its 95% interval and seed count, and "worse" where the new row's interval lies wholly
above the existing one's ("better" wholly below, "no" where they overlap) — issue 34's "every
other problem" criterion. An unpaired test: pair the two rows on their seeds with
scripts/paired_rows.py.

    python scripts/best_rows.py outputs/benchmark cubic_sensor two_slope_sensor unknown_gain
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

NEW = "lookahead_lifted,adp,adp_grid,adp_standardised,belief_ilqg,dual_mpc"
APART = "dp,full_information"


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return [r for r in csv.DictReader(fh)
                if r["n_seeds"] not in ("", "0") and r["mean_realised"] not in ("", "nan")]


def _shown(row: dict) -> str:
    return (f"`{row['controller']}` {float(row['mean_realised']):.4g} [{float(row['ci_low']):.4g}, "
            f"{float(row['ci_high']):.4g}] ({row['n_seeds']})")


def verdict(new: dict, old: dict) -> str:
    """worse / better / no: whether the new row's interval lies wholly above / below the old's."""
    if float(new["ci_low"]) > float(old["ci_high"]):
        return "worse"
    if float(new["ci_high"]) < float(old["ci_low"]):
        return "better"
    return "no"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="the benchmarks' folder (outputs/benchmark)")
    ap.add_argument("problems", nargs="+", help="the problems' names (their folders under root)")
    ap.add_argument("--new", default=NEW, help=f"the new controllers, comma-separated (default {NEW})")
    ap.add_argument("--apart", default=APART,
                    help=f"rows on neither side, comma-separated (default {APART}: ceilings and floors)")
    args = ap.parse_args()
    new, apart = set(args.new.split(",")), set(args.apart.split(","))
    print("| problem | filter | best existing row | best new row | new beyond the interval? | "
          "diverged (new rows) |")
    print("|---|---|---|---|---|---|")
    for problem in args.problems:
        path = args.root / problem / "summary.csv"
        if not path.is_file():
            raise SystemExit(f"best_rows: {path}: no such table (run the benchmark of {problem!r} first)")
        rows = _rows(path)
        if not any(r["controller"] in new for r in rows):
            raise SystemExit(f"best_rows: {path} has no row of the new controllers ({args.new}): "
                             f"a name mistyped in --new, or none of them run on {problem!r}")
        for filt in dict.fromkeys(r["filter"] for r in rows):
            mine = [r for r in rows if r["filter"] == filt and r["controller"] not in apart]
            old = [r for r in mine if r["controller"] not in new]
            ours = [r for r in mine if r["controller"] in new]
            if not (old and ours):
                continue
            best_old = min(old, key=lambda r: float(r["mean_realised"]))
            best_new = min(ours, key=lambda r: float(r["mean_realised"]))
            diverged = ", ".join(f"{r['controller']} {float(r['diverged']):.1%}" for r in ours
                                 if float(r["diverged"] or 0) > 0) or "none"
            print(f"| {problem} | {filt} | {_shown(best_old)} | {_shown(best_new)} | "
                  f"{verdict(best_new, best_old)} | {diverged} |")


if __name__ == "__main__":
    main()
