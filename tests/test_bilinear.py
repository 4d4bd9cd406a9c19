"""Bilinear lifted models and the read-outs that schedule on the belief: exact recovery, the
batched Riccati solve against scipy, every read-out reducing to today's LQR input where it must,
CE re-linearised by hand, and the refusals."""

import numpy as np
import pytest
import scipy.linalg
import torch

from deepksoc import config, design, info_state, models, pipeline, policies, systems
from deepksoc.costs import Cost
from deepksoc.design import batched, readouts
from deepksoc.errors import ConfigError, UnstabilisableError
from deepksoc.filters import EKF
from deepksoc.models import BilinearDMDModel, fit_bilinear_dmd, fit_dmd
from deepksoc.policies import scheduled

SETTINGS = dict(observables=[], constant=True, ridge=0.0, scale=True)
COST = Cost(Q="identity", R="identity", uncertainty_weight=1.0, weighting="paper")
# the read-outs' and ce_sdre's settings from their one home, conf/design/default.yaml and
# conf/policy/ce_sdre.yaml
SDRE = {k: v for k, v in config.container(pipeline.compose("design", []).design.sdre).items()
        if not k.startswith("_")}
CE_SDRE = {k: v for k, v in config.container(pipeline.compose("evaluate", []).policy.ce_sdre).items()
           if not k.startswith("_")}


def _rolled(model, K=60, T=15, seed=0):
    """η trajectories of a lifted model Ψ = [η; 1] driven by random inputs (noise-free)."""
    g = torch.Generator().manual_seed(seed)
    d, m = model.eta_dim, model.input_dim
    eta = torch.zeros(K, T + 1, d, dtype=torch.float64)
    eta[:, 0] = torch.randn(K, d, generator=g, dtype=torch.float64)
    u = torch.randn(K, T, m, generator=g, dtype=torch.float64)
    psi = model.encode(eta[:, 0])
    for k in range(T):
        psi = model.step(psi, u[:, k])
        eta[:, k + 1] = psi[:, :d]
    return eta, u


