"""A robot meets partners: ``betrans evaluate``, ``record``, ``demo``, ``play``, ``benchmark``."""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import re
import sys
from typing import Any

from tqdm import tqdm

from betrans import datasets, partners
from betrans.analysis.transfer import (
    PARTNERS,
    TABLE_JSON,
    TABLE_MD,
    benchmark,
    find_robots,
    format_table,
    parse_partner,
)
from betrans.cli.common import (
    add_datasets_option,
    add_partner_options,
    add_trust_option,
    positive,
    span,
)
from betrans.envs.config import PRESETS, CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.base import NoLatent
from betrans.options import parse_kv
from betrans.play.robot import resolve_robot
from betrans.robots import ROBOTS, drift_figures, hit_rate, targets_played
from betrans.training import (
    MAX_SEED,
    RunPolicy,
    TrainConfig,
    eval_settings,
    evaluate,
    greedy,
    record_dataset,
    return_summary,
)


def add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a trained robot against a partner or a recorded human",
        description="Play the greedy robot of a run folder against held-out humans of a "
        "partner (by default the one it was trained against) or against a recorded human "
        "(--dataset: the recording played back), and print its hit rate and return. The "
        "same evaluation as training's (betrans.training.evaluate).",
    )
    p.add_argument(
        "--robot", required=True, metavar="RUN_DIR|pretrained:NAME",
        help="a run folder (betrans train), or pretrained:NAME for a shipped robot",
    )  # fmt: skip
    add_partner_options(p, "the robot plays against", default="the run's own")
    add_trust_option(p)
    p.add_argument(
        "--dataset", default=None, metavar="NAME",
        help="replay this recorded human (a dataset of betrans record/play) instead of a partner "
        "(default: none, play the partner)",
    )  # fmt: skip
    add_datasets_option(p)
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per human (default: the run's eval_episodes, or the recording's session "
        "length)",
    )
    p.add_argument(
        "--envs",
        type=int,
        default=None,
        help="humans, one session each (default: the run's eval_envs, or the recording's "
        "sessions): held-out humans 0..N-1, the same humans whatever N (the first eval_envs "
        "are training's)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the humans and the observation noise (default: the run's eval_seed, or "
        "the recording's)",
    )
    p.add_argument(
        "--record",
        default=None,
        metavar="NAME",
        help="also record the play as dataset NAME (under --datasets; default: no recording)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    for flag in ("episodes", "envs"):
        positive(f"--{flag}", getattr(args, flag))
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    # another partner than the run's: the run's own is not imported (nor need be trusted)
    other = partners.DEFAULT if args.dataset else args.partner
    run_dir = resolve_robot(args.robot, own_partner=other is None)
    if args.record:  # a bad or taken name fails before anything is played
        taken = datasets.datasets_root(args.datasets) / datasets.dataset_id(args.record)
        if taken.exists():
            raise ValueError(f"--record {args.record}: dataset {taken} already exists")
    if args.dataset and (args.partner is not None or args.partner_opt):
        raise ValueError(
            "--dataset replays a recorded human: give it without --partner/--partner-opt"
        )
    policy = RunPolicy(run_dir, partner=other, partner_options=dict(args.partner_opt))
    cfg = policy.cfg
    if args.dataset:
        rec = datasets.load(args.dataset, args.datasets)
        datasets.check_same_game(rec, cfg.env_config(), "the robot")
        env_cfg = datasets.replay_config(rec)
        lengths = [len(eps) for eps in rec.sessions.values()]
        envs = args.envs or len(lengths)
        episodes = args.episodes or min(lengths)
        if envs > len(lengths):
            raise ValueError(
                f"--envs {envs}: dataset {rec.name} holds {len(lengths)} sessions (humans)"
            )
        if episodes > min(lengths[:envs]):
            raise ValueError(
                f"--episodes {episodes}: the first {envs} sessions of dataset {rec.name} hold "
                f"{min(lengths[:envs])} episodes each at least"
            )
        recorded_seed = int(rec.episodes[0].get("seed", -1))
        seed = (
            args.seed
            if args.seed is not None
            else recorded_seed
            if recorded_seed >= 0
            else cfg.eval_seed
        )
        partner = f"replay of dataset {rec.name}"
        set_size, which = None, f"sessions {span(envs)} of the recording"
    else:
        tc = cfg
        if args.partner is None and args.partner_opt:
            tc = dc.replace(cfg, partner_options={**cfg.partner_options, **dict(args.partner_opt)})
        env_cfg, envs, episodes, seed = eval_settings(
            cfg, tc.env_config(humans="eval"), args.envs, args.episodes, args.seed
        )
        partner = partners.describe(tc.partner, tc.partner_options)
        # human i is the same whatever --envs: the run's set of eval_envs humans, then more
        set_size = cfg.eval_envs
        which = f"held-out human{'s' if envs > 1 else ''} {span(envs)}"
    recorder = datasets.Recorder(robot=str(args.robot), seed=seed) if args.record else None
    returns = evaluate(
        cfg, policy.agent, policy.source, episodes, env_cfg=env_cfg, envs=envs, seed=seed,
        on_step=recorder.on_step if recorder else None, set_size=set_size,
    )  # fmt: skip
    result = {
        "robot": str(args.robot),
        "method": cfg.method,
        "partner": partner,
        **return_summary(returns, env_cfg.passes),
        "humans": envs,
        "human_set": set_size or envs,
        "episodes": episodes,
        "seed": seed,
        "returns": returns.tolist(),
    }
    if recorder is not None:
        result["recorded"] = str(recorder.write(args.record, args.datasets))
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{args.robot} ({cfg.method}) against {partner}: hit rate {result['hit_rate']:.3f}, "
            f"return {result['return']:.3f} +- {result['return_se']:.3f} over {envs} humans x "
            f"{episodes} episodes "
            f"({which})" + (f"; recorded {result['recorded']}" if recorder is not None else "")
        )
    return 0


