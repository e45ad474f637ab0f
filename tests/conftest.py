"""Set-up shared by every test: the fuzz tool under tools/ importable by name.

``tools/fuzz.py`` is a script, not part of the installed packages; its unit
and socket shares (tests/unit/test_fuzz.py, tests/integration/test_fuzz_network.py)
both import it as ``mavform_fuzz_tool``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load_tool(module_name: str, path: Path) -> None:
    if module_name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(module_name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)


_load_tool("mavform_fuzz_tool", ROOT / "tools" / "fuzz.py")
