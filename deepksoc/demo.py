"""``make demo``: the main job on the paper's example (§IV).

Generates the authors' training dataset (one 10,000-step CE trajectory) and
prints its summary.
"""

from __future__ import annotations

import sys

from hydra import compose, initialize_config_dir

from deepksoc.cli import simulate as simulate_cli
from deepksoc.config import config_dir


def main(argv: list[str] | None = None) -> None:
    overrides = list(sys.argv[1:] if argv is None else argv)
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(config_name="simulate", overrides=["data=paper", *overrides])
    print("== 1. CE-mode training data (Fig. 1): python -m deepksoc.simulate data=paper")
    path, ds = simulate_cli.generate(cfg)
    print(ds.summary())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