def add_record_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record play against a partner as a Minari dataset",
        description="Play a robot against a partner and record every episode as a Minari "
        "dataset (docs/datasets.md): the robot's observations, actions and rewards, the "
        "human's targets, the robot's latent, the partner's name and the co-pass settings.",
    )
    add_partner_options(p, "plays the human")
    add_trust_option(p)
    p.add_argument("--episodes", type=int, required=True, help="episodes to record, in all")
    p.add_argument(
        "--session", type=int, default=None,
        help="episodes per human (default: the preset's session_episodes); "
        "ceil(episodes / session) humans play in parallel",
    )  # fmt: skip
    add_datasets_option(p, "--out")
    p.add_argument("--name", default=None, help="dataset name, a Minari id [namespace/]name[-vN] "
                   "(default: betrans/<partner>-<preset>-s<seed>-v0)")  # fmt: skip
    p.add_argument(
        "--robot", default="reactive", metavar="|".join(ROBOTS) + "|RUN_DIR|pretrained:NAME",
        help="who plays the robot: a scripted robot (default: reactive, which follows the "
        "ball), or the greedy robot of a run folder",
    )  # fmt: skip
    p.add_argument("--preset", default=None, choices=sorted(PRESETS), help="co-pass preset "
                   "(default: the run's, or fixed)")  # fmt: skip
    p.add_argument("--travel-steps", type=int, default=None, help="N (default: the run's, or 5)")
    p.add_argument("--n-targets", type=int, default=None, help="K (default: the run's, or 15)")
    p.add_argument("--env", type=parse_kv, action="append", default=[], metavar="KEY=VALUE",
                   help="a further co-pass setting (repeatable)")  # fmt: skip
    p.add_argument("--humans", default="train", choices=["train", "eval"],
                   help="the random stream of the humans (default: train)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the game (default 0)")
    p.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    positive("--episodes", args.episodes)
    positive("--session", args.session)
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    policy = None
    if args.robot in ROBOTS:
        base = TrainConfig()
    else:
        # with --partner the run's own partner is not imported (nor need be trusted)
        run_dir = resolve_robot(args.robot, own_partner=args.partner is None)
        opts = dict(args.partner_opt)
        policy = RunPolicy(run_dir, partner=args.partner, partner_options=opts)
        base = policy.cfg
    change: dict[str, Any] = {}
    for flag in ("preset", "travel_steps", "n_targets"):
        if getattr(args, flag) is not None:
            change[flag] = getattr(args, flag)
    if args.env:
        change["env"] = {**base.env, **dict(args.env)}
    if args.partner is not None:
        change["partner"] = args.partner
        change["partner_options"] = dict(args.partner_opt)
    elif args.partner_opt:
        change["partner_options"] = {**base.partner_options, **dict(args.partner_opt)}
    tc = dc.replace(base, **change) if change else base
    env_cfg = tc.env_config(humans=args.humans)
    if policy is not None:
        mine, robots = env_cfg, policy.cfg.env_config()
        for k in ("travel_steps", "n_targets"):
            if getattr(mine, k) != getattr(robots, k):
                raise ValueError(
                    f"--robot {args.robot} was trained with {k}={getattr(robots, k)}, not "
                    f"{getattr(mine, k)}: leave --{k.replace('_', '-')} out to record its own"
                )
        source, act = policy.source, greedy(policy.agent)
    else:
        bot = ROBOTS[args.robot](env_cfg, args.seed)
        source = NoLatent(OBS_DIM, N_ACTIONS, env_cfg)

        def act(x, obs, info):
            return bot.act(obs, info)

    label = re.sub(r"[^\w-]", "_", tc.partner)  # a Minari name: no '.' (module:Class)
    name = args.name or f"betrans/{label}-{tc.preset}-s{args.seed}"
    path = record_dataset(
        env_cfg, source, act, args.episodes, args.session or env_cfg.session_episodes,
        args.seed, name, args.datasets, robot=args.robot,
    )  # fmt: skip
    print(f"recorded {args.episodes} episodes of {args.robot} against {tc.partner} in {path}")
    return 0


