"""``[avoidance] law = "paper"`` flies today's code path: its in-process rows are unchanged.

tests/data/paper-law-inprocess.json holds the hashes of the rows the code gave
before the protected law existed (recorded with tests/unit/paper_law_hashes.py
from commit 6b1f5d4, with that commit's platform fingerprint). On another
platform (numpy's SIMD paths change the last bits) two runs must agree instead.
The end-to-end lockstep bytes are tools/golden.py's.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from paper_law_hashes import rows_hash

from tools.golden import fingerprint

DATA = Path(__file__).resolve().parents[1] / "data" / "paper-law-inprocess.json"
RECORDED = json.loads(DATA.read_text(encoding="utf-8"))


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(RECORDED["hashes"]))
def test_paper_law_rows_are_unchanged(case: str) -> None:
    name, vehicles = case.split("/")
    now = rows_hash(name, vehicles, "paper")
    here = fingerprint()
    # Compared on the keys recorded (the fingerprint gained jsbsim later; these cases
    # fly the paper's linear airframe, which jsbsim's version cannot change).
    if all(here.get(k) == v for k, v in RECORDED["fingerprint"].items()):
        assert now == RECORDED["hashes"][case]
    else:  # another platform: at least deterministic
        assert now == rows_hash(name, vehicles, "paper")
