"""The person at the browser as a co-pass ``Partner``: ``choose`` waits for the page's choice.

The game thread calls ``choose(history)`` inside ``CoPassCore.step`` (a choice moment); it
announces the moment through ``on_request`` and blocks until the page's ``submit(target)``,
at most ``timeout`` seconds. It never returns a made-up target: when the time runs out it
raises ``ChoiceTimeout``, and when the page has gone (``close``) it raises ``PageGone``;
both are ``GameStopped``, which the game loop catches to end that game cleanly.

``submit`` and ``close`` may be called from any thread (the server's event loop): a
``queue.Queue`` carries the answer, so the event loop never waits on the game.
"""

from __future__ import annotations

import queue
import reprlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from betrans.humans.partner import PassHistory

_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxlong, _SHORT.maxother = 3, 40, 40, 40


def shown(value: object) -> str:
    """``repr(value)`` cut short (a 400-digit number, a deep list), for a notice's text."""
    return _SHORT.repr(value)


class GameStopped(Exception):
    """The game cannot go on; ``str()`` is the message shown on the page and the terminal."""


class ChoiceTimeout(GameStopped):
    """No target was chosen within the time limit."""


class PageGone(GameStopped):
    """The page closed, reloaded or lost its connection while a target was awaited."""


@dataclass(frozen=True)
class ChoiceRequest:
    """What the page is asked at a choice moment: the rows the robot can still reach in time
    (the human of co-pass is collaborative and passes only there), the time limit and, at
    an arrival (the "pass" mode), whether the robot hit the pass that just arrived."""

    pass_index: int
    episode: int
    robot_row: int
    reach_lo: int
    reach_hi: int
    timeout: float
    last_hit: bool | None  # whether the robot hit the pass that just arrived (None: first)


_CLOSED = object()  # the queue's sentinel: the page has gone


class BrowserPartner:
    """One person, one page. A ``Partner``: ``reset(rng)`` and ``choose(history) -> int``.

    ``timeout``: seconds to wait for each choice. ``on_request(ChoiceRequest)`` is called
    (in the game thread) when a choice is awaited. ``received_at`` is the
    ``time.perf_counter()`` of the last accepted choice (for latency figures).
    Copies (the env deep-copies a partner instance per environment) are the object itself:
    there is one page behind it.
    """

    def __init__(
        self, timeout: float = 60.0, on_request: Callable[[ChoiceRequest], None] | None = None
    ):
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 seconds, got {timeout!r}")
        self.timeout = float(timeout)
        self.on_request = on_request
        self._answers: queue.Queue = queue.Queue()
        self._request: ChoiceRequest | None = None
        self._closed: str | None = None
        self.received_at: float | None = None
        self.choices = 0

    def __deepcopy__(self, memo: dict) -> BrowserPartner:
        return self

    # ------------------------------------------------------------------ the page's side
    @property
    def closed(self) -> str | None:
        """Why the page has gone (``close``'s reason), or None while it is there."""
        return self._closed

    @property
    def waiting(self) -> ChoiceRequest | None:
        """The choice moment being awaited, or None."""
        return self._request

    def submit(self, target: int) -> str | None:
        """The page's choice. Returns None when accepted, else why it is refused (no choice
        awaited, or a row the robot cannot reach in time)."""
        req = self._request
        if req is None:
            return "no target is awaited now"
        if not isinstance(target, int) or isinstance(target, bool):
            return f"target must be a row number, got {shown(target)}"
        if not req.reach_lo <= target <= req.reach_hi:
            return (
                f"row {shown(target)} is out of reach: choose a row in "
                f"{req.reach_lo}..{req.reach_hi}"
            )
        self._answers.put((target, time.perf_counter()))
        return None

    def close(self, reason: str = "the page went away") -> None:
        """The page has gone: a waiting ``choose`` (and every later one) raises ``PageGone``."""
        if self._closed is None:
            self._closed = reason
        self._answers.put(_CLOSED)

    # ------------------------------------------------------------------ the Partner protocol
    def reset(self, rng: np.random.Generator) -> None:
        """A new session: nothing to draw, the person stays who they are."""

    def choose(self, history: PassHistory) -> int:
        if self._closed is not None:
            raise PageGone(self._closed)
        while True:  # drop a choice left from before this moment (a double click)
            try:
                stale = self._answers.get_nowait()
            except queue.Empty:
                break
            if stale is _CLOSED:
                raise PageGone(self._closed or "the page went away")
        req = ChoiceRequest(
            pass_index=int(history.pass_index),
            episode=int(history.episode),
            robot_row=int(history.robot_row[0]),
            reach_lo=int(history.reach_lo[0]),
            reach_hi=int(history.reach_hi[0]),
            timeout=self.timeout,
            last_hit=bool(history.past_hit[0, -1]) if history.pass_index > 0 else None,
        )
        self._request = req
        try:
            if self.on_request is not None:
                self.on_request(req)
            try:
                answer = self._answers.get(timeout=self.timeout)
            except queue.Empty:
                raise ChoiceTimeout(
                    f"no target was chosen within {self.timeout:g} s (the time limit, "
                    "--timeout): the game stopped"
                ) from None
        finally:
            self._request = None
        if answer is _CLOSED:
            raise PageGone(self._closed or "the page went away")
        target, self.received_at = answer
        self.choices += 1
        return target
