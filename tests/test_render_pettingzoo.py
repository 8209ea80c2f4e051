"""The PettingZoo two-agent view of co-pass, and the renderer, rollouts and figures."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import betrans  # noqa: F401  (registers betrans/CoPass-v0)
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassEnv, CoPassVectorEnv
from betrans.envs.pettingzoo import CoPassParallelEnv, parallel_env
from betrans.envs.render import (
    BALL,
    ROBOT,
    TARGET,
    field_xy,
    frame_shape,
    plot_snapshots,
    plot_traces,
    record_rollout,
    render_ansi,
    render_rgb,
    trace_segments,
)
from betrans.robots import OracleRobot, RandomRobot

SMALL = {"travel_steps": 3, "n_targets": 9, "passes": 3}


# ---------------------------------------------------------------------- PettingZoo view


def test_parallel_api():
    env = parallel_env(preset="changing", **SMALL)
    parallel_api_test(env, num_cycles=2 * env.config.episode_steps)
    assert env.metadata["name"] == "copass_v0"


def test_spaces():
    env = CoPassParallelEnv(**SMALL)
    assert env.action_space("human") == gym.spaces.Discrete(SMALL["n_targets"] + 1)
    assert env.defer_action == SMALL["n_targets"]
    assert env.observation_space("human").shape == (6,)
    assert env.observation_space("robot") == CoPassEnv(**SMALL).observation_space
    assert env.action_space("robot") is env.action_space("robot")


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return bool(np.array_equal(a, b))


@pytest.mark.parametrize("preset", ["fixed", "changing"])
def test_defer_matches_gym_env(preset):
    """Human deferring to the simulated human: the robot's game is the gym env's."""
    gym_env = gym.make("betrans/CoPass-v0", preset=preset, **SMALL)
    pz = CoPassParallelEnv(preset=preset, **SMALL)
    rng = np.random.default_rng(1)
    for episode in range(3):
        seed = 7 if episode == 0 else None
        g_obs, g_info = gym_env.reset(seed=seed)
        obs, infos = pz.reset(seed=seed)
        assert _same(obs["robot"], g_obs) and _same(infos["robot"], g_info)
        assert _same(infos["human"], g_info)
        done = False
        while not done:
            a = int(rng.integers(3))
            g_obs, g_r, g_term, g_trunc, g_info = gym_env.step(a)
            obs, rew, term, trunc, infos = pz.step({"robot": a, "human": pz.defer_action})
            assert _same(obs["robot"], g_obs) and _same(infos["robot"], g_info)
            assert rew == {"robot": g_r, "human": g_r}
            assert term == {"robot": False, "human": False} and not g_term
            assert trunc["robot"] == trunc["human"] == g_trunc
            done = g_trunc
        assert pz.agents == []
    with pytest.raises(RuntimeError):
        pz.step({"robot": 1})


@pytest.mark.parametrize("preset", ["fixed", "changing"])
@pytest.mark.parametrize("row", [0, SMALL["n_targets"] - 1])
def test_human_action_is_the_target(preset, row):
    """A human agent that always passes to ``row``: every pass arrives there, and an oracle
    robot (reading info["target"]) intercepts them all."""
    env = CoPassParallelEnv(preset=preset, **SMALL)
    bot = OracleRobot(env.config)
    arrivals = []
    for episode in range(2):
        obs, infos = env.reset(seed=3 if episode == 0 else None)
        while env.agents:
            info = {k: np.atleast_1d(v) for k, v in infos["robot"].items()}
            robot = int(bot.act(obs["robot"][None], info)[0])
            before = env.core.pass_index
            obs, rew, _, _, infos = env.step({"robot": robot, "human": row})
            if env.core.pass_index != before:  # an arrival at the robot's column
                arrivals.append((env.core.ball_col[0], env.core.ball_row[0], rew["human"]))
                assert infos["human"]["target"] == row
    assert len(arrivals) == 2 * SMALL["passes"]
    assert all(col == 0 and ball == row and r == 1.0 for col, ball, r in arrivals)


def test_human_observation():
    env = CoPassParallelEnv(**SMALL)
    obs, _ = env.reset(seed=0)
    space = env.observation_space("human")
    for _ in range(env.config.episode_steps):
        core = env.core
        n, k = core.N, core.K
        h = obs["human"]
        assert space.contains(h)
        np.testing.assert_allclose((h[0] + 1) * n / 2, core.ball_col[0], atol=1e-5)
        np.testing.assert_allclose((h[1] + 1) * (k - 1) / 2, core.ball_row[0], atol=1e-5)
        np.testing.assert_allclose((h[5] + 1) * (k - 1) / 2, core.human_row[0], atol=1e-5)
        obs, *_ = env.step({"robot": 1, "human": 1})


def test_a_fractional_or_out_of_range_action_is_one_clear_error():
    """As in the gym env: 1.5 is not taken for 1, and a human row past the defer action is
    named with the valid range."""
    env = CoPassParallelEnv(**SMALL)
    env.reset(seed=0)
    defer = env.defer_action
    with pytest.raises(ValueError, match=r"robot action must be 0, 1 or 2 .* got 1\.5"):
        env.step({"robot": 1.5})
    with pytest.raises(ValueError, match=r"robot action must be .* got '1'"):
        env.step({"robot": "1"})
    with pytest.raises(
        ValueError, match=rf"human action must be a row 0\.\.{defer - 1} or {defer}"
    ):
        env.step({"robot": 1, "human": defer + 1})
    with pytest.raises(ValueError, match=r"human action must be .* got 0\.5"):
        env.step({"robot": 1, "human": 0.5})
    env.step({"robot": np.int64(1), "human": 1.0})  # whole numbers of any type are fine


# ---------------------------------------------------------------------- rendering


def _flying(render_mode: str) -> CoPassEnv:
    """An env whose ball is in flight towards the robot, off the middle of a row."""
    env = CoPassEnv(render_mode=render_mode, preset="changing", travel_steps=4, n_targets=11)
    env.reset(seed=5)
    core = env.core
    for _ in range(env.config.episode_steps - 1):
        env.step(1)
        if 0 < core.ball_col[0] < core.N and core.ball_vx[0] < 0:
            if core.ball_row[0] != round(core.ball_row[0]):
                return env
    pytest.skip("no diagonal pass in this game")


def test_render_rgb_shape_and_ball():
    env = _flying("rgb_array")
    core = env.core
    frame = env.render()
    assert frame.shape == frame_shape(core.N, core.K) and frame.dtype == np.uint8
    x, y = field_xy(core.ball_col[0], core.ball_row[0], core.K)
    assert np.array_equal(frame[int(y), int(x)], BALL)
    # robot paddle on column 0 at its row, target outline on column 0 at the target row
    _, ry = field_xy(0, core.robot_row[0], core.K)
    assert np.array_equal(frame[int(ry), 6], ROBOT)
    if core.target[0] != core.robot_row[0]:
        _, ty = field_xy(0, core.target[0], core.K)
        assert np.array_equal(frame[int(ty), 1], TARGET)
    # same picture from the function, with no trail
    assert render_rgb(core, 0).shape == frame.shape


def test_render_ansi():
    env = _flying("ansi")
    text = env.render()
    assert isinstance(text, str)
    lines = text.splitlines()
    assert lines[0].startswith("t=") and "hits=" in lines[0] and "misses=" in lines[0]
    assert len(lines) == 1 + env.core.K
    assert all(c in text for c in "RHo")
    assert render_ansi(env.core, 0) == text


def test_pettingzoo_render():
    env = CoPassParallelEnv(render_mode="rgb_array", **SMALL)
    env.reset(seed=0)
    env.step({"robot": 1})
    assert env.render().shape == frame_shape(SMALL["travel_steps"], SMALL["n_targets"])
    env = CoPassParallelEnv(render_mode="ansi", **SMALL)
    env.reset(seed=0)
    assert "R" in env.render()


# ---------------------------------------------------------------------- rollouts and figures


@pytest.fixture(scope="module")
def rollouts():
    cfg = CoPassConfig(preset="changing", travel_steps=4, n_targets=15, passes=5)
    oracle = record_rollout(CoPassVectorEnv(2, config=cfg), OracleRobot(cfg).act, 5, seed=2)
    rand = record_rollout(CoPassVectorEnv(2, config=cfg), RandomRobot(cfg, 0).act, 5, seed=2)
    return oracle, rand


def test_record_rollout(rollouts):
    oracle, _ = rollouts
    steps = oracle.episode_steps + 1
    assert len(oracle.t) == 5 * steps and oracle.episodes == 5
    assert oracle.intercepts == 25  # the oracle intercepts every pass
    table = oracle.passes_table()
    assert np.all(oracle.ball_col[table["arrive"]] == 0)
    assert np.all(oracle.ball_col[table["serve"]] == oracle.travel_steps)
    assert np.all(table["hit"])
    # a config also works (a fresh one-environment core)
    again = record_rollout(CoPassConfig(**SMALL), lambda o, i: np.ones(len(o), int), 1, seed=0)
    assert again.episodes == 1 and np.all(again.robot_row == again.robot_row[0])


def test_figures_written(rollouts, tmp_path):
    oracle, rand = rollouts
    snap = tmp_path / "snapshots.png"
    fig = plot_snapshots(oracle, snap, svg=True)
    assert len(fig.axes) == 4
    traces = tmp_path / "traces.png"
    plot_traces({"Untrained policy": rand, "Trained policy": oracle}, traces, show_misses=True)
    plot_snapshots(rand, tmp_path / "snap_random.png")  # no return flight: a pass instead
    for path in (snap, traces, tmp_path / "snap_random.png"):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000
    assert (tmp_path / "snapshots.svg").stat().st_size > 1000


def test_trained_traces_have_more_lines(rollouts):
    oracle, rand = rollouts

    def intercept_lines(r):
        ax = plot_traces(r).axes[0]
        return sum(line.get_gid() == "intercept" for line in ax.lines)

    n_oracle, n_rand = intercept_lines(oracle), intercept_lines(rand)
    assert n_oracle == oracle.intercepts == 25
    assert n_rand == rand.intercepts < n_oracle
    assert sum(s["hit"] for s in trace_segments(rand)) == n_rand


def test_traces_draw_missed_passes_so_no_panel_is_empty(rollouts):
    """A robot that misses passes still shows them: dashed, marked as misses."""
    _, rand = rollouts
    misses = sum(not s["hit"] for s in trace_segments(rand))
    assert misses > 0
    ax = plot_traces(rand).axes[0]
    assert sum(line.get_gid() == "miss" for line in ax.lines) == misses
    assert all(line.get_linestyle() == "--" for line in ax.lines if line.get_gid() == "miss")
    bare = plot_traces(rand, show_misses=False).axes[0]
    assert not any(line.get_gid() == "miss" for line in bare.lines)
