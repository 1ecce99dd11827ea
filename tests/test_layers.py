"""Imports only run down the layers (design issue 21, item 5: "no back-edges").

Every ``import`` in ``rl_prior/**`` and ``envs/**``, top-level or deferred inside a function, is checked against
``LAYERS``; imports inside ``if TYPE_CHECKING:`` are type-only (no circle at run time) and are not counted. An
import into the same layer is allowed; one into a higher layer is a back-edge and fails the test unless it is
in ``ALLOWED``.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).parent.parent

LAYERS: dict[str, int] = {
    # 0: foundations, importing nothing of the project's above them
    "rl_prior": 0,  # the package root (``rl_prior/__init__.py``)
    "rl_prior.keys": 0,
    "rl_prior.actions": 0,
    "rl_prior.geometry": 0,
    "rl_prior.finite": 0,
    "rl_prior.grid": 0,
    "rl_prior.paths": 0,
    "rl_prior.locks": 0,
    "rl_prior.constants": 0,
    # 1: the lane graph and the map layers (the data readers build them)
    "rl_prior.maps": 1,
    # 2: scenarios, samples, their cache and their scene batches (``python -m rl_prior.data`` included)
    "rl_prior.data": 2,
    # 3: what learns and what scores: distributions, rewards, the environment, models, objectives, metrics
    "rl_prior.distributions": 3,
    "rl_prior.reward_kernel": 3,
    "rl_prior.rewards": 3,
    "envs": 3,
    "rl_prior.models": 3,
    "rl_prior.objectives": 3,
    "rl_prior.baselines": 3,
    "rl_prior.metrics": 3,
    # 4: the run configuration; planning, which receives loaded runs (``RunData``) instead of importing training
    "rl_prior.config": 4,
    "rl_prior.planning": 4,
    # 5: training: building, running, checkpointing and loading runs
    "rl_prior.training": 5,
    # 6: the command lines and the offline studies
    "rl_prior.train": 6,
    "rl_prior.evaluate": 6,
    "rl_prior.drive": 6,
    "rl_prior.cli": 6,
    "rl_prior.studies": 6,
}
"""Module (or package) -> layer; a module takes the layer of its longest listed prefix."""

ALLOWED: frozenset[tuple[str, str]] = frozenset()
"""``(importing module, imported module)`` back-edges still to remove, each with its reason; empty: none."""


def layer_of(module: str) -> int | None:
    """The layer of ``module`` (its longest prefix in ``LAYERS``); None for a module outside the project."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if (prefix := ".".join(parts[:n])) in LAYERS:
            return LAYERS[prefix]
    return None


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def runtime_imports(tree: ast.AST) -> list[str]:
    """The modules a file imports at run time: every import statement, at any depth, outside the bodies of
    ``if TYPE_CHECKING:``; ``from package import name`` counts as ``package.name`` (a submodule or a name in
    the package: the longest-prefix lookup handles both)."""
    found: list[str] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.extend(f"{node.module}.{alias.name}" for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def back_edges() -> set[tuple[str, str]]:
    """Every ``(importing module, imported module)`` of the project going to a higher layer."""
    edges = set()
    for path in sorted([*(REPO / "rl_prior").rglob("*.py"), *(REPO / "envs").rglob("*.py")]):
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        own = layer_of(module)
        assert own is not None, f"{module}: not in LAYERS; give it a layer"
        for target in runtime_imports(ast.parse(path.read_text(), str(path))):
            other = layer_of(target)
            if other is not None and other > own:
                edges.add((module, target))
    return edges


def test_imports_only_run_down_the_layers() -> None:
    edges = back_edges()
    found = {e for e in edges if e not in ALLOWED}
    assert not found, "imports into a higher layer:\n" + "\n".join(f"{a} -> {b}" for a, b in sorted(found))
    stale = ALLOWED - edges
    assert not stale, f"ALLOWED lists back-edges that are gone; remove them: {sorted(stale)}"


def test_the_checker_sees_deferred_and_skips_type_only_imports() -> None:
    tree = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from rl_prior.training.data import RunData\n"
        "def f():\n    from rl_prior.training import checkpoint\n"
    )
    assert runtime_imports(tree) == ["typing.TYPE_CHECKING", "rl_prior.training.checkpoint"]
    assert layer_of("rl_prior.planning.report") == 4 and layer_of("rl_prior.training.checkpoint") == 5
    assert layer_of("torch.nn") is None
