"""The closed loop with the policy inside its fused step (an affine policy's ``readout``):
the same runs as the loop that calls the policy every step, on every system and both Gaussian
filters; divergence found the same way; a policy that is not affine keeps the old path."""

import dataclasses

import pytest
import torch
from conftest import assert_same_to_rounding, ce_inputs, fit_dmd, paper_cost, rounding_tolerance

from deepksoc import design, filters, policies, simulate, systems
from deepksoc.errors import ShapeError
from deepksoc.simulate import AffineGain
from deepksoc.systems import LinearSystem

SYSTEMS = ["paper", "linear", "light_dark", "unknown_gain"]
RECORDS = ("x", "eta", "mean_filt", "u", "y")


def _policies(system, filt):
    cost = paper_cost()
    K = design.ce_gain(system, cost).K
    mean0, cov0, u = ce_inputs(system, 20, 30)
    ce = simulate.rollout(system, mean0, cov0, u, filter=filt.certainty_equivalent())
    dmd = fit_dmd(ce.eta, u, ridge=1e-6)  # (a small batch does not excite every direction)
    return {"ce_lqr": policies.CELQR(K, cost), "full_information": policies.FullInformationLQR(K, cost),
            "soc_lqr": policies.soc_lqr(dmd, cost)}


def _both(system, policy, filt, compile, steps=30, **kw):
    noise = simulate.seed_noise(system, range(6), steps, truncation=None, x0="prior")
    return [simulate.closed_loop(system, policy, noise, filter=filt, compile=compile, fuse=fuse,
                                 **kw) for fuse in (True, False)]


def _same(fused, called, tol=None):
    """The same runs: divergence at the same steps, every record equal to ``tol`` (None: the
    rounding tolerance of a loop of the run's length over its gain's width; 0: bit for bit,
    for the same code run twice)."""
    assert fused.diverged.tolist() == called.diverged.tolist()
    if tol is None:
        tol = rounding_tolerance(steps=fused.u.shape[1], width=fused.eta.shape[-1] + fused.x.shape[-1] + 1)
    for name in RECORDS:
        assert_same_to_rounding(getattr(fused, name), getattr(called, name), tol, name)


@pytest.mark.parametrize("name", SYSTEMS)
@pytest.mark.parametrize("filter_name", ["ekf", "ukf"])
def test_the_fused_loop_runs_as_the_loop_that_calls_the_policy(name, filter_name):
    """Eager kernels, to rounding: u = −K[η; x; 1] is an elementwise chain in the fused step
    and a BLAS product in the called policy (the two agree bit for bit for CE-LQR on some CPUs,
    not on others), and the called SOC-LQR re-encodes η from (x, Σ) (L of L Lᵀ, rounded) where
    the fused one reads the filter's own η."""
    system = systems.build(name)
    filt = filters.build(filter_name, system)
    for label, policy in _policies(system, filt).items():
        assert policy.affine_gain() is not None, label
        fused, called = _both(system, policy, filt, compile=False)
        _same(fused, called)
        assert bool((fused.policy_seconds > 0).all())


@pytest.mark.slow  # two compilations per system and filter
@pytest.mark.parametrize("name,filter_name", [("paper", "ekf"), ("paper", "ukf"), ("light_dark", "ekf"),
                                              ("unknown_gain", "ukf")])
def test_the_fused_compiled_loop_runs_as_the_compiled_loop_that_calls_the_policy(name, filter_name):
    """Compiled, the fused step's u = −K[η; x; 1] is one fused multiply-add chain where the
    called policy's is a BLAS product: equal to rounding."""
    system = systems.build(name)
    filt = filters.build(filter_name, system)
    for policy in _policies(system, filt).values():
        _same(*_both(system, policy, filt, compile=True))


@pytest.mark.parametrize("name", ["paper", "light_dark", "unknown_gain"])
@pytest.mark.parametrize("filter_name", ["ekf", "ukf"])
@pytest.mark.parametrize("timing", ["predicted", "current"])
def test_the_kernels_innovation_is_the_filters_from_the_beliefs_it_read(name, filter_name,
                                                                          timing):
    """ŷ_k and S_k as the fused step forms them (what the metrics' NIS reads) are the filter's
    own innovation recomputed from the recorded beliefs (and under current timing after the
    prediction with u_k), to rounding."""
    system = systems.build(name)
    filt = dataclasses.replace(filters.build(filter_name, system), timing=timing)
    policy = _policies(system, filt)["ce_lqr"]
    noise = simulate.seed_noise(system, range(5), 20, truncation=None, x0="prior")
    for fuse in (True, False):
        run = simulate.closed_loop(system, policy, noise, filter=filt, compile=False, fuse=fuse)
        assert run.recorded_innovation is not None
        recomputed = dataclasses.replace(run, recorded_innovation=None).innovation
        for got, want, label in zip(run.innovation, recomputed, ("y_hat", "S"), strict=True):
            assert got.shape == want.shape
            assert_same_to_rounding(got, want, rounding_tolerance(steps=20, width=8), label)