def _bilinear(N_scale=1.0):
    """A known stable bilinear model on η of a scalar state (η = [x, L], Ψ = [η; 1])."""
    A = torch.tensor([[0.9, 0.1, 0.2], [0.0, 0.8, 0.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    B = torch.tensor([[0.5], [0.1], [0.0]], dtype=torch.float64)
    N = torch.zeros(1, 3, 3, dtype=torch.float64)
    N[0, 0, 1], N[0, 1, 0] = 0.7 * N_scale, -0.3 * N_scale
    return BilinearDMDModel(1, 1, observables=[], constant=True, A=A, B=B, N=N)


def test_bilinear_dmd_recovers_a_known_bilinear_system_exactly():
    true = _bilinear()
    fit = fit_bilinear_dmd(*_rolled(true), **SETTINGS)
    for name in ("A", "B", "N"):
        torch.testing.assert_close(getattr(fit, name), getattr(true, name), rtol=0, atol=1e-12)
    assert fit.bilinear and fit.frozen_point.shape == (3,)


def test_bilinear_dmd_equals_dmd_when_the_data_are_linear_in_u():
    eta, u = _rolled(_bilinear(N_scale=0.0))
    bil, lin = fit_bilinear_dmd(eta, u, **SETTINGS), fit_dmd(eta, u, **SETTINGS)
    torch.testing.assert_close(bil.A, lin.A, rtol=0, atol=1e-12)
    torch.testing.assert_close(bil.B, lin.B, rtol=0, atol=1e-12)
    assert float(bil.N.abs().max()) < 1e-12


def test_bilinear_dmd_names_the_regressors_the_data_do_not_excite():
    eta, u = _rolled(_bilinear())
    with pytest.raises(ConfigError, match=r"bilinear DMD: .*u\[0\]"):
        fit_bilinear_dmd(eta, torch.zeros_like(u), **SETTINGS)


def test_a_bilinear_model_file_round_trips(tmp_path):
    model = fit_bilinear_dmd(*_rolled(_bilinear()), **SETTINGS)
    models.save_model(model, tmp_path / "b.pt")
    back = models.load_model(tmp_path / "b.pt")
    assert back.kind == "bilinear_dmd"
    for name in ("A", "B", "N", "frozen_point"):
        torch.testing.assert_close(getattr(back, name), getattr(model, name), rtol=0, atol=0)


def test_the_batched_riccati_solution_is_scipys_and_has_no_residual():
    g = torch.Generator().manual_seed(3)
    A = 0.6 * torch.randn(32, 4, 4, generator=g, dtype=torch.float64)
    B = torch.randn(32, 4, 2, generator=g, dtype=torch.float64)
    Q, R = torch.eye(4, dtype=torch.float64), 0.5 * torch.eye(2, dtype=torch.float64)
    P, converged = batched.sda(A, B, Q, R)
    assert bool(converged.all())
    K = batched.gain(A, B, R, P)
    residual = A.mT @ P @ A - P - A.mT @ P @ B @ K + Q
    assert float(residual.abs().max()) < 1e-10 * float(P.abs().max())
    for i in range(4):
        ref = scipy.linalg.solve_discrete_are(A[i].numpy(), B[i].numpy(), Q.numpy(), R.numpy())
        np.testing.assert_allclose(P[i].numpy(), ref, rtol=1e-10, atol=1e-12)


def test_the_stability_bound_is_above_the_radius_and_decides_as_it_does():
    """radius_bound against the eigenvalues: never below ρ, below MAX_RADIUS exactly where ρ is
    (stable and unstable loops, a strongly non-normal one, a loop a hair inside the circle that
    no squaring certifies, a nilpotent one, a non-finite one), and at most 2^(-1/k) where a
    power certified it."""
    g = torch.Generator().manual_seed(9)
    n = 6
    base = torch.randn(40, n, n, generator=g, dtype=torch.float64)
    base = base / torch.linalg.eigvals(base).abs().amax(-1)[:, None, None]
    radii = torch.linspace(0.2, 1.3, 40, dtype=torch.float64)
    M = radii[:, None, None] * base
    jordan = 0.9 * torch.eye(n, dtype=torch.float64) + 50.0 * torch.diag(torch.ones(n - 1), 1)
    hair = (1.0 - 1e-7) * torch.eye(n, dtype=torch.float64)  # ρ^(2^10) ≈ 1: not certified
    nilpotent = torch.diag(torch.ones(n - 1, dtype=torch.float64), 1)
    M = torch.cat([M, torch.stack([jordan, hair, nilpotent, jordan.new_full((n, n), float("nan"))])])
    exact = batched.spectral_radius(M)
    bound = batched.radius_bound(M)
    finite = torch.isfinite(exact)
    assert bool(finite[:-1].all()) and bool(bound[-1].isnan())
    assert bool((bound[finite] >= exact[finite] - 1e-12).all())
    assert torch.equal(bound < batched.MAX_RADIUS, exact < batched.MAX_RADIUS)
    assert float(bound[-2]) == 0.0 and float(bound[-3]) == float(exact[-3])  # certified / exact
    certified = finite & (bound != exact)  # a bound, not the radius: a power certified it
    assert int(certified.sum()) >= 10 and 0.9 <= float(bound[-4]) < batched.MAX_RADIUS
    assert bool((bound[certified] <= 2.0 ** (-1.0 / 2 ** batched.CERTIFY_SQUARINGS)).all())


def test_newton_kleinman_from_a_nearby_start_is_the_doubling_solution_and_a_bad_start_falls_back():
    g = torch.Generator().manual_seed(4)
    n = batched.NEWTON_MAX_DIM  # the largest pair solve() warm-starts
    A = 1.2 / n ** 0.5 * torch.randn(16, n, n, generator=g, dtype=torch.float64)
    B = torch.randn(16, n, 2, generator=g, dtype=torch.float64)
    Q, R = torch.eye(n, dtype=torch.float64), torch.eye(2, dtype=torch.float64)
    P, _ = batched.sda(A, B, Q, R)
    moved = B * 1.02  # the next step's belief: a nearby pair
    reference, _ = batched.sda(A, moved, Q, R)
    warm, converged = batched.newton_kleinman(A, moved, Q, R, P)
    assert bool(converged.all())
    torch.testing.assert_close(warm, reference, rtol=1e-10, atol=1e-10)
    bad_start = P.clone()
    bad_start[0] = 0.0  # K = 0: A itself, unstable for this seed's first pair
    assert float(torch.linalg.eigvals(A[0]).abs().max()) > 1
    solved, ok = batched.solve(A, moved, Q, R, warm=bad_start, iterations=60, rtol=1e-12)
    assert bool(ok.all())
    torch.testing.assert_close(solved, reference, rtol=1e-10, atol=1e-10)


def test_sdre_at_a_frozen_point_is_the_lqr_of_the_frozen_pair():
    model = _bilinear()
    sdre = scheduled.SDRE(model, COST, K_frozen=torch.zeros(1, 3), discount=None, **SDRE)
    psi = torch.tensor([[0.3, 0.2, 1.0], [-1.0, 0.5, 1.0]], dtype=torch.float64)
    g = sdre.gains_at(psi)
    assert bool(g.ok.all())
    Q, R = COST.lifted(model)
    for i in range(2):
        ref = design.lqr(model.A, model.input_matrix(psi[i]), Q, R, constant_index=2)
        torch.testing.assert_close(g.K[i], ref.K, rtol=1e-9, atol=1e-10)


@pytest.fixture(scope="module")
def linear_model():
    """A linear DMD model (N = 0) and its LQR policy."""
    true = _bilinear(N_scale=0.0)
    model = fit_dmd(*_rolled(true), **SETTINGS)
    return model, policies.soc_lqr(model, COST)


def _beliefs(n_traj=5, seed=1):
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(n_traj, 1, generator=g, dtype=torch.float64)
    cov = (0.2 + torch.rand(n_traj, 1, 1, generator=g, dtype=torch.float64))
    return mean, cov


def test_every_readout_of_a_linear_model_gives_the_lqr_input(linear_model):
    model, lqr_policy = linear_model
    mean, cov = _beliefs()
    expected = lqr_policy(mean, cov)
    K = lqr_policy.K
    sdre = scheduled.SDRE(model, COST, K_frozen=K, discount=None, **SDRE)
    ilqr = scheduled.ILQR(model, COST, K_frozen=K, discount=None, horizon=8, iterations=2,
                          sdre=SDRE)
    fh = readouts.finite_horizon(model, COST, horizon=400, terminal_Q=None, discount=None)
    finite = policies.FiniteHorizon(model, fh.schedule, COST)
    for policy in (sdre, ilqr, finite):
        policy.reset()
        torch.testing.assert_close(policy(mean, cov), expected, rtol=1e-8, atol=1e-9,
                                   msg=lambda m, p=policy: f"{p.name}: {m}")


def test_finite_horizon_gains_converge_to_the_stationary_gain(linear_model):
    model, lqr_policy = linear_model
    gaps = [float((readouts.finite_horizon(model, COST, horizon=T, terminal_Q=None,
                                           discount=None).K - lqr_policy.K).abs().max())
            for T in (5, 20, 80)]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-8


def test_ilqr_with_the_discounted_lqr_terminal_reproduces_the_discounted_lqr_input(linear_model):
    model, _ = linear_model
    lqr_d = policies.soc_lqr(model, COST, discount=0.9)
    ilqr = scheduled.ILQR(model, COST, K_frozen=lqr_d.K, discount=0.9, horizon=5, iterations=1,
                          sdre=SDRE)
    mean, cov = _beliefs()
    torch.testing.assert_close(ilqr(mean, cov), lqr_d(mean, cov), rtol=1e-8, atol=1e-9)


def test_ce_sdre_on_the_integrator_is_the_scalar_gain_at_the_estimated_gain_by_hand():
    system = systems.build("unknown_gain")
    cost = Cost(Q=[[1.0, 0.0], [0.0, 0.0]], R=0.5, uncertainty_weight=0.0, weighting="paper")
    policy = scheduled.CESDRE(system, cost, **CE_SDRE)
    mean = torch.tensor([[1.0, 0.5], [-2.0, 2.0], [0.3, -1.0]], dtype=torch.float64)
    cov = torch.eye(2, dtype=torch.float64).expand(3, 2, 2)
    u = policy(mean, cov)
    for i, (x, b) in enumerate(mean.tolist()):
        p = scipy.linalg.solve_discrete_are(np.array([[1.0]]), np.array([[b]]), np.array([[1.0]]),
                                            np.array([[0.5]]))[0, 0]
        k = b * p / (0.5 + b * b * p)
        assert abs(float(u[i, 0]) - (-k * x)) < 1e-10
    assert int(policy.fallbacks().sum()) == 0


def test_an_unstabilisable_frozen_pair_falls_back_and_is_counted_or_refused():
    system = systems.build("unknown_gain")
    cost = Cost(Q=[[1.0, 0.0], [0.0, 0.0]], R=1.0, uncertainty_weight=0.0, weighting="paper")
    mean = torch.tensor([[1.0, 0.0], [1.0, 1.0]], dtype=torch.float64)  # b̂ = 0: no authority
    cov = torch.eye(2, dtype=torch.float64).expand(2, 2, 2)
    policy = scheduled.CESDRE(system, cost, **{**CE_SDRE, "fallback": "frozen"})
    u = policy(mean, cov)
    assert policy.fallbacks().tolist() == [1, 0]
    assert float(u[0, 0]) == pytest.approx(-float(policy.K_frozen[0, 0]))
    with pytest.raises(UnstabilisableError, match="trajectory 0 has no stabilising"):
        scheduled.CESDRE(system, cost, **{**CE_SDRE, "fallback": "error"})(mean, cov)


def test_a_finite_horizon_policy_refuses_a_run_longer_than_its_horizon(linear_model):
    model, _ = linear_model
    fh = readouts.finite_horizon(model, COST, horizon=2, terminal_Q=None, discount=None)
    policy = policies.FiniteHorizon(model, fh.schedule, COST)
    mean, cov = _beliefs()
    policy(mean, cov), policy(mean, cov)
    with pytest.raises(ConfigError, match="horizon of 2 steps"):
        policy(mean, cov)
    policy.reset()
    policy(mean, cov)


@pytest.mark.slow  # the design step four times, its CE check included
def test_the_design_step_writes_each_readout_and_load_returns_its_policy(tmp_path, artefacts):
    from deepksoc.pipeline import compose, steps

    path, _ = steps.fit(compose("fit", [f"data_path={artefacts.dataset}", "model=bilinear_dmd",
                                        f"out={tmp_path / 'b.pt'}"]))
    expected = {"lqr": policies.SOCLQR, "sdre": scheduled.SDRE, "ilqr": scheduled.ILQR,
                "finite_horizon": policies.FiniteHorizon}
    for readout, cls in expected.items():
        gain = tmp_path / f"b-{readout}.gain.pt"
        steps.design_gain(compose("design", [f"model_path={path}", f"out={gain}",
                                             f"design.readout={readout}", "design.check.horizon=5",
                                             "design.check.beliefs=4"]))
        policy = policies.load(gain)
        assert type(policy) is cls, readout
        n = policy.state_dim
        mean = torch.full((1, n), 0.2, dtype=torch.float64)
        cov = 0.3 * torch.eye(n, dtype=torch.float64)[None]
        assert policy(mean, cov).shape == (1, 1)


def test_the_mpc_refuses_a_bilinear_model_for_its_linear_terminal_cost(tmp_path, artefacts):
    from deepksoc.pipeline import compose, steps

    path, _ = steps.fit(compose("fit", [f"data_path={artefacts.dataset}", "model=bilinear_dmd",
                                        f"out={tmp_path / 'b.pt'}"]))
    cfg = compose("evaluate", [f"policy.mpc.model={path}", "policy.mpc.terminal=lifted"])
    with pytest.raises(ConfigError, match="a bilinear bilinear_dmd model"):
        policies.build(cfg.policy.mpc, system=systems.build("paper"), filter=EKF(), cost=COST,
                       name="mpc")


def test_a_bilinear_model_predicts_with_its_input_term():
    model = _bilinear()
    eta, u = _rolled(model, K=4, T=6)
    pred = model.predict(eta[:, 0], u)
    torch.testing.assert_close(pred, eta, rtol=0, atol=1e-12)
    assert info_state.eta_dim(1) == model.eta_dim


def _corrupted(tmp_path, artefacts):
    """The paper's DMD model with the input's effect on x̂ flipped in sign: its LQR gain pushes
    the state the wrong way on the real CE dynamics, and the model predicts it does well."""
    model = models.load_model(artefacts.dmd)
    B = model.B.clone()
    B[:3] = -B[:3]
    bad = models.DMDModel(3, 1, observables=[], constant=True, A=model.A.clone(), B=B)
    return models.save_model(bad, tmp_path / "corrupted.pt", model.meta)


@pytest.mark.slow  # two designs with their CE checks
def test_the_design_check_flags_a_corrupted_model_and_strict_refuses_it(tmp_path, artefacts):
    from deepksoc.design_check import DesignGapWarning
    from deepksoc.errors import DesignError
    from deepksoc.pipeline import compose, steps

    path = _corrupted(tmp_path, artefacts)
    with pytest.warns(DesignGapWarning, match="may exploit an error of the model"):
        _, result = steps.design_gain(compose("design", [f"model_path={path}"]))
    check = result.report["ce_check"]
    assert check["flagged"] and check["rollout"] > 2 * check["predicted"]
    assert models.load_gain(models.gain_path_for(path))["report"]["ce_check"]["flagged"]
    with pytest.raises(DesignError, match=r"refused \(design.strict=true\)"):
        steps.design_gain(compose("design", [f"model_path={path}", "design.strict=true",
                                             f"out={tmp_path / 'strict.gain.pt'}"]))


def test_the_design_check_passes_the_models_own_design_and_reaches_the_summary(tmp_path,
                                                                                artefacts):
    from deepksoc.pipeline import compose, steps

    blob = models.load_gain(models.gain_path_for(artefacts.dmd))
    check = blob["report"]["ce_check"]
    assert not check["flagged"] and abs(check["gap"]) <= check["max_gap"]
    ev, paths = steps.evaluate(compose("evaluate", [f"eval.model={artefacts.dmd}", "eval.n_seeds=2",
                                                    "eval.horizon=5", "compile=false",
                                                    "eval.progress=false"]), tmp_path)
    assert "soc_lqr" in ev.design_checks
    assert "## Design checks" in paths["summary"].read_text()


def test_the_deep_model_learns_its_bilinear_channel_under_the_training_losses():
    """latent_dim 0 (Ψ = [η; 1]) on the unknown gain's CE data, where x̂⁺ = x̂ + b̂u: the
    multi-step loss alone drives N's entry on (x̂, b̂) to 1, which no linear A, B can hold."""
    from conftest import ce_inputs

    from deepksoc import filters, simulate
    from deepksoc.models import DeepKoopman, losses

    system = systems.build("unknown_gain")
    mean0, cov0, u = ce_inputs(system, 32, 6)
    ce = simulate.rollout(system, mean0, cov0, u, filter=filters.EKF().certainty_equivalent())
    model = DeepKoopman(2, 1, latent_dim=0, width=4, depth=1, activation="elu", constant=True,
                        bilinear=True)
    weights = losses.step_weights(6, 1.0)
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    for _ in range(150):
        opt.zero_grad()
        loss = losses.rollout_losses(model, ce.eta, ce.u, weights)["prediction"]
        loss.backward()
        opt.step()
    assert abs(float(model.N[0, 0, 1]) - 1.0) < 0.05
    assert model.N.shape == (1, 6, 6) and float(model.N[0, -1].abs().max()) == 0.0
    stab = losses.stabilisability_loss(model)
    assert torch.isfinite(stab)


def test_an_online_readout_worse_than_the_gain_it_refines_is_flagged_without_a_gap():
    from deepksoc.design_check import DesignGapWarning, judged

    check = {"predicted": 100.0, "rollout": 90.0, "gap": -0.1, "horizon": 5, "beliefs": 2,
             "baseline": 20.0}
    with pytest.warns(DesignGapWarning, match="worse than the stationary gain it refines") as got:
        assert judged(check, max_gap=0.25, strict=False, what="x")["flagged"]
    assert got[0].filename == __file__  # the caller's line, not deepksoc's
    assert not judged({**check, "baseline": 80.0}, max_gap=0.25, strict=False, what="x")["flagged"]


def test_a_singular_doubling_step_is_not_converged_rather_than_a_crash():
    """I + GH singular at the first step (G = BR⁻¹Bᵀ = 1, H = Q = −1: a Q no design passes,
    the quickest way to a singular step): that element is reported not converged, the others
    solved."""
    from deepksoc.design import batched

    A = torch.tensor([[[0.5]], [[0.5]]], dtype=torch.float64)
    B = torch.ones(2, 1, 1, dtype=torch.float64)
    Q = torch.tensor([[[-1.0]], [[1.0]]], dtype=torch.float64)
    R = torch.eye(1, dtype=torch.float64)
    P, converged = batched.sda(A, B, Q, R, iterations=60, rtol=1e-12)
    assert converged.tolist() == [False, True]
    # the solved one is the scalar DARE's root: P = 1 + 0.25P − 0.25P²/(1 + P)
    p = float(P[1, 0, 0])
    assert p == pytest.approx(1 + 0.25 * p - 0.25 * p * p / (1 + p), rel=1e-10)


def test_the_lookaheads_finite_horizon_tail_is_the_designs_bellman_value(tmp_path, artefacts):
    """LiftedValue of a finite-horizon gain file: P_0 the terminal weight's, each P_{s+1} the
    Riccati step from P_s (residual), and the design's gain at step k the minimiser of
    uᵀRu + (AΨ + Bu)ᵀ P_{T−k−1} (AΨ + Bu) — its value indexed by steps to go, as the lookahead
    asks (an off-by-one fails both); a run longer than the design is refused."""
    from deepksoc.pipeline import compose, steps
    from deepksoc.policies.lookahead import LiftedValue

    path, _ = steps.fit(compose("fit", [f"data_path={artefacts.dataset}", "model=bilinear_dmd",
                                        f"out={tmp_path / 'b.pt'}"]))
    gain = tmp_path / "b-fh.gain.pt"
    steps.design_gain(compose("design", [f"model_path={path}", f"out={gain}",
                                         "design.readout=finite_horizon",
                                         "design.finite_horizon.horizon=6", "design.check.horizon=5",
                                         "design.check.beliefs=4"]))
    value, blob = LiftedValue(str(path), str(gain)), models.load_gain(gain, model_path=path)
    model, cost = value.model, Cost.from_record(blob["cost"])
    Qpsi, R = cost.lifted(model)
    Qf = cost.replace(Q=cost.terminal_Q if cost.terminal_Q is not None else cost.Q,
                      terminal_Q=None).lifted(model)[0]
    A, B = model.A.detach().double(), readouts.input_matrix_at(model)
    schedule, T = blob["schedule"].double(), 6
    torch.testing.assert_close(value.matrix(0), Qf)
    for s in range(T):
        P = value.matrix(s)
        step = Qpsi + A.T @ P @ A - A.T @ P @ B @ torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        torch.testing.assert_close(value.matrix(s + 1), step, rtol=1e-9, atol=1e-9 * float(step.abs().max()))
        k = T - 1 - s  # the step of the run whose next belief has s steps to go
        best = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        torch.testing.assert_close(best, schedule[k], rtol=1e-9, atol=1e-12)
    with pytest.raises(ConfigError, match="designed for a horizon of 6 steps"):
        value.matrix(T + 1)
