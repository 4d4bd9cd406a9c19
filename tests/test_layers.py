"""The package's imports run one way, in the order of the data flow (README "Layout"), and form
no cycle: read from the source (ast), function-level imports included, so that an import
written inside a function to dodge a cycle is caught as the cycle it is."""

import ast
import fnmatch
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "deepksoc"

# The layers, lowest first: a module may import its own layer and the layers below it.
LAYERS = [
    ("foundation", ["deepksoc", "deepksoc.errors", "deepksoc.options", "deepksoc._faults",
                    "deepksoc._atomic", "deepksoc._lock", "deepksoc._workers", "deepksoc._linalg",
                    "deepksoc.checks",
                    "deepksoc.threads", "deepksoc.compiling", "deepksoc.streams",
                    "deepksoc._native", "deepksoc.native", "deepksoc.philox",
                    "deepksoc.library_noise",
                    "deepksoc.config", "deepksoc.schemas", "deepksoc.overrides"]),
    ("systems", ["deepksoc.systems", "deepksoc.systems.*"]),
    ("belief and cost", ["deepksoc.info_state", "deepksoc.costs"]),
    ("filters", ["deepksoc.ekf", "deepksoc.ukf", "deepksoc.pf", "deepksoc.filters"]),
    ("rollouts", ["deepksoc.simulate", "deepksoc.simulate.*"]),
    ("data", ["deepksoc.data", "deepksoc.data.*"]),
    ("models", ["deepksoc.models", "deepksoc.models.*"]),
    ("design", ["deepksoc.design", "deepksoc.design.*"]),
    ("policies", ["deepksoc.policies", "deepksoc.policies.*", "deepksoc.design_check"]),
    ("search", ["deepksoc.search", "deepksoc.search.*"]),
    ("evaluation", ["deepksoc.evaluation", "deepksoc.evaluation.*"]),
    ("pipeline", ["deepksoc.pipeline", "deepksoc.pipeline.*"]),
    ("benchmarks", ["deepksoc.benchmark"]),
    # the command lines, and the `python -m deepksoc.<step>` modules that only start them
    ("cli", ["deepksoc.cli", "deepksoc.cli.*", "deepksoc.*.__main__", "deepksoc.demo",
             "deepksoc.evaluate", "deepksoc.fit", "deepksoc.train"]),
]
# leaves: they import nothing of deepksoc at all
LEAVES = ("deepksoc.errors", "deepksoc.options", "deepksoc._faults", "deepksoc.library_noise")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module of the package that importing ``name`` (a module or a name in one) reads."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> set[str]:
    """Every deepksoc module ``module`` imports, at module level or in a function. A package a
    module belongs to counts where a name of the package itself is imported (``from
    deepksoc.pipeline import compose`` in a module of it), not where it is only the way to a
    sibling (importing a sibling runs no ancestor's code again)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if not name.startswith("deepksoc"):
                continue
            target = _resolve(name)
            # `import a.b.c` runs a and a.b first: those count, unless they are ancestors
            chain = target.split(".")
            for i in range(1, len(chain) + 1):
                parent = ".".join(chain[:i])
                if parent != module and not (module + ".").startswith(parent + "."):
                    found.add(parent)
            if target != module and (module + ".").startswith(target + ".") and target != "deepksoc":
                found.add(target)  # a name defined in the module's own package
    return found


def _layer(module: str) -> int:
    for i, (_, patterns) in enumerate(LAYERS):
        if any(fnmatch.fnmatchcase(module, p) for p in patterns):
            # `deepksoc.*.__main__` belongs to the cli even though its package matches earlier
            if module.endswith(".__main__") and i != len(LAYERS) - 1:
                continue
            return i
    raise AssertionError(f"{module} is in no layer: add it to tests/test_layers.py and to the "
                         f"README's layout")


GRAPH = {m: _imports(m) for m in MODULES}


def test_every_module_has_a_layer():
    for module in MODULES:
        _layer(module)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_run_down_the_layers(module):
    mine = _layer(module)
    against = sorted(t for t in GRAPH[module] if _layer(t) > mine)
    assert not against, (f"{module} ({LAYERS[mine][0]}) imports {against}, which sit above it "
                         f"({', '.join(LAYERS[_layer(t)][0] for t in against)})")


def test_no_import_cycle():
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("module", LEAVES)
def test_leaves_import_nothing_of_the_package(module):
    assert not GRAPH[module], f"{module} imports {sorted(GRAPH[module])}"


def test_the_readme_lists_the_layers_in_this_order():
    text = (ROOT / "README.md").read_text()
    order = " ".join(text[text.index("Layers, lowest first"):].split("\n\n")[0].split())
    positions = [order.find(name) for name, _ in LAYERS]
    assert -1 not in positions and positions == sorted(positions), \
        "README's layer order differs from tests/test_layers.py"


def _short(pattern: str) -> str:
    return pattern.removeprefix("deepksoc.").removesuffix(".*") or "deepksoc"


def test_the_readme_names_each_layers_modules():
    """The README's "Layers, lowest first" sentence lists each layer with its modules in
    parentheses, as this file's LAYERS place them (the map is checked against the package)."""
    text = (ROOT / "README.md").read_text()
    sentence = " ".join(text[text.index("Layers, lowest first"):].split("\n\n")[0].split())
    for name, patterns in LAYERS:
        expected = sorted({_short(p) for p in patterns if not p.endswith("__main__")})
        start = sentence.index(f"{name} (") + len(name) + 2
        listed = sorted(m.strip() for m in sentence[start:sentence.index(")", start)].split(","))
        assert listed == expected, f"README's {name} layer lists {listed}, its modules are {expected}"


def test_the_readme_layout_names_every_module():
    """Every module of the package is named in the README's layout block (by its file), and
    every file the block names exists."""
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## Layout"):]
    block = block[block.index("```") + 3:]
    block = block[:block.index("```")]
    block = block[:block.index("\nscripts/")]  # the package's part
    named = set(re.findall(r"[A-Za-z_]\w*\.py", block))
    files = {p.name for p in PACKAGE.rglob("*.py") if p.name not in ("__init__.py", "__main__.py")}
    assert not files - named, f"modules missing from the README's layout: {sorted(files - named)}"
    assert not named - files, f"the README's layout names files that do not exist: {sorted(named - files)}"
