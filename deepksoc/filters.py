"""The filters that carry the belief, one protocol for all: the extended Kalman filter (the
paper's), the unscented Kalman filter and the bootstrap particle filter.

Every filter is a :class:`BeliefFilter`: it starts a belief from the prior, updates it with a
measurement y_k, predicts it with an input u_k, and gives the belief's moments (x_{k|k-1},
Σ_{k|k-1}: the information state η the policies read) and its predicted measurement's moments
(ŷ_k, S_k: the innovation metrics). The closed loop (:func:`deepksoc.simulate.closed_loop`)
runs any of them through that protocol.

The Gaussian filters (:class:`GaussianFilter`: :class:`EKF`, :class:`UKF`) carry a belief that
*is* its moments, so the information state evolves by a deterministic certainty-equivalence
step when the innovation is zero (eq. 9): the step the CE rollouts, the datasets, training, the
policy search and the belief MPC need, and the one the rollouts' fused kernels compile. The
particle filter (:class:`PF`) has no such step (its η, the particles' moments, is no function
of the previous η); :meth:`BeliefFilter.certainty_equivalent` is the one place that refuses it.

Every filter also carries its *decision timing* (``conf/timing/*.yaml``; ``timing=current`` on any
command line): ``predicted`` (the paper's) gives the policy η_k of (x_{k|k-1}, Σ_{k|k-1}), decided
before y_k arrives; ``current`` gives it (x_{k|k}, Σ_{k|k}), after the update with y_k (standard
LQG; Åström–Helmersson). Under ``current`` one step is the time update with u_k, then the update
with y_{k+1} = h(x_{k+1}, u_k) + v (the measurement taken under the input that was applied; the
CE step uses y = ŷ), and the prior (mean0, cov0) is the belief the first decision reads. The
timing changes η's dynamics, so files record it with the filter and are refused on a mismatch.

A filter is a small frozen value, built from the ``filter`` config group (``conf/filter/*.yaml``;
``filter=ukf`` on any command line) once, by the entry point, and handed to
the library functions as an object (:func:`build`). Datasets record it in their metadata, models the filter of
their data, and a step that reads a file refuses another filter than the configured one
(:func:`check_recorded`), as it does for the system.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor

from deepksoc import _linalg, checks, config, ekf, pf, ukf
from deepksoc.compiling import CompileMode
from deepksoc.errors import ConfigError, FilterDivergenceError, FilterMismatchError
from deepksoc.systems.base import System


class Gaussian(NamedTuple):
    """The belief of a Gaussian filter: its mean (B, n) and covariance (B, n, n)."""

    mean: Tensor
    cov: Tensor


TIMINGS = ("predicted", "current")


def _check_timing(timing) -> str:
    if timing not in TIMINGS:
        raise ConfigError(f"timing: unknown decision timing {timing!r}; choose predicted (u_k "
                          f"from x_(k|k-1), the paper's) or current (u_k from x_(k|k), after y_k)")
    return timing


class BeliefFilter(ABC):
    """The protocol every filter implements. A belief is the filter's own state (for the
    Gaussian filters a :class:`Gaussian`); batch-first tensors throughout. ``timing`` (a field
    of every filter) is the decision timing of the module docstring."""

    timing: str

    name: ClassVar[str]
    label: ClassVar[str]
    title: ClassVar[str]  # the filter in words, for messages
    # whether the belief is its moments: then η determines it and the CE step exists
    gaussian: ClassVar[bool]

    def __post_init__(self):
        object.__setattr__(self, "timing", _check_timing(self.timing))

    def params(self) -> dict[str, Any]:
        """The settings, as files record them (the timing where it is not the paper's, so that
        files written before there was a choice read the same)."""
        return {"name": self.name, **self._timing_record()}

    def _timing_record(self) -> dict[str, str]:
        return {} if self.timing == "predicted" else {"timing": self.timing}

    def describe(self) -> str:
        """A label with the settings, for messages and tables (e.g. 'UKF(alpha=1, ...)')."""
        return self._with_timing(self.label)

    def _with_timing(self, label: str) -> str:
        return label if self.timing == "predicted" else f"{label} (current timing)"

    @property
    def file_suffix(self) -> str:
        """What a dataset's default file name adds for this filter's data ('' for the eKF's,
        the paper's: their names predate the other filters)."""
        return f"_{self.name}"

    def check(self, system: System) -> None:  # noqa: B027 - a filter may have nothing to check
        """Refuse settings that do not suit ``system`` (nothing to refuse by default)."""

    def certainty_equivalent(self) -> GaussianFilter:
        """The filter whose certainty-equivalence step rollouts, datasets, training, the search
        and the MPC run: the filter itself for a Gaussian one; refused otherwise."""
        raise ConfigError(
            f"filter={self.name}: the {self.title} has no certainty-equivalence dynamics (its η "
            f"is no function of the previous η); it can only feed a policy in a closed loop "
            f"(deepksoc.evaluate, simulate.closed_loop). Rollouts, datasets, training, policy "
            f"search and the MPC need filter=ekf or filter=ukf")

    @abstractmethod
    def start(self, system: System, mean0: Tensor, cov0: Tensor, *, seeds, horizon: int,
              compile: CompileMode = False):
        """The belief of the prior x_0 ~ N(mean0, cov0) (B, n), (B, n, n); ``seeds`` (B
        integers) and ``horizon`` size the draws of a filter that samples; ``compile``: whether
        :meth:`advance` may run a compiled step."""

    @abstractmethod
    def moments(self, belief) -> tuple[Tensor, Tensor]:
        """(x_{k|k-1} (B, n), Σ_{k|k-1} (B, n, n)) of a predicted belief."""

    @abstractmethod
    def update(self, system: System, belief, u: Tensor, y: Tensor):
        """The measurement update with y_k (B, p) under u_k (B, m): (belief, x_{k|k} (B, n))."""

    @abstractmethod
    def predict(self, system: System, belief, u: Tensor):
        """The time update with u_k (B, m): the belief of step k + 1."""

    @abstractmethod
    def innovation(self, system: System, belief, u: Tensor) -> tuple[Tensor, Tensor]:
        """The predicted measurement's mean ŷ_k (B, p) and covariance S_k (B, p, p)."""

    def advance(self, system: System, belief, u: Tensor, y: Tensor):
        """A closed loop's step of the belief the policy read, under input u_k and measurement
        y: (the belief of the next decision, x_{k|k} (B, n), (ŷ, S) of y).

        predicted: :meth:`innovation`, :meth:`update` with y_k and :meth:`predict` in turn (or
        one fused step where a filter has it); current: :meth:`predict`, then the innovation
        and :meth:`update` with y = y_{k+1}, x_{k|k} being the belief's own mean."""
        if self.timing == "current":
            filtered = self.moments(belief)[0]
            belief = self.predict(system, belief, u)
            innovation = self.innovation(system, belief, u)
            return self.update(system, belief, u, y)[0], filtered, innovation
        innovation = self.innovation(system, belief, u)
        belief, filtered = self.update(system, belief, u, y)
        return self.predict(system, belief, u), filtered, innovation


class Transition(NamedTuple):
    """One step of a Gaussian belief, batch first: x_{k|k} (B, n), the mean after the step's
    measurement update, and the belief the next decision reads (B, n), (B, n, n): predicted
    timing (x_{k+1|k}, Σ_{k+1|k}); current timing (x_{k+1|k+1}, Σ_{k+1|k+1})."""

    mean_filt: Tensor
    mean: Tensor
    cov: Tensor


class BeliefTransition(NamedTuple):
    """The stochastic transition of a Gaussian belief (:meth:`GaussianFilter.belief_transition`):
    the next belief is (``mean`` + ``gain``·ε, ``cov``), ε ~ N(0, I_p) the normalised innovation
    of the measurement the step takes. mean (B, n) is the certainty-equivalence step's, cov
    (B, n, n) the next covariance, gain G (B, n, p)."""

    mean: Tensor
    cov: Tensor
    gain: Tensor


class AffineUpdate(NamedTuple):
    """A measurement update whose mean is affine in y (:meth:`GaussianFilter.affine_update`),
    batch first: the updated mean at y = ŷ (B, n) — the prior's own — and covariance (B, n, n),
    the predicted measurement ŷ (B, p) and its covariance S (B, p, p), and the gain (B, n, p),
    ∂ mean/∂y: the mean after measuring y is ``mean + gain (y − ŷ)``."""

    mean: Tensor
    cov: Tensor
    y_hat: Tensor
    S: Tensor
    gain: Tensor


class GaussianFilter(BeliefFilter):
    """A filter whose belief is a Gaussian (mean, covariance), with a certainty-equivalence step.

    Its one step is :meth:`transition` (batch first, unchecked, differentiable: the belief MPC,
    the policy search and the design check run it; y None is the CE step, eq. 9), :meth:`step`
    the same step checked, and :meth:`transition_ops` the same step in a backend's own layout
    (:mod:`deepksoc._linalg`), which the compiled rollout kernels keep from step to step. A
    filter gives its measurement and time updates on a backend (``_update_ops``,
    ``_predict_ops``; both as one fused ``_update_predict_ops`` where it has one) and its
    predicted measurement's moments (:meth:`innovation`)."""

    gaussian: ClassVar[bool] = True
    # the measurement update's gain and covariance come from the prior belief alone (the eKF's
    # and the UKF's): its mean is affine in y, its covariance independent of y
    update_affine_in_y: ClassVar[bool] = True

    def certainty_equivalent(self) -> GaussianFilter:
        return self

    def start(self, system, mean0, cov0, *, seeds=None, horizon=0, compile=False) -> Gaussian:
        return Gaussian(mean0, cov0)

    def moments(self, belief: Gaussian) -> tuple[Tensor, Tensor]:
        return belief.mean, belief.cov

    def update(self, system, belief: Gaussian, u, y):
        mean, cov = self._batch_first(self._update_ops, system, belief.mean, belief.cov, u, y)
        return Gaussian(mean, cov), mean

    def predict(self, system, belief: Gaussian, u) -> Gaussian:
        return Gaussian(*self._batch_first(self._predict_ops, system, belief.mean, belief.cov, u))

    def affine_update(self, system: System, belief: Gaussian, u: Tensor) -> AffineUpdate:
        """The measurement update as its affine map of y (a filter with ``update_affine_in_y``),
        unchecked: the measured belief for every y from one pass (the lookahead's branches).
        Here by p + 1 updates (at ŷ and ŷ + √S_ii e_i); the eKF and the UKF read their own
        update's gain. Raises ConfigError for a filter whose update is not affine in y."""
        if not self.update_affine_in_y:
            raise ConfigError(f"{self.label}: its measurement update is not affine in y "
                              f"(update_affine_in_y is False), so it has no gain to read")
        return self._affine_update(system, belief, u)

    def _affine_update(self, system: System, belief: Gaussian, u: Tensor) -> AffineUpdate:
        y_hat, S = self.innovation(system, belief, u)
        (B, p), n = y_hat.shape, belief.mean.shape[1]
        scale = S.diagonal(dim1=-2, dim2=-1).sqrt()  # (B, p): a probe an innovation's size
        probes = torch.cat([y_hat[:, None], y_hat[:, None] + torch.diag_embed(scale)], 1)
        rep = lambda t: t.repeat_interleave(1 + p, 0)  # noqa: E731
        upd, _ = self.update(system, Gaussian(rep(belief.mean), rep(belief.cov)), rep(u),
                             probes.reshape(B * (1 + p), p))
        at = upd.mean.reshape(B, 1 + p, n)
        gain = (at[:, 1:] - at[:, :1]).mT / scale[:, None]
        return AffineUpdate(at[:, 0], upd.cov.reshape(B, 1 + p, n, n)[:, 0], y_hat, S, gain)

    def transition(self, system: System, mean: Tensor, cov: Tensor, u: Tensor,
                   y: Tensor | None = None, *, ops=None) -> Transition:
        """One step from the belief a decision reads to the next one's (module docstring):
        mean (B, n), cov (B, n, n), u (B, m), y (B, p) or None (the CE step); unchecked.
        ``ops``: the backend (default: the filter's own for this system's sizes)."""
        ops = ops or self._backend(system)
        out = self.transition_ops(ops, system, ops.col_from_batch_first(mean),
                                  ops.from_batch_first(cov), u, y)
        return Transition(ops.col_to_batch_first(out[0]), ops.col_to_batch_first(out[1]),
                          ops.to_batch_first(out[2]))

    def transition_ops(self, ops, system: System, mean, cov, u: Tensor, y: Tensor | None,
                       innovation: bool = False):
        """:meth:`transition` in backend ``ops``'s layout: ``mean`` a column and ``cov`` a matrix
        in the backend's form, u and y batch first; returns (x_{k|k}, mean, cov) in that form,
        with ``innovation`` also the update's predicted measurement ŷ (a column) and its
        innovation covariance S (what the metrics' NIS reads). predicted: the update with y_k,
        then the prediction with u_k; current: the time update, then the update with
        y = y_{k+1} (x_{k|k} being the belief's own mean)."""
        if self.timing == "current":
            mean_pred, cov_pred = self._predict_ops(ops, system, mean, cov, u)
            return (mean, *self._update_ops(ops, system, mean_pred, cov_pred, u, y, innovation))
        return self._update_predict_ops(ops, system, mean, cov, u, y, innovation)

    def step(self, system: System, mean: Tensor, cov: Tensor, u: Tensor,
             y: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One checked :meth:`transition` for a batch of filters.

        Args:
            mean, cov: the belief the decision read, (B, n) and (B, n, n) symmetric positive
                definite: (x_{k|k-1}, Σ_{k|k-1}); under current timing (x_{k|k}, Σ_{k|k}).
            u: u_k (B, m); y: the measurement (B, p), or None for the certainty-equivalence step.
        Returns:
            the next belief (B, n), (B, n, n).
        Raises:
            ShapeError, NonFiniteError, CovarianceError on bad input; FilterDivergenceError
            naming the trajectories whose next covariance is not positive definite or whose
            mean is not finite.
        """
        check_step_inputs(system, mean, cov, u, y)
        out = self.transition(system, mean, cov, u, y)
        raise_if_diverged(out.mean, out.cov, step_index=None, filter_name=self.label)
        return out.mean, out.cov

    def belief_transition(self, system: System, mean: Tensor, cov: Tensor,
                          u: Tensor) -> BeliefTransition:
        """The belief's stochastic transition under input u: next η = the CE step's + G(η, u)ε.

        The measurement of the step is y = ŷ + L_S ε under the filter's own predictive
        distribution N(ŷ, S) (S = L_S L_Sᵀ; under current timing the prediction's), ε ~ N(0, I_p).
        The next mean is the measured step's, linearised in y at y = ŷ: the CE mean plus
        G = (∂ mean⁺/∂y) L_S ε; exact wherever the mean after the step is affine in y (a
        linear plant; the current timing's update, as on Åström–Helmersson's integrator, where
        var b̂⁺ = P − P⁺). The covariance part is the CE step's, independent of y for the
        eKF's and the UKF's updates (under predicted timing it is so to the linearisation's
        order where f is nonlinear). What a probe buys lives in G: certainty-equivalence
        rollouts (eq. 9) drop it.

        Args:
            mean, cov, u: the belief a decision reads (B, n), (B, n, n) and the input (B, m).
        Returns:
            :class:`BeliefTransition` (mean (B, n), cov (B, n, n), gain (B, n, p)).
        """
        belief = Gaussian(mean.detach(), cov.detach())
        u = u.detach()
        ahead = self.predict(system, belief, u) if self.timing == "current" else belief
        y_hat, S = self.innovation(system, ahead, u)
        low = torch.linalg.cholesky(S)
        with torch.enable_grad():
            y = y_hat.detach().clone().requires_grad_(True)
            out = self.transition(system, belief.mean, belief.cov, u, y, ops=_linalg.DENSE)
            n = out.mean.shape[-1]
            rows = [torch.autograd.grad(out.mean[:, i].sum(), y, retain_graph=i < n - 1)[0]
                    for i in range(n)]
        jac = torch.stack(rows, 1)  # (B, n, p): each trajectory's own, the batch independent
        return BeliefTransition(out.mean.detach(), out.cov.detach(), jac @ low)

    def _backend(self, system: System):
        """The backend of :meth:`transition`, :meth:`update` and :meth:`predict`."""
        return _linalg.ops_for(system.state_dim, system.output_dim)

    def _batch_first(self, fn, system: System, mean: Tensor, cov: Tensor, *args):
        """``fn`` (an ``*_ops`` update) on batch-first tensors (B, n), (B, n, n)."""
        ops = self._backend(system)
        mean, cov = fn(ops, system, ops.col_from_batch_first(mean), ops.from_batch_first(cov),
                       *args)
        return ops.col_to_batch_first(mean), ops.to_batch_first(cov)

    def _update_predict_ops(self, ops, system: System, mean, cov, u, y, innovation=False):
        """The predictor-form step (update with y_k, then predict with u_k) on backend ``ops``:
        (x_{k|k}, x_{k+1|k}, Σ_{k+1|k}[, ŷ, S])."""
        mean_filt, cov_filt, *rest = self._update_ops(ops, system, mean, cov, u, y, innovation)
        return (mean_filt, *self._predict_ops(ops, system, mean_filt, cov_filt, u), *rest)

    @abstractmethod
    def _update_ops(self, ops, system: System, mean, cov, u, y, innovation=False):
        """The measurement update on backend ``ops``: (x_{k|k}, Σ_{k|k}), with ``innovation``
        also (ŷ, S)."""

    @abstractmethod
    def _predict_ops(self, ops, system: System, mean, cov, u):
        """The time update on backend ``ops``: (x_{k+1|k}, Σ_{k+1|k})."""


@dataclass(frozen=True)
class EKF(GaussianFilter):
    """The extended Kalman filter of :mod:`deepksoc.ekf` (Jacobians at the estimate)."""

    timing: str = "predicted"
    name: ClassVar[str] = "ekf"
    label: ClassVar[str] = "eKF"
    title: ClassVar[str] = "extended Kalman filter"

    @property
    def file_suffix(self) -> str:
        return "" if self.timing == "predicted" else "_current"

    def _update_ops(self, ops, system, mean, cov, u, y, innovation=False):
        return ekf.update_ops(ops, system, mean, cov, u, y, innovation)

    def _predict_ops(self, ops, system, mean, cov, u):
        return ekf.predict_ops(ops, system, mean, cov, u)

    def innovation(self, system, belief: Gaussian, u):
        return ekf.innovation(system, belief.mean, belief.cov, u)

    def _affine_update(self, system, belief: Gaussian, u) -> AffineUpdate:
        ops = self._backend(system)
        gain, cov, S = ekf.gain_ops(ops, system, ops.col_from_batch_first(belief.mean),
                                    ops.from_batch_first(belief.cov), u)
        return AffineUpdate(belief.mean, ops.to_batch_first(cov), system.h(belief.mean, u),
                            ops.to_batch_first(S), ops.to_batch_first(gain))


@dataclass(frozen=True)
class UKF(GaussianFilter):
    """The unscented Kalman filter of :mod:`deepksoc.ukf`; α, β, κ have their home in
    ``conf/filter/ukf.yaml`` (the module docstring says why 1, 2, 0)."""

    alpha: float
    beta: float
    kappa: float
    timing: str = "predicted"
    name: ClassVar[str] = "ukf"
    label: ClassVar[str] = "UKF"
    title: ClassVar[str] = "unscented Kalman filter"

    def __post_init__(self):
        super().__post_init__()
        for key in ("alpha", "beta", "kappa"):
            object.__setattr__(self, key, checks.finite_number(f"filter.{key}", getattr(self, key)))

    @property
    def file_suffix(self) -> str:
        return f"_{self.name}" + ("" if self.timing == "predicted" else "_current")

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "alpha": self.alpha, "beta": self.beta, "kappa": self.kappa,
                **self._timing_record()}

    def describe(self) -> str:
        return self._with_timing(
            f"UKF(alpha={self.alpha:g}, beta={self.beta:g}, kappa={self.kappa:g})")

    def weights(self, n: int) -> ukf.Weights:
        return ukf.weights(n, self.alpha, self.beta, self.kappa)

    def check(self, system: System) -> None:
        """Refuse parameters that give no sigma-point set for this system's state size."""
        try:
            self.weights(system.state_dim)
        except ConfigError as exc:
            raise ConfigError(f"filter (conf/filter/ukf.yaml, system '{system.name}'): "
                              f"{exc}") from None

    def _backend(self, system: System):
        # batch first: the unrolled form is the fused kernels' alone (ukf.update_predict_ops)
        return _linalg.DENSE

    def _update_predict_ops(self, ops, system, mean, cov, u, y, innovation=False):
        return ukf.update_predict_ops(ops, system, mean, cov, u, y, self.weights(system.state_dim),
                                      innovation)

    # the separate updates (current timing) batch first, or unrolled in the fused steps
    def _update_ops(self, ops, system, mean, cov, u, y, innovation=False):
        if ops is _linalg.SCALAR:
            return ukf.scalar_update(system, mean, cov, u, y, self.weights(system.state_dim),
                                     innovation)
        out = ukf.update(system, ops.col_to_batch_first(mean), ops.to_batch_first(cov), u, y,
                         self.weights(system.state_dim), innovation)
        mean, cov = ops.col_from_batch_first(out[0]), ops.from_batch_first(out[1])
        if not innovation:
            return mean, cov
        return mean, cov, ops.col_from_batch_first(out[2]), ops.from_batch_first(out[3])

    def _predict_ops(self, ops, system, mean, cov, u):
        if ops is _linalg.SCALAR:
            return ukf.scalar_predict(system, mean, cov, u, self.weights(system.state_dim))
        mean, cov = ukf.predict(system, ops.col_to_batch_first(mean), ops.to_batch_first(cov), u,
                                self.weights(system.state_dim))
        return ops.col_from_batch_first(mean), ops.from_batch_first(cov)

    def innovation(self, system, belief: Gaussian, u):
        return ukf.innovation(system, belief.mean, belief.cov, u, self.weights(system.state_dim))

    def _affine_update(self, system, belief: Gaussian, u) -> AffineUpdate:
        gain, cov, y_hat, S = ukf.gain_parts(system, belief.mean, belief.cov, u,
                                             self.weights(system.state_dim))
        return AffineUpdate(belief.mean, cov, y_hat, S, gain)


def check_step_inputs(system: System, mean: Tensor, cov: Tensor, u: Tensor, y: Tensor | None) -> None:
    """The checks a filter's step applies to its inputs (shapes, finiteness, Σ SPD)."""
    n, m, p = system.state_dim, system.input_dim, system.output_dim
    checks.shape("mean", mean, (None, n))
    B = mean.shape[0]
    checks.shape("cov", cov, (B, n, n))
    checks.shape("u", u, (B, m))
    checks.finite("mean", mean)
    checks.finite("u", u)
    checks.spd_batch("cov", cov)
    if y is not None:
        checks.shape("y", y, (B, p))
        checks.finite("y", y)


def raise_if_diverged(mean: Tensor, cov: Tensor, step_index: int | None, filter_name: str = "eKF") -> None:
    """FilterDivergenceError if any trajectory's mean is non-finite or Σ not positive definite."""
    _, info = torch.linalg.cholesky_ex(cov)
    bad = (info != 0) | ~torch.isfinite(mean).all(-1) | ~torch.isfinite(cov).all((-1, -2))
    if bool(bad.any()):
        idx = bad.nonzero().flatten().tolist()
        at = "" if step_index is None else f" at step {step_index}"
        raise FilterDivergenceError(
            f"{filter_name} diverged{at}: the predicted covariance lost positive definiteness (or the "
            f"mean became non-finite) in {len(idx)} of {bad.numel()} trajectories: "
            f"trajectories {idx[:10]}{' ...' if len(idx) > 10 else ''}",
            trajectories=idx,
            steps=[step_index] * len(idx) if step_index is not None else [],
        )


@dataclass(frozen=True)
class PF(BeliefFilter):
    """The bootstrap particle filter of :mod:`deepksoc.pf` as the policy's filter, closed loops
    only: η_k is the mean and covariance of its ``particles`` per seed (its home:
    ``conf/filter/pf.yaml``); its belief is a :class:`deepksoc.pf.ParticleFilter`, drawn per
    seed from streams of its own (:data:`deepksoc.pf.LOOP_STREAMS`)."""

    particles: int
    timing: str = "predicted"
    name: ClassVar[str] = "pf"
    label: ClassVar[str] = "PF"
    title: ClassVar[str] = "particle filter"
    gaussian: ClassVar[bool] = False

    def __post_init__(self):
        super().__post_init__()
        checks.integer("filter.particles", self.particles, minimum=2)

    def params(self) -> dict[str, Any]:
        return {"name": self.name, "particles": self.particles, **self._timing_record()}

    def describe(self) -> str:
        return self._with_timing(f"PF({self.particles} particles)")

    def start(self, system, mean0, cov0, *, seeds, horizon, compile=False) -> pf.ParticleFilter:
        return pf.ParticleFilter(system, particles=self.particles, seeds=seeds, horizon=horizon,
                                 mean0=mean0.to(system.dtype), cov0=cov0.to(system.dtype),
                                 streams=pf.LOOP_STREAMS, key="filter.particles", compile=compile)

    def moments(self, belief: pf.ParticleFilter):
        return belief.moments()

    def update(self, system, belief: pf.ParticleFilter, u, y):
        return belief.update(u, y)

    def predict(self, system, belief: pf.ParticleFilter, u) -> pf.ParticleFilter:
        return belief.predict(u)

    def innovation(self, system, belief: pf.ParticleFilter, u):
        return belief.innovation(u)

    def advance(self, system, belief: pf.ParticleFilter, u, y):
        if self.timing == "current":
            return super().advance(system, belief, u, y)
        return belief.step(u, y)


# the paper's filter: the library functions' default
PAPER_FILTER = EKF()
# the filters a file can record (the particle filter makes no datasets or models)
RECORDED = {"ekf": EKF, "ukf": UKF}


def build(spec, system: System | None = None) -> BeliefFilter:
    """The filter of a config: a name ('ekf', 'ukf', 'pf': its config file's settings), a
    config node with ``_target_``, or a filter object; with ``system``, checked against it.
    The entry points call it once and pass the object on."""
    if isinstance(spec, BeliefFilter):
        built = spec
    elif isinstance(spec, str):
        if config.config_file(f"filter/{spec}.yaml") is None:
            raise ConfigError(f"filter: unknown filter {spec!r}; choose one of "
                              f"{', '.join(available())}")
        built = config.build(f"filter/{spec}")
    else:
        built = config.instantiate(spec, "filter")
    if not isinstance(built, BeliefFilter):
        raise ConfigError(f"filter: _target_ must build a deepksoc.filters.BeliefFilter, got "
                          f"{type(built).__name__}")
    if system is not None:
        built.check(system)
    return built


def available() -> list[str]:
    """The names of the configured filters (``conf/filter/*.yaml``)."""
    return config.group_options("filter")


def require(value, key: str = "filter") -> BeliefFilter:
    """``value`` if it is a filter object; a library function takes one (its entry point
    resolved it once), and a name is refused with the call that builds the object."""
    if not isinstance(value, BeliefFilter):
        raise ConfigError(f"{key}: expected a deepksoc filter object, got {value!r}; build one "
                          f"with deepksoc.filters.build({value!r}) (or EKF(), UKF(...), PF(...))")
    return value


def from_record(record: dict | None) -> GaussianFilter:
    """The filter a file records (``BeliefFilter.params()``); files written before deepksoc
    recorded filters hold none and were all made by the eKF, its only filter then."""
    if not record:
        return EKF()
    kind = RECORDED.get(record.get("name"))
    if kind is None:
        raise ConfigError(f"unknown recorded filter {record!r}; files record "
                          f"{' or '.join(RECORDED)} (the particle filter makes no datasets or "
                          f"models)")
    return kind(**{k: v for k, v in record.items() if k != "name"})


def check_recorded(recorded: BeliefFilter | None, current: BeliefFilter, what: str, *,
                   allow: bool = False, key: str | None = None) -> None:
    """Refuse ``what`` (a file, named in the message) if it was made with another filter.

    Args:
        allow: warn instead of refusing (the caller's ``key``, e.g. eval.allow_filter_mismatch).
        key: the setting that allows a mismatch, for the message; None where none does.
    Raises:
        FilterMismatchError naming both filters (and the setting that lets it go on).
    """
    if recorded is None or recorded == current:
        return  # None: a model that records no filter (fitted in memory); nothing to check
    if replace(recorded, timing=current.timing) == current:
        message = (f"{what} is of decision timing {recorded.timing} (η of x_(k|k"
                   f"{'-1' if recorded.timing == 'predicted' else ''})), the configured timing "
                   f"is {current.timing}: its η follows other dynamics. Configure "
                   f"timing={recorded.timing}")
        if allow:
            warnings.warn(f"{message}; going on with timing={current.timing} ({key}=true)",
                          UserWarning, stacklevel=2)
            return
        raise FilterMismatchError(message + (f", or set {key}=true" if key else ""),
                                  recorded=recorded.params(), configured=current.params())
    message = (f"{what} was made with the {recorded.describe()}, the configured filter is the "
               f"{current.describe()}")
    if allow:
        warnings.warn(f"{message}; going on with the {current.label} ({key}=true)", UserWarning,
                      stacklevel=2)
        return
    escape = f", or set {key}=true to run it with the {current.label} anyway" if key else ""
    raise FilterMismatchError(f"{message}. Configure filter={recorded.name} (with its "
                              f"settings){escape}",
                              recorded=recorded.params(), configured=current.params())
