"""Batched small-matrix algebra for the filter, in two interchangeable backends.

The filter's matrices are tiny (n = 3 for the paper's plant) and there are many
of them. Batched BLAS/LAPACK calls pay a per-matrix overhead that dominates at
this size, and under ``torch.compile`` every (B, n, n) intermediate becomes its
own pass over memory. So the filter step is written once against the small
interface below and run on one of two backends:

* ``SCALAR`` (n ≤ ``UNROLL_MAX_DIM``): a matrix is a nested list of (B,) tensors,
  one per entry; products, Cholesky and SPD solves are unrolled into pointwise
  arithmetic. Under ``torch.compile`` the whole step fuses into a single loop
  over the batch — the structure a hand-written C kernel would have.
* ``DENSE``: a matrix is a (B, r, c) tensor and the work goes to batched
  matmul / LAPACK; for large n, where unrolling would explode.

Both backends are pure (no checks, no host synchronisation). A matrix that is
not positive definite makes the Cholesky-based operations return NaN, which the
public modules detect with one ``isfinite`` pass.
"""

from __future__ import annotations

import torch
from torch import Tensor

# Unrolled code grows as n^3; beyond this the dense backend is faster to compile and run.
UNROLL_MAX_DIM = 6


def ordered_sum(terms) -> Tensor:
    """t₀ + t₁ + … in that order (builtin sum would start from a zero tensor)."""
    terms = iter(terms)
    total = next(terms)
    for t in terms:
        total = total + t
    return total


def vech_indices(n: int) -> tuple[list[int], list[int]]:
    """Row and column indices of the lower triangle, column by column (eq. 15's half-vectorisation)."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j, n):
            rows.append(i)
            cols.append(j)
    return rows, cols


def unvech(ell: Tensor, n: int) -> Tensor:
    """Inverse of the column-by-column half-vectorisation: (..., n(n+1)/2) -> lower (..., n, n)."""
    rows, cols = vech_indices(n)
    out = ell.new_zeros(*ell.shape[:-1], n, n)
    out[..., rows, cols] = ell
    return out


def symmetrise(a: Tensor) -> Tensor:
    return 0.5 * (a + a.transpose(-1, -2))


def mv(a: Tensor, x: Tensor) -> Tensor:
    """Matrix-vector product (..., i, k) x (..., k) -> (..., i) as pointwise ops.

    Written out entry by entry (not ``matmul``) so that systems' ``f``/``h`` stay
    pointwise on (B,) slices and fuse into the compiled filter step without a
    (B, n) temporary.
    """
    rows = []
    for i in range(a.shape[-2]):
        acc = a[..., i, 0] * x[..., 0]
        for k in range(1, a.shape[-1]):
            acc = acc + a[..., i, k] * x[..., k]
        rows.append(acc)
    return torch.stack(rows, -1)


def mv_rows(a: Tensor, x: list[Tensor]) -> list[Tensor]:
    """The rows of a x for a (i, k) and x as its k coordinates (each (B,)): pointwise code for
    systems' ``f_rows`` / ``h_rows``."""
    out = []
    for i in range(a.shape[0]):
        acc = a[i, 0] * x[0]
        for k in range(1, a.shape[1]):
            acc = acc + a[i, k] * x[k]
        out.append(acc)
    return out


def _nan_unless_positive(x: Tensor) -> Tensor:
    # sqrt(0) = 0 would give inf later and rounding could hide a zero pivot: mark it NaN here.
    return torch.where(x > 0, x, torch.full_like(x, float("nan")))


class Column(list):
    """A column matrix [[(B,)], ...] that remembers the batch-first (B, r) tensor it views.

    Handing systems' ``f``/``h`` that tensor, instead of re-stacking the entries,
    saves the compiled step a copy of the state per call.
    """

    __slots__ = ("batch_first",)

    def __init__(self, rows, batch_first: Tensor | None = None):
        super().__init__(rows)
        self.batch_first = batch_first


