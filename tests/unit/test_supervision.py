"""Unit tests of the supervision glue's pure parts (no sockets, no sleeps)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.controller import FormationController
from mavform.laws.signals import VehicleState
from mavform.link.dialects import PX4, ModeRole, VehicleMode
from mavform.link.wire import LinkCounters
from mavform.scenario.loader import load_scenario, parse_scenario
from mavform.scenario.shapes import FormationSpec, scenario_toml
from mavform.supervision.bus import NullBus
from mavform.supervision.commands import CommandResult, OperatorCommand, make_command
from mavform.supervision.ports import LoopSettings
from mavform.supervision.schema import (
    SCHEMA_EVENT,
    SCHEMA_FORMATION,
    SCHEMA_STATE,
    decode_payload,
    encode_payload,
)
from mavform.supervision.supervisor import (
    SPREAD_MIN_VEHICLES,
    LiveMetrics,
    SupervisionError,
    Supervisor,
    event_payload,
    publish_parts,
    scenario_json,
    set_follower_slot,
)
from mavlayer.modes import FlightMode


def _states(t_s: float, lateral_3_m: float) -> dict[int, VehicleState]:
    def st(sid: int, north: float, east: float) -> VehicleState:
        return VehicleState(sid, t_s, north, east, -100.0, 0.0, 10.0, 0.0, 0.0)

    return {1: st(1, 0.0, 0.0), 2: st(2, -100.0, -100.0), 3: st(3, -100.0, lateral_3_m)}


def test_set_slot_changes_the_error_the_controller_sees() -> None:
    ctl = FormationController(load_scenario("paper-s1"))
    before = ctl.step(0.0, _states(0.0, 100.0)).diagnostics[3]
    set_follower_slot(ctl, 3, -100.0, 200.0)
    after = ctl.step(0.05, _states(0.05, 100.0)).diagnostics[3]
    assert abs(before.e_l_m) < 1.0
    assert abs(after.e_l_m) == pytest.approx(100.0, abs=1.0)  # 100 m off the new slot
    assert ctl.step(0.1, _states(0.1, 100.0)).diagnostics[2].e_l_m == pytest.approx(
        before.e_l_m, abs=1.0
    )  # the other follower is untouched


def test_set_slot_of_a_non_follower_or_non_finite_raises_and_changes_nothing() -> None:
    ctl = FormationController(load_scenario("paper-s1"))
    before = ctl.step(0.0, _states(0.0, 100.0)).diagnostics[3]
    with pytest.raises(SupervisionError, match=r"follower|sysid|unknown"):
        set_follower_slot(ctl, 1, 0.0, 100.0)
    with pytest.raises(SupervisionError, match="finite"):
        set_follower_slot(ctl, 3, math.nan, 200.0)
    after = ctl.step(0.05, _states(0.05, 100.0)).diagnostics[3]
    assert after.e_l_m == pytest.approx(before.e_l_m, abs=1.0)  # slot unchanged


def test_event_payload_is_a_valid_event_and_names_failsafes() -> None:
    ev = {"event": "left_offboard", "time_s": 12.5, "sysid": 2, "mode": "LOITER"}
    p = decode_payload(encode_payload(event_payload(ev).to_dict()), SCHEMA_EVENT)
    assert p["kind"] == "failsafe" and p["sysid"] == 2 and p["t_s"] == 12.5
    assert p["data"] == {"mode": "LOITER"}
    assert event_payload(ev, held=True).kind == "mode_changed"
    nan = event_payload({"event": "avoidance_start", "time_s": 1.0, "closest_m": math.nan})
    assert json.loads(encode_payload(nan.to_dict()))["data"]["closest_m"] is None


def test_live_metrics_track_minimum_separation_and_errors() -> None:
    live = LiveMetrics(load_scenario("paper-s1"), settle_s=1.0)
    live.update(0.0, {1: (0.0, 0.0), 2: (0.0, 60.0), 3: (0.0, 200.0)}, {2: (50.0, -50.0)})
    live.update(2.0, {1: (0.0, 0.0), 2: (0.0, 80.0)}, {2: (-3.0, 4.0), 3: (math.nan, 0.0)})
    live.update(3.0, {1: (0.0, 0.0), 2: (0.0, 90.0)}, {2: (1.0, -2.0)})
    snap = live.snapshot()
    assert snap["min_separation_m"]["uav_uav"] == pytest.approx(60.0)
    f2 = snap["followers"]["2"]
    assert (f2["max_abs_e_f_m"], f2["max_abs_e_l_m"]) == (3.0, 4.0)  # after settle_s only
    assert (f2["final_e_f_m"], f2["final_e_l_m"]) == (1.0, -2.0)
    assert snap["followers"]["3"]["final_e_l_m"] is None  # NaN samples are skipped
    assert snap["min_separation_m"]["uav_obstacle"] is not None  # paper-s1 has one


def test_live_separation_of_a_big_fleet_is_the_closest_pair() -> None:
    # 250 vehicles on a 120 m grid, one pair 7.5 m apart: the tree's answer, not a
    # neighbour's spacing nor a pair missed.
    pos = {k + 1: (120.0 * (k // 16), 120.0 * (k % 16)) for k in range(250)}
    pos[200] = (pos[199][0] + 4.5, pos[199][1] + 6.0)
    live = LiveMetrics(load_scenario("paper-s1"), settle_s=1.0)
    live.update(0.0, pos, {})
    assert live.snapshot()["min_separation_m"]["uav_uav"] == 7.5


def test_scenario_json_round_trips_through_the_bus_encoding() -> None:
    doc = json.loads(encode_payload(scenario_json(load_scenario("paper-s2"))))
    assert doc["name"] == "paper-s2"
    assert doc["faults"][0]["actuator"] == "aileron"


class FakeVehicle:
    """A vehicle link as the supervisor sees it (ports.SupervisedVehicle)."""

    def __init__(self) -> None:
        self.link_ok = True
        self.armed = True
        self.mode: VehicleMode | None = PX4.control_mode
        self.flying = True
        self.last_heartbeat_s: float | None = 0.9
        self.mrac_gain_norm: float | None = None
        self.acks: list[tuple[int, int]] = []
        self.counters = LinkCounters(rx_messages=40, rx_bad=1, rx_rejected=2)
        self.command: object = "streaming"
        self.sent: list[tuple[int, tuple[float, ...]]] = []

    def set_command(self, command: object) -> None:
        self.command = command

    def send_command_long(self, command: int, *params: float) -> None:
        self.sent.append((command, params))

    released = False

    def resume(self) -> None:
        self.released = False

    def request_mode(self, role: ModeRole) -> bool:
        self.send_command_long(mavlink2.MAV_CMD_DO_SET_MODE, *PX4.set_mode_params(role))
        return True


class FakeLoop:
    """The ground loop as the supervisor sees it (ports.GroundLoop), without a manager."""

    def __init__(self) -> None:
        self.scenario = load_scenario("paper-s1")
        self.sessions = {s: FakeVehicle() for s in self.scenario.sysids}
        self.controller = FormationController(self.scenario)
        self.vehicles_lost: set[int] = set()
        self.active_faults: dict[int, set[str]] = {3: {"aileron"}}
        self.events: list[dict[str, object]] = []
        self.t_s = 1.0

    def now_s(self) -> float:
        return self.t_s

    def record_event(self, event: Mapping[str, object], *, publish: bool = True) -> None:
        self.events.append(dict(event))

    def send_fault(self, sysid: int, actuator: str, stuck_deg: float | None) -> None:
        raise AssertionError("not used")

    def send_fault_clear(self, sysid: int, actuator: str) -> None:
        raise AssertionError("not used")


class FakeBus(NullBus):
    """Keeps what is published; hands out queued commands."""

    def __init__(self) -> None:
        super().__init__("paper-s1")
        self.states: list[dict[str, Any]] = []
        self.formations: list[dict[str, Any]] = []
        self.commands: list[OperatorCommand] = []
        self.answers: list[CommandResult] = []

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        self.states.append(payload)

    def publish_formation(self, payload: dict[str, Any]) -> None:
        self.formations.append(payload)

    def poll_commands(self) -> list[OperatorCommand]:
        out, self.commands = self.commands, []
        return out

    def answer(self, command: OperatorCommand, result: CommandResult) -> None:
        self.answers.append(result)


def test_supervisor_publishes_schema_payloads_through_the_ground_loop_interface() -> None:
    loop, bus = FakeLoop(), FakeBus()
    sup = Supervisor(loop, bus, LoopSettings())
    states = _states(1.0, 100.0)
    del states[2]  # no state yet for follower 2: its kinematics are null
    output = loop.controller.step(1.0, states)
    sup.publish(output, states)
    by_sysid = {p["sysid"]: decode_payload(encode_payload(p), SCHEMA_STATE) for p in bus.states}
    assert set(by_sysid) == {1, 2, 3}
    assert by_sysid[2]["north_m"] is None and by_sysid[2]["lat_deg"] is None
    assert by_sysid[3]["lat_deg"] == pytest.approx(loop.scenario.home.lat_deg - 0.0009, abs=1e-4)
    assert by_sysid[3]["faults"] == ["aileron"] and by_sysid[1]["role"] == "leader"
    assert by_sysid[3]["link"] == {
        "ok": True,
        "last_rx_age_s": 0.1,
        "rx_messages": 40,
        "rejected": 3,
        "losses": 0,
    }
    (formation,) = [decode_payload(encode_payload(f), SCHEMA_FORMATION) for f in bus.formations]
    f2, f3 = sorted(formation["followers"], key=lambda f: f["sysid"])
    assert f2["status"] == "no_state" and f3["status"] == "ok"
    assert f3["slot_lateral_m"] == 100.0 and formation["hold"] is False


def test_hold_is_sent_to_every_vehicle_and_answered_when_all_loiter() -> None:
    loop, bus = FakeLoop(), FakeBus()
    sup = Supervisor(loop, bus, LoopSettings())
    loop.sessions[3].link_ok = False  # a lost vehicle is not asked
    bus.commands.append(make_command("hold", "paper-s1", 0.0))
    sup.before_tick()
    assert sup.held and all(v.command is None for v in loop.sessions.values())
    set_mode = mavlink2.MAV_CMD_DO_SET_MODE
    assert [c for c, _p in loop.sessions[1].sent] == [set_mode] and not loop.sessions[3].sent
    assert FlightMode.from_main_sub(*map(int, loop.sessions[1].sent[0][1][1:])) is (
        FlightMode.LOITER
    )
    assert bus.answers == []  # waits for the vehicles
    for sid in (1, 2):
        loop.sessions[sid].mode = PX4.mode(FlightMode.LOITER.custom_mode)
    loop.t_s = 1.5
    sup.before_tick()
    (answer,) = bus.answers
    assert answer.status == "done" and "[1, 2]" in answer.detail
    assert [e["event"] for e in loop.events] == ["command_accepted", "hold", "command_result"]


class BigLoop(FakeLoop):
    """A generated grid of 40 UAVs (39 followers): past the size a period is spread at."""

    def __init__(self) -> None:
        super().__init__()
        self.scenario = parse_scenario(scenario_toml(FormationSpec("grid", 39)))
        self.sessions = {s: FakeVehicle() for s in self.scenario.sysids}
        self.controller = FormationController(self.scenario)
        self.active_faults = {}


def _grid_states(loop: BigLoop, t_s: float) -> dict[int, VehicleState]:
    return {
        sid: VehicleState(sid, t_s, 120.0 * (k // 8), 120.0 * (k % 8), -100.0, 0.0, 10.0, 0.0, 0.0)
        for k, sid in enumerate(loop.scenario.sysids)
    }


def test_publish_parts_spread_only_big_fleets_over_the_period() -> None:
    assert publish_parts(3, 2) == 1  # paper-s1: states and formation leave together
    assert publish_parts(SPREAD_MIN_VEHICLES - 1, 2) == 1
    assert publish_parts(SPREAD_MIN_VEHICLES, 2) == 2
    assert publish_parts(250, 2) == 2  # 20 Hz ticks, 10 Hz bus
    assert publish_parts(250, 1) == 1  # the bus at the tick rate
    assert publish_parts(40, 7) == 7


def test_a_big_fleets_states_leave_over_the_period_with_what_they_were_at_its_tick() -> None:
    loop, bus = BigLoop(), FakeBus()
    sup = Supervisor(loop, bus, LoopSettings(tick_hz=20.0, publish_hz=10.0))
    states = _grid_states(loop, 1.0)
    output = loop.controller.step(1.0, states)
    sup.publish(output, states)
    first = [p["sysid"] for p in bus.states]
    assert first == list(loop.scenario.sysids[:20]) and not bus.formations
    # The next tick: the links moved on, the held state changed; the messages do not.
    loop.t_s = 1.05
    for link in loop.sessions.values():
        link.counters = LinkCounters(rx_messages=43)
        link.last_heartbeat_s = 1.0
    sup.held = True
    sup.publish_next()
    assert [p["sysid"] for p in bus.states] == list(loop.scenario.sysids)
    assert {p["t_s"] for p in bus.states} == {1.0}
    assert {p["link"]["rx_messages"] for p in bus.states} == {40}
    assert {p["link"]["last_rx_age_s"] for p in bus.states} == {0.1}
    (formation,) = bus.formations
    assert formation["t_s"] == 1.0 and formation["hold"] is False
    assert len(formation["followers"]) == 39
    assert sup.live.snapshot()["min_separation_m"]["uav_uav"] == 120.0
    sup.publish_next()  # nothing owed: nothing sent
    assert len(bus.states) == 40 and len(bus.formations) == 1


def test_a_spread_period_is_sent_whole_before_the_next_and_at_the_end() -> None:
    loop, bus = BigLoop(), FakeBus()
    sup = Supervisor(loop, bus, LoopSettings(tick_hz=20.0, publish_hz=10.0))
    states = _grid_states(loop, 1.0)
    sup.publish(loop.controller.step(1.0, states), states)
    loop.t_s = 1.1  # the part of 1.05 was skipped (real time fell behind)
    sup.publish(loop.controller.step(1.1, states), states)
    times = [p["t_s"] for p in bus.states]
    assert times == [1.0] * 40 + [1.1] * 20
    assert [f["t_s"] for f in bus.formations] == [1.0]
    sup.close()
    assert [p["t_s"] for p in bus.states][60:] == [1.1] * 20
    assert [f["t_s"] for f in bus.formations] == [1.0, 1.1]
    # Each formation after every state of its time, and the spread states the same
    # payloads as a fleet published at once would carry.
    whole = FakeBus()
    once = Supervisor(loop, whole, LoopSettings(tick_hz=20.0, publish_hz=20.0))
    loop.t_s = 1.1
    once.publish(loop.controller.step(1.1, states), states)
    assert bus.states[40:] == whole.states


class _Watched(FakeBus):
    """A bus on which only some keys have subscribers (``wanted`` sysids, the formation)."""

    def __init__(self, wanted: set[int], formation: bool) -> None:
        super().__init__()
        self.wanted, self.formation = wanted, formation
        self.asked: list[int] = []

    def state_wanted(self, sysid: int) -> bool:
        self.asked.append(sysid)
        return sysid in self.wanted

    def formation_wanted(self) -> bool:
        return self.formation


def test_only_the_messages_someone_subscribes_to_are_built() -> None:
    loop, bus = BigLoop(), _Watched({5, 17, 33}, formation=False)
    sup = Supervisor(loop, bus, LoopSettings(tick_hz=20.0, publish_hz=10.0))
    states = _grid_states(loop, 1.0)
    sup.publish(loop.controller.step(1.0, states), states)
    sup.publish_next()
    assert [p["sysid"] for p in bus.states] == [5, 17, 33]
    assert bus.asked == list(loop.scenario.sysids)  # asked once a period, at its tick
    assert not bus.formations
    # Nobody reads the formation, yet the live metrics follow every vehicle.
    assert sup.live.snapshot()["min_separation_m"]["uav_uav"] == 120.0
    # Someone subscribes to everything: the next period is whole again, the same
    # payloads as a bus that always had a subscriber.
    bus.wanted, bus.formation = set(loop.scenario.sysids), True
    loop.t_s = 1.1
    sup.publish(loop.controller.step(1.1, states), states)
    sup.close()
    whole = FakeBus()
    always = Supervisor(loop, whole, LoopSettings(tick_hz=20.0, publish_hz=10.0))
    always.publish(loop.controller.step(1.1, states), states)
    always.close()
    assert bus.states[3:] == whole.states and len(whole.states) == 40
    assert bus.formations == whole.formations
