"""One hierarchy for every refusal deepksoc makes.

Every error names what is wrong (which key, which trajectory, which matrix) and,
where there is one, the fix. Catch ``DeepKSOCError`` to catch them all; each also
derives from the builtin a caller would expect (``ValueError`` for bad values,
``KeyError`` for unknown names), so generic handlers keep working.
"""

from __future__ import annotations


class DeepKSOCError(Exception):
    """Base class of every error raised on purpose by deepksoc."""


class ShapeError(DeepKSOCError, ValueError):
    """An array has the wrong number of dimensions or the wrong sizes."""


class NonFiniteError(DeepKSOCError, ValueError):
    """An input holds NaN or inf."""


class CovarianceError(DeepKSOCError, ValueError):
    """A covariance (or cost weight) is not symmetric, not positive (semi-)definite, or negative."""


class FilterDivergenceError(DeepKSOCError, ArithmeticError):
    """The filter's covariance lost positive definiteness or a state became non-finite.

    Attributes:
        trajectories: indices (into the batch) of the trajectories that failed.
        steps: for each of them, the first time step at which it failed.
    """

    def __init__(self, message: str, trajectories=(), steps=()):
        super().__init__(message)
        self.trajectories = list(trajectories)
        self.steps = list(steps)


class UnknownNameError(DeepKSOCError, KeyError):
    """A system, model, policy or cost name is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable.
        return str(self.args[0]) if self.args else ""


class ConfigError(DeepKSOCError, ValueError):
    """A configuration value is missing, mistyped or out of range."""


class DatasetError(DeepKSOCError, ValueError):
    """A dataset file is missing, truncated, corrupted, or of another format version."""


class DesignError(DeepKSOCError, ValueError):
    """The LQR design step cannot return a trustworthy gain (failed solve, huge gain, unstable loop)."""


class UnstabilisableError(DesignError):
    """(A, B) is not stabilisable: ``eigenvalue`` is a mode with |λ| ≥ 1 that no input reaches."""

    def __init__(self, message: str, eigenvalue: complex | None = None):
        super().__init__(message)
        self.eigenvalue = eigenvalue


class UndetectableError(DesignError):
    """(A, Q^{1/2}) is not detectable: ``eigenvalue`` is a mode with |λ| ≥ 1 the cost never sees."""

    def __init__(self, message: str, eigenvalue: complex | None = None):
        super().__init__(message)
        self.eigenvalue = eigenvalue


class ModelFileError(DeepKSOCError, ValueError):
    """A model, gain or checkpoint file is missing, corrupted, or does not fit its use."""


class SystemMismatchError(ConfigError):
    """A dataset, model, gain or checkpoint records another system than the one configured.

    Attributes:
        fields: the names of the parameters that differ.
    """

    def __init__(self, message: str, fields=()):
        super().__init__(message)
        self.fields = list(fields)


class FilterMismatchError(ConfigError):
    """A dataset, model or gain was made with another filter than the one configured.

    Attributes:
        recorded, configured: the two filters' settings (``Filter.params()``).
    """

    def __init__(self, message: str, recorded=None, configured=None):
        super().__init__(message)
        self.recorded = recorded
        self.configured = configured


class SystemDefinitionError(DeepKSOCError, TypeError):
    """A system's own methods (f, h, their Jacobians, Σv(x, u)) return something of the wrong
    shape, dtype or type, or non-finite values, on the probe batch a built system is tried on."""


class FolderInUseError(DeepKSOCError, RuntimeError):
    """Another run is writing into the same folder or file (its lock is held: docs/errors.md)."""


class WorkerError(DeepKSOCError, RuntimeError):
    """A process that ran part of a step's work ended without finishing it (killed, out of
    memory): the error names the part and how its process ended."""
