"""The ``betrans`` command: train one robot, play a demo of co-pass, run the paper's
experiment grids (reproduce, sweep) and build their report."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import textwrap
from typing import Any, NoReturn

from betrans.envs.config import PRESETS
from betrans.options import Option, coerce, option_table, parse_value


class _Parser(argparse.ArgumentParser):
    """argparse with errors on one line: ``betrans: error: ...`` and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"betrans: error: {message} (see `{self.prog} --help`)\n")


def _kv(text: str) -> tuple[str, Any]:
    """Parse KEY=VALUE with a JSON value when it parses (numbers, true/false, lists)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key, parse_value(value)


# ---------------------------------------------------------------------------- train
#: dict-valued config fields and their KEY=VALUE flag (the rest: --NAME KEY=VALUE)
_DICT_FLAGS = {"latent": "--latent-opt", "partner_options": "--partner-opt"}
#: options of the train command that are not TrainConfig fields


def _converter(opt: Option) -> Any:
    def convert(text: str) -> Any:
        try:
            return coerce(opt, text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err).split(" is invalid: ")[-1]) from None

    convert.__name__ = opt.describe_type()  # argparse names the type in its errors
    return convert


def _help(text: str) -> str:
    return text.replace("%", "%%")


def add_config_options(
    p: argparse.ArgumentParser,
    cls: type,
    prefix: str = "",
    skip: tuple[str, ...] = (),
    choices: dict[str, list[str]] | None = None,
) -> None:
    """One option per field of dataclass ``cls``, typed, documented from the field's comment
    or docstring, default from the dataclass: ``--travel-steps 2``; a nested config
    dataclass gives ``--sac.batch-size 64``; a dict field ``--env KEY=VALUE`` (repeatable)."""
    choices = choices or {}
    title = f"{cls.__name__} fields" + (f" (--{prefix}NAME)" if prefix else "")
    group = p.add_argument_group(title)
    for opt in option_table(cls).values():
        if opt.name in skip:
            continue
        dest = prefix + opt.name
        if opt.nested:
            add_config_options(p, opt.type, f"{dest}.")
            continue
        if opt.is_dict:
            group.add_argument(
                _DICT_FLAGS.get(dest, "--" + dest.replace("_", "-")),
                dest=dest,
                type=_kv,
                action="append",
                default=[],
                metavar="KEY=VALUE",
                help=_help(f"{opt.doc} (repeatable)"),
            )
            continue
        group.add_argument(
            "--" + dest.replace("_", "-"),
            dest=dest,
            type=_converter(opt),
            default=argparse.SUPPRESS,
            choices=choices.get(dest),
            metavar=None if dest in choices else opt.describe_type().upper().replace(" ", ""),
            help=_help(f"{opt.doc} (default: {opt.default!r})"),
        )


def config_values(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The values of ``cls``'s fields given on the command line (nested configs as dicts,
    dict fields from their KEY=VALUE pairs); fields not given are left out."""
    out: dict[str, Any] = {}
    for opt in option_table(cls).values():
        dest = prefix + opt.name
        if opt.nested:
            sub = config_values(args, opt.type, f"{dest}.")
            if sub:
                out[opt.name] = sub
        elif hasattr(args, dest):
            value = getattr(args, dest)
            out[opt.name] = dict(value) if opt.is_dict else value
    return out


def _add_train_parser(sub: argparse._SubParsersAction) -> None:
    from betrans import methods
    from betrans.training import SCHEDULES, TrainConfig

    listing = "\n".join(f"  {m.name:<9} {m.summary}" for m in methods.all_methods())
    p = sub.add_parser(
        "train",
        help="train one robot and write its run folder",
        description=textwrap.fill(
            "Train one robot (discrete SAC conditioned on the method's latent) on co-pass, "
            "evaluating it on held-out humans as it goes. Writes OUT/<preset>-<method>-s<seed>/ "
            "with config.json, metrics.csv, returns.npz, TensorBoard events (tb/), "
            "checkpoint.pt and a DONE marker. Rerunning the same command resumes an "
            "interrupted run and skips a finished one. Every option below is a field of "
            "TrainConfig (betrans.training) or of its SACConfig (--sac.NAME).",
            79,
        )
        + f"\n\nmethods (betrans.methods):\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    choices = {"method": methods.names(), "preset": sorted(PRESETS), "schedule": sorted(SCHEDULES)}
    add_config_options(p, TrainConfig, choices=choices)
    labels = ", ".join(f"{m.name}: {m.label}" for m in methods.all_methods() if m.label is not None)
    p.add_argument(
        "--latent",
        dest="latent_label",
        default=None,
        metavar="LABEL",
        help=f"the method's variant label: shorthand for --latent-opt OPTION=LABEL with the "
        f"method's label option ({labels}; e.g. --latent discrete for betrans's kind); not "
        "given: the option's own default",
    )
    p.add_argument(
        "--sac",
        dest="sac_kv",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="SAC option as KEY=VALUE, the same as --sac.KEY VALUE (repeatable)",
    )
    p.add_argument(
        "--out", default="runs", help="folder that receives the run folder (default: runs)"
    )
    p.add_argument(
        "--seeds",
        default=None,
        metavar="SEEDS",
        help="train these seeds (e.g. 0-9, 0,3,5) as one population: the runs of every seed "
        "in one process, their SAC updates stacked (betrans.populations); each seed writes "
        "its own run folder, the same as its solo run's (default: one run, --seed)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=None,
        metavar="M",
        help="with --seeds: train at most M seeds together (default: all of them; 1: one "
        "after another, each on its own)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--restart",
        action="store_true",
        help="if the run's checkpoint.pt cannot be loaded (corrupt, truncated, unsafe), move "
        "it aside to checkpoint.pt.corrupt-<time>, delete the run's metrics.csv, returns.npz "
        "and tb/, and train the run from the start (a loadable checkpoint is still resumed)",
    )
    p.set_defaults(func=_train)


def _train_config(args: argparse.Namespace) -> Any:
    """The TrainConfig of ``betrans train``'s options (ValueError naming a bad one)."""
    from betrans import methods
    from betrans.training import TrainConfig

    kw = config_values(args, TrainConfig)
    if "device" in kw:  # auto: cuda where torch sees a GPU
        from betrans import devices

        kw["device"] = devices.resolve(kw["device"], "--device")
    kw["sac"] = {**dict(args.sac_kv), **kw.get("sac", {})}
    if args.latent_label is not None:
        method = methods.get(kw.get("method", TrainConfig.method))
        if method.label is None:
            raise ValueError(f"--latent: method {method.name!r} has no variant label option")
        kw["latent"] = {**kw.get("latent", {}), method.label: args.latent_label}
    return TrainConfig(**kw)


def _train(args: argparse.Namespace) -> int:
    from betrans.training import train

    cfg = _train_config(args)
    progress = not args.no_progress
    if cfg.eval_every > cfg.steps:
        print(
            f"betrans: warning: --eval-every {cfg.eval_every} > --steps {cfg.steps}: only the "
            "untrained robot (step 0) will be evaluated",
            file=sys.stderr,
        )
    if args.seeds is None:
        if args.population is not None:
            raise ValueError("--population is for --seeds (a population of several seeds)")
        run_dirs = [train(cfg, args.out, progress=progress, restart=args.restart)]
    else:
        from betrans.populations import parse_seeds, train_population

        if getattr(args, "seed", None) is not None:
            raise ValueError("give --seed or --seeds, not both")
        cfgs = [dataclasses.replace(cfg, seed=s) for s in parse_seeds(args.seeds)]
        run_dirs = train_population(
            cfgs, args.out, progress=progress, restart=args.restart, population=args.population
        )
    from betrans.rundir import read_done

    for run_dir in run_dirs:
        final = read_done(run_dir)
        print(
            f"{run_dir}: held-out return {final['eval_return']:.3f} "
            f"(hit rate {final['eval_hit_rate']:.3f}) after {final['env_step']} env steps"
        )
    return 0


def _add_methods_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "methods",
        help="list the methods and their --latent-opt options",
        description="Every registered method (betrans.methods; built-ins and entry points in "
        "the 'betrans.methods' group) with its options: type, default and meaning.",
    )
    p.set_defaults(func=_methods)


