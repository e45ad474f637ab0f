"""Fleet API: steps, batching, commands, faults, read-only arrays (docs/architecture.md, "Seams between the parts")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.dynamics import mrac as mrac_module
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig


def _step_response(kind: str, seconds: float = 10.0) -> tuple[float, float]:
    """(2 % settling time s, overshoot %) of a 0 -> 30 deg bank or 10 -> 12 m/s step."""
    fleet = Fleet(VehicleConfig(), [InitialState()])
    if kind == "bank":
        fleet.command_attitude(0, math.radians(30.0), 10.0)
        start, target = 0.0, math.radians(30.0)
    else:
        fleet.command_velocity(0, 12.0, 0.0)
        start, target = 10.0, 12.0
    n = int(seconds / fleet.dt_s)
    y = np.zeros(n)
    for k in range(n):
        fleet.step()
        y[k] = fleet.bank_rad[0] if kind == "bank" else fleet.airspeed_mps[0]
    amp = target - start
    outside = np.nonzero(np.abs(y - target) > 0.02 * abs(amp))[0]
    settling = (outside.max() + 1) * fleet.dt_s if outside.size else 0.0
    overshoot = max(0.0, (y.max() - target) / amp) * 100.0
    return settling, overshoot


def test_nominal_bank_step_settles_fast_without_overshoot() -> None:
    """Measured: 0.58 s to 2 %, 0 % overshoot (0.1 s prefilter, discrete LQR)."""
    settling, overshoot = _step_response("bank")
    assert settling < 1.0
    assert overshoot < 2.0


def test_nominal_speed_step_settles_without_overshoot() -> None:
    """Measured: 4.2 s to 2 %, 0 % overshoot (slowest closed-loop pole about -1 rad/s)."""
    settling, overshoot = _step_response("speed")
    assert settling < 6.0
    assert overshoot < 2.0


def test_coordinated_turn_is_flown() -> None:
    fleet = Fleet(VehicleConfig(), [InitialState()])
    fleet.command_velocity(0, 12.0, math.radians(5.0))
    for _ in range(1500):
        fleet.step()
    assert fleet.turn_rate_rps[0] == pytest.approx(math.radians(5.0), rel=0.02)
    assert fleet.airspeed_mps[0] == pytest.approx(12.0, abs=0.05)
    assert fleet.time_s == pytest.approx(15.0)


@pytest.mark.parametrize("n", [4, 7])
def test_batch_equals_single_vehicle_steps(n: int) -> None:
    """A vehicle flies the same in any batch: n = 4 takes the small-fleet (Python float)
    paths, n = 7 the array paths, the single vehicles the n = 1 path.

    The dynamics use one BLAS gemv per vehicle (stacked products), never a gemm
    over the batch, so they agree to round-off whatever n; positions differ at
    most by the last bit of libm vs numpy sin/cos. Vehicle 2's elevator sticks
    and it departs (latched and frozen) the same way in both.
    """
    starts = [InitialState(north_m=10.0 * i, heading_rad=0.3 * i) for i in range(n)]
    batch = Fleet(VehicleConfig(), starts)
    singles = [Fleet(VehicleConfig(), [s]) for s in starts]
    cmds = [
        (12.0, 0.05),
        (8.0, -0.1),
        (10.0, 0.0),
        (15.0, 0.2),
        (11.0, 0.3),
        (9.0, -0.3),
        (14.0, 0.0),
    ]
    for i in range(n):
        v, w = cmds[i]
        batch.command_velocity(i, v, w)
        singles[i].command_velocity(0, v, w)
    faults = {1: (2, 20.0), 2: (0, 5.0), 5: (3, 13.0)}
    for i, (act, deg) in faults.items():
        if i < n:
            batch.inject_fault(i, act, math.radians(deg))
            singles[i].inject_fault(0, act, math.radians(deg))
    batch.set_adaptive(3, False)
    singles[3].set_adaptive(0, False)
    for _ in range(500):
        batch.step()
        for s in singles:
            s.step()
    assert batch.departed[2] and not batch.departed[0]
    for i, s in enumerate(singles):
        assert batch.departed[i] == s.departed[0]
        for name in ("north_m", "east_m", "heading_rad", "bank_rad", "airspeed_mps"):
            assert getattr(batch, name)[i] == pytest.approx(getattr(s, name)[0], abs=1e-12)
        np.testing.assert_allclose(batch.state[i], s.state[0], atol=1e-12)
        np.testing.assert_allclose(batch.actuator_rad[i], s.actuator_rad[0], atol=1e-12)
        assert batch.mrac_gain_norm[i] == pytest.approx(s.mrac_gain_norm[0], abs=1e-12)


def test_gufunc_fallback_flies_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """numpy < 2.2 (no matvec/vecmat/vecdot) takes stacked matmul/einsum: same flight.

    The sums run in another order (einsum vs BLAS dot), and the faulted vehicle's
    adaptation amplifies round-off (about 1e-9 relative after 4 s), hence 1e-6.
    """

    def run() -> np.ndarray:
        fleet = Fleet(VehicleConfig(), [InitialState(), InitialState(east_m=30.0)])
        fleet.command_velocity(0, 12.0, 0.1)
        fleet.inject_fault(1, 2, math.radians(20.0))
        for _ in range(400):
            fleet.step()
        return np.concatenate([fleet.state.ravel(), fleet.north_m, fleet.mrac_gain_norm])

    fast = run()
    monkeypatch.setattr(mrac_module, "HAS_GUFUNCS", False)
    slow = run()
    assert np.any(fast[-2:] > 0.1)  # the faulted vehicle adapted
    np.testing.assert_allclose(slow, fast, rtol=1e-6, atol=1e-6)


def test_reruns_are_identical() -> None:
    def run() -> np.ndarray:
        fleet = Fleet(VehicleConfig(), [InitialState(), InitialState(east_m=50.0)])
        fleet.command_velocity(0, 11.0, 0.05)
        fleet.inject_fault(1, 2, None)
        for _ in range(300):
            fleet.step()
        return np.concatenate([fleet.north_m, fleet.east_m, fleet.state.ravel()])

    np.testing.assert_array_equal(run(), run())


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_commands_rejected_and_state_unpoisoned(bad: float) -> None:
    fleet = Fleet(VehicleConfig(), [InitialState()])
    fleet.command_velocity(0, 12.0, 0.0)
    with pytest.raises(ValueError):
        fleet.command_velocity(0, bad, 0.0)
    with pytest.raises(ValueError):
        fleet.command_velocity(0, 10.0, bad)
    with pytest.raises(ValueError):
        fleet.command_attitude(0, bad, 10.0)
    with pytest.raises(ValueError):
        fleet.command_velocity_all(np.array([bad]), np.array([0.0]))
    with pytest.raises(ValueError):
        fleet.inject_fault(0, 2, bad)
    for _ in range(600):
        fleet.step()
    assert np.all(np.isfinite(fleet.state))
    assert np.isfinite(fleet.north_m[0]) and np.isfinite(fleet.heading_rad[0])
    # The last good command is still flown.
    assert fleet.airspeed_mps[0] == pytest.approx(12.0, abs=0.2)


def test_bad_indices_and_actuators() -> None:
    fleet = Fleet(VehicleConfig(), [InitialState()])
    with pytest.raises(IndexError):
        fleet.command_velocity(1, 10.0, 0.0)
    with pytest.raises(IndexError):
        fleet.command_velocity(-1, 10.0, 0.0)
    with pytest.raises(ValueError):
        fleet.inject_fault(0, 4, 0.1)
    with pytest.raises(ValueError):
        fleet.inject_fault(0, 2, math.radians(60.0))
    with pytest.raises(ValueError):
        fleet.inject_fault(0, 1, 5.0)
    with pytest.raises(ValueError):
        Fleet(VehicleConfig(inner_rate_hz=50.0), [InitialState()])
    with pytest.raises(ValueError):
        Fleet(VehicleConfig(), [InitialState(north_m=float("nan"))])


def test_fault_at_current_deflection_and_clear() -> None:
    fleet = Fleet(VehicleConfig(), [InitialState()])
    fleet.command_attitude(0, math.radians(30.0), 10.0)
    for _ in range(10):
        fleet.step()
    current = float(fleet.actuator_rad[0, 2])
    assert current != 0.0
    fleet.inject_fault(0, 2, None)
    assert fleet.fault_mask[0, 2]
    for _ in range(50):
        fleet.step()
    assert fleet.actuator_rad[0, 2] == current
    assert fleet.command_rad[0, 2] != current
    fleet.clear_fault(0, 2)
    fleet.step()
    assert not fleet.fault_mask[0, 2]
    assert fleet.actuator_rad[0, 2] == fleet.command_rad[0, 2]


def test_actuator_limits_hold() -> None:
    cfg = VehicleConfig(prefilter_s=0.0)
    fleet = Fleet(cfg, [InitialState()])
    fleet.command_attitude(0, math.radians(60.0), 20.0)
    worst = 0.0
    for _ in range(200):
        fleet.step()
        worst = max(worst, float(np.max(np.abs(fleet.actuator_rad[0, [0, 2, 3]]))))
    assert worst <= cfg.surface_limit_rad + 1e-15
    assert worst == pytest.approx(cfg.surface_limit_rad)


def test_arrays_are_read_only_and_shaped() -> None:
    fleet = Fleet(VehicleConfig(), [InitialState(), InitialState()])
    for name in (
        "north_m", "east_m", "down_m", "heading_rad", "airspeed_mps", "bank_rad", "pitch_rad",
        "roll_rate_rps", "pitch_rate_rps", "yaw_rate_rps", "turn_rate_rps", "adaptive",
        "mrac_gain_norm", "departed",
    ):  # fmt: skip
        assert getattr(fleet, name).shape == (2,), name
    for name in ("actuator_rad", "command_rad", "fault_mask"):
        arr = getattr(fleet, name)
        assert arr.shape == (2, 4)
        with pytest.raises(ValueError):
            arr[0, 0] = 1
    with pytest.raises(ValueError):
        fleet.north_m[0] = 5.0
    status = fleet.mrac_status(0)
    assert status.adaptive and status.gain_deviation == 0.0 and status.gain_norm > 0


def test_initial_bank_is_a_steady_turn() -> None:
    fleet = Fleet(VehicleConfig(), [InitialState(bank_rad=math.radians(20.0), speed_mps=12.0)])
    bank0 = float(fleet.bank_rad[0])
    for _ in range(300):
        fleet.step()
    assert bank0 == pytest.approx(math.radians(20.0))
    assert fleet.bank_rad[0] == pytest.approx(bank0, abs=1e-9)
    assert fleet.airspeed_mps[0] == pytest.approx(12.0, abs=1e-9)
