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
import select
import signal
import statistics
import subprocess
import sys
from collections import Counter
from pathlib import Path

from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import Address, UdpEndpoint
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


def _launch_host(
    n_vehicles: int, vehicle_python: str
) -> tuple[subprocess.Popen[str], list[Address]]:
    """Start one ``sim-vehicle --lockstep`` hosting ``n_vehicles``; return it and their ports.

    The vehicles start 100 m apart on a line, heading north. The child runs
    with ``vehicle_python`` from ``/`` so that another tree's interpreter
    (for an A/B) imports its own installed packages, not this checkout's.
    """
    starts = tuple(VehicleStart(k + 1, north_m=0.0, east_m=100.0 * k) for k in range(n_vehicles))
    argv = vehicle_argv(
        VehicleLaunch(starts, lockstep=True), [vehicle_python, "-m", "sim_vehicle.cli"]
    )
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, cwd="/")
    assert proc.stdout is not None
    ports: list[Address] = []
    for _ in range(n_vehicles):
        line = proc.stdout.readline()  # "sim-vehicle SYSID listening on HOST:PORT"
        if not line:
            _stop(proc)
            raise RuntimeError("sim-vehicle ended before listening")
        host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
        ports.append((host, int(port)))
    return proc, ports


def measure_lockstep(
    ticks: int,
    tick_ms: int,
    n_vehicles: int = 1,
    vehicle_python: str = sys.executable,
    offboard: bool = False,
) -> dict[str, object]:
    """Drive one ``sim-vehicle --lockstep`` of ``n_vehicles`` through ``ticks`` steps.

    Each tick, as the manager does, each vehicle gets one datagram (a
    SET_POSITION_TARGET_LOCAL_NED, a HEARTBEAT once a second, then
    SYSTEM_TIME(0, T)); the tick ends when every vehicle's "done at T" is back.
    ``offboard`` arms each vehicle and switches it to OFFBOARD with the first
    tick's setpoint, as the manager does (its setpoint timeout is then watched).
    """
    # One client socket per vehicle, as the manager has: one socket's buffer would drop
    # datagrams when a few hundred vehicles answer at once.
    links = [UdpEndpoint("127.0.0.1", 0) for _ in range(n_vehicles)]
    codecs = [MavlinkCodec(255, 190) for _ in range(n_vehicles)]
    proc, vehicles = _launch_host(n_vehicles, vehicle_python)
    counts: Counter[str] = Counter()
    datagrams = 0
    try:
        by_fd = {link.fileno(): v for v, link in enumerate(links)}
        cpu0, t0 = _cpu_s(proc.pid), wall_s()
        slowest_s = 0.0
        for k in range(1, ticks + 1):
            t_ms = k * tick_ms
            start = wall_s()
            for v, (codec, vehicle) in enumerate(zip(codecs, vehicles, strict=True)):
                mav = codec.mav
                frames = [
                    codec.encode(
                        mav.set_position_target_local_ned_encode(
                            t_ms, v + 1, 1, 8, 1479, 0, 0, 0, 11.0, 0, 0, 0, 0, 0, 0, 0.02
                        )
                    )
                ]
                if (t_ms - tick_ms) // 1000 != t_ms // 1000:
                    frames.append(codec.encode(mav.heartbeat_encode(6, 8, 0, 0, 4)))
                if k == 1 and offboard:  # as the manager brings a vehicle up: ARM, OFFBOARD
                    frames.append(
                        codec.encode(mav.command_long_encode(v + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                    )
                    frames.append(
                        codec.encode(mav.command_long_encode(v + 1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
                    )
                frames.append(codec.encode(mav.system_time_encode(0, t_ms)))
                links[v].send_to(b"".join(frames), vehicle)
            waiting = set(range(n_vehicles))
            while waiting:
                if wall_s() - start > TICK_TIMEOUT_S:
                    raise RuntimeError(f"no 'done at {t_ms}' within {TICK_TIMEOUT_S} s")
                readable, _, _ = select.select(links, [], [], 0.5)
                for v in sorted(by_fd[link.fileno()] for link in readable):
                    for data, _addr in links[v].receive_ready():
                        datagrams += 1
                        for msg in codecs[v].decode(data):
                            counts[msg.get_type()] += 1
                            if (
                                msg.get_type() == "SYSTEM_TIME"
                                and msg.time_unix_usec == 0
                                and msg.time_boot_ms >= t_ms
                            ):
                                waiting.discard(v)
            slowest_s = max(slowest_s, wall_s() - start)
        cpu1, t1 = _cpu_s(proc.pid), wall_s()
    finally:
        _stop(proc)
        for link in links:
            link.close()
    wall = t1 - t0
    return {
        "ticks": ticks,
        "tick_ms": tick_ms,
        "vehicles": n_vehicles,
        "vehicle_python": vehicle_python,
        "offboard": offboard,
        "wall_s": round(wall, 3),
        "wall_ms_per_tick": round(1000.0 * wall / ticks, 4),
        "slowest_tick_ms": round(1000.0 * slowest_s, 3),
        "vehicle_cpu_ms_per_tick": round(1000.0 * (cpu1 - cpu0) / ticks, 4),
        "vehicle_cpu_us_per_vehicle_tick": round(1e6 * (cpu1 - cpu0) / ticks / n_vehicles, 2),
        "datagrams_per_tick": round(datagrams / ticks, 3),
        "messages_per_tick": {k: round(v / ticks, 3) for k, v in sorted(counts.items())},
        "target_ms_per_tick": 1.0,
    }


def _lockstep_table(result: dict[str, object], path: Path) -> None:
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
    print(f"wrote {path}")


def measure_ab(
    ticks: int, tick_ms: int, vehicles: list[int], pythons: dict[str, str], repeats: int
) -> dict[str, object]:
    """Interleaved A/B: for each fleet size, each interpreter in turn, ``repeats`` rounds.

    The vehicles fly in OFFBOARD (armed on the first tick), as in a formation run.

    Returns every run's host CPU per tick and the medians per (size, label).
    """
    runs: list[dict[str, object]] = []
    for n in vehicles:
        for r in range(repeats):
            for label, python in pythons.items():
                res = measure_lockstep(ticks, tick_ms, n, python, offboard=True)
                res["label"], res["round"] = label, r
                runs.append(res)
                cpu = res["vehicle_cpu_ms_per_tick"]
                print(f"  n={n:<4} {label:<8} round {r}: host cpu {cpu} ms/tick", flush=True)
    medians: dict[str, dict[str, dict[str, float]]] = {}
    for n in vehicles:
        for label in pythons:
            mine = [run for run in runs if run["vehicles"] == n and run["label"] == label]
            cpu = sorted(float(run["vehicle_cpu_ms_per_tick"]) for run in mine)  # type: ignore[arg-type]
            wall = sorted(float(run["wall_ms_per_tick"]) for run in mine)  # type: ignore[arg-type]
            medians.setdefault(str(n), {})[label] = {
                "host_cpu_ms_per_tick": statistics.median(cpu),
                "host_cpu_ms_per_tick_min": cpu[0],
                "host_cpu_ms_per_tick_max": cpu[-1],
                "wall_ms_per_tick": statistics.median(wall),
            }
    return {
        "ticks": ticks,
        "tick_ms": tick_ms,
        "repeats": repeats,
        "pythons": pythons,
        "load_before": os.getloadavg(),
        "medians": medians,
        "runs": runs,
    }


def _ab_table(result: dict[str, object], path: Path) -> None:
    medians = result["medians"]
    assert isinstance(medians, dict)
    labels = list(result["pythons"])  # type: ignore[call-overload]
    head = "".join(f"{label + ' ms/tick':>18}" for label in labels)
    print(f"{'vehicles':<10}{head}   (host CPU per 50 ms tick, median; min..max)")
    for n, per in medians.items():
        cells = "".join(
            f"{per[lb]['host_cpu_ms_per_tick']:>9.3f} ({per[lb]['host_cpu_ms_per_tick_min']:.2f}.."
            f"{per[lb]['host_cpu_ms_per_tick_max']:.2f})"
            for lb in labels
        )
        print(f"{n:<10}{cells}")
    print(f"load average before: {result['load_before']}")
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--lockstep-ticks", type=int, default=0, help="lockstep mode: N ticks")
    parser.add_argument("--tick-ms", type=int, default=50, help="lockstep step size, ms")
    parser.add_argument(
        "--vehicles", type=int, nargs="+", default=[1], help="lockstep: vehicles in the one host"
    )
    parser.add_argument(
        "--ab",
        nargs="+",
        metavar="LABEL=PYTHON",
        help="lockstep A/B: interpreters (each tree's venv python) run interleaved",
    )
    parser.add_argument("--repeats", type=int, default=3, help="A/B rounds per fleet size")
    parser.add_argument("--out", type=Path, default=None, help="JSON path (lockstep modes)")
    args = parser.parse_args(argv)
    if args.lockstep_ticks > 0 and args.ab:
        pythons = dict(item.split("=", 1) for item in args.ab)
        result = measure_ab(args.lockstep_ticks, args.tick_ms, args.vehicles, pythons, args.repeats)
        path = args.out or RESULTS.with_name("bench_vehicle_host_ab.json")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        _ab_table(result, path)
        return 0
    if args.lockstep_ticks > 0:
        result = measure_lockstep(args.lockstep_ticks, args.tick_ms, args.vehicles[0])
        path = args.out or LOCKSTEP_RESULTS
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        _lockstep_table(result, path)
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