def _methods(args: argparse.Namespace) -> int:
    from betrans import methods

    for m in methods.all_methods():
        label = f"; variant label: {m.label}" if m.label else ""
        print(f"{m.name} ({m.title}): {m.summary or m.source}{label}")
        _print_options("--latent-opt", m.option_table())
    return 0


def _print_options(flag: str, table: dict) -> None:
    """One line per option (type and default, or 'required'), then its doc, indented."""
    for opt in table.values():
        default = "required" if opt.default is dataclasses.MISSING else f"default {opt.default!r}"
        print(f"  {flag} {opt.name}=<{opt.describe_type()}>  ({default})")
        if opt.doc:
            print(textwrap.fill(opt.doc, 79, initial_indent=" " * 6, subsequent_indent=" " * 6))


def _add_partners_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "partners",
        help="list the partners (who plays the human) and their --partner-opt options",
        description="Every registered partner (betrans.partners; built-ins and entry points in "
        "the 'betrans.partners' group) with its options. --partner also takes module:Class.",
    )
    p.set_defaults(func=_partners)


def _partners(args: argparse.Namespace) -> int:
    from betrans import partners

    for k in partners.all_partners():
        print(f"{k.name}: {k.summary or k.source}")
        table = partners.option_table(k)
        _print_options("--partner-opt", table)
        if not table:
            print("  (no --partner-opt options)")
    return 0


# ---------------------------------------------------------------------------- evaluate, record
def _add_datasets_option(p: argparse.ArgumentParser, flag: str = "--datasets") -> None:
    p.add_argument(
        flag,
        dest="datasets",
        default=None,
        metavar="DIR",
        help="folder of the datasets (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)",
    )


def _add_trust_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trust-partner",
        action="store_true",
        help="let a run folder's config.json name a module:Class partner: betrans then imports "
        "that module, which runs its code (without it such a run is refused; docs/extending.md)",
    )


def _trusted(args: argparse.Namespace) -> Any:
    """The ``module:Class`` partners run folders may name during this command: the one its
    --partner names, every one with --trust-partner (``betrans.partners.trusting``)."""
    from betrans import partners

    given = getattr(args, "partner", None)
    every = bool(getattr(args, "trust_partner", False))
    return partners.trusting(*([given] if isinstance(given, str) else []), every=every)


def _add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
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
    _add_partner_options(p, "the robot plays against", default="the run's own")
    _add_trust_option(p)
    p.add_argument(
        "--dataset", default=None, metavar="NAME",
        help="replay this recorded human (a dataset of betrans record/play) instead of a partner "
        "(default: none, play the partner)",
    )  # fmt: skip
    _add_datasets_option(p)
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


def _positive(name: str, value: int | None) -> int | None:
    if value is not None and (isinstance(value, bool) or value < 1):
        raise ValueError(f"{name} must be an integer >= 1, got {value}")
    return value


def _span(n: int) -> str:
    """Indices 0..n-1 as text: ``0``, ``0-3``."""
    return "0" if n == 1 else f"0-{n - 1}"


