"""Unit tests of the bus payload schemas and their JSON encoding."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavform.supervision.schema import (
    SCHEMA_EVENT,
    SCHEMA_FORMATION,
    SCHEMA_STATE,
    BusSchemaError,
    EventMsg,
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
    check_fleet_name,
    decode_payload,
    encode_payload,
    fleet_from_scenario_name,
    with_schema,
)


def _state(**over: object) -> VehicleStateMsg:
    base = dict(
        sysid=2,
        t_s=12.5,
        north_m=-100.0,
        east_m=-99.5,
        down_m=-100.0,
        lat_deg=47.39,
        lon_deg=8.54,
        alt_m=588.0,
        speed_mps=10.2,
        heading_rad=0.01,
        bank_rad=-0.02,
        mode="OFFBOARD",
        armed=True,
        link=LinkHealth(ok=True, last_rx_age_s=0.02, rx_messages=100),
        mrac=MracStatus(enabled=True, gain_norm=0.3),
        faults=("aileron",),
    )
    base.update(over)
    return VehicleStateMsg(**base)  # type: ignore[arg-type]


def test_state_round_trips_through_json() -> None:
    msg = _state()
    obj = decode_payload(encode_payload(msg.to_dict()), SCHEMA_STATE)
    assert obj["schema"] == SCHEMA_STATE
    assert obj["sysid"] == 2 and obj["faults"] == ["aileron"]
    assert obj["link"]["ok"] is True and obj["mrac"]["gain_norm"] == pytest.approx(0.3)
    assert obj["north_m"] == msg.north_m and obj["t_s"] == msg.t_s


def test_formation_and_event_round_trip() -> None:
    f = FollowerFormation(2, 1, -100.0, -100.0, 1.5, -0.5, 10.1, 0.01, 10.0, 0.02, True, ("uav-3",))
    obj = decode_payload(encode_payload(FormationMsg(3.0, 1, (f,)).to_dict()), SCHEMA_FORMATION)
    assert obj["followers"][0]["avoidance_against"] == ["uav-3"]
    assert obj["followers"][0]["e_f_m"] == 1.5
    ev = EventMsg(4.0, "fault_injected", 3, "aileron stuck at 20 deg", {"actuator": "aileron"})
    obj = decode_payload(encode_payload(ev.to_dict()), SCHEMA_EVENT)
    assert obj["kind"] == "fault_injected" and obj["data"]["actuator"] == "aileron"


def test_non_finite_floats_become_null() -> None:
    data = encode_payload(_state(speed_mps=math.nan, bank_rad=math.inf).to_dict())
    obj = json.loads(data)  # strict JSON: would fail on NaN tokens
    assert obj["speed_mps"] is None and obj["bank_rad"] is None
    assert b"NaN" not in data and b"Infinity" not in data


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xff\xfe",
        b"[1,2]",
        b'{"schema":"nope/1","t_s":1}',
        b'{"schema":"mavform.state/1","t_s":"x","sysid":1}',
        b'{"schema":"mavform.state/1","t_s":1.0}',
        b'{"schema":"mavform.state/1","t_s":NaN,"sysid":1}',
        b'{"schema":"mavform.formation/1","t_s":1.0,"followers":{}}',
        b'{"schema":"mavform.event/1","t_s":1.0,"kind":"Bad Kind"}',
    ],
)
def test_malformed_payloads_are_rejected(data: bytes) -> None:
    with pytest.raises(BusSchemaError):
        decode_payload(data)


def test_expect_schema_mismatch_is_rejected() -> None:
    with pytest.raises(BusSchemaError):
        decode_payload(encode_payload(_state().to_dict()), SCHEMA_EVENT)


def test_unserialisable_payload_raises_schema_error() -> None:
    with pytest.raises(BusSchemaError):
        encode_payload({"t_s": 1.0, "x": object()})


def test_event_kind_validated() -> None:
    with pytest.raises(BusSchemaError):
        EventMsg(0.0, "has space")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x$", "a" * 65, "-lead"])
def test_bad_fleet_names(bad: str) -> None:
    with pytest.raises(BusSchemaError):
        check_fleet_name(bad)


def test_fleet_from_scenario_name_is_a_valid_key_chunk() -> None:
    assert fleet_from_scenario_name("paper-s1") == "paper-s1"
    assert check_fleet_name(fleet_from_scenario_name("my scenario/*v2"))
    assert fleet_from_scenario_name("///") == "fleet"


def test_with_schema_does_not_copy_when_present() -> None:
    p = {"schema": SCHEMA_STATE, "t_s": 0.0}
    assert with_schema(p, SCHEMA_STATE) is p
    assert with_schema({"t_s": 0.0}, SCHEMA_EVENT)["schema"] == SCHEMA_EVENT


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e9, 1e9))
def test_any_float_encodes_to_strict_json(x: float, t_s: float) -> None:
    obj = json.loads(encode_payload({"schema": SCHEMA_EVENT, "t_s": t_s, "kind": "info", "v": [x]}))
    assert obj["v"][0] == (x if math.isfinite(x) else None)


def test_normalise_accepts_the_managers_compact_spelling() -> None:
    from mavform.supervision.schema import normalise

    st = normalise(
        {"time_s": 1.5, "sysid": 2, "fault": ["aileron"], "link_ok": False, "mrac": True},
        SCHEMA_STATE,
    )
    assert decode_payload(encode_payload(st), SCHEMA_STATE)["t_s"] == 1.5
    assert st["faults"] == ["aileron"] and st["link"] == {"ok": False}
    assert st["mrac"] == {"enabled": True}
    form = normalise(
        {"time_s": 2.0, "followers": {"3": {"e_f_m": None, "against": ["uav-2"]}}},
        SCHEMA_FORMATION,
    )
    assert decode_payload(encode_payload(form), SCHEMA_FORMATION)["followers"][0]["sysid"] == 3
    assert form["followers"][0]["avoidance_against"] == ["uav-2"]
    ev = normalise({"time_s": 3.0, "event": "link_lost", "sysid": 2}, SCHEMA_EVENT)
    assert decode_payload(encode_payload(ev), SCHEMA_EVENT)["kind"] == "link_lost"
    full = _state().to_dict()
    assert normalise(full, SCHEMA_STATE) is full  # documented shape: no copy