def add_demo_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="play co-pass with scripted robots and print hit rates",
        description="Play co-pass (no training, seconds) with the scripted robots (oracle, "
        "reactive, stay, random) against the paper's simulated human and print each robot's hit "
        "rate, then how often held-out humans change their target against the oracle robot, "
        "drifting and first-wave (docs/copass.md).",
    )
    p.add_argument(
        "--preset", default="fixed", choices=sorted(PRESETS), help="co-pass preset (default: fixed)"
    )
    p.add_argument(
        "--travel-steps",
        type=int,
        default=5,
        help="N, steps the ball needs between the paddles (default: 5)",
    )
    p.add_argument(
        "--n-targets", type=int, default=15, help="K, target rows on the robot's side (default: 15)"
    )
    p.add_argument(
        "--episodes", type=int, default=50, help="episodes per robot for its hit rate (default: 50)"
    )
    p.add_argument(
        "--humans", type=int, default=64, help="held-out humans for the drift figures (default: 64)"
    )
    p.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    cfg = CoPassConfig(travel_steps=args.travel_steps, n_targets=args.n_targets, preset=args.preset)
    print(
        f"co-pass preset={cfg.preset} travel_steps={cfg.travel_steps} n_targets={cfg.n_targets} "
        f"(difficulty {cfg.difficulty:.1f}), {cfg.passes} passes per episode"
    )
    for name in ROBOTS:
        print(f"  {name:>8} robot: hit rate {hit_rate(cfg, name, args.episodes):.3f}")
    print(
        f"how {args.humans} held-out humans change against the oracle robot (one "
        f"{cfg.session_episodes}-episode session each):"
    )
    print("  human        changes target  in >= half of   distinct targets  distinct targets")
    print("               between eps     the transitions per episode       per session")
    for drift, label in [(True, "drifting"), (False, "first-wave")]:
        held_out = cfg.replace(humans="eval", drift=drift)
        f = drift_figures(targets_played(held_out, "oracle", args.humans)[0])
        print(
            f"  {label:<12} {f['changes_ever']:>14.2f}  {f['changes_half']:>14.2f}  "
            f"{f['distinct_per_episode']:>16.2f}  {f['distinct_per_session']:>16.2f}"
        )
    return 0


def add_play_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "play",
        help="play the human paddle in the browser against a trained robot",
        description="Serve a page on 127.0.0.1 where you choose each pass's target (click a "
        "row, or arrow keys and Enter) and the robot of a run folder answers in real time "
        "(see docs/play.md). Needs the play extra: pip install 'betrans[play]'.",
    )
    p.add_argument(
        "--robot", required=True, metavar="RUN_DIR|pretrained:NAME",
        help="a run folder (betrans train), or pretrained:NAME for a shipped robot",
    )  # fmt: skip
    p.add_argument(
        "--port", type=int, default=8765, help="port on 127.0.0.1 (0: any free one; default: 8765)"
    )
    p.add_argument("--no-browser", action="store_true", help="do not open the browser")
    p.add_argument(
        "--speed", type=float, default=5.0, help="steps per second, 0.5 to 100 (default: 5)"
    )
    p.add_argument(
        "--timeout", type=float, default=60.0, help="seconds to wait for each choice (default 60)"
    )
    p.add_argument("--episodes", type=int, default=0, help="episodes per game (0: no limit)")
    p.add_argument("--seed", type=int, default=0, help="seed of the game (observation noise)")
    p.add_argument(
        "--record",
        nargs="?",
        const="",
        default=None,
        metavar="DIR",
        help="record each game as a Minari dataset betrans/play-<time>-g<game> in DIR (no DIR: "
        "$MINARI_DATASETS_PATH, else ~/.minari/datasets; docs/datasets.md; default: no "
        "recording)",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="HOST[:PORT]",
        help="also answer requests addressed to HOST (on the served port, or PORT), e.g. the "
        "machine's name on your network; repeatable; * for any (default: only 127.0.0.1, "
        "localhost and [::1] on the served port; docs/play.md)",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="also take games from pages of ORIGIN (http(s)://NAME[:PORT]); repeatable; * for "
        "any (default: only pages of the allowed hosts)",
    )
    add_trust_option(p)
    p.set_defaults(func=_play)