def _evaluate(args: argparse.Namespace) -> int:
    import dataclasses as dc

    from betrans import datasets
    from betrans.partners import DEFAULT, describe
    from betrans.play.robot import resolve_robot
    from betrans.training import MAX_SEED, RunPolicy, eval_settings, evaluate, return_summary

    for flag in ("episodes", "envs"):
        _positive(f"--{flag}", getattr(args, flag))
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    # another partner than the run's: the run's own is not imported (nor need be trusted)
    other = DEFAULT if args.dataset else args.partner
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
        set_size, which = None, f"sessions {_span(envs)} of the recording"
    else:
        tc = cfg
        if args.partner is None and args.partner_opt:
            tc = dc.replace(cfg, partner_options={**cfg.partner_options, **dict(args.partner_opt)})
        env_cfg, envs, episodes, seed = eval_settings(
            cfg, tc.env_config(humans="eval"), args.envs, args.episodes, args.seed
        )
        partner = describe(tc.partner, tc.partner_options)
        # human i is the same whatever --envs: the run's set of eval_envs humans, then more
        set_size = cfg.eval_envs
        which = f"held-out human{'s' if envs > 1 else ''} {_span(envs)}"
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


def _add_record_parser(sub: argparse._SubParsersAction) -> None:
    from betrans.robots import ROBOTS

    p = sub.add_parser(
        "record",
        help="record play against a partner as a Minari dataset",
        description="Play a robot against a partner and record every episode as a Minari "
        "dataset (docs/datasets.md): the robot's observations, actions and rewards, the "
        "human's targets, the robot's latent, the partner's name and the co-pass settings.",
    )
    _add_partner_options(p, "plays the human")
    _add_trust_option(p)
    p.add_argument("--episodes", type=int, required=True, help="episodes to record, in all")
    p.add_argument(
        "--session", type=int, default=None,
        help="episodes per human (default: the preset's session_episodes); "
        "ceil(episodes / session) humans play in parallel",
    )  # fmt: skip
    _add_datasets_option(p, "--out")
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
    p.add_argument("--env", type=_kv, action="append", default=[], metavar="KEY=VALUE",
                   help="a further co-pass setting (repeatable)")  # fmt: skip
    p.add_argument("--humans", default="train", choices=["train", "eval"],
                   help="the random stream of the humans (default: train)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the game (default 0)")
    p.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    import dataclasses as dc
    import re

    from betrans import training
    from betrans.envs.core import N_ACTIONS, OBS_DIM
    from betrans.latents.base import NoLatent
    from betrans.robots import ROBOTS
    from betrans.training import MAX_SEED, TrainConfig, greedy

    _positive("--episodes", args.episodes)
    _positive("--session", args.session)
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    policy = None
    if args.robot in ROBOTS:
        base = TrainConfig()
    else:
        from betrans.play.robot import resolve_robot
        from betrans.training import RunPolicy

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
    path = training.record_dataset(
        env_cfg, source, act, args.episodes, args.session or env_cfg.session_episodes,
        args.seed, name, args.datasets, robot=args.robot,
    )  # fmt: skip
    print(f"recorded {args.episodes} episodes of {args.robot} against {tc.partner} in {path}")
    return 0


def _add_demo_parser(sub: argparse._SubParsersAction) -> None:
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
    from betrans.envs.config import CoPassConfig
    from betrans.robots import ROBOTS, drift_figures, hit_rate, targets_played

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


# ---------------------------------------------------------------------------- grids
def _add_grid_options(p: argparse.ArgumentParser) -> None:
    from betrans.experiments.grid import POPULATION

    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="local: a pool of worker processes on this machine; ray: Ray tasks (pip install "
        "'betrans[ray]'), on a private local Ray unless --address is given (default: local)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join: 'auto' (the cluster this machine belongs to) or "
        "'ray://HOST:10001' (default: with --backend ray, a private local Ray of --workers CPUs)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="tasks at the same time (default: the number of CPUs; each uses one thread)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=None,
        metavar="M",
        help="train up to M seeds of a cell together as one task, their SAC updates stacked "
        f"(betrans.populations; the same numbers as solo runs, less time; 1: every run on its "
        f"own; default: {POPULATION})",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--dry-run", action="store_true", help="list the runs of the grid and exit (runs nothing)"
    )
    p.add_argument(
        "--device",
        default="cpu",
        help="where every run computes: cpu, cuda, cuda:N or auto (cuda where torch sees a GPU, "
        "else cpu); with --backend ray each task then asks Ray for one GPU (betrans.devices; "
        "default: cpu)",
    )
    _add_partner_options(p, "every run trains and is evaluated against")


def _add_partner_options(p: argparse.ArgumentParser, what: str, default: str = "biased") -> None:
    p.add_argument(
        "--partner",
        default=None,
        metavar="NAME",
        help=f"who {what}: biased (the paper's simulated human), replay, module:Class, or a "
        "name registered under the betrans.partners entry points (`betrans partners` lists "
        f"them and their options; default: {default})",
    )
    p.add_argument(
        "--partner-opt",
        dest="partner_opt",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the partner, e.g. stochastic=true (repeatable)",
    )


def _grid_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig overrides of a grid's options: --device, --partner, --partner-opt."""
    from betrans import devices

    if args.backend == "ray" and args.address is not None:  # the GPUs are the cluster's
        device = "cuda" if args.device == "auto" else devices.check_name(args.device, "--device")
    else:
        device = devices.resolve(args.device, "--device")
    return {"device": device, **_partner_overrides(args)}


