"""mavform.laws stays pure and at the bottom of the ground side (docs/architecture.md).

Read from the source (no import side effects): the built-in laws import only
the standard library, numpy, scipy, mavlayer and each other; nothing above
them (mavform.scenario, outputs, link, supervision, running, cli) and nothing
that does I/O, not even ``interface.py`` (the user-law contract reads the
scenario through the ``LawScenario`` Protocol).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

LAWS = Path(__file__).resolve().parents[2] / "mavform" / "laws"
ALLOWED_ROOTS = {"__future__", "math", "collections", "dataclasses", "typing", "numpy", "scipy"}
ALLOWED_ROOTS |= {"hashlib", "itertools", "functools", "enum", "importlib"}
PRECOMPUTED = "mavlayer.precomputed"
"""Pure: designs read from a table in the package (no file, no clock)."""
IO_MODULES = {"socket", "select", "os", "pathlib", "subprocess", "time", "io", "logging"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("path", sorted(LAWS.glob("*.py")), ids=lambda p: p.name)
def test_laws_import_nothing_above_them_and_no_io(path: Path) -> None:
    for name in _imports(path):
        root = name.split(".")[0]
        if name.startswith("mavform."):
            assert name.startswith("mavform.laws"), (path.name, name)
        elif root == "mavlayer":
            assert name in {
                "mavlayer.flight",
                "mavlayer.errors",
                "mavlayer.records",
                PRECOMPUTED,
            }, (
                path.name,
                name,
            )
        else:
            assert root not in IO_MODULES, (path.name, name)
            assert root in ALLOWED_ROOTS, (path.name, name)


def test_the_controller_takes_any_formation_spec() -> None:
    # The scenario is one FormationSpec; the controller no longer imports its loader.
    assert "mavform.scenario.loader" not in _imports(LAWS / "controller.py")
    assert "mavform.scenario.loader" not in _imports(LAWS / "protected.py")
