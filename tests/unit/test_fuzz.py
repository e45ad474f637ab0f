"""tools.fuzz, socket-free share: the generator, the codec and vehicle targets, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import MavlinkCodec
from tools import fuzz
from tools.fuzz.cli import main as fuzz_main
from tools.fuzz.codec_target import CodecTarget
from tools.fuzz.targets import LazyTarget
from tools.fuzz.vehicle_target import VehicleTarget

SHARE = 2000


def _profile() -> object:
    return fuzz.Profile(1, 255, 190, fuzz.VEHICLE_TEMPLATES + fuzz.MANAGER_TEMPLATES)


def test_generator_is_deterministic_and_covers_every_category() -> None:
    a = fuzz.Generator(0, 1, _profile(), 1)
    b = fuzz.Generator(0, 1, _profile(), 1)
    c = fuzz.Generator(1, 1, _profile(), 1)
    sa = [a.next() for _ in range(1500)]
    assert sa == [b.next() for _ in range(1500)]
    assert sa != [c.next() for _ in range(1500)]
    assert {cat for cat, _ in sa} == {name for name, _ in fuzz.Generator.CATEGORIES}


def test_frames_are_real_mavlink_signed_and_unsigned() -> None:
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 8, 1479, 0, 0, 0, 1e9, 0, 0, 0, 0, 0, 0, math.nan
    )
    payload = msg.unpacker.pack(*fuzz.ordered_values(msg))
    signed = fuzz.frame_v2(
        msg.id,
        payload,
        sysid=255,
        compid=190,
        seq=0,
        crc_extra=msg.crc_extra,
        key=fuzz.FUZZ_KEY,
        timestamp=5,
    )
    wrong = fuzz.frame_v2(
        msg.id,
        payload,
        sysid=255,
        compid=190,
        seq=1,
        crc_extra=msg.crc_extra,
        key=fuzz.WRONG_KEY,
        timestamp=6,
    )
    plain = fuzz.frame_v2(msg.id, payload, sysid=255, compid=190, seq=2, crc_extra=msg.crc_extra)
    verifier = MavlinkCodec(1, 1, timestamp_fn=lambda: 0)
    verifier.setup_signing(fuzz.FUZZ_KEY)
    (decoded,) = verifier.decode(signed)
    assert decoded.vx == 1e9 and math.isnan(decoded.yaw_rate)
    assert verifier.decode(wrong) == []
    assert verifier.decode(plain) == []
    assert verifier.decode(signed) == []  # replay
    assert verifier.stats.signature_rejected == 3
    assert len(MavlinkCodec(1, 1).decode(plain)) == 1


@pytest.mark.parametrize("name", ["codec", "vehicle", "bridge"])
def test_bounded_share_survives(name: str) -> None:
    report = fuzz.run_target(name, SHARE, seed=0)
    assert report.inputs == SHARE
    assert report.crashes == 0, report.failures
    assert report.hangs == 0, report.failures
    assert report.invariant_failures == 0, report.failures
    # the generator reaches past the framing: many accepted, many refused
    assert report.accepted > SHARE // 5
    assert report.rejected > SHARE // 5


def test_vehicle_refuses_forged_and_keeps_flying() -> None:
    target = VehicleTarget()
    gen = fuzz.Generator(0, 9, target.profile, 1)
    start_ms = [h.time_ms for h in target.hosts]
    for _ in range(600):
        target.feed(gen.next()[1])
        assert target.check() is None
    signed_host = target.hosts[0] if target.hosts[0].endpoints[0].codec.signing_enabled else None
    assert signed_host is not None
    assert signed_host.endpoints[0].codec.stats.signature_rejected > 0
    assert all(h.time_ms > s for h, s in zip(target.hosts, start_ms, strict=True))


def test_harness_detects_crashes_and_bad_state(monkeypatch: pytest.MonkeyPatch) -> None:
    class Broken:
        profile = _profile()

        def __init__(self) -> None:
            self.n = 0

        def feed(self, data: bytes) -> bool:
            self.n += 1
            if self.n % 7 == 0:
                raise RuntimeError("boom")
            return True

        def check(self) -> str | None:
            return "state NaN" if self.n >= 50 else None

        def rejected(self) -> int:
            return 0

        def close(self) -> None:
            pass

    monkeypatch.setitem(fuzz.TARGET_FACTORIES, "broken", Broken)
    report = fuzz.run_target("broken", 200, seed=0)
    assert report.crashes >= 7
    assert report.invariant_failures == 1
    assert not report.ok
    assert "boom" in report.failures[0]["what"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=300))
def test_hypothesis_bytes_never_escape(data: bytes) -> None:
    codec_target = _CODEC
    vehicle_target = _VEHICLE
    codec_target.feed(data)
    vehicle_target.feed(b"\xfd" + data)
    vehicle_target.feed(data)
    assert codec_target.check() is None
    assert vehicle_target.check() is None


_CODEC = CodecTarget()
_VEHICLE = VehicleTarget()


def test_vehicle_survives_hostile_clock() -> None:
    """Step requests hours ahead: refused, counted, and the clock budget holds.

    No wall-clock limit here: a request that were followed would move the
    host's clock by hours of simulation time, which the target reports as a
    broken invariant (at most LOCKSTEP_MAX_JUMP_MS + one step per input).
    """
    report = fuzz.run_target("vehicle", 10, seed=0, clock_probe=True)
    assert report.inputs == 10
    assert report.crashes == 0 and report.hangs == 0, report.failures
    assert report.invariant_failures == 0, report.failures
    assert report.rejected > 0  # the far-ahead requests were refused and counted


def test_vehicle_target_catches_a_clock_jump(monkeypatch: pytest.MonkeyPatch) -> None:
    """The budget check can fail: a host whose clock leaps 20 s on one datagram."""
    target = VehicleTarget()
    for host in target.hosts:

        def leap(data: bytes, addr: tuple[str, int], host=host) -> None:  # type: ignore[no-untyped-def]
            host.time_ms += 20_000

        monkeypatch.setattr(host, "handle_datagram", leap)
    target.feed(b"")
    problem = target.check()
    assert problem is not None and "moved the clock" in problem


def test_missing_target_fails_the_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A registered target whose code is gone is a failure (exit 1), never a skip."""
    monkeypatch.setitem(fuzz.TARGET_FACTORIES, "ghost", LazyTarget("tools.fuzz.no_such", "Ghost"))
    out = tmp_path / "fuzz.json"
    code = fuzz_main(["--target", "ghost", "--count", "5", "--out", str(out)])
    assert code == 1
    result = json.loads(out.read_text())
    assert "ghost" in result["missing"] and result["targets"] == {}
    with pytest.raises(fuzz.TargetUnavailableError, match="no_such"):
        fuzz.run_target("ghost", 5, seed=0)
