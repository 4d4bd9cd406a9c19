"""Closed-loop kernels kept on disk as AOTInductor packages: the same runs as torch.compile's
kernel (to rounding: another batch), loaded (not rebuilt) by a later user, named by everything that shapes the
kernel, rebuilt where damaged, never left half-written."""

import pytest
import torch
from conftest import assert_same_to_rounding, paper_cost, rounding_tolerance

from deepksoc import design, filters, policies, simulate, systems
from deepksoc.simulate import kernel_cache
from deepksoc.simulate.kernels import COMPILE_OPTIONS
from deepksoc.systems import LinearSystem


def _linear(a: float):
    return LinearSystem(A=[[a]], B=[[1.0]], C=[[1.0]], process_cov=[[0.01]], measurement_cov=[[0.01]])


def test_a_package_is_named_by_what_shapes_its_kernel(tmp_path):
    """Another constant of the plant, another filter or another kernel: another package; the
    same system built twice: the same one."""
    ekf, ukf = filters.EKF(), filters.build("ukf", _linear(0.5))
    name = kernel_cache.package_path(tmp_path, _linear(0.5), ekf, "measured", COMPILE_OPTIONS)
    assert name == kernel_cache.package_path(tmp_path, _linear(0.5), ekf, "measured", COMPILE_OPTIONS)
    others = {kernel_cache.package_path(tmp_path, _linear(0.6), ekf, "measured", COMPILE_OPTIONS),
              kernel_cache.package_path(tmp_path, _linear(0.5), ukf, "measured", COMPILE_OPTIONS),
              kernel_cache.package_path(tmp_path, _linear(0.5), ekf, "measured_policy",
                                        COMPILE_OPTIONS)}
    assert name not in others and len(others) == 3


class _Runner:
    def boxed_run(self, args):
        return [a + 1 for a in args]


def test_a_damaged_package_is_rebuilt_with_a_warning(tmp_path, monkeypatch):
    path = tmp_path / "k.pt2"
    path.write_bytes(b"not a package")
    built = []
    monkeypatch.setattr(kernel_cache.PackagedKernel, "_build",
                        lambda self, args: built.append(args) or _Runner())
    k = kernel_cache.PackagedKernel(lambda x: (x,), path, frozenset(), {})
    with pytest.warns(RuntimeWarning, match=r"k.pt2 could not be loaded .*rebuilding it"):
        out = k(torch.zeros(2))
    assert len(built) == 1 and torch.equal(out[0], torch.ones(2))


def test_a_build_that_dies_leaves_no_package_and_no_partial_file(tmp_path, monkeypatch):
    """Killed while compiling (here: the compiler raises after writing part of its output):
    nothing under the package's name, nothing left beside it; the next call builds afresh."""
    def dies(program, package_path, inductor_configs):
        with open(package_path, "wb") as f:
            f.write(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch.export, "export", lambda *a, **kw: None)
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", dies)
    k = kernel_cache.PackagedKernel(lambda x: (x,), tmp_path / "k.pt2", frozenset(), {})
    with pytest.raises(KeyboardInterrupt):
        k(torch.zeros(3))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow  # one package built (about a minute)
def test_a_packaged_closed_loop_runs_as_the_compiled_one_and_a_later_user_loads_it(tmp_path):
    """The two policies in one packaged batch (11 seeds each: no whole vector block), each its
    torch.compile run alone to rounding (bit for bit on CPUs whose vector blocks the padding
    fits): the package's arithmetic is the compiled kernel's, and a trajectory's numbers do not
    depend on its neighbours; the package loaded again runs bit for bit as before."""
    system = systems.build("paper")
    cost = paper_cost()
    K = design.ce_gain(system, cost).K
    pols = {"ce_lqr": policies.CELQR(K, cost), "full_information": policies.FullInformationLQR(K, cost)}
    noise = simulate.seed_noise(system, range(11), 20, truncation=None, x0="prior")
    packaged = simulate.closed_loops(system, pols, noise, compile=True, kernel_cache=tmp_path)
    for name, policy in pols.items():
        alone = simulate.closed_loop(system, policy, noise, compile=True)
        tol = rounding_tolerance(steps=alone.u.shape[1], width=alone.eta.shape[-1] + alone.x.shape[-1] + 1)
        for record in ("x", "eta", "mean_filt", "u", "y"):
            assert_same_to_rounding(getattr(packaged[name], record), getattr(alone, record), tol, record)
    (package,) = tmp_path.glob("measured_policy-paper-ekf-*.pt2")
    stamp = package.stat().st_mtime_ns
    # another system object: nothing of the first in memory; the package on disk serves it
    again = simulate.closed_loops(systems.build("paper"), pols, noise, compile=True,
                                  kernel_cache=tmp_path)
    assert package.stat().st_mtime_ns == stamp and list(tmp_path.iterdir()) == [package]
    assert torch.equal(again["ce_lqr"].eta, packaged["ce_lqr"].eta)