def _partner_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``partner``/``partner_options`` TrainConfig overrides from --partner/--partner-opt."""
    out: dict[str, Any] = {}
    if args.partner is not None:
        out["partner"] = args.partner
    if args.partner_opt:
        out["partner_options"] = dict(args.partner_opt)
    return out


def _check_partners(specs: list) -> None:
    """Build each distinct partner of the grid once, so that an option its constructor
    refuses (``per=bogus``, ``lag=-1``) is one error now, not a failure in every run."""
    from betrans import partners

    seen = set()
    for s in specs:
        env = s.config.env_config()
        key = (env.partner, json.dumps(env.partner_options, sort_keys=True, default=str))
        if key not in seen:
            seen.add(key)
            partners.build(env)


def _run_specs(specs: list, args: argparse.Namespace, cost: Any = None) -> int:
    """Run a grid (or list it with --dry-run); 0 if every run is complete, 1 otherwise.
    ``cost``: a run's estimated seconds, to start the longest tasks first."""
    from betrans.experiments.grid import POPULATION, run_grid

    _check_partners(specs)
    if args.dry_run:
        for s in specs:
            print(s.run_dir)
        print(f"{len(specs)} runs")
        return 0
    print(f"betrans: {len(specs)} runs, backend {args.backend}", file=sys.stderr)
    result = run_grid(
        specs,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
        population=POPULATION if args.population is None else args.population,
        cost=cost,
    )
    counts = ", ".join(f"{n} {k}" for k, n in sorted(result.counts().items()))
    print(f"grid: {counts} in {result.wall_s:.0f} s; summary {result.summary_path}")
    from betrans.rundir import ERROR

    for r in result.failed:
        tb = r.run_dir / ERROR
        print(f"  failed {r.key}: {r.error}" + (f" (see {tb})" if tb.exists() else ""))
    for r in result.elsewhere:  # not failed: the process that holds it goes on training it
        print(f"  running elsewhere {r.key}: {r.error}")
    return 0 if result.ok else 1


def _build_report(runs_root: Any, out_dir: Any, **kw: Any) -> Any:
    try:
        from betrans.analysis import build_report
    except ImportError as err:
        raise ValueError(
            f"cannot build the report: betrans.analysis.build_report is not available ({err}); "
            f"the runs are kept in {runs_root}: build it later with `betrans report {runs_root}`"
        ) from err
    return build_report(runs_root, out_dir, **kw)


def _add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    from betrans.experiments.presets import EXPERIMENTS, PROFILES, experiment_names

    experiment_names()  # the paper's and the installed packages' (entry points)

    lines = "\n".join(f"  {name:<20} {desc}" for name, (desc, _) in EXPERIMENTS.items())
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments and build the report",
        description=textwrap.fill(
            "Run the paper's experiment grid (section Results) and build the figures and "
            "report.md from it. Runs land in OUT/<experiment>/<variant>/<preset>-<method>-"
            "s<seed>/, the grid's status in OUT/grid-summary.json, the report in OUT/report/. "
            "Finished runs (DONE) are skipped and interrupted ones resumed, so rerunning the "
            "same command continues where it stopped. A failed run is reported (its traceback "
            "in <run>/error.txt) without stopping the others; the exit status is then 1.",
            79,
        )
        + f"\n\nexperiments:\n{lines}\n\n"
        + textwrap.fill(
            f"profiles: full = {PROFILES['full'].seeds} seeds, paper settings (N=5, K=15, "
            f"{PROFILES['full'].train['steps']:,} env steps); --quick = "
            f"{PROFILES['quick'].seeds} seeds, a tiny co-pass and short runs (~10-15 min on 2 "
            f"cores with 2 workers); --profile paper = {PROFILES['paper'].seeds} seeds, the "
            f"paper's co-pass, {PROFILES['paper'].train['steps']:,} env steps "
            f"({PROFILES['paper'].per_experiment['noisy']['steps']:,} in noisy) and a narrower "
            "BeTrans, sized for a 2-core machine (see docs/reproduce.md, docs/results.md).",
            79,
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_profile_options(p, "the profile to run")
    p.add_argument("--out", default="runs", help="root folder of the runs (default: runs)")
    p.add_argument(
        "--experiments",
        default="all",
        help="comma-separated experiments to run (default: all), e.g. fixed,noisy",
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="seeds per point: a count S (seeds 0..S-1) or the seeds themselves, e.g. 5-9 or "
        "0,3,5 (default: the profile's 0..9); a grid split by seeds runs on several machines",
    )
    p.add_argument("--methods", default=None, help="comma-separated methods to keep (default: all)")
    p.add_argument(
        "--variant",
        action="append",
        default=None,
        metavar="NAME",
        help="run only this point of the experiments (repeatable; default: every point), e.g. "
        "--variant n_targets=5 --variant n_targets=8 of sweep-targets; --dry-run lists them",
    )
    p.add_argument("--no-report", action="store_true", help="run the grid only")
    p.add_argument(
        "--no-estimate",
        action="store_true",
        help="start at once, without first measuring unit costs to print the estimated time "
        "(--dry-run never measures); without it, a grid of the default profile estimated at "
        "over an hour asks first (or, with no terminal, is refused) unless --profile full is "
        "given",
    )
    _add_grid_options(p)
    p.set_defaults(func=_reproduce)


def _add_profile_options(p: argparse.ArgumentParser, what: str) -> None:
    from betrans.experiments.presets import PROFILES

    p.add_argument(
        "--profile", choices=sorted(PROFILES), default=None, help=f"{what} (default: full)"
    )
    p.add_argument("--quick", action="store_true", help="the same as --profile quick")


def _profile_name(args: argparse.Namespace) -> str:
    if args.quick and args.profile not in (None, "quick"):
        raise ValueError(f"--quick and --profile {args.profile} contradict; give one")
    return "quick" if args.quick else args.profile or "full"


def _finished(spec: Any) -> bool:
    """Whether the grid will skip the run (done with this config); a folder it will refuse
    counts as to do: the grid reports it."""
    from betrans.rundir import RunFolderError, check_run

    try:
        return check_run(spec.run_dir, spec.config.to_dict())
    except RunFolderError:
        return False


def _print_estimate(specs: list, args: argparse.Namespace) -> Any:
    """Print the runs still to do and their estimated time, measured on this machine now;
    return the ``Estimate`` (None when nothing is left to do)."""
    import os

    import torch

    from betrans.experiments.estimate import estimate
    from betrans.rundir import steps_done

    todo = [s for s in specs if not _finished(s)]
    done = len(specs) - len(todo)
    workers = args.workers or os.cpu_count() or 1
    starts = [steps_done(s.run_dir) for s in todo]  # resumed or run on: the rest of the work
    begun = sum(1 for k in starts if k)
    more = f", {begun} to resume or run on from their checkpoints" if begun else ""
    print(f"betrans: {len(specs)} runs, {done} already done{more}", file=sys.stderr)
    if not todo:
        return None
    print(
        "betrans: measuring unit costs to estimate the time (--no-estimate skips)", file=sys.stderr
    )
    from betrans.experiments.grid import POPULATION

    population = POPULATION if args.population is None else args.population
    est = estimate([s.config for s in todo], population=population, starts=starts)
    print(f"betrans: to do: {est.describe(workers)}", file=sys.stderr)
    device = todo[0].config.device
    gpu = torch.cuda.is_available()
    print(
        f"betrans: runs compute on {device}"
        + (
            f" ({torch.cuda.get_device_name(0)})"
            if device.startswith("cuda")
            else " (a GPU is present: --device cuda or auto uses it)"
            if gpu
            else " (no GPU present)"
        ),
        file=sys.stderr,
    )
    if gpu and device == "cpu":  # what the same grid would take on the GPU that is here
        on_gpu = [dataclasses.replace(s.config, device="cuda") for s in todo]
        g = estimate(on_gpu, population=population, starts=starts)
        print(
            f"betrans: with --device cuda: estimated {g.cpu_seconds / 3600:.2f} h of one "
            f"worker, {est.cpu_seconds / max(g.cpu_seconds, 1e-9):.1f}x less than on the CPU (unit "
            f"costs measured on the GPU in {g.measured_s:.0f} s)",
            file=sys.stderr,
        )
    return est


def _split(text: str | None) -> list[str] | None:
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]


