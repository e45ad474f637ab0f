"""The mission protocol, AUTO and RTL navigation and the battery, without sockets.

A VehicleHost with the real Fleet is driven with a GCS codec's frames and
stepped in simulation time (both dialects): upload with retries, out-of-order
items, refusals and the protocol timeout; download and clear of the three
plan types; AUTO flying a plan's waypoints in order and loitering at its end
(PX4) or returning home (ArduPlane); RTL; the battery draining with throttle
and its failsafe (and its config errors); the navigation laws.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m

from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.geodesy import LocalFrame
from mavlayer.modes import FlightMode, PlaneMode
from sim_vehicle import cli
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.guidance import leg_passed, line_turn_rate_rps
from sim_vehicle.endpoint import battery
from sim_vehicle.endpoint.battery import BatteryConfig, BatteryError
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.mission_items import MissionItem, check_item
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()
SYSID = 7
HOME = (47.0, 8.0, 400.0)
FRAME = LocalFrame(*HOME)
CUSTOM = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Gcs:
    """A GCS talking to one hosted vehicle through the host's datagram seam."""

    def __init__(
        self,
        autopilot: str = "px4",
        start: InitialState | None = None,
        battery_config: BatteryConfig | None = None,
    ) -> None:
        self.fleet = Fleet(CONFIG, [start or InitialState()])
        ident = VehicleIdentity(SYSID, *HOME)
        params = [params_for_config(CONFIG, autopilot=autopilot)]
        self.host = VehicleHost(
            self.fleet, [ident], params=params, autopilot=autopilot, battery=battery_config
        )
        self.codec = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(255, 190)
        self.ep.add_peer(ADDR)

    @property
    def ep(self):  # type: ignore[no-untyped-def]
        return self.host.endpoints[0]

    def send(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        self.host.handle_datagram(self.codec.encode(msg), ADDR)
        return self.take()

    def take(self) -> list[MAVLinkMessage]:
        return [x for frame, _ in self.ep.take_outbox() for x in self.rx.decode(frame)]

    def step(self, t_ms: int) -> list[MAVLinkMessage]:
        self.host.step_to_ms(t_ms)
        return self.take()

    def command(self, command: int, *params: float) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        msg = self.codec.mav.command_long_encode(SYSID, 1, command, 0, *p)
        (answer,) = [x for x in self.send(msg) if x.get_type() == "COMMAND_ACK"]
        return int(answer.result)

    def item(self, seq: int, kind: int, it: MissionItem) -> MAVLinkMessage:
        return self.codec.mav.mission_item_int_encode(
            SYSID, 1, seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z, kind
        )

    def upload(self, items: list[MissionItem], kind: int = m.MAV_MISSION_TYPE_MISSION) -> int:
        """The whole upload, answering each request; the final MISSION_ACK's result."""
        out = self.send(self.codec.mav.mission_count_encode(SYSID, 1, len(items), kind))
        for _ in range(len(items) + 1):
            acks = _of(out, "MISSION_ACK")
            if acks:
                assert acks[0].mission_type == kind
                return int(acks[0].type)
            (req,) = _of(out, "MISSION_REQUEST_INT")
            assert req.mission_type == kind and req.target_system == 255
            out = self.send(self.item(req.seq, kind, items[req.seq]))
        raise AssertionError("upload did not finish")

    def download(self, kind: int = m.MAV_MISSION_TYPE_MISSION) -> list[MAVLinkMessage]:
        out = self.send(self.codec.mav.mission_request_list_encode(SYSID, 1, kind))
        (count,) = _of(out, "MISSION_COUNT")
        assert count.mission_type == kind
        items = []
        for seq in range(count.count):
            (item,) = _of(
                self.send(self.codec.mav.mission_request_int_encode(SYSID, 1, seq, kind)),
                "MISSION_ITEM_INT",
            )
            items.append(item)
        self.send(self.codec.mav.mission_ack_encode(SYSID, 1, m.MAV_MISSION_ACCEPTED, kind))
        return items


def _of(msgs: list[MAVLinkMessage], msg_type: str) -> list[MAVLinkMessage]:
    return [x for x in msgs if x.get_type() == msg_type]


def waypoint(north_m: float, east_m: float, command: int = m.MAV_CMD_NAV_WAYPOINT) -> MissionItem:
    lat, lon, _alt = FRAME.to_geodetic(north_m, east_m, 0.0)
    return MissionItem(
        command,
        m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        (0.0, 0.0, 0.0, 0.0),
        round(float(lat) * 1e7),
        round(float(lon) * 1e7),
        50.0,
    )


def fence_vertex(north_m: float, east_m: float) -> MissionItem:
    item = waypoint(north_m, east_m, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
    return MissionItem(item.command, item.frame, (4.0, 0.0, 0.0, 0.0), item.x, item.y, 0.0)


PLAN = [waypoint(300.0, 0.0), waypoint(300.0, 300.0), waypoint(0.0, 300.0)]
"""A clockwise square's three corners from home (the vehicle starts at home heading north)."""


# --- the protocol ---------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_empty_plans_answer_count_zero_or_home(autopilot: str) -> None:
    gcs = Gcs(autopilot)
    for kind in (m.MAV_MISSION_TYPE_MISSION, m.MAV_MISSION_TYPE_FENCE, m.MAV_MISSION_TYPE_RALLY):
        items = gcs.download(kind)
        if autopilot == "ardupilot" and kind == m.MAV_MISSION_TYPE_MISSION:
            (home,) = items  # ArduPilot's item 0 is home
            assert (home.x, home.y) == (470_000_000, 80_000_000)
        else:
            assert items == []


def test_upload_download_clear_each_type_round_trips() -> None:
    gcs = Gcs()
    fence = [fence_vertex(500.0 * math.cos(a), 500.0 * math.sin(a)) for a in (0, 1.6, 3.2, 4.8)]
    rally = [waypoint(-200.0, 0.0, m.MAV_CMD_NAV_RALLY_POINT)]
    plans = {
        m.MAV_MISSION_TYPE_MISSION: PLAN,
        m.MAV_MISSION_TYPE_FENCE: fence,
        m.MAV_MISSION_TYPE_RALLY: rally,
    }
    for kind, items in plans.items():
        assert gcs.upload(items, kind) == m.MAV_MISSION_ACCEPTED
    for kind, items in plans.items():
        got = gcs.download(kind)
        assert [(x.command, x.x, x.y, x.z, x.frame) for x in got] == [
            (i.command, i.x, i.y, i.z, i.frame) for i in items
        ]
        assert all(x.mission_type == kind for x in got)
    ack = _of(gcs.send(gcs.codec.mav.mission_clear_all_encode(SYSID, 1, 1)), "MISSION_ACK")
    assert ack[0].type == m.MAV_MISSION_ACCEPTED and ack[0].mission_type == 1
    assert gcs.download(m.MAV_MISSION_TYPE_FENCE) == []
    assert len(gcs.download(m.MAV_MISSION_TYPE_MISSION)) == 3  # the others kept
    gcs.send(gcs.codec.mav.mission_clear_all_encode(SYSID, 1, m.MAV_MISSION_TYPE_ALL))
    assert gcs.download(m.MAV_MISSION_TYPE_MISSION) == gcs.download(2) == []


def test_upload_retries_refuses_and_times_out_in_simulation_time() -> None:
    gcs = Gcs()
    out = gcs.send(gcs.codec.mav.mission_count_encode(SYSID, 1, 2, 0))
    assert [r.seq for r in _of(out, "MISSION_REQUEST_INT")] == [0]
    # Unanswered: PX4 asks again every 250 ms.
    requests = _of(gcs.step(1010), "MISSION_REQUEST_INT")
    assert [r.seq for r in requests] == [0, 0, 0, 0]
    # An item out of order is dropped and the expected one asked for.
    out = gcs.send(gcs.item(1, 0, PLAN[1]))
    assert [r.seq for r in _of(out, "MISSION_REQUEST_INT")] == [0]
    out = gcs.send(gcs.item(0, 0, PLAN[0]))
    assert [r.seq for r in _of(out, "MISSION_REQUEST_INT")] == [1]
    # Silence for 5 s: cancelled, the old (empty) plan kept.
    out = gcs.step(6100)
    (ack,) = _of(out, "MISSION_ACK")
    assert ack.type == m.MAV_MISSION_OPERATION_CANCELLED
    assert any("timed out" in str(t.text) for t in _of(out, "STATUSTEXT"))
    assert gcs.download() == []
    # Refusals: an unsupported command, a local frame, too many items.
    bad = MissionItem(m.MAV_CMD_DO_JUMP, m.MAV_FRAME_MISSION, (0.0, 1.0, 0.0, 0.0), 0, 0, 0.0)
    assert gcs.upload([bad]) == m.MAV_MISSION_UNSUPPORTED
    local = MissionItem(m.MAV_CMD_NAV_WAYPOINT, m.MAV_FRAME_LOCAL_NED, (0.0,) * 4, 1, 1, 0.0)
    assert gcs.upload([local]) == m.MAV_MISSION_UNSUPPORTED_FRAME
    (ack,) = _of(gcs.send(gcs.codec.mav.mission_count_encode(SYSID, 1, 501, 0)), "MISSION_ACK")
    assert ack.type == m.MAV_MISSION_NO_SPACE


def test_ardupilot_retries_every_second() -> None:
    gcs = Gcs("ardupilot")
    gcs.send(gcs.codec.mav.mission_count_encode(SYSID, 1, 1, 0))
    assert len(_of(gcs.step(3050), "MISSION_REQUEST_INT")) == 3
    (ack,) = _of(gcs.step(8100), "MISSION_ACK")  # 8 s without progress
    assert ack.type == m.MAV_MISSION_OPERATION_CANCELLED


def test_check_item() -> None:
    assert check_item(0, PLAN[0]) == m.MAV_MISSION_ACCEPTED
    assert check_item(1, PLAN[0]) == m.MAV_MISSION_UNSUPPORTED  # a waypoint is no fence item
    off = MissionItem(16, 6, (0.0,) * 4, 950_000_000, 0, 0.0)
    assert check_item(0, off) == m.MAV_MISSION_INVALID_PARAM5_X


# --- flying it ------------------------------------------------------------------------------


def _position(gcs: Gcs) -> tuple[float, float]:
    return float(gcs.fleet.north_m[0]), float(gcs.fleet.east_m[0])


def test_px4_auto_flies_the_waypoints_in_order_then_loiters_at_the_last() -> None:
    gcs = Gcs()
    assert gcs.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 4) == m.MAV_RESULT_DENIED  # no plan
    assert gcs.upload(PLAN) == m.MAV_MISSION_ACCEPTED
    assert gcs.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 4) == m.MAV_RESULT_ACCEPTED
    assert gcs.ep.mode is FlightMode.MISSION
    reached: list[int] = []
    states: list[int] = []
    for t in range(1000, 140_001, 1000):
        out = gcs.step(t)
        reached += [x.seq for x in _of(out, "MISSION_ITEM_REACHED")]
        states += [x.mission_state for x in _of(out, "MISSION_CURRENT")]
    assert reached == [0, 1, 2]
    assert states[-1] == m.MISSION_STATE_COMPLETE
    assert gcs.ep.mode is FlightMode.MISSION  # PX4 stays in AUTO.MISSION, loitering
    # Loitering at the last corner (0, 300) at NAV_LOITER_RAD 100 m.
    distances = []
    for t in range(141_000, 181_001, 1000):
        gcs.step(t)
        n, e = _position(gcs)
        distances.append(math.hypot(n - 0.0, e - 300.0))
    assert all(95.0 < d < 105.0 for d in distances), distances  # measured 99.98..100.00 m


