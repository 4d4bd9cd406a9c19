"""The lifted model every design and evaluation step reads (§III-E).

A lifted model is an encoder Ψ: η -> Ψ(η) ∈ R^N whose first d coordinates are η
itself (so η = CΨ with C = [I 0]), and matrices A (N, N), B (N, m) with

    Ψ_{k+1} ≈ A Ψ_k + B u_k,

or, for a bilinear model (``N`` not None: (m, N, N)), Ψ_{k+1} ≈ AΨ_k + Σ_j (b_j + N_j Ψ_k) u_j
= AΨ_k + B(Ψ_k) u_k: the input's effect depends on the lifted state, which is how a lifting holds
an input that moves the belief (x̂⁺ = x̂ + b̂u on the unknown-gain plant).

DMD (fixed dictionary, closed form) and the deep Koopman encoder both implement
this interface; the design step, policies and the evaluator never ask which one
they hold. ``constant_index`` names the coordinate that is identically 1, if any:
it is an eigenvalue-1 mode no input moves, which the design step handles on purpose.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deepksoc import checks, info_state
from deepksoc.errors import ShapeError


class LiftedModel(nn.Module):
    """Base class: subclasses implement :meth:`lift` (η -> extra features) and own A, B."""

    kind = "lifted"

    def __init__(self, state_dim: int, input_dim: int):
        super().__init__()
        self.state_dim = int(state_dim)
        self.input_dim = int(input_dim)
        self.eta_dim = info_state.eta_dim(self.state_dim)
        # what made the model (its data's system and filter, the file): set by the loaders
        self.meta: dict = {}

    # -- interface ------------------------------------------------------------------------
    @property
    def A(self) -> Tensor:  # (N, N)
        raise NotImplementedError

    @property
    def B(self) -> Tensor:  # (N, m)
        raise NotImplementedError

    @property
    def N(self) -> Tensor | None:  # (m, N, N) for a bilinear model; None: linear in u
        return None

    @property
    def frozen_point(self) -> Tensor | None:
        """Where a stationary design freezes a bilinear model's B(Ψ) (its data's mean Ψ);
        None for a linear model, whose B is B everywhere."""
        return None

    @property
    def bilinear(self) -> bool:
        return self.N is not None

    @property
    def lifted_dim(self) -> int:
        return self.A.shape[0]

    @property
    def constant_index(self) -> int | None:
        """Index of the coordinate of Ψ that is identically 1, or None."""
        return None

    def encode(self, eta: Tensor) -> Tensor:
        """Ψ(η): (..., d) -> (..., N), with Ψ[..., :d] = η."""
        raise NotImplementedError

    # -- derived --------------------------------------------------------------------------
    def project(self, psi: Tensor) -> Tensor:
        """η = C Ψ, C = [I 0]."""
        return psi[..., : self.eta_dim]

    def step(self, psi: Tensor, u: Tensor) -> Tensor:
        """Ψ_{k+1} = A Ψ_k + B(Ψ_k) u_k for psi (..., N), u (..., m)."""
        out = psi @ self.A.T + u @ self.B.T
        if self.N is not None:
            out = out + torch.einsum("...j,jab,...b->...a", u, self.N, psi)
        return out

    def input_matrix(self, psi: Tensor) -> Tensor:
        """B(Ψ) = B + Σ_j N_j Ψ e_jᵀ, the input matrix frozen at psi (..., N) -> (..., N, m)
        (B itself, broadcast, for a linear model)."""
        B = self.B.expand(*psi.shape[:-1], *self.B.shape)
        if self.N is None:
            return B
        return B + torch.einsum("jab,...b->...aj", self.N, psi)

    def predict(self, eta0: Tensor, u: Tensor) -> Tensor:
        """Multi-step prediction of η: eta0 (B, d), u (B, H, m) -> (B, H+1, d).

        The latent is rolled forward with A and B from Ψ(η_0) only (no re-encoding),
        which is what the LQR design assumes.
        """
        checks.shape("eta0", eta0, (None, self.eta_dim))
        checks.shape("u", u, (eta0.shape[0], None, self.input_dim))
        psi = self.encode(eta0)
        out = [self.project(psi)]
        for k in range(u.shape[1]):
            psi = self.step(psi, u[:, k])
            out.append(self.project(psi))
        return torch.stack(out, 1)

    def check_eta(self, eta: Tensor, what: str = "eta") -> None:
        if eta.shape[-1] != self.eta_dim:
            raise ShapeError(
                f"{what}: last dimension {eta.shape[-1]} but this model was fitted to η of "
                f"dimension {self.eta_dim} (state dimension {self.state_dim})"
            )
