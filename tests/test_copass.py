"""The co-pass game: gymnasium API, the properties COPASS.md promises, determinism, partners,
sessions and argument checking (docs/copass.md)."""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import betrans  # noqa: F401  (registers betrans/CoPass-v0)
from betrans.envs import ENV_ID, PRESETS, CoPassConfig, CoPassEnv, CoPassVectorEnv
from betrans.envs.core import steps_to_arrival
from betrans.envs.pettingzoo import CoPassParallelEnv, parallel_env
from betrans.humans.population import HumanPopulation
from betrans.robots import OracleRobot, hit_rate

GRID = [
    (1, 3),
    (20, 40),
    (5, 15),
    (2, 9),
    (3, 7),
    (3, 8),
    (1, 40),
    (4, 30),
]  # (travel_steps, n_targets)
SEEDS = (0, 1, 2)


def run_episode(env: CoPassEnv, actions, seed: int | None = None):
    """Steps ``env`` to the end of one episode; ``actions(t, obs, info)`` gives each action.

    Returns per step (t = 1..T): observation, reward, terminated, truncated, info, state."""
    obs, info = env.reset(seed=seed)
    out = []
    truncated = False
    t = 0
    while not truncated:
        a = actions(t, obs, info)
        obs, r, terminated, truncated, info = env.step(a)
        t += 1
        out.append((obs, r, terminated, truncated, info, env.core.state()))
        assert t <= env.config.episode_steps
    return out


def oracle_actions(env: CoPassEnv):
    bot = OracleRobot(env.config)
    return lambda t, obs, info: int(bot.act(obs[None], {"target": [info["target"]]})[0])


# ---------------------------------------------------------------------------- gymnasium API
def test_check_env_passes():
    env = gym.make(ENV_ID).unwrapped
    assert isinstance(env, CoPassEnv)
    render_ready = importlib.util.find_spec("betrans.envs.render") is not None
    check_env(env, skip_render_check=not render_ready)


def test_check_env_passes_noisy_and_hidden_ball():
    check_env(CoPassEnv(preset="noisy"), skip_render_check=True)
    check_env(CoPassEnv(ball_observed=False), skip_render_check=True)


def test_make_vec_uses_native_vector_env():
    venv = gym.make_vec(ENV_ID, num_envs=4)
    assert isinstance(venv, CoPassVectorEnv)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, 5) and obs.dtype == np.float32
    assert info["target"].shape == (4,)
    for _ in range(venv.config.episode_steps):
        obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert obs.shape == (4, 5) and r.shape == (4,) and term.shape == trunc.shape == (4,)
        assert venv.observation_space.contains(obs)
    assert trunc.all() and not term.any()
    assert "final_obs" in info and info["final_obs"].shape == (4, 5)
    venv.close()


# ---------------------------------------------------------------------------- scripted robots
@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize(("n", "k"), GRID)
def test_oracle_intercepts_every_pass(preset, n, k):
    cfg = CoPassConfig(travel_steps=n, n_targets=k, preset=preset)
    for seed in SEEDS:
        assert hit_rate(cfg, "oracle", episodes=3, num_envs=8, seed=seed) == 1.0


@pytest.mark.parametrize("preset", ["fixed", "changing", "long-history"])
@pytest.mark.parametrize(("n", "k"), GRID)
def test_reactive_robot_misses_only_when_difficulty_matters(preset, n, k):
    cfg = CoPassConfig(travel_steps=n, n_targets=k, preset=preset)
    rates = [hit_rate(cfg, "reactive", episodes=4, num_envs=16, seed=s) for s in SEEDS]
    if k <= 2 * n + 1:
        assert rates == [1.0] * len(SEEDS)
    else:
        assert all(r < 1.0 for r in rates), rates