def test_ardupilot_auto_ends_in_rtl_and_circles_home() -> None:
    gcs = Gcs("ardupilot")
    assert gcs.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 10) == m.MAV_RESULT_FAILED  # no plan
    home = waypoint(0.0, 0.0)
    assert gcs.upload([home, *PLAN[:2]]) == m.MAV_MISSION_ACCEPTED
    assert gcs.command(m.MAV_CMD_MISSION_START, 0, 0) == m.MAV_RESULT_ACCEPTED
    assert gcs.ep.mode is PlaneMode.AUTO
    reached: list[int] = []
    texts: list[str] = []
    for t in range(1000, 120_001, 1000):
        out = gcs.step(t)
        reached += [x.seq for x in _of(out, "MISSION_ITEM_REACHED")]
        texts += [str(x.text) for x in _of(out, "STATUSTEXT")]
    assert reached == [1, 2]  # item 0 is home, never flown
    assert "Mission complete, changing mode to RTL" in texts
    assert gcs.ep.mode is PlaneMode.RTL
    for t in range(121_000, 200_001, 1000):
        gcs.step(t)
    assert 95.0 < math.hypot(*_position(gcs)) < 105.0  # measured 100.0 m (100.5 m joining)


def test_px4_rtl_and_loiter_commands_fly_home_and_circle() -> None:
    gcs = Gcs(start=InitialState(north_m=800.0, heading_rad=0.0))
    assert gcs.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == m.MAV_RESULT_ACCEPTED
    assert gcs.ep.mode is FlightMode.RTL
    hb = _of(gcs.step(100), "HEARTBEAT")
    assert FlightMode.from_custom_mode(hb[-1].custom_mode) is FlightMode.RTL
    assert hb[-1].base_mode & m.MAV_MODE_FLAG_AUTO_ENABLED  # QGroundControl shows "Return"
    distances = []
    for t in range(1000, 200_001, 1000):
        gcs.step(t)
        distances.append(math.hypot(*_position(gcs)))
    # measured 100.00..100.0004 m over the last minute
    assert distances[0] > 700.0 and all(95.0 < d < 105.0 for d in distances[-60:])
    assert gcs.command(m.MAV_CMD_NAV_LOITER_UNLIM) == m.MAV_RESULT_ACCEPTED
    assert gcs.ep.mode is FlightMode.LOITER


