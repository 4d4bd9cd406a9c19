"""deepksoc: tractable dual control through the eKF information state and Koopman lifting.

Data flows one way: systems -> ekf -> simulate -> data -> models -> design -> policies -> evaluate.
"""

__version__ = "0.1.0"
