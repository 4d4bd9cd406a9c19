"""deepksoc: tractable dual control through the eKF information state and Koopman lifting.

Data flows one way, and so do the imports (tests/test_layers.py): systems -> filters -> simulate
(rollouts) -> data -> models -> design -> policies -> evaluate -> pipeline -> cli.
"""

import os
import sys

__version__ = "0.1.0"

# OpenMP threads that spin while they wait for work take the cores from any other job on the
# machine and are starved by it in turn: beside another 2-thread job, the CE rollouts on two
# threads ran 3.3x slower than on one with GNU OpenMP's default (active) waiting, and no slower
# with passive waiting (docs/speed.md). OpenMP reads the setting once, when torch loads it, so
# it is set here, before deepksoc imports torch, unless the environment sets it already.
if "torch" not in sys.modules:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
