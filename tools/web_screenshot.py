"""The README's screenshot of ``mavform web``: a live paper-s1 run in headless Chromium.

Starts ``mavform run paper-s1 --realtime`` on a zenoh endpoint of its own (a
Unix socket in a fresh directory), ``mavform web`` on 127.0.0.1 port 0 with a
command key, opens the printed URL in Debian's Chromium through Playwright,
selects follower 2 and saves the page once the run's time reaches ``--at``
(72 s: follower 2 avoiding the obstacle) to ``docs/img/web.png``. Every
process it starts is stopped.

    python tools/web_screenshot.py [--at 72] [--out docs/img/web.png]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _stop(p: subprocess.Popen[str]) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=15.0)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def main(argv: list[str] | None = None) -> int:
    """Fly, open, wait, shoot."""
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--at", type=float, default=72.0, help="run time of the shot, s")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "web.png")
    args = ap.parse_args(argv)
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mzw-", dir="/tmp")))
        endpoint = f"unixsock-stream/{tmp}/bus.sock"
        key = tmp / "command.key"
        key.write_text(os.urandom(32).hex() + "\n")
        os.chmod(key, 0o600)
        run = subprocess.Popen(
            [
                *(sys.executable, "-m", "mavform.cli", "run", "paper-s1", "--realtime"),
                *("--out", str(tmp / "run"), "--no-plots", "--zenoh-listen", endpoint),
                *("--bus-wait-s", "30", "--command-key-file", str(key)),
            ],
            text=True,
        )
        stack.callback(_stop, run)
        web = subprocess.Popen(
            [
                *(sys.executable, "-m", "mavform.cli", "web", "--listen", "127.0.0.1:0"),
                *("--connect", endpoint, "--key-file", str(key)),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        stack.callback(_stop, web)
        assert web.stdout is not None
        url = web.stdout.readline().split()[2]
        pw = stack.enter_context(sync_playwright())
        exe = shutil.which("chromium") or "/usr/bin/chromium"
        browser = pw.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
        stack.callback(browser.close)
        page = browser.new_page(viewport={"width": 1500, "height": 860})
        page.goto(url)
        page.wait_for_selector('#layer-vehicles [data-sysid="2"]', timeout=60_000)
        page.click('#vehicles tbody tr[data-sysid-row="2"]')
        page.wait_for_function(
            f"() => Number(document.getElementById('sim-time').textContent) >= {args.at}",
            timeout=int((args.at + 60.0) * 1000),
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(args.out))
        print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