def test_mission_loiter_time_and_speed_items() -> None:
    gcs = Gcs()
    speed = MissionItem(
        m.MAV_CMD_DO_CHANGE_SPEED, m.MAV_FRAME_MISSION, (1.0, 15.0, -1.0, 0.0), 0, 0, 0.0
    )
    loiter = waypoint(300.0, 0.0, m.MAV_CMD_NAV_LOITER_TIME)
    loiter = MissionItem(
        loiter.command, loiter.frame, (20.0, 0.0, 60.0, 0.0), loiter.x, loiter.y, 50.0
    )
    assert gcs.upload([speed, loiter, waypoint(0.0, 0.0)]) == m.MAV_MISSION_ACCEPTED
    assert gcs.command(m.MAV_CMD_MISSION_START) == m.MAV_RESULT_ACCEPTED
    reached_at: dict[int, int] = {}
    for t in range(500, 120_001, 500):
        for x in _of(gcs.step(t), "MISSION_ITEM_REACHED"):
            reached_at.setdefault(x.seq, t)
        if t == 10_000:
            assert float(gcs.fleet.airspeed_mps[0]) > 14.0  # DO_CHANGE_SPEED 15 m/s
    assert set(reached_at) == {1, 2}
    # 300 m at 15 m/s is 20 s; then 20 s of loiter before the leg home starts.
    assert 15_000 <= reached_at[1] <= 25_000
    assert reached_at[2] - reached_at[1] >= 20_000 + 10_000


