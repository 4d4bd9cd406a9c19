"""Every setting has one home. In the YAML tree: a key written with the same value in two files
is a setting restated (one should inherit it, interpolate it or leave it to the other), unless
the key is one each component sets for itself (:data:`OWN`, with the reason). In the library: a
step's config is composed from override strings in one place only, the problem
(deepksoc/pipeline/problem.py), and the command lines."""

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest
import yaml

from deepksoc import overrides, schemas
from deepksoc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "deepksoc" / "conf"

# keys whose equal values in several files are several components' own settings that happen
# to agree, not one setting written twice
OWN = {
    # a problem's file (conf/benchmark/*) chooses its options and controllers
    **dict.fromkeys(("system", "eval", "cost", "data", "timing", "floor", "ce_lqr", "ce_sdre",
                     "cautious", "dual_ah", "dp", "mpc", "full_information", "filters",
                     "adp", "adp_grid", "adp_standardised", "belief_ilqg", "dual_mpc"),
                    "a problem's (or the demo's) choice of a group option"),
    # every entry point's own run settings
    **dict.fromkeys(("threads", "overwrite", "allow_system_mismatch", "out", "out_dir",
                     "compile", "resume"), "an entry point's own run setting"),
    # a plant's, a data recipe's, an evaluation's, a cost's own parameters
    **dict.fromkeys(("initial_mean", "initial_var", "initial_x_var", "process_var",
                     "measurement_var", "pole", "kink", "slope_high", "slope_low", "gain_drift_var"),
                    "a plant's parameter"),
    **dict.fromkeys(("seed", "mean", "std", "low", "high", "n_traj", "horizon", "n_seeds", "x0",
                     "truncation"), "a recipe's or an evaluation's size, seed or signal"),
    **dict.fromkeys(("Q", "R", "uncertainty_weight", "terminal_Q"), "a cost's weight"),
    # models, trainers, callbacks, searched policies: each class's own hyper-parameters
    **dict.fromkeys(("constant", "width", "depth", "lr", "devices", "strategy", "dirpath",
                     "filename", "mode", "save_last", "model", "monitor"),
                    "a component's own hyper-parameter"),
    # choices of a controller that two controllers make alike (each documents its own)
    **dict.fromkeys(("fallback", "discount", "quadrature", "terminal", "nodes", "inputs",
                     "inner_inputs", "input_max", "input_units", "refine", "rounds"),
                    "a controller's own choice"),
}
STRUCTURE = ("_target_", "_partial_", "name", "description")


def _leaves(node, path=()):
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("defaults", "hydra"):
                continue
            yield from _leaves(value, (*path, str(key)))
    else:
        yield path, node


def _restated(conf: Path) -> set[str]:
    """Every (key, value) written in more than one YAML file under ``conf`` (keys of :data:`OWN`
    and :data:`STRUCTURE` aside, interpolations read from their home)."""
    written = defaultdict(set)
    for path in sorted(conf.rglob("*.yaml")):
        for keys, value in _leaves(yaml.safe_load(path.read_text()) or {}):
            if not keys or keys[-1] in STRUCTURE:
                continue
            if isinstance(value, str) and value.startswith("${"):
                continue
            written[keys[-1], repr(value)].add(str(path.relative_to(conf)))
    return {f"{key}: {value} in {sorted(files)}" for (key, value), files in written.items()
            if len(files) > 1 and key not in OWN}


def test_no_value_is_written_twice_in_the_yaml_tree():
    twice = _restated(CONF)
    assert not twice, "settings with more than one home:\n" + "\n".join(sorted(twice))


def test_the_check_finds_a_value_written_twice(tmp_path):
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "default.yaml").write_text("particles: 2000\nseed: 0\n")
    (tmp_path / "pf.yaml").write_text("particles: 2000\nseed: 0\n")
    assert _restated(tmp_path) == {"particles: 2000 in ['eval/default.yaml', 'pf.yaml']"}


