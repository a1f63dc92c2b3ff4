"""Screenshots of the Rerun web viewer in headless chromium (for the web test and the README).

::

    python tests/web_screenshot.py view RECORDING.mcap OUT.png [-- VIEW ARGS...]  # piflog view
    python tests/web_screenshot.py rrd FILE.rrd OUT.png                         # rerun --serve-web

Both serve on 127.0.0.1 only (free ports), wait for the wasm viewer to draw (``--wait``, 20 s by
default), take the screenshot with ``tests/web/screenshot.js`` (playwright-core driving
``/usr/bin/chromium``) and stop the server's process group. The web test gives
:func:`screenshot_served` a ``ready`` check instead: it re-takes the screenshot in the same page
until the viewer has drawn.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

WEB = Path(__file__).resolve().parent / "web"
ROOT = WEB.parents[1]
CHROMIUM = Path(os.environ.get("CHROMIUM", "/usr/bin/chromium"))


def missing_browser() -> str | None:
    """Why a screenshot cannot be taken here, or None if it can."""
    if not CHROMIUM.exists():
        return f"no browser: {CHROMIUM} not installed (.ci/install-system-deps installs it)"
    if shutil.which("node") is None:
        return "no node: install nodejs (.ci/install-system-deps)"
    if not (WEB / "node_modules" / "playwright-core").is_dir():
        return "playwright-core not installed: run 'npm ci' in tests/web"
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, timeout_s: float, server: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"server exited with {server.returncode} before listening")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


def viewer_url(web_port: int, grpc_port: int) -> str:
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"


def screenshot_served(
    server_args: list[str],
    web_port: int,
    grpc_port: int,
    out: Path,
    *,
    wait_s: float = 20.0,
    size: str = "1600x1000",
    startup_timeout_s: float = 120.0,
    ready: Callable[[Path], bool] | None = None,
    patience_s: float = 60.0,
    every_s: float = 3.0,
) -> str:
    """Start ``server_args`` (a command serving the web viewer on ``web_port`` and the data on
    ``grpc_port``), screenshot the viewer into ``out``; returns the server's output.

    With ``ready``, a screenshot it rejects (the viewer still loading on a slow machine) is
    taken again in the same page every ``every_s`` seconds, for up to ``patience_s`` more."""
    env = {**os.environ, "CI": "1"}
    log = out.with_suffix(".server.log")
    with open(log, "wb") as sink:
        server = subprocess.Popen(
            server_args,
            stdout=sink,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=ROOT,
            start_new_session=True,  # its own process group: stopped as one below
        )
        try:
            _wait_listening(web_port, startup_timeout_s, server)
            _wait_listening(grpc_port, startup_timeout_s, server)
            accept = ready if ready is not None else (lambda _png: True)
            url = viewer_url(web_port, grpc_port)
            _screenshot(url, out, wait_s, size, accept, patience_s, every_s)
        finally:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
                server.wait()
    text = log.read_text(errors="replace")
    log.unlink()
    return text


def _screenshot(
    url: str,
    out: Path,
    wait_s: float,
    size: str,
    ready: Callable[[Path], bool],
    patience_s: float,
    every_s: float,
) -> None:
    """Screenshots of one page (``screenshot.js --again``) until ``ready`` accepts one or
    ``patience_s`` has passed since the first; the last one stays in ``out``. Node's own
    timeouts (page load 60 s, a screenshot 90 s) bound every step."""
    script = [str(WEB / "screenshot.js"), url, str(out), "--wait", str(wait_s), "--size", size]
    errors = out.with_suffix(".screenshot.log")  # a file: the page's console may say a lot
    with open(errors, "w") as sink:
        shot = subprocess.Popen(
            ["node", *script, "--again", str(every_s)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=sink,
            text=True,
            cwd=WEB,
        )
        assert shot.stdin is not None and shot.stdout is not None
        first: float | None = None
        try:
            while shot.stdout.readline().strip() == "shot":
                first = time.monotonic() if first is None else first
                done = ready(out) or time.monotonic() - first >= patience_s
                shot.stdin.write("done\n" if done else "more\n")
                shot.stdin.flush()
                if done:
                    break
            shot.stdin.close()
            shot.wait(timeout=120)
        finally:
            if shot.poll() is None:
                shot.kill()
                shot.wait()
    err = errors.read_text(errors="replace")
    errors.unlink()
    if shot.returncode != 0:
        raise RuntimeError(f"screenshot.js failed: {err.strip()[-2000:]}")


def view_command(recording: Path, web_port: int, grpc_port: int, *view_args: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "piflog.cli.main",
        "view",
        str(recording),
        *view_args,
        "--serve-web",
        "--web-port",
        str(web_port),
        "--grpc-port",
        str(grpc_port),
    ]


def rrd_command(rrd: Path, web_port: int, grpc_port: int) -> list[str]:
    from piflog.viz.replay import rerun_binary

    return [
        str(rerun_binary()),
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        str(rrd),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("kind", choices=["view", "rrd"])
    parser.add_argument("input", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--wait", type=float, default=20.0)
    parser.add_argument("--size", default="1600x1000")
    parser.add_argument("view_args", nargs="*", help="after --: arguments for piflog view")
    args = parser.parse_args()
    reason = missing_browser()
    if reason:
        print(reason, file=sys.stderr)
        return 2
    web, grpc = free_port(), free_port()
    if args.kind == "view":
        cmd = view_command(args.input.resolve(), web, grpc, *args.view_args)
    else:
        cmd = rrd_command(args.input.resolve(), web, grpc)
    screenshot_served(cmd, web, grpc, args.out.resolve(), wait_s=args.wait, size=args.size)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
