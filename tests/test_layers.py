"""The README's layer table as a contract: no module imports upward, and no two modules import each other.

`LAYERS` below is the one table in code; the README's "Layout" table shows the same layers and says
so. Keep the two in sync: a new top-level module or package needs a row here, or the test fails.

Every import counts, wherever it stands: at module level, inside a function (a lazy import), or under
`if TYPE_CHECKING:`. A lazy import only changes when a dependency is loaded, not that it exists, so
an upward or circular lazy import is a violation like any other. Relative imports are resolved;
`from pixarmesh.a import b` depends on the module `pixarmesh.a.b` when there is one, else on
`pixarmesh.a`. Importing a submodule is not counted as importing its package's `__init__`.

Packages count too: two packages (e.g. `infer` and `eval`) must not import each other even when no
two of their modules do. Each test collects every violation and fails once, listing them all.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pixarmesh"

# The layer of each top-level module or package of `pixarmesh` (its submodules share it). A module may
# import its own layer and the layers below. Keep in sync with the README's "Layout" table.
LAYERS = {
    "__init__": 0, "config": 0, "fields": 0, "schema": 0, "io": 0, "errors": 0, "progress": 0,
    "geometry": 1,
    "tokenizers": 2,
    "data": 3, "preprocess": 3,
    "models": 4,
    "train": 5, "infer": 5, "eval": 5, "perception": 5,
    "cli": 6, "demo": 6, "reproduce": 6, "__main__": 6,
}

def module_name(path: Path, package: Path) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_modules(package: Path) -> dict[str, Path]:
    return {module_name(p, package): p for p in sorted(package.rglob("*.py"))}


def layer_of(module: str) -> int:
    parts = module.split(".")
    key = parts[1] if len(parts) > 1 else "__init__"
    if key not in LAYERS:
        raise AssertionError(f"{module} has no layer: add `{key}` to LAYERS in {__file__} and to the README table")
    return LAYERS[key]


def imports_of(module: str, path: Path, known: set[str]) -> list[tuple[str, int]]:
    """(imported pixarmesh module, line) for every import statement in the file, at any depth."""
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package that holds this module
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, *([base] if base else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known and "." in target:  # `import pixarmesh.a.b.c` of a name
                target = target.rsplit(".", 1)[0]
            if target in known and target != module:
                found.append((target, node.lineno))
    return found


def import_graph(package: Path = PACKAGE) -> tuple[dict[str, Path], dict[str, dict[str, int]]]:
    """The modules and, per module, the pixarmesh modules it imports with the first line that does."""
    modules = all_modules(package)
    graph: dict[str, dict[str, int]] = {}
    for name, path in modules.items():
        edges = graph.setdefault(name, {})
        for target, line in imports_of(name, path, set(modules)):
            edges.setdefault(target, line)
    return modules, graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _where(modules: dict[str, Path], graph, a: str, b: str) -> str:
    return f"{modules[a].relative_to(PACKAGE.parent)}:{graph[a][b]}"


def test_no_module_imports_a_higher_layer():
    modules, graph = import_graph()
    upward = {(a, b): f"{_where(modules, graph, a, b)} {a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)})"
              for a, edges in graph.items() for b in edges if layer_of(b) > layer_of(a)}
    assert not upward, "upward imports:\n  " + "\n  ".join(upward[k] for k in sorted(upward))


def test_no_import_cycles():
    modules, graph = import_graph()
    found = cycles(graph)

    def describe(members: list[str]) -> str:
        edges = [_where(modules, graph, a, b) + f" {a} -> {b}" for a in members for b in graph[a] if b in members]
        return " <-> ".join(members) + "\n    " + "\n    ".join(edges)

    assert not found, "import cycles:\n  " + "\n  ".join(describe(c) for c in found)


# Package pairs that import each other today (module by module there is no cycle), in folders other work
# is changing; the list may only shrink: a pair that no longer imports both ways fails the test too.
# eval/evaluate.py imports infer.prediction, and infer/baseline.py imports eval.protocol.
KNOWN_PACKAGE_CYCLES = {("pixarmesh.eval", "pixarmesh.infer")}


def test_no_two_packages_import_each_other():
    modules, graph = import_graph()
    package = {m: ".".join(m.split(".")[:2]) for m in modules}
    first: dict[tuple[str, str], str] = {}
    for a, edges in graph.items():
        for b in edges:
            if package[a] != package[b]:
                first.setdefault((package[a], package[b]), f"{_where(modules, graph, a, b)} {a} -> {b}")
    both = {tuple(sorted(k)) for k in first if k[::-1] in first}
    new = [f"{p} <-> {q}: {first[(p, q)]}; {first[(q, p)]}" for p, q in sorted(both - KNOWN_PACKAGE_CYCLES)]
    gone = sorted(KNOWN_PACKAGE_CYCLES - both)
    assert not new and not gone, "\n".join(["packages importing each other:", *new] if new else []) + (
        f"\nno longer import each other, remove from KNOWN_PACKAGE_CYCLES: {gone}" if gone else "")


def test_the_checker_sees_upward_lazy_imports_and_cycles(tmp_path):
    """The checker itself on a made-up package: a lazy upward import and a two-module cycle are found."""
    pkg = tmp_path / "pixarmesh"
    (pkg / "geometry").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "geometry" / "__init__.py").write_text("")
    (pkg / "geometry" / "boxes.py").write_text("def f():\n    from pixarmesh.models import decoder\n")
    (pkg / "models").mkdir()
    (pkg / "models" / "__init__.py").write_text("")
    (pkg / "models" / "decoder.py").write_text("from . import generate\n")
    (pkg / "models" / "generate.py").write_text("from pixarmesh.models.decoder import Decoder\n")
    _, graph = import_graph(pkg)
    assert graph["pixarmesh.geometry.boxes"] == {"pixarmesh.models.decoder": 2}
    assert cycles(graph) == [["pixarmesh.models.decoder", "pixarmesh.models.generate"]]
