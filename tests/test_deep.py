import functools

import pytest
import torch
from conftest import paper_cost

from deepksoc import design, models, policies, simulate
from deepksoc.errors import ConfigError, ModelFileError
from deepksoc.models import losses, prediction
from deepksoc.models.deep import DeepKoopman
from deepksoc.pipeline import compose, steps, training


def _cfg(*overrides):
    return compose("train", list(overrides))


def _sim_cfg(*overrides):
    return compose("simulate", list(overrides))


@functools.cache
def _architecture() -> dict:
    c = _cfg().model
    return {k: c[k] for k in ("latent_dim", "width", "depth", "activation", "constant")}


def _deep(state_dim, input_dim, **kw):
    """A DeepKoopman with conf/model/deep.yaml's architecture, ``kw`` overriding."""
    return DeepKoopman(state_dim, input_dim, **{**_architecture(), **kw})


def test_encoder_keeps_eta_first_and_constant_last():
    m = _deep(3, 1, latent_dim=5)
    eta = torch.randn(4, 9, dtype=torch.float64)
    psi = m.encode(eta)
    assert psi.shape == (4, 15) and m.constant_index == 14
    torch.testing.assert_close(psi[:, :9], eta)
    assert bool((psi[:, -1] == 1).all())
    A, B = m.A, m.B
    torch.testing.assert_close(A[14], torch.eye(15, dtype=torch.float64)[14])
    assert float(B[14].abs().sum()) == 0.0


def test_stabilisability_loss_zero_with_margin_positive_with_gradient_otherwise():
    m = _deep(1, 1, latent_dim=0, constant=False)  # η = [x, l]: 2 coordinates
    with torch.no_grad():
        m.A_z.copy_(torch.diag(torch.tensor([1.5, 0.5], dtype=torch.float64)))
        m.B_z.copy_(torch.tensor([[1.0], [0.0]], dtype=torch.float64))
    assert float(losses.stabilisability_loss(m, margin=0.05)) == 0.0  # stabilisable, with margin
    with torch.no_grad():
        m.A_z.copy_(torch.diag(torch.tensor([0.5, 1.5], dtype=torch.float64)))  # 1.5 unreachable
    loss = losses.stabilisability_loss(m, margin=0.05)
    loss.backward()
    assert float(loss) > 0.0
    assert float(m.A_z.grad.abs().sum()) > 0.0


def test_the_loss_tests_stabilisability_and_the_design_also_detectability():
    """The loss's K comes from Q = I, R = I, not the design's 𝒬 (which weights η only): it asks
    whether *some* gain stabilises (A_z, B_z); whether the design's cost sees every unstable
    mode is the design's own check. A mode at 1.5 that the input reaches but the cost cannot
    see: zero loss, refused design. A mode at 1.5 the input cannot reach: both refuse."""
    from deepksoc.errors import UndetectableError, UnstabilisableError

    m = _deep(1, 1, latent_dim=1, constant=False)  # Ψ = [η (2), φ (1)]: 𝒬 is 0 on φ
    with torch.no_grad():
        m.A_z.copy_(torch.diag(torch.tensor([0.5, 0.5, 1.5], dtype=torch.float64)))
        m.B_z.copy_(torch.tensor([[1.0], [1.0], [1.0]], dtype=torch.float64))
    cost = paper_cost()
    assert float(losses.stabilisability_loss(m, margin=0.01)) == 0.0
    with pytest.raises(UndetectableError):
        design.lifted_gain(m, cost, discount=None)
    with torch.no_grad():
        m.B_z[2] = 0.0
    assert float(losses.stabilisability_loss(m, margin=0.01)) > 0.0
    with pytest.raises(UnstabilisableError):
        design.lifted_gain(m, cost, discount=None)


def test_riccati_iterations_converge_to_the_dare_gain():
    A = torch.tensor([[1.2, 0.3], [0.0, 0.8]], dtype=torch.float64)
    B = torch.tensor([[0.0], [1.0]], dtype=torch.float64)
    K = losses.riccati_gain(A, B, iters=200)
    ref = design.lqr(A, B, torch.eye(2), torch.eye(1)).K
    torch.testing.assert_close(K, ref, rtol=1e-8, atol=1e-10)


