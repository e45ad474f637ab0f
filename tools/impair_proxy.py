"""A UDP impairment proxy: put a lossy, late, jittery radio between two MAVLink peers.

    python tools/impair_proxy.py --listen 127.0.0.1:14550 --target 127.0.0.1:14560 \\
        --loss 0.2 --delay-ms 100 --jitter-ms 20 --duplicate 0.01 --reorder 0.05 --seed 0

A GCS (or the manager) talks to ``--listen``; the proxy forwards to
``--target`` (a ``sim-vehicle``) and the replies back to the last client
address it heard from. Both directions are impaired with the same settings
and independent draws (mavform.link.impairment, stream ids 0 = client ->
target, 1 = target -> client), in real time: simulation time here is the
wall clock since start, so the draws are keyed by each datagram's place in
its stream, not by its time or bytes (``key_by="order"``): the same seed
drops the same datagrams of a replayed exchange. Lockstep
control datagrams bypass the impairment.

The loop is bounded: it ends after ``--duration`` seconds, on SIGINT/SIGTERM,
or after ``--idle-timeout`` seconds without traffic; on exit it prints one
line of counters (and writes them to ``--stats-json`` if given).
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import sys
from dataclasses import asdict
from pathlib import Path

from mavform.link.impairment import (
    ImpairmentConfig,
    ImpairmentError,
    LinkImpairment,
    is_lockstep_control,
)
from mavlayer.clock import WallClock
from mavlayer.udp import Address, UdpError, parse_host_port

MAX_DATAGRAM_BYTES = 65_535
POLL_S = 0.05
MAX_READS_PER_WAKE = 256


class _Direction:
    """One impaired direction: model + the socket and address it sends to."""

    def __init__(self, link: LinkImpairment, sock: socket.socket) -> None:
        self.link = link
        self.sock = sock
        self.bypassed = 0
        self.send_errors = 0

    def send(self, data: bytes, addr: Address | None) -> None:
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.send_errors += 1  # nobody listening yet: ICMP refused on loopback

    def offer(self, t_s: float, data: bytes, addr: Address | None) -> None:
        self.flush(t_s, addr)
        if is_lockstep_control(data):
            self.bypassed += 1
            self.send(data, addr)
        else:
            self.link.submit(t_s, data)
            self.flush(t_s, addr)

    def flush(self, t_s: float, addr: Address | None) -> None:
        for data in self.link.release(t_s):
            self.send(data, addr)


def build_parser() -> argparse.ArgumentParser:
    """The proxy's command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, help="HOST:PORT clients send to (port 0 = any)")
    p.add_argument("--target", required=True, help="HOST:PORT of the vehicle endpoint")
    p.add_argument("--loss", default="0", help="loss probability 0..1")
    p.add_argument("--delay-ms", default="0", help="fixed one-way delay, ms")
    p.add_argument("--jitter-ms", default="0", help="uniform delay spread +/-, ms")
    p.add_argument("--duplicate", default="0", help="duplication probability 0..1")
    p.add_argument("--reorder", default="0", help="reorder (adjacent swap) probability 0..1")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--idle-timeout", type=float, default=None, help="stop after S s of silence")
    p.add_argument("--stats-json", type=Path, default=None, help="write counters here on exit")
    return p


def run(args: argparse.Namespace) -> dict[str, object]:
    """Run the proxy until stopped; returns the counters."""
    config = ImpairmentConfig.from_values(
        {
            "loss": args.loss,
            "delay_ms": args.delay_ms,
            "jitter_ms": args.jitter_ms,
            "duplicate": args.duplicate,
            "reorder": args.reorder,
        }
    )
    listen = parse_host_port(args.listen)
    target = parse_host_port(args.target)
    stop = {"flag": False}

    def on_signal(_signum: int, _frame: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        front.bind(listen)
        back.bind((listen[0], 0))
        front.setblocking(False)
        back.setblocking(False)
        host, port = front.getsockname()
        print(f"impair_proxy listening on {host}:{port} -> {target[0]}:{target[1]}", flush=True)
        # Wall-clock times: keyed by each datagram's place in its stream, not its time,
        # so the same seed drops the same datagrams of a replayed exchange.
        up = _Direction(LinkImpairment(config, args.seed, 0, key_by="order"), back)
        down = _Direction(LinkImpairment(config, args.seed, 1, key_by="order"), front)
        client: Address | None = None
        clock = WallClock()
        last_rx_s = 0.0
        while not stop["flag"]:
            now = clock.now_s()
            if args.duration is not None and now >= args.duration:
                break
            if args.idle_timeout is not None and now - last_rx_s > args.idle_timeout:
                break
            due = [d for d in (up.link.next_due_s(), down.link.next_due_s()) if d is not None]
            wait_s = min([POLL_S, *(max(0.0, d - now) for d in due)])
            try:
                readable, _, _ = select.select([front, back], [], [], wait_s)
            except InterruptedError:
                continue
            now = clock.now_s()
            for sock in readable:
                for _ in range(MAX_READS_PER_WAKE):
                    try:
                        data, addr = sock.recvfrom(MAX_DATAGRAM_BYTES)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue  # ICMP error from an earlier send
                    last_rx_s = now
                    if sock is front:
                        client = (addr[0], addr[1])
                        up.offer(now, data, target)
                    elif (addr[0], addr[1]) == target:
                        down.offer(now, data, client)
            up.flush(now, target)
            down.flush(now, client)
    finally:
        front.close()
        back.close()
    return {
        "config": asdict(config),
        "seed": args.seed,
        "uplink": {**asdict(up.link.stats(up.bypassed)), "send_errors": up.send_errors},
        "downlink": {**asdict(down.link.stats(down.bypassed)), "send_errors": down.send_errors},
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: one clear line and exit code 2 on bad input."""
    args = build_parser().parse_args(argv)
    try:
        stats = run(args)
    except (ImpairmentError, UdpError) as exc:
        print(f"impair_proxy: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"impair_proxy: {exc}", file=sys.stderr)
        return 2
    up, down = stats["uplink"], stats["downlink"]
    assert isinstance(up, dict) and isinstance(down, dict)
    print(
        "impair_proxy stopped: "
        f"uplink {up['submitted']} in / {up['delivered']} out / {up['dropped']} lost, "
        f"downlink {down['submitted']} in / {down['delivered']} out / {down['dropped']} lost",
        flush=True,
    )
    if args.stats_json is not None:
        args.stats_json.write_text(json.dumps(stats, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
