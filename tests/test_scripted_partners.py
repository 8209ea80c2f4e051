"""Partners other than the paper's human (betrans.humans.scripted): each follows its own rule
of the session's history, stays within the robot's reach, and leaves the optimum reachable."""

import numpy as np
import pytest

from betrans.envs import CoPassConfig, CoPassEnv
from betrans.humans import RecordedHuman
from betrans.humans.scripted import PARTNERS, Alternator, LaggedFollower, MissSeeker
from betrans.robots import hit_rate


def play(partner, preset="fixed", episodes=12, seed=0, n=2, k=9, p_random=0.5):
    """Half random, half oracle moves; at every choice moment: the target, the arrivals of
    the session so far (target, robot row, hit), the episode and the reach."""
    env = CoPassEnv(preset=preset, travel_steps=n, n_targets=k, passes=3, partner=partner)
    rng = np.random.default_rng(seed)
    log = []
    for e in range(episodes):
        obs, info = env.reset(seed=seed if e == 0 else None)
        truncated = False
        while not truncated:
            before = env.core.target
            h = env.core.history()
            t, row = info["target"], int(env.core.robot_row[0])
            a = (
                int(rng.integers(0, 3))
                if rng.random() < p_random or t < 0
                else int(1 + np.sign(t - row))
            )
            obs, _, _, truncated, info = env.step(a)
            if env.core.target is not before:
                h = env.core.history()
                arrivals = list(zip(h.past_target[0], h.past_row[0], h.past_hit[0], strict=True))
                lo, hi = int(h.reach_lo[0]), int(h.reach_hi[0])
                log.append(
                    {"target": int(info["target"]), "arrivals": arrivals, "episode": h.episode,
                     "lo": lo, "hi": hi, "partner": env.core.partner.partners[0]}
                )  # fmt: skip
    return log


@pytest.mark.parametrize("preset", ["fixed", "changing"])
def test_lagged_follower_passes_where_the_robot_was_lag_arrivals_ago(preset):
    for lag in (1, 2, 3):
        for c in play(LaggedFollower(lag), preset):
            off = c["partner"].offset
            want = c["arrivals"][-lag][1] + off if len(c["arrivals"]) >= lag else 4
            assert c["target"] == min(max(want, c["lo"]), c["hi"])


@pytest.mark.parametrize("per", ["episode", "pass"])
def test_alternator_takes_its_two_rows_in_turn(per):
    log = play(Alternator(per), "changing" if per == "pass" else "fixed")
    for c in log:
        a, b = c["partner"].rows
        assert abs(a - b) >= 2
        count = c["episode"] if per == "episode" else len(c["arrivals"])
        row = (a, b)[count % 2]
        assert c["target"] == min(max(row, c["lo"]), c["hi"])
    assert len({c["target"] for c in log}) >= 2


def test_the_alternator_counts_every_pass_of_the_session_not_only_those_remembered():
    """A session of 6 episodes of 3 passes against a record of one episode (3 arrivals): the
    alternator per pass keeps alternating after the record is full (it froze on one row
    when it counted the arrivals the record holds)."""
    alt = Alternator("pass")
    env = CoPassEnv(preset="changing", travel_steps=2, n_targets=9, passes=3, partner=alt,
                    session_episodes=6, history_memory=1)  # fmt: skip
    targets, counts = [], []
    for e in range(6):
        _, info = env.reset(seed=0 if e == 0 else None)
        choice, before, truncated = 0, None, False
        while not truncated:
            t, row = info["target"], int(env.core.robot_row[0])
            _, _, _, truncated, info = env.step(1 if t < 0 else int(1 + np.sign(t - row)))
            if env.core.target is not before:
                before = env.core.target
                targets.append(int(info["target"]))
                counts.append(3 * e + choice)  # the choice's pass within the session
                choice += 1
    a, b = env.core.partner.partners[0].rows
    assert len(targets) == 18 and env.core.n_rec == 3
    assert targets == [(a, b)[c % 2] for c in counts], (targets, (a, b))


