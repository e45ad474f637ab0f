"""The precomputed designs (mavlayer.precomputed): scipy's bits, read without scipy.

The table must be what ``tools/make_precomputed.py`` writes now, from the very
scipy calls (so a scipy, airframe or bundled scenario that computes otherwise
fails here until the table is written again); a design read from it must be
the computed one array for array, bit for bit and in the same memory layout;
any other input is computed; and a bundled run's vehicle host and manager
design without importing scipy.linalg.

Bit for bit holds on the platform that wrote the table (its ``PLATFORM``). On
another the CPU's BLAS kernels move scipy's last bits, and the table's bits
stay the design: there every entry must be the local scipy's within
``RELATIVE_TOLERANCE``, in the same shapes and memory layout.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mavform.laws.avoidance import impedance_zoh
from mavform.scenario.loader import list_bundled, load_scenario
from mavlayer.precomputed import RELATIVE_TOLERANCE, close, lookup
from mavlayer.precomputed_table import PLATFORM, TABLE
from sim_vehicle.dynamics.aircraft import AircraftModel
from sim_vehicle.dynamics.fleet import VehicleConfig
from sim_vehicle.dynamics.nominal import DESIGN_KIND, design_nominal
from tools import make_precomputed
from tools.golden import fingerprint

TABLE_PLATFORM = fingerprint() == PLATFORM
"""This is the platform that wrote the table: its bits are the local scipy's."""


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """``b`` (read) is ``a`` (computed): bit for bit on the table's platform, else close."""
    if not TABLE_PLATFORM:
        return close(a, b) and a.flags.c_contiguous == b.flags.c_contiguous
    return (
        a.shape == b.shape
        and a.dtype == b.dtype
        and a.tobytes() == b.tobytes()
        and a.strides == b.strides
        and a.flags.c_contiguous == b.flags.c_contiguous
    )


def test_the_table_is_what_scipy_computes_now() -> None:
    made = make_precomputed.entries()
    if TABLE_PLATFORM:
        assert make_precomputed.render(made, PLATFORM) == (
            make_precomputed.TABLE_PATH.read_text(encoding="utf-8")
        )
    assert make_precomputed.differences(made, TABLE) == []
    assert len(TABLE) >= 3


def test_the_check_finds_a_changed_entry() -> None:
    # The tolerance of another platform still catches a design that moved by 1e-9.
    made = make_precomputed.entries()
    key = sorted(made)[0]
    shape, order, hexes = made[key][0]
    largest = max(abs(float.fromhex(h)) for h in hexes)
    moved = [(shape, order, ((float.fromhex(hexes[0]) + 1e-9 * largest).hex(), *hexes[1:]))]
    wrong = make_precomputed.differences(made, {**made, key: moved})
    assert len(wrong) == 1 and wrong[0].startswith(f"{key}[0]: off by 1e-09"), wrong
    assert make_precomputed.differences(made, {k: made[k] for k in sorted(made)[1:]}) == [
        f"{key}: missing"
    ]
    assert RELATIVE_TOLERANCE <= 1e-12


def test_a_design_read_from_the_table_is_the_computed_one() -> None:
    cfg = VehicleConfig()
    model = AircraftModel(trim_speed_mps=cfg.trim_speed_mps, gravity_mps2=cfg.gravity_mps2)
    dt_s = 1.0 / cfg.inner_rate_hz
    read = design_nominal(model, dt_s)
    made = design_nominal(model, dt_s, precomputed=False)
    for name in ("ad", "bd", "k", "n", "am", "bm", "p"):
        a, b = getattr(read, name), getattr(made, name)
        assert _same(a, b), name
        assert not a.flags.writeable
    # Another step is not in the table: computed (and stable), not read.
    inputs = (model.a, model.b, 0.02, cfg.lqr_max_states, cfg.lqr_max_inputs, cfg.mrac_lyapunov_q)
    assert lookup(DESIGN_KIND, inputs) is None
    assert design_nominal(model, 0.02).ad.shape == (8, 8)


@pytest.mark.parametrize("name", list_bundled())
def test_every_bundled_impedance_reads_its_computed_zoh(name: str) -> None:
    av = load_scenario(name).avoidance
    for imp in (av.impedance, av.protected_impedance):
        ad, bd = impedance_zoh(imp, 0.05)
        ad0, bd0 = impedance_zoh(imp, 0.05, precomputed=False)
        assert _same(ad, ad0) and _same(bd, bd0)
    ad1, _ = impedance_zoh(av.impedance, 0.04)  # another tick: computed
    assert ad1.flags.writeable


def test_a_bundled_host_and_manager_design_without_scipy() -> None:
    code = (
        "import sys\n"
        "from mavform.laws.protected import ProtectedLaw\n"
        "from mavform.laws.controller import FormationController\n"
        "from mavform.scenario.loader import load_scenario\n"
        "from mavform.running.vehicles import vehicle_config\n"
        "from sim_vehicle.dynamics.fleet import Fleet, InitialState\n"
        "sc = load_scenario('paper-s1')\n"
        "Fleet(vehicle_config(sc), [InitialState()]).step()\n"
        "ProtectedLaw(sc)._matrices(0.05)\n"
        "FormationController(sc.with_law('paper')).step(0.0, {}, [])\n"
        "print('scipy.linalg' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "False"
