"""Pictures of co-pass: RGB frames and text for ``render()``, rollouts and the paper's figures.

* ``render_rgb`` / ``render_ansi``: one environment of a ``CoPassCore`` as an image (numpy
  only, a quarter to one millisecond a frame) or as text. The field has N+1 columns (the
  robot's paddle on column 0, the human's on column N) and K rows, row 0 at the bottom.
* ``record_rollout``: a scripted or learned robot plays a few episodes; every step of one
  environment is kept (true positions, target, reward) in a ``Rollout``.
* ``plot_snapshots`` / ``plot_traces``: the paper's figures "snapshots of the ball's
  positions ... when the ball is moving from the robot agent to the human agent's paddle"
  and "traces of the ball ... over five episodes; traces are only kept if the ball hits the
  robot agent's paddle" (matplotlib, Agg; imported only when a figure is drawn).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from betrans.envs.config import CoPassConfig
from betrans.envs.core import CoPassCore

if TYPE_CHECKING:
    from matplotlib.figure import Figure

CELL = 24  # pixels per field cell
STRIP = 10  # pixels of the status strip above the field (one slot per pass)

# colours (RGB)
BACKGROUND = np.array((22, 26, 36), dtype=np.uint8)
GRID = np.array((44, 50, 64), dtype=np.uint8)
ROBOT_SIDE = np.array((26, 34, 54), dtype=np.uint8)  # tint of column 0
HUMAN_SIDE = np.array((44, 30, 30), dtype=np.uint8)  # tint of column N
ROBOT = np.array((60, 130, 255), dtype=np.uint8)
HUMAN = np.array((255, 110, 45), dtype=np.uint8)
BALL = np.array((255, 224, 60), dtype=np.uint8)
TARGET = np.array((110, 220, 120), dtype=np.uint8)
HIT = np.array((80, 200, 100), dtype=np.uint8)
MISS = np.array((220, 70, 60), dtype=np.uint8)
PENDING = np.array((60, 66, 80), dtype=np.uint8)

_BASE: dict[tuple[int, int, int], np.ndarray] = {}  # empty fields, by (N, K, cell)
_CENTRES = np.arange(8192) + 0.5  # pixel centres along an axis


def frame_shape(travel_steps: int, n_targets: int, cell: int = CELL) -> tuple[int, int, int]:
    """(H, W, 3) of a frame: the status strip above K rows, N+1 columns."""
    return (STRIP + n_targets * cell, (travel_steps + 1) * cell, 3)


def field_xy(col: float, row: float, n_targets: int, cell: int = CELL) -> tuple[float, float]:
    """Pixel coordinates (x, y) of the centre of field position (col, row) in a frame."""
    return (col + 0.5) * cell, STRIP + (n_targets - 1 - row + 0.5) * cell


def _base(n: int, k: int, cell: int) -> np.ndarray:
    key = (n, k, cell)
    if key not in _BASE:
        img = np.empty(frame_shape(n, k, cell), dtype=np.uint8)
        img[:] = BACKGROUND
        field = img[STRIP:]
        field[:, :cell] = ROBOT_SIDE
        field[:, n * cell :] = HUMAN_SIDE
        field[::cell, :] = GRID  # a thin line at the top of every row and column
        field[:, ::cell] = GRID
        field[-1, :] = GRID
        field[:, -1] = GRID
        _BASE[key] = img
    return _BASE[key]


def _disc(img: np.ndarray, cx: float, cy: float, r: float, color: np.ndarray, alpha=1.0) -> None:
    """Blend an anti-aliased disc into ``img`` (pixels within 0.5 of the centre get ``color``)."""
    h, w = img.shape[:2]
    x0, x1 = max(int(cx - r - 1), 0), min(int(cx + r + 2), w)
    y0, y1 = max(int(cy - r - 1), 0), min(int(cy + r + 2), h)
    if x0 >= x1 or y0 >= y1:
        return
    dx, dy = _CENTRES[x0:x1] - cx, _CENTRES[y0:y1, None] - cy
    d = np.sqrt(dx * dx + dy * dy)
    cover = np.minimum(np.maximum(r + 0.5 - d, 0.0), 1.0)[..., None] * alpha
    patch = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = np.rint(patch + (color - patch) * cover).astype(np.uint8)


def _paddle(img: np.ndarray, col: int, row: int, k: int, cell: int, left: bool, color) -> None:
    thick = max(cell // 4, 2)
    y0 = STRIP + (k - 1 - row) * cell + 2
    x0 = col * cell + 2 if left else (col + 1) * cell - 2 - thick
    img[y0 : y0 + cell - 3, x0 : x0 + thick] = color


def _status(img: np.ndarray, core: CoPassCore, i: int) -> None:
    """One slot per pass of the episode (green hit, red miss, grey to come) and a time bar."""
    w = img.shape[1]
    passes = core.cfg.passes
    done = min(core.pass_index, core.n_rec)
    state = np.zeros(passes, dtype=np.int64)  # 0 to come, 1 hit, 2 miss
    if done:
        state[:done] = np.where(core.rec_hit[i, core.n_rec - done : core.n_rec], 1, 2)
    colours = np.stack([PENDING, HIT, MISS])
    slot = np.arange(w) * passes // w
    row = colours[state[slot]]
    if w >= 4 * passes:  # a gap between slots when they are wide enough
        row[np.r_[1:w][slot[1:] != slot[:-1]]] = BACKGROUND
    img[1 : STRIP - 3] = row
    img[STRIP - 2 : STRIP - 1, : int(round(w * core.t / core.T))] = (150, 156, 170)


def render_rgb(
    core: CoPassCore, i: int, trail: Sequence[tuple[float, float]] = (), cell: int = CELL
) -> np.ndarray:
    """Environment ``i`` of ``core`` as an (H, W, 3) uint8 image.

    Robot paddle (blue) on column 0, human paddle (orange) on column N, the ball (yellow) at
    its true position, fading discs at the ``trail`` positions (col, row; oldest first), a
    green outline on column 0 around the human's current target, and above the field one
    slot per pass (green hit, red miss, grey to come) with a bar for the time elapsed.
    """
    n, k = core.N, core.K
    img = _base(n, k, cell).copy()
    _status(img, core, i)
    target = int(core.target[i])
    if target >= 0:  # outline of the target cell
        y0 = STRIP + (k - 1 - target) * cell
        img[y0 + 1 : y0 + cell, [1, cell - 1]] = TARGET
        img[[y0 + 1, y0 + cell - 1], 1:cell] = TARGET
    _paddle(img, 0, int(core.robot_row[i]), k, cell, True, ROBOT)
    _paddle(img, n, int(core.human_row[i]), k, cell, False, HUMAN)
    m = len(trail)
    for j, (col, row) in enumerate(trail):
        x, y = field_xy(col, row, k, cell)
        fresh = (j + 1) / m
        _disc(img, x, y, cell * (0.08 + 0.12 * fresh), BALL, 0.15 + 0.45 * fresh)
    x, y = field_xy(float(core.ball_col[i]), float(core.ball_row[i]), k, cell)
    _disc(img, x, y, cell * 0.32, BALL)
    return img


def render_ansi(core: CoPassCore, i: int) -> str:
    """Environment ``i`` as text: a status line, then the rows from the top (row K-1).

    Each row is the robot's slot ('R' its paddle, '+' the human's target), the N+1 field
    columns ('o' the ball, '.' empty) and the human's slot ('H' its paddle).
    """
    n, k = core.N, core.K
    col = int(round(float(core.ball_col[i])))
    ball = int(round(float(core.ball_row[i])))
    robot, human, target = int(core.robot_row[i]), int(core.human_row[i]), int(core.target[i])
    lines = [
        f"t={core.t}/{core.T} pass={core.pass_index}/{core.cfg.passes} "
        f"hits={int(core.hits[i])} misses={int(core.misses[i])} target={target}"
    ]
    for row in range(k - 1, -1, -1):
        cells = ["o" if (row == ball and c == col) else "." for c in range(n + 1)]
        left = "R" if row == robot else ("+" if row == target else " ")
        lines.append(left + "".join(cells) + ("H" if row == human else " "))
    return "\n".join(lines)


# ---------------------------------------------------------------------- rollouts


@dataclass
class Rollout:
    """Every step of one environment over ``episodes`` episodes, in field units.

    Step ``e * (T + 1) + t`` is time ``t`` (0..T) of episode ``e``: the state after the step
    that led to ``t`` (``t = 0`` is the reset state) and the reward that step earned.
    """

    travel_steps: int
    n_targets: int
    passes: int
    episode: np.ndarray  # (S,) int
    t: np.ndarray  # (S,) int
    ball_col: np.ndarray  # (S,) float, the true position
    ball_row: np.ndarray  # (S,) float, fractional while the ball flies
    robot_row: np.ndarray  # (S,) int
    human_row: np.ndarray  # (S,) int
    target: np.ndarray  # (S,) int, -1 before the first choice
    reward: np.ndarray  # (S,) float
    pass_index: np.ndarray  # (S,) int, passes arrived so far in the episode

    @property
    def episode_steps(self) -> int:
        return 2 * self.travel_steps * self.passes + 1

    @property
    def episodes(self) -> int:
        return len(self.t) // (self.episode_steps + 1)

    @property
    def intercepts(self) -> int:
        return int(self.reward.sum())

    def passes_table(self) -> dict[str, np.ndarray]:
        """One entry per pass: ``episode``, ``pass``, ``serve``/``arrive`` (step indices of
        the serve and of the arrival at column 0), ``target`` and ``hit``."""
        n, steps = self.travel_steps, self.episode_steps + 1
        e, j = np.divmod(np.arange(self.episodes * self.passes), self.passes)
        arrive = e * steps + 2 * n + 1 + 2 * n * j  # the timeline of betrans.envs.core
        return {
            "episode": e,
            "pass": j,
            "serve": arrive - n,
            "arrive": arrive,
            "target": np.rint(self.ball_row[arrive]).astype(np.int64),
            "hit": self.reward[arrive] > 0,
        }

    def pass_steps(self, p: int) -> np.ndarray:
        """Step indices of pass ``p``'s flight, human to robot (serve to arrival)."""
        a = self.passes_table()["arrive"][p]
        return np.arange(a - self.travel_steps, a + 1)

    def return_steps(self, p: int) -> np.ndarray:
        """Step indices of the return flight after pass ``p``, robot to human (arrival to
        the next serve); only passes in ``returned()`` have one."""
        a = self.passes_table()["arrive"][p]
        return np.arange(a, a + self.travel_steps + 1)

    def returned(self) -> np.ndarray:
        """The passes followed by a return flight: intercepted, and not an episode's last."""
        table = self.passes_table()
        return np.flatnonzero(table["hit"] & (table["pass"] < self.passes - 1))


