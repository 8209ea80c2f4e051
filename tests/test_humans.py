"""The simulated human (betrans.humans): components, mixture, reach, stochastic option and the
population's Continuous Bernoulli weights (docs/copass.md, "The simulated human")."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from betrans.envs import PRESETS, CoPassEnv
from betrans.humans import BiasedHuman, HumanPopulation, PassHistory
from betrans.humans.population import continuous_bernoulli_mean


def play(env: CoPassEnv, episodes: int, seed: int, p_random: float = 0.5):
    """Plays ``episodes`` episodes, half the moves random and half the oracle's, and logs every
    choice moment: (episode, t, robot row at the moment, target, latent, and the arrivals of
    the session so far as (episode, robot row, hit))."""
    rng = np.random.default_rng(seed)
    n = env.config.travel_steps
    choices, arrivals = [], []
    for e in range(episodes):
        obs, info = env.reset(seed=seed if e == 0 else None)
        if env.core.episode == 0:
            arrivals = []
        t, truncated = 0, False
        while not truncated:
            target = info["target"]
            row = int(env.core.robot_row[0])
            if rng.random() < p_random or target < 0:
                a = int(rng.integers(0, 3))
            else:
                a = int(1 + np.sign(target - row))
            before = (env.core.target, env.core.pass_index)
            obs, r, _, truncated, info = env.step(a)
            t += 1
            robot = int(env.core.robot_row[0])
            if env.core.pass_index != before[1]:
                arrivals.append((env.core.episode, robot, r == 1.0))
            if env.core.target is not before[0]:  # a choice moment
                assert t == 1 or (t - 1) % (2 * n) == 0
                choices.append(
                    {
                        "episode": env.core.episode,
                        "t": t,
                        "robot": robot,
                        "target": info["target"],
                        "latent": info["latent"],
                        "arrivals": list(arrivals),
                        "preference": int(getattr(env.core.partner, "preference", [-1])[0]),
                        "delta": int(getattr(env.core.partner, "delta", [0])[0]),
                        "lf_delta": int(getattr(env.core.partner, "lf_delta", [0])[0]),
                        "weights": np.array(info["weights"], dtype=float),
                    }
                )
    return choices


def reach(robot: int, n: int, k: int) -> tuple[int, int]:
    return max(robot - 2 * n, 0), min(robot + 2 * n, k - 1)


def mirror(row: int, lo: int, hi: int) -> int:
    """Reference reflection, one bounce at a time (BiasedHuman uses a closed form)."""
    if lo == hi:
        return lo
    while not lo <= row <= hi:
        row = 2 * lo - row if row < lo else 2 * hi - row
    return row


def lf_mode(arrivals, episode: int, window: int, k: int) -> int | None:
    """The row the robot intercepted most over the window (ties: lowest), None without any."""
    counts = np.zeros(k)
    for ep, row, hit in arrivals:
        if episode - window <= ep < episode and hit:
            counts[row] += 1
    return int(counts.argmax()) if counts.max() > 0 else None


def hf_base(c: dict, drift: bool) -> int:
    """The row z_hf shifts: the latest arrival's robot row (drifting human), or the robot's row
    at the choice moment (first-wave human; at an episode's start its reset row)."""
    return c["arrivals"][-1][1] if drift and c["arrivals"] else c["robot"]


# ---------------------------------------------------------------------------- pure components
@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize(("n", "k"), [(5, 15), (2, 9), (1, 3), (1, 40)])
def test_time_invariant_human_passes_to_its_preference(preset, n, k):
    env = CoPassEnv(
        preset=preset,
        travel_steps=n,
        n_targets=k,
        population=HumanPopulation(weights=(1, 0, 0)),
    )
    choices = play(env, episodes=12, seed=1)
    assert choices
    for c in choices:
        pref = c["preference"]
        lo, hi = reach(c["robot"], n, k)
        assert c["target"] == int(np.clip(pref, lo, hi))
        if lo <= pref <= hi:
            assert c["target"] == pref
        np.testing.assert_array_equal(c["latent"], np.eye(k)[pref])


@pytest.mark.parametrize("drift", [True, False])
@pytest.mark.parametrize(
    ("preset", "window"), [("fixed", 1), ("changing", 1), ("long-history", 10)]
)
@pytest.mark.parametrize(("n", "k"), [(2, 9), (1, 3), (1, 12), (3, 30)])
def test_low_frequency_human_passes_where_the_robot_hit_most(preset, window, n, k, drift):
    env = CoPassEnv(
        preset=preset,
        travel_steps=n,
        n_targets=k,
        population=HumanPopulation(weights=(0, 1, 0)),
        drift=drift,
    )
    assert env.config.lf_episodes == window
    choices = play(env, episodes=25, seed=2, p_random=0.6)
    used_history = 0
    for c in choices:
        mode = lf_mode(c["arrivals"], c["episode"], window, k)
        lo, hi = reach(c["robot"], n, k)
        if mode is not None:
            used_history += 1
            # drifting: shifted by the human's offset, reflected into reach; else clipped
            row = mirror(mode + c["lf_delta"], lo, hi) if drift else mode
            assert c["target"] == int(np.clip(row, lo, hi))
            np.testing.assert_array_equal(c["latent"], np.eye(k)[row])
        else:  # nothing intercepted yet: an empty mixture passes straight to the robot
            assert c["target"] == c["robot"]
            np.testing.assert_array_equal(c["latent"], np.eye(k)[c["robot"]])
    assert used_history > 0


@pytest.mark.parametrize("drift", [True, False])
@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize(("n", "k"), [(5, 15), (2, 9), (1, 3), (20, 40)])
def test_high_frequency_human_follows_the_robot(preset, n, k, drift):
    env = CoPassEnv(
        preset=preset,
        travel_steps=n,
        n_targets=k,
        population=HumanPopulation(weights=(0, 0, 1)),
        drift=drift,
    )
    choices = play(env, episodes=env.config.session_episodes + 1, seed=3)
    starts = 0
    for c in choices:
        if drift:
            lo, hi = reach(c["robot"], n, k)
            assert c["target"] == mirror(hf_base(c, drift) + c["delta"], lo, hi)
            starts += c["t"] == 1 and bool(c["arrivals"])
        else:
            assert c["target"] == int(np.clip(c["robot"] + c["delta"], 0, k - 1))
    # the episode starts that read the previous episode's last arrival were exercised
    assert not drift or starts > 0


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize(("n", "k"), [(5, 15), (2, 11), (3, 40)])
def test_every_target_is_an_exact_function_of_the_session_history(preset, n, k):
    """Recomputed from the arrivals alone (and the human's fixed parameters): the drifting
    human stays predictable, which is LILI's premise and what makes the optimum reachable."""
    env = CoPassEnv(preset=preset, travel_steps=n, n_targets=k)
    window = env.config.lf_episodes
    choices = play(env, episodes=2 * env.config.session_episodes, seed=5, p_random=0.3)
    for c in choices:
        lo, hi = reach(c["robot"], n, k)
        z = np.zeros((3, k))
        z[0, c["preference"]] = 1
        mode = lf_mode(c["arrivals"], c["episode"], window, k)
        if mode is not None:
            z[1, mirror(mode + c["lf_delta"], lo, hi)] = 1
        z[2, mirror(hf_base(c, True) + c["delta"], lo, hi)] = 1
        p_z = c["weights"] @ z
        assert c["target"] == int(np.clip(p_z.argmax(), lo, hi))
        np.testing.assert_allclose(c["latent"], p_z / p_z.sum())


@given(row=st.integers(-200, 200), lo=st.integers(0, 40), span=st.integers(0, 40))
def test_reflection_stays_inside_and_mirrors_at_the_edges(row, lo, span):
    from betrans.humans.biased import reflect

    hi = lo + span
    got = int(reflect(np.array([row]), np.array([lo]), np.array([hi]))[0])
    assert lo <= got <= hi
    assert got == mirror(row, lo, hi)
    if lo <= row <= hi:
        assert got == row


def test_drifting_humans_keep_changing_against_the_oracle():
    """Against a robot that intercepts every pass the first-wave human repeats itself after one
    episode; the drifting one keeps moving unless its time-invariant weight dominates."""
    from betrans.envs import CoPassConfig
    from betrans.robots import drift_figures, targets_played

    fixed = CoPassConfig(preset="fixed", humans="eval")
    before, _ = targets_played(fixed.replace(drift=False), num_envs=64)
    after, weights = targets_played(fixed, num_envs=64)
    assert drift_figures(before)["changes_ever"] == 0.0
    first = after[:, 0, :]
    moves = (first[1:] != first[:-1]).any(axis=0)
    constant = weights[:, 0] > weights[:, 1] + weights[:, 2]  # z_c always wins the argmax
    assert not moves[constant].any()
    movers = weights[:, 0] < weights[:, 1:].max(axis=1)
    assert moves[movers].mean() >= 0.9
    assert drift_figures(after)["distinct_per_session"] > 2.0
    changing = CoPassConfig(preset="changing", humans="eval")
    before, _ = targets_played(changing.replace(drift=False), num_envs=64)
    after, _ = targets_played(changing, num_envs=64)
    assert (
        drift_figures(after)["distinct_per_episode"] > drift_figures(before)["distinct_per_episode"]
    )
    assert drift_figures(after)["distinct_per_session"] > 2.0


@pytest.mark.parametrize("n", [1, 3, 20])
def test_human_offsets_and_preferences_cover_their_ranges(n):
    k = 40
    human = BiasedHuman(k, n)
    human.reset(np.random.default_rng(0), 2000)
    want = {*range(-2 * n, 0), *range(1, 2 * n + 1)}
    assert set(human.delta.tolist()) == want
    assert set(human.lf_delta.tolist()) == want
    assert not np.array_equal(human.delta, human.lf_delta)  # drawn independently
    first_wave = BiasedHuman(k, n, drift=False)
    first_wave.reset(np.random.default_rng(0), 2000)
    np.testing.assert_array_equal(first_wave.delta, human.delta)  # same humans, same stream
    np.testing.assert_array_equal(first_wave.human_id, human.human_id)
    assert not first_wave.lf_delta.any()
    assert set(human.preference.tolist()) == set(range(k))
    assert len(set(human.human_id.tolist())) == 2000


# ---------------------------------------------------------------------------- mixtures
mixed = st.builds(
    dict,
    travel_steps=st.integers(1, 20),
    n_targets=st.integers(3, 40),
    passes=st.integers(1, 4),
    preset=st.sampled_from(sorted(PRESETS)),
    stochastic=st.booleans(),
    session_episodes=st.integers(1, 4),
    population=st.builds(
        HumanPopulation,
        lam_c=st.floats(0.05, 0.95),
        lam_lf=st.floats(0.05, 0.95),
        lam_hf=st.floats(0.05, 0.95),
    ),
)


@given(kw=mixed, seed=st.integers(0, 2**16))
def test_targets_stay_within_reach_and_follow_the_mixture(kw, seed):
    env = CoPassEnv(**kw)
    n, k = env.config.travel_steps, env.config.n_targets
    choices = play(env, episodes=3, seed=seed)
    assert choices
    for c in choices:
        lo, hi = reach(c["robot"], n, k)
        assert lo <= c["target"] <= hi
        latent = c["latent"]
        assert latent.shape == (k,) and np.all(latent >= 0)
        assert latent.sum() == pytest.approx(1.0)
        if env.config.stochastic:
            assert latent[c["target"]] > 0 or latent[lo : hi + 1].sum() == 0
        else:
            assert c["target"] == int(np.clip(latent.argmax(), lo, hi))


def history(k: int, n: int, robot_row, past_row=None, past_hit=None, past_episode=(), episode=0):
    robot_row = np.asarray(robot_row, dtype=np.int64)
    b = robot_row.shape[0]
    m = len(past_episode)
    return PassHistory(
        n_targets=k,
        travel_steps=n,
        episode=episode,
        pass_index=0,
        robot_row=robot_row,
        reach_lo=np.maximum(robot_row - 2 * n, 0),
        reach_hi=np.minimum(robot_row + 2 * n, k - 1),
        past_target=np.zeros((b, m), dtype=np.int64),
        past_row=np.zeros((b, m), dtype=np.int64) if past_row is None else np.asarray(past_row),
        past_hit=np.zeros((b, m), dtype=bool) if past_hit is None else np.asarray(past_hit),
        past_episode=np.asarray(past_episode, dtype=np.int64),
    )


@given(
    k=st.integers(3, 40),
    n=st.integers(1, 20),
    window=st.integers(1, 10),
    episode=st.integers(0, 12),
    seed=st.integers(0, 2**16),
    drift=st.booleans(),
)
def test_low_frequency_component_on_any_history(k, n, window, episode, seed, drift):
    rng = np.random.default_rng(seed)
    b, m = 6, 20
    past_episode = np.sort(rng.integers(0, episode + 1, size=m))
    past_row = rng.integers(0, k, size=(b, m))
    past_hit = rng.random((b, m)) < 0.5
    robot = rng.integers(0, k, size=b)
    pop = HumanPopulation(weights=(0, 1, 0))
    human = BiasedHuman(k, n, pop, lf_episodes=window, drift=drift)
    human.reset(np.random.default_rng(seed), b)
    h = history(k, n, robot, past_row, past_hit, past_episode, episode)
    target, latent = human.choose_batch(h)
    for i in range(b):
        inside = (past_episode >= episode - window) & (past_episode < episode) & past_hit[i]
        counts = np.bincount(past_row[i, inside], minlength=k)
        lo, hi = int(h.reach_lo[i]), int(h.reach_hi[i])
        if counts.max() == 0:
            want = int(robot[i])
        else:
            want = int(counts.argmax())
            want = mirror(want + int(human.lf_delta[i]), lo, hi) if drift else want
        assert target[i] == np.clip(want, lo, hi)
        np.testing.assert_array_equal(latent[i], np.eye(k)[want])


def test_stochastic_human_samples_within_reach():
    k, n, b = 20, 2, 4
    human = BiasedHuman(k, n, HumanPopulation(weights=(0.5, 0, 0.5)), stochastic=True)
    human.reset(np.random.default_rng(0), b)
    human.preference[:] = [8, 10, 0, 19]  # the last two are out of reach of row 10
    human.delta[:] = [2, -1, 4, 3]
    h = history(k, n, robot_row=[10, 10, 10, 10])
    draws = np.stack([human.choose_batch(h)[0] for _ in range(400)])
    assert set(draws[:, 0]) == {8, 12}  # both rows of the mixture are drawn
    assert set(draws[:, 1]) == {9, 10}
    assert set(draws[:, 2]) == {14}  # the preference (row 0) is out of reach: never drawn
    assert set(draws[:, 3]) == {13}
    assert 0.35 < np.mean(draws[:, 0] == 8) < 0.65
    assert np.all((draws >= h.reach_lo) & (draws <= h.reach_hi))
    # the deterministic human always picks the argmax for the same history
    human.stochastic = False
    fixed = np.stack([human.choose_batch(h)[0] for _ in range(5)])
    assert (fixed == fixed[0]).all()


def test_stochastic_env_human_varies_for_the_same_history():
    env = CoPassEnv(stochastic=True, population=HumanPopulation(weights=(0.5, 0.0, 0.5)))
    env.reset(seed=0)
    partner, h = env.core.partner, env.core.history()
    c = env.config.centre
    partner.preference[:] = np.clip(c + partner.delta + 3, 0, env.config.n_targets - 1)
    targets = set()
    for seed in range(30):
        partner._rng = np.random.default_rng(seed)
        t, latent = partner.choose_batch(h)
        assert h.reach_lo[0] <= t[0] <= h.reach_hi[0] and latent[0, t[0]] > 0
        targets.add(int(t[0]))
    assert len(targets) == 2


# ---------------------------------------------------------------------------- the population
@pytest.mark.parametrize("lam", [0.2, 0.8, 0.5])
def test_weights_follow_continuous_bernoulli(lam):
    pop = HumanPopulation(lam_c=0.2, lam_lf=0.8, lam_hf=0.5)
    w = pop.sample(np.random.default_rng(1234), 4000)
    assert w.shape == (4000, 3) and np.all((w >= 0) & (w <= 1))
    col = pop.lams.index(lam)
    cb = torch.distributions.ContinuousBernoulli(probs=torch.tensor(lam, dtype=torch.float64))

    def cdf(x):
        return cb.cdf(torch.as_tensor(np.clip(x, 0, 1), dtype=torch.float64)).numpy()

    assert stats.kstest(w[:, col], cdf).pvalue > 0.01
    mean = continuous_bernoulli_mean(lam)
    assert mean == pytest.approx(float(cb.mean), abs=1e-6)
    assert w[:, col].mean() == pytest.approx(mean, abs=4 * w[:, col].std() / np.sqrt(4000))


def test_continuous_bernoulli_mean_matches_torch_everywhere():
    for lam in (0.01, 0.1, 0.3, 0.49, 0.49995, 0.5, 0.50005, 0.7, 0.99):
        cb = torch.distributions.ContinuousBernoulli(probs=torch.tensor(lam, dtype=torch.float64))
        assert continuous_bernoulli_mean(lam) == pytest.approx(float(cb.mean), abs=1e-4)


def test_fixed_weights_and_env_reports_them():
    pop = HumanPopulation(weights=(0.2, 0.3, 0.5))
    np.testing.assert_array_equal(pop.sample(np.random.default_rng(0), 3), [[0.2, 0.3, 0.5]] * 3)
    env = CoPassEnv(population=pop)
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["weights"], [0.2, 0.3, 0.5])
    env_sampled = CoPassEnv()
    _, info = env_sampled.reset(seed=0)
    w = info["weights"]
    np.testing.assert_array_equal(w, env_sampled.core.partner.weights[0])
    assert np.all((w > 0) & (w < 1))