#: the most seeds a grid's point may have (--seeds of reproduce and sweep)
MAX_GRID_SEEDS = 1000


def _grid_seeds(args: argparse.Namespace) -> int | list[int] | None:
    """--seeds of a grid: a count ("10": seeds 0..9) or seeds ("5-9", "0,3,5"); also checks
    --workers and --population, before anything is measured or run."""
    _positive("--workers", args.workers)
    _positive("--population", args.population)
    if args.seeds is None:
        return None
    text = str(args.seeds).strip()
    if not text.isdigit():
        from betrans.populations import parse_seeds

        return parse_seeds(text, "--seeds", most=MAX_GRID_SEEDS)
    if int(text) < 1:
        raise ValueError(f"--seeds must be a count >= 1 or seeds like 5-9, got {text!r}")
    if int(text) > MAX_GRID_SEEDS:
        raise ValueError(f"--seeds: at most {MAX_GRID_SEEDS} seeds, got {text!r}")
    return int(text)


def _reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from betrans.experiments.presets import expand

    out = Path(args.out)
    specs = expand(
        args.experiments,
        _profile_name(args),
        seeds=_grid_seeds(args),
        root=out,
        methods=_split(args.methods),
        overrides=_grid_overrides(args),
        variants=args.variant,
    )
    est = None if args.no_estimate or args.dry_run else _print_estimate(specs, args)
    if est is not None and args.profile is None and not args.quick and not _confirmed(est, args):
        return 1
    rc = _run_specs(specs, args, cost=est.run_cost if est else None)
    if args.dry_run or args.no_report:
        return rc
    report = _build_report(out, out / "report")
    print(f"report: {report}")
    return rc


#: estimated hours of a grid above which `reproduce` without --profile asks before it starts
CONFIRM_HOURS = 1.0
_INSTEAD = (
    "run `betrans reproduce --quick` instead (the quick profile, minutes; what `make run` runs) "
    "or `betrans reproduce --profile paper` (the paper's game sized for 2 cores), or give "
    "--profile full to run this grid"
)


def _confirmed(est: Any, args: argparse.Namespace) -> bool:
    """Whether to start the default (full) profile's grid of estimate ``est``: at once when
    it takes at most CONFIRM_HOURS here; else the answer to a y/N question on a terminal,
    and a ValueError saying what to run instead when there is no terminal to ask."""
    import os

    workers = args.workers or os.cpu_count() or 1
    hours = est.wall_seconds(workers) / 3600
    if hours <= CONFIRM_HOURS:
        return True
    what = (
        f"the full profile (the default, the paper's protocol) is estimated at {hours:.1f} h "
        f"with {workers} workers on this machine"
    )
    if not sys.stdin.isatty():
        raise ValueError(f"{what}; not started: {_INSTEAD}")
    try:
        answer = input(f"betrans: {what}. Start it? [y/N] ")
    except EOFError:
        answer = ""
    if answer.strip().lower() in ("y", "yes"):
        return True
    print(f"betrans: not started; {_INSTEAD}", file=sys.stderr)
    return False


