"""The command line tells what it did: a grid run another process trains is left to it, not
failed; `evaluate --envs N` plays held-out humans 0..N-1 whatever N; a bad robot is named
before a busy port, and the trust gate and pre-training progress read alike everywhere."""

import json

import numpy as np

from betrans.cli import main


def _main(argv):
    try:  # argparse's own errors exit; the others return
        return main(argv)
    except SystemExit as stop:
        return stop.code


# ---------------------------------------------------------------------------- evaluate
def _evaluate(capsys, *extra):
    argv = ["evaluate", "--robot", "pretrained:sac-changing", "--episodes", "2", "--json"]
    assert _main([*argv, *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_held_out_human_i_is_the_same_whatever_envs(capsys):
    every = _evaluate(capsys)  # the run's 16 held-out humans
    assert every["humans"] == every["human_set"] == 16
    for n in (1, 4, 20):
        some = _evaluate(capsys, "--envs", str(n))
        assert some["humans"] == n
        assert some["returns"][: 2 * min(n, 16)] == every["returns"][: 2 * min(n, 16)], n


def test_evaluate_says_which_humans_it_played(capsys):
    argv = ["evaluate", "--robot", "pretrained:sac-changing", "--episodes", "1", "--envs", "4"]
    assert _main(argv) == 0
    assert "over held-out humans 0-3 x 1 episodes" in capsys.readouterr().out


def test_the_default_evaluation_is_trainings(tmp_path):
    """The run's own set of held-out humans is played as training plays it; a smaller count
    takes its first humans, a larger one adds sets of new humans."""
    from tiny_runs import tiny

    from betrans.training import build_robot, evaluate, greedy, play_sessions

    cfg = tiny(eval_envs=3, eval_episodes=2)
    source, agent = build_robot(cfg, "cpu")
    env_cfg = cfg.env_config(humans="eval")
    before = play_sessions(env_cfg, source, greedy(agent), 3, 2, cfg.eval_seed)
    np.testing.assert_array_equal(evaluate(cfg, agent, source), before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, set_size=3), before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, envs=2, set_size=3), before[:4])
    seven = evaluate(cfg, agent, source, envs=7, set_size=3)
    assert seven.shape == (14,)
    np.testing.assert_array_equal(seven[:6], before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, envs=5, set_size=3), seven[:10])


def test_a_recording_of_some_held_out_humans_holds_them_alone(tmp_path):
    from tiny_runs import tiny

    from betrans.datasets import Recorder
    from betrans.training import build_robot, evaluate

    cfg = tiny(eval_envs=3, eval_episodes=2)
    source, agent = build_robot(cfg, "cpu")
    weights = {}
    for n in (2, 3, 5):
        rec = Recorder()
        evaluate(cfg, agent, source, envs=n, set_size=3, on_step=rec.on_step)
        kept = rec.kept()
        assert len(kept) == 2 * n
        assert [e["metadata"]["session"] for e in kept] == [i // 2 for i in range(2 * n)]
        weights[n] = [tuple(e["metadata"]["weights"]) for e in kept]
    assert weights[2] == weights[3][:4] and weights[3] == weights[5][:6]
