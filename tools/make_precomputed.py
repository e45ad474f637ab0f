"""Write mavlayer/precomputed_table.py: the bundled designs, from the very scipy calls.

For every bundled scenario (and the default vehicle configuration): the inner
loop's nominal design at the vehicles' rate (``design_nominal``, as a vehicle
host computes it from the scenario's vehicle configuration) and the impedance
filter's ZOH of both avoidance laws at the manager's tick (``impedance_zoh``).
Each is computed with ``precomputed=False`` and written as exact float hex
(:mod:`mavlayer.precomputed`), with the platform that computed it
(``PLATFORM``: tools/golden.py's fingerprint). Run it again when scipy, an
airframe, a bundled scenario's inner loop or its impedance changes;
tests/unit/test_precomputed.py fails until then. ``--check`` requires the same
text on the table's platform, and elsewhere the same entries within
``mavlayer.precomputed.RELATIVE_TOLERANCE`` (the CPU moves scipy's last bits).

Usage: python tools/make_precomputed.py [--check]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: the repository root holds ``tools``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavform.laws.avoidance import (
    IMPEDANCE_KIND,
    ImpedanceConfig,
    impedance_augmented,
    impedance_phi,
)
from mavform.running.vehicles import uses_jsbsim, vehicle_config
from mavform.scenario.loader import list_bundled, load_scenario
from mavlayer.precomputed import (
    RELATIVE_TOLERANCE,
    Entry,
    close,
    decode,
    encode,
    key_of,
    off_by,
)
from sim_vehicle.dynamics.aircraft import AircraftModel
from sim_vehicle.dynamics.fleet import VehicleConfig
from sim_vehicle.dynamics.nominal import DESIGN_KIND, design_inputs, design_nominal
from tools.golden import fingerprint

TABLE_PATH = Path(__file__).resolve().parents[1] / "mavlayer" / "precomputed_table.py"
DEFAULT_TICK_HZ = 20.0
"""The manager's default tick (ManagerConfig.tick_hz), beside each scenario's own."""


def design_entry(cfg: VehicleConfig) -> tuple[str, Entry]:
    """A vehicle host's nominal design for ``cfg`` (its Fleet's model and step)."""
    model = AircraftModel(trim_speed_mps=cfg.trim_speed_mps, gravity_mps2=cfg.gravity_mps2)
    args = (
        model,
        1.0 / cfg.inner_rate_hz,
        cfg.lqr_max_states,
        cfg.lqr_max_inputs,
        cfg.mrac_lyapunov_q,
    )
    d = design_nominal(*args, precomputed=False)
    value = encode([d.ad, d.bd, d.k, d.n, d.am, d.bm, d.p])
    return key_of(DESIGN_KIND, design_inputs(*args)), value


def impedance_entry(impedance: ImpedanceConfig, dt_s: float) -> tuple[str, Entry]:
    """``expm`` of the augmented matrix of ``impedance`` at ``dt_s`` (impedance_zoh's)."""
    phi = impedance_phi(impedance, dt_s, precomputed=False)
    return key_of(IMPEDANCE_KIND, (impedance_augmented(impedance, dt_s),)), encode([phi])


def entries() -> dict[str, Entry]:
    """Every entry of the table, by key."""
    table: dict[str, Entry] = {}
    configs = [VehicleConfig()]
    impedances: list[tuple[ImpedanceConfig, float]] = []
    for name in list_bundled():
        sc = load_scenario(name)
        if not uses_jsbsim(sc):
            configs.append(vehicle_config(sc))
        for hz in {DEFAULT_TICK_HZ, float(sc.outer_loop.rate_hz)}:
            for imp in (sc.avoidance.impedance, sc.avoidance.protected_impedance):
                impedances.append((imp, round(1.0 / hz, 9)))  # the step the laws ask for
    for cfg in configs:
        key, value = design_entry(cfg)
        table[key] = value
    for imp, dt_s in impedances:
        key, value = impedance_entry(imp, dt_s)
        table[key] = value
    return table


def render(table: dict[str, Entry], platform: dict[str, str]) -> str:
    """The table module's text: ``table`` as computed on ``platform``."""
    lines = [
        '"""Precomputed designs (written by tools/make_precomputed.py: do not edit).',
        "",
        "Keys and values: :mod:`mavlayer.precomputed`.",
        '"""',
        "",
        "from __future__ import annotations",
        "",
        "PLATFORM: dict[str, str] = {",
        *(f'    "{k}": "{platform[k]}",' for k in sorted(platform)),
        "}",
        '"""The platform that computed the table (tools/golden.py\'s fingerprint)."""',
        "",
        "TABLE: dict[str, list[tuple[tuple[int, ...], str, tuple[str, ...]]]] = {",
    ]
    for key in sorted(table):
        lines.append(f'    "{key}": [')
        for shape, order, hexes in table[key]:
            lines += [
                "        (",
                f"            {shape!r},",
                f'            "{order}",',
                "            (",
            ]
            lines += [f'                "{h}",' for h in hexes]
            lines += ["            ),", "        ),"]
        lines.append("    ],")
    lines.append("}")
    return "\n".join(lines) + "\n"  # as ruff formats it (tests/unit/test_precomputed.py)


def differences(
    made: dict[str, Entry], table: dict[str, Entry], tolerance: float = RELATIVE_TOLERANCE
) -> list[str]:
    """Where ``table`` is not ``made`` up to ``tolerance``: missing or extra keys, other
    shapes or orders, values farther than ``tolerance`` of an array's largest magnitude."""
    out = [f"{k}: missing" for k in sorted(set(made) - set(table))]
    out += [f"{k}: not computed now" for k in sorted(set(table) - set(made))]
    for key in sorted(set(made) & set(table)):
        a, b = decode(made[key]), decode(table[key])
        if [(x.shape, x.strides) for x in a] != [(y.shape, y.strides) for y in b]:
            out.append(f"{key}: other shapes or orders")
            continue
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if not close(x, y, tolerance):
                out.append(f"{key}[{k}]: off by {off_by(x, y):.3g}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is not current")
    args = ap.parse_args(argv)
    made = entries()
    text = render(made, fingerprint())
    current = TABLE_PATH.read_text(encoding="utf-8") if TABLE_PATH.exists() else ""
    if args.check:
        from mavlayer.precomputed_table import PLATFORM, TABLE

        if fingerprint() == PLATFORM:
            if text != current:
                print(f"{TABLE_PATH} is not current: run python tools/make_precomputed.py")
                return 1
            print(f"{TABLE_PATH} is current")
            return 0
        wrong = differences(made, TABLE)
        for line in wrong:
            print(line)
        verdict = "is not current" if wrong else "is current"
        print(f"{TABLE_PATH} (computed on {PLATFORM}) {verdict} within {RELATIVE_TOLERANCE:g}")
        return 1 if wrong else 0
    TABLE_PATH.write_text(text, encoding="utf-8")
    n: Any = text.count("nominal-design/1"), text.count("impedance-zoh/1")
    print(f"wrote {TABLE_PATH}: {n[0]} designs, {n[1]} impedance ZOHs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
