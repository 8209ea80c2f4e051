"""`betrans play`: the waiting partner, --robot resolution, the server's websocket protocol
(starlette's TestClient), the command line, and a whole game in a headless Chromium."""

import json
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from starlette.testclient import TestClient
from websockets.sync.client import connect

from betrans.cli import main
from betrans.envs.config import CoPassConfig
from betrans.envs.core import CoPassCore
from betrans.humans.partner import Partner
from betrans.play import robot as robot_mod
from betrans.play.game import check_speed
from betrans.play.partner import BrowserPartner, ChoiceTimeout, PageGone
from betrans.play.robot import pretrained_names, pretrained_root, resolve_robot
from betrans.play.server import PlayServer, bind, make_uvicorn, url_of

WAIT = 60.0  # seconds: the bound on every wait of these tests (a slow 2-core machine under
# load took more than 10 s for a browser step); each wait ends as soon as its condition holds


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, tiny_argv) -> Path:
    """A tiny trained oracle run folder (seconds to train), as `betrans train` writes it."""
    out = tmp_path_factory.mktemp("runs")
    assert main([*tiny_argv, "--out", str(out)]) == 0
    (found,) = out.iterdir()
    return found


@pytest.fixture
def pretrained(tmp_path, run_dir, monkeypatch) -> Path:
    """A shipped-robots folder holding the tiny run as `tiny` (and a folder that is not one)."""
    root = tmp_path / "pretrained"
    shutil.copytree(run_dir, root / "tiny")
    (root / "notes").mkdir()
    monkeypatch.setattr(robot_mod, "pretrained_root", lambda: root)
    return root


def _history(partner_cfg=None):
    core = CoPassCore(partner_cfg or CoPassConfig(travel_steps=2, n_targets=9), 1)
    core.reset()
    return core.history()


# ---------------------------------------------------------------------------- the partner
def test_browser_partner_is_a_partner_and_its_copies_are_itself():
    import copy

    p = BrowserPartner(timeout=1)
    assert isinstance(p, Partner)
    assert copy.deepcopy(p) is p
    with pytest.raises(ValueError, match="timeout"):
        BrowserPartner(timeout=0)


def test_choose_returns_the_pages_choice_and_refuses_bad_ones():
    asked = []
    p = BrowserPartner(timeout=WAIT, on_request=asked.append)
    assert p.submit(3) == "no target is awaited now"
    result = {}
    t = threading.Thread(target=lambda: result.update(target=p.choose(_history())))
    t.start()
    deadline = time.monotonic() + WAIT
    while p.waiting is None and time.monotonic() < deadline:
        time.sleep(0.005)
    req = p.waiting
    assert asked == [req] and (req.reach_lo, req.reach_hi) == (0, 8) and req.last_hit is None
    assert "out of reach" in p.submit(9)
    assert "row number" in p.submit("2")
    assert p.submit(2) is None
    t.join(WAIT)
    assert result == {"target": 2} and p.choices == 1 and p.waiting is None
    assert p.received_at is not None


def test_choose_times_out_with_a_clear_message():
    p = BrowserPartner(timeout=0.05)
    start = time.perf_counter()
    with pytest.raises(ChoiceTimeout, match=r"no target was chosen within 0.05 s .*--timeout"):
        p.choose(_history())
    assert time.perf_counter() - start < 2.0
    assert p.waiting is None


def test_page_gone_wakes_a_waiting_choose_and_every_later_one():
    p = BrowserPartner(timeout=WAIT)
    errors = []

    def wait():
        try:
            p.choose(_history())
        except PageGone as err:
            errors.append(str(err))

    t = threading.Thread(target=wait)
    t.start()
    deadline = time.monotonic() + WAIT
    while p.waiting is None and time.monotonic() < deadline:
        time.sleep(0.005)
    start = time.perf_counter()
    p.close("the page went away")
    t.join(WAIT)
    assert errors == ["the page went away"] and time.perf_counter() - start < 1.0
    with pytest.raises(PageGone):
        p.choose(_history())


