"""Integration: a signed run under attack from a forged-setpoint socket.

paper-s1 in lockstep with ``signing_key_file``: every sim-vehicle verifies,
the manager signs everything it sends. Each tick an attacker on loopback
sends every vehicle an unsigned, a wrongly signed and a replayed
SET_POSITION_TARGET_LOCAL_NED (a slow hard turn). The vehicles refuse and
count them (STATUSTEXT ``Sig refused: unsigned U bad B replay R``, forwarded
by the manager as ``signing_refused`` events), the formation keeps its
errors, and the hex key is in no file of the run directory.
"""

from __future__ import annotations

import json
import math
import re
import socket
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from mavform.outputs.files import TIMESERIES_COLUMNS
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.keyfile import generate_key_file, load_key_file

D_MIN_M = 50.0
DURATION_S = 40.0
TURN = TIMESERIES_COLUMNS.index("turn_rate_rps")
SIG_TEXT = re.compile(r"Sig refused: unsigned (\d+) bad (\d+) replay (\d+)")


def _forged(sysid: int, key: bytes | None, timestamp: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
    msg = mav.set_position_target_local_ned_encode(
        0, sysid, 1, mavlink2.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, 6.0, 0, 0, 0, 0, 0, 0, 0.5
    )
    return bytes(msg.pack(mav))


def _captured_signed_setpoint(tlog: Path) -> bytes | None:
    """A genuine signed setpoint the manager sent (from the tlog on disk): to replay."""
    try:
        data = tlog.read_bytes()
    except OSError:
        return None
    pos = 0
    found = None
    while pos + 8 + 12 <= len(data):
        pos += 8
        if data[pos] != 0xFD:
            return found
        length = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        frame = data[pos : pos + length]
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if frame[5] == 255 and msgid == 84 and frame[2] & 1:
            found = bytes(frame)
        pos += length
    return found


def test_forged_setpoints_refused_counted_formation_kept(tmp_path: Path) -> None:
    key_path = tmp_path / "fleet.key"
    generate_key_file(key_path)
    hex_key = key_path.read_text().strip()
    wrong_key = bytes(32)
    assert load_key_file(key_path).reveal() != wrong_key
    out = tmp_path / "run"
    sent = {"unsigned": 0, "bad": 0, "replay": 0}
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.bind(("127.0.0.1", 0))
    ports: dict[int, int] = {}
    ticks = [0]

    def attack() -> bool:
        ticks[0] += 1
        if not ports:
            try:
                procs = json.loads((out / "processes.json").read_text())["processes"]
            except (OSError, ValueError):
                return False
            ports.update({p["sysid"]: p["port"] for p in procs if p["sysid"]})
        if ticks[0] % 2:
            return False
        for sysid, port in ports.items():
            frames = [("unsigned", _forged(sysid, None, 0))]
            frames.append(("bad", _forged(sysid, wrong_key, 10**12 + ticks[0])))
            replay = _captured_signed_setpoint(out / f"vehicle-{sysid}.tlog")
            if replay is not None:
                frames.append(("replay", replay))
            for kind, frame in frames:
                attacker.sendto(frame, ("127.0.0.1", port))
                sent[kind] += 1
        return False

    try:
        m = run_scenario(
            load_scenario("paper-s1"),
            out,
            RunOptions(duration_s=DURATION_S, signing_key_file=key_path, make_plots=False),
            should_stop=attack,
        )
    finally:
        attacker.close()
    assert sent["unsigned"] > 100 and sent["bad"] > 100 and sent["replay"] > 50
    # the formation kept its errors and its spacing: at 40 s it is still closing the start
    # offset, as unattacked (default law, in-process without attack: 1.22 m and 0.67 m;
    # attacked over MAVLink: 1.27 m for follower 2; under the paper's law 0.56 and 0.64 m)
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 2.0, (sysid, f)
    assert m["vehicles_lost"] == []
    # the vehicles' own counts, reported by STATUSTEXT and forwarded as events
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines() if x]
    last: dict[int, tuple[int, int, int]] = {}
    for e in events:
        if e["event"] == "signing_refused":
            match = SIG_TEXT.search(e["text"])
            assert match, e
            last[e["sysid"]] = tuple(int(g) for g in match.groups())  # type: ignore[assignment]
    assert sorted(last) == [1, 2, 3]
    # every participant, the signed traffic source included, answered every step
    assert not [e for e in events if e["event"] == "missed_step"]
    per_vehicle = {k: v // 3 for k, v in sent.items()}
    for sysid, (unsigned, bad, replay) in last.items():
        # reports are rate-limited (5 s): the last one covers all but the final seconds
        assert 0.7 * per_vehicle["unsigned"] <= unsigned <= per_vehicle["unsigned"], sysid
        assert 0.7 * per_vehicle["bad"] <= bad <= per_vehicle["bad"], sysid
        assert 0.7 * per_vehicle["replay"] <= replay <= per_vehicle["replay"], sysid
    # the forged 0.5 rad/s turn was never flown: the turn rates are the formation's own
    # (default law, unattacked in-process: |turn rate| <= 0.127 rad/s after 5 s, the rejoin
    # of the start offset; the paper's law: 0.0099 rad/s)
    rows = [r.split(",") for r in (out / "timeseries.csv").read_text().splitlines()[1:]]
    late = [r for r in rows if float(r[0]) > 5.0]
    assert late and all(abs(float(r[TURN])) < 0.2 for r in late)
    # the key is in no file of the run (CSV, tlogs, events, logs, metrics, processes.json)
    secret = load_key_file(key_path).reveal()
    for path in out.rglob("*"):
        if path.is_file():
            blob = path.read_bytes()
            assert hex_key.encode() not in blob.lower(), path
            assert secret not in blob, path
