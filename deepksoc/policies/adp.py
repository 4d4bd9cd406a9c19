"""Approximate dynamic programming in belief space: a fitted value, and the lookahead on it.

Fitted value iteration (``adp``): the value of a belief is a linear combination of features,
V_s(b) = θ_sᵀ φ(b), one θ per steps to go s of a finite horizon (a discounted stationary
problem iterates one θ to a fixed point). Each θ_s is fitted by ridge least squares to backed-up
targets at beliefs visited by closed-loop runs of a base policy,

    y(b) = min_u [ ℓ(b, u) + Σ_j w_j V_{s−1}(b⁺_j(u)) ],

through the same scenario branches the lookahead uses (the exact filter update at the
Gauss–Hermite nodes of the innovation: :func:`deepksoc.policies.lookahead.branches`), V_0 the
terminal cost's expectation. The policy is the one-step lookahead on the fitted value
(:class:`~deepksoc.policies.lookahead.Lookahead` with a :class:`FittedValue` tail). The grid DP
is its special case: with the hat basis of a grid over the belief's coordinates
(:class:`BeliefGrid`), the fit interpolates the DP's backups.

A fitted value is only to be believed where it was fitted: each feature's inputs are clamped to
the range the fit saw (a cubic fitted on a bounded set is unbounded below outside it, and a
lookahead would walk there), and the candidate inputs are those the configuration gives.

Feature maps (:class:`FeatureMap`), each built by ``_target_`` from ``conf/policy/adp.yaml``:

* :class:`Monomials` — every monomial of η = [x̂, vech L] up to a degree (η standardised by the
  fit's data): nothing specific of any system;
* :class:`LiftedQuadratic` — the quadratic forms ψ_iψ_j of a lifted model's Ψ(η);
* :class:`BeliefGrid` — a tensor-product hat basis over chosen belief coordinates (a mean
  entry, a standard deviation, or a mean over a standard deviation: the normalised β = b̂/√P of
  Åström–Helmersson's law), optionally folded by |·| where the value is even.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
import torch
from scipy import sparse
from scipy.sparse import linalg as sparse_linalg
from torch import Tensor

from deepksoc import checks, config, filters, info_state, models, simulate, streams, systems
from deepksoc._atomic import atomic_write
from deepksoc._faults import checkpoint as kill_point
from deepksoc.costs import Cost, quadratic
from deepksoc.errors import ConfigError, ModelFileError, NonFiniteError
from deepksoc.models.io import safe_torch_load
from deepksoc.policies.lookahead import BeliefValue, Lookahead, NoValue
from deepksoc.simulate.policy import Policy, PolicyRecord

log = logging.getLogger("deepksoc.policies.adp")

FORMAT = "deepksoc-fitted-value"
DIVERGED = 1.0e6  # a visited run whose state or estimate passes it is dropped (the evaluation's bound)
MAX_BINS = 1 << 16  # a grid axis's cell-finding table's largest size (BeliefGrid._bins)


class FeatureMap(ABC):
    """φ(mean (..., n), cov (..., n, n)) -> (..., F). ``prepare`` sees the fit's beliefs first
    (standardisation, ranges); ``state``/``load_state`` carry what it learnt into a file."""

    def prepare(self, mean: Tensor, cov: Tensor) -> None:  # noqa: B027 - most learn nothing
        """Learn what the map needs of the fit's beliefs (nothing by default)."""

    @abstractmethod
    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        ...

    def state(self) -> dict:
        return {}

    def load_state(self, state: dict) -> None:  # noqa: B027 - most have none
        """Take back what :meth:`state` gave."""

    def dot(self, mean: Tensor, cov: Tensor, theta: Tensor) -> Tensor:
        """φ(b)·θ (...,)."""
        return self(mean, cov) @ theta

    def outside(self, mean: Tensor, cov: Tensor) -> Tensor:
        """How far a belief lies outside the fit's data, squared and scaled (0 inside)."""
        return mean.new_zeros(mean.shape[:-1])

    def dot_and_outside(self, mean: Tensor, cov: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        """(:meth:`dot`, :meth:`outside`) at once: a map whose two share work overrides it."""
        return self.dot(mean, cov, theta), self.outside(mean, cov)

    def penalty(self):
        """The quadratic penalty on θ of the ridge, a tensor or a scipy sparse matrix (None: θ's
        squared size, features scaled)."""
        return None

    def normal_equations(self, mean: Tensor, cov: Tensor, target: Tensor) -> tuple:
        """(ΦᵀΦ (F, F), Φᵀy (F,)) of the beliefs (B, n), (B, n, n) and their targets y (B,): a
        sparse map overrides it (the dense product costs B·F²), its ΦᵀΦ a scipy sparse matrix."""
        phi = self(mean, cov)
        return phi.T @ phi, phi.T @ target

    def record(self) -> dict:
        """The node that builds this map again (``_target_`` and its arguments)."""
        return {"_target_": f"{type(self).__module__}.{type(self).__qualname__}",
                **self.arguments}

    def spread(self, mean: Tensor, cov: Tensor, generator: torch.Generator
               ) -> tuple[Tensor, Tensor]:
        """Beliefs like the fit's (B, n), (B, n, n) moved across the range its features cover,
        where the fit's targets are also taken (a fitted value must not be left to its
        extrapolation where a lookahead can reach): the means moved by the data's spread."""
        std = mean.std(0, keepdim=True).clamp_min(1e-6)
        return mean + std * torch.randn(mean.shape, generator=generator, dtype=mean.dtype), cov


def _eta(mean: Tensor, cov: Tensor) -> Tensor:
    return info_state.encode_unchecked(mean, cov)  # not reshaped: a shared cov stays shared


class Monomials(FeatureMap):
    """Every monomial of the standardised η up to ``degree`` (1 included), each input clamped to
    the fit's range: nothing specific of any system."""

    def __init__(self, degree: int):
        self.degree = checks.integer("policy.adp.features.degree", degree, minimum=1)
        self.arguments = {"degree": self.degree}
        self.center = self.scale = self.low = self.high = None
        self._tops: dict[int, tuple[Tensor, Tensor]] = {}

    def prepare(self, mean: Tensor, cov: Tensor) -> None:
        eta = _eta(mean, cov).reshape(-1, info_state.eta_dim(mean.shape[-1]))
        self.center, self.scale = eta.mean(0), eta.std(0).clamp_min(1e-9)
        z = (eta - self.center) / self.scale
        self.low, self.high = z.min(0).values, z.max(0).values

    def _powers(self, d: int) -> list[tuple[int, ...]]:
        return [p for k in range(self.degree + 1)
                for p in itertools.combinations_with_replacement(range(d), k)]

    def _standardised(self, mean: Tensor, cov: Tensor) -> Tensor:
        return (_eta(mean, cov) - self.center) / self.scale

    def _outside(self, z: Tensor) -> Tensor:
        width = (self.high - self.low).clamp_min(1e-9)
        d = ((self.low - z).clamp_min(0) + (z - self.high).clamp_min(0)) / width
        return (d * d).sum(-1)

    def outside(self, mean: Tensor, cov: Tensor) -> Tensor:
        return self._outside(self._standardised(mean, cov))

    def _columns(self, z: Tensor, degree: int):
        """The monomials of the clamped z up to ``degree`` in :meth:`_powers`' order, degree
        by degree, as {powers: column} per degree: each of degree k the product of one of
        degree k − 1 and a coordinate (only two degrees held at a time)."""
        previous = {(): torch.ones(z.shape[:-1], dtype=z.dtype)}
        yield previous
        for _ in range(degree):
            current = {}
            for p, col in previous.items():
                for i in range(p[-1] if p else 0, z.shape[-1]):
                    current[(*p, i)] = col * z[..., i]
            yield current
            previous = current

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        z = self._standardised(mean, cov).clamp(self.low, self.high)
        return torch.stack([c for cols in self._columns(z, self.degree) for c in cols.values()], -1)

    def _top_degree(self, d: int) -> tuple[Tensor, Tensor]:
        """(j, p's column) of each top-degree monomial (p, j) in :meth:`_powers`' order."""
        if d in self._tops:
            return self._tops[d]
        below = [p for p in self._powers(d) if len(p) == self.degree - 1]
        pairs = [(j, c) for c, p in enumerate(below) for j in range(p[-1] if p else 0, d)]
        self._tops[d] = torch.tensor([j for j, _ in pairs]), torch.tensor([c for _, c in pairs])
        return self._tops[d]

    def _dot(self, z: Tensor, theta: Tensor) -> Tensor:
        """φ(z)·θ without the feature matrix (a lookahead's branches are many): the monomials
        below the top degree one by one, the top degree's as Σ_p φ_p(z)·(z W)_p, W holding
        θ_(p, j) (a product of the degree below's p and coordinate j) — for degree 2 the
        quadratic form, one matrix product for d(d + 1)/2 monomials."""
        z = z.clamp(self.low, self.high)
        total, at = None, 0
        for below in self._columns(z, self.degree - 1):  # the last: the degree below the top
            for col in below.values():
                total = col * theta[at] if total is None else total + col * theta[at]
                at += 1
        rows, cols = self._top_degree(z.shape[-1])
        W = theta.new_zeros(z.shape[-1], len(below))
        W[rows, cols] = theta[at:]
        top = z @ W  # (..., F_below): Σ_j θ_(p, j) z_j per monomial p of the degree below
        return total + (torch.stack(list(below.values()), -1) * top).sum(-1)

    def dot(self, mean: Tensor, cov: Tensor, theta: Tensor) -> Tensor:
        if self.degree <= 2:
            return self.dot_and_outside(mean, cov, theta)[0]
        return self._dot(self._standardised(mean, cov), theta)

    def dot_and_outside(self, mean: Tensor, cov: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        if self.degree > 2:
            z = self._standardised(mean, cov)
            return self._dot(z, theta), self._outside(z)
        return self._quadratic(mean, cov, theta)

    def _quadratic(self, mean: Tensor, cov: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`dot_and_outside` of degree 1 or 2 with the factor's coordinates z_f apart
        from the means' z_m: a lookahead's branches share their covariance, so what depends on
        z_f alone is computed once per distinct covariance — with θ as θ₀ + ℓᵀz + zᵀUz (U upper
        triangular), a branch costs Σ_i z_m,i·(ℓ_i + (U_mf z_f)_i + Σ_(j ≥ i) U_ij z_m,j) beside
        the shared θ₀ + ℓ_fᵀz_f + z_fᵀU_ff z_f. The means' part runs coordinate by coordinate
        with scalar coefficients: torch's elementwise operations broadcast along a last
        dimension of a few entries, and its sums over one, run 5–20× slower (measured)."""
        n = mean.shape[-1]
        zf = (info_state.distinct_factor(cov) - self.center[n:]) / self.scale[n:]
        cf = zf.clamp(self.low[n:], self.high[n:])
        width = (self.high - self.low).clamp_min(1e-9)
        outside = ((zf - cf) / width[n:]).square().sum(-1)
        d = len(width)
        linear, upper = theta[1:1 + d], theta.new_zeros(d, d)
        if self.degree == 2:  # (i, j), i ≤ j, row by row: _powers' order of the squares
            i, j = torch.triu_indices(d, d)
            upper[i, j] = theta[1 + d:]
        value = theta[0] + cf @ linear[n:] + (cf * (cf @ upper[n:, n:].T)).sum(-1)
        cross = linear[:n] + cf @ upper[:n, n:].T  # (…, n): each mean's coefficient from z_f
        center, scale, low, high, wide, coef = (t.tolist() for t in (
            self.center, self.scale, self.low, self.high, width, upper))
        columns = []
        for i in range(n):
            z = (mean[..., i] - center[i]) / scale[i]
            clamped = z.clamp(low[i], high[i])
            outside = outside + ((z - clamped) / wide[i]).square()
            columns.append(clamped)
        for i in range(n):
            factor = cross[..., i]
            for j in range(i, n):
                factor = factor + coef[i][j] * columns[j]
            value = value + columns[i] * factor
        return value, outside

    def state(self) -> dict:
        return {k: getattr(self, k) for k in ("center", "scale", "low", "high")}

    def load_state(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)


class LiftedQuadratic(FeatureMap):
    """ψ_iψ_j (i ≤ j) of a lifted model's Ψ(η) (``model``: its file; a constant coordinate
    makes the linear terms and 1 among them), each clamped to the fit's range."""

    def __init__(self, model: str):
        self.path = str(model)
        self.arguments = {"model": self.path}
        self.model = models.load_model(model)
        self.low = self.high = None

    def _raw(self, mean: Tensor, cov: Tensor) -> Tensor:
        eta = _eta(mean, cov)
        with torch.no_grad():
            psi = self.model.encode(eta.reshape(-1, eta.shape[-1]).double())
        i, j = torch.triu_indices(psi.shape[-1], psi.shape[-1])
        return (psi[:, i] * psi[:, j]).reshape(*eta.shape[:-1], -1)

    def prepare(self, mean: Tensor, cov: Tensor) -> None:
        raw = self._raw(mean, cov).reshape(-1, self._raw(mean[:1], cov[:1]).shape[-1])
        self.low, self.high = raw.min(0).values, raw.max(0).values

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        return self._raw(mean, cov).clamp(self.low, self.high)

    def state(self) -> dict:
        return {"low": self.low, "high": self.high}

    def load_state(self, state: dict) -> None:
        self.low, self.high = state["low"], state["high"]


class BeliefGrid(FeatureMap):
    """The hat basis of a tensor grid over belief coordinates (bilinear interpolation in two,
    multilinear in general): ``coordinates``, each ``{mean: i}`` (x̂_i), ``{std: i}`` (√Σ_ii) or
    ``{mean: i, over_std: j}`` (x̂_i/√Σ_jj; with ``scale`` a divisor), with ``top`` (the grid's
    end), ``nodes``, ``spacing`` (``sinh``: densest at 0, symmetric about it where bottom < 0;
    ``linear``: even from bottom to top), ``fold`` (|·|: the value is even in it) and
    ``bottom`` (default −top, 0 where folded). Coordinates beyond the grid are clamped."""

    def __init__(self, coordinates: list[dict]):
        self.arguments = {"coordinates": [dict(c) for c in coordinates]}
        self.coords = []
        for i, c in enumerate(coordinates):
            key = f"policy.adp.features.coordinates[{i}]"
            c = dict(c)
            fold = bool(c.pop("fold", False))
            top = checks.finite_number(f"{key}.top", c.pop("top"), minimum=0.0, strict=True)
            nodes = checks.integer(f"{key}.nodes", c.pop("nodes"), minimum=2)
            bottom = float(c.pop("bottom", 0.0 if fold else -top))
            spacing = c.pop("spacing", "sinh")
            if spacing not in ("sinh", "linear"):
                raise ConfigError(f"{key}.spacing: sinh (densest at 0) or linear, got {spacing!r}")
            if bottom >= top:
                raise ConfigError(f"{key}: bottom {bottom:g} is not below top {top:g}")
            what = {k: c.pop(k) for k in ("mean", "std", "over_std", "scale") if k in c}
            if c or not ({"mean"} <= set(what) or {"std"} <= set(what)):
                raise ConfigError(f"{key}: a coordinate is {{mean: i}}, {{std: i}} or {{mean: i, "
                                  f"over_std: j}} (with top, nodes, fold, bottom, scale), got "
                                  f"{coordinates[i]!r}")
            axis = bottom + (top - bottom) * torch.linspace(0.0, 1.0, nodes, dtype=torch.float64) \
                if spacing == "linear" else _sinh_axis(bottom, top, nodes)
            self.coords.append((what, fold, axis))

    def prepare(self, mean: Tensor, cov: Tensor) -> None:
        """The fit's range of each coordinate: a value is believed inside it only."""
        self.ranges = []
        for what, fold, _ in self.coords:
            q = self._coordinate(what, mean.reshape(-1, mean.shape[-1]),
                                 cov.reshape(-1, *cov.shape[-2:]))
            q = q.abs() if fold else q
            self.ranges.append((float(q.min()), float(q.max())))

    def state(self) -> dict:
        return {"ranges": torch.tensor(self.ranges, dtype=torch.float64)}

    def load_state(self, state: dict) -> None:
        self.ranges = [tuple(r) for r in state["ranges"].tolist()]

    def outside(self, mean: Tensor, cov: Tensor) -> Tensor:
        """Σ over coordinates of (the distance beyond the fit's range / its width)² (...)."""
        return self._outside(self._coordinates(mean, cov))

    def _outside(self, qs: list[Tensor]) -> Tensor:
        total = None
        for q, (lo, hi) in zip(qs, self.ranges, strict=True):
            d = (q - q.clamp(lo, hi)).div_(max(hi - lo, 1e-9)).square_()
            total = d if total is None else total.add_(d)
        return total

    def spread(self, mean: Tensor, cov: Tensor, generator: torch.Generator
               ) -> tuple[Tensor, Tensor]:
        """The beliefs with every grid coordinate drawn uniformly over the fit's range (the other
        entries as they are): the grid's cells all see data, as the DP's nodes do."""
        mean, cov = mean.clone(), cov.clone()
        pairs = list(zip(self.coords, self.ranges, strict=True))
        # the standard deviations first: a mean over one, set after it, keeps its draw
        for (what, fold, _), (lo, hi) in sorted(pairs, key=lambda p: "std" not in p[0][0]):
            q = lo + (hi - lo) * torch.rand(len(mean), generator=generator, dtype=mean.dtype)
            if fold:
                q = q * torch.where(torch.rand(len(mean), generator=generator) < 0.5, -1.0, 1.0)
            q = q * float(what.get("scale", 1.0))
            if "std" in what:
                j = what["std"]
                factor = q.abs() / cov[:, j, j].clamp_min(1e-300).sqrt()
                cov[:, j, :] *= factor[:, None]
                cov[:, :, j] *= factor[:, None]
            elif "over_std" in what:
                mean[:, what["mean"]] = q * cov[:, what["over_std"], what["over_std"]].sqrt()
            else:
                mean[:, what["mean"]] = q
        return mean, cov

    def penalty(self) -> sparse.csr_matrix:
        """The smoothness the fit asks of θ: squared second differences along every axis of the
        grid (a cell the data do not reach takes its neighbours' trend, not 0); sparse."""
        sizes = [len(axis) for _, _, axis in self.coords]
        blocks = []
        for a, size in enumerate(sizes):
            if size < 3:
                continue
            D = sparse.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(size - 2, size))
            ops = [sparse.identity(s) for s in sizes]
            ops[a] = D
            full = ops[0]
            for op in ops[1:]:
                full = sparse.kron(full, op)
            blocks.append(full)
        D = sparse.vstack(blocks) if blocks else sparse.csr_matrix((0, math.prod(sizes)))
        return (D.T @ D).tocsr()

    def dot(self, mean: Tensor, cov: Tensor, theta: Tensor) -> Tensor:
        """φ(b)·θ by the corners' weights alone (the hat basis is 2^D-sparse)."""
        return self._interpolated(self._coordinates(mean, cov), theta)

    def dot_and_outside(self, mean: Tensor, cov: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
        qs = self._coordinates(mean, cov)
        return self._interpolated(qs, theta), self._outside(qs)

    def _interpolated(self, qs: list[Tensor], theta: Tensor) -> Tensor:
        """The multilinear interpolation of θ on the grid, one axis at a time (between the two
        faces of the cell across it): 2^D − 1 interpolations of the 2^D corners' θ, never the
        (..., 2^D) index and weight tensors — a lookahead's branches are millions."""
        sizes = [len(axis) for _, _, axis in self.coords]
        strides = [math.prod(sizes[a + 1:]) for a in range(len(sizes))]
        cells = [self._cell(q, axis) for q, (_, _, axis) in zip(qs, self.coords, strict=True)]
        base = sum(i * stride for (i, _), stride in zip(cells, strides, strict=True))

        def across(a: int, at: Tensor) -> Tensor:  # axes a, a + 1, ... of the cell at ``at``
            if a == len(cells):
                return theta[at]
            return torch.lerp(across(a + 1, at), across(a + 1, at + strides[a]), cells[a][1])

        return across(0, base)

    def normal_equations(self, mean: Tensor, cov: Tensor, target: Tensor
                         ) -> tuple[sparse.csr_matrix, Tensor]:
        """ΦᵀΦ (sparse: a node meets only its cell neighbours) and Φᵀy, summed corner by
        corner: B·4^D products, not B·F²."""
        index, weight = self._corners(mean, cov)
        F = math.prod(len(axis) for _, _, axis in self.coords)
        K = index.shape[-1]
        rows = index[:, :, None].expand(-1, K, K).flatten().numpy()
        cols = index[:, None, :].expand(-1, K, K).flatten().numpy()
        gram = sparse.coo_matrix(((weight[:, :, None] * weight[:, None, :]).flatten().numpy(),
                                  (rows, cols)), shape=(F, F)).tocsr()  # duplicates summed
        moment = torch.zeros(F, dtype=torch.float64).index_add_(
            0, index.flatten(), (weight * target[:, None]).flatten())
        return gram, moment

    def _corners(self, mean: Tensor, cov: Tensor) -> tuple[Tensor, Tensor]:
        """The flat indices (..., 2^D) of the grid cell's corners each belief lies in, and their
        hat weights (..., 2^D)."""
        index, weight = None, None
        for q, (_, _, axis) in zip(self._coordinates(mean, cov), self.coords, strict=True):
            i, s = self._cell(q, axis)
            corner_i = torch.stack([i, i + 1], -1)  # (..., 2)
            corner_w = torch.stack([1 - s, s], -1)
            if index is None:
                index, weight = corner_i, corner_w
            else:
                index = (index[..., :, None] * len(axis) + corner_i[..., None, :]).flatten(-2)
                weight = (weight[..., :, None] * corner_w[..., None, :]).flatten(-2)
        return index, weight

    def _cell(self, q: Tensor, axis: Tensor) -> tuple[Tensor, Tensor]:
        """The cell of ``axis`` each coordinate lies in (its lower node's index i, axis[i] ≤ q <
        axis[i + 1] but in the last cell) and the fraction of the way across it, q clamped to
        the axis."""
        q = q.clamp(axis[0], axis[-1])
        top = len(axis) - 2
        bins = self._bins(axis)
        if bins is None:
            i = (torch.searchsorted(axis, q.contiguous(), right=True) - 1).clamp_(0, top)
        else:  # the cell the bin starts in, or the next where q is past the node inside the bin
            start, per_width, first, node = bins
            b = (q - start).mul_(per_width).long().clamp_(0, len(first) - 1)  # NaN: a bin too
            i = first[b].add_(q >= node[b])
        gaps = axis[1:] - axis[:-1]
        s = (q - axis[i]).div_(gaps[i])
        if bins is not None and s.numel():
            low, high = torch.aminmax(s)  # one pass: a bin misread by rounding at its edge
            if not (bool(low >= 0) and bool(high <= 1)):  # (or a NaN: the mask says which)
                astray = (s < 0) | (s > 1)  # those coordinates searched instead
                i[astray] = (torch.searchsorted(axis, q[astray], right=True) - 1).clamp_(0, top)
                s[astray] = (q[astray] - axis[i[astray]]) / gaps[i[astray]]
        return i, s

    def _bins(self, axis: Tensor) -> tuple[float, float, Tensor, Tensor] | None:
        """Bins even over ``axis``, each half as wide as its least gap (so a bin holds one node
        at most): the cell each bin starts in and the next node. A bin and one comparison
        find a cell, where a binary search is seven dependent steps per coordinate of a
        lookahead's millions of branches. None where the bins would be more than
        :data:`MAX_BINS` (nodes far closer than the axis is long: a binary search)."""
        tables = self.__dict__.setdefault("_tables", {})
        if id(axis) in tables and tables[id(axis)][0] is axis:  # the axis held: its id is its own
            return tables[id(axis)][1]
        width = float((axis[1:] - axis[:-1]).min()) / 2
        span = float(axis[-1] - axis[0])
        bins = None
        if width > 0 and span / width < MAX_BINS:
            start = float(axis[0])
            edges = start + width * torch.arange(math.ceil(span / width) + 1, dtype=axis.dtype)
            first = (torch.searchsorted(axis, edges, right=True) - 1).clamp(0, len(axis) - 2)
            node = axis[first + 1]
            node[first == len(axis) - 2] = math.inf  # the axis's end stays in the last cell
            bins = (start, 1.0 / width, first, node)
        tables[id(axis)] = (axis, bins)
        return bins

    def _coordinates(self, mean: Tensor, cov: Tensor) -> list[Tensor]:
        """Every grid coordinate of the beliefs, folded where the grid folds it."""
        qs = []
        for what, fold, _ in self.coords:
            q = self._coordinate(what, mean, cov)
            qs.append(q.abs() if fold else q)
        return qs

    def _coordinate(self, what: dict, mean: Tensor, cov: Tensor) -> Tensor:
        scale = float(what.get("scale", 1.0))
        if "std" in what:
            j = what["std"]
            std = _unbroadcast(cov[..., j, j]).clamp_min(0.0).sqrt() / scale
            return std.expand(mean.shape[:-1])
        value = mean[..., what["mean"]]
        if "over_std" in what:
            j = what["over_std"]
            value = value / _unbroadcast(cov[..., j, j]).clamp_min(1e-300).sqrt()
        return value / scale

    def __call__(self, mean: Tensor, cov: Tensor) -> Tensor:
        out = None
        for q, (_, _, axis) in zip(self._coordinates(mean, cov), self.coords, strict=True):
            i, s = self._cell(q, axis)
            hat = torch.zeros(*q.shape, len(axis), dtype=torch.float64)
            hat.scatter_(-1, i[..., None], (1 - s)[..., None])
            hat.scatter_add_(-1, (i + 1)[..., None], s[..., None])
            out = hat if out is None else (out[..., :, None] * hat[..., None, :]).flatten(-2)
        return out


def _unbroadcast(t: Tensor) -> Tensor:
    """``t`` with each broadcast dimension (stride 0: branches sharing one covariance) cut to
    one entry: an elementwise function of it is computed once per distinct value, and
    broadcasts back where it meets a full tensor."""
    for d in range(t.dim()):
        if t.stride(d) == 0 and t.shape[d] > 1:
            t = t.narrow(d, 0, 1)
    return t


class StandardisedGrid(BeliefGrid):
    """The hat basis of a grid over every mean in units of its own standard deviation,
    z_i = x̂_i/√Σ_ii (i = 0 … n − 1): nothing specific of any system (Åström–Helmersson's
    β = b̂/√P is one of the z_i, found, not told; no symmetry is assumed). What it does assume:
    the value depends on the belief through the z_i (Σ's own size enters through the exact
    one-step update only) — a scale invariance, exact on Åström–Helmersson, not on a cost of
    tr(QΣ). With ``stds``, each √Σ_ii that the fit's beliefs vary by more than a factor
    ``vary`` gets an axis too (``std_nodes``, even from its least to its largest): a grid a
    dimension larger, each cell seeing fewer beliefs. The axes are the fit's beliefs':
    ``spacing`` ``sinh`` spreads an axis's ``nodes`` between the data's ends, densest at 0 (the
    regulated point; symmetric about it where the data straddle it, else densest at the end
    nearest it), ``quantile`` puts them at the coordinate's quantiles (resolution where the
    beliefs are: measured worse on Åström–Helmersson at b₀ = 2, docs/dual-control.md). A
    coordinate the beliefs never move is left out; a grid of more than ``max_features`` nodes
    is refused."""

    SPACINGS = ("quantile", "sinh")

    def __init__(self, *, nodes: int, stds: bool, std_nodes: int, vary: float, spacing: str,
                 max_features: int):  # their home: conf/policy/adp_standardised.yaml
        key = "policy.adp.features"
        self.nodes = checks.integer(f"{key}.nodes", nodes, minimum=2)
        if not isinstance(stds, bool):
            raise ConfigError(f"{key}.stds: true or false, got {stds!r}")
        self.stds = stds
        self.std_nodes = checks.integer(f"{key}.std_nodes", std_nodes, minimum=2)
        self.vary = checks.finite_number(f"{key}.vary", vary, minimum=1.0)
        if spacing not in self.SPACINGS:
            raise ConfigError(f"{key}.spacing: {spacing!r} is none of {', '.join(self.SPACINGS)}")
        self.spacing = spacing
        self.max_features = checks.positive_int(f"{key}.max_features", max_features)
        self.arguments = {"nodes": self.nodes, "stds": stds, "std_nodes": self.std_nodes, "vary": self.vary,
                          "spacing": spacing, "max_features": self.max_features}
        self.coords, self.ranges = [], []

    def _axis(self, z: Tensor) -> Tensor | None:
        lo, hi = float(z.min()), float(z.max())
        if not hi > lo:
            return None
        if self.spacing == "quantile":
            at = torch.linspace(0, len(z) - 1, self.nodes, dtype=torch.float64).round().long()
            return torch.unique(z.sort().values[at])  # atoms of the data (a known start) merge
        if hi <= 0:  # densest at its upper end, 0
            return -_sinh_axis(-hi, -lo, self.nodes).flip(0)
        if lo < 0:  # straddling 0: symmetric about it
            top = max(-lo, hi)
            return _sinh_axis(-top, top, self.nodes)
        return _sinh_axis(lo, hi, self.nodes)

    def prepare(self, mean: Tensor, cov: Tensor) -> None:
        """The axes of the fit's beliefs (every round's fit sees its own)."""
        key = "policy.adp.features"
        n = mean.shape[-1]
        mean, cov = mean.reshape(-1, n), cov.reshape(-1, n, n)
        var = torch.diagonal(cov, dim1=-2, dim2=-1)
        bad = ~(torch.isfinite(mean) & torch.isfinite(var))
        if bool(bad.any()):  # a NaN's min and max would silently drop its axis
            b, i = (int(k) for k in bad.nonzero()[0])
            raise NonFiniteError(f"{key}: belief {b} of the fit's {len(mean)} has a non-finite "
                                 f"mean or variance in coordinate {i} ({int(bad.sum())} such "
                                 f"entries): the grid's axes cannot be taken from it")
        for i in range(n):
            zero = int((var[:, i] <= 0).sum())
            if zero:
                raise ConfigError(
                    f"{key}: belief coordinate {i}'s variance is 0 in {zero} of the fit's "
                    f"{len(var)} beliefs, so x̂_{i}/√Σ_{i}{i} is undefined: for a coordinate known "
                    f"exactly use deepksoc.policies.adp.BeliefGrid with a {{mean: {i}}} axis")
        self.coords = []
        for i in range(n):
            axis = self._axis(mean[:, i] / var[:, i].sqrt())
            if axis is not None and len(axis) >= 2:
                self.coords.append(({"mean": i, "over_std": i}, False, axis))
        for i in range(n):
            std = var[:, i].sqrt()
            lo, hi = float(std.min()), float(std.max())
            if self.stds and hi > self.vary * lo:
                self.coords.append(({"std": i}, False, torch.linspace(
                    lo, hi, self.std_nodes, dtype=torch.float64)))
        if not self.coords:
            raise ConfigError(f"{key}: no mean over its standard deviation moves over the fit's "
                              f"{len(mean)} beliefs: there is nothing to grid")
        sizes = [len(axis) for _, _, axis in self.coords]
        if math.prod(sizes) > self.max_features:
            names = ", ".join(f"{_describe(w)} {len(a)}" for w, _, a in self.coords)
            raise ConfigError(f"{key}: the grid has {math.prod(sizes)} nodes ({names}), more "
                              f"than max_features = {self.max_features}: fewer nodes, no stds, "
                              f"or a BeliefGrid over the coordinates that matter")
        super().prepare(mean, cov)

    def state(self) -> dict:
        return {"what": [dict(w) for w, _, _ in self.coords],
                "axes": [axis for _, _, axis in self.coords], **super().state()}

    def load_state(self, state: dict) -> None:
        self.coords = [(dict(w), False, axis) for w, axis in zip(state["what"], state["axes"],
                                                                  strict=True)]
        super().load_state(state)


def _sinh_axis(bottom: float, top: float, nodes: int) -> Tensor:
    """``nodes`` points densest at 0: symmetric about it, ±top, where bottom < 0; else from
    bottom up to top, densest at bottom."""
    if bottom < 0:
        half = torch.sinh(3.0 * torch.linspace(0, 1, (nodes + 1) // 2, dtype=torch.float64))
        half = top * half / math.sinh(3.0)
        return torch.cat([-half.flip(0), half[1:] if nodes % 2 else half])
    t = torch.linspace(0.0, 1.0, nodes, dtype=torch.float64)
    return bottom + (top - bottom) * torch.sinh(3.0 * t) / math.sinh(3.0)


def _describe(what: dict) -> str:
    return f"√Σ_{what['std']}{what['std']}" if "std" in what \
        else f"x̂_{what['mean']}/√Σ_{what['over_std']}{what['over_std']}"


class FittedValue(BeliefValue):
    """V_s(b) = θ_sᵀ φ(b) (module docstring): ``theta`` (S + 1, F) for s = 0 … S steps to go
    (row 0 the terminal cost's fit, unused: the lookahead values its last step exactly), or
    (1, F) for a stationary value."""

    def __init__(self, features: FeatureMap, theta: Tensor, *, stationary: bool,
                 spread: Tensor | None = None, source: str | None = None):
        self.features, self.theta, self.stationary = features, theta.double(), stationary
        # per row, the spread of the fitted targets: the scale of the penalty beyond the data
        self.spread = torch.ones(len(self.theta), dtype=torch.float64) if spread is None \
            else spread.double()
        self.source = source

    def __call__(self, mean: Tensor, cov: Tensor, steps: int | None) -> Tensor:
        row = 0 if self.stationary or steps is None else min(int(steps), self.theta.shape[0] - 1)
        return row_value(self.features, self.theta[row], float(self.spread[row]), mean, cov)

    def describe(self) -> str:
        return f"fitted value ({type(self.features).__name__}, {self.theta.shape[1]} features)"


def fit(system, filter, cost: Cost, features: FeatureMap, beliefs: list[tuple[Tensor, Tensor]],
        *, nodes: int, input_max: float, inputs: int, refine: int, ridge: float,
        discount: float, horizon: int | None, iterations: int, spread: int = 1,
        input_units: str = "natural", checkpoint: Path | None = None) -> FittedValue:
    """θ of every steps to go by fitted value iteration (module docstring).

    Args:
        beliefs: the visited beliefs, one (mean (B_k, n), cov (B_k, n, n)) per step k of the
            base policy's runs (a stationary problem pools them).
        nodes, input_max, inputs, refine: the backups' quadrature and input search (the
            lookahead's); ridge: the least squares' Tikhonov weight (features standardised).
        discount: γ; horizon: the finite horizon (None: stationary, ``iterations`` sweeps).
        spread: how many beliefs moved across the features' range (:meth:`FeatureMap.spread`)
            are added per visited one.
        checkpoint: a file the fitted rows are kept in as they are made (atomically), read back
            by a fit of the same settings that was killed: it resumes at the next row.
    """
    lookahead = Lookahead(system=system, filter=filter, cost=cost, value=NoValue(), depth=1,
                          nodes=nodes, input_max=input_max, inputs=inputs, inner_inputs=3,
                          refine=refine, discount=discount, horizon=None,
                          input_units=input_units)
    mean_all = torch.cat([m for m, _ in beliefs])
    cov_all = torch.cat([c for _, c in beliefs])
    features.prepare(mean_all, cov_all)
    stationary = horizon is None
    steps = iterations if stationary else horizon
    n = system.state_dim
    Qn = cost.terminal_weight(n)
    penalty = features.penalty()
    rows: list[Tensor] = []
    spreads: list[float] = []
    if checkpoint is not None and checkpoint.is_file():
        blob = torch.load(checkpoint, weights_only=True)
        rows, spreads = list(blob["rows"]), blob["spreads"].tolist()
        features.load_state(blob["features"])
        log.info("adp: resuming at row %d of %d from %s", len(rows), steps, checkpoint)
    if not rows:  # V_0: the terminal cost's expectation (a stationary iteration starts at 0)
        target = (quadratic(mean_all, Qn) + (Qn * cov_all).sum((-1, -2))) if not stationary \
            else torch.zeros(len(mean_all), dtype=torch.float64)
        rows.append(_solve(features, mean_all, cov_all, target, ridge, penalty))
        spreads.append(max(float(target.std()) if len(target) > 1 else 0.0, 1.0))
    while len(rows) <= steps:
        s = len(rows)
        value = FittedValue(features, torch.stack(rows), stationary=False,
                            spread=torch.tensor(spreads))
        lookahead.value = _Row(value, s - 1, stationary)
        if stationary:
            m, c = mean_all, cov_all
        else:  # the beliefs of step horizon − s: where s steps are left
            m, c = beliefs[max(0, min(len(beliefs) - 1, horizon - s))]
        g = torch.Generator().manual_seed(s)
        moved = [features.spread(m, c, g) for _ in range(spread)]
        m, c = torch.cat([m, *(a for a, _ in moved)]), torch.cat([c, *(b for _, b in moved)])
        with torch.no_grad():
            _, target = lookahead._minimum(m, c, lookahead.grid, None, 1, refine=refine)
        ok = torch.isfinite(target)
        if not bool(ok.any()):
            raise NonFiniteError(
                f"policy.adp: no backup of row {s} of {steps} is finite ({len(target)} beliefs): "
                f"the fitted value diverged (the rows' target spreads so far: "
                f"{', '.join(f'{v:.3g}' for v in spreads[-5:])}); see docs/dual-control.md")
        theta = _solve(features, m[ok], c[ok], target[ok], ridge, penalty)
        if not bool(torch.isfinite(theta).all()):
            raise NonFiniteError(f"policy.adp: row {s} of {steps}'s θ is not finite (features "
                                 f"{type(features).__name__}, {int(ok.sum())} finite targets)")
        rows.append(theta)
        spreads.append(max(float(target[ok].std()) if int(ok.sum()) > 1 else 0.0, 1.0))
        if checkpoint is not None:
            atomic_write(checkpoint, lambda fh: torch.save(
                {"rows": rows, "spreads": torch.tensor(spreads), "features": features.state()},
                fh))
        kill_point(f"adp.row{s}")
        log.info("adp: fitted row %d of %d (%d beliefs, target mean %.4g)", s, steps,
                 int(ok.sum()), float(target[ok].mean()))
    keep = slice(-1, None) if stationary else slice(None)
    return FittedValue(features, torch.stack(rows[keep]), stationary=stationary,
                       spread=torch.tensor(spreads[keep]))


class _Row(BeliefValue):
    """A fitted value's row s as a stationary tail (the backups' next value)."""

    def __init__(self, value: FittedValue, row: int, stationary: bool):
        self.value, self.row, self.stationary = value, row, stationary

    def __call__(self, mean, cov, steps):
        return row_value(self.value.features, self.value.theta[self.row],
                         float(self.value.spread[self.row]), mean, cov)


def row_value(features: FeatureMap, theta: Tensor, spread: float, mean: Tensor,
              cov: Tensor) -> Tensor:
    """θᵀφ(b) plus, beyond the fit's data, ``spread`` × the squared scaled distance: a fitted
    value is bounded below, and a lookahead is kept where the value was fitted."""
    value, outside = features.dot_and_outside(mean, cov, theta)
    return value.clamp_min(0.0) + spread * outside  # a cost-to-go of costs ≥ 0


def _solve(features: FeatureMap, mean: Tensor, cov: Tensor, target: Tensor, ridge: float,
           penalty) -> Tensor:
    """argmin_θ ‖Φθ − y‖² + ridge·N·θᵀDθ (Φ the features of the beliefs): D the features' own
    penalty (a grid's smoothness), else their mean squares (so ridge is scale-free)."""
    gram, moment = features.normal_equations(mean, cov, target)
    n = len(target)
    if sparse.issparse(gram):  # a grid's: a sparse factorisation, not F³
        D = sparse.diags(np.clip(gram.diagonal() / n, 1e-24, None)) if penalty is None \
            else sparse.csr_matrix(penalty.numpy() if isinstance(penalty, Tensor) else penalty)
        A = (gram + ridge * n * D + 1e-12 * sparse.identity(gram.shape[0])).tocsc()
        return torch.from_numpy(np.asarray(sparse_linalg.spsolve(A, moment.numpy()), dtype=np.float64))
    if penalty is None:
        penalty = torch.diag((gram.diagonal() / n).clamp_min(1e-24))
    elif sparse.issparse(penalty):
        penalty = torch.from_numpy(penalty.toarray())
    A = gram + ridge * n * penalty + 1e-12 * torch.eye(len(gram), dtype=gram.dtype)
    return torch.linalg.solve(A, moment)


def visited(system, filter, policy, *, runs: int, horizon: int, seed: int
            ) -> list[tuple[Tensor, Tensor]]:
    """The beliefs ``policy``'s closed loops visit, per step k = 0 … horizon ((B_k, n),
    (B_k, n, n)), on ``runs`` seeds from ``seed`` (the prior's draws; the runs that diverge
    dropped)."""
    noise = simulate.seed_noise(system, range(seed, seed + runs), horizon, truncation=None,
                                x0="prior")
    run = simulate.closed_loop(system, policy, noise, filter=filter, compile=False,
                               divergence_bound=DIVERGED)
    ok = run.diverged < 0
    mean, cov = info_state.decode(torch.nan_to_num(run.eta[ok]))
    return [(mean[:, k], cov[:, k]) for k in range(horizon + 1)]


class Explorer(Policy):
    """Random inputs in each input's natural unit at the belief (the lookahead's), of standard
    deviation ``scale`` units: beliefs a fit of the value must see, reached by inputs of every
    size (a probe's among them). ``around``: ``zero`` (the inputs alone) or ``greedy`` (added
    to the one-step lookahead on the stage cost's expectation: on an unstable plant random
    inputs alone visit beliefs no controller reaches, |ŷ| ~ 10¹⁴ on the unknown pole)."""

    name = "explore"
    AROUND = ("zero", "greedy")

    def __init__(self, lookahead: Lookahead, scale: float, seed: int, around: str = "zero"):
        self.lookahead, self.scale, self.seed = lookahead, float(scale), int(seed)
        if around not in self.AROUND:
            raise ConfigError(f"policy.adp.explore.around: {around!r} is none of "
                              f"{', '.join(self.AROUND)}")
        self.around = around
        self.reset()

    def reset(self) -> None:
        self._generator = torch.Generator().manual_seed(self.seed)

    def __call__(self, mean, cov, true_state=None):
        mean, cov = mean.double(), cov.double()
        unit = self.lookahead.input_scale(mean, cov)
        noise = self.scale * unit * torch.randn(unit.shape, generator=self._generator,
                                                dtype=unit.dtype)
        if self.around == "zero":
            return noise
        with _tail(self.lookahead, _StageValue(self.lookahead.cost, mean.shape[-1])):
            return self.lookahead(mean, cov) + noise


class _StageValue(BeliefValue):
    """E[xᵀQx] = x̂ᵀQx̂ + tr(QΣ): the myopic tail the greedy explorer plans on."""

    def __init__(self, cost: Cost, n: int):
        self.Q = cost.state_weight(n)

    def __call__(self, mean, cov, steps):
        return quadratic(mean, self.Q) + (self.Q * cov).sum((-1, -2))


@contextlib.contextmanager
def _tail(lookahead: Lookahead, value: BeliefValue):
    """``lookahead`` with ``value`` as its tail (and no horizon) for the block."""
    kept = lookahead.value, lookahead.horizon
    lookahead.value, lookahead.horizon = value, None
    try:
        yield lookahead
    finally:
        lookahead.value, lookahead.horizon = kept


def _pooled(per_run: list[list[tuple[Tensor, Tensor]]]) -> list[tuple[Tensor, Tensor]]:
    steps = len(per_run[0])
    return [(torch.cat([r[k][0] for r in per_run]), torch.cat([r[k][1] for r in per_run]))
            for k in range(steps)]


class ADP(Lookahead):
    """The one-step lookahead on a fitted value (module docstring), ``adp``.

    Args (``conf/policy/adp.yaml`` is their home; the evaluation passes the system, its filter
    and the cost): features: the name of the :class:`FeatureMap` among ``feature_maps``;
    explore: {scales, runs, seed, steps} of the random-input closed loops (:class:`Explorer`)
    whose beliefs the first fit sees; rounds: fits in all (each after the first adds the
    beliefs the previous fit's policy visits: approximate policy iteration); spread, ridge,
    iterations: the fit's (:func:`fit`); lookahead: the :class:`Lookahead`'s settings (depth,
    nodes, inputs, refine, ...), the backups' too; horizon: the finite horizon (None: a
    discounted stationary problem); value_file: a saved fit to load instead of fitting.
    """

    name = "adp"

    @classmethod
    def from_plant(cls, *, system, filter, cost: Cost, features: str, feature_maps: dict,
                   explore: dict,
                   rounds: int, spread: int, ridge: float, iterations: int, lookahead: dict,
                   horizon: int | None, value_file: str | None = None,
                   checkpoint: str | None = None) -> ADP:
        """``conf/policy/adp.yaml``: fitted here (or loaded from ``value_file``); with
        ``checkpoint`` (a file name) each fitted row is kept as it is made, and a fit killed
        there resumes at its next row."""
        if value_file is not None:
            return load(value_file, system=system)
        key = "policy.adp"
        if features not in feature_maps:
            raise ConfigError(f"{key}.features: {features!r} is none of {key}.feature_maps "
                              f"({', '.join(feature_maps)})")
        features = feature_maps[features]
        if not isinstance(features, FeatureMap):
            raise ConfigError(f"{key}.feature_maps: expected deepksoc.policies.adp.FeatureMap "
                              f"nodes, got {type(features).__name__}")
        rounds = checks.positive_int(f"{key}.rounds", rounds)
        checks.integer(f"{key}.spread", spread, minimum=0)
        checks.finite_number(f"{key}.ridge", ridge, minimum=0.0)
        runs = checks.positive_int(f"{key}.explore.runs", explore["runs"])
        scales = [checks.finite_number(f"{key}.explore.scales", s, minimum=0.0, strict=True)
                  for s in explore["scales"]]
        if not scales:
            raise ConfigError(f"{key}.explore.scales: at least one input scale")
        policy = cls(system=system, filter=filter, cost=cost, value=NoValue(), horizon=horizon,
                     **lookahead)
        steps = policy.horizon or int(explore.get("steps", 100))
        seed = int(explore["seed"])
        around = str(explore.get("around", "zero"))
        per_run = [visited(system, policy.filter, Explorer(policy, s, seed + i, around), runs=runs,
                           horizon=steps, seed=seed + 1000 * (i + 1))
                   for i, s in enumerate(scales)]
        settings = dict(nodes=lookahead["nodes"], input_max=lookahead["input_max"],
                        inputs=lookahead["inputs"], refine=lookahead["refine"], ridge=ridge,
                        discount=lookahead["discount"], horizon=policy.horizon,
                        iterations=iterations, spread=spread,
                        input_units=lookahead.get("input_units", "natural"))
        for r in range(rounds):
            where = None if checkpoint is None else Path(checkpoint).with_suffix(f".round{r}.pt")
            policy.value = fit(system, policy.filter, cost, features, _pooled(per_run),
                               checkpoint=where, **settings)
            log.info("adp: round %d of %d fitted (%d beliefs)", r + 1, rounds,
                     sum(len(m) for m, _ in _pooled(per_run)))
            if r + 1 < rounds:
                per_run.append(visited(system, policy.filter, policy, runs=runs, horizon=steps,
                                       seed=seed + 100_000 * (r + 1)))
        policy.settings = {"lookahead": dict(lookahead), "horizon": policy.horizon}
        return policy

    def details(self) -> dict:
        return {**super().details(), "features": type(self.value.features).__name__}


def is_adp_node(node) -> bool:
    """Whether a policy node builds :class:`ADP` (a fit: the benchmark fits it once, in its
    folder, and loads the file)."""
    target = node.get("_target_") if hasattr(node, "get") else None
    return target == f"{ADP.__module__}.{ADP.__qualname__}.from_plant"


def save(policy: ADP, path: str | Path) -> Path:
    """A fitted value file (θ per steps to go, the feature map's node and what it learnt, the
    lookahead's settings): :func:`deepksoc.policies.load` reads it back as the :class:`ADP`."""
    v = policy.value
    blob = {"format": FORMAT, "theta": v.theta, "spread": v.spread, "stationary": v.stationary,
            "features": v.features.record(), "features_state": v.features.state(),
            "policy": policy.settings, "system": policy.system.params(),
            "filter": policy.filter.params(), "cost": policy.cost.record(),
            streams.META_KEY: streams.DRAWS}  # the visited beliefs' closed loops' noise
    return atomic_write(path, lambda fh: torch.save(blob, fh))


def is_fitted_value(path) -> bool:
    path = Path(path)
    if path.suffix != ".pt" or not path.is_file():
        return False
    try:
        blob = torch.load(path, weights_only=True)
    except Exception:  # noqa: BLE001 - not ours: any failure to read says so
        return False
    return isinstance(blob, dict) and blob.get("format") == FORMAT


def load(path: str | Path, *, system=None) -> ADP:
    """The :class:`ADP` of a fitted value file, with the system (``system`` if given, checked
    against the record; else the recorded one), the filter and the cost it was fitted for."""
    blob = safe_torch_load(path, "fitted value")
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a deepksoc fitted value file")
    what = f"fitted value {path}"
    if system is None:
        system = systems.from_record(blob["system"], what)
    else:
        systems.check_recorded(blob["system"], system, what, allow=False)
    features = config.instantiate(blob["features"], "policy.adp.features")
    features.load_state(blob["features_state"])
    value = FittedValue(features, blob["theta"], stationary=blob["stationary"],
                        spread=blob["spread"], source=str(path))
    filt = filters.from_record(blob["filter"])
    policy = ADP(system=system, filter=filt, cost=Cost.from_record(blob["cost"]), value=value,
                 horizon=blob["policy"]["horizon"], **blob["policy"]["lookahead"])
    policy.settings = blob["policy"]
    policy.record = PolicyRecord(filter=filt, system=blob["system"], source=str(path))
    return policy