def test_a_choice_left_from_an_earlier_moment_is_dropped():
    p = BrowserPartner(timeout=WAIT)
    t = threading.Thread(target=p.choose, args=(_history(),))
    t.start()
    deadline = time.monotonic() + WAIT
    while p.waiting is None and time.monotonic() < deadline:
        time.sleep(0.005)
    p.submit(5)
    p.submit(5)  # a double click: refused, or left in the queue after the first is taken
    t.join(WAIT)
    p.timeout = 0.1
    with pytest.raises(ChoiceTimeout):  # the next moment is not answered by the second 5
        p.choose(_history())


def test_the_partner_drives_the_real_core_at_every_choice_moment():
    """In the "pass" mode every arrival but the last asks again, and says if it was hit."""
    asked, answers = [], iter([4, 4, 0])
    p = BrowserPartner(timeout=WAIT)
    p.on_request = lambda req: (asked.append(req), p.submit(next(answers)))
    cfg = CoPassConfig(travel_steps=2, n_targets=9, preset="changing", passes=3)
    core = CoPassCore(cfg, 1, p)
    core.reset()
    targets = []
    for _ in range(cfg.episode_steps):
        core.step(np.array([1]))  # the robot stays on row 4
        targets.append(int(core.target[0]))
    assert [r.pass_index for r in asked] == [0, 1, 2]
    assert [r.last_hit for r in asked] == [None, True, True]  # passes 0 and 1 went to row 4
    assert sorted(set(targets)) == [0, 4] and core.hits.tolist() == [2]


def test_check_speed():
    assert check_speed("2.5") == 2.5
    for bad in (0, -1, 1000, "fast", float("nan"), True):
        with pytest.raises(ValueError, match="--speed .*steps per second"):
            check_speed(bad)


# ---------------------------------------------------------------------------- --robot
def test_resolve_a_run_folder_and_refuse_what_is_not_one(run_dir, tmp_path):
    assert resolve_robot(str(run_dir)) == run_dir
    with pytest.raises(ValueError, match="^--robot .*: no such folder$"):
        resolve_robot(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="not a run folder"):
        resolve_robot(str(tmp_path))
    half = tmp_path / "half"
    half.mkdir()
    shutil.copy(run_dir / "config.json", half / "config.json")
    with pytest.raises(ValueError, match="no checkpoint.pt"):
        resolve_robot(str(half))
    (half / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="^--robot "):
        resolve_robot(str(half))


def test_resolve_pretrained_names(pretrained):
    assert pretrained_names() == ["tiny"]  # a folder without config.json is no robot
    assert resolve_robot("pretrained:tiny") == pretrained / "tiny"
    with pytest.raises(ValueError, match=r"no pretrained robot 'nope' \(available: tiny\)"):
        resolve_robot("pretrained:nope")


def test_resolve_pretrained_when_none_are_shipped(tmp_path, monkeypatch):
    monkeypatch.setattr(robot_mod, "pretrained_root", lambda: tmp_path / "empty")
    with pytest.raises(ValueError, match=r"available: none are shipped yet"):
        resolve_robot("pretrained:anything")


def test_the_package_ships_a_pretrained_folder():
    assert (pretrained_root() / "README.md").is_file()
    assert all((pretrained_root() / n / "checkpoint.pt").is_file() for n in pretrained_names())


# ---------------------------------------------------------------------------- protocol
def _play_game(ws, choose=lambda req: req["reach_lo"] + 1, stop_after=None):
    """Answer every choice until the game's last message; all messages received."""
    msgs = []
    while True:
        m = ws.receive_json()
        msgs.append(m)
        if m["type"] in ("over", "stopped", "error") or m["type"] == stop_after:
            return msgs
        if m["type"] == "choose":
            ws.send_json({"type": "choose", "target": choose(m)})