# --- the battery ----------------------------------------------------------------------------


def test_battery_drains_with_throttle() -> None:
    cfg = BatteryConfig()
    low, high = battery.BatteryState(), battery.BatteryState()
    for _ in range(600):
        battery.step(cfg, low, 0.3, 0.1)
        battery.step(cfg, high, 0.9, 0.1)
    assert high.consumed_mah > 3.0 * low.consumed_mah > 0.0
    assert cfg.cells * cfg.cell_empty_v < high.voltage_v < low.voltage_v < cfg.cells * 4.2
    # The paper's airframe at trim (throttle 0.5) empties the default pack in about 22 min.
    endurance_min = cfg.capacity_mah * 3.6 / battery.current_a(cfg, 0.5) / 60.0
    assert 20.0 < endurance_min < 25.0
    with pytest.raises(BatteryError):
        BatteryConfig(low_remaining=0.05, critical_remaining=0.1)


@pytest.mark.parametrize(("autopilot", "rtl_text"), [("px4", "Critical"), ("ardupilot", "is low")])
def test_low_battery_failsafe_returns_home(autopilot: str, rtl_text: str) -> None:
    gcs = Gcs(autopilot, battery_config=BatteryConfig(capacity_mah=40.0))
    texts: list[str] = []
    for t in range(1000, 20_001, 1000):
        texts += [str(x.text) for x in _of(gcs.step(t), "STATUSTEXT")]
    rtl = FlightMode.RTL if autopilot == "px4" else PlaneMode.RTL
    assert gcs.ep.mode is rtl
    assert any(rtl_text in text for text in texts), texts
    failsafe_texts = [t for t in texts if "attery" in t and not t.startswith("Mode")]
    assert len(failsafe_texts) == 2, texts  # low, critical: each once
    status = gcs.host.streams.build(gcs.ep, m.MAVLINK_MSG_ID_BATTERY_STATUS)
    assert status is not None and status.battery_remaining < 7
    assert status.charge_state >= m.MAV_BATTERY_CHARGE_STATE_CRITICAL


# --- the laws -------------------------------------------------------------------------------