@pytest.mark.parametrize("bound", [None, 1e6])
def test_divergence_is_found_as_in_the_loop_that_checks_every_step(bound):
    """x⁺ = 1.5x + u (finite for 400 steps: the bound counts it) and x⁺ = 10³⁰x (non-finite
    within a dozen steps), under a gain that does not stabilise them."""
    for A, steps in ((1.5, 200), (1e30, 30)):
        system = LinearSystem(A=[[A]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]],
                              measurement_cov=[[0.01]])
        policy = policies.CELQR(torch.tensor([[0.1]], dtype=torch.float64), paper_cost())
        fused, called = _both(system, policy, filters.EKF(), compile=False, steps=steps,
                              divergence_bound=bound)
        _same(fused, called)
        assert bool((fused.diverged >= 0).all()) == (A > 2 or bound is not None)


def test_a_policy_that_is_not_affine_keeps_the_loop_that_calls_it():
    system = systems.build("paper")
    mean0, cov0, u = ce_inputs(system, 20, 30)
    ce = simulate.rollout(system, mean0, cov0, u)
    with_elu = policies.soc_lqr(fit_dmd(ce.eta, u, observables=["elu"], ridge=1e-6), paper_cost())
    assert with_elu.affine_gain() is None
    fused, called = _both(system, with_elu, filters.EKF(), compile=False)
    _same(fused, called, tol=0.0)


def test_a_readout_of_the_wrong_size_is_refused():
    class Odd(simulate.Policy):
        def __call__(self, mean, cov, true_state=None):
            return mean[:, :1]

        def affine_gain(self):
            return AffineGain(torch.zeros(1, 5, dtype=torch.float64))

    system = systems.build("paper")
    noise = simulate.seed_noise(system, range(2), 3, truncation=None, x0="zero")
    with pytest.raises(ShapeError, match=r"readout: K has shape \(1, 5\), expected \(1, 13\)"):
        simulate.closed_loop(system, Odd(), noise)


@pytest.mark.parametrize("filter_name", ["ekf", "ukf"])
def test_policies_run_together_as_each_runs_alone(filter_name):
    """closed_loops batches the fused policies (each on its copy of the seeds, a batch size that
    fills no whole vector block); every record is that of the policy run alone, to rounding: the
    copies are padded to whole blocks of 8 doubles, which keeps a trajectory's offset (and its
    bits) on CPUs whose vector loops work in such blocks, and not on others. (Compiled:
    tests/test_kernel_cache.py, against the packaged kernel.)"""
    system = systems.build("light_dark")
    filt = filters.build(filter_name, system)
    named = _policies(system, filt)
    noise = simulate.seed_noise(system, range(13), 25, truncation=None, x0="prior")
    together = simulate.closed_loops(system, {**named, "twin": named["ce_lqr"]}, noise, filter=filt,
                                     compile=False)
    for label, policy in {**named, "twin": named["ce_lqr"]}.items():
        alone = simulate.closed_loop(system, policy, noise, filter=filt, compile=False)
        _same(together[label], alone)
    _same(together["twin"], together["ce_lqr"])


@pytest.mark.slow  # 1500 steps, to overflow
def test_a_fused_run_times_a_checking_policy_even_where_seeds_diverged():
    """The unknown gain with its gain's sign flipped on some seeds: the fixed SOC-LQR gain
    diverges there, and timing the policy on the beliefs the run ended with (NaN on those
    seeds) must not trip the policy's own input check."""
    system = systems.build("unknown_gain", initial_gain_var=4.0)
    filt = filters.build("ekf", system)
    policy = _policies(system, filt)["soc_lqr"]
    noise = simulate.seed_noise(system, range(40), 1500, truncation=None, x0="prior")
    run = simulate.closed_loop(system, policy, noise, filter=filt, compile=False, fuse=True)
    assert not bool(torch.isfinite(run.eta[:, -1]).all())  # overflowed on some seeds
    assert bool((run.policy_seconds > 0).all())