@pytest.mark.parametrize(("n", "k"), [(2, 9), (5, 15), (3, 30)])
def test_stay_robot_is_the_memoryless_rule_that_wins_repeated_passes(n, k):
    """Against a time-invariant human the stay rule wins every pass after the first it
    reaches (at least 80% of 5); with the drifting human it still beats the reactive robot,
    which is why a robot without memory has a high ceiling in co-pass (docs/methods.md)."""
    constant = CoPassConfig(
        travel_steps=n, n_targets=k, population=HumanPopulation(weights=(1, 0, 0))
    )
    assert hit_rate(constant, "stay", episodes=4, num_envs=16) >= 0.8
    for preset in ("fixed", "changing"):
        cfg = CoPassConfig(travel_steps=n, n_targets=k, preset=preset)
        assert hit_rate(cfg, "stay", 4) > hit_rate(cfg, "reactive", 4) + 0.1
        assert hit_rate(cfg, "stay", 4) < 1.0


@pytest.mark.parametrize(("n", "k"), GRID)
def test_reactive_below_oracle_with_noise(n, k):
    cfg = CoPassConfig(travel_steps=n, n_targets=k, preset="noisy")
    assert hit_rate(cfg, "reactive", episodes=3, num_envs=16, seed=0) < 1.0
    assert hit_rate(cfg, "oracle", episodes=3, num_envs=16, seed=0) == 1.0


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize(("n", "k"), GRID)
def test_random_robot_far_below_oracle(preset, n, k):
    cfg = CoPassConfig(travel_steps=n, n_targets=k, preset=preset)
    oracle = hit_rate(cfg, "oracle", episodes=3, num_envs=16, seed=0)
    assert hit_rate(cfg, "random", episodes=3, num_envs=16, seed=0) < 0.5 * oracle


# ---------------------------------------------------------------------------- properties
configs = st.builds(
    dict,
    travel_steps=st.integers(1, 20),
    n_targets=st.integers(3, 40),
    passes=st.integers(1, 6),
    preset=st.sampled_from(sorted(PRESETS)),
    obs_noise=st.sampled_from([0.0, 0.5, 1.0, 2.0]),
    ball_observed=st.booleans(),
    stochastic=st.booleans(),
)


def mixed_actions(env: CoPassEnv, seed: int, p_oracle: float):
    """Random moves, or the oracle's with probability ``p_oracle`` (so that hits happen)."""
    rng = np.random.default_rng(seed)
    oracle = oracle_actions(env)

    def act(t, obs, info):
        if rng.random() < p_oracle:
            return oracle(t, obs, info)
        return int(rng.integers(0, 3))

    return act


@settings(max_examples=60)
@given(kw=configs, seed=st.integers(0, 2**16), p_oracle=st.sampled_from([0.0, 0.7, 1.0]))
def test_game_invariants(kw, seed, p_oracle):
    env = CoPassEnv(**kw)
    cfg = env.config
    n, k, T = cfg.travel_steps, cfg.n_targets, cfg.episode_steps
    assert T == 2 * n * cfg.passes + 1
    act = mixed_actions(env, seed, p_oracle)
    for episode in range(2):
        steps = run_episode(env, act, seed=seed if episode == 0 else None)
        assert len(steps) == T
        arrivals = {2 * n + 1 + 2 * n * j for j in range(cfg.passes)}
        for t, (obs, r, term, trunc, info, s) in enumerate(steps, start=1):
            col, row, robot = s["ball_col"][0], s["ball_row"][0], s["robot_row"][0]
            # the ball never leaves the field, the robot neither
            assert 0 <= col <= n and -1e-9 <= row <= k - 1 + 1e-9
            assert 0 <= robot <= k - 1
            # reward +1 exactly at an intercept, 0 otherwise
            intercept = t in arrivals and col == 0 and robot == round(row)
            assert r == (1.0 if intercept else 0.0)
            assert (col == 0) == (t in arrivals)
            # the timeline's helper: from t - 1, the steps until the next arrival's step
            assert t + steps_to_arrival(t - 1, n) == min(a for a in arrivals if a >= t)
            assert isinstance(r, float)
            # never terminated, truncated exactly at the last step
            assert term is False and trunc is (t == T)
            assert env.observation_space.contains(obs)
            assert info["t"] == t and 0 <= info["target"] < k
            assert info["hits"] + info["misses"] == info["pass_index"]
            if not cfg.ball_observed:
                assert np.all(obs[:4] == 0.0)
        if p_oracle == 1.0:
            assert steps[-1][4]["hits"] == cfg.passes
        with pytest.raises(RuntimeError, match="reset"):
            env.step(1)


