"""One game of ``betrans play``: the robot of a run folder against the person at the page.

``Game.run`` is the game thread: the co-pass core (``CoPassCore``, one environment) steps at
``speed`` steps per second, the robot acts greedily, and at each choice moment the core asks
the ``BrowserPartner``, which blocks this thread (never the server's event loop) until the
page answers. Every step is sent to the page as a frame (``send``, called from this thread;
the server hands it to its event loop). A time-out or a page that goes away ends the game
with a message on the page and in the terminal, without a traceback.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np

from betrans.envs.core import CoPassCore
from betrans.play.partner import BrowserPartner, ChoiceRequest, GameStopped, PageGone, shown
from betrans.play.robot import Robot

MIN_SPEED, MAX_SPEED = 0.5, 100.0  # steps per second
PAUSE_STEPS = 3  # ticks of pause between two episodes, to see the last pass end


def check_speed(value: Any, name: str = "--speed") -> float:
    """A speed in steps per second within [MIN_SPEED, MAX_SPEED] (``ValueError`` naming it)."""
    try:
        speed = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int past a float's
        speed = float("nan")
    if isinstance(value, bool) or not MIN_SPEED <= speed <= MAX_SPEED:
        raise ValueError(
            f"{name} {shown(value)}: the speed must be {MIN_SPEED:g} to {MAX_SPEED:g} steps per "
            "second"
        )
    return speed


class Game:
    """One game: ``episodes`` episodes (0: until the page goes), ``seed`` for the core's
    streams (observation noise). ``status``: "starting", "playing", "over" (all episodes
    played), "stopped" (time-out, page gone) or "error"; ``reason`` says why it stopped."""

    def __init__(
        self,
        make_robot: Callable[[], Robot],
        send: Callable[[dict], None],
        *,
        number: int = 1,
        speed: float = 5.0,
        timeout: float = 60.0,
        episodes: int = 0,
        seed: int | None = 0,
        log: Callable[[str], None] = print,
        record: str | None = None,
    ):
        self.make_robot, self.send, self.log = make_robot, send, log
        #: datasets folder the game is recorded to (``betrans.datasets``; "" the default
        #: one, None: not recorded); ``recorded``: the dataset written, if any
        self.record, self.recorded = record, None
        self.recorder: Any = None
        self.number, self.episodes, self.seed = number, episodes, seed
        self.speed = check_speed(speed)
        self.partner = BrowserPartner(timeout, on_request=self._ask)
        self.status, self.reason = "starting", ""
        self.hits = self.passes = self.episodes_done = 0
        self.method = ""
        #: milliseconds from the server receiving a choice to the frame of the step that
        #: applied it ("applied") and to the frame of the robot's next move ("move")
        self.latency_ms: dict[str, list[float]] = {"applied": [], "move": []}
        self._stop = threading.Event()

    # ------------------------------------------------------------------ from the server
    def stop(self, reason: str) -> None:
        """End the game from outside (the page went away): wakes a waiting ``choose``."""
        self._stop.set()
        self.partner.close(reason)

    def set_speed(self, value: Any) -> float:
        self.speed = check_speed(value, "speed")
        return self.speed

    def summary(self) -> dict[str, Any]:
        """The server's view of the game (the ``/api/game`` endpoint, the last message)."""
        return {
            "game": self.number,
            "status": self.status,
            "reason": self.reason,
            "method": self.method,
            "hits": self.hits,
            "passes": self.passes,
            "episodes": self.episodes_done,
            "speed": self.speed,
            "latency_ms": self.latency_ms,
        }

    # ------------------------------------------------------------------ the game thread
    def _ask(self, req: ChoiceRequest) -> None:
        """A choice moment, inside ``core.step``: the page first sees the game as it is now
        (at an arrival: the ball at the robot's column, the score with that pass)."""
        core = self._core
        self.send(self._frame(core, self._robot, int(core.hits[0]), int(core.pass_index)))
        self.send({"type": "choose", **asdict(req)})

    def _wait(self, seconds: float) -> None:
        if (seconds > 0 and self._stop.wait(seconds)) or self._stop.is_set():
            raise PageGone(self.partner.closed or "the game was stopped")

    def _frame(self, core: CoPassCore, robot: Robot, ep_hits: int, ep_passes: int) -> dict:
        z = robot.latent
        return {
            "type": "frame",
            "t": int(core.t),
            "T": int(core.T),
            "episode": self.episodes_done + 1,
            "ball": [float(core.S[0, 0]), float(core.S[0, 1])],
            "robot": int(core.robot_row[0]),
            "human": int(core.human_row[0]),
            "target": int(core.target[0]),
            "ep_hits": ep_hits,
            "ep_passes": ep_passes,
            "hits": self.hits + ep_hits,
            "passes": self.passes + ep_passes,
            "latent": None if z is None or z.size == 0 else [round(float(v), 4) for v in z],
        }

    def run(self) -> None:
        """Play until the episodes are done, the time runs out or the page goes."""
        try:
            self._play()
            self.status, self.reason = "over", f"all {self.episodes_done} episode(s) played"
        except GameStopped as err:
            self.status, self.reason = "stopped", str(err)
        except Exception as err:  # a bug or a robot that fails: said once, in one line
            self.status, self.reason = "error", f"{type(err).__name__}: {err}"
        score = f"score {self.hits} / {self.passes} passes in {self.episodes_done} episode(s)"
        self.log(f"game {self.number} {self.status}: {self.reason}; {score}")
        self._write_recording()
        self.send({"type": self.status, "message": self.reason, **self.summary()})

    def _play(self) -> None:
        self._robot = robot = self.make_robot()
        self.method = robot.method
        cfg = robot.env_config
        self._core = core = CoPassCore(cfg, 1, self.partner)
        core.seed(self.seed)
        if self.record is not None:
            from betrans.datasets import Recorder

            spec = str(robot.run_dir)
            self.recorder = Recorder(robot=spec, seed=self.seed, partner="person")
        self.send(
            {
                "type": "hello",
                "game": self.number,
                "method": robot.method,
                "run": robot.run_dir.name,
                "travel_steps": cfg.travel_steps,
                "n_targets": cfg.n_targets,
                "passes": cfg.passes,
                "target_changes": cfg.target_changes,
                "episode_steps": cfg.episode_steps,
                "episodes": self.episodes,
                "latent_dim": robot.latent_dim,
                "speed": self.speed,
                "timeout": self.partner.timeout,
            }
        )
        self.status = "playing"
        while not self.episodes or self.episodes_done < self.episodes:
            obs = core.reset()
            info = core.info()
            self.send(self._frame(core, robot, 0, 0))
            next_tick = time.perf_counter()
            done = False
            while not done:
                next_tick += 1.0 / self.speed
                self._wait(next_tick - time.perf_counter())
                answered = self.partner.choices
                action = robot.act(obs, info)
                res = core.step(np.array([action]))  # a choice moment waits for the page
                next_info = core.info()
                step = (obs, np.array([action]), res.reward, res.obs, res.truncated)
                robot.on_step(*step, info, next_info)
                if self.recorder is not None:
                    z = None if robot.latent is None else robot.latent.reshape(1, -1)
                    self.recorder.add(core, *step, info, next_info, z)
                obs, done, info = res.obs, res.truncated, next_info
                self.send(self._frame(core, robot, int(core.hits[0]), int(core.pass_index)))
                self._stamp(answered)
                if self.partner.choices != answered:  # it waited: the clock starts again
                    next_tick = time.perf_counter()
            self.hits += int(core.hits[0])
            self.passes += int(core.pass_index)
            self.episodes_done += 1
            self.send({"type": "episode", **self.summary()})
            if not self.episodes or self.episodes_done < self.episodes:
                self._wait(PAUSE_STEPS / self.speed)

    def _write_recording(self) -> None:
        """The game's whole episodes as a dataset (one line in the terminal, never raises)."""
        rec = self.recorder
        if rec is None:
            return
        if not rec.episodes:
            self.log(f"game {self.number}: no whole episode played, nothing recorded")
            return
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        name = f"betrans/play-{stamp}-g{self.number}"
        try:
            self.recorded = rec.write(name, self.record or None, "a person played the human")
            self.log(f"game {self.number} recorded: {self.recorded}")
        except (ValueError, OSError) as err:
            self.log(f"game {self.number} not recorded: {err}")

    def _stamp(self, answered: int) -> None:
        """Latency of the frame just sent, measured from the choice it answers."""
        received = self.partner.received_at
        if received is None:
            return
        ms = (time.perf_counter() - received) * 1e3
        if self.partner.choices != answered:
            self.latency_ms["applied"].append(round(ms, 3))
        elif len(self.latency_ms["move"]) < len(self.latency_ms["applied"]):
            self.latency_ms["move"].append(round(ms, 3))