def _sweep_specs(args: argparse.Namespace) -> list:
    """The cartesian product of --param values x --method x seeds as RunSpecs."""
    import itertools
    from pathlib import Path

    from betrans import methods
    from betrans.envs.config import CoPassConfig
    from betrans.experiments.presets import PROFILES, RunSpec, make_config, seed_list
    from betrans.rundir import config_key
    from betrans.training import ENV_SET_DIRECTLY, TrainConfig

    seeds = seed_list(_grid_seeds(args))
    meths = _split(args.method) or ["betrans"]
    bad = [m for m in meths if m not in methods.names()]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; known: {methods.names()}")
    # the same field tables as `betrans train` (betrans.options)
    train_fields = {
        k
        for k, o in option_table(TrainConfig).items()
        if not (o.nested or o.is_dict) and k not in ("method", "seed", "experiment")
    }
    env_fields = set(option_table(CoPassConfig)) - set(ENV_SET_DIRECTLY)
    from betrans import partners
    from betrans.envs.config import HUMAN_KEYS

    partner = args.partner or TrainConfig.partner
    env_fields |= set(HUMAN_KEYS) & set(partners.option_table(partner))  # as before 0.3.0
    tables = {
        "sac": set(option_table(option_table(TrainConfig)["sac"].type)),
        "env": env_fields,
        "latent": {k for m in meths for k in methods.get(m).option_table()},
        "partner": set(partners.option_table(partner)),
    }
    what = {
        "sac": "SAC option",
        "env": "co-pass option",
        "latent": f"latent option of {meths}",
        "partner": f"option of partner {partner!r}",
    }
    axes: list[tuple[str, list[Any]]] = []
    for text in args.param:
        if "=" not in text:
            raise ValueError(f"--param expects KEY=V1,V2,..., got {text!r}")
        key, values = text.split("=", 1)
        key = key.strip().replace("-", "_")
        head, _, tail = key.partition(".")
        if head in tables and tail:
            if tail not in tables[head]:
                known = ", ".join(sorted(tables[head])) or "none"
                raise ValueError(f"unknown {what[head]} {tail!r}; known: {known}")
        elif key not in train_fields and key not in env_fields:
            raise ValueError(
                f"unknown sweep parameter {key!r}: expected a TrainConfig field "
                f"({', '.join(sorted(train_fields))}), a co-pass option "
                f"({', '.join(sorted(env_fields))}), sac.<option>, latent.<option> or "
                "partner.<option>"
            )
        parsed = [_kv(f"{key}={v.strip()}")[1] for v in values.split(",") if v.strip()]
        # a repeated value (travel_steps=2,2) names one run folder: list it once
        unique: dict[str, Any] = {}
        for v in parsed:
            unique.setdefault(f"{v}", v)
        parsed = list(unique.values())
        if not parsed:
            raise ValueError(f"--param {key} has no values")
        if key in [k for k, _ in axes]:
            raise ValueError(f"--param {key} given twice")
        axes.append((key, parsed))
    profile = PROFILES[_profile_name(args)]
    base: dict[str, Any] = {"preset": args.preset, **_grid_overrides(args)}
    if args.steps is not None:
        base["steps"] = args.steps
    root = Path(args.out) / args.name
    specs = []
    seen: set[str] = set()  # a method the axis does not apply to (latent.kind for sac) runs once
    for combo in itertools.product(*[[(k, v) for v in vals] for k, vals in axes]):
        over: dict[str, Any] = {**base, "env": {}, "sac": {}, "latent": {}}
        over["partner_options"] = dict(base.get("partner_options", {}))
        for key, value in combo:
            head, _, tail = key.partition(".")
            if head in ("sac", "latent", "env") and tail:
                over[head][tail] = value
            elif head == "partner" and tail:
                over["partner_options"][tail] = value
            elif key in train_fields:
                over[key] = value
            else:
                over["env"][key] = value
        variant = ",".join(f"{k}={v}" for k, v in combo) or "default"
        for method in meths:
            for seed in seeds:
                cfg = make_config(profile, method, seed, over, args.name)
                same = config_key(cfg.to_dict())
                if same not in seen:
                    seen.add(same)
                    specs.append(RunSpec(cfg, root / variant, args.name, variant))
    return specs


def _add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a cartesian grid of parameter values x methods x seeds",
        description=(
            "Run every combination of the --param values, for each --method and seed. "
            "--param takes any TrainConfig field (steps, travel_steps, n_targets, num_envs, "
            "learning_starts, schedule, eval_every, ...), any co-pass option (obs_noise, "
            "passes, ball_observed, session_episodes, ...), sac.<option>, latent.<option> or "
            "partner.<option> (an option of the --partner, e.g. partner.stochastic=false,true); "
            "values are JSON where they parse (numbers, true/false). Runs land in "
            "OUT/NAME/<k=v,...>/<preset>-<method>-s<seed>/ and are skipped when done, resumed "
            "when interrupted. Example: betrans sweep --param travel_steps=5,10 "
            "--method betrans,sac --seeds 10"
        ),
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a swept parameter and its values; repeat for more axes (default: none, one point "
        "of the profile's settings)",
    )
    p.add_argument("--method", default="betrans", help="comma-separated methods (default: betrans)")
    p.add_argument(
        "--seeds",
        default="10",
        help="seeds per point: a count S (seeds 0..S-1) or the seeds, e.g. 5-9 (default: 10)",
    )
    p.add_argument(
        "--preset",
        default="fixed",
        choices=sorted(PRESETS),
        help="co-pass preset, the paper's experiment (default: fixed)",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="env steps per run (default: the profile's)"
    )
    _add_profile_options(p, "start from this profile's settings")
    p.add_argument(
        "--name", default="sweep", help="experiment name, its folder under --out (default: sweep)"
    )
    p.add_argument("--out", default="runs", help="root folder of the runs (default: runs)")
    _add_grid_options(p)
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    if not args.name or "/" in args.name or args.name in (".", ".."):
        raise ValueError(f"--name must be a plain folder name, got {args.name!r}")
    return _run_specs(_sweep_specs(args), args)


def _add_report_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="build the figures and report.md from the runs that exist",
        description=(
            "Build the figures and report.md from every complete run (DONE) below RUNS, "
            "whatever grid wrote it; incomplete runs are left out."
        ),
    )
    p.add_argument("runs", help="root folder of the runs, e.g. runs/")
    p.add_argument("--out", default=None, help="folder of the report (default: RUNS/report)")
    p.add_argument(
        "--max-probes",
        type=int,
        default=None,
        help="probe at most this many runs anew (fresh probe.json files are reused; "
        "default: all complete runs of latent methods)",
    )
    p.add_argument(
        "--readme",
        default=None,
        metavar="PATH",
        help="also write the summary (the final-score table and a verdict per claim, "
        "summary.md) between the summary markers of this file, e.g. README.md",
    )
    _add_trust_option(p)
    p.set_defaults(func=_report)