@given(kw=configs, seed=st.integers(0, 2**16))
def test_noise_leaves_true_state_alone(kw, seed):
    kw = {**kw, "ball_observed": True}
    runs = []
    for noise in (0.0, 1.0):
        env = CoPassEnv(**{**kw, "obs_noise": noise})
        runs.append(run_episode(env, mixed_actions(env, seed, 0.7), seed=seed))
    clean, noisy = runs
    for a, b in zip(clean, noisy, strict=True):
        assert a[1] == b[1]  # rewards
        for key in a[5]:
            np.testing.assert_array_equal(a[5][key], b[5][key])
        assert a[4]["target"] == b[4]["target"]
    # noise moves the observed ball position (columns 0 and 1) and nothing else
    obs_clean = np.stack([s[0] for s in clean])
    obs_noisy = np.stack([s[0] for s in noisy])
    assert not np.array_equal(obs_clean[:, :2], obs_noisy[:, :2])
    np.testing.assert_array_equal(obs_clean[:, 2:], obs_noisy[:, 2:])


def test_oracle_hits_everything_in_changing_preset_with_stochastic_humans():
    cfg = CoPassConfig(travel_steps=3, n_targets=30, preset="changing", stochastic=True)
    assert hit_rate(cfg, "oracle", episodes=4, num_envs=16, seed=5) == 1.0


# ---------------------------------------------------------------------------- determinism
def _same(a, b) -> None:
    obs_a, r_a, term_a, trunc_a, info_a, state_a = a
    obs_b, r_b, term_b, trunc_b, info_b, state_b = b
    np.testing.assert_array_equal(obs_a, obs_b)
    assert (r_a, term_a, trunc_a) == (r_b, term_b, trunc_b)
    assert info_a.keys() == info_b.keys()
    for key in info_a:
        np.testing.assert_array_equal(info_a[key], info_b[key], err_msg=key)
    for key in state_a:
        np.testing.assert_array_equal(state_a[key], state_b[key], err_msg=key)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_same_seed_same_actions_same_everything(preset):
    env_a, env_b = CoPassEnv(preset=preset), CoPassEnv(preset=preset)
    for episode in range(3):
        seed = 11 if episode == 0 else None
        a = run_episode(env_a, mixed_actions(env_a, episode, 0.5), seed=seed)
        b = run_episode(env_b, mixed_actions(env_b, episode, 0.5), seed=seed)
        for x, y in zip(a, b, strict=True):
            _same(x, y)


def test_reset_with_seed_twice_gives_the_same_game():
    env = CoPassEnv(preset="changing", stochastic=True)
    first = run_episode(env, mixed_actions(env, 0, 0.5), seed=3)
    run_episode(env, mixed_actions(env, 1, 0.5))  # play on in the session
    again = run_episode(env, mixed_actions(env, 0, 0.5), seed=3)
    for x, y in zip(first, again, strict=True):
        _same(x, y)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_single_env_matches_vector_env_of_one(preset):
    env = CoPassEnv(preset=preset)
    venv = CoPassVectorEnv(1, preset=preset)
    obs, info = env.reset(seed=7)
    vobs, vinfo = venv.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(3 * env.config.episode_steps):
        np.testing.assert_array_equal(obs, vobs[0])
        for key in info:
            np.testing.assert_array_equal(info[key], vinfo[key][0], err_msg=key)
        a = int(rng.integers(0, 3))
        obs, r, term, trunc, info = env.step(a)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(np.array([a]))
        assert (r, term, trunc) == (vr[0], vterm[0], vtrunc[0])
        if trunc:  # the vector env resets on the same step
            np.testing.assert_array_equal(obs, vinfo["final_obs"][0])
            for key in info:
                np.testing.assert_array_equal(info[key], vinfo["final_info"][key][0])
            obs, info = env.reset()