def _play(args: argparse.Namespace) -> int:
    try:
        from betrans.play import server
    except ImportError as err:
        raise ValueError(
            f"betrans play needs the play extra ({err.name} is missing): "
            "pip install 'betrans[play]'"
        ) from None

    run_dir = resolve_robot(args.robot)  # a bad --robot is named first, whatever the port
    sock = server.bind(args.port)  # then a port in use fails before the robot loads
    try:
        app = server.PlayServer(
            run_dir,
            spec=args.robot,
            speed=args.speed,
            timeout=args.timeout,
            episodes=args.episodes,
            seed=args.seed,
            record=args.record,
            allow_hosts=args.allow_host,
            allow_origins=args.allow_origin,
        )
        server.serve(app, sock, open_browser=not args.no_browser)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    print("betrans play: stopped", file=sys.stderr)
    return 0


#: ``--partner defaults``: the default columns, beside the partners given with it
DEFAULTS = "defaults"


def _expand(spec: str) -> tuple[str, ...]:
    return PARTNERS if spec.strip() == DEFAULTS else (spec,)


def add_benchmark_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "benchmark",
        help="score trained robots, without further training (or after --adapt STEPS of "
        "it), on partners they were not trained with: the transfer table",
        description=(
            "Play each robot's greedy policy on held-out humans of each partner, as `betrans "
            "evaluate --partner` does, and tabulate per group of seeds (experiment, method) "
            "and partner the IQM of the seeds' hit rates with its 95% bootstrap interval. "
            f"Writes OUT/{TABLE_JSON} (every score; an interrupted benchmark resumes, scores of "
            f"an unchanged robot are reused) and OUT/{TABLE_MD}, and prints the table."
        ),
    )
    p.add_argument(
        "robots", nargs="+", metavar="ROBOT",
        help="a run folder, pretrained:NAME, or a folder below which every finished run with "
        "a checkpoint is a robot",
    )  # fmt: skip
    p.add_argument(
        "--partner", dest="partner_specs", action="append", default=None, metavar="'NAME K=V'",
        help="a partner to play against, its name and options (values JSON where they parse), "
        "e.g. 'alternator per=pass'; 'own': the one the robot was trained with; "
        f"'{DEFAULTS}': the default columns, so that --partner {DEFAULTS} --partner 'replay "
        "dataset=NAME' adds one; repeatable, a partner given twice counted once "
        f"(default: {'; '.join(PARTNERS)})",
    )  # fmt: skip
    p.add_argument(
        "--humans", type=int, default=None,
        help="held-out humans per robot and partner, one session each (default: the run's "
        "eval_envs)",
    )  # fmt: skip
    p.add_argument(
        "--episodes", type=int, default=None,
        help="episodes per human (default: the run's eval_episodes, else a session)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=int, default=None,
        help="seed of the held-out humans (default: the run's eval_seed)",
    )  # fmt: skip
    p.add_argument(
        "--adapt", type=int, default=0, metavar="STEPS",
        help="train each robot on for STEPS env steps with each partner first (from its "
        "checkpoint: no pre-training, a new replay buffer, learning after a fifth of STEPS), "
        "then score the adapted robot; the adapted runs go below OUT/adapted-STEPS "
        "(default: 0, zero-shot: no training)",
    )  # fmt: skip
    p.add_argument("--out", default="benchmark", help="folder of the table (default: benchmark)")
    p.add_argument(
        "--workers", type=int, default=1,
        help="robots scored at the same time, one process and one thread each (default: 1)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_trust_option(p)
    p.set_defaults(func=_benchmark)


def _benchmark(args: argparse.Namespace) -> int:
    for flag in ("humans", "episodes", "workers"):
        positive(f"--{flag}", getattr(args, flag))
    if not 0 <= args.adapt <= 10_000_000:
        raise ValueError(f"--adapt must be an integer in 0..10000000 (env steps), got {args.adapt}")
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    texts = [t for given in (args.partner_specs or [DEFAULTS]) for t in _expand(given)]
    specs = [parse_partner(t) for t in dict.fromkeys(texts)]
    robots = find_robots(args.robots)
    named = tuple(s.name for s in specs if s.name and partners.imports_code(s.name))
    trusted = named + (("*",) if args.trust_partner else ())
    bar = tqdm(total=len(robots), desc="benchmark", unit="robot", disable=args.no_progress)
    with partners.trusting(*named, every=args.trust_partner):
        doc = benchmark(
            robots, specs, args.out, args.humans, args.episodes, args.seed, args.workers,
            trusted, on_robot=lambda run_dir, n: bar.update(1), adapt=args.adapt,
        )  # fmt: skip
    bar.close()
    if args.adapt:
        print(f"each robot adapted to each partner in {args.adapt} env steps, then scored:")
    print(format_table(doc))
    n = sum(len(r["keys"]) for r in doc["robots"].values())
    print(f"{len(robots)} robots x {len(specs)} partners ({n} scores) in {args.out}")
    return 0
