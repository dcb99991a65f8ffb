"""No function of the four packages is longer than :data:`MAX_LINES` (from its ``def`` line
to its last line, docstring included), but the numba-compiled kernels: a kernel is one
compiled loop, and splitting it would cost a call per step."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pamrig", "drivers", "experiments", "sim_backend")
MAX_LINES = 50
#: decorators that compile a function with numba
NUMBA = {"njit", "jit", "register_jitable", "vectorize", "guvectorize", "cfunc"}
#: longer today, each with the length it may not exceed (a guard that it does not grow)
KNOWN_LONG: dict[str, int] = {}


def _compiled(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for d in node.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")) in NUMBA:
            return True
    return False


def function_lengths() -> dict[str, int]:
    """``path::qualified.name`` -> lines, for every function that numba does not compile."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()

            def walk(node, prefix):
                for child in ast.iter_child_nodes(node):
                    if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        if not _compiled(child):
                            out[f"{rel}::{prefix}{child.name}"] = child.end_lineno - child.lineno + 1
                        walk(child, f"{prefix}{child.name}.")
                    elif isinstance(child, ast.ClassDef):
                        walk(child, f"{prefix}{child.name}.")
            walk(ast.parse(path.read_text(encoding="utf-8")), "")
    return out


def test_the_packages_are_read():
    lengths = function_lengths()
    assert len(lengths) > 500 and "pamrig/cli.py::main" in lengths
    assert "sim_backend/motor.py::advance" not in lengths   # the compiled stepper


def test_no_function_is_longer_than_the_limit():
    too_long = {k: n for k, n in function_lengths().items() if n > KNOWN_LONG.get(k, MAX_LINES)}
    assert not too_long, f"functions over {MAX_LINES} lines (split them into named steps): {too_long}"


def test_a_long_function_is_found():
    """The measure itself: a 70-line function counts 70, a compiled kernel does not count."""
    body = "\n".join(f"    x{i} = {i}" for i in range(68))
    tree = ast.parse(f"def long():\n    '''doc'''\n{body}\n\n@njit\ndef kernel():\n{body}\n")
    long_fn, kernel = tree.body
    assert long_fn.end_lineno - long_fn.lineno + 1 == 70
    assert not _compiled(long_fn) and _compiled(kernel)