def test_train_and_eval_humans_come_from_different_streams():
    infos = {}
    for humans in ("train", "eval"):
        env = CoPassEnv(humans=humans)
        steps = run_episode(env, lambda *_: 1, seed=0)
        infos[humans] = steps[-1][4]
        assert env.config.humans == humans
    assert not np.array_equal(infos["train"]["weights"], infos["eval"]["weights"])
    assert infos["train"]["human_id"] != infos["eval"]["human_id"]
    venvs = {h: CoPassVectorEnv(64, humans=h) for h in ("train", "eval")}
    w = {h: v.reset(seed=0)[1]["weights"] for h, v in venvs.items()}
    assert not np.isclose(w["train"][:, None, :], w["eval"][None, :, :]).all(-1).any()


# ---------------------------------------------------------------------------- partners
class FollowTheRobot:
    """A user partner: always passes to the robot's current row."""

    def __init__(self):
        self.sessions = 0

    def reset(self, rng):
        self.sessions += 1

    def choose(self, history):
        return int(np.clip(history.robot_row[0], 0, history.n_targets - 1))


class FixedRow:
    def __init__(self, row=2):
        self.row = row

    def reset(self, rng):
        pass

    def choose(self, history):
        return self.row


def test_user_partner_drives_gym_make_env():
    env = gym.make(ENV_ID, partner=FollowTheRobot(), preset="changing", travel_steps=2)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    robot_rows = []
    for t in range(1, env.unwrapped.config.episode_steps + 1):
        obs, r, term, trunc, info = env.step(int(rng.integers(0, 3)))
        robot_rows.append(int(env.unwrapped.core.robot_row[0]))
        if t == 1:
            assert info["target"] == robot_rows[0]
    # in the changing preset every arrival is a choice moment: the target follows the robot
    n = 2
    for j in range(env.unwrapped.config.passes - 1):
        arrival = 2 * n + 1 + 2 * n * j
        assert env.unwrapped.core.history().past_target[0, j + 1] == robot_rows[arrival - 1]
    assert np.isnan(info["weights"]).all()


def test_user_partner_fixed_row_everywhere():
    env = gym.make(ENV_ID, partner=FixedRow(2), n_targets=9, travel_steps=3)
    steps = run_episode(env.unwrapped, oracle_actions(env.unwrapped), seed=1)
    assert all(s[4]["target"] == 2 for s in steps)
    assert steps[-1][4]["hits"] == env.unwrapped.config.passes


def test_user_partner_class_in_vector_env():
    venv = CoPassVectorEnv(4, partner=FixedRow, n_targets=9, travel_steps=3)
    obs, info = venv.reset(seed=0)
    obs, r, term, trunc, info = venv.step(np.ones(4, dtype=np.int64))
    np.testing.assert_array_equal(info["target"], [2, 2, 2, 2])
    assert len(set(info["human_id"].tolist())) == 4
    venv2 = CoPassVectorEnv(4, partner=FollowTheRobot)
    venv2.reset(seed=0)
    obs, r, term, trunc, info = venv2.step(np.array([0, 1, 2, 1]))
    c = venv2.config.centre
    np.testing.assert_array_equal(info["target"], [c - 1, c, c + 1, c])


def test_partner_returning_invalid_row_raises():
    for bad in (9, -1):
        env = gym.make(ENV_ID, partner=FixedRow(bad), n_targets=9)
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"0\.\.8"):
            env.step(1)
    venv = CoPassVectorEnv(2, partner=lambda: FixedRow(40), n_targets=40)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"0\.\.39"):
        venv.step(np.ones(2, dtype=np.int64))


class Returns:
    """A Partner that returns ``value`` at every choice moment, whatever it is."""

    value: object = 2

    def reset(self, rng):
        pass

    def choose(self, history):
        return self.value


class VectorReturns:
    """A VectorPartner that returns ``value`` for every environment (an array of it), or
    ``value`` itself when ``whole``."""

    value: object = 2
    whole = False

    def reset(self, rng, n):
        self.n = n

    def choose_batch(self, h):
        t = self.value if self.whole else np.full(self.n, self.value)
        return t, np.zeros((self.n, h.n_targets))

    def describe(self):
        return {"weights": np.full((self.n, 3), np.nan), "human_id": np.zeros(self.n, int)}


def returning(base, value, whole=False):
    return type(
        f"{base.__name__}Of{type(value).__name__.title()}", (base,), dict(value=value, whole=whole)
    )