def test_miss_seeker_returns_to_the_latest_miss():
    log = play(MissSeeker(), "changing", p_random=0.8)
    seen_miss = 0
    for c in log:
        misses = [t for t, _, hit in c["arrivals"] if not hit]
        want = misses[-1] if misses else c["partner"].preference
        seen_miss += bool(misses)
        assert c["target"] == min(max(int(want), c["lo"]), c["hi"])
    assert seen_miss > 0


@pytest.mark.parametrize("name", sorted(PARTNERS))
@pytest.mark.parametrize("preset", ["fixed", "changing", "long-history"])
def test_the_oracle_intercepts_every_pass_and_the_game_is_reproducible(name, preset):
    cfg = CoPassConfig(preset=preset, travel_steps=2, n_targets=9)
    assert hit_rate(cfg, "oracle", 4, num_envs=4, partner=PARTNERS[name]) == 1.0
    one = hit_rate(cfg, "stay", 4, num_envs=4, partner=PARTNERS[name], seed=3)
    assert one == hit_rate(cfg, "stay", 4, num_envs=4, partner=PARTNERS[name], seed=3)


def test_partner_state_round_trips_and_bad_options_are_named():
    p = LaggedFollower(3)
    p.reset(np.random.default_rng(0))
    q = LaggedFollower()
    q.load_state_dict(p.state_dict(), np.random.default_rng(1))
    assert (q.lag, q.offset) == (p.lag, p.offset)
    with pytest.raises(ValueError, match="lag must be an integer"):
        LaggedFollower(0)
    with pytest.raises(ValueError, match="per must be 'episode' or 'pass'"):
        Alternator("step")


@pytest.mark.parametrize("name", sorted(PARTNERS))
def test_a_robot_trains_against_each_by_name(name, tmp_path):
    from betrans.cli import main
    from betrans.training import RunPolicy

    argv = ["train", "--method", "sac", "--partner", name, "--preset", "changing"]
    argv += ["--steps", "300", "--learning-starts", "100", "--eval-every", "150"]
    argv += ["--eval-envs", "2", "--eval-episodes", "2", "--travel-steps", "2"]
    argv += ["--n-targets", "9", "--sac.hidden", "16", "--no-progress", "--out", str(tmp_path)]
    assert main(argv) == 0
    run = tmp_path / "changing-sac-s0"
    assert RunPolicy(run).cfg.env_config().partner == name  # it reloads with its partner


def test_a_recorded_human_plays_a_hand_written_schedule_back_and_names_what_it_lacks():
    """``RecordedHuman`` (the playback behind ``replay``) sets, at each choice moment, the
    target its session holds for that episode and pass, whatever the robot does; a session
    shorter than the game is one clear error, as is a target outside the game."""
    schedule = [[1, 2, 3], [8, 0, 4]]
    human = RecordedHuman([{"choices": schedule}], name="schedule", n_targets=9)
    env = CoPassEnv(preset="changing", travel_steps=2, n_targets=9, passes=3, partner=human,
                    target_changes="pass", session_episodes=3)  # fmt: skip
    seen = []
    for e in range(2):
        _, info = env.reset(seed=0 if e == 0 else None)
        targets, before, truncated = [], None, False
        while not truncated:
            _, _, _, truncated, info = env.step(e)  # the robot stays or moves up: no matter
            if env.core.target is not before:
                before = env.core.target
                targets.append(int(info["target"]))
        seen.append(targets)
    assert seen == schedule
    with pytest.raises(ValueError, match="schedule: the recording has no choice for episode 2"):
        env.reset()
        for _ in range(env.core.T):
            env.step(1)
    with pytest.raises(ValueError, match=r"session 0, episode 1 has a target outside 0\.\.8"):
        RecordedHuman([{"choices": [[1], [9]]}], name="schedule", n_targets=9)