def test_prediction_loss_is_zero_for_an_exact_model():
    # a linear η-dynamics fitted exactly by the η-block: zero multi-step error
    m = _deep(1, 1, latent_dim=0, constant=False)
    A = torch.tensor([[0.9, 0.1], [0.0, 0.7]], dtype=torch.float64)
    Bm = torch.tensor([[1.0], [0.0]], dtype=torch.float64)
    with torch.no_grad():
        m.A_z.copy_(A)
        m.B_z.copy_(Bm)
    eta = torch.empty(3, 6, 2, dtype=torch.float64)
    eta[:, 0] = torch.randn(3, 2, dtype=torch.float64)
    u = torch.randn(3, 5, 1, dtype=torch.float64)
    for k in range(5):
        eta[:, k + 1] = eta[:, k] @ A.T + u[:, k] @ Bm.T
    out = losses.rollout_losses(m, eta, u, losses.step_weights(5, 0.9))
    assert float(out["prediction"]) < 1e-20


def test_trajectory_batches_give_the_losses_of_their_windows():
    """datamodule.batch_by=trajectory: the losses of whole trajectories, each state encoded
    once, equal those of the same windows batched one by one (and their gradients do)."""
    g = torch.Generator().manual_seed(5)
    m = _deep(3, 1, latent_dim=4).double()
    d, H, T, stride = m.eta_dim, 4, 11, 2
    eta = torch.randn(3, T + 1, d, generator=g, dtype=torch.float64)
    u = torch.randn(3, T, 1, generator=g, dtype=torch.float64)
    starts = torch.arange(0, T - H + 1, stride)
    weights = losses.step_weights(H, 0.9)
    steps_ = starts[:, None] + torch.arange(H + 1)
    windows = (eta[:, steps_].reshape(-1, H + 1, d), u[:, steps_[:, :-1]].reshape(-1, H, 1))
    by_window = losses.rollout_losses(m, *windows, weights)
    by_trajectory = losses.trajectory_losses(m, eta, u, starts, weights)
    for k in ("prediction", "latent", "per_step"):
        torch.testing.assert_close(by_trajectory[k], by_window[k], rtol=1e-12, atol=1e-14)
    grads = [torch.autograd.grad(out["prediction"] + out["latent"], list(m.parameters()))
             for out in (by_window, by_trajectory)]
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)


def test_a_bilinear_rollout_is_its_models_own_steps_with_their_gradients():
    """The training's rollout of a bilinear deep model (A, B, N assembled once, Σ_j u_j N_j Ψ
    one product) is :meth:`step` applied H times, to rounding, and so are its gradients: two
    inputs, a constant coordinate, every block of A, B and N random."""
    g = torch.Generator().manual_seed(11)
    m = DeepKoopman(2, 2, latent_dim=3, width=8, depth=1, activation="tanh", constant=True,
                    bilinear=True)
    with torch.no_grad():
        for p in (m.A_z, m.B_z, m.drift, m.N_z):
            p.copy_(0.3 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    eta0 = torch.randn(7, m.eta_dim, generator=g, dtype=torch.float64)
    u = torch.randn(7, 6, 2, generator=g, dtype=torch.float64)

    def stepped():
        psi, out = m.encode(eta0), []
        for k in range(u.shape[1]):
            psi = m.step(psi, u[:, k])
            out.append(psi)
        return torch.stack(out, 1)

    rolled, reference = prediction.rolled_latent(m, eta0, u), stepped()
    assert rolled.shape == (7, 6, m.lifted_dim) and float(rolled[..., -1].sub(1).abs().max()) == 0
    torch.testing.assert_close(rolled, reference, rtol=1e-13, atol=1e-14)
    weights = torch.randn(rolled.shape, generator=g, dtype=torch.float64)
    grads = [torch.autograd.grad((weights * r).sum(), list(m.parameters()))
             for r in (prediction.rolled_latent(m, eta0, u), stepped())]
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-13)


def test_bad_model_settings_are_refused():
    with pytest.raises(ConfigError, match="activation"):
        _deep(3, 1, activation="swish")
    with pytest.raises(ConfigError, match="depth"):
        _deep(3, 1, depth=0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    data = tmp_path_factory.mktemp("data")
    path = data / "d.npz"
    steps.simulate(_sim_cfg("data=many", "data.n_traj=40", "data.horizon=30", f"out={path}"))
    cfg = _cfg("model.horizon=5", "model.latent_dim=4", "model.width=16", "trainer.max_epochs=3",
               "trainer.enable_progress_bar=false", "datamodule.batch_size=64", f"train.data_path={path}")
    return training.train(cfg, run), cfg


@pytest.mark.slow  # the module's training run: 3 epochs
def test_short_training_lowers_the_validation_loss(trained):
    out, _ = trained
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out["tb_dir"]), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    vals = [e.value for e in acc.Scalars("val/multistep")]
    assert len(vals) >= 3 and vals[-1] < vals[0]


