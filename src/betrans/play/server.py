"""The web server of ``betrans play``: one page, one websocket, one game at a time.

Routes (Starlette; served by uvicorn on 127.0.0.1):

* ``GET /`` -- the page (``static/index.html``, package data; a <canvas>, no build step);
* ``GET /api/game`` -- the server's view of the current or last game as JSON (score, status,
  latency figures);
* ``WS /ws`` -- a game. The server sends ``hello`` (the game's sizes, the method), one
  ``frame`` per step, ``choose`` at each choice moment (the reachable rows, the time limit,
  whether the robot hit the pass that just arrived; after a ``frame`` of the game at that
  moment), ``episode`` after each episode and, last, ``over`` / ``stopped`` / ``error``
  with the final score; then it closes the socket. The page sends ``{"type": "choose",
  "target": ROW}`` and ``{"type": "speed", "value": STEPS_PER_SECOND}``; a message it
  cannot take (not JSON text, over ``MAX_MESSAGE`` characters, nested too deep, a value out
  of range) is answered by ``{"type": "notice", "message": ...}`` and the game goes on.

Only the server's own address and loopback names are answered, and websockets only from
their pages (``guard.HostOriginGuard``; ``allow_hosts`` / ``allow_origins`` add to them).

The game runs in its own thread (``Game.run``); it hands messages to the event loop with
``call_soon_threadsafe``, and the page's choices reach it through the partner's queue, so
the event loop never blocks. A page that goes away stops its game; the server goes on, and
the next page that connects starts a new game.
"""

from __future__ import annotations

import asyncio
import errno
import json
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from betrans.play.game import Game, check_speed
from betrans.play.guard import HostOriginGuard, check_allow_host, check_allow_origin
from betrans.play.partner import shown
from betrans.play.robot import Robot

HOST = "127.0.0.1"
JOIN_SECONDS = 5.0  # how long a closing page waits for its game thread to end
SERVER_STOPPING = 1012  # the close code uvicorn gives open websockets when it shuts down
MAX_MESSAGE = 4096  # characters of a page's message; a longer one is answered by a notice
MAX_FRAME = 1 << 20  # bytes of a websocket message uvicorn takes; a longer one closes it
MESSAGE_TOO_BIG = 1009  # the close code of such a message


def log_stderr(message: str) -> None:
    print(f"betrans play: {message}", file=sys.stderr, flush=True)


def page_html() -> str:
    return (resources.files("betrans.play") / "static" / "index.html").read_text("utf-8")