def _core_of(env: Any) -> tuple[CoPassCore, np.ndarray | None]:
    if isinstance(env, CoPassConfig):
        return CoPassCore(env, 1), None
    core = getattr(getattr(env, "unwrapped", env), "core", None)
    if not isinstance(core, CoPassCore):
        raise TypeError(f"env must be a co-pass env or a CoPassConfig, got {env!r}")
    return core, env


def record_rollout(
    env: Any,
    policy: Callable[[np.ndarray, dict], np.ndarray],
    episodes: int = 5,
    seed: int | None = 0,
    env_index: int = 0,
    on_step: Callable[..., None] | None = None,
) -> Rollout:
    """Play ``episodes`` episodes and keep every step of environment ``env_index``.

    ``env``: a ``CoPassVectorEnv`` or ``CoPassEnv`` (its core is stepped directly, so that
    the last state of each episode is kept before the reset; reset the env before using it
    again) or a ``CoPassConfig`` (a fresh one-environment core). ``policy(obs, info)`` gets
    the batched (B, 5) observations and the core's info arrays, as the scripted robots'
    ``act`` does, and returns B actions. Episodes continue one session of humans.
    ``on_step(obs, actions, reward, next_obs, truncated, info, next_info)`` is called after
    every step (a learned robot records its history there).
    """
    core, gym_env = _core_of(env)
    if gym_env is not None:
        obs = np.asarray(gym_env.reset(seed=seed)[0]).reshape(core.num_envs, -1)
    else:
        core.seed(seed)
        obs = core.reset()
    cols = ("ball_col", "ball_row", "robot_row", "human_row", "target", "pass_index")
    rec: dict[str, list] = {c: [] for c in (*cols, "reward", "episode", "t")}

    def keep(e: int, reward: float) -> None:
        i = env_index
        values = (core.S[i, 0], core.S[i, 1], core.robot_row[i], core.human_row[i])
        for c, v in zip(cols, (*values, core.target[i], core.pass_index), strict=True):
            rec[c].append(v)
        rec["reward"].append(reward)
        rec["episode"].append(e)
        rec["t"].append(core.t)

    for e in range(episodes):
        if e:
            obs = core.reset()
        keep(e, 0.0)
        info = core.info()
        done = False
        while not done:
            actions = np.asarray(policy(obs, info)).astype(np.int64).reshape(core.num_envs)
            res = core.step(actions)
            next_info = core.info()
            if on_step is not None:
                on_step(obs, actions, res.reward, res.obs, res.truncated, info, next_info)
            obs, done, info = res.obs, res.truncated, next_info
            keep(e, float(res.reward[env_index]))
    cfg = core.cfg
    arrays = {c: np.asarray(v) for c, v in rec.items()}
    for c in ("ball_col", "ball_row", "reward"):
        arrays[c] = arrays[c].astype(np.float64)
    return Rollout(cfg.travel_steps, cfg.n_targets, cfg.passes, **arrays)