def test_population_round_trips_through_config_dict():
    from betrans.envs import CoPassConfig

    cfg = CoPassConfig(population=HumanPopulation(lam_c=0.3, weights=(1, 0, 0)))
    assert CoPassConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"stochastic": "no"}, r"stochastic must be True or False, got 'no'"),
        ({"stochastic": 0}, r"stochastic must be True or False"),
        ({"lf_episodes": 1.5}, r"lf_episodes must be an integer >= 1, got 1.5"),
        ({"lf_episodes": "3"}, r"lf_episodes must be an integer >= 1"),
        ({"lf_episodes": True}, r"lf_episodes must be an integer >= 1"),
        ({"n_targets": 9.0}, r"n_targets must be an integer >= 1"),
        ({"travel_steps": 0}, r"travel_steps must be an integer >= 1"),
        ({"population": {"lam_c": 0.3}}, r"population must be a HumanPopulation or None"),
    ],
)
def test_biased_human_rejects_bad_arguments(kwargs, pattern):
    args = {"n_targets": 9, "travel_steps": 2, **kwargs}
    with pytest.raises(ValueError, match=pattern):
        BiasedHuman(**args)


def test_population_values_are_stored_as_floats():
    pop = HumanPopulation(lam_c=np.float32(0.25), weights=[np.int64(1), 0, np.float64(0.5)])
    assert pop.lam_c == 0.25 and type(pop.lam_c) is float
    assert pop.weights == (1.0, 0.0, 0.5) and all(type(w) is float for w in pop.weights)
