"""ruff and mypy run as tests, so `make test` (and CI) enforce them."""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest

from tests.conftest import ROOT


@pytest.mark.parametrize(
    "cmd",
    [
        ["ruff", "check", "."],
        ["ruff", "format", "--check", "."],
        ["mypy", "common", "actors", "learner", "distributed", "benchmarks", "tests"],
    ],
    ids=["ruff-check", "ruff-format", "mypy"],
)
def test_tool_passes(cmd: list[str]) -> None:
    out = subprocess.run([sys.executable, "-m", *cmd], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


LAYERS = ("common", "learner", "actors", "distributed", "benchmarks")
"""Packages lowest first: a module may import its own layer and the ones below it."""


def project_imports() -> dict[str, set[str]]:
    """Every project module (dotted name) -> the project modules it imports, at any depth of its code."""
    files = {
        ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): f
        for pkg in LAYERS
        for f in (ROOT / pkg).rglob("*.py")
    }

    def resolve(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {}
    for mod, f in files.items():
        package = mod.split(".") if f.name == "__init__.py" else mod.split(".")[:-1]
        found: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
                names = [base, *(f"{base}.{a.name}" for a in node.names)]
            else:
                continue
            found |= {r for n in names if (r := resolve(n)) is not None and r != mod}
        edges[mod] = found
    return edges


def test_no_upward_import_and_no_import_cycle() -> None:
    edges = project_imports()
    layer = {m: LAYERS.index(m.split(".")[0]) for m in edges}
    upward = sorted(f"{a} -> {b}" for a, bs in edges.items() for b in bs if layer[b] > layer[a])
    assert not upward, f"upward imports: {upward}"
    # a cycle exists iff a depth-first search meets a module still on its stack
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for n in sorted(edges[m]):
            if state.get(n) == 1:
                return [*path[path.index(n) :], n] if n in path else [m, n]
            if n not in state and (cycle := visit(n, [*path, n])) is not None:
                return cycle
        state[m] = 2
        return None

    for m in sorted(edges):
        if m not in state and (cycle := visit(m, [m])) is not None:
            raise AssertionError(f"import cycle: {' -> '.join(cycle)}")


def test_no_source_file_over_400_lines() -> None:
    long = {
        str(f.relative_to(ROOT)): n
        for pkg in (*LAYERS, "tests")
        for f in (ROOT / pkg).rglob("*.py")
        if (n := len(f.read_text().splitlines())) > 400
    }
    assert not long, f"files over 400 lines: {long}"