class PlayServer:
    """The app (``.app``) for the robot of ``run_dir``. The robot is loaded once here, so a
    broken run folder fails before anything is served; each later game loads a fresh copy
    (a new session: the robot's history starts empty)."""

    def __init__(
        self,
        run_dir: Path,
        *,
        spec: str | None = None,
        speed: float = 5.0,
        timeout: float = 60.0,
        episodes: int = 0,
        seed: int | None = 0,
        log: Callable[[str], None] = log_stderr,
        record: str | None = None,
        allow_hosts: Sequence[str] = (),
        allow_origins: Sequence[str] = (),
    ):
        self.run_dir, self.spec = Path(run_dir), spec or str(run_dir)
        #: datasets folder each game is recorded to (given "": the default one), absolute:
        #: resolved once, now
        self.record = record
        if record is not None:
            from betrans.datasets import _minari, datasets_root

            _minari()  # the datasets extra: fails before anything is served
            self.record = str(datasets_root(record or None))
        self.speed = check_speed(speed)
        if not timeout > 0:
            raise ValueError(f"--timeout {timeout!r}: the time limit must be > 0 seconds")
        if episodes < 0:
            raise ValueError(f"--episodes {episodes!r}: must be >= 0 (0: until the page closes)")
        self.timeout, self.episodes, self.seed, self.log = timeout, episodes, seed, log
        #: the hosts and origins answered besides the server's own (guard.py); checked now
        one = lambda v: [v] if isinstance(v, str) else v  # noqa: E731 (a str: one entry)
        self.allow_hosts = [check_allow_host(h) for h in one(allow_hosts)]
        self.allow_origins = [check_allow_origin(o) for o in one(allow_origins)]
        self._spare: Robot | None = Robot(self.run_dir, self.spec)  # fails early if broken
        self.method = self._spare.method
        self.game: Game | None = None
        self.thread: threading.Thread | None = None
        self.games = 0
        self.app = Starlette(
            routes=[
                Route("/", self.index),
                Route("/api/game", self.api_game),
                WebSocketRoute("/ws", self.websocket),
            ],
            middleware=[
                Middleware(
                    HostOriginGuard,
                    allow_hosts=self.allow_hosts,
                    allow_origins=self.allow_origins,
                    log=log,
                )
            ],
        )

    def _robot(self) -> Robot:
        robot, self._spare = self._spare, None
        return robot if robot is not None else Robot(self.run_dir, self.spec)

    async def index(self, request: Request) -> HTMLResponse:
        return HTMLResponse(page_html())

    async def api_game(self, request: Request) -> JSONResponse:
        if self.game is None:
            return JSONResponse({"game": 0, "status": "none", "method": self.method})
        return JSONResponse(self.game.summary())

    @property
    def busy(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    async def websocket(self, ws: WebSocket) -> None:
        await ws.accept()
        if self.busy:
            await ws.send_json(
                {
                    "type": "error",
                    "message": "a game is already being played in another page; close it "
                    "(or wait for it to end) and reload this one",
                }
            )
            await ws.close()
            return
        loop = asyncio.get_running_loop()
        outbox: asyncio.Queue = asyncio.Queue()

        def send(message: dict) -> None:  # from the game thread
            loop.call_soon_threadsafe(outbox.put_nowait, message)

        self.games += 1
        game = Game(
            self._robot,
            send,
            number=self.games,
            speed=self.speed,
            timeout=self.timeout,
            episodes=self.episodes,
            seed=self.seed,
            log=self.log,
            record=self.record,
        )
        self.game = game
        self.thread = thread = threading.Thread(
            target=game.run, name=f"betrans-play-game-{game.number}", daemon=True
        )
        thread.start()
        sender = asyncio.create_task(self._forward(ws, outbox))
        reason = "the page went away"
        try:
            while True:
                receiver = asyncio.create_task(ws.receive())
                done, _ = await asyncio.wait(
                    {receiver, sender}, return_when=asyncio.FIRST_COMPLETED
                )
                if sender in done:  # the game ended and the socket is closed
                    receiver.cancel()
                    break
                reply = self._take(game, receiver.result())
                if reply is not None:
                    await ws.send_json(reply)
        except WebSocketDisconnect as err:
            if err.code == SERVER_STOPPING:
                reason = "the server stopped"
            elif err.code == MESSAGE_TOO_BIG:
                reason = f"the page sent a message over {MAX_FRAME} bytes"
        except RuntimeError:
            pass  # the socket closed under us: the page went away
        finally:
            game.stop(reason)
            sender.cancel()
            await asyncio.to_thread(thread.join, JOIN_SECONDS)

    async def _forward(self, ws: WebSocket, outbox: asyncio.Queue) -> None:
        """Send the game's messages in order; after its last one, close the socket."""
        while True:
            message = await outbox.get()
            try:
                await ws.send_json(message)
            except Exception:  # the page has gone; the receiver notices it too
                return
            if message["type"] in ("over", "stopped", "error"):
                try:
                    await ws.close()
                except Exception:
                    pass
                return

    def _take(self, game: Game, message: dict) -> dict | None:
        """One websocket message of the page (the ASGI event): its text to ``_handle``."""
        if message["type"] == "websocket.disconnect":
            raise WebSocketDisconnect(message.get("code", 1000), message.get("reason"))
        text = message.get("text")
        if text is None:
            return notice(
                'a binary message cannot be taken: send JSON text, e.g. {"type": '
                '"choose", "target": ROW}'
            )
        return self._handle(game, text)

    def _handle(self, game: Game, text: str) -> dict | None:
        """One message of the page; a notice back when it cannot be taken."""
        if len(text) > MAX_MESSAGE:
            return notice(
                f"a message of {len(text)} characters is too long (at most {MAX_MESSAGE})"
            )
        try:
            message: Any = json.loads(text)
        except (ValueError, RecursionError):  # not JSON, an int of > 4300 digits, too deep
            message = None
        if not isinstance(message, dict) or "type" not in message:
            return notice(f"not a message: {text[:80]!r}")
        kind = message["type"]
        if kind == "choose":
            why = game.partner.submit(message.get("target"))
            return None if why is None else notice(why)
        if kind == "speed":
            try:
                return {"type": "speed", "value": game.set_speed(message.get("value"))}
            except ValueError as err:
                return notice(str(err))
        return notice(f"unknown message type {shown(kind)}")


def notice(message: str) -> dict:
    return {"type": "notice", "message": message}


# ---------------------------------------------------------------------------- serving
def bind(port: int, host: str = HOST) -> socket.socket:
    """A listening socket on ``host:port`` (0: any free port); ``ValueError`` naming --port
    when the port is out of range or in use."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"--port {port!r}: must be 0..65535 (0: any free port)")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        why = "is in use" if err.errno == errno.EADDRINUSE else f"cannot be used ({err.strerror})"
        raise ValueError(
            f"--port {port}: {host}:{port} {why}; choose another with --port (0: any free port)"
        ) from None
    sock.listen(64)  # connections wait in the backlog until uvicorn accepts them
    return sock


def make_uvicorn(app: Any) -> Any:
    import uvicorn

    config = uvicorn.Config(
        app,
        log_level="warning",
        ws="websockets-sansio",
        ws_max_size=MAX_FRAME,
        lifespan="off",
        timeout_graceful_shutdown=2,
    )
    return uvicorn.Server(config)


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://{host}:{port}/"


def serve(server: PlayServer, sock: socket.socket, open_browser: bool = True) -> None:
    """Serve the page on ``sock`` (from ``bind``) until Ctrl-C, opening it in the browser
    unless told not to."""
    url = url_of(sock)
    server.log(f"robot {server.spec} ({server.method}); play at {url} (Ctrl-C to stop)")
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    make_uvicorn(server.app).run(sockets=[sock])
