"""The command-line options the comparison scripts share; their defaults are read from the
configs that are their home (``conf/benchmark.yaml``: the uncertainty weights w tried and the
validation seeds of their tuning)."""

from __future__ import annotations

from deepksoc.pipeline import compose


def tuning_arguments(ap, *, deep_epochs: int = 10, search_epochs: int = 20,
                     models: bool = True) -> None:
    """--val-seeds, --weights (conf/benchmark.yaml's); with ``models`` --deep-epochs,
    --search-epochs, --n-traj."""
    b = compose("benchmark", []).benchmark
    ap.add_argument("--val-seeds", type=int, default=int(b.val_seeds),
                    help=f"validation seeds of the w tuning ({b.val_seeds}: conf/benchmark.yaml)")
    ap.add_argument("--weights", type=float, nargs="+", default=list(b.weights),
                    help=f"the uncertainty weights w tried ({' '.join(map(str, b.weights))})")
    if not models:
        return
    ap.add_argument("--deep-epochs", type=int, default=deep_epochs,
                    help=f"epochs of the deep model ({deep_epochs})")
    ap.add_argument("--search-epochs", type=int, default=search_epochs,
                    help=f"epochs of each search ({search_epochs})")
    ap.add_argument("--n-traj", type=int, default=None,
                    help="CE trajectories of the training data (default: the data config's)")
