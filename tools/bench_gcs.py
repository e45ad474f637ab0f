"""Benchmark: what the ground-station services (issue 14) cost a host of 250 vehicles.

Issue 14 added per-step work to every hosted vehicle (an upload-timeout check,
the battery sampled every 100 ms, AUTO/RTL navigation when in those modes) and
four low-rate streams (GPS_RAW_INT 2 Hz, BATTERY_STATUS 0.5 Hz,
EXTENDED_SYS_STATE 1 Hz, MISSION_CURRENT 1 Hz; on in real time, off in
lockstep). Each configuration runs in a fresh process (a VehicleHost over 250
linear vehicles with the default streams, stepped in 50 ms ticks, every frame
taken, as ``tools/bench_airframes.py`` hosts does), interleaved A B C A B C:

- ``before``: the code before issue 14 (``--before-src DIR``: a checkout of it,
  put first on PYTHONPATH; skipped without it);
- ``lockstep defaults``: this code, GCS streams off (what ``--lockstep`` runs);
- ``real-time defaults``: this code, GCS streams on (what a real-time vehicle runs);
- ``real-time, all in AUTO``: the same with every vehicle flying a 4-waypoint plan.

Reports the medians of CPU seconds per simulated second and frames per
vehicle per second, with the load; writes ``tools/results/bench_gcs.json``.

    python tools/bench_gcs.py [--rounds 3] [--sim-seconds 5] [--before-src DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

from mavlayer.clock import wall_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_gcs.json"
N_VEHICLES = 250
CONFIGS = ("before", "lockstep defaults", "real-time defaults", "real-time, all in AUTO")


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _plan(host: Any, ep: Any) -> None:
    """Give ``ep`` a 4-waypoint square ahead of it and switch it to AUTO (through MAVLink)."""
    from pymavlink.dialects.v20 import common as m

    from mavlayer.codec import MavlinkCodec
    from mavlayer.geodesy import LocalFrame

    gcs = MavlinkCodec(255, 190)
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    n0, e0 = float(host.fleet.north_m[ep.index]), float(host.fleet.east_m[ep.index])
    corners = [(n0 + 400, e0), (n0 + 400, e0 + 400), (n0, e0 + 400), (n0, e0)]
    addr = ("127.0.0.1", 14550)
    host.handle_datagram(
        gcs.encode(m.MAVLink_mission_count_message(ep.sysid, 1, 4, 0)), addr, ep.index
    )
    for seq, (n, e) in enumerate(corners):
        lat, lon, _ = frame.to_geodetic(n, e, 0.0)
        x, y = round(float(lat) * 1e7), round(float(lon) * 1e7)
        item = m.MAVLink_mission_item_int_message(
            ep.sysid, 1, seq, 6, 16, 0, 1, 0, 0, 0, 0, x, y, 50.0, 0
        )
        host.handle_datagram(gcs.encode(item), addr, ep.index)
    cmd = m.MAVLink_command_long_message(
        ep.sysid, 1, m.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0
    )
    host.handle_datagram(gcs.encode(cmd), addr, ep.index)
    assert ep.mode.name == "MISSION", ep.mode


def _child(config: str, sim_seconds: float) -> int:
    from mavlayer.codec import MavlinkCodec
    from mavlayer.profile import VEHICLE_COMPID
    from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
    from sim_vehicle.endpoint.host import VehicleHost
    from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

    fleet = Fleet(VehicleConfig(), [InitialState(east_m=60.0 * i) for i in range(N_VEHICLES)])
    kwargs: dict[str, Any] = {}
    if config != "before":
        kwargs["gcs_streams"] = config != "lockstep defaults"
    host = VehicleHost(
        fleet,
        [VehicleIdentity(i + 1, 47.397742, 8.545594, 488.0) for i in range(N_VEHICLES)],
        codecs=[MavlinkCodec(i + 1, VEHICLE_COMPID) for i in range(N_VEHICLES)],
        **kwargs,
    )
    for ep in host.endpoints:
        ep.add_peer(("127.0.0.1", 14550))
        if config == "real-time, all in AUTO":
            _plan(host, ep)
    frames = 0

    def tick(t_ms: int) -> None:
        nonlocal frames
        host.step_to_ms(t_ms)
        for ep in host.endpoints:
            frames += len(ep.take_outbox())

    for t_ms in range(50, 1001, 50):  # warm up: 1 s
        tick(t_ms)
    frames = 0
    start, cpu0 = wall_s(), _cpu_s()
    end_ms = 1000 + round(sim_seconds * 1000.0)
    for t_ms in range(1050, end_ms + 1, 50):
        tick(t_ms)
    json.dump(
        {
            "cpu_s_per_simulated_s": (_cpu_s() - cpu0) / sim_seconds,
            "wall_s_per_simulated_s": (wall_s() - start) / sim_seconds,
            "frames_per_vehicle_per_s": frames / N_VEHICLES / sim_seconds,
        },
        sys.stdout,
    )
    return 0


def _run(config: str, sim_seconds: float, before_src: Path | None) -> dict[str, float]:
    env = dict(os.environ)
    if config == "before":
        assert before_src is not None
        env["PYTHONPATH"] = f"{before_src}{os.pathsep}{env.get('PYTHONPATH', '')}"
    argv = [sys.executable, __file__, "--child", config, "--sim-seconds", str(sim_seconds)]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{config}: child failed: {proc.stderr.strip()[-400:]}")
    result: dict[str, float] = json.loads(proc.stdout)
    return result


def main() -> int:
    """Run the configurations interleaved, print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--sim-seconds", type=float, default=5.0)
    parser.add_argument("--before-src", type=Path, default=None)
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        return _child(args.child, args.sim_seconds)
    configs = [c for c in CONFIGS if c != "before" or args.before_src is not None]
    load_before = list(os.getloadavg())
    samples: dict[str, list[dict[str, float]]] = {c: [] for c in configs}
    for _ in range(args.rounds):
        for config in configs:
            samples[config].append(_run(config, args.sim_seconds, args.before_src))
    medians = {
        c: {
            k: round(statistics.median(s[k] for s in samples[c]), 4)
            for k in ("cpu_s_per_simulated_s", "wall_s_per_simulated_s", "frames_per_vehicle_per_s")
        }
        for c in configs
    }
    out = {
        "vehicles": N_VEHICLES,
        "rounds": args.rounds,
        "sim_seconds": args.sim_seconds,
        "load_before": load_before,
        "load_after": list(os.getloadavg()),
        "medians": medians,
        "samples": samples,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    print(f"250 linear vehicles in one host, medians of {args.rounds} (load {load_before[0]:.1f})")
    print(f"{'configuration':28} {'CPU s / sim s':>14} {'frames / vehicle / s':>22}")
    for c in configs:
        med = medians[c]
        print(
            f"{c:28} {med['cpu_s_per_simulated_s']:14.3f} {med['frames_per_vehicle_per_s']:22.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
