"""Throughput of the batched filter simulator on the paper's plant (float64), eKF and UKF.

Prints, per filter, trajectory-steps per second of
  * CE-mode rollouts including η (the dataset path), fused with torch.compile and eager,
  * measured-mode closed loop (plant + noise + filter on real y + a linear policy, called in
    Python between fused steps, and the same policy inside the fused step),
beside a per-trajectory numpy loop that steps one eKF at a time (the way the
authors' code and filterpy work), with the ratio (:mod:`deepksoc.pipeline.throughput`).
Compilation is done once per batch size before timing and reported separately. ``--targets``
times only the target row (B = 10⁵, T = 20, end to end, fresh buffers) for both filters.
``--pf`` prints the particle filter's table instead: eager (the baseline) and compiled.

    python scripts/bench_simulator.py [--quick] [--repeats 3] [--filters ekf ukf] [--targets]
    python scripts/bench_simulator.py --pf [SEEDS PARTICLES T]   # the particle filter's table
"""

from __future__ import annotations

import argparse

import torch

from deepksoc import systems
from deepksoc.pipeline import throughput


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes, no 10^6 row (off)")
    ap.add_argument("--repeats", type=int, default=3, help="timings per row, the best kept (3)")
    ap.add_argument("--no-eager", action="store_true", help="skip the eager column (off)")
    ap.add_argument("--sizes", nargs="*", default=None, metavar="BxT",
                    help="rows to run, e.g. 100000x100 (default: the full table)")
    ap.add_argument("--filters", nargs="+", default=["ekf", "ukf"], help="filters (ekf ukf)")
    ap.add_argument("--targets", action="store_true",
                    help="only the CE rollout at B = 1e5, T = 20 (fresh buffers), per filter (off)")
    ap.add_argument("--pf", nargs="*", type=int, default=None, metavar="SEEDS PARTICLES T",
                    help="only the particle filter's table, at SEEDS × PARTICLES × T "
                         "(default 200 2000 100)")
    args = ap.parse_args()
    torch.manual_seed(0)
    system = systems.build("paper")
    if args.pf is not None:
        return particle_filter_table(system, *(args.pf or (200, 2000, 100)), args.repeats)
    sizes = throughput.QUICK if args.quick else throughput.SIZES
    if args.sizes:
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes]
    if args.targets:
        sizes = [(100_000, 20)]
    ref = throughput.numpy_loop_rate(system, 5000)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, paper system")
    print(f"per-trajectory numpy loop: {ref:.3g} trajectory-steps/s\n")
    print("| filter | batch | T | CE fused | × numpy loop | CE fused, reused buffer (out=) "
          "| × numpy loop | CE eager | closed loop fused | closed loop + noise draw "
          "| closed loop, policy fused | + noise draw | compile (s) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for filt, (B, T) in ((f, size) for f in args.filters for size in sizes):
        r = throughput.simulator_rates(system, filt, B, T, repeats=args.repeats,
                                       targets_only=args.targets,
                                       eager=not (args.no_eager or (B * T > 2_000_000 and B == 1)))
        cells = [f"{r[k]:.3g}" if r[k] is not None else "–"
                 for k in ("eager", "closed_loop", "closed_loop_noise", "closed_loop_fused",
                           "closed_loop_fused_noise")]
        print(f"| {filt} | {B:,} | {T} | {r['fused']:.3g} | {r['fused'] / ref:,.0f}× | "
              f"{r['reused']:.3g} | {r['reused'] / ref:,.0f}× | " + " | ".join(cells)
              + f" | {r['compile']:.1f} |", flush=True)


def particle_filter_table(system, seeds: int, particles: int, T: int, repeats: int) -> None:
    r = throughput.particle_filter_rates(system, seeds, particles, T, repeats=repeats)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, paper system, "
          f"{seeds} seeds × {particles} particles × {T} steps; particle-steps/s\n")
    print("| path | eager (baseline) | compiled | × eager |")
    print("|---|---:|---:|---:|")
    for label, key in (("yardstick (pf.bootstrap)", "yardstick"),
                       ("feeding the policy (filter=pf)", "in_loop")):
        print(f"| {label} | {r[key + '_eager']:.3g} | {r[key]:.3g} | "
              f"{r[key] / r[key + '_eager']:.1f}× |")
    print(f"| the noise draws alone (the bound) | {r['draws']:.3g} | | |")
    print(f"\ncompilation (both steps, first call): {r['compile']:.1f} s")


if __name__ == "__main__":
    main()

