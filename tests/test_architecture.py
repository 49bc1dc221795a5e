"""The house's rules, checked from the source: no import circles (lazy imports inside functions
count: a circle held open by one is still a circle) and no module too long to read."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The longest module the house admits (lines); split a module that outgrows it by concern.
MAX_LINES = 450


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for the package and its plugins (installed as
    ``mi_claygs.plugins``)."""
    out = {}
    for base, prefix in ((ROOT / "mi_claygs", "mi_claygs"), (ROOT / "plugins", "mi_claygs.plugins")):
        for path in base.rglob("*.py"):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([prefix, *parts])] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package modules that module ``name`` imports anywhere (module level or inside
    functions), resolved to modules (``from .x import y`` imports ``x.y`` if that is a module)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rsplit(".", 1)[0]
    found: set[str] = set()

    def resolve(t: str) -> str:
        while t and t not in modules:
            t = t.rpartition(".")[0]
        return t

    for node in _runtime_nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [resolve(a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from P import m`` of a submodule m imports m (P's face runs in any case); of a
            # name defined in P, it imports P.
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else resolve(mod)
                       for a in node.names]
        else:
            continue
        found.update(t for t in targets if t and t != name)
    return found


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:`` (type-only imports)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and getattr(child.test, "id", None) == "TYPE_CHECKING":
                todo.extend(child.orelse)
                continue
            todo.append(child)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    # Imports by name at run time (importlib): registering the plugins imports each of them.
    from mi_claygs.registration import PLUGIN_MODULES

    for name, path in modules.items():
        if "import_module" in path.read_text() and "mi_claygs.plugins" in path.read_text():
            graph[name] |= {f"mi_claygs.plugins.{p}" for p in PLUGIN_MODULES}
    return graph


def test_the_import_graph_has_no_circles():
    cycles = _cycles(_graph())
    assert not cycles, "import circles (move the shared part down, or the import up): " + "; ".join(
        " <-> ".join(c) for c in cycles)


def test_the_circle_finder_finds_circles():
    """The slow twin: a graph with a known circle; an import inside a function, a type-only one
    and an import by name between real modules."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    modules = _modules()
    trainer = _imports("mi_claygs.train.trainer", ROOT / "mi_claygs" / "train" / "trainer.py", modules)
    assert "mi_claygs.render.differentiable" in trainer   # imported inside Trainer.objective
    losses = _imports("mi_claygs.train.losses", ROOT / "mi_claygs" / "train" / "losses.py", modules)
    assert "mi_claygs.train.config" not in losses   # only under TYPE_CHECKING
    assert "mi_claygs.plugins.claygs" in _graph()["mi_claygs.registration"]


@pytest.mark.parametrize("name", sorted(_modules()))
def test_no_module_is_too_long(name):
    lines = len(_modules()[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name} has {lines} lines (> {MAX_LINES}): split it by concern"
