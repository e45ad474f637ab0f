"""Benchmark: CPU share of one real-time ``sim-vehicle``; lockstep wall time per tick.

Starts ``sim-vehicle --sysid 1 --out 127.0.0.1:<port>`` as a child process,
receives (and decodes) its telemetry for ``--seconds`` of wall time as a GCS
would, then reads the child's user+system CPU time from
``/proc/<pid>/stat`` just before stopping it. The share is CPU seconds over
wall seconds (1.0 = one core). Writes ``tools/results/bench_vehicle.json``
and prints a table. Aim (issue 2): under 5% of one core.

``--lockstep-ticks N`` measures instead the vehicle's side of an end-to-end
lockstep run: a pymavlink-codec client drives one ``sim-vehicle --lockstep``
through N step requests of ``--tick-ms`` (50) as the manager does, one
datagram per tick (a SET_POSITION_TARGET_LOCAL_NED, a HEARTBEAT once a
second, then SYSTEM_TIME(0, T)), and waits for "done at T" each time,
decoding all telemetry. It reports wall time per tick (the manager's budget
for a 200 s, 3-vehicle scenario in < 4 s is < 1 ms per tick), the vehicle's
CPU per tick and datagrams per tick. Writes
``tools/results/bench_vehicle_lockstep.json``.

    python tools/bench_vehicle.py [--seconds 10]
    python tools/bench_vehicle.py --lockstep-ticks 4000 [--tick-ms 50]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import UdpEndpoint
from sim_vehicle.launch import VehicleLaunch, VehicleStart, vehicle_argv

RESULTS = Path(__file__).resolve().parent / "results" / "bench_vehicle.json"
LOCKSTEP_RESULTS = RESULTS.with_name("bench_vehicle_lockstep.json")
TICK_TIMEOUT_S = 5.0
SIM_VEHICLE = [sys.executable, "-m", "sim_vehicle.cli"]
"""A tick whose "done" has not come back after this long fails the benchmark."""


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
    return ticks / os.sysconf("SC_CLK_TCK")


def measure(seconds: float) -> dict[str, object]:
    """Run one vehicle for ``seconds`` and return the figures."""
    gcs = UdpEndpoint("127.0.0.1", 0)
    codec = MavlinkCodec(255, 190)
    host, port = gcs.address
    proc = subprocess.Popen(
        vehicle_argv(VehicleLaunch((VehicleStart(1),), outs=((host, port),)), SIM_VEHICLE),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        proc.stdout.readline()  # "listening on": the vehicle is up
        counts: Counter[str] = Counter()
        deadline = wall_s() + 15.0
        while not counts and wall_s() < deadline:  # wait for the first telemetry
            for data, _ in gcs.receive(0.1):
                counts.update(x.get_type() for x in codec.decode(data))
        cpu0, t0 = _cpu_s(proc.pid), wall_s()
        counts.clear()
        while wall_s() - t0 < seconds:
            for data, _ in gcs.receive(0.1):
                counts.update(x.get_type() for x in codec.decode(data))
        cpu1, t1 = _cpu_s(proc.pid), wall_s()
    finally:
        _stop(proc)
        gcs.close()
    wall = t1 - t0
    return {
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu1 - cpu0, 3),
        "cpu_share_of_one_core": round((cpu1 - cpu0) / wall, 4),
        "messages_per_s": {k: round(v / wall, 2) for k, v in sorted(counts.items())},
        "target_share": 0.05,
    }


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def measure_lockstep(ticks: int, tick_ms: int) -> dict[str, object]:
    """Drive one ``sim-vehicle --lockstep`` through ``ticks`` steps; return the figures."""
    gcs = UdpEndpoint("127.0.0.1", 0)
    codec = MavlinkCodec(255, 190)
    mav = codec.mav
    proc = subprocess.Popen(
        vehicle_argv(VehicleLaunch((VehicleStart(1),), lockstep=True), SIM_VEHICLE),
        stdout=subprocess.PIPE,
        text=True,
    )
    counts: Counter[str] = Counter()
    datagrams = 0
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # "sim-vehicle 1 listening on HOST:PORT"
        host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
        vehicle = (host, int(port))
        cpu0, t0 = _cpu_s(proc.pid), wall_s()
        slowest_s = 0.0
        for k in range(1, ticks + 1):
            t_ms = k * tick_ms
            frames = [
                codec.encode(
                    mav.set_position_target_local_ned_encode(
                        t_ms, 1, 1, 8, 1479, 0, 0, 0, 11.0, 0, 0, 0, 0, 0, 0, 0.02
                    )
                )
            ]
            if (t_ms - tick_ms) // 1000 != t_ms // 1000:
                frames.append(codec.encode(mav.heartbeat_encode(6, 8, 0, 0, 4)))
            frames.append(codec.encode(mav.system_time_encode(0, t_ms)))
            start = wall_s()
            gcs.send_to(b"".join(frames), vehicle)
            done = False
            while not done:
                if wall_s() - start > TICK_TIMEOUT_S:
                    raise RuntimeError(f"no 'done at {t_ms}' within {TICK_TIMEOUT_S} s")
                for data, _ in gcs.receive(0.5):
                    datagrams += 1
                    for msg in codec.decode(data):
                        counts[msg.get_type()] += 1
                        if msg.get_type() == "SYSTEM_TIME" and msg.time_unix_usec == 0:
                            done = done or msg.time_boot_ms >= t_ms
            slowest_s = max(slowest_s, wall_s() - start)
        cpu1, t1 = _cpu_s(proc.pid), wall_s()
    finally:
        _stop(proc)
        gcs.close()
    wall = t1 - t0
    return {
        "ticks": ticks,
        "tick_ms": tick_ms,
        "wall_s": round(wall, 3),
        "wall_ms_per_tick": round(1000.0 * wall / ticks, 4),
        "slowest_tick_ms": round(1000.0 * slowest_s, 3),
        "vehicle_cpu_ms_per_tick": round(1000.0 * (cpu1 - cpu0) / ticks, 4),
        "datagrams_per_tick": round(datagrams / ticks, 3),
        "messages_per_tick": {k: round(v / ticks, 3) for k, v in sorted(counts.items())},
        "target_ms_per_tick": 1.0,
    }


def _lockstep_table(result: dict[str, object]) -> None:
    print(f"{'figure':<28}{'value':>12}")
    for key in (
        "ticks",
        "wall_s",
        "wall_ms_per_tick",
        "slowest_tick_ms",
        "vehicle_cpu_ms_per_tick",
        "datagrams_per_tick",
    ):
        print(f"{key:<28}{result[key]:>12}")
    rates = result["messages_per_tick"]
    assert isinstance(rates, dict)
    for name, rate in rates.items():
        print(f"{'  ' + name + ' /tick':<28}{rate:>12}")
    print(f"wrote {LOCKSTEP_RESULTS}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--lockstep-ticks", type=int, default=0, help="lockstep mode: N ticks")
    parser.add_argument("--tick-ms", type=int, default=50, help="lockstep step size, ms")
    args = parser.parse_args(argv)
    if args.lockstep_ticks > 0:
        result = measure_lockstep(args.lockstep_ticks, args.tick_ms)
        LOCKSTEP_RESULTS.parent.mkdir(parents=True, exist_ok=True)
        LOCKSTEP_RESULTS.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        _lockstep_table(result)
        return 0
    result = measure(args.seconds)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"{'figure':<28}{'value':>12}")
    print(f"{'wall s':<28}{result['wall_s']:>12}")
    print(f"{'cpu s':<28}{result['cpu_s']:>12}")
    share = float(result["cpu_share_of_one_core"])  # type: ignore[arg-type]
    print(f"{'cpu share of one core':<28}{share:>11.1%}")
    rates = result["messages_per_s"]
    assert isinstance(rates, dict)
    for name, rate in rates.items():
        print(f"{'  ' + name + ' /s':<28}{rate:>12}")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
