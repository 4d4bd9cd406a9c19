"""The package stands alone: no library module imports its command line, and a wheel installed
elsewhere runs a step with the configs it ships."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "deepksoc"


def _imports_cli(node) -> bool:
    if isinstance(node, ast.ImportFrom):
        names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
    elif isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        return False
    return any(n == "deepksoc.cli" or n.startswith("deepksoc.cli.") for n in names)


def _is_main_guard(node) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def test_no_library_module_imports_the_command_line():
    """Outside deepksoc/cli, the command line is imported only by the `python -m deepksoc.<step>`
    entries, under their __main__ guard, and those hold nothing else (so running one never
    executes a library module twice)."""
    offenders, entries = [], []
    for path in sorted(PACKAGE.rglob("*.py")):
        if "cli" in path.relative_to(PACKAGE).parts:
            continue
        tree = ast.parse(path.read_text())
        guarded = [n for n in tree.body if _is_main_guard(n)]
        inside = {id(n) for g in guarded for n in ast.walk(g)}
        if any(_imports_cli(n) and id(n) not in inside for n in ast.walk(tree)):
            offenders.append(str(path.relative_to(ROOT)))
        if guarded:
            entries.append(path.relative_to(PACKAGE).as_posix())
            others = [n for n in tree.body if n not in guarded
                      and not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
            assert not others, f"{path}: an entry module holds more than its __main__ guard"
    assert not offenders, offenders
    assert sorted(entries) == ["benchmark/__main__.py", "demo.py", "design/__main__.py",
                               "evaluate.py", "fit.py", "search/__main__.py",
                               "simulate/__main__.py", "train.py"]


def test_console_scripts_name_the_command_line_functions():
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    for name, target in scripts.items():
        module, func = target.split(":")
        assert name == f"deepksoc-{module.rsplit('.', 1)[1]}" and func == "main"
        __import__(module)
        assert callable(getattr(sys.modules[module], func))


@pytest.mark.slow
def test_the_wheel_installed_elsewhere_runs_a_step(tmp_path):
    wheels, site, elsewhere = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(ROOT)],
                   check=True, capture_output=True, timeout=300)
    wheel = next(wheels.glob("deepksoc-*.whl"))
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True,
                   capture_output=True, timeout=300)
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("DEEPKSOC_CONFIG_DIR", None)
    done = subprocess.run(
        [sys.executable, "-c", "import deepksoc, sys; print(deepksoc.__file__)"],
        cwd=elsewhere, env=env, capture_output=True, text=True, timeout=120)
    assert done.stdout.strip().startswith(str(site)), done.stdout + done.stderr
    done = subprocess.run(
        [sys.executable, "-m", "deepksoc.simulate", "data.n_traj=10", "data.horizon=5",
         "out=d.npz", "hydra.run.dir=run"], cwd=elsewhere, env=env, capture_output=True,
        text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (elsewhere / "d.npz").is_file() and "trajectories N=10" in done.stdout
    # a folder of one's own with only system/<mine>.yaml: added to the packaged configs
    mine = elsewhere / "my_configs" / "system"
    mine.mkdir(parents=True)
    (mine / "mylinear.yaml").write_text((ROOT / "conf" / "system" / "linear.yaml").read_text()
                                        .replace("name: linear", "name: mylinear"))
    done = subprocess.run(
        [sys.executable, "-m", "deepksoc.simulate", "system=mylinear", "data.n_traj=4",
         "data.horizon=5", "out=mine.npz", "hydra.run.dir=run2"], cwd=elsewhere,
        env={**env, "DEEPKSOC_CONFIG_DIR": str(elsewhere / "my_configs")}, capture_output=True,
        text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (elsewhere / "mine.npz").is_file()
    # the C kernels ship as source and build from the installed package (a cache of its own)
    done = subprocess.run(
        [sys.executable, "-c", "from deepksoc import philox; assert philox.kernel() is not None; "
         "print(philox.normals([7], 1, 2, (2,)).shape)"], cwd=elsewhere,
        env={**env, "DEEPKSOC_NATIVE_CACHE": str(elsewhere / "native")}, capture_output=True,
        text=True, timeout=120)
    assert done.returncode == 0 and "torch.Size([2, 2, 1])" in done.stdout, done.stderr[-3000:]
    assert len(list((elsewhere / "native").glob("philox-*.so"))) == 1
