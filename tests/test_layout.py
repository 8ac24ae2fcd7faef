"""The package layout holds: imports run one way between the subpackages, and no module imports in a circle.

Every ``import`` and ``from ... import`` in ``perch_jax/`` and ``server/`` is read with ``ast``
(those inside functions too: a lazy import is still a dependency) and checked against the
layers of the package's ``__init__`` docstring.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
# What each part may import (besides itself). ``errors`` is the one loose module every part uses.
ALLOWED = {
    "errors": set(),
    "search": {"errors"},
    "geometry": {"errors"},
    "scene": {"errors", "geometry"},
    "scoring": {"errors", "geometry", "scene"},
    "data": {"errors", "geometry", "scene"},
    "estimation": {"errors", "geometry", "scene", "scoring", "search", "data"},
    "cli": {"errors", "geometry", "scene", "scoring", "search", "data", "estimation", "top"},
    "server": {"errors", "geometry", "scene", "scoring", "search", "data", "estimation", "top"},
    "top": set(),  # perch_jax/__init__.py: names imported lazily by string, no import statements
}
MAX_LINES = {"estimation": 450}
MAX_LINES_ANY = 700
MAX_CLASS_LINES = {"estimation": 250}


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for base in ("perch_jax", "server"):
        for p in sorted((ROOT / base).rglob("*.py")):
            rel = p.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def part_of(module: str) -> str:
    parts = module.split(".")
    if parts[0] == "server":
        return "server"
    if len(parts) == 1:
        return "top"
    return parts[1]


def imports_of(path: pathlib.Path, module: str, known: set[str]) -> set[str]:
    """The project modules ``module`` imports (resolved to the deepest known module)."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_pkg else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != module:
                found.add(n)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {m: imports_of(p, m, known) for m, p in mods.items()}


def test_parts_import_only_the_layers_below():
    bad = []
    for m, deps in graph().items():
        src = part_of(m)
        for d in deps:
            dst = part_of(d)
            if dst == "top" and src == "top":
                continue
            if dst != src and dst not in ALLOWED[src]:
                bad.append(f"{m} imports {d} ({src} may import {sorted(ALLOWED[src])})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    g = graph()
    # package __init__ modules re-export their children: an edge parent-package -> child is not a cycle
    for m in g:
        g[m] = {d for d in g[m] if not d.startswith(m + ".")}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(g[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_nothing_outside_cli_imports_cli():
    bad = [f"{m} imports {d}" for m, deps in graph().items() for d in deps if part_of(d) == "cli" and part_of(m) != "cli"]
    assert not bad, "\n".join(bad)


def test_module_sizes():
    big = []
    for m, p in modules().items():
        n = len(p.read_text().splitlines())
        limit = MAX_LINES.get(part_of(m), MAX_LINES_ANY)
        if n > limit:
            big.append(f"{m}: {n} lines (limit {limit})")
        if part_of(m) in MAX_CLASS_LINES:
            for c in ast.walk(ast.parse(p.read_text())):
                if isinstance(c, ast.ClassDef) and c.end_lineno - c.lineno + 1 > MAX_CLASS_LINES[part_of(m)]:
                    big.append(f"{m}.{c.name}: {c.end_lineno - c.lineno + 1} lines (limit {MAX_CLASS_LINES[part_of(m)]})")
    assert not big, "\n".join(big)


def test_few_loose_modules():
    loose = sorted(p.name for p in (ROOT / "perch_jax").glob("*.py"))
    assert loose == ["__init__.py", "errors.py"], loose


@pytest.mark.parametrize(
    "name",
    [
        "estimate",
        "EstimatorConfig",
        "Result",
        "Detection",
        "load_model",
        "make_observation",
        "Camera",
        "Scorer",
        "BopDataset",
        "astar",
        "mha_star",
        "improved_mha_star",
    ],
)
def test_public_api_resolves(name):
    import perch_jax

    assert getattr(perch_jax, name) is not None


def test_checker_sees_a_wrong_way_import(tmp_path):
    """The checker is not vacuous: a lazy upward import inside a function is found and resolved."""
    p = tmp_path / "x.py"
    p.write_text("def f():\n    from perch_jax.scoring.scorer import Scorer\n")
    known = set(modules())
    assert imports_of(p, "perch_jax.geometry.x", known) == {"perch_jax.scoring.scorer"}


def test_docker_images_keep_in_step_with_the_project():
    """The images copy every package pyproject.toml installs, run a command the CLI has, and the
    compose file builds the two Dockerfiles there are."""
    import re
    import tomllib

    from perch_jax.cli.main import COMMANDS

    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    for name in ("Dockerfile", "Dockerfile.cuda"):
        text = (ROOT / "docker" / name).read_text()
        for pkg in include:
            assert f"COPY {pkg.rstrip('*')} " in text, (name, pkg)
        cmd = re.search(r'^CMD \["perch-jax", "(\w+)"', text, re.M)
        assert cmd and cmd.group(1) in COMMANDS, name
    compose = (ROOT / "docker" / "compose.yaml").read_text()
    assert "dockerfile: docker/Dockerfile}" in compose and "dockerfile: docker/Dockerfile.cuda}" in compose
    assert "serve:" in (ROOT / "Makefile").read_text()
