"""Every option of every script (and of the comparison scripts' shared ones, scripts/_common.py) has help text
that says its default, so ``python scripts/<name>.py --help`` is the script's manual."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "scripts").glob("*.py"))


def _options(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            yield node.args[0].value, {k.arg: k.value for k in node.keywords}


def _says(default, text: str) -> bool:
    if isinstance(default, str):
        return default in text
    numbers = [float(n) for n in re.findall(r"-?\d+(?:\.\d*)?(?:e-?\d+)?", text)]
    return float(default) in numbers


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_every_option_has_help_with_its_default(path):
    for name, kw in _options(path):
        assert "help" in kw, f"{path.name} {name}: no help"
        text = kw["help"].value if isinstance(kw["help"], ast.Constant) else ast.unparse(kw["help"])
        default, action = kw.get("default"), kw.get("action")
        if isinstance(default, ast.Constant) and default.value not in (None, False):
            assert _says(default.value, text), \
                f"{path.name} {name}: default {default.value!r} not in {text!r}"
        elif default is not None and not isinstance(default, ast.Constant):
            assert "(" in text, f"{path.name} {name}: computed default not said in {text!r}"
        elif action is None and str(name).startswith("-"):
            assert "default" in text or "(" in text, f"{path.name} {name}: no default in {text!r}"
