"""Latency of `betrans play`: from a choice (a click) to the robot's answer on the page.

The server (uvicorn on 127.0.0.1, a free port) plays ``--episodes`` episodes against a
scripted client that chooses each target the moment it is asked. Three views of one delay:

* websocket client (real TCP): from sending the choice to receiving the frame of the step
  that applied it ("pass on screen"), and the frame after it, the robot's next move, which
  comes one step period (1 / speed) later by design;
* server: from receiving the choice to sending those frames (``/api/game`` latency_ms);
* headless Chromium (when chromium and chromedriver are installed): the page's own
  ``performance.now()`` from the key press to drawing those frames.

The robot is ``--robot RUN_DIR``, or a tiny oracle run trained here in a few seconds.

Run: python benchmarks/bench_play.py [--robot RUN_DIR] [--episodes 20] [--speed 20]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
from websockets.sync.client import connect

from betrans.play.server import PlayServer, bind, make_uvicorn, url_of
from betrans.testing import tiny
from betrans.training import train


def tiny_run(out: Path) -> Path:
    return train(tiny(), out, progress=False)  # the tests' tiny Oracle run


def figures(name: str, ms: list[float]) -> str:
    a = np.asarray(ms)
    return (
        f"  {name:<44} median {np.median(a):7.2f} ms  mean {a.mean():7.2f}  "
        f"p90 {np.percentile(a, 90):7.2f}  max {a.max():7.2f}  (n={len(a)})"
    )


def websocket_client(url: str) -> dict[str, list[float]]:
    """Play the game as a script that answers at once; client-side latencies."""
    out: dict[str, list[float]] = {"applied": [], "move": []}
    sent, seen = None, 0
    with connect(url.replace("http://", "ws://") + "ws", open_timeout=10) as ws:
        while True:
            m = json.loads(ws.recv(timeout=30))
            if m["type"] == "choose":
                sent, seen = time.perf_counter(), 0
                ws.send(json.dumps({"type": "choose", "target": m["robot_row"]}))
            elif m["type"] == "frame" and sent is not None:
                out["applied" if seen == 0 else "move"].append(1e3 * (time.perf_counter() - sent))
                seen += 1
                if seen == 2:
                    sent = None
            elif m["type"] in ("over", "stopped", "error"):
                if m["type"] != "over":
                    raise SystemExit(f"the game ended early: {m['message']}")
                return out


def browser_client(url: str) -> dict[str, list[float]] | None:
    """The same game in headless Chromium, answered with the Enter key; the page's own
    latency figures (performance.now()). None without chromium."""
    chromium, driver_path = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver_path):
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        driver.get(url)
        wait = WebDriverWait(driver, 30)
        canvas = driver.find_element(By.ID, "field")
        state = "const S = window.betransPlay; return "
        while True:  # every choice moment (one per pass in the "changing" preset)
            wait.until(lambda d: d.execute_script(state + "S.choose || S.final"))
            if driver.execute_script(state + "S.final"):
                break
            canvas.send_keys(Keys.ENTER)  # the cursor's row: the robot's
        return driver.execute_script(state + "S.latency")
    finally:
        driver.quit()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", help="a run folder (default: a tiny oracle run, trained here)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--speed", type=float, default=20.0, help="steps per second")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(args.robot) if args.robot else tiny_run(Path(tmp))
        srv = PlayServer(
            run_dir, speed=args.speed, timeout=30, episodes=args.episodes, log=lambda m: None
        )
        sock = bind(0)
        uv = make_uvicorn(srv.app)
        thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True)
        thread.start()
        url = url_of(sock)
        try:
            period = 1e3 / args.speed
            print(
                f"betrans play latency: robot {srv.method} ({run_dir.name}), "
                f"{args.episodes} episodes, speed {args.speed:g} steps/s "
                f"(one step period = {period:.1f} ms)"
            )
            client = websocket_client(url)
            with urllib.request.urlopen(url + "api/game", timeout=10) as r:
                server = json.load(r)["latency_ms"]
            print("websocket client (send choice -> frame received):")
            print(figures("pass on screen (the step that applied it)", client["applied"]))
            print(figures("robot's next move (incl. one step period)", client["move"]))
            less = [m - period for m in client["move"]]
            print(figures("robot's next move minus the step period", less))
            print("server (choice received -> frame sent):")
            print(figures("pass on screen", server["applied"]))
            print(figures("robot's next move (incl. one step period)", server["move"]))
            page = browser_client(url)
            if page is None:
                print("headless Chromium: not installed (apt-get install chromium chromium-driver)")
            else:
                print("headless Chromium (key press -> frame drawn, performance.now()):")
                print(figures("pass on screen", page["applied"]))
                print(figures("robot's next move (incl. one step period)", page["move"]))
                less = [m - period for m in page["move"]]
                print(figures("robot's next move minus the step period", less))
        finally:
            uv.should_exit = True
            thread.join(10)
            sock.close()


if __name__ == "__main__":
    main()