@pytest.mark.slow
def test_tensorboard_has_every_tag(trained):
    out, _ = trained
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out["tb_dir"]), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    tags = acc.Tags()
    for t in ("train/prediction", "train/latent", "train/stabilisability", "val/prediction",
              "val/latent", "val/stabilisability", "val/multistep"):
        assert t in tags["scalars"], t
    assert any(t.startswith("lr-") for t in tags["scalars"])
    assert "eigenvalues/A" in tags["images"] and "validation/rollout" in tags["images"]
    assert "hp/val_multistep" in tags["scalars"] and "hp/spectral_radius" in tags["scalars"]
    assert (out["tb_dir"] / "hparams.yaml").is_file()
    # one event file per run; the final metrics, not Lightning's placeholder, at the last step
    assert len(list(out["tb_dir"].glob("events.out.tfevents.*"))) == 1
    assert "hp_metric" not in tags["scalars"]
    (final,) = acc.Scalars("hp/val_multistep")
    assert final.value == pytest.approx(out["metrics"]["val_multistep"])
    assert final.step >= max(e.step for e in acc.Scalars("train/total"))  # after training, not 0
    steps = [e.step for e in acc.Scalars("val/multistep")]
    assert steps == sorted(steps)
    # the eigenvalue image's scalar: one per epoch, the last that of the last checkpoint's A
    radii = acc.Scalars("val/spectral_radius_A")
    assert len(radii) == 3
    # the learned part's: the constant's eigenvalue 1 left out (it would read 1 at every epoch)
    model = models.load_model(out["last"])
    learned = [i for i in range(model.A.shape[0]) if i != model.constant_index]
    A = model.A[learned][:, learned]
    assert radii[-1].value == pytest.approx(float(torch.linalg.eigvals(A).abs().max()), rel=1e-6)
    assert radii[-1].value < 1.0 and len({r.value for r in radii}) > 1  # it moves as A learns


@pytest.mark.slow
def test_checkpoint_round_trip_identical_predictions_and_gains(trained, paper):
    out, cfg = trained
    from deepksoc.models.lightning_module import KoopmanModule

    module = KoopmanModule.load_from_checkpoint(out["best"], map_location="cpu", weights_only=True)
    again = models.load_model(out["best"])
    eta = torch.randn(5, 9, dtype=torch.float64).abs()
    u = torch.randn(5, 4, 1, dtype=torch.float64)
    torch.testing.assert_close(module.model.predict(eta, u), again.predict(eta, u), rtol=0, atol=0)
    K1 = design.lifted_gain(module.model, paper_cost(), discount=None).K
    K2 = design.lifted_gain(again, paper_cost(), discount=None).K
    torch.testing.assert_close(K1, K2, rtol=0, atol=0)
    policy = policies.load(out["best"])
    torch.testing.assert_close(policy.K, models.load_gain(out["gain"])["K"])
    noise = simulate.sample_noise(paper, 3, 20, torch.Generator().manual_seed(0))
    run = simulate.closed_loop(paper, policy, noise)
    assert run.diverged.tolist() == [-1, -1, -1]


@pytest.mark.slow
def test_a_resume_that_changes_max_epochs_is_refused_saying_what_to_do(trained, tmp_path):
    """Restored, the cosine schedule keeps its T_max: the added epochs would train at learning
    rate 0 (a resume with the run's own max_epochs: tests/test_interruptions.py)."""
    out, cfg = trained
    cfg2 = cfg.copy()
    cfg2.trainer.max_epochs = 4
    cfg2.train.resume = str(out["last"])
    with pytest.raises(ConfigError, match=r"trainer.max_epochs=3.*asks for 4.*Resume with "
                                          r"trainer.max_epochs=3.*another folder"):
        training.train(cfg2, tmp_path)
    assert not any(tmp_path.iterdir())


def test_foreign_checkpoint_is_refused(tmp_path):
    torch.save({"state_dict": {}, "hyper_parameters": {"lr": 1}}, tmp_path / "x.ckpt")
    with pytest.raises(ModelFileError, match="another model class"):
        models.load_model(tmp_path / "x.ckpt")


def test_train_refuses_the_dmd_model_group():
    with pytest.raises(Exception, match=r"(?s)model/dmd.*not in 'DeepSchema'"):
        _cfg("model=dmd")
