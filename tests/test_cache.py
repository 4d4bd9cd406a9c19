"""The one cache (deepksoc.pipeline.cache): a result is reused only by a run that would compute
it again from the same settings, the same input files and the same code; change any one of
them and the result is computed anew."""

import json

import numpy as np
import pytest
from artefacts import DATA, EVAL

from deepksoc import data as datasets
from deepksoc import models
from deepksoc.errors import ConfigError
from deepksoc.pipeline import cache
from deepksoc.pipeline.problem import Problem, cached_evaluation, evaluation_key


@pytest.fixture(scope="module")
def problem():
    return Problem.of("paper", data="many")


def _stamp(path):
    return path.stat().st_mtime_ns


def test_a_key_is_of_the_settings_the_inputs_and_the_code(monkeypatch, tmp_path):
    (tmp_path / "a").write_text("1")
    base = cache.key("step", {"x": 1, "threads": 2}, inputs={"f": cache.digest(tmp_path / "a")})
    assert base == cache.key("step", {"x": 1, "threads": 9},  # how, not what: no part of it
                             inputs={"f": cache.digest(tmp_path / "a")})
    assert base != cache.key("step", {"x": 2}, inputs={"f": cache.digest(tmp_path / "a")})
    assert base != cache.key("other", {"x": 1}, inputs={"f": cache.digest(tmp_path / "a")})
    (tmp_path / "a").write_text("2")
    assert base != cache.key("step", {"x": 1}, inputs={"f": cache.digest(tmp_path / "a")})
    monkeypatch.setitem(cache.VERSIONS, "numerics", cache.NUMERICS + 1)
    (tmp_path / "a").write_text("1")
    assert base != cache.key("step", {"x": 1}, inputs={"f": cache.digest(tmp_path / "a")})


def test_each_kind_of_input_recomputes_a_step_and_nothing_else_does(problem, tmp_path, monkeypatch):
    path = problem.dataset(tmp_path / "d.npz", DATA)
    model = problem.fit(path, out=tmp_path / "m.pt")
    gain = problem.design(model)
    made = {p: _stamp(p) for p in (path, model, gain)}
    # the same settings, inputs and code: every file reused as it is
    assert problem.dataset(tmp_path / "d.npz", DATA) == path
    problem.design(problem.fit(path, out=tmp_path / "m.pt"))
    assert {p: _stamp(p) for p in made} == made
    # a setting: the dataset is drawn anew, and the model of the old data is refitted
    problem.dataset(tmp_path / "d.npz", {**DATA, "data.seed": 7})
    assert _stamp(path) != made[path]
    problem.fit(path, out=tmp_path / "m.pt")
    assert _stamp(model) != made[model]
    # an input file's content (the model, at the same path): the gain is designed anew
    stamped = _stamp(gain)
    problem.design(model)
    assert _stamp(gain) != stamped
    # the code: a change of deepksoc's numerics recomputes what it made before
    monkeypatch.setitem(cache.VERSIONS, "numerics", cache.NUMERICS + 1)
    before = {p: _stamp(p) for p in (path, model, gain)}
    problem.design(problem.fit(problem.dataset(tmp_path / "d.npz", {**DATA, "data.seed": 7}),
                               out=tmp_path / "m.pt"))
    assert all(_stamp(p) != t for p, t in before.items())
    assert cache.recorded(models.load_model(model).meta) is not None


def test_a_file_of_a_deepksoc_that_kept_no_key_is_recomputed(problem, tmp_path):
    path = problem.dataset(tmp_path / "d.npz", DATA)
    ds = datasets.load(path)
    meta = {k: v for k, v in ds.meta.items() if k not in (cache.KEY, "sha256")}
    datasets.save(path, ds.eta, ds.u, meta)  # as an older deepksoc wrote it: no key
    stamped = _stamp(path)
    problem.dataset(tmp_path / "d.npz", DATA)
    assert _stamp(path) != stamped and cache.KEY in datasets.load(path).meta


def test_a_saved_evaluation_is_reused_only_for_its_key(problem, tmp_path, artefacts):
    """The comparison scripts' and the benchmark's saved evaluations: another seed count, or
    another model file at the same path, is another evaluation (the old rule, a file at the
    path, returned the old results)."""
    pols = {"ce_lqr": problem.policy("ce_lqr")}
    runs = []

    def run(n):
        runs.append(n)
        return problem.evaluate(pols, n_seeds=n, horizon=EVAL["eval.horizon"])

    def key(n, files=()):
        return evaluation_key(problem, "ce_lqr", {}, n_seeds=n, horizon=EVAL["eval.horizon"],
                              files=files)

    where = tmp_path / "ev.json"
    first = cached_evaluation(where, key(2), lambda: run(2))
    again = cached_evaluation(where, key(2), lambda: run(2))
    assert runs == [2] and again.rows == json.loads(json.dumps(first.rows))
    more = cached_evaluation(where, key(3), lambda: run(3))
    assert runs == [2, 3] and len(more.column("ce_lqr", "realised_cost")) == 3
    model = tmp_path / "m.pt"
    model.write_bytes(artefacts.dmd.read_bytes())
    cached_evaluation(where, key(3, [model]), lambda: run(3))
    cached_evaluation(where, key(3, [model]), lambda: run(3))
    assert runs == [2, 3, 3]
    model.write_bytes(model.read_bytes() + b"\0")  # another file at the same path
    cached_evaluation(where, key(3, [model]), lambda: run(3))
    assert runs == [2, 3, 3, 3]
    assert np.isfinite(more.column("ce_lqr", "realised_cost")).all()


def test_a_folders_own_files_are_recorded_relative_to_it_and_found_where_it_was_moved(tmp_path):
    folder, elsewhere = tmp_path / "run", tmp_path / "data.npz"
    folder.mkdir()
    cache.mark(folder, "step", "k", {
        "best": folder / "checkpoints" / "best.ckpt", "data": elsewhere, "monitor": "val/x"})
    record = json.loads((folder / cache.MARKER).read_text())
    assert record["result"]["best"] == "checkpoints/best.ckpt" and record["inside"] == ["best"]
    folder.rename(tmp_path / "moved")
    found = cache.finished(tmp_path / "moved", "step", "k", replace=False)
    assert found == {"best": str(tmp_path / "moved" / "checkpoints" / "best.ckpt"),
                     "data": str(elsewhere), "monitor": "val/x"}  # outside it: as it was


@pytest.mark.parametrize("recorded", ["k", "old"])
def test_an_older_marker_of_the_result_is_rewritten_relative_under_its_key(tmp_path, recorded):
    """A marker of an older deepksoc (absolute paths, no "inside"), of this key or of a key
    the caller names as the same result's older one: read as finished and rewritten, so that
    the folder moves after it."""
    best = tmp_path / "checkpoints" / "best.ckpt"
    (tmp_path / cache.MARKER).write_text(json.dumps(
        {"step": "train", "key": recorded, "result": {"best": str(best), "epochs": 3}}))
    assert cache.finished(tmp_path, "train", "k", replace=False, older=["old"]) == {
        "best": str(best), "epochs": 3}
    record = json.loads((tmp_path / cache.MARKER).read_text())
    assert record == {"step": "train", "key": "k", "result": {"best": "checkpoints/best.ckpt",
                                                                "epochs": 3}, "inside": ["best"]}
    with pytest.raises(ConfigError, match="another configuration"):
        cache.finished(tmp_path, "train", "other", replace=False, older=["old"])
