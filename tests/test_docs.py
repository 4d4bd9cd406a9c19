"""Every Python block of the README and docs/ runs as written. The test applies small sizes by
an override of the configs the blocks compose (their text stays as the reader sees it), runs
each in a folder of its own, and gives the blocks that name a file of a run they assume one."""

import re
import shutil
from pathlib import Path

import pytest
import torch

from deepksoc import pipeline
from deepksoc.pipeline import problem

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [(page, i, m.group(1)) for page in PAGES
          for i, m in enumerate(re.finditer(r"```python\n(.*?)```", page.read_text(), re.S))]
# the sizes the test runs the blocks at: appended to what they compose
SMALL = {"simulate": ["data.n_traj=4", "data.horizon=300"],
         "evaluate": ["eval.n_seeds=4", "eval.horizon=40"]}


def test_the_pages_have_python_blocks():
    assert {p.name for p, _, _ in BLOCKS} >= {"README.md", "configuration.md", "adding-a-system.md"}


@pytest.mark.parametrize("page,index,code", BLOCKS, ids=[f"{p.name}:{i}" for p, i, _ in BLOCKS])
def test_a_python_block_runs_as_written(page, index, code, tmp_path, monkeypatch, artefacts):
    compose = pipeline.compose
    small = lambda name, overrides=(), **kw: compose(name, [*overrides, *SMALL.get(name, [])], **kw)  # noqa: E731
    monkeypatch.setattr(pipeline, "compose", small)
    monkeypatch.setattr(problem, "compose", small)  # the problem composes its steps' configs
    monkeypatch.chdir(tmp_path)
    # what a block assumes exists: a policy-search run, a belief to act on
    run = tmp_path / "outputs" / "search" / "RUN" / "checkpoints"
    run.mkdir(parents=True)
    shutil.copy(artefacts.searched, run / "best.ckpt")
    scope = {"mean": torch.zeros(2, 3, dtype=torch.float64),
             "cov": torch.eye(3, dtype=torch.float64).expand(2, 3, 3)}
    exec(compile(code, f"{page.name}[{index}]", "exec"), scope)  # noqa: S102 - the docs' own code
    if "class Pendulum" in code:  # a class for the reader's package: build and step it
        plant = scope["Pendulum"](name="pendulum", dt=0.1, process_var=0.01, measurement_var=0.05)
        x = plant.f(plant.initial_mean[None], torch.zeros(1, 1, dtype=torch.float64))
        assert x.shape == (1, 2) and plant.h(x, None).shape == (1, 1)
