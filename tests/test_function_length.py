"""No function in `pixarmesh/` is longer than 80 lines, unless a comment at its top says why it stays whole.

A function's length runs from its `def` line to its last line (docstring and comments included). A
function that must stay whole (a numba kernel split only at a cost in speed, a table that reads best
as one) says so with a `# whole: <why>` comment between its `def` line and its first statement after
the docstring.

`KNOWN_LONG` lists the functions over the limit today, in code other work is changing; an entry may
only shrink: a function that grows past its listed length, or that is no longer over the limit (or no
longer exists), fails the test until the entry is updated or removed. The test reports every problem
at once.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pixarmesh"
MAX_LINES = 80
WHOLE = "# whole:"

# file:function (Class.method for methods) -> its length today, which it may not exceed
KNOWN_LONG: dict[str, int] = {
    "pixarmesh/tokenizers/_bpt_patches.py:fan_patches": 89,
    "pixarmesh/tokenizers/_edgerunner_traversal.py:traverse": 85,
}


def functions(path: Path):
    """(qualified name, length in lines, has a `# whole:` comment) for every function of a file, nested too."""
    lines = path.read_text().splitlines()

    def walk(node, prefix: str):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{prefix}{child.name}"
                body = child.body
                first = body[1] if len(body) > 1 and _is_docstring(body[0]) else body[0]
                top = lines[child.lineno - 1:first.lineno - 1]
                yield name, child.end_lineno - child.lineno + 1, any(WHOLE in line for line in top)
                yield from walk(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
            else:
                yield from walk(child, prefix)

    yield from walk(ast.parse("\n".join(lines), str(path)), "")


def _is_docstring(node: ast.stmt) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def long_functions(package: Path = PACKAGE) -> dict[str, int]:
    """file:function -> length, for every function over the limit without a `# whole:` comment."""
    return {f"{path.relative_to(package.parent)}:{name}": n for path in sorted(package.rglob("*.py"))
            for name, n, whole in functions(path) if n > MAX_LINES and not whole}


def test_no_function_is_over_80_lines_without_saying_why():
    found = long_functions()
    problems = [f"{k}: {n} lines (limit {MAX_LINES}; split it, or say why with `{WHOLE} <why>` at its top)"
                for k, n in sorted(found.items()) if k not in KNOWN_LONG]
    problems += [f"{k}: {found[k]} lines, over its listed {n}: shrink it" for k, n in sorted(KNOWN_LONG.items())
                 if found.get(k, 0) > n]
    problems += [f"{k}: no longer over the limit (or gone): remove it from KNOWN_LONG" for k in sorted(KNOWN_LONG)
                 if k not in found]
    problems += [f"{k}: {found[k]} lines now, listed at {n}: lower its KNOWN_LONG entry"
                 for k, n in sorted(KNOWN_LONG.items()) if k in found and found[k] < n]
    assert not problems, "\n".join(problems)


def test_the_check_measures_nested_functions_and_honours_the_whole_comment(tmp_path):
    pkg = tmp_path / "pixarmesh"
    pkg.mkdir()
    filler = "".join("    x = 1\n" for _ in range(80))
    (pkg / "m.py").write_text(
        f"def long():\n{filler}\n"  # 81 lines
        f"def kernel():\n    \"\"\"A kernel.\"\"\"\n    {WHOLE} one loop for numba\n{filler}\n"
        f"class C:\n    def method(self):\n        def inner():\n{filler.replace('    ', '            ')}"
        f"        return inner\n"
        f"def short():\n{filler[:-10]}\n")  # 80 lines: at the limit
    assert long_functions(pkg) == {"pixarmesh/m.py:long": 81, "pixarmesh/m.py:C.method": 83,
                                   "pixarmesh/m.py:C.method.inner": 81}
