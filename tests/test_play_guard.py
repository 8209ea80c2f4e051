"""`betrans play`: who the server answers (its Host and Origin checks, `--allow-host`,
`--allow-origin`) and the page's messages it cannot take (each a notice; the game goes on)."""

import contextlib
import json
import threading
import urllib.error
import urllib.request

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from test_play import WAIT, _play_game
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from betrans.cli import main
from betrans.play.guard import check_allow_host, check_allow_origin, split_host
from betrans.play.server import MAX_FRAME, MAX_MESSAGE, PlayServer, bind, make_uvicorn
from betrans.testing import TINY_ARGV as ARGV

EVIL = "http://evil.example"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny trained oracle run folder (seconds to train), as in test_play.py."""
    out = tmp_path_factory.mktemp("runs")
    assert main([*ARGV, "--out", str(out)]) == 0
    (found,) = out.iterdir()
    return found


def _server(run_dir, **kw):
    logs: list[str] = []
    kw = {"speed": 50, "timeout": WAIT, "episodes": 1, "log": logs.append, **kw}
    return PlayServer(run_dir, **kw), logs


@contextlib.contextmanager
def _serving(srv):
    """``srv`` served by uvicorn on a free port of 127.0.0.1, in a thread; its port."""
    sock = bind(0)
    uv = make_uvicorn(srv.app)
    thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        yield sock.getsockname()[1]
    finally:
        uv.should_exit = True
        thread.join(WAIT)
        sock.close()


def _get(url, **headers):
    """(status, body) of a GET of ``url`` with these headers."""
    try:
        with urllib.request.urlopen(
            urllib.request.Request(url, headers=headers), timeout=WAIT
        ) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode()


def _until(ws, kind):
    """The next message of type ``kind`` on a websockets client (the game's last one if it
    ends first), answering every other choice with the lowest reachable row."""
    while True:
        m = json.loads(ws.recv(timeout=WAIT))
        if m["type"] in (kind, "over", "stopped", "error"):
            return m
        if m["type"] == "choose":
            ws.send(json.dumps({"type": "choose", "target": m["reach_lo"]}))


# ---------------------------------------------------------------------------- hosts, origins
def test_requests_for_other_hosts_get_400(run_dir):
    srv, logs = _server(run_dir)
    with TestClient(srv.app) as client:  # the test client's own address: http://testserver
        assert client.get("/").status_code == 200
        assert client.get("/", headers={"host": "localhost"}).status_code == 200
        for host in ("evil.example", "evil.example:80", "localhost:9999", "", "a b"):
            for path in ("/", "/api/game"):
                r = client.get(path, headers={"host": host})
                assert r.status_code == 400, (host, path)
                assert "is not allowed (see betrans play --allow-host)" in r.text
        assert r.text.startswith("host 'a b' is not allowed")
    assert logs[0] == "refused a request: host 'evil.example' is not allowed (see betrans play " \
        "--allow-host)"  # fmt: skip
    assert len(logs) == 5  # one line for each host refused, not for each request


def test_requests_from_pages_of_other_origins_get_403(run_dir):
    srv, _ = _server(run_dir)
    with TestClient(srv.app) as client:
        r = client.get("/api/game", headers={"origin": EVIL})
        assert r.status_code == 403
        assert r.text == f"origin {EVIL!r} is not allowed (see betrans play --allow-origin)\n"
        assert client.get("/", headers={"origin": "null"}).status_code == 403
        assert client.get("/", headers={"origin": "http://testserver"}).status_code == 200


def test_a_websocket_from_another_origin_or_host_is_closed_before_any_game(run_dir):
    srv, logs = _server(run_dir)
    with TestClient(srv.app) as client:
        for headers in ({"origin": EVIL}, {"origin": "http://testserver:8765"}, {"host": "x.y"}):
            with pytest.raises(WebSocketDisconnect) as err:
                with client.websocket_connect("/ws", headers=headers) as ws:
                    ws.receive_json()
            assert err.value.code == 1008 and "is not allowed" in err.value.reason
        assert srv.games == 0 and srv.game is None and srv.thread is None
        assert client.get("/api/game").json()["status"] == "none"
        with client.websocket_connect("/ws", headers={"origin": "http://testserver"}) as ws:
            assert _play_game(ws)[-1]["type"] == "over"  # the server's own page plays
    assert logs[0] == f"refused a websocket: origin {EVIL!r} is not allowed (see betrans play " \
        "--allow-origin)"  # fmt: skip


def test_allow_host_and_allow_origin_add_to_the_defaults(run_dir):
    srv, _ = _server(run_dir, allow_hosts=["MyBox.lan", "other.lan:9000"], allow_origins=[
        "https://app.example"])  # fmt: skip
    with TestClient(srv.app) as client:
        ok = {"mybox.lan", "mybox.lan:80", "other.lan:9000", "localhost", "testserver"}
        for host in ok | {"mybox.lan:81", "other.lan", "evil.example"}:
            assert client.get("/", headers={"host": host}).status_code == (
                200 if host in ok else 400
            ), host
        for origin in ("http://mybox.lan", "https://app.example", "https://app.example:443"):
            assert client.get("/", headers={"origin": origin}).status_code == 200, origin
        for origin in ("https://app.example:444", "http://app.example", EVIL):
            assert client.get("/", headers={"origin": origin}).status_code == 403, origin
        with client.websocket_connect("/ws", headers={"origin": "https://app.example"}) as ws:
            assert _play_game(ws)[-1]["type"] == "over"
    assert _server(run_dir, allow_hosts="mybox.lan")[0].allow_hosts == ["mybox.lan"]  # one entry
    srv, _ = _server(run_dir, allow_hosts=["*"], allow_origins=["*"])
    with TestClient(srv.app) as client:
        assert client.get("/", headers={"host": "evil.example", "origin": EVIL}).status_code == 200


def test_the_allow_entries_are_checked():
    assert check_allow_host(" MyBox.LAN:8765 ") == "mybox.lan:8765"
    assert check_allow_origin("HTTP://MyBox.lan/") == "http://mybox.lan:80"
    assert split_host("[::1]:8765") == ("[::1]", 8765) and split_host("a:0") is None
    for bad in ("a b", "http://x", "x:70000", "x:", ""):
        with pytest.raises(ValueError, match=r"^--allow-host .*: must be a host name"):
            check_allow_host(bad)
    for bad in ("mybox.lan", "http://x/page", "ftp://x", "null", "http://u@x", "http://x?a"):
        with pytest.raises(ValueError, match=r"^--allow-origin .*: must be an origin"):
            check_allow_origin(bad)


@pytest.mark.parametrize(
    "args, error",
    [
        (["--allow-host", "my box"], "--allow-host 'my box': must be a host name or address"),
        (["--allow-origin", "http://x/a"], "--allow-origin 'http://x/a': must be an origin"),
    ],
)
def test_play_bad_allow_entries_are_one_line(args, error, run_dir, capsys):
    assert main(["play", "--no-browser", "--port", "0", "--robot", str(run_dir), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error: ") and error in err and err.count("\n") == 1


def test_the_real_server_answers_its_own_address_only(run_dir):
    """Under uvicorn the server's address is its socket's: 127.0.0.1 and the port it got."""
    srv, _ = _server(run_dir, allow_hosts=["mybox.lan"])
    with _serving(srv) as port:
        url = f"http://127.0.0.1:{port}/"
        assert _get(url)[0] == 200
        assert _get(url, Host=f"localhost:{port}")[0] == 200
        assert _get(url, Host=f"mybox.lan:{port}")[0] == 200
        status, body = _get(url + "api/game", Host=f"evil.example:{port}")  # DNS rebinding
        assert status == 400 and "host 'evil.example:" in body
        assert _get(url, Host=f"127.0.0.1:{port + 1}")[0] == 400
        assert _get(url, Origin=EVIL)[0] == 403
        ws_url = f"ws://127.0.0.1:{port}/ws"
        with pytest.raises(InvalidStatus) as err:
            connect(ws_url, origin=EVIL, open_timeout=WAIT)
        assert err.value.response.status_code == 403 and srv.games == 0
        with connect(ws_url, origin=f"http://localhost:{port}", open_timeout=WAIT) as ws:
            assert json.loads(ws.recv(timeout=WAIT))["type"] == "hello"


# ---------------------------------------------------------------------------- bad messages
DEEP = "[" * 500 + "]" * 500  # within the recursion limit of json.loads


@pytest.mark.parametrize(
    "sent, expected",
    [
        (b'{"type": "choose", "target": 1}', "a binary message cannot be taken: send JSON text"),
        (
            '{"type":"speed","value":' + "9" * 400 + "}",
            "speed 999999999999999999...9999999999999999999: the speed must be",
        ),
        (
            "[" * 200_000 + "]" * 200_000,
            f"of 400000 characters is too long (at most {MAX_MESSAGE})",
        ),
        ("[" * 2000 + "]" * 2000, "not a message: '[[[["),  # past the recursion limit
        ('{"type":"choose","target":' + DEEP + "}", "target must be a row number, got [[[[...]]]]"),
        (
            '{"type":"choose","target":' + "7" * 400 + "}",
            "row 777777777777777777...7777777777777777777 is out of reach",
        ),
        ('{"type":"speed","value":NaN}', "speed nan: the speed must be 0.5 to 100"),
        ('{"type":"speed","value":1e999}', "speed inf: the speed must be"),
        ('{"type":"speed","value":true}', "speed True: the speed must be"),
        ('{"type":"choose","target":-1}', "row -1 is out of reach"),
        ('{"type":"choose","target":2.0}', "target must be a row number, got 2.0"),
        ("9" * 5000, f"a message of 5000 characters is too long (at most {MAX_MESSAGE})"),
        ('["choose", 1]', "not a message"),
        ('"choose"', "not a message"),
        ('{"target": 1}', "not a message"),
        ('{"type": {"a": [1]}}', "unknown message type {'a': [1]}"),
        ('{"type": "' + "x" * 1000 + '"}', "unknown message type 'xxxxxxxxxxxx"),
    ],
    ids=lambda v: v if len(v) < 30 else f"{v[:12]!s}..{len(v)}",
)
def test_what_cannot_be_taken_gets_a_notice_and_the_game_goes_on(sent, expected, run_dir, capfd):
    """Over the real server (uvicorn), with every wait bounded."""
    srv, _ = _server(run_dir)
    with _serving(srv) as port, connect(f"ws://127.0.0.1:{port}/ws", open_timeout=WAIT) as ws:
        req = _until(ws, "choose")
        ws.send(sent)
        reply = json.loads(ws.recv(timeout=WAIT))
        assert reply["type"] == "notice" and expected in reply["message"]
        assert len(reply["message"]) < 200
        assert srv.busy and srv.game.speed == 50.0 and srv.game.partner.choices == 0
        ws.send(json.dumps({"type": "choose", "target": req["reach_lo"]}))
        assert _until(ws, "over")["type"] == "over"
    assert "Traceback" not in capfd.readouterr().err


def test_a_binary_frame_on_the_real_server_gets_a_notice(run_dir, capfd):
    srv, logs = _server(run_dir)
    with _serving(srv) as port, connect(f"ws://127.0.0.1:{port}/ws", open_timeout=WAIT) as ws:
        _until(ws, "choose")
        ws.send(b"\x00\xff")
        assert "a binary message" in json.loads(ws.recv(timeout=WAIT))["message"]
        ws.send("[" * 200_000 + "]" * 200_000)
        assert "is too long" in json.loads(ws.recv(timeout=WAIT))["message"]
        ws.send("x" * (MAX_FRAME + 1))  # past what the server reads: the socket is closed
        with pytest.raises(ConnectionClosed) as err:
            while True:
                ws.recv(timeout=WAIT)
        assert err.value.rcvd.code == 1009
        srv.thread.join(WAIT)
    assert srv.game.reason == f"the page sent a message over {MAX_FRAME} bytes"
    assert logs == [f"game 1 stopped: the page sent a message over {MAX_FRAME} bytes; score 0 / 0 "
                    "passes in 0 episode(s)"]  # fmt: skip
    assert "Traceback" not in capfd.readouterr().err
