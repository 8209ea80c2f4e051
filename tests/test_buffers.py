"""The sequence buffer's windows equal naively built ones at every boundary."""

import numpy as np
import pytest

from betrans.buffers import SequenceBuffer


def _fill(capacity: int, num_envs: int, steps: int, episode_len: int, session_eps: int, seed=0):
    """A buffer with random transitions plus the full naive log of what was added."""
    rng = np.random.default_rng(seed)
    buf = SequenceBuffer(capacity, num_envs, 3)
    log = []
    for g in range(steps):
        if g % episode_len == 0:
            new_session = (g // episode_len) % session_eps == 0
            buf.origins(np.ones(num_envs, bool), np.full(num_envs, new_session))
        step = {
            "obs": rng.normal(size=(num_envs, 3)).astype(np.float32),
            "action": rng.integers(0, 3, num_envs),
            "reward": rng.random(num_envs).astype(np.float32),
            "next_obs": rng.normal(size=(num_envs, 3)).astype(np.float32),
            "done": np.full(num_envs, (g + 1) % episode_len == 0),
            "target": rng.integers(0, 5, num_envs),
            "next_target": rng.integers(0, 5, num_envs),
            "session": (g // (episode_len * session_eps)) * episode_len * session_eps,
        }
        buf.add(
            *(step[k] for k in ["obs", "action", "reward", "next_obs", "done"]),
            step["target"],
            step["next_target"],
        )
        log.append(step)
    return buf, log


def _naive(log, capacity, end, env, length, origin, key):
    total = len(log)
    out, mask = [], []
    for g in range(end - length + 1, end + 1):
        ok = 0 <= g < total and g >= origin and g >= total - capacity
        mask.append(ok)
        shape = np.shape(log[0][key][env])
        out.append(log[g][key][env] if ok else np.zeros(shape))
    return np.array(out), np.array(mask)


@pytest.mark.parametrize("capacity", [7, 23, 200])
def test_windows_match_naive(capacity):
    ep, sess, steps, b, L = 6, 3, 60, 3, 9
    buf, log = _fill(capacity, b, steps, ep, sess)
    rng = np.random.default_rng(1)
    g, env = buf.sample(rng, 200)
    assert g.min() >= steps - min(capacity, steps) and g.max() < steps
    # include boundaries explicitly: session starts, episode ends, the oldest step, the newest
    g = np.concatenate([g, [steps - 1, buf.oldest, 18, 17, 36, 35, 24]])
    env = np.concatenate([env, [0, 1, 2, 0, 1, 2, 0]])
    g = np.maximum(g, buf.oldest)
    origin = buf.session_origin[buf.slot(g), env]
    w = buf.window(g, env, L, origin)
    for i in range(len(g)):
        assert origin[i] == log[g[i]]["session"]
        for key in ["obs", "action", "reward", "next_obs", "done"]:
            want, mask = _naive(log, capacity, g[i], env[i], L, origin[i], key)
            np.testing.assert_array_equal(w.mask[i], mask)
            np.testing.assert_allclose(getattr(w, key)[i], want)


def test_window_never_crosses_a_session_start():
    buf, _ = _fill(100, 2, 40, 5, 2)
    g = np.arange(10, 40)
    env = np.zeros_like(g)
    origin = buf.session_origin[buf.slot(g), env]
    w = buf.window(g, env, 12, origin)
    steps = g[:, None] + np.arange(-11, 1)[None, :]
    assert np.all(~w.mask | (steps >= origin[:, None]))
    assert np.all(origin == (g // 10) * 10)


def test_window_reaching_past_a_session_end_masks_the_next_session():
    buf, log = _fill(100, 2, 40, 5, 2)  # sessions begin at 0, 10, 20, 30
    w = buf.window(np.array([13, 24]), np.array([0, 1]), 8, np.array([0, 10]))
    steps = np.array([13, 24])[:, None] + np.arange(-7, 1)[None, :]
    want = (steps >= np.array([0, 10])[:, None]) & (steps < np.array([10, 20])[:, None])
    np.testing.assert_array_equal(w.mask, want)
    assert w.obs.dtype == w.next_obs.dtype == w.reward.dtype == np.float32
    assert not w.obs[~w.mask].any() and not w.reward[~w.mask].any() and not w.done[~w.mask].any()
    assert (w.target[~w.mask] == -1).all()
    i, j = np.nonzero(w.mask)
    expect = [log[g]["target"][e] for g, e in zip(steps[i, j], i, strict=True)]
    np.testing.assert_array_equal(w.target[i, j], expect)


def test_episode_origin_and_wraparound():
    buf, _ = _fill(10, 2, 33, 4, 100)
    assert buf.size == 10 and buf.oldest == 23
    g = np.arange(23, 33)
    np.testing.assert_array_equal(buf.episode_origin[buf.slot(g), 0], (g // 4) * 4)


def test_state_dict_round_trip():
    buf, _ = _fill(16, 2, 20, 4, 2)
    other = SequenceBuffer(16, 2, 3)
    other.load_state_dict(buf.state_dict())
    w1 = buf.window(np.array([19, 10]), np.array([0, 1]), 5, np.array([0, 0]))
    w2 = other.window(np.array([19, 10]), np.array([0, 1]), 5, np.array([0, 0]))
    np.testing.assert_array_equal(w1.obs, w2.obs)


def test_bad_capacity_and_empty_sample():
    with pytest.raises(ValueError, match="capacity"):
        SequenceBuffer(0, 1, 3)
    with pytest.raises(ValueError, match="empty"):
        SequenceBuffer(4, 1, 3).sample(np.random.default_rng(0), 2)
