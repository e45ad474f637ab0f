"""The strict scenario loader: bundled names, defaults, and one error per rejection class."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest

from mavform.scenario.loader import (
    ScenarioError,
    list_bundled,
    load_scenario,
    parse_scenario,
    scenario_from_dict,
)

BASE: dict[str, Any] = {
    "scenario": {"name": "t", "duration_s": 100.0},
    "leader": {
        "sysid": 1,
        "start": {"north_m": 0.0, "east_m": 0.0},
        "speed_mps": 10.0,
        "turn_rate_dps": 0.5,
    },
    "follower": [
        {
            "sysid": 2,
            "start": {"north_m": -100.0, "east_m": -100.0},
            "slot": {"forward_m": -100.0, "lateral_m": -100.0},
        },
        {
            "sysid": 3,
            "leader": 2,
            "start": {"north_m": -200.0, "east_m": -100.0},
            "slot": {"forward_m": -100.0, "lateral_m": 0.0},
        },
    ],
}


def with_(path: str, value: Any) -> dict[str, Any]:
    """BASE with the dotted ``path`` set (``follower.0.sysid``); value DELETE removes it."""
    data = copy.deepcopy(BASE)
    *parents, last = path.split(".")
    node: Any = data
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
    if value is DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


DELETE = object()


def test_bundled_scenarios_load() -> None:
    names = list_bundled()
    assert {
        "paper-s1",
        "paper-s2",
        "threat-obstacle",
        "threat-fault",
        "threat-head-on",
        "threat-leader",
        "threat-crossing",
    } <= set(names)
    for name in names:
        s = load_scenario(name)
        assert s.name == name
        # 200 s as in the paper; threat-obstacle 150 s; the head-on/leader/crossing 170 s.
        assert s.info.duration_s in (150.0, 170.0, 200.0)
        assert s.avoidance.law == "protected"  # the default: no file names a law


def test_paper_scenarios_carry_the_paper_data() -> None:
    s1, s2 = load_scenario("paper-s1"), load_scenario("paper-s2")
    assert s1.leader.speed_mps == 10.0 and s1.leader.turn_rate_dps == 0.5
    assert [(f.slot.forward_m, f.slot.lateral_m) for f in s1.followers] == [
        (-100.0, -100.0),
        (-100.0, 100.0),
    ]
    ob = s1.obstacles[0]
    assert ob.position_m(10.0) == pytest.approx((2070.0 - 200.0, 368.0 - 50.0))
    (fault,) = s2.faults
    assert (fault.sysid, fault.at_s, fault.actuator, fault.stuck_deg) == (3, 60.0, "aileron", 20.0)


def test_defaults_and_chains() -> None:
    s = scenario_from_dict(BASE)
    assert s.avoidance.d_max_m == 100.0 and s.avoidance.force_gain == pytest.approx(1e-3)
    assert s.outer_loop.control_point_m == 10.0 and s.inner_loop.mrac
    assert [f.leader for f in s.followers] == [1, 2]
    assert s.sysids == (1, 2, 3)
    assert not s.with_avoidance(False).avoidance.enabled and s.avoidance.enabled
    assert not s.with_mrac(False).inner_loop.mrac


def test_avoidance_law_and_protected_keys() -> None:
    s = scenario_from_dict(BASE)
    av = s.avoidance
    assert av.law == "protected" and av.horizon_s == 30.0 and av.margin_m == 10.0
    assert av.bank_limit_deg == 30.0 and av.damping_ratio == 1.0 and not av.core_members
    assert s.with_law("paper").avoidance.law == "paper" and s.avoidance.law == "protected"
    with pytest.raises(ScenarioError, match=r"avoidance\.law: unknown law 'fast'"):
        s.with_law("fast")
    keys = {
        "law": "paper",
        "horizon_s": 20.0,
        "member_horizon_s": 8.0,
        "margin_m": 15.0,
        "bank_limit_deg": 25.0,
        "speed_scale_mps": 0.5,
        "turn_scale_rps": 0.2,
        "damping_ratio": 0.7,
        "side_hold_m": 5.0,
        "core_members": True,
        "rejoin_intercept_deg": 20.0,
        "rejoin_turn_rate_dps": 5.0,
        "slot_rate_ratio": 0.3,
        "preview_s": 2.0,
        "reaction_s": 1.0,
        "leader_return_gain": 0.2,
        "traffic_max_speed_mps": 80.0,
        "traffic_coast_s": 3.0,
    }
    av = scenario_from_dict(with_("avoidance", keys)).avoidance
    assert {k: getattr(av, k) for k in keys} == keys
    k_d = av.protected_impedance.k_d
    assert k_d == pytest.approx(2 * 0.7 * math.sqrt(av.impedance.k_i * av.impedance.k_e))
    ob = scenario_from_dict(
        with_("obstacle", [{"start": {"north_m": 1.0, "east_m": 2.0}, "reported_from_s": 12.5}])
    ).obstacles[0]
    assert ob.reported_from_s == 12.5


def test_load_from_a_file(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    path.write_text(
        "[scenario]\nname='x'\nduration_s=5\n[leader]\nsysid=1\nspeed_mps=10\n"
        "start={north_m=0, east_m=0}\n[[follower]]\nsysid=2\n"
        "start={north_m=-10, east_m=0}\nslot={forward_m=-10, lateral_m=0}\n"
        "[avoidance]\nd_max_m=80\nimpedance={k_i=0.2}\n"
    )
    s = load_scenario(path)
    assert s.info.duration_s == 5.0 and s.avoidance.d_max_m == 80.0
    assert s.avoidance.impedance.k_i == 0.2 and s.leader.turn_rate_dps == 0.0


REJECTIONS = [
    ("unknown top key", with_("extra", {}), "extra: unknown key"),
    ("unknown nested", with_("avoidance.d_maxx_m", 3.0), "avoidance.d_maxx_m: unknown key"),
    ("unknown in start", with_("leader.start.alt", 1.0), "leader.start.alt: unknown key"),
    ("unknown impedance", with_("avoidance.impedance.k_x", 1.0), "avoidance.impedance.k_x"),
    ("wrong type", with_("leader.speed_mps", "fast"), "leader.speed_mps: expected a number"),
    ("bool as number", with_("scenario.duration_s", True), "scenario.duration_s: expected"),
    ("bool as int", with_("leader.sysid", True), "leader.sysid: expected an integer"),
    ("wrong bool", with_("avoidance.enabled", 1), "avoidance.enabled: expected true or false"),
    ("negative distance", with_("avoidance.d_max_m", -5.0), "avoidance.d_max_m: must be greater"),
    (
        "d_min >= d_max",
        with_("avoidance.d_min_m", 120.0),
        "avoidance.d_min_m: must be less than avoidance.d_max_m (100.0)",
    ),
    ("zero D", with_("outer_loop.control_point_m", 0.0), "outer_loop.control_point_m"),
    ("NaN", with_("follower.0.slot.forward_m", math.nan), "follower[0].slot.forward_m: must be"),
    ("inf", with_("leader.start.north_m", math.inf), "leader.start.north_m: must be finite"),
    ("duplicate sysid", with_("follower.1.sysid", 2), "follower[1].sysid: duplicate sysid 2"),
    ("sysid of leader", with_("follower.0.sysid", 1), "follower[0].sysid: duplicate sysid 1"),
    ("reserved sysid", with_("follower.0.sysid", 255), "follower[0].sysid: must be at most"),
    # 251..253 loaded before and then failed in sim-vehicle (1..250)
    ("sysid above 250", with_("follower.0.sysid", 251), "follower[0].sysid: must be at most 250"),
    ("no such leader", with_("follower.0.leader", 9), "follower[0].leader: no vehicle"),
    ("self leader", with_("follower.0.leader", 2), "follower[0].leader: a follower cannot"),
    ("cycle", with_("follower.0.leader", 3), "leader chain from sysid 2 forms a cycle"),
    ("missing section", with_("leader", DELETE), "leader: missing"),
    ("missing key", with_("follower.0.slot.lateral_m", DELETE), "follower[0].slot.lateral_m"),
    ("no followers", with_("follower", []), "follower: at least one"),
    (
        "fault on unknown sysid",
        with_("fault", [{"sysid": 7, "at_s": 1.0, "actuator": "rudder"}]),
        "fault[0].sysid: no vehicle with sysid 7",
    ),
    (
        "unknown actuator",
        with_("fault", [{"sysid": 2, "at_s": 1.0, "actuator": "flap"}]),
        "fault[0].actuator: unknown actuator 'flap'",
    ),
    (
        "negative fault time",
        with_("fault", [{"sysid": 2, "at_s": -1.0, "actuator": "rudder"}]),
        "fault[0].at_s: must be at least 0.0",
    ),
    ("obstacle not a table", with_("obstacle", [3]), "obstacle[0]: expected a table"),
    ("zero duration", with_("scenario.duration_s", 0.0), "scenario.duration_s"),
    ("speed band", with_("outer_loop.speed_max_ratio", 0.4), "outer_loop.speed_max_ratio"),
    ("unknown law", with_("avoidance.law", "fast"), "avoidance.law: unknown law 'fast'"),
    ("law not a string", with_("avoidance.law", 1), "avoidance.law: expected a string"),
    ("horizon", with_("avoidance.horizon_s", 0.0), "avoidance.horizon_s: must be greater"),
    ("bank limit", with_("avoidance.bank_limit_deg", 89.0), "avoidance.bank_limit_deg: must be"),
    ("margin", with_("avoidance.margin_m", -1.0), "avoidance.margin_m: must be at least"),
    ("misspelt key", with_("avoidance.horizon", 20.0), "avoidance.horizon: unknown key"),
    ("core_members", with_("avoidance.core_members", "yes"), "avoidance.core_members: expected"),
    (
        "report time",
        with_("obstacle", [{"start": {"north_m": 0.0, "east_m": 0.0}, "reported_from_s": -1.0}]),
        "obstacle[0].reported_from_s: must be at least 0.0",
    ),
]


@pytest.mark.parametrize(("case", "data", "message"), REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_rejections_name_the_key(case: str, data: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert message in str(info.value)


def test_bad_toml_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        parse_scenario("[scenario\nname=", "broken.toml")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("paper-s9")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ScenarioError):
        load_scenario(binary)


def test_nan_in_toml_text_is_rejected() -> None:
    text = (
        "[scenario]\nname='x'\nduration_s=5\n[leader]\nsysid=1\nspeed_mps=nan\n"
        "start={north_m=0, east_m=0}\n[[follower]]\nsysid=2\n"
        "start={north_m=-10, east_m=0}\nslot={forward_m=-10, lateral_m=0}\n"
    )
    with pytest.raises(ScenarioError, match=r"leader\.speed_mps: must be finite"):
        parse_scenario(text)
