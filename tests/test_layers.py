"""Layers import downwards only.

Every module of ``featrecon/`` is parsed with ``ast``; its imports (top-level and
function-local alike) give the package-level graph, a package being ``featrecon.X`` (a
subpackage or a top-level module). The graph must have no cycle, no import may go up the
layer order :data:`LAYERS`, and a function-local import (which could hide either) is allowed
only with a ``# lazy: why`` comment, outside the command modules (``featrecon/cli/``) and the
dataset registration module (``featrecon/data/builtin.py``), whose lazy imports keep
``featrecon --help`` free of torch (``tests/test_cli_help.py`` measures it). The built-in plugins (``featrecon_plugins/``) say why
for each of theirs as well.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "featrecon"
PLUGINS = ROOT / "featrecon_plugins"

#: Package-level layers, lowest first: a package imports its own layer and the layers below only.
LAYERS = [
    # the floor
    ("featrecon", "featrecon.errors", "featrecon.io", "featrecon.defaults", "featrecon.config", "featrecon.geometry",
     "featrecon.runtime", "featrecon.checkpoint", "featrecon.objective", "featrecon.features", "featrecon.feature_cache", "featrecon.plugins",
     "featrecon.commands"),
    ("featrecon.data", "featrecon.models"),
    ("featrecon.losses", "featrecon.loss_terms"),
    ("featrecon.evaluation",),
    ("featrecon.training", "featrecon.tasks", "featrecon.inference", "featrecon.export"),
    ("featrecon.ablation",),
    ("featrecon.cli", "featrecon.__main__"),  # the commands
    ("featrecon.demo",),
]
LAYER = {pkg: i for i, names in enumerate(LAYERS) for pkg in names}

#: a string that is a whole dotted module name of featrecon: the checks count it as an import of that module
MODULE_NAME = re.compile(r"^featrecon(_plugins)?(\.[A-Za-z_]\w*)+$")

#: where function-local imports need no comment (they keep ``featrecon --help`` free of torch)
LAZY_EXEMPT = ("featrecon/cli/", "featrecon/data/builtin.py")

#: (file, imported package) of function-local imports excused from the comment rule (none)
PENDING: set = set()


def _module_name(path: Path, base: Path) -> str:
    parts = list(path.relative_to(base.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package_of(module: str) -> str:
    """``featrecon.X.Y`` -> ``featrecon.X``; ``featrecon`` -> ``featrecon``."""
    return ".".join(module.split(".")[:2])


def _is_submodule(name: str) -> bool:
    """``name`` is a module or package of this repository (featrecon, featrecon_plugins, bench)."""
    rel = ROOT / Path(*name.split("."))
    return rel.is_dir() or rel.with_suffix(".py").is_file()


def _imports(path: Path, base: Path):
    """``(imported module, lineno, function-local, statement)`` for every import of ``path``."""
    text = path.read_text()
    tree = ast.parse(text, str(path))
    module = _module_name(path, base)
    here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    out = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            local = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    out.append((alias.name, child.lineno, in_function, ast.unparse(child)))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    prefix = here[:len(here) - child.level + 1]
                    mod = ".".join(prefix + ([child.module] if child.module else []))
                else:
                    mod = child.module or ""
                # `from featrecon import cli`, `from bench import objectives`: a top-level package's submodule
                targets = [f"{mod}.{a.name}" if "." not in mod and _is_submodule(f"{mod}.{a.name}") else mod
                           for a in child.names]
                for t in dict.fromkeys(targets):
                    out.append((t, child.lineno, in_function, ast.unparse(child)))
            elif isinstance(child, ast.Constant) and isinstance(child.value, str) and MODULE_NAME.match(child.value):
                # a module named by a string (importlib.import_module, a package prefix): an import all the same
                out.append((child.value, child.lineno, in_function, repr(child.value)))
            visit(child, local)

    visit(tree, False)
    return module, out


def _graph():
    """(edges: {(pkg, imported pkg): [(file:line, statement), ...]}, modules: {module: file})."""
    edges: dict = {}
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        module, imports = _imports(path, PACKAGE)
        modules[module] = path
        src = _package_of(module)
        for target, line, _, stmt in imports:
            if target.split(".")[0] != "featrecon":
                continue
            dst = _package_of(target)
            if dst != src:
                edges.setdefault((src, dst), []).append((f"{path.relative_to(ROOT)}:{line}", stmt))
    return edges, modules


def _where(edges, a, b) -> str:
    return "; ".join(f"{w}: {s}" for w, s in edges[(a, b)][:3])


def test_every_package_has_a_layer():
    _, modules = _graph()
    missing = sorted({_package_of(m) for m in modules} - set(LAYER))
    assert not missing, f"packages without a layer in tests/test_layers.py LAYERS: {missing}"


def test_no_cycle_between_packages():
    edges, _ = _graph()
    succ: dict = {}
    for a, b in edges:
        succ.setdefault(a, set()).add(b)
    cycles = []
    state: dict = {}  # 1 = on the stack, 2 = done

    def dfs(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(succ.get(node, ())):
            if state.get(nxt) == 1:
                cyc = stack[stack.index(nxt):] + [nxt]
                cycles.append(" -> ".join(cyc) + "\n    " + "\n    ".join(
                    f"{x} -> {y}: {_where(edges, x, y)}" for x, y in zip(cyc, cyc[1:])))
            elif nxt not in state:
                dfs(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(succ):
        if node not in state:
            dfs(node, [])
    assert not cycles, "import cycles between packages:\n  " + "\n  ".join(cycles)


def test_imports_go_down_the_layers():
    edges, _ = _graph()
    up = [f"{a} (layer {LAYER[a]}) -> {b} (layer {LAYER[b]}): {w}: {s}"
          for (a, b), where in sorted(edges.items()) if a in LAYER and b in LAYER and LAYER[b] > LAYER[a]
          for w, s in where]
    assert not up, "imports from a lower layer to a higher one:\n  " + "\n  ".join(up)


def _unexplained_lazy_imports(base: Path, exempt=(), root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted(base.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if exempt and rel.startswith(exempt):
            continue
        lines = path.read_text().splitlines()
        _, imports = _imports(path, base)
        for target, line, local, stmt in imports:
            if not local or target.split(".")[0] not in ("featrecon", "featrecon_plugins"):
                continue
            if stmt.startswith(("'", '"')):  # a module-name string: the layer and cycle checks see it
                continue
            if (rel, _package_of(target)) in PENDING:
                continue
            # the comment may stand on the import's line or above its block of imports (and may wrap)
            i = line - 1
            while i > 0 and lines[i - 1].lstrip().startswith(("from ", "import ")):
                i -= 1
            above = []
            while i > 0 and lines[i - 1].lstrip().startswith("#"):
                above.append(lines[i - 1])
                i -= 1
            if "# lazy" not in lines[line - 1] and not any(c.lstrip().startswith("# lazy") for c in above):
                bad.append(f"{rel}:{line}: {stmt}")
    return bad


def test_function_local_imports_say_why():
    bad = _unexplained_lazy_imports(PACKAGE, LAZY_EXEMPT)
    assert not bad, ("function-local imports without a `# lazy: why` comment (move them to the module top, or "
                     "say why they must wait):\n  " + "\n  ".join(bad))


def test_plugin_local_imports_say_why():
    bad = _unexplained_lazy_imports(PLUGINS)
    assert not bad, "function-local imports in featrecon_plugins/ without a `# lazy: why` comment:\n  " + "\n  ".join(bad)


def test_the_checks_see_relative_and_function_local_imports(tmp_path):
    """A check that sees nothing passes: the parser must resolve relative imports and find function-local ones."""
    pkg = tmp_path / "featrecon" / "evaluation"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    body = "from . import depth_metrics\n\n\ndef f():\n    from featrecon.training import loop\n"
    (pkg / "x.py").write_text(body)
    module, imports = _imports(pkg / "x.py", tmp_path / "featrecon")
    assert module == "featrecon.evaluation.x"
    assert [(t, local) for t, _, local, _ in imports] == [("featrecon.evaluation", False), ("featrecon.training", True)]
    assert LAYER["featrecon.training"] > LAYER["featrecon.evaluation"]  # that import would go up a layer
    assert _unexplained_lazy_imports(tmp_path / "featrecon", root=tmp_path) == [
        "featrecon/evaluation/x.py:5: from featrecon.training import loop"]
    (pkg / "x.py").write_text(body.replace("def f():\n", "def f():\n    # lazy: a reason\n"))
    assert _unexplained_lazy_imports(tmp_path / "featrecon", root=tmp_path) == []


def test_bench_modules_import_no_circle():
    """``bench/`` scripts may share helpers, but no two of them import each other (deferred imports included)."""
    bench = ROOT / "bench"
    succ: dict = {}
    for path in sorted(bench.glob("*.py")):
        module, imports = _imports(path, bench)
        succ[module] = {t for t, *_ in imports if t.startswith("bench.") and t != module}
    cycles = []

    def walk(node, stack):
        for nxt in sorted(succ.get(node, ())):
            if nxt in stack:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif len(stack) < len(succ):
                walk(nxt, stack + [nxt])

    for node in succ:
        walk(node, [node])
    assert len(succ) > 3 and not cycles, cycles
