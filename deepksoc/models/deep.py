"""Deep Koopman lifting of the information state: Ψ(η) = [η, φ_θ(η), 1] with linear A, B.

φ_θ is an MLP on the normalised η ((η − mean) / std, statistics of the training set,
stored with the model). η stays the first coordinates, so C = [I 0] is a projection
(§III-E), and the constant (optional) is the last coordinate with its row of [A B]
fixed to [e_c, 0]: the learnable parameters are the rest of A (including the drift
column a = A[:, c]) and B. A plain ``nn.Module``, usable without Lightning.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deepksoc import checks
from deepksoc.errors import ConfigError
from deepksoc.models.lifted import LiftedModel
from deepksoc.options import Activation

# one module per name of :class:`deepksoc.options.Activation`
ACTIVATIONS = {"elu": nn.ELU, "tanh": nn.Tanh, "relu": nn.ReLU, "gelu": nn.GELU, "silu": nn.SiLU}


def activation_name(value) -> str:
    """The plain name of an activation (an :class:`Activation` or its name); ConfigError if unknown."""
    return checks.option(Activation, "model.activation", value).value


# The MLP's layers draw their initial weights, and the input normalisation is read, in this
# dtype (the model is cast to float64 after): fixed, so that a model depends on its seed and
# data alone, not on torch's default dtype in the process that builds it (the train command
# line sets float64, the library leaves float32; the models the README and docs report were
# made in float32).
INIT_DTYPE = torch.float32


def mlp(d_in: int, d_out: int, width: int, depth: int, activation: str) -> nn.Sequential:
    activation = activation_name(activation)
    if depth < 1 or width < 1:
        raise ConfigError(f"model.depth and model.width must be >= 1, got {depth}, {width}")
    layers: list[nn.Module] = []
    d = d_in
    for _ in range(depth):
        layers += [nn.Linear(d, width, dtype=INIT_DTYPE), ACTIVATIONS[activation]()]
        d = width
    layers.append(nn.Linear(d, d_out, dtype=INIT_DTYPE))
    return nn.Sequential(*layers)


class DeepKoopman(LiftedModel):
    """Ψ(η) = [η, φ_θ(η), 1 (optional)], Ψ⁺ ≈ AΨ + Bu.

    Args:
        state_dim, input_dim: n and m of the plant.
        latent_dim: number of learned observables φ_θ.
        width, depth, activation: the MLP.
        constant: append the constant feature.
        eta_mean, eta_std: input normalisation (length-d lists); identity when None.
        bilinear: learn N (m, N, N) beside A and B, Ψ⁺ = AΨ + Σ_j (b_j + N_jΨ) u_j (the constant
            coordinate neither moved nor moving: 1·u_j is b_j's); its frozen point, where the
            stationary read-out and the stabilisability loss freeze B(Ψ), is Ψ(η̄) of the data's
            mean η.

    The hyper-parameters have no defaults: ``conf/model/deep.yaml`` is their home.
    """

    kind = "deep"

    def __init__(self, state_dim: int, input_dim: int, *, latent_dim: int, width: int,
                 depth: int, activation: str, constant: bool,
                 eta_mean: list[float] | None = None, eta_std: list[float] | None = None,
                 bilinear: bool = False):
        super().__init__(state_dim, input_dim)
        if latent_dim < 0:
            raise ConfigError(f"model.latent_dim must be >= 0, got {latent_dim}")
        d = self.eta_dim
        self.latent_dim, self.width, self.depth = int(latent_dim), int(width), int(depth)
        self.activation, self.constant = activation_name(activation), bool(constant)
        self.phi = mlp(d, self.latent_dim, width, depth, activation) if latent_dim else None
        # in INIT_DTYPE, as the weights: the normalisation too must not depend on the default dtype
        mean = torch.zeros(d) if eta_mean is None else torch.as_tensor(eta_mean, dtype=INIT_DTYPE)
        std = torch.ones(d) if eta_std is None else torch.as_tensor(eta_std, dtype=INIT_DTYPE)
        if mean.shape != (d,) or std.shape != (d,) or not bool((std > 0).all()):
            raise ConfigError(f"eta_mean/eta_std must have length {d} and std > 0")
        self.register_buffer("eta_mean", mean.double())
        self.register_buffer("eta_std", std.double())
        nz = d + self.latent_dim  # non-constant coordinates
        self.A_z = nn.Parameter(torch.zeros(nz, nz, dtype=torch.float64))
        self.B_z = nn.Parameter(torch.zeros(nz, input_dim, dtype=torch.float64))
        self.drift = nn.Parameter(torch.zeros(nz, dtype=torch.float64)) if constant else None
        self.N_z = (nn.Parameter(torch.zeros(input_dim, nz, nz, dtype=torch.float64))
                    if bilinear else None)
        with torch.no_grad():
            self.A_z[d:, d:] = 0.5 * torch.eye(self.latent_dim, dtype=torch.float64)
        self.double()

    @property
    def A(self) -> Tensor:
        if not self.constant:
            return self.A_z
        nz = self.A_z.shape[0]
        top = torch.cat([self.A_z, self.drift[:, None]], 1)
        bottom = torch.zeros(1, nz + 1, dtype=self.A_z.dtype, device=self.A_z.device)
        bottom[0, nz] = 1.0
        return torch.cat([top, bottom], 0)

    @property
    def B(self) -> Tensor:
        if not self.constant:
            return self.B_z
        zero = torch.zeros(1, self.input_dim, dtype=self.B_z.dtype, device=self.B_z.device)
        return torch.cat([self.B_z, zero], 0)

    @property
    def N(self) -> Tensor | None:
        if self.N_z is None or not self.constant:
            return self.N_z
        return nn.functional.pad(self.N_z, (0, 1, 0, 1))  # the constant's row and column: 0

    @property
    def frozen_point(self) -> Tensor | None:
        return None if self.N_z is None else self.encode(self.eta_mean)

    @property
    def constant_index(self) -> int | None:
        return self.eta_dim + self.latent_dim if self.constant else None

    def features(self, eta: Tensor) -> Tensor:
        """φ_θ(η) on the normalised η: (..., latent_dim)."""
        if self.phi is None:
            return eta[..., :0]
        return self.phi((eta - self.eta_mean) / self.eta_std)

    def encode(self, eta: Tensor) -> Tensor:
        self.check_eta(eta)
        parts = [eta, self.features(eta)]
        if self.constant:
            parts.append(torch.ones_like(eta[..., :1]))
        return torch.cat(parts, -1)

    def hparams(self) -> dict:
        return {"state_dim": self.state_dim, "input_dim": self.input_dim,
                "latent_dim": self.latent_dim, "width": self.width, "depth": self.depth,
                "activation": self.activation, "constant": self.constant,
                "eta_mean": self.eta_mean.tolist(), "eta_std": self.eta_std.tolist(),
                "bilinear": self.N_z is not None}

    def init_from_dmd(self, dmd) -> None:
        """Copy the η-block of a DMD fit (Ψ = [η; 1]) into A, B and the drift."""
        d = self.eta_dim
        if dmd.eta_dim != d or dmd.observables:
            raise ConfigError("init_from_dmd needs a plain DMD model (Ψ = [η; 1]) of the same η")
        with torch.no_grad():
            self.A_z[:d, :d] = dmd.A[:d, :d]
            self.B_z[:d] = dmd.B[:d]
            if self.constant and dmd.constant:
                self.drift[:d] = dmd.A[:d, -1]