BAD_TARGETS = [
    (-1, "target -1 (environment 0)"),
    (9, "target 9 (environment 0)"),
    (99, "target 99 (environment 0)"),
    (2.7, "target 2.7, a float (environment 0)"),
    (3.0, "target 3.0, a float (environment 0)"),
    (float("nan"), "target nan, a float (environment 0)"),
    (float("inf"), "target inf, a float (environment 0)"),
    ("3", "target '3', a str (environment 0)"),
    (True, "target True, a bool (environment 0)"),
    (None, "target None, a NoneType (environment 0)"),
]


@pytest.mark.parametrize("vector", [False, True], ids=["Partner", "VectorPartner"])
@pytest.mark.parametrize(("value", "message"), BAD_TARGETS)
def test_every_target_a_partner_returns_is_checked_naming_it(vector, value, message):
    """-1 and NaN once played on (NaN as a huge int), 99 was an IndexError, 2.7 and "3" were
    truncated by int(), inf an OverflowError: each is one ValueError naming the partner's
    class, the value and the valid range."""
    cls = returning(VectorReturns if vector else Returns, value)
    venv = CoPassVectorEnv(3, partner=cls() if vector else cls, n_targets=9, travel_steps=2)
    venv.reset(seed=0)
    method = "choose_batch" if vector else "choose"
    with pytest.raises(ValueError) as err:
        venv.step(np.ones(3, dtype=np.int64))
    text = str(err.value)
    assert text.startswith(f"partner {cls.__name__}.{method} returned {message}"), text
    assert text.endswith("valid targets are integers in 0..8, one per environment")
    assert "\n" not in text


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.zeros(2, dtype=np.int64), r"targets of shape \(2,\) for 3 environment\(s\)"),
        (np.zeros((3, 1), dtype=np.int64), r"targets of shape \(3, 1\)"),
        (4, r"targets of shape \(\) for 3 environment\(s\) \(4\)"),
        ([1, [2], 3], r"target \[2\], a list \(environment 1\)"),
    ],
    ids=["too-few", "a-column", "a-scalar", "ragged"],
)
def test_a_vector_partner_returns_one_target_per_environment(value, message):
    cls = returning(VectorReturns, value, whole=True)
    venv = CoPassVectorEnv(3, partner=cls(), n_targets=9, travel_steps=2)
    venv.reset(seed=0)
    with pytest.raises(
        ValueError, match=rf"^partner {cls.__name__}.choose_batch returned {message}"
    ):
        venv.step(np.ones(3, dtype=np.int64))


@pytest.mark.parametrize(
    "value", [3, np.int8(3), np.uint16(3), np.int64(3)], ids=lambda v: type(v).__name__
)
def test_targets_of_every_integer_kind_are_played(value):
    for vector in (False, True):
        cls = returning(VectorReturns if vector else Returns, value)
        venv = CoPassVectorEnv(2, partner=cls() if vector else cls, n_targets=9, travel_steps=2)
        venv.reset(seed=0)
        *_, info = venv.step(np.ones(2, dtype=np.int64))
        assert info["target"].dtype == np.int64 and info["target"].tolist() == [3, 3]
    whole = returning(VectorReturns, np.array([1, 8], dtype=np.uint8), whole=True)
    venv = CoPassVectorEnv(2, partner=whole(), n_targets=9, travel_steps=2)
    venv.reset(seed=0)
    assert venv.step(np.ones(2, dtype=np.int64))[-1]["target"].tolist() == [1, 8]


def test_the_bad_environment_is_the_one_named():
    class Second:
        def reset(self, rng):
            self.first = not hasattr(Second, "made")
            Second.made = True

        def choose(self, history):
            return 4 if self.first else 12

    venv = CoPassVectorEnv(3, partner=Second, n_targets=9, travel_steps=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"Second.choose returned target 12 \(environment 1\)"):
        venv.step(np.ones(3, dtype=np.int64))


class NegativeHuman(VectorReturns):
    value = -1


class NanHuman(VectorReturns):
    value = float("nan")


