"""deepksoc: tractable dual control through the eKF information state and Koopman lifting.

Data flows one way, and so do the imports (tests/test_layers.py): systems -> filters -> simulate
(rollouts) -> data -> models -> design -> policies -> evaluate -> pipeline -> cli.
"""

__version__ = "0.1.0"
