"""FormationController: commands for all, missing states, avoiding UAVs, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mavform.laws.controller import FormationController, dead_reckon
from mavform.laws.geometry import wrap_angle_rad
from mavform.laws.signals import Obstacle, VehicleState
from mavform.scenario.loader import load_scenario


def state(sysid: int, n: float, e: float, psi: float = 0.0, v: float = 10.0, w: float = 0.0):
    return VehicleState(sysid, 0.0, n, e, 0.0, psi, v, w, 0.0)


def paper_states() -> dict[int, VehicleState]:
    return {1: state(1, 0, 0), 2: state(2, -100, -100), 3: state(3, -100, 100)}


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_leader_flies_its_arc_and_followers_get_commands(law: str) -> None:
    c = FormationController(load_scenario("paper-s1").with_law(law))
    out = c.step(0.0, paper_states())
    assert set(out.commands) == {1, 2, 3} and set(out.diagnostics) == {2, 3}
    assert out.commands[1].speed_mps == 10.0
    assert out.commands[1].turn_rate_rps == pytest.approx(math.radians(0.5))
    d = out.diagnostics[2]
    assert d.status == "ok" and d.e_f_m == pytest.approx(10.0) and abs(d.e_l_m) < 1e-9
    assert d.v_star_mps < 10.0  # D ahead of the slot: slow down
    assert not d.avoidance_active and d.against is None


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_missing_and_bad_states_are_handled(law: str) -> None:
    c = FormationController(load_scenario("paper-s1").with_law(law))
    states = paper_states()
    del states[1]
    states[3] = VehicleState(3, 0.0, math.nan, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0)
    out = c.step(0.0, states)
    assert set(out.commands) == {1, 2, 3}
    assert out.diagnostics[2].status == "no_leader" and math.isnan(out.diagnostics[2].e_f_m)
    assert out.diagnostics[3].status == "no_state"
    assert all(math.isfinite(cmd.speed_mps) for cmd in out.commands.values())
    assert all(math.isfinite(cmd.turn_rate_rps) for cmd in out.commands.values())


@pytest.mark.parametrize("kernel", ["scalar", "vector"])
def test_a_follower_without_a_state_feeds_no_force_to_its_avoidance(kernel: str) -> None:
    """Found by the real-time test: follower 3's first state arrived a tick late; its
    missing position counted as (0, 0), 1 m from the leader, and charged the
    impedance filter, so it turned away at up to 1.5 rad/s for 7 s from 142 m."""
    c = FormationController(load_scenario("paper-s1"), kernel=kernel)  # type: ignore[arg-type]
    states = paper_states()
    first = c.step(0.0, {1: states[1], 2: states[2]})  # vehicle 3 not heard yet
    assert first.diagnostics[3].status == "no_state"
    for k in range(1, 20):
        out = c.step(0.05 * k, paper_states())
        d = out.diagnostics[3]
        assert not d.avoidance_active and d.omega_v_rps == 0.0 and d.v_v_mps == 0.0, (k, d)


def test_followers_avoid_each_other_and_traffic() -> None:
    # The paper law: eq 9-13 repel followers from each other and from traffic.
    c = FormationController(load_scenario("paper-s1").with_law("paper"))
    states = {1: state(1, 0, 0), 2: state(2, -100, -30), 3: state(3, -100, 30)}
    for k in range(10):
        out = c.step(0.05 * k, states)
    d2, d3 = out.diagnostics[2], out.diagnostics[3]
    assert d2.avoidance_active and d2.against == "uav-3" and d2.omega_v_rps < 0.0
    assert d3.avoidance_active and d3.against == "uav-2" and d3.omega_v_rps > 0.0
    c = FormationController(load_scenario("paper-s1").with_law("paper"))
    traffic = [Obstacle("traffic-abc", "traffic", -60.0, -110.0)]
    for k in range(10):
        out = c.step(0.05 * k, paper_states(), traffic)
    assert out.diagnostics[2].against == "traffic-abc"
    assert not out.diagnostics[3].avoidance_active


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_no_avoidance_option(law: str) -> None:
    c = FormationController(load_scenario("paper-s1").with_law(law), avoidance=False)
    states = {1: state(1, 0, 0), 2: state(2, -100, -30), 3: state(3, -100, 30)}
    out = c.step(0.0, states)
    assert not out.diagnostics[2].avoidance_active and out.diagnostics[2].omega_v_rps == 0.0


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_deterministic(law: str) -> None:
    outs = []
    for _ in range(2):
        c = FormationController(load_scenario("paper-s1").with_law(law))
        outs.append([c.step(0.05 * k, paper_states()) for k in range(20)])
    assert outs[0] == outs[1]


def test_dead_reckon_is_consistent_along_the_arc() -> None:
    s = VehicleState(7, 1.0, 10.0, -5.0, 0.0, 0.3, 12.0, 0.05, 0.1)
    a = dead_reckon(dead_reckon(s, 4.0), 9.0)
    b = dead_reckon(s, 9.0)
    assert (a.north_m, a.east_m, a.heading_rad) == pytest.approx(
        (b.north_m, b.east_m, b.heading_rad)
    )
    straight = dead_reckon(VehicleState(7, 0.0, 0.0, 0.0, 0.0, math.pi / 2, 10.0, 0.0, 0.0), 3.0)
    assert (straight.north_m, straight.east_m) == pytest.approx((0.0, 30.0), abs=1e-9)
    assert dead_reckon(s, 1.0) is s


def test_dead_reckon_wraps_as_numpy_does_bit_for_bit() -> None:
    # The heading is wrapped on floats, with the record built directly: the same bits as
    # dataclasses.replace with the numpy wrap (wrap_angle_rad), across the +-pi seam.
    rng = np.random.default_rng(11)
    headings = [-math.pi, math.pi, 0.0, -0.0, math.pi - 1e-15, -math.pi + 1e-15]
    headings += [float(x) for x in rng.uniform(-4.0, 4.0, 200)]
    for k, psi in enumerate(headings):
        w = (0.0, 1e-12, -0.3, 0.05, float(rng.normal(0.0, 0.2)))[k % 5]
        s = VehicleState(k, 1.0, 100.0 * k, -7.0, -50.0, psi, 11.0, w, 0.2)
        t_s = 1.0 + float(rng.uniform(-0.5, 3.0))
        got = dead_reckon(s, t_s)
        dt = t_s - s.time_s
        psi1 = psi + w * dt
        if abs(w * dt) > 1e-9:
            dn = s.speed_mps / w * (math.sin(psi1) - math.sin(psi))
            de = s.speed_mps / w * (math.cos(psi) - math.cos(psi1))
        else:
            dn, de = s.speed_mps * dt * math.cos(psi), s.speed_mps * dt * math.sin(psi)
        want = dataclasses.replace(
            s,
            time_s=t_s,
            north_m=s.north_m + dn,
            east_m=s.east_m + de,
            heading_rad=float(wrap_angle_rad(psi1)),
        )
        assert got == want and type(got.heading_rad) is float
        assert math.copysign(1.0, got.heading_rad) == math.copysign(1.0, want.heading_rad)


def _fly(c: FormationController, s, seconds: float, t0: float = 0.0, fleet=None, traffic=()):
    """Close the loop on exact unicycles; return the last output and the fleet."""
    from mavform.running.inprocess import UnicycleFleet

    sysids = s.sysids
    if fleet is None:
        starts = []
        for sid in sysids:
            st = s.start_of(sid)
            starts.append((st.north_m, st.east_m, math.radians(st.heading_deg), 10.0))
        fleet = UnicycleFleet(starts, dt_s=c.nominal_dt_s)
    out = None
    for k in range(round(seconds / c.nominal_dt_s)):
        t = t0 + k * c.nominal_dt_s
        states = {
            sid: VehicleState(
                sid,
                t,
                float(fleet.north_m[i]),
                float(fleet.east_m[i]),
                0.0,
                float(fleet.heading_rad[i]),
                float(fleet.airspeed_mps[i]),
                float(fleet.turn_rate_rps[i]),
                0.0,
            )
            for i, sid in enumerate(sysids)
        }
        out = c.step(t, states, traffic)
        fleet.command_velocity_all(
            [out.commands[x].speed_mps for x in sysids],
            [out.commands[x].turn_rate_rps for x in sysids],
        )
        fleet.step()
    return out, fleet


@pytest.mark.parametrize("kernel", ["scalar", "vector", "protected"])
def test_set_slot_moves_the_follower_to_its_new_slot(kernel: str) -> None:
    s = load_scenario("paper-s1").with_avoidance(False)
    if kernel == "protected":
        kernel = "auto"
    else:
        s = s.with_law("paper")  # the kernels are the paper law's
    c = FormationController(s, kernel=kernel)
    out, fleet = _fly(c, s, 60.0)
    assert abs(out.diagnostics[2].e_f_m) < 1.0 and abs(out.diagnostics[2].e_l_m) < 1.0
    c.set_slot(2, -60.0, -150.0)
    assert c.slot_of(2) == (-60.0, -150.0) and c.slot_of(3) == (-100.0, 100.0)
    out, _ = _fly(c, s, 1.0, t0=60.0, fleet=fleet)
    first = math.hypot(out.diagnostics[2].e_f_m, out.diagnostics[2].e_l_m)
    assert first > 30.0  # the errors are now relative to the new slot
    out, _ = _fly(c, s, 80.0, t0=61.0, fleet=fleet)
    d2, d3 = out.diagnostics[2], out.diagnostics[3]
    assert math.hypot(d2.e_f_m, d2.e_l_m) < 0.05 * first
    assert abs(d3.e_f_m) < 1.0 and abs(d3.e_l_m) < 1.0  # the other follower is unaffected


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_set_slot_validates_and_resets_the_integrators(law: str) -> None:
    s = load_scenario("paper-s1").with_avoidance(False).with_law(law)
    c = FormationController(s, kernel="scalar")
    for bad in [(9, -50.0, 0.0), (1, -50.0, 0.0), (2, math.nan, 0.0), (2, 0.0, math.inf)]:
        with pytest.raises(ValueError):
            c.set_slot(*bad)
    with pytest.raises(ValueError):
        c.set_slot(2, "far", 0.0)  # type: ignore[arg-type]
    assert c.slot_of(2) == (-100.0, -100.0)  # a refused change changes nothing
    # Integrators wound up on a constant error: a slot change zeroes them, so the
    # command right after equals that of a fresh controller given the same slot.
    states = {1: state(1, 0, 0), 2: state(2, -130, -90), 3: state(3, -100, 100)}
    for k in range(40):
        c.step(0.05 * k, states)
    c.set_slot(2, -120.0, -95.0)
    fresh = FormationController(s, kernel="scalar")
    fresh.set_slot(2, -120.0, -95.0)
    a, b = c.step(2.0, states), fresh.step(2.0, states)
    assert a.commands[2] == b.commands[2]
    assert a.commands[3] != b.commands[3]  # follower 3 kept its integrators


def test_scalar_and_vector_kernels_agree() -> None:
    s = load_scenario("threat-obstacle").with_law("paper")  # the kernels are the paper law's
    runs = {}
    for kernel in ("scalar", "vector"):
        c = FormationController(s, kernel=kernel)
        traffic = [Obstacle("traffic-x", "traffic", 300.0, 80.0)]
        out, fleet = _fly(c, s, 40.0, traffic=traffic)
        states = {1: state(1, 0, 0), 3: state(3, -100, 100)}  # 2 lost, 3's leader is 1
        missing = c.step(40.05, states, traffic)
        runs[kernel] = (out, fleet.north_m.copy(), missing)
    (a, na, ma), (b, nb, mb) = runs["scalar"], runs["vector"]
    assert any(d.avoidance_active for d in a.diagnostics.values())
    assert na == pytest.approx(nb, abs=1e-6)
    for out_a, out_b in ((a, b), (ma, mb)):
        for sid in out_a.commands:
            assert out_a.commands[sid].speed_mps == pytest.approx(out_b.commands[sid].speed_mps)
            ta, tb = out_a.commands[sid].turn_rate_rps, out_b.commands[sid].turn_rate_rps
            assert ta == pytest.approx(tb, abs=1e-12)
        for sid, da in out_a.diagnostics.items():
            db = out_b.diagnostics[sid]
            assert (da.status, da.against, da.avoidance_active, da.saturated) == (
                db.status,
                db.against,
                db.avoidance_active,
                db.saturated,
            )
            assert da.closest_m == pytest.approx(db.closest_m)


def test_unknown_kernel_is_refused() -> None:
    with pytest.raises(ValueError):
        FormationController(load_scenario("paper-s1"), kernel="gpu")  # type: ignore[arg-type]