class ScalarOps:
    """Matrices as nested lists of (B,) tensors: every operation is unrolled pointwise code."""

    @staticmethod
    def from_batch_first(t: Tensor):
        """(B, r, c) -> [[(B,)]]."""
        return [[t[:, i, j] for j in range(t.shape[2])] for i in range(t.shape[1])]

    @staticmethod
    def from_batch_last(t: Tensor):
        """(r, c, B) -> [[(B,)]]: contiguous rows, what the compiled rollout stores."""
        return [[t[i, j] for j in range(t.shape[1])] for i in range(t.shape[0])]

    @staticmethod
    def to_batch_first(m) -> Tensor:
        return torch.stack([torch.stack(row, -1) for row in m], -2)

    @staticmethod
    def to_batch_last(m) -> Tensor:
        return torch.stack([torch.stack(row, 0) for row in m], 0)

    @staticmethod
    def col_from_batch_first(t: Tensor):
        """(B, r) -> column matrix [[(B,)]] of shape r x 1."""
        return Column([[t[:, i]] for i in range(t.shape[1])], t)

    @staticmethod
    def col_to_batch_first(m) -> Tensor:
        if isinstance(m, Column) and m.batch_first is not None:
            return m.batch_first
        # Stack along a leading dim and view it batch-first: column slices x[:, i]
        # stay contiguous, so systems' f/h vectorise over the batch when compiled.
        return torch.stack([row[0] for row in m], 0).T

    @staticmethod
    def apply_f(system, col, u: Tensor):
        """f of a column state, as a column: coordinate by coordinate (``System.f_rows``)."""
        return Column([[r] for r in system.f_rows([row[0] for row in col], u)])

    @staticmethod
    def apply_h(system, col, u: Tensor):
        return Column([[r] for r in system.h_rows([row[0] for row in col], u)])

    @staticmethod
    def sub(a, b):
        return [[x - y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]

    @staticmethod
    def t(a):
        return [list(col) for col in zip(*a)]

    @staticmethod
    def mm(a, b):
        inner = len(b)
        out = []
        for row in a:
            out_row = []
            for j in range(len(b[0])):
                acc = row[0] * b[0][j]
                for k in range(1, inner):
                    acc = acc + row[k] * b[k][j]
                out_row.append(acc)
            out.append(out_row)
        return out

    @staticmethod
    def add(a, b):
        return [[x + y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]

    @staticmethod
    def eye_minus(a):
        return [[(1.0 - x) if i == j else -x for j, x in enumerate(row)] for i, row in enumerate(a)]

    @staticmethod
    def symmetric_product(a, b):
        """a bᵀ where it is known to be symmetric: the lower triangle computed, the upper the
        same entries."""
        r, inner = len(a), len(a[0])
        out = [[None] * r for _ in range(r)]
        for i in range(r):
            for j in range(i + 1):
                acc = a[i][0] * b[j][0]
                for k in range(1, inner):
                    acc = acc + a[i][k] * b[j][k]
                out[i][j] = out[j][i] = acc
        return out

    @classmethod
    def sandwich(cls, m, s):
        """m s mᵀ for symmetric s (:meth:`symmetric_product`)."""
        return cls.symmetric_product(cls.mm(m, s), m)

    @staticmethod
    def symmetrise(a):
        n = len(a)
        return [[a[i][j] if i == j else 0.5 * (a[i][j] + a[j][i]) for j in range(n)]
                for i in range(n)]

    @staticmethod
    def cholesky(s):
        """Lower factor as a dict {(i, j): (B,)} for i >= j; NaN where s is not positive definite."""
        n = len(s)
        low = {}
        for j in range(n):
            pivot = s[j][j]
            for k in range(j):
                pivot = pivot - low[(j, k)] * low[(j, k)]
            diag = torch.sqrt(_nan_unless_positive(pivot))
            low[(j, j)] = diag
            inv = 1.0 / diag
            for i in range(j + 1, n):
                v = s[i][j]
                for k in range(j):
                    v = v - low[(i, k)] * low[(j, k)]
                low[(i, j)] = v * inv
        return low

    @classmethod
    def chol_vech(cls, s) -> Tensor:
        """vech of the lower Cholesky factor, stacked on the last dim: (B, n(n+1)/2)."""
        low = cls.cholesky(s)
        rows, cols = vech_indices(len(s))
        return torch.stack([low[(i, j)] for i, j in zip(rows, cols)], -1)

    @classmethod
    def solve_spd(cls, s, b):
        """x with s x = b for SPD s (p x p) and b (p x k), by Cholesky substitution."""
        p = len(s)
        if p == 1:
            inv = 1.0 / s[0][0]
            return [[x * inv for x in b[0]]]
        low = cls.cholesky(s)
        z = []
        for i in range(p):
            row = list(b[i])
            for k in range(i):
                row = [r - low[(i, k)] * zk for r, zk in zip(row, z[k])]
            inv = 1.0 / low[(i, i)]
            z.append([r * inv for r in row])
        x = [None] * p
        for i in reversed(range(p)):
            row = list(z[i])
            for k in range(i + 1, p):
                row = [r - low[(k, i)] * xk for r, xk in zip(row, x[k])]
            inv = 1.0 / low[(i, i)]
            x[i] = [r * inv for r in row]
        return x


class DenseOps:
    """Matrices as (B, r, c) tensors: batched matmul and LAPACK, for large n."""

    @staticmethod
    def from_batch_first(t: Tensor) -> Tensor:
        return t

    @staticmethod
    def from_batch_last(t: Tensor) -> Tensor:
        return t.permute(2, 0, 1)

    @staticmethod
    def to_batch_first(m: Tensor) -> Tensor:
        return m

    @staticmethod
    def to_batch_last(m: Tensor) -> Tensor:
        return m.permute(1, 2, 0).contiguous()

    @staticmethod
    def col_from_batch_first(t: Tensor) -> Tensor:
        return t.unsqueeze(-1)

    @staticmethod
    def col_to_batch_first(m: Tensor) -> Tensor:
        return m.squeeze(-1)

    @staticmethod
    def apply_f(system, col: Tensor, u: Tensor) -> Tensor:
        return system.f(col.squeeze(-1), u).unsqueeze(-1)

    @staticmethod
    def apply_h(system, col: Tensor, u: Tensor) -> Tensor:
        return system.h(col.squeeze(-1), u).unsqueeze(-1)

    sub = staticmethod(torch.sub)

    @staticmethod
    def t(a: Tensor) -> Tensor:
        return a.transpose(-1, -2)

    mm = staticmethod(torch.matmul)
    add = staticmethod(torch.add)

    symmetrise = staticmethod(symmetrise)

    @staticmethod
    def symmetric_product(a: Tensor, b: Tensor) -> Tensor:
        return symmetrise(a @ b.transpose(-1, -2))

    @staticmethod
    def sandwich(m: Tensor, s: Tensor) -> Tensor:
        return symmetrise(m @ s @ m.transpose(-1, -2))

    @staticmethod
    def eye_minus(a: Tensor) -> Tensor:
        return torch.eye(a.shape[-1], dtype=a.dtype, device=a.device) - a

    @staticmethod
    def chol_vech(s: Tensor) -> Tensor:
        low, info = torch.linalg.cholesky_ex(s)
        rows, cols = vech_indices(s.shape[-1])
        out = low[..., rows, cols]
        return torch.where((info != 0).unsqueeze(-1), torch.full_like(out, float("nan")), out)

    @staticmethod
    def solve_spd(s: Tensor, b: Tensor) -> Tensor:
        """x with s x = b for SPD s (..., p, p), b (..., p, k); NaN where s is not positive
        definite. A 1 × 1 s is a division: LAPACK's batched Cholesky and solve of 1 × 1
        systems took 100× as long (62.7 against 0.65 ms for 2.6·10⁵, measured)."""
        if s.shape[-1] == 1:
            return torch.where(s > 0, b / s, torch.full_like(b, float("nan")))
        low, info = torch.linalg.cholesky_ex(s)
        x = torch.cholesky_solve(b, low)
        return torch.where((info != 0)[..., None, None], torch.full_like(x, float("nan")), x)


SCALAR = ScalarOps()
DENSE = DenseOps()


def ops_for(n: int, p: int):
    """The backend for state size n and output size p."""
    return SCALAR if max(n, p) <= UNROLL_MAX_DIM else DENSE


def cholesky_vech(s: Tensor) -> Tensor:
    """vech of the lower Cholesky factor of batch-first SPD ``s`` (..., n, n); NaN rows if not PD."""
    n = s.shape[-1]
    lead = s.shape[:-2]
    flat = s.reshape(-1, n, n)
    ops = ops_for(n, 1)
    out = ops.chol_vech(ops.from_batch_first(flat))
    return out.reshape(*lead, n * (n + 1) // 2)
