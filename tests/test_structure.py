"""The layout's rules, checked on the source (no JAX) of every module of the three packages, subpackages included: no
import circle among the project's modules (function-local imports included), no import that runs up the layers
(:data:`LAYERS`), and no function longer than the style's limit (80 lines in ``eieo_jax/`` and ``envs/``, 120 in
``experiments/``)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("eieo_jax", "envs", "experiments")
LIMITS = {"eieo_jax": 80, "envs": 80, "experiments": 120}


#: the layers, bottom first: a module may import its own layer and those below it, never one above. The library
#: (``envs``, then ``eieo_jax``) knows nothing of experiments; in ``experiments`` the pipeline plans and runs, the
#: report reads records, the tables describe experiments (and draw with the report), and the entry points on top
#: compose them (issue 44: "records go up, the report never comes down")
LAYERS = (("envs",), ("eieo_jax",), ("experiments.pipeline",), ("experiments.report",), ("experiments.tables",),
          ("experiments", "experiments.sweep", "experiments.bench", "experiments.probes", "experiments.notebooks"))

#: the upward imports still allowed: none since issue 44 item 2 removed the last four (pipeline.plan -> tables.tabledef,
#: pipeline.execute -> report.summary, pipeline.autobarrier -> report.scoring, report.check -> sweep); a new one fails
#: the test, and an entry whose import is gone fails it too, so this set only shrinks
KNOWN_UPWARD: set[tuple[str, str]] = set()


def _modules() -> dict[str, Path]:
    """Every module of the packages, subpackages included: dotted name -> path."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, known: set[str]) -> set[str]:
    """The project modules ``path`` imports (``from a.b import c`` names ``a.b.c`` when that is a module, else
    ``a.b``; ``importlib.import_module("a.b")`` and ``__import__("a.b")`` with a literal name count too)."""
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                deps.update([sub] if sub in known else [node.module] if node.module in known else [])
        elif isinstance(node, ast.Import):
            deps.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = getattr(node.func, "attr", None) or getattr(node.func, "id", None)
            if func in ("import_module", "__import__") and node.args[0].value in known:
                deps.add(node.args[0].value)
    return deps


def _layer(module: str) -> int:
    """The index in :data:`LAYERS` of the longest prefix naming ``module``'s layer."""
    best, found = -1, None
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, found = len(prefix), i
    assert found is not None, f"{module} is in no layer of tests/test_structure.py's LAYERS"
    return found


def _upward() -> set[tuple[str, str]]:
    modules = _modules()
    return {(name, dep) for name, path in modules.items() for dep in _imports(path, set(modules))
            if _layer(dep) > _layer(name)}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (a list of modules, the first repeated at the end), or None."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                return stack[stack.index(dep):] + [dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_circle():
    modules = _modules()
    graph = {name: _imports(path, set(modules)) - {name} for name, path in modules.items()}
    assert _cycle(graph) is None, f"import circle: {' -> '.join(_cycle(graph))}"


def test_a_dynamic_import_by_name_counts(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import importlib\nimportlib.import_module('experiments.sweep')\n__import__('envs')\n")
    assert _imports(src, {"experiments.sweep", "envs", "eieo_jax"}) == {"experiments.sweep", "envs"}


def test_every_module_is_read():
    modules = _modules()
    assert "experiments.pipeline.plan" in modules and "experiments.report.survival" in modules
    assert len(modules) == sum(1 for pkg in PACKAGES for _ in (ROOT / pkg).rglob("*.py"))


def test_no_import_runs_up_the_layers():
    upward = _upward()
    new = sorted(upward - KNOWN_UPWARD)
    assert not new, "imports up the layers (LAYERS in tests/test_structure.py): " + ", ".join(
        f"{a} -> {b}" for a, b in new)
    gone = sorted(KNOWN_UPWARD - upward)
    assert not gone, f"KNOWN_UPWARD names imports that are gone (remove them from the list): {gone}"


def test_no_function_over_the_length_limit():
    long = []
    for name, path in _modules().items():
        limit = LIMITS[name.split(".")[0]]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines > {limit})")
    assert not long, "functions over the limit:\n" + "\n".join(long)


def test_the_suites_longest_first_order_names_existing_files():
    from tests import conftest

    missing = [p for p in conftest.LONGEST_FIRST if not (ROOT / p).is_file()]
    assert not missing, f"tests/conftest.py LONGEST_FIRST names files that do not exist: {missing}"
