"""The paper's aircraft model (Sec. IV, eq 4) with its one documented correction.

The printed matrices are copied here from the paper (Liu et al., ICUAS 2015,
Sec. IV) as they are printed, and the model is checked against them entry by
entry. The one correction (docs/equations.md, "Inner loop: aircraft model"):
the lateral row 4, printed ``[0 0 1 0]`` (phi' = r), is ``[0 1 0 0]``
(phi' = p) in the model. ``C`` is printed too but not used by the
state-feedback controller, so not checked.
"""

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

# As printed: states [u, alpha, q, theta] and [beta, p, r, phi], inputs
# [delta_e, delta_T] and [delta_a, delta_r].
PRINTED_AF = (
    (-0.0334, -2.977, 0.0, -9.81),
    (-0.0016, -4.133, 0.98, 0.0),
    (0.0077, -140.2, -4.435, 0.0),
    (0.0, 0.0, 1.0, 0.0),
)
PRINTED_AL = (
    (-0.732, -0.0143, -0.996, 0.0706),
    (-893.0, -9.059, 2.044, 0.0),
    (101.673, 0.0186, -1.283, 0.0),
    (0.0, 0.0, 1.0, 0.0),  # printed phi' = r; corrected below
)
PRINTED_BF = (
    (-1.075, -0.2453),
    (0.347, -4.133),
    (-140.22, 0.0),
    (0.0, 0.0),
)
PRINTED_BL = (
    (0.0, 0.244),
    (328.653, 308.498),
    (47.528, 102.891),
    (0.0, 0.0),
)
CORRECTED_AL_ROW_4 = (0.0, 1.0, 0.0, 0.0)
"""phi' = p (docs/equations.md)."""


def test_every_entry_is_the_printed_value_but_the_corrected_one() -> None:
    a, b = paper_state_matrix(), paper_input_matrix()
    al = [list(row) for row in PRINTED_AL]
    al[3] = list(CORRECTED_AL_ROW_4)
    expected_a = np.zeros((8, 8))
    expected_a[:4, :4] = PRINTED_AF
    expected_a[4:, 4:] = al
    expected_b = np.zeros((8, 4))
    expected_b[:4, :2] = PRINTED_BF
    expected_b[4:, 2:] = PRINTED_BL
    for i in range(8):  # entry by entry, exactly: the same decimal literals
        for j in range(8):
            assert a[i, j] == expected_a[i, j], (STATE_NAMES[i], STATE_NAMES[j])
        for j in range(4):
            assert b[i, j] == expected_b[i, j], (STATE_NAMES[i], ACTUATOR_NAMES[j])
    # exactly one entry pair differs from print: the lateral row 4 (phi')
    printed_a = expected_a.copy()
    printed_a[7, 4:] = PRINTED_AL[3]
    assert [tuple(ij) for ij in np.argwhere(a != printed_a)] == [(7, 5), (7, 6)]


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


def test_stuck_aileron_trim_matches_the_documented_figures() -> None:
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
