"""Play recorded as Minari datasets, replayed and pre-trained on (docs/datasets.md).

A played session (``betrans record``, ``betrans evaluate --record``, ``betrans play
--record``) is written as a Minari dataset (``minari``, the Farama standard for offline RL
data), one Minari episode per co-pass episode:

* ``observations`` (T+1, 5), ``actions`` (T,), ``rewards`` (T,), ``terminations`` and
  ``truncations`` (T,): the robot's, as the gymnasium env gives them;
* ``infos``: per step (T+1 rows, row 0 the reset) the human's ``target`` (-1 before the first
  choice), ``pass_index``, and the robot's latent ``robot_latent`` (the vector its policy was
  conditioned on before each action; the last row, after the last action, is zeros);
* episode metadata: ``partner`` (its name), ``partner_options`` (JSON), ``human_id``,
  ``weights`` (the human's (w_c, w_lf, w_hf) where it has them, else NaN), ``session`` and
  ``episode`` (the episode's index within its session), ``choices`` (the targets set at the
  episode's choice moments, in order), ``robot`` (what played the robot), ``seed`` and
  ``copass_config`` (the game's ``CoPassConfig`` as JSON).

Datasets live in a local folder, Minari's own: ``$MINARI_DATASETS_PATH``, by default
``~/.minari/datasets``; every command takes ``--datasets DIR`` (``record``: ``--out DIR``)
instead. Nothing is ever downloaded. A dataset is named by a Minari id, ``[namespace/]name-vN``
(``-v0`` is added when no version is given), or given as its folder.

``ReplayPartner`` (partner ``replay``) plays a recording back: at each choice moment it sets
the target the recorded human set at the same moment of the same episode of its session.
``pretrain_buffer`` turns a recording into the trainer's ``SequenceBuffer`` of whole
trajectories, which BeTrans pre-trains on instead of random steps (``--pretrain-data``).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import robot_spaces
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.humans.replay import RecordedHuman

ENV_VAR = "MINARI_DATASETS_PATH"
#: the co-pass settings two recordings (or a recording and a robot) must share to be played
#: against each other: the game's, not the partner's
GAME_KEYS = (
    "travel_steps", "n_targets", "passes", "target_changes", "session_episodes",
)  # fmt: skip
#: a Minari dataset id as Minari itself accepts it (``minari.dataset.minari_dataset``): an
#: optional namespace of two or more characters, a name and a version, of letters, digits,
#: ``_`` and ``-`` only (no ``.``: no ``..`` that would leave the datasets folder)
_ID = re.compile(r"^(?:[-\w]{2,}/)?[-\w]+?-v\d+$")


def _minari() -> Any:
    try:
        import minari
    except ImportError as err:
        raise ValueError(
            f"datasets need the datasets extra ({err.name} is missing): "
            "pip install 'betrans[datasets]'"
        ) from None
    return minari


def datasets_root(root: str | Path | None = None) -> Path:
    """The folder of the datasets, absolute (a relative one is taken from the current
    folder, now: Minari, handed a relative folder, joined it twice): ``root``, else
    ``$MINARI_DATASETS_PATH``, else Minari's default ``~/.minari/datasets``."""
    if not root:
        root = os.environ.get(ENV_VAR) or Path.home() / ".minari" / "datasets"
    return Path(os.path.abspath(Path(root).expanduser()))