def test_line_law_turns_toward_the_leg_and_follows_it() -> None:
    leg = ((0.0, 0.0), (0.0, 1000.0))  # due east
    assert line_turn_rate_rps(0.0, 100.0, math.pi / 2, *leg) == pytest.approx(0.0)
    assert line_turn_rate_rps(100.0, 100.0, math.pi / 2, *leg) > 0.0  # left of it: turn right
    assert line_turn_rate_rps(-100.0, 100.0, math.pi / 2, *leg) < 0.0
    assert leg_passed(0.0, 1001.0, *leg) and not leg_passed(50.0, 999.0, *leg)


def test_gcs_streams_off_in_lockstep_on_in_real_time() -> None:
    off = VehicleHost(
        Fleet(CONFIG, [InitialState()]), [VehicleIdentity(1, *HOME)], gcs_streams=False
    )
    on = VehicleHost(Fleet(CONFIG, [InitialState()]), [VehicleIdentity(1, *HOME)])
    names = ("GPS_RAW_INT", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "MISSION_CURRENT")
    assert all(off.endpoints[0].streams[n].interval_ms == 0 for n in names)
    assert [on.endpoints[0].streams[n].interval_ms for n in names] == [500, 2000, 1000, 1000]


def test_start_from_an_item_pause_and_set_current() -> None:
    gcs = Gcs()
    assert gcs.upload(PLAN) == m.MAV_MISSION_ACCEPTED
    assert gcs.command(m.MAV_CMD_DO_SET_MISSION_CURRENT, 7) == m.MAV_RESULT_DENIED
    assert gcs.command(m.MAV_CMD_MISSION_START, 2) == m.MAV_RESULT_ACCEPTED
    assert gcs.ep.mission.current == 2
    assert gcs.command(m.MAV_CMD_NAV_LOITER_UNLIM) == m.MAV_RESULT_ACCEPTED  # pause
    assert gcs.ep.mission.state == m.MISSION_STATE_PAUSED
    out = gcs.send(gcs.codec.mav.mission_set_current_encode(SYSID, 1, 1))
    (current,) = _of(out, "MISSION_CURRENT")
    assert current.seq == 1 and current.total == 3 and current.mission_mode == 2
    assert gcs.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 4) == m.MAV_RESULT_ACCEPTED
    reached: list[int] = []
    for t in range(1000, 90_001, 1000):
        reached += [x.seq for x in _of(gcs.step(t), "MISSION_ITEM_REACHED")]
    assert reached == [1, 2]  # resumed at the item set, not at the start


def test_unset_and_absurd_item_parameters_are_flown_safely() -> None:
    """NaN is MAVLink's "unset" (MAVSDK sends it); inf and huge values must not stop a step."""
    gcs = Gcs()
    nan, inf = math.nan, math.inf
    items = []
    for command, params in (
        (m.MAV_CMD_DO_CHANGE_SPEED, (nan, inf, nan, nan)),
        (m.MAV_CMD_NAV_WAYPOINT, (nan, nan, nan, nan)),
        (m.MAV_CMD_NAV_LOITER_TIME, (nan, 0.0, 1e-300, nan)),
        (m.MAV_CMD_NAV_LOITER_TURNS, (inf, 0.0, -inf, 0.0)),
    ):
        w = waypoint(100.0 * (len(items) + 1), 0.0, command)
        items.append(MissionItem(command, w.frame, params, w.x, w.y, nan))
    assert gcs.upload(items) == m.MAV_MISSION_ACCEPTED
    assert gcs.command(m.MAV_CMD_MISSION_START) == m.MAV_RESULT_ACCEPTED
    gcs.step(60_000)
    assert all(math.isfinite(v) for v in (*_position(gcs), float(gcs.fleet.airspeed_mps[0])))
    assert float(gcs.fleet.airspeed_mps[0]) <= 20.0 + 0.5  # inf clamped to FW_AIRSPD_MAX


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[battery]\ncapacity_mah = -5\n", "capacity, cell voltages"),
        ("[battery]\ncells = 2.5\n", "battery.cells has the wrong type"),
        ("[battery]\nvolts = 12\n", "unknown key volts"),
        ("[battery]\nlow_remaining = 0.05\ncritical_remaining = 0.1\n", "critical_remaining"),
    ],
)
def test_battery_config_errors_are_one_line_and_exit_2(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "vehicle.toml"
    config.write_text(text, encoding="utf-8")
    assert cli.main(["--sysid", "1", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sim-vehicle: error: ") and message in err
