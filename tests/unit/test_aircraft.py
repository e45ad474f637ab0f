"""The paper's aircraft model (Sec. IV) with the correction of docs/equations.md."""

from __future__ import annotations

import numpy as np
import pytest

from mavlayer.profile import ACTUATOR_NAMES
from sim_vehicle.dynamics.aircraft import (
    IDX_AILERON,
    IDX_ELEVATOR,
    IDX_P,
    IDX_PHI,
    IDX_RUDDER,
    IDX_THROTTLE,
    STATE_NAMES,
    AircraftModel,
    paper_input_matrix,
    paper_state_matrix,
)


def test_shapes_names_and_block_structure() -> None:
    a, b = paper_state_matrix(), paper_input_matrix()
    assert a.shape == (8, 8) and b.shape == (8, 4)
    assert len(STATE_NAMES) == 8 and len(ACTUATOR_NAMES) == b.shape[1]
    # The MAVLink profile names the model's inputs in the model's order.
    names = ("elevator", "throttle", "aileron", "rudder")
    assert [ACTUATOR_NAMES.index(n) for n in names] == [
        IDX_ELEVATOR,
        IDX_THROTTLE,
        IDX_AILERON,
        IDX_RUDDER,
    ]
    # Longitudinal and lateral blocks are decoupled.
    assert np.all(a[:4, 4:] == 0) and np.all(a[4:, :4] == 0)
    assert np.all(b[:4, 2:] == 0) and np.all(b[4:, :2] == 0)


def test_bank_row_is_corrected_to_phi_dot_equals_p() -> None:
    a = paper_state_matrix()
    row = np.zeros(8)
    row[IDX_P] = 1.0
    np.testing.assert_array_equal(a[IDX_PHI], row)


def test_open_loop_is_stable() -> None:
    assert np.max(np.linalg.eigvals(paper_state_matrix()).real) < 0


def test_stuck_aileron_trim_matches_equations_md() -> None:
    """Wings level with the aileron at 20 deg: about -12 deg rudder, 3 deg sideslip."""
    a, b = paper_state_matrix(), paper_input_matrix()
    da = np.deg2rad(20.0)
    # Unknowns beta, r, rudder with p = phi = 0 (rows beta', p', r').
    rows = [4, 5, 6]
    m = np.column_stack([a[rows, 4], a[rows, 6], b[rows, IDX_RUDDER]])
    beta, _, rudder = np.linalg.solve(m, -b[rows, IDX_AILERON] * da)
    assert np.rad2deg(rudder) == pytest.approx(-12.35, abs=0.1)
    assert np.rad2deg(beta) == pytest.approx(3.08, abs=0.1)


def test_model_is_immutable_and_validated() -> None:
    model = AircraftModel()
    with pytest.raises(ValueError):
        model.a[0, 0] = 1.0
    with pytest.raises(ValueError):
        AircraftModel(trim_speed_mps=0.0)
    with pytest.raises(ValueError):
        AircraftModel(trim_speed_mps=float("nan"))