# ---------------------------------------------------------------------- figures

_MPL = {
    "robot": "#2f6fe0",
    "human": "#f06a28",
    "ball": "#ffd21f",
    "ball_edge": "#8a6d00",
    "target": "#2e9e4a",
    "grid": "#d9dde3",
}


def _field_axes(ax, n: int, k: int) -> None:
    from matplotlib.patches import Rectangle

    ax.set_xlim(-0.5, n + 0.5)
    ax.set_ylim(-0.5, k - 0.5)
    ax.set_aspect("equal")
    ax.add_patch(Rectangle((-0.5, -0.5), 1, k, color="#e8effb", zorder=0))
    ax.add_patch(Rectangle((n - 0.5, -0.5), 1, k, color="#fbeee6", zorder=0))
    for x in np.arange(-0.5, n + 1):
        ax.axvline(x, color=_MPL["grid"], lw=0.6, zorder=1)
    for y in np.arange(-0.5, k):
        ax.axhline(y, color=_MPL["grid"], lw=0.6, zorder=1)
    ax.set_xticks(range(n + 1))
    ax.set_yticks(range(0, k, max(1, k // 8)))
    ax.tick_params(labelsize=7, length=2)
    ax.set_xlabel("column", fontsize=8)


def _paddles(ax, n: int, robot_row: float, human_row: float) -> None:
    from matplotlib.patches import Rectangle

    ax.add_patch(
        Rectangle((-0.47, robot_row - 0.45), 0.22, 0.9, color=_MPL["robot"], zorder=3, lw=0)
    )
    ax.add_patch(
        Rectangle((n + 0.25, human_row - 0.45), 0.22, 0.9, color=_MPL["human"], zorder=3, lw=0)
    )


def _save(fig: Figure, path: str | Path | None, svg: bool) -> None:
    if path is None:
        return
    path = Path(path)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    if svg and path.suffix.lower() != ".svg":
        fig.savefig(path.with_suffix(".svg"), bbox_inches="tight")


def plot_snapshots(
    rollout: Rollout, path: str | Path | None = None, flight: int = 0, svg: bool = False
) -> Figure:
    """Four snapshots of one flight of the ball from the robot to the human (the paper's
    snapshots figure): the ``flight``-th return after an intercept, or, when the robot
    intercepted nothing, the ``flight``-th pass. Each panel shows both paddles, the ball,
    its earlier positions in the flight, the pass that led to it (grey) and the human's
    current target (dashed green)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    r = rollout
    n, k = r.travel_steps, r.n_targets
    returned = r.returned()
    if len(returned) > flight:
        kind, steps, before = (
            "return",
            r.return_steps(returned[flight]),
            r.pass_steps(returned[flight]),
        )
    else:
        kind, steps, before = "pass", r.pass_steps(flight), None
    moments = steps[np.rint(np.linspace(0, len(steps) - 1, 4)).astype(int)]
    fig = Figure(figsize=(1.2 + 4 * max(1.4, 4.2 * (n + 1) / k), 4.8), layout="constrained")
    axes = fig.subplots(1, 4, sharey=True)
    names = ("First", "Second", "Third", "Fourth")
    for p, (ax, s) in enumerate(zip(axes, moments, strict=True)):
        _field_axes(ax, n, k)
        _paddles(ax, n, r.robot_row[s], r.human_row[s])
        if r.target[s] >= 0:
            box = Rectangle((-0.5, r.target[s] - 0.5), 1, 1, fill=False, zorder=2)
            box.set(edgecolor=_MPL["target"], linestyle="--", linewidth=1.0)
            ax.add_patch(box)
        if before is not None:
            ax.plot(r.ball_col[before], r.ball_row[before], color="0.65", lw=1.0, ls="--")
        past = steps[steps <= s]
        ax.plot(r.ball_col[past], r.ball_row[past], color=_MPL["ball_edge"], lw=0.8, ls=":")
        for q in past[:-1]:
            dot = Circle((r.ball_col[q], r.ball_row[q]), 0.15, alpha=0.5, zorder=3)
            dot.set(facecolor=_MPL["ball"], edgecolor="none")
            ax.add_patch(dot)
        ball = Circle((r.ball_col[s], r.ball_row[s]), 0.3, zorder=4)
        ball.set(facecolor=_MPL["ball"], edgecolor=_MPL["ball_edge"])
        ax.add_patch(ball)
        ax.set_title(f"({'abcd'[p]}) {names[p]} snapshot\nt = {r.t[s]}", fontsize=8)
    axes[0].set_ylabel("row", fontsize=8)
    fig.legend(
        *_snapshot_legend(before is not None),
        loc="outside lower center",
        ncol=4,
        fontsize=7,
        frameon=False,
    )
    what = "from the robot to the human" if kind == "return" else "from the human to the robot"
    e = r.episode[steps[0]] + 1
    fig.suptitle(f"Co-pass, the ball moving {what} (episode {e}, N={n}, K={k})", fontsize=9)
    _save(fig, path, svg)
    return fig


def _snapshot_legend(returned: bool) -> tuple[list, list[str]]:
    """What the snapshots draw: the two sides and paddles, the ball, its trail, the pass
    before it (a return's, ``returned``) and the human's target."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ball = dict(marker="o", ls="", mfc=_MPL["ball"], mec=_MPL["ball_edge"])
    handles = [
        Patch(facecolor="#e8effb", edgecolor=_MPL["robot"], label="robot's side and paddle"),
        Patch(facecolor="#fbeee6", edgecolor=_MPL["human"], label="human's side and paddle"),
        Line2D([], [], ms=9, **ball),
        Line2D(
            [],
            [],
            color=_MPL["ball_edge"],
            lw=0.8,
            ls=":",
            marker="o",
            ms=4,
            mfc=_MPL["ball"],
            mec="none",
        ),  # fmt: skip
        Line2D([], [], color="0.65", lw=1.0, ls="--"),
        Patch(fill=False, edgecolor=_MPL["target"], linestyle="--", label="target"),
    ]
    labels = [
        "robot: left side, blue paddle",
        "human: right side, orange paddle",
        "ball",
        "ball's trail in this flight",
        "the pass it returns",
        "human's target row (robot's side)",
    ]
    if not returned:
        del handles[4], labels[4]
    return handles, labels


def trace_segments(rollout: Rollout) -> list[dict[str, Any]]:
    """The ball's path of every pass: ``episode``, ``pass``, ``hit``, ``flight`` (the pass,
    human to robot) and ``back`` (the return, robot to human, or None), paths as (steps, 2)
    arrays of (col, row)."""
    r = rollout
    table = r.passes_table()
    xy = np.stack([r.ball_col, r.ball_row], axis=1)
    returned = set(r.returned().tolist())
    return [
        {
            "episode": int(table["episode"][p]),
            "pass": int(table["pass"][p]),
            "hit": bool(table["hit"][p]),
            "flight": xy[r.pass_steps(p)],
            "back": xy[r.return_steps(p)] if p in returned else None,
        }
        for p in range(len(table["hit"]))
    ]


def plot_traces(
    rollout: Rollout | Mapping[str, Rollout],
    path: str | Path | None = None,
    title: str = "Robot policy",
    show_misses: bool = True,
    spread: float = 0.5,
    svg: bool = False,
) -> Figure:
    """The ball's traces over a rollout's episodes (the paper's traces figure): the passes
    the robot intercepted, with their returns, one colour per episode, and the missed passes
    dashed in their episode's colour with an x where they left the field (``show_misses=False``
    draws intercepts only, as the paper's figure; then a robot that misses every pass leaves
    an empty panel). Passes that would overlap are spread over
    ``spread`` rows (0: exact positions), so that more passes show as more lines. A mapping
    ``{title: rollout}`` draws one panel each, e.g. ``{"Untrained policy": r0, "Trained
    policy": r1}``. Lines of intercepted passes carry the gid ``"intercept"`` (one per
    pass), their returns ``"return"``, missed passes ``"miss"``."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    panels = dict(rollout) if isinstance(rollout, Mapping) else {title: rollout}
    first = next(iter(panels.values()))
    n, k = first.travel_steps, first.n_targets
    width = 1.4 + len(panels) * max(2.4, 5.0 * (n + 1) / k)
    fig = Figure(figsize=(width, 5.0), layout="constrained")
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    for ax, (name, r) in zip(axes, panels.items(), strict=True):
        _field_axes(ax, r.travel_steps, r.n_targets)
        segments = trace_segments(r)
        shifts = spread * (np.linspace(0.0, 1.0, len(segments)) - 0.5) if spread else None
        for p, seg in enumerate(segments):
            colour = f"C{seg['episode'] % 10}"
            shift = np.array([0.0, shifts[p] if shifts is not None else 0.0])
            line = seg["flight"] + shift
            if seg["hit"]:
                ax.plot(*line.T, color=colour, lw=1.3, alpha=0.85, gid="intercept")
                ax.plot(*line[-1], "o", color=colour, ms=3, zorder=4)
                if seg["back"] is not None:
                    back = seg["back"] + shift
                    ax.plot(*back.T, color=colour, lw=0.9, alpha=0.6, gid="return")
            elif show_misses:
                ax.plot(*line.T, color=colour, lw=0.8, ls="--", alpha=0.55, gid="miss")
                ax.plot(*line[-1], "x", color=colour, ms=4, alpha=0.8, zorder=4)
        _paddles(ax, r.travel_steps, r.robot_row[-1], r.human_row[-1])
        total = r.episodes * r.passes
        ax.set_title(f"{name}\n{r.intercepts}/{total} passes intercepted", fontsize=8)
    axes[0].set_ylabel("row", fontsize=8)
    episodes = max(r.episodes for r in panels.values())
    handles = [Line2D([], [], color=f"C{e % 10}", lw=1.5) for e in range(episodes)]
    labels = [f"episode {e + 1}" for e in range(episodes)]
    if show_misses:
        handles.append(Line2D([], [], color="0.4", lw=0.8, ls="--", marker="x", ms=4))
        labels.append("missed pass")
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=min(len(labels), 6),
        fontsize=7,
        frameon=False,
    )
    _save(fig, path, svg)
    return fig