def _add_main_job_parser(sub: argparse._SubParsersAction) -> None:
    from betrans.experiments import main_job

    p = sub.add_parser(
        "main-job",
        help="the main job (make run): the committed 10-seed results rebuilt and checked, "
        "and BeTrans, SAC and the Oracle trained here (~3.5 min on 2 idle cores)",
        description=textwrap.fill(
            f"Rebuild the report of the committed 10-seed runs ({main_job.RESULTS}, no "
            "training) and check the README's summary against it; train BeTrans, SAC and the "
            f"Oracle on the {main_job.PRESET} preset at the quick profile's scale "
            f"({main_job.SEEDS} seeds) and build their report; write OUT/README.md with "
            "both. Rerunning it skips the runs already trained.",
            79,
        ),
    )
    p.add_argument("--out", default="runs/main", help="output folder (default: runs/main)")
    p.add_argument(
        "--seeds",
        type=int,
        default=main_job.SEEDS,
        help=f"seeds of the live comparison (default: {main_job.SEEDS})",
    )
    p.add_argument(
        "--quick-grid",
        action="store_true",
        help="train the whole quick grid instead (every experiment and method, 2 seeds; "
        "the same runs as `betrans reproduce --quick`)",
    )
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_main_job)


def _main_job(args: argparse.Namespace) -> int:
    from pathlib import Path

    from betrans.experiments.main_job import MainJob

    _positive("--seeds", args.seeds)
    _positive("--workers", args.workers)
    job = MainJob(
        Path(args.out),
        seeds=args.seeds,
        workers=args.workers,
        quick_grid=args.quick_grid,
        progress=not args.no_progress,
    )
    return job.run()


def _add_probe_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "probe",
        help="what each run's latent knows of the human's next target beyond the state",
        description=(
            "Play each run's trained robot on held-out humans and, per phase, decode the "
            "human's next target with an MLP probe (fit on half of the sessions, scored on the "
            "other half) from the state s alone and from s with the trained latent, with its "
            "untrained encoder's latent and with the previous pass's target: the gains over s; "
            "beside linear and kNN probes of the latent alone, the previous-target rule, chance, "
            "and the episode clock decoded from the latent. Writes RUN_DIR/probe.json (reused "
            "while fresh) and prints the tables."
        ),
    )
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument("--humans", type=int, default=None, help="held-out humans (default 128)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per human (default 5)")
    p.add_argument("--force", action="store_true", help="recompute a fresh probe.json too")
    _add_trust_option(p)
    p.set_defaults(func=_probe)