def test_only_the_problem_composes_a_steps_config_in_the_library():
    allowed = {"deepksoc/pipeline/problem.py", "deepksoc/pipeline/__init__.py"}
    found = []
    for path in sorted((ROOT / "deepksoc").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in allowed or rel.startswith("deepksoc/cli/"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            called = getattr(node, "func", None)
            if isinstance(node, ast.Call) and "compose" in (getattr(called, "id", None),
                                                            getattr(called, "attr", None)):
                found.append(f"{rel}:{node.lineno}")
    assert not found, f"configs composed from override strings outside the problem: {found}"


def _typed_leaves(schema, prefix=()):
    """(dotted key, type) of every int, float and bool setting of a schema, nested nodes too."""
    import dataclasses
    import typing

    from deepksoc.overrides import _concrete

    for field in dataclasses.fields(schema):
        hint = _concrete(typing.get_type_hints(schema)[field.name])
        key = (*prefix, field.name)
        if dataclasses.is_dataclass(hint):
            yield from _typed_leaves(hint, key)
        elif hint in (int, float, bool):
            yield ".".join(key), hint


@pytest.mark.parametrize("entry", sorted(n.removesuffix("_schema") for n in schemas.SCHEMAS))
def test_every_typed_setting_refuses_a_value_of_another_type_by_name(entry):
    """Every integer, number and switch of every entry point's schema, given a word (and a
    switch given a number): one ConfigError naming the key and what it takes, before Hydra
    composes (not Hydra's grammar block)."""
    leaves = list(_typed_leaves(schemas.SCHEMAS[f"{entry}_schema"]))
    assert leaves
    for key, hint in leaves:
        for wrong in ("many", *(["2.5"] if hint is int else []), *(["7"] if hint is bool else [])):
            with pytest.raises(ConfigError, match=rf"^{re.escape(key)}={wrong}: {re.escape(key)} "
                                                  rf"takes (an integer|a number|true or false), "
                                                  rf"got "):
                overrides.check(entry, [f"{key}={wrong}"])


# what each rule of schemas.RANGES accepts of the walk's values
ACCEPTS = {schemas.COUNT: set(), schemas.COUNT0: {0}, schemas.POSITIVE: set(),
           schemas.NONNEGATIVE: {0}, schemas.FRACTION: set(), schemas.DISCOUNT: set()}


@pytest.mark.parametrize("entry", sorted(n.removesuffix("_schema") for n in schemas.SCHEMAS))
def test_every_number_has_a_range_and_refuses_negative_zero_and_nan_outside_it_by_name(entry):
    """Every integer and real setting of every entry point's schema has its rule in
    schemas.RANGES; set to −1, 0 and (a real) NaN in the composed config, it is refused by
    name exactly where the rule says the value means nothing (0 is a count of workers, a seed,
    epochs that skip a step, a zero weight); null's meaning is the YAML comment's."""
    import math

    from omegaconf import OmegaConf

    from deepksoc.pipeline import compose

    cfg = compose(entry)
    for key, hint in _typed_leaves(schemas.SCHEMAS[f"{entry}_schema"]):
        if hint is bool:
            continue
        assert key in schemas.RANGES, f"{key}: no range in deepksoc.schemas.RANGES"
        rule = schemas.RANGES[key]
        for value in (-1, 0, *([math.nan] if hint is float else [])):
            changed = OmegaConf.to_container(cfg, resolve=False)
            parent, _, leaf = key.rpartition(".")
            node = changed
            for part in parent.split(".") if parent else []:
                node = node[part]
            node[leaf] = value
            if value in ACCEPTS[rule]:
                schemas.check_ranges(OmegaConf.create(changed))
                continue
            # a setting read by another through an interpolation (datamodule.horizon is
            # ${model.horizon}) may be named by that one: the same value, out of range
            readers = [".".join(path) for path, raw in _leaves(OmegaConf.to_container(
                cfg, resolve=False)) if raw == "${" + key + "}"]
            names = "|".join(re.escape(k) for k in [key, *readers])
            with pytest.raises(ConfigError, match=rf"^({names}) must "):
                schemas.check_ranges(OmegaConf.create(changed))


def test_a_number_out_of_range_is_refused_at_composition_and_on_the_command_line(tmp_path):
    from artefacts import run_cli

    from deepksoc.pipeline import compose

    with pytest.raises(ConfigError, match=r"datamodule.batch_size must be a positive integer"):
        compose("train", ["datamodule.batch_size=-1"])
    code, _, err = run_cli("train", "model.w_stab=-0.5", run_dir=tmp_path / "run")
    assert code == 2 and "model.w_stab must be a finite number >= 0, got -0.5" in err