@pytest.mark.parametrize("cls", [NegativeHuman, NanHuman])
def test_training_against_a_partner_of_bad_targets_fails_in_one_line(
    cls, tmp_path, capsys, tiny_argv
):
    """Such a VectorPartner trained to DONE with exit status 0."""

    from betrans.cli import main

    argv = [*tiny_argv, "--partner", f"{__name__}:{cls.__name__}", "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"betrans: error: partner {cls.__name__}.choose_batch returned target")
    assert err.count("\n") == 1 and "valid targets are integers in 0..8" in err
    assert not (tmp_path / "fixed-oracle-s0" / "DONE").exists()


def test_partner_that_is_not_a_partner_raises():
    with pytest.raises(ValueError, match="partner"):
        CoPassEnv(partner=42)


# ---------------------------------------------------------------------------- sessions
@pytest.mark.parametrize(("preset", "session"), [("fixed", 10), ("long-history", 30)])
def test_sessions_keep_a_human_then_draw_a_new_one(preset, session):
    env = CoPassEnv(preset=preset, travel_steps=1, n_targets=3)
    assert env.config.session_episodes == session
    ids, episodes, weights = [], [], []
    for e in range(2 * session + 1):
        steps = run_episode(env, lambda *_: 1, seed=0 if e == 0 else None)
        info = steps[-1][4]
        ids.append(info["human_id"])
        episodes.append(info["episode"])
        weights.append(info["weights"])
    assert episodes == [*range(session), *range(session), 0]
    assert len(set(ids[:session])) == 1 and len(set(ids[session : 2 * session])) == 1
    assert len({ids[0], ids[session], ids[2 * session]}) == 3
    assert not np.array_equal(weights[0], weights[session])


def test_session_history_resets_for_user_partner():
    partner = FollowTheRobot()
    env = CoPassEnv(partner=partner, session_episodes=2, travel_steps=1, n_targets=3, passes=1)
    seen = []
    for e in range(5):
        run_episode(env, lambda *_: 1, seed=0 if e == 0 else None)
        seen.append((env.core.episode, env.core.history().n_past))
    # episodes 0, 1 | 0, 1 | 0: the record of past arrivals restarts with each human
    assert seen == [(0, 1), (1, 2), (0, 1), (1, 2), (0, 1)]
    assert env.core.partner.partners[0].sessions == 1  # each human is a fresh copy


def test_seeded_reset_starts_a_new_session():
    env = CoPassEnv()
    env.reset(seed=0)
    env.reset()
    assert env.core.episode == 1
    env.reset(seed=0)
    assert env.core.episode == 0


# ---------------------------------------------------------------------------- bad arguments
@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"travel_steps": 0}, r"travel_steps.*1\.\.20"),
        ({"travel_steps": 21}, r"travel_steps.*1\.\.20"),
        ({"travel_steps": "5"}, r"travel_steps.*1\.\.20"),
        ({"travel_steps": 5.0}, r"travel_steps.*1\.\.20"),
        ({"n_targets": 2}, r"n_targets.*3\.\.40"),
        ({"n_targets": 41}, r"n_targets.*3\.\.40"),
        ({"passes": 0}, r"passes.*1\.\.1000"),
        ({"preset": "foo"}, r"preset.*changing.*fixed.*long-history.*noisy"),
        ({"obs_noise": -1}, r"obs_noise.*>= 0"),
        ({"obs_noise": "1"}, r"obs_noise.*>= 0"),
        ({"humans": "test"}, r"humans.*'train' or 'eval'"),
        ({"target_changes": "step"}, r"target_changes.*'episode' or 'pass'"),
        ({"session_episodes": 0}, r"session_episodes.*>= 1"),
        ({"lf_episodes": 0}, r"lf_episodes.*1\.\.1000"),
        # a look-back longer than the arrivals co-pass shows the partner (z_lf cut short)
        ({"lf_episodes": 11}, r"lf_episodes=11 .*history_memory=10.*history_memory >= 11"),
        ({"preset": "long-history", "history_memory": 9}, r"lf_episodes=10 .*history_memory=9"),
        ({"ball_observed": 1}, r"ball_observed.*True or False"),
        ({"population": {"lam_c": 0.0}}, r"lam_c.*\(0, 1\)"),
        ({"population": {"lam_lf": 1.0}}, r"lam_lf.*\(0, 1\)"),
        ({"population": {"weights": (1, 0)}}, r"weights.*three numbers.*\[0, 1\]"),
        ({"population": {"weights": (-1, 0, 0)}}, r"weights.*three numbers.*\[0, 1\]"),
        ({"population": {"weights": (0, 0, 0)}}, r"weights.*positive sum"),
        ({"population": {"weights": (2, 0, 0)}}, r"weights.*\[0, 1\]"),
        ({"population": "many"}, r"population.*HumanPopulation"),
        ({"render_mode": "video"}, r"render_mode.*rgb_array"),
        # wrong types that were accepted silently (or ended in a TypeError)
        ({"stochastic": "no"}, r"stochastic must be True or False, got 'no'"),
        ({"stochastic": 1}, r"stochastic must be True or False"),
        ({"ball_observed": "false"}, r"ball_observed must be True or False"),
        ({"obs_noise": float("inf")}, r"obs_noise must be a finite number >= 0, got inf"),
        ({"obs_noise": float("nan")}, r"obs_noise must be a finite number >= 0, got nan"),
        ({"obs_noise": True}, r"obs_noise.*>= 0"),
        ({"passes": True}, r"passes.*1\.\.1000, got True"),
        ({"session_episodes": 2.5}, r"session_episodes.*>= 1"),
        ({"history_memory": True}, r"history_memory.*1\.\.1000"),
        ({"preset": ["fixed"]}, r"preset must be one of"),
        ({"humans": ["eval"]}, r"humans.*'train' or 'eval'"),
        ({"target_changes": ["pass"]}, r"target_changes.*'episode' or 'pass'"),
        ({"population": {"lam_c": "0.3"}}, r"lam_c must be a number.*\(0, 1\), got '0.3'"),
        ({"population": {"lam_hf": None}}, r"lam_hf must be a number.*\(0, 1\)"),
        ({"population": {"lam_lf": float("nan")}}, r"lam_lf.*\(0, 1\)"),
        ({"population": {"weights": "100"}}, r"weights.*three numbers"),
        ({"population": {"weights": (float("nan"), 0, 1)}}, r"weights.*three numbers"),
        ({"population": {"weights": (True, 0, 0)}}, r"weights.*three numbers"),
        ({"population": {"weights": 5}}, r"weights.*three numbers"),
        ({"population": {"lam": 0.3}}, r"unknown population field\(s\) \['lam'\]"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*render_mode='video'")
def test_bad_arguments_raise_value_error(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        gym.make(ENV_ID, **kwargs)
    with pytest.raises(ValueError, match=pattern):
        CoPassVectorEnv(2, **kwargs)


def test_human_render_mode_is_refused_by_the_envs():
    # (gym.make turns "human" into rgb_array plus gymnasium's HumanRendering wrapper)
    with pytest.raises(ValueError, match=r"render_mode.*rgb_array"):
        CoPassEnv(render_mode="human")
    with pytest.raises(ValueError, match=r"render_mode.*rgb_array"):
        CoPassVectorEnv(2, render_mode="human")
    with pytest.raises(ValueError, match=r"render_mode.*rgb_array"):
        gym.make_vec(ENV_ID, num_envs=2, render_mode="human")


@pytest.mark.parametrize("lam", [0.0, 1.0, -0.5, 1.5])
def test_bad_population_lambda(lam):
    for name in ("lam_c", "lam_lf", "lam_hf"):
        with pytest.raises(ValueError, match=rf"{name}.*\(0, 1\)"):
            HumanPopulation(**{name: lam})


def test_numpy_scalars_are_accepted_as_plain_values():
    cfg = CoPassConfig(travel_steps=np.int64(3), obs_noise=np.float32(1.0), stochastic=np.True_)
    assert (cfg.travel_steps, cfg.obs_noise, cfg.stochastic) == (3, 1.0, True)
    assert type(cfg.travel_steps) is int and type(cfg.stochastic) is bool
    plain = CoPassConfig(travel_steps=3, obs_noise=1.0, stochastic=True)
    assert cfg == plain
    assert CoPassVectorEnv(np.int64(2)).num_envs == 2


@pytest.mark.parametrize("make", [CoPassEnv, lambda: CoPassVectorEnv(2), parallel_env])
def test_step_before_reset_asks_for_reset(make):
    env = make()
    action = {"robot": 1} if isinstance(env, CoPassParallelEnv) else env.action_space.sample()
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(action)
    with pytest.raises(RuntimeError, match="no episode yet"):  # also a RuntimeError
        env.step(action)
    env.reset(seed=0)
    env.step(action)


@pytest.mark.parametrize("num_envs", [0, -3, 2.0, True, "2"])
def test_bad_num_envs(num_envs):
    with pytest.raises(ValueError, match="num_envs.*>= 1"):
        CoPassVectorEnv(num_envs)
    if num_envs == 0:
        with pytest.raises(ValueError, match="num_envs.*>= 1"):
            gym.make_vec(ENV_ID, num_envs=0)


@pytest.mark.parametrize("action", [3, -1, 1.5, "1", None, np.float64(2.5)])
def test_bad_action_single_env(action):
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action.*0, 1 or 2"):
        env.step(action)


def test_good_actions_of_every_integer_kind():
    """Each integer kind of action moves the robot as the plain int it equals (0 down, 1
    stay, 2 up), and plays the same step as that int."""
    env, twin = CoPassEnv(), CoPassEnv()
    env.reset(seed=0)
    twin.reset(seed=0)
    for a in (0, 1, 2, np.int64(1), np.int8(2), np.array(0), True):
        row = int(env.core.robot_row[0])
        obs, reward, term, trunc, _ = env.step(a)
        assert env.core.robot_row[0] == row + int(a) - 1, a
        want = twin.step(int(a))
        np.testing.assert_array_equal(obs, want[0])
        assert (reward, term, trunc) == want[1:4]


@pytest.mark.parametrize(
    "actions", [[3, 0, 0, 0], [-1, 1, 1, 1], [1.5, 1, 1, 1], [1, 1, 1], [1, 1, 1, 1, 1], "1111"]
)
def test_bad_actions_vector_env(actions):
    venv = CoPassVectorEnv(4)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions.*0.*2"):
        venv.step(np.asarray(actions))
    with pytest.raises(ValueError, match=r"actions.*0.*2"):
        venv.step(actions)


def test_vector_env_accepts_other_integer_arrays():
    """int8, int32 and a list of ints move each robot as the int64 array of the same values."""
    venv, twin = CoPassVectorEnv(4), CoPassVectorEnv(4)
    venv.reset(seed=0)
    twin.reset(seed=0)
    centre = venv.core.robot_row.copy()
    moves = [
        np.array([0, 1, 2, 1], dtype=np.int8),
        [0, 1, 2, 1],
        np.array([0.0, 1.0, 2.0, 1.0]).astype(np.int32),
    ]
    for k, actions in enumerate(moves, start=1):
        obs, reward, term, trunc, _ = venv.step(actions)
        np.testing.assert_array_equal(venv.core.robot_row, centre + k * np.array([-1, 0, 1, 0]))
        want = twin.step(np.array([0, 1, 2, 1], dtype=np.int64))
        for got, ref in zip((obs, reward, term, trunc), want[:4], strict=True):
            np.testing.assert_array_equal(got, ref)


def test_copies_and_pickles_play_on_identically():
    import copy
    import pickle

    env = CoPassEnv(preset="changing")
    run_episode(env, mixed_actions(env, 0, 0.5), seed=4)
    env.reset()
    for _ in range(7):
        env.step(2)
    clones = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    rng = np.random.default_rng(0)
    for _ in range(3 * env.config.episode_steps):
        a = int(rng.integers(0, 3))
        ref = env.step(a)
        for clone in clones:
            got = clone.step(a)
            np.testing.assert_array_equal(ref[0], got[0])
            assert ref[1:4] == got[1:4] and ref[4]["target"] == got[4]["target"]
        if ref[3]:
            env.reset()
            for clone in clones:
                clone.reset()


def test_unknown_argument_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="travel_step"):
        gym.make("betrans/CoPass-v0", travel_step=5)
    with pytest.raises(ValueError, match="speed"):
        CoPassVectorEnv(2, speed=3)