def _add_benchmark_parser(sub: argparse._SubParsersAction) -> None:
    from betrans.analysis.transfer import PARTNERS, TABLE_JSON, TABLE_MD

    p = sub.add_parser(
        "benchmark",
        help="score trained robots, without further training, on partners they were not "
        "trained with: the transfer table",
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
        "e.g. 'alternator per=pass'; 'own': the one the robot was trained with; repeatable "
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
    p.add_argument("--out", default="benchmark", help="folder of the table (default: benchmark)")
    p.add_argument(
        "--workers", type=int, default=1,
        help="robots scored at the same time, one process and one thread each (default: 1)",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_trust_option(p)
    p.set_defaults(func=_benchmark)


def _benchmark(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from betrans import partners as registry
    from betrans.analysis.transfer import (
        PARTNERS,
        benchmark,
        find_robots,
        format_table,
        parse_partner,
    )
    from betrans.training import MAX_SEED

    for flag in ("humans", "episodes", "workers"):
        _positive(f"--{flag}", getattr(args, flag))
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be an integer in 0..{MAX_SEED}, got {args.seed}")
    specs = [parse_partner(t) for t in (args.partner_specs or PARTNERS)]
    robots = find_robots(args.robots)
    named = tuple(s.name for s in specs if s.name and registry.imports_code(s.name))
    trusted = named + (("*",) if args.trust_partner else ())
    bar = tqdm(total=len(robots), desc="benchmark", unit="robot", disable=args.no_progress)
    with registry.trusting(*named, every=args.trust_partner):
        doc = benchmark(
            robots, specs, args.out, args.humans, args.episodes, args.seed, args.workers,
            trusted, on_robot=lambda run_dir, n: bar.update(1),
        )  # fmt: skip
    bar.close()
    print(format_table(doc))
    n = sum(len(r["keys"]) for r in doc["robots"].values())
    print(f"{len(robots)} robots x {len(specs)} partners ({n} scores) in {args.out}")
    return 0


def _add_export_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="a finished run's robot alone: a small run folder to share or ship",
        description=(
            "Copy RUN_DIR's config.json, metrics.csv, returns.npz and DONE to --out with a "
            "checkpoint of the trained networks only (no replay buffer, optimizer moments or "
            "latent caches), then re-evaluate it on the run's held-out humans and print its "
            "hit rate beside the recorded one. `betrans play --robot DIR` loads it."
        ),
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a finished run folder")
    p.add_argument("--out", required=True, help="folder to write the robot into")
    _add_trust_option(p)
    p.set_defaults(func=_export)


def _add_export_results_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-results",
        help="the results of every finished run below RUNS, without checkpoints, to keep",
        description=(
            "Copy config.json, metrics.csv, returns.npz, probe.json and DONE of every complete "
            "run below RUNS to the same place below --out (a few KB a run: the results to "
            "commit or archive, not the run folders). `betrans report OUT` builds the same "
            "tables from them (the figures that replay a robot need the checkpoints), and a "
            "grid run with --out OUT skips those runs."
        ),
    )
    p.add_argument("runs", help="root folder of the runs, e.g. runs/paper")
    p.add_argument("--out", required=True, help="folder to copy the results into")
    p.set_defaults(func=_export_results)


def _add_seal_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "seal",
        help="record the digest of config and results in the DONE of finished runs without one",
        description=(
            "A run's DONE records the sha256 of its config.json, metrics.csv and returns.npz, "
            "and the analysis leaves out a run whose files no longer match. A run finished "
            "before betrans recorded it has none: this checks every complete run below RUNS "
            "as the analysis does and records the digest of those without one. A run with a "
            "digest is checked, never changed; one that fails a check is not sealed."
        ),
    )
    p.add_argument("runs", help="root folder of the runs or results, e.g. results/paper")
    p.set_defaults(func=_seal)


def _seal(args: argparse.Namespace) -> int:
    from pathlib import Path

    from betrans.analysis.runs import load_run
    from betrans.rundir import CONFIG, DONE, seal

    root = Path(args.runs)
    if not root.is_dir():
        raise ValueError(f"no such folder: {root}")
    sealed = kept = refused = 0
    for done in sorted(root.rglob(DONE)):
        run = done.parent
        if not (run / CONFIG).is_file():
            continue
        try:
            load_run(run)  # the digest it has, if any, and the results' own checks
            if seal(run):
                sealed += 1
            else:
                kept += 1
        except (KeyError, TypeError, ValueError) as err:
            refused += 1
            print(f"betrans seal: not sealed {run}: {err}", file=sys.stderr)
    print(f"{root}: {sealed} runs sealed, {kept} sealed already, {refused} not sealed")
    return 1 if refused else 0


def _export_results(args: argparse.Namespace) -> int:
    from betrans.rundir import export_results

    written = export_results(args.runs, args.out)
    size = sum(f.stat().st_size for d in written for f in d.iterdir())
    print(f"{args.out}: {len(written)} runs, {size / 1e6:.2f} MB")
    return 0


def _export(args: argparse.Namespace) -> int:
    from betrans.rundir import CHECKPOINT, read_done
    from betrans.training import evaluate_run, export_robot

    out = export_robot(args.run_dir, args.out)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    recorded = float(read_done(out)["eval_hit_rate"])
    again = evaluate_run(out)["eval_hit_rate"]
    print(
        f"{out}: {size / 1e6:.2f} MB ({CHECKPOINT} {(out / CHECKPOINT).stat().st_size / 1e6:.2f}"
        f" MB); held-out hit rate {again:.3f} (recorded {recorded:.3f})"
    )
    return 0


def _probe(args: argparse.Namespace) -> int:
    from pathlib import Path

    from betrans.analysis import probe

    results = {}
    for d in map(Path, args.run_dirs):
        kw = {
            "humans": probe.HUMANS if args.humans is None else args.humans,
            "episodes": probe.EPISODES if args.episodes is None else args.episodes,
        }
        kw["force"] = args.force
        results[d.name] = r = probe.probe_run(d, **kw)
        print(f"{d}: {r['seconds']:.2f} s", file=sys.stderr)
    print(probe.format_table(results))
    return 0


def _report(args: argparse.Namespace) -> int:
    from pathlib import Path

    root = Path(args.runs)
    if not root.is_dir():
        raise ValueError(f"no such folder: {root}")
    out = Path(args.out) if args.out else root / "report"
    if args.max_probes is not None and args.max_probes < 0:
        raise ValueError(f"--max-probes must be an integer >= 0, got {args.max_probes}")
    report = _build_report(root, out, max_probes=args.max_probes)
    print(f"report: {report}")
    if args.readme is not None:
        from betrans.analysis.report import SUMMARY
        from betrans.analysis.summary import write_readme

        changed = write_readme(args.readme, (out / SUMMARY).read_text())
        print(f"{args.readme}: summary {'rewritten' if changed else 'unchanged'}")
    return 0


def _add_play_parser(sub: argparse._SubParsersAction) -> None:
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
    _add_trust_option(p)
    p.set_defaults(func=_play)


def _play(args: argparse.Namespace) -> int:
    try:
        from betrans.play import server
    except ImportError as err:
        raise ValueError(
            f"betrans play needs the play extra ({err.name} is missing): "
            "pip install 'betrans[play]'"
        ) from None
    from betrans.play.robot import resolve_robot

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


_START = """\
where to start:
  betrans demo                     the game and its scripted robots, no training (seconds)
  betrans play --robot pretrained:betrans-fixed
                                   play the human yourself against a shipped robot
  betrans train --method betrans   train one robot (betrans train --help for every option)
  betrans reproduce --quick        the paper's experiments at a small scale, and the report
                                   (minutes; --profile paper: hours; the default full: days)
  betrans COMMAND --help           what a command does and its options with their defaults

docs/ has the details: copass.md (the game), training.md, reproduce.md, play.md."""


def build_parser() -> argparse.ArgumentParser:
    from betrans import __version__

    parser = _Parser(
        prog="betrans",
        description="BeTrans: robots that collaborate with a non-stationary human (co-pass).",
        epilog=_START,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"betrans {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train_parser(sub)
    _add_methods_parser(sub)
    _add_partners_parser(sub)
    _add_evaluate_parser(sub)
    _add_record_parser(sub)
    _add_demo_parser(sub)
    _add_reproduce_parser(sub)
    _add_sweep_parser(sub)
    _add_report_parser(sub)
    _add_main_job_parser(sub)
    _add_probe_parser(sub)
    _add_benchmark_parser(sub)
    _add_export_parser(sub)
    _add_export_results_parser(sub)
    _add_seal_parser(sub)
    _add_play_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _trusted(args):
            return args.func(args)
    except ValueError as err:
        print(f"betrans: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `betrans methods | head`: the reader left; nothing to say
        sys.stderr.close()
        return 0
    except OSError as err:  # an --out that is a file, not writable, ...: one line, no traceback
        path = err.filename if err.filename is not None else ""
        why = err.strerror or str(err)
        print(
            f"betrans: error: cannot write {path}: {why}" if path else f"betrans: error: {why}",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("\nbetrans: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