def test_a_whole_game_over_the_websocket(run_dir):
    logs = []
    srv = PlayServer(run_dir, speed=100, timeout=WAIT, episodes=2, log=logs.append)
    with TestClient(srv.app) as client:
        page = client.get("/")
        assert page.status_code == 200 and "<canvas" in page.text
        assert client.get("/api/game").json() == {"game": 0, "status": "none", "method": "oracle"}
        with client.websocket_connect("/ws") as ws:
            msgs = _play_game(ws)
        summary = client.get("/api/game").json()
    kinds = [m["type"] for m in msgs]
    hello, final = msgs[0], msgs[-1]
    assert hello["type"] == "hello" and hello["method"] == "oracle" and hello["latent_dim"] == 9
    assert kinds.count("choose") == 2 and kinds.count("episode") == 2 and final["type"] == "over"
    frames = [m for m in msgs if m["type"] == "frame"]
    steps = hello["episode_steps"]
    # each episode: the reset frame, one per step, and one when a choice is asked
    assert len(frames) == 2 * (steps + 1 + 1)
    assert [m["type"] for m in msgs[2:4]] == ["frame", "choose"] and msgs[2]["t"] == 1
    last = frames[-1]
    assert (
        (final["hits"], final["passes"])
        == (last["hits"], last["passes"])
        == (
            summary["hits"],
            summary["passes"],
        )
    )
    assert final["passes"] == 2 * hello["passes"] and final["episodes"] == 2
    # the oracle's latent is the one-hot of the chosen target
    chosen = [f for f in frames if f["episode"] == 1][-1]
    assert chosen["latent"] is not None and np.argmax(chosen["latent"]) == chosen["target"]
    assert summary["status"] == "over" and len(summary["latency_ms"]["applied"]) == 2
    score = f"score {final['hits']} / 6 passes in 2 episode(s)"
    assert logs == [f"game 1 over: all 2 episode(s) played; {score}"]


def test_notices_for_what_cannot_be_taken_and_a_speed_change(run_dir):
    srv = PlayServer(run_dir, speed=50, timeout=WAIT, episodes=1, log=lambda m: None)
    with TestClient(srv.app) as client, client.websocket_connect("/ws") as ws:
        msgs = _play_game(ws, stop_after="choose")
        ws.send_text("not json")
        assert ws.receive_json() == {"type": "notice", "message": "not a message: 'not json'"}
        ws.send_json({"type": "dance"})
        assert "unknown message type 'dance'" in ws.receive_json()["message"]
        ws.send_json({"type": "choose", "target": 99})
        assert "out of reach" in ws.receive_json()["message"]
        ws.send_json({"type": "speed", "value": 0})
        assert "speed 0: the speed must be" in ws.receive_json()["message"]
        ws.send_json({"type": "speed", "value": 80})
        assert ws.receive_json() == {"type": "speed", "value": 80.0}
        ws.send_json({"type": "choose", "target": msgs[-1]["reach_lo"]})
        assert _play_game(ws)[-1]["type"] == "over"
        assert srv.game.speed == 80.0


def test_a_second_page_is_told_a_game_is_on(run_dir):
    srv = PlayServer(run_dir, speed=50, timeout=WAIT, episodes=1, log=lambda m: None)
    with TestClient(srv.app) as client, client.websocket_connect("/ws") as ws:
        _play_game(ws, stop_after="choose")
        with client.websocket_connect("/ws") as other:
            m = other.receive_json()
            assert m["type"] == "error" and "another page" in m["message"]
        ws.send_json({"type": "choose", "target": 4})
        assert _play_game(ws)[-1]["type"] == "over"


def test_time_out_stops_the_game_cleanly(run_dir, capfd):
    logs = []
    srv = PlayServer(run_dir, speed=100, timeout=0.2, log=logs.append)
    with TestClient(srv.app) as client:
        with client.websocket_connect("/ws") as ws:
            msgs = _play_game(ws, choose=lambda req: time.sleep(0.5) or 4)  # too late
        assert client.get("/api/game").json()["status"] == "stopped"
    final = msgs[-1]
    assert final["type"] == "stopped" and "no target was chosen within 0.2 s" in final["message"]
    assert len(logs) == 1 and logs[0].startswith("game 1 stopped: no target was chosen")
    srv.thread.join(WAIT)
    assert not srv.thread.is_alive()
    assert "Traceback" not in capfd.readouterr().err


def test_page_gone_stops_the_game_and_the_next_page_plays_a_new_one(run_dir, capfd):
    logs = []
    srv = PlayServer(run_dir, speed=100, timeout=WAIT, episodes=1, log=logs.append)
    with TestClient(srv.app) as client:
        with client.websocket_connect("/ws") as ws:
            _play_game(ws, stop_after="choose")  # then the page closes, mid-choice
        srv.thread.join(WAIT)
        assert not srv.thread.is_alive()
        summary = client.get("/api/game").json()
        assert summary["status"] == "stopped" and summary["reason"] == "the page went away"
        with client.websocket_connect("/ws") as ws:
            assert _play_game(ws)[-1]["type"] == "over"
        assert client.get("/api/game").json()["game"] == 2
    assert logs[0] == "game 1 stopped: the page went away; score 0 / 0 passes in 0 episode(s)"
    assert logs[1].startswith("game 2 over")
    assert "Traceback" not in capfd.readouterr().err


