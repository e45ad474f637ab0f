"""Benchmark: CPU share of one real-time ``sim-vehicle`` process with default streams.

Starts ``sim-vehicle --sysid 1 --out 127.0.0.1:<port>`` as a child process,
receives (and decodes) its telemetry for ``--seconds`` of wall time as a GCS
would, then reads the child's user+system CPU time from
``/proc/<pid>/stat`` just before stopping it. The share is CPU seconds over
wall seconds (1.0 = one core). Writes ``tools/results/bench_vehicle.json``
and prints a table. Aim (issue 2): under 5% of one core.

    python tools/bench_vehicle.py [--seconds 10]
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

from mavform.clock import wall_s
from mavform.mavlink_codec import MavlinkCodec
from mavform.udp import UdpEndpoint

RESULTS = Path(__file__).resolve().parent / "results" / "bench_vehicle.json"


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
        [sys.executable, "-m", "sim_vehicle.cli", "--sysid", "1", "--out", f"{host}:{port}"],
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
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        gcs.close()
    wall = t1 - t0
    return {
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu1 - cpu0, 3),
        "cpu_share_of_one_core": round((cpu1 - cpu0) / wall, 4),
        "messages_per_s": {k: round(v / wall, 2) for k, v in sorted(counts.items())},
        "target_share": 0.05,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args(argv)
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