def dataset_id(name: str) -> str:
    """``name`` as a Minari dataset id (``-v0`` added when it names no version)."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"a dataset name must be a non-empty string, got {name!r}")
    name = name.strip()
    if not re.search(r"-v\d+$", name):
        name += "-v0"
    if not _ID.match(name):
        raise ValueError(
            f"dataset name {name!r} is not a Minari id: [namespace/]name[-vN], letters, digits, "
            "'_' and '-' only (a namespace of 2 characters or more)"
        )
    return name


@contextmanager
def _minari_at(root: Path) -> Iterator[Any]:
    """minari with its datasets folder set to ``root`` for the ``with`` block."""
    minari = _minari()
    old = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = str(root)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its advice on optional metadata
            yield minari
    finally:
        if old is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = old


# ---------------------------------------------------------------------------- recording
def _jsonable(obj: Any) -> Any:
    if is_dataclass(obj):
        return asdict(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def config_json(cfg: CoPassConfig) -> str:
    return json.dumps(cfg.to_dict(), default=_jsonable, sort_keys=True)


class Recorder:
    """Collects the episodes of a batch of environments as they are played, step by step
    (``on_step``, the ``PlayedStep`` callback of ``training.play_sessions``, or ``add``)."""

    def __init__(
        self,
        robot: str = "",
        seed: int | None = None,
        limit: int | None = None,
        partner: str | None = None,
    ):
        self.robot, self.seed, self.limit = robot, seed, limit
        #: the partner's name in the metadata (default: the config's; ``betrans play``: a
        #: person, whom no config names)
        self.partner = partner
        self.episodes: list[dict[str, Any]] = []  # finished, in the order they ended
        self._live: list[dict[str, list]] | None = None
        self._session: np.ndarray | None = None  # the session index of each environment
        self._sessions = 0
        self.config: CoPassConfig | None = None

    def on_step(self, step: Any) -> None:
        self.add(
            step.core, step.obs, step.action, step.reward, step.next_obs, step.done,
            step.info, step.next_info, step.latent,
        )  # fmt: skip

    def add(self, core, obs, action, reward, next_obs, done, info, next_info, latent) -> None:
        """One step of every environment of ``core`` (a ``CoPassCore``), or of its first
        ``len(action)``: the observation and info before it, the action, reward, and the
        observation and info after it (the episode's last ones when ``done``), and the
        robot's latent (None: no latent)."""
        n = len(action)
        if self.config is None:
            self.config = core.cfg
        if self._live is None:  # an episode starts; a new human where its session starts
            if self._session is None:
                self._session = np.zeros(n, dtype=np.int64)
                fresh = np.ones(n, dtype=bool)
            else:
                fresh = np.asarray(info["episode"]) == 0
            idx = np.flatnonzero(fresh)
            self._session[idx] = self._sessions + np.arange(len(idx))
            self._sessions += len(idx)
            described = core.partner.describe()
            self._live = {
                "obs": [np.asarray(obs, dtype=np.float32)],
                "action": [],
                "reward": [],
                "target": [np.asarray(info["target"], dtype=np.int64)],
                "pass_index": [np.asarray(info["pass_index"], dtype=np.int64)],
                "latent": [],
                "episode": np.asarray(info["episode"]).copy(),
                "human_id": np.asarray(described["human_id"])[:n].copy(),
                "weights": np.asarray(described["weights"], dtype=float)[:n].reshape(n, -1).copy(),
            }
        live = self._live
        live["obs"].append(np.asarray(next_obs, dtype=np.float32))
        live["action"].append(np.asarray(action, dtype=np.int64))
        live["reward"].append(np.asarray(reward, dtype=np.float32))
        live["target"].append(np.asarray(next_info["target"], dtype=np.int64))
        live["pass_index"].append(np.asarray(next_info["pass_index"], dtype=np.int64))
        z = np.zeros((n, 0), dtype=np.float32) if latent is None else np.asarray(latent)
        live["latent"].append(z.astype(np.float32).reshape(n, -1))
        if done:
            self._finish(n)

    def _finish(self, n: int) -> None:
        live, cfg = self._live, self.config
        self._live = None
        obs = np.stack(live["obs"], axis=1)  # (n, T+1, 5)
        actions = np.stack(live["action"], axis=1)
        rewards = np.stack(live["reward"], axis=1)
        targets = np.stack(live["target"], axis=1)
        passes = np.stack(live["pass_index"], axis=1)
        lat = np.stack(live["latent"], axis=1)  # (n, T, dim)
        lat = np.concatenate([lat, np.zeros_like(lat[:, :1])], axis=1)
        moments = choice_steps(cfg)
        given = cfg.partner_options if self.partner is None else {}
        options = json.dumps(given, default=_jsonable, sort_keys=True)
        for i in range(n):
            t = actions.shape[1]
            self.episodes.append(
                {
                    "observations": obs[i],
                    "actions": actions[i],
                    "rewards": rewards[i],
                    "terminations": np.zeros(t, dtype=bool),
                    "truncations": np.arange(t) == t - 1,
                    "infos": {
                        "target": targets[i],
                        "pass_index": passes[i],
                        "robot_latent": lat[i],
                    },
                    "metadata": {
                        "partner": cfg.partner if self.partner is None else self.partner,
                        "partner_options": options,
                        "human_id": int(live["human_id"][i]),
                        "weights": live["weights"][i],
                        "session": int(self._session[i]),
                        "episode": int(live["episode"][i]),
                        "choices": targets[i][moments],
                        "robot": self.robot,
                        "seed": -1 if self.seed is None else int(self.seed),
                        "copass_config": config_json(cfg),
                    },
                }
            )

    def kept(self) -> list[dict[str, Any]]:
        """The finished episodes, session-major (all of the first human's, then the next
        human's, ...), the first ``limit`` of them."""
        order = sorted(
            self.episodes, key=lambda e: (e["metadata"]["session"], e["metadata"]["episode"])
        )
        return order if self.limit is None else order[: self.limit]

    def write(self, name: str, root: str | Path | None = None, description: str = "") -> Path:
        """Write the finished episodes as the Minari dataset ``name`` under ``root``
        (``datasets_root``), atomically: it appears whole or not at all. ValueError if it
        exists or there is nothing to write. Returns the dataset's folder."""
        return write_dataset(self.kept(), name, root, description)


def choice_steps(cfg: CoPassConfig) -> np.ndarray:
    """The steps (1-based, as rows of ``infos['target']``) after which a choice moment has
    set the target: step 1, and in the "pass" mode every arrival but the last."""
    steps = [1]
    if cfg.target_changes == "pass":
        n = cfg.travel_steps
        steps += [2 * n + 1 + 2 * n * j for j in range(cfg.passes - 1)]
    return np.asarray(steps, dtype=np.int64)


def write_dataset(
    episodes: list[dict[str, Any]], name: str, root: str | Path | None = None, description: str = ""
) -> Path:
    """``episodes`` (``Recorder.kept()``) as the Minari dataset ``name`` under ``root``."""
    ident = dataset_id(name)
    root = datasets_root(root)
    final = root / ident
    if final.exists():
        raise ValueError(
            f"dataset {ident} already exists in {root}; choose another name or delete {final}"
        )
    if not episodes:
        raise ValueError(f"nothing to write to dataset {ident}: no episode was played to its end")
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    obs_space, act_space = robot_spaces()
    assert isinstance(act_space, spaces.Discrete)
    buffers = [
        EpisodeBuffer(
            id=i,
            observations=e["observations"],
            actions=e["actions"],
            rewards=e["rewards"],
            terminations=e["terminations"],
            truncations=e["truncations"],
            infos=e["infos"],
        )
        for i, e in enumerate(episodes)
    ]
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{ident.replace('/', '_')}.tmp{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with _minari_at(tmp):
            ds = minari.create_dataset_from_buffers(
                ident,
                buffers,
                observation_space=obs_space,
                action_space=act_space,
                algorithm_name=str(episodes[0]["metadata"]["robot"]) or "betrans",
                author="betrans",
                author_email="betrans (local recording)",
                code_permalink="betrans.datasets",
                description=description or "co-pass play recorded by betrans",
                data_format="hdf5",
            )
            ds.storage.update_episode_metadata([e["metadata"] for e in episodes])
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp / ident, final)
        if "/" in ident:  # the namespace's metadata file, where the namespace is new
            ns = ident.split("/")[0]
            meta = tmp / ns / "namespace_metadata.json"
            if meta.exists() and not (root / ns / meta.name).exists():
                os.replace(meta, root / ns / meta.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


# ---------------------------------------------------------------------------- reading
@dataclass
class Recording:
    """A dataset read back: its episodes grouped by session, and its co-pass config."""

    name: str
    path: Path
    config: CoPassConfig
    episodes: list[dict[str, Any]]  # metadata of each episode, in dataset order
    dataset: Any  # the MinariDataset

    @property
    def sessions(self) -> dict[int, list[dict[str, Any]]]:
        """Each session's episodes' metadata, in episode order."""
        out: dict[int, list[dict[str, Any]]] = {}
        for m in self.episodes:
            out.setdefault(int(m["session"]), []).append(m)
        for eps in out.values():
            eps.sort(key=lambda m: int(m["episode"]))
        return dict(sorted(out.items()))

    def episode_data(self, i: int) -> Any:
        return self.dataset[i]


def load(name: str, root: str | Path | None = None, hint: str | None = None) -> Recording:
    """The dataset ``name`` (a Minari id under ``root``/``datasets_root``, or a dataset's
    folder); ValueError naming it when it is missing (``hint``: how the command names
    another folder) or not a betrans recording."""
    minari = _minari()
    from minari.dataset.minari_dataset import MinariDataset

    given = Path(os.path.abspath(Path(name).expanduser()))
    if given.is_dir() and ((given / "data").is_dir() or (given / "metadata.json").is_file()):
        data = given / "data" if (given / "data").is_dir() else given
        path = data.parent
    elif name.startswith(("/", ".", "~")) or name.count("/") > 1:
        raise ValueError(f"no dataset folder {name} (a dataset's folder holds data/)")
    else:
        ident = dataset_id(name)
        path = datasets_root(root) / ident
        data = path / "data"
        if not data.is_dir():
            hint = hint or (
                f"--datasets DIR, the replay partner's --partner-opt root=DIR, or ${ENV_VAR}"
            )
            raise ValueError(
                f"no dataset {ident} in {datasets_root(root)} (another folder: {hint}; "
                "`betrans record` makes one)"
            )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ds = MinariDataset(data)
            metas = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
    except Exception as err:  # minari/h5py raise many kinds on a bad folder
        raise ValueError(f"dataset {name}: cannot be read ({type(err).__name__}: {err})") from None
    del minari
    if not metas or any("copass_config" not in m for m in metas):
        raise ValueError(f"dataset {name} ({path}) is not a betrans recording (no copass_config)")
    try:
        cfg = CoPassConfig.from_dict(
            {**json.loads(metas[0]["copass_config"]), "partner": "biased", "partner_options": {}}
        )
    except (ValueError, TypeError, RecursionError) as err:
        raise ValueError(f"dataset {name}: its copass_config is unusable ({err})") from None
    return Recording(str(name), path, cfg, metas, ds)


def game_of(cfg: CoPassConfig) -> dict[str, Any]:
    return {k: getattr(cfg, k) for k in GAME_KEYS}


def check_same_game(rec: Recording, cfg: CoPassConfig, what: str) -> None:
    """ValueError naming the settings where ``cfg`` is another game than the recording's."""
    theirs, mine = game_of(rec.config), game_of(cfg)
    keys = ("travel_steps", "n_targets")
    diff = [
        f"{k} {theirs[k]} (recording) vs {mine[k]} ({what})" for k in keys if theirs[k] != mine[k]
    ]
    if diff:
        raise ValueError(f"dataset {rec.name} is another co-pass than {what}'s: {'; '.join(diff)}")


# ---------------------------------------------------------------------------- replay
class ReplayPartner(RecordedHuman):
    """A recorded human played back (partner ``replay``): the sessions of a dataset, as
    ``humans.replay.RecordedHuman`` plays them (session i to environment i, then the next;
    at each choice moment the target the recorded human set at the same moment). The
    recorded human does not react to the robot: it repeats what it did against the robot it
    was recorded with."""

    def __init__(self, dataset: str | None = None, root: str = "", n_targets: int | None = None):
        """
        Args:
            dataset: the recording to play back, a dataset id as betrans record or play wrote
                it (required)
            root: folder of the datasets ("": $MINARI_DATASETS_PATH, else ~/.minari/datasets)
            n_targets: the game's K, which must be the recording's (set by the game)
        """
        if not dataset:
            raise ValueError("the replay partner needs a dataset: --partner-opt dataset=NAME")
        self.recording = rec = load(dataset, root or None)
        if n_targets is not None and n_targets != rec.config.n_targets:
            raise ValueError(
                f"dataset {rec.name} was played with n_targets={rec.config.n_targets}, "
                f"not {n_targets}"
            )
        sessions = [
            {
                "choices": [m["choices"] for m in eps],
                "human_id": eps[0]["human_id"],
                "weights": eps[0].get("weights", [np.nan] * 3),
            }
            for eps in rec.sessions.values()
        ]
        super().__init__(sessions, name=f"dataset {rec.name}")


def replay_config(rec: Recording) -> CoPassConfig:
    """The recording's co-pass, its human replaced by the recording itself (the humans'
    stream, which seeds the observation noise too, is the recording's: the same seed then
    replays the same game)."""
    options = {"dataset": str(rec.path)}
    return rec.config.replace(partner="replay", partner_options=options)


# ---------------------------------------------------------------------------- pre-training
#: how far outside [-1, 1] a recorded observation may be (float32 rounding of the scaling)
OBS_TOL = 1e-5


def _first_bad(values: np.ndarray, ok: np.ndarray, what: str, valid: str) -> str | None:
    """The first value of ``values`` where ``ok`` is false, said with where it is."""
    bad = np.argwhere(~ok)
    if not len(bad):
        return None
    at = tuple(int(i) for i in bad[0])
    where = f"step {at[0]}" + (f", feature {at[1]}" if len(at) > 1 else "")
    return f"{what} {float(values[at]):g} at {where} is not {valid}"


def _whole(v: np.ndarray, low: int, high: int) -> np.ndarray:
    return np.isfinite(v) & (v == np.round(v)) & (v >= low) & (v <= high)


def _episode_problem(d: Any, cfg: CoPassConfig) -> str | None:
    """What makes the recorded episode ``d`` no co-pass trajectory of ``cfg``; None if
    nothing does."""
    t = cfg.episode_steps
    try:
        obs = np.asarray(d.observations, dtype=float)
        act = np.asarray(d.actions, dtype=float)
        rew = np.asarray(d.rewards, dtype=float)
        tgt = np.asarray(d.infos["target"], dtype=float)
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        return f"unreadable ({type(err).__name__}: {err})"
    for what, arr, shape in [
        ("observations", obs, (t + 1, OBS_DIM)),
        ("actions", act, (t,)),
        ("rewards", rew, (t,)),
        ("infos/target", tgt, (t + 1,)),
    ]:
        if arr.shape != shape:
            return f"{what} has shape {arr.shape}, not {shape} ({t} steps an episode)"
    k = cfg.n_targets
    found = [
        _first_bad(obs, np.isfinite(obs) & (np.abs(obs) <= 1 + OBS_TOL), "observation",
                   "a finite number in [-1, 1]"),
        _first_bad(act, _whole(act, 0, N_ACTIONS - 1), "action", f"one of 0..{N_ACTIONS - 1}"),
        _first_bad(rew, np.isfinite(rew) & (rew >= 0) & (rew <= 1), "reward",
                   "a finite number in [0, 1]"),
        _first_bad(tgt, _whole(tgt, -1, k - 1), "target", f"one of -1..{k - 1} (n_targets={k})"),
    ]  # fmt: skip
    return next((f for f in found if f is not None), None)


def check_play(rec: Recording) -> None:
    """ValueError naming the dataset and the first bad episode unless every episode is a
    co-pass trajectory of the recording's game: ``episode_steps`` actions in 0..2, one
    observation more, each a finite number in [-1, 1], rewards in [0, 1], targets in
    -1..n_targets-1 (what a learner may be fed without failing, or learning from garbage)."""
    for i in range(len(rec.episodes)):
        why = _episode_problem(rec.episode_data(i), rec.config)
        if why is not None:
            raise ValueError(f"dataset {rec.name}: episode {i}: {why}")


def pretrain_recording(
    name: str, env_cfg: CoPassConfig, root: str | Path | None = None, hint: str | None = None
) -> Recording:
    """The recording ``name`` to pre-train ``env_cfg``'s run on, checked whole: the same game
    (``check_same_game``) and sound play (``check_play``); ValueError otherwise (``hint``: as
    ``load``'s)."""
    rec = load(name, root, hint=hint)
    check_same_game(rec, env_cfg, "the run")
    check_play(rec)
    return rec


def pretrain_buffer(
    name: str, env_cfg: CoPassConfig, steps: int, root: str | Path | None = None
) -> Any:
    """The recording ``name`` as the trainer's ``SequenceBuffer``: one column per recorded
    session (its episodes in order, whole trajectories), at most ``steps`` transitions in
    all (rounded up to whole lock-steps, as ``training.collect_random``). Its co-pass must
    be ``env_cfg``'s (N and K)."""
    rec = pretrain_recording(name, env_cfg, root)
    length = max(len(eps) for eps in rec.sessions.values())
    # the sessions of full length (a recording's last may be shorter), aligned episode by episode
    sessions = [eps for eps in rec.sessions.values() if len(eps) == length]
    index = {(int(m["session"]), int(m["episode"])): i for i, m in enumerate(rec.episodes)}
    t = rec.config.episode_steps
    cols = len(sessions)
    per_env = min(length * t, max(1, math.ceil(steps / cols)))
    buffer = SequenceBuffer(per_env, cols, OBS_DIM)
    everyone = np.ones(cols, dtype=bool)
    buffer.origins(everyone, everyone)
    done_steps = 0
    for e in range(length):
        eps = [
            rec.episode_data(index[(int(s[e]["session"]), int(s[e]["episode"]))]) for s in sessions
        ]
        obs = np.stack([np.asarray(d.observations, dtype=np.float32) for d in eps], axis=1)
        act = np.stack([np.asarray(d.actions, dtype=np.int64) for d in eps], axis=1)
        rew = np.stack([np.asarray(d.rewards, dtype=np.float32) for d in eps], axis=1)
        tgt = np.stack([np.asarray(d.infos["target"], dtype=np.int64) for d in eps], axis=1)
        for k in range(t):
            if done_steps == per_env:
                return buffer
            last = np.full(cols, k == t - 1)
            buffer.add(obs[k], act[k], rew[k], obs[k + 1], last, tgt[k], tgt[k + 1])
            done_steps += 1
        if e + 1 < length:
            buffer.origins(everyone, np.zeros(cols, dtype=bool))
    return buffer


__all__ = [
    "ENV_VAR",
    "Recorder",
    "Recording",
    "ReplayPartner",
    "choice_steps",
    "dataset_id",
    "datasets_root",
    "load",
    "check_play",
    "pretrain_buffer",
    "pretrain_recording",
    "replay_config",
    "write_dataset",
]