# ---------------------------------------------------------------------------- command line
@pytest.mark.parametrize(
    "args, error",
    [
        (["--robot", "pretrained:nope"], "--robot pretrained:nope: no pretrained robot 'nope'"),
        (["--robot", "{run}", "--speed", "0"], "--speed 0.0: the speed must be 0.5 to 100"),
        (["--robot", "{run}", "--timeout", "0"], "--timeout 0.0: the time limit must be > 0"),
        (["--robot", "{run}", "--port", "70000"], "--port 70000: must be 0..65535"),
        (["--robot", "{tmp}"], "not a run folder"),
    ],
)
def test_play_bad_input_is_one_line(args, error, run_dir, tmp_path, capsys):
    args = [a.format(run=run_dir, tmp=tmp_path) for a in args]
    assert main(["play", "--no-browser", "--port", "0", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error: ") and error in err and err.count("\n") == 1


def test_play_port_in_use(run_dir, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["play", "--no-browser", "--robot", str(run_dir), "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"--port {port}: 127.0.0.1:{port} is in use" in err and err.count("\n") == 1


def test_play_command_serves_until_ctrl_c(pretrained, tmp_path):
    """The real command in a process, with `pretrained:NAME` resolved to the test's folder;
    Ctrl-C in the middle of a game stops it and the server cleanly."""
    script = (
        "import sys, pathlib; from betrans.play import robot; "
        f"robot.pretrained_root = lambda: pathlib.Path({str(pretrained)!r}); "
        "from betrans.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    cmd = [sys.executable, "-c", script, "play", "--robot", "pretrained:tiny"]
    proc = subprocess.Popen(
        [*cmd, "--port", "0", "--no-browser"], stderr=subprocess.PIPE, text=True
    )
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True).start()
    try:
        line = lines.get(timeout=3 * WAIT)  # the first line: where to play
        assert "play at http://127.0.0.1:" in line and "(oracle)" in line
        url = line.split("play at ")[1].split()[0]
        with urllib.request.urlopen(url + "api/game", timeout=WAIT) as r:
            assert json.load(r)["status"] == "none"
        with connect(url.replace("http", "ws") + "ws", open_timeout=WAIT) as ws:
            while json.loads(ws.recv(timeout=WAIT))["type"] != "choose":
                pass
            proc.send_signal(signal.SIGINT)  # Ctrl-C while the game waits for a choice
            rc = proc.wait(WAIT)
    finally:
        proc.kill()
    rest = "".join(lines.get(timeout=WAIT) for _ in range(lines.qsize()))
    assert rc == 0 and "Traceback" not in rest
    assert "game 1 stopped: the server stopped" in rest and "betrans play: stopped" in rest


# ---------------------------------------------------------------------------- the browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


@pytest.fixture
def live_server(run_dir):
    """The page served by uvicorn on a free port of 127.0.0.1, in a thread."""
    srv = PlayServer(run_dir, speed=40, timeout=WAIT, episodes=2, log=lambda m: None)
    sock = bind(0)
    uv = make_uvicorn(srv.app)
    thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    yield srv, url_of(sock)
    uv.should_exit = True
    thread.join(WAIT)
    sock.close()


@pytest.mark.skipif(
    not (CHROMIUM and CHROMEDRIVER),
    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)",
)
def test_a_person_plays_a_whole_game_in_the_browser(live_server, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    srv, url = live_server
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1000,760", "--no-first-run", "--disable-extensions"):  # fmt: skip
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        driver.set_page_load_timeout(WAIT)
        driver.get(url)
        wait = WebDriverWait(driver, WAIT)
        canvas = driver.find_element(By.ID, "field")

        def js(expr: str):  # an expression over the page's state, S = window.betransPlay
            return driver.execute_script(f"const S = window.betransPlay; return {expr};")

        # episode 1: a click on row 6 of the field
        wait.until(lambda d: js("S.choose"))
        x, y = js("S.rowCentre(6)")
        w, h = canvas.size["width"], canvas.size["height"]
        click = ActionChains(driver).move_to_element_with_offset(canvas, x - w / 2, y - h / 2)
        click.click().perform()
        wait.until(lambda d: js("S.frame.target") == 6)

        # episode 2: the keys; the cursor starts on the robot's row: up, up, down, Enter
        wait.until(lambda d: js("S.choose && S.frame.episode") == 2)
        expected = js("S.frame.robot") + 1
        driver.save_screenshot(str(tmp_path / "play_choosing.png"))
        canvas.send_keys(Keys.ARROW_UP, Keys.ARROW_UP, Keys.ARROW_DOWN, Keys.ENTER)
        wait.until(lambda d: js("S.final"))
        wait.until(lambda d: "Game over" in d.find_element(By.ID, "message").text)
        assert js("S.frame.target") == expected

        with urllib.request.urlopen(url + "api/game", timeout=WAIT) as r:
            server = json.load(r)
        page_score = driver.find_element(By.ID, "score").text
        assert server["status"] == "over" and server["episodes"] == 2
        assert page_score == f"{server['hits']} / {server['passes']}" and server["passes"] == 6
        assert driver.find_element(By.ID, "episodes-done").text == "2"
        final = js("S.final")
        assert (final["hits"], final["passes"]) == (server["hits"], server["passes"])
        assert js("S.notices") == []
        latency = js("S.latency")
        assert len(latency["applied"]) == 2 and len(latency["move"]) == 2
        latent = js("S.frame.latent")  # the oracle's: one-hot
        assert latent[expected] == 1.0 and sum(latent) == 1.0
        shot = tmp_path / "play.png"
        assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 1000
        shutil.copy(shot, "/tmp/play_screenshot.png")
    finally:
        driver.quit()


def test_a_game_is_recorded_as_a_dataset_and_replays(run_dir, tmp_path, capsys):
    pytest.importorskip("minari")
    from betrans import datasets
    from betrans.cli import main

    logs = []
    srv = PlayServer(run_dir, speed=100, timeout=WAIT, episodes=2, log=logs.append,
                     record=str(tmp_path))  # fmt: skip
    with TestClient(srv.app) as client, client.websocket_connect("/ws") as ws:
        msgs = _play_game(ws, choose=lambda req: req["reach_hi"])
    chosen = [m["reach_hi"] for m in msgs if m["type"] == "choose"]
    assert msgs[-1]["type"] == "over" and srv.game.recorded is not None
    assert logs[-1] == f"game 1 recorded: {srv.game.recorded}"
    rec = datasets.load(str(srv.game.recorded))
    assert [m["partner"] for m in rec.episodes] == ["person", "person"]
    assert [int(c) for m in rec.episodes for c in m["choices"]] == chosen
    # the person, replayed against the same robot: the same game
    assert main(["evaluate", "--robot", str(run_dir), "--dataset", str(srv.game.recorded),
                 "--json"]) == 0  # fmt: skip
    replay = json.loads(capsys.readouterr().out)
    assert sum(replay["returns"]) == msgs[-1]["hits"] and replay["episodes"] == 2


def test_a_game_is_recorded_into_a_relative_folder(run_dir, tmp_path, monkeypatch):
    """`play --record DIR` with a relative DIR played the whole game, then logged "game 1 not
    recorded" (a doubled path); the folder is resolved once, when the server starts."""
    pytest.importorskip("minari")
    from betrans import datasets

    monkeypatch.chdir(tmp_path)
    for record, where in (("ds", tmp_path / "ds"), ("", tmp_path / "env-ds")):
        monkeypatch.setenv(datasets.ENV_VAR, "env-ds")
        logs = []
        srv = PlayServer(run_dir, speed=100, timeout=WAIT, episodes=1, log=logs.append,
                         record=record)  # fmt: skip
        assert srv.record == str(where)
        monkeypatch.chdir(tmp_path / ".." if record else tmp_path)  # it does not move
        with TestClient(srv.app) as client, client.websocket_connect("/ws") as ws:
            assert _play_game(ws)[-1]["type"] == "over"
        monkeypatch.chdir(tmp_path)
        assert logs[-1] == f"game 1 recorded: {srv.game.recorded}", logs
        assert srv.game.recorded.parent == where / "betrans"
        assert len(datasets.load(str(srv.game.recorded)).episodes) == 1
