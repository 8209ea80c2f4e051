"""Held-out hit rates of the learning tests' configurations over several seeds, on the
drifting human and on the first-wave one (prints a table; the figures the learning tests'
docstrings and docs/methods.md quote).

    python benchmarks/bench_learning.py [--config sac|lili|betrans|all] [--seeds 0 1 2]
        [--humans drifting first-wave] [--workers 2] [--latent-opt history=2]
        [--partners biased lagged-follower alternator miss-seeker]
        [--sac latent_init=zero] [--methods betrans] [--steps 24000]
        [--experiment changing] [--keep DIR]

Configurations (the learning checks' own, from ``betrans.testing``, so they cannot drift
apart):

* ``sac``: tests/learning/test_oracle_sac_learning.py (fixed, N=2, K=9, one pass, 10k env
  steps): oracle, sac;
* ``lili``: tests/learning/test_lili_learning.py (fixed, N=2, K=9, 2 passes, 10k env steps):
  sac, lili, rnn-lili;
* ``betrans``: tests/learning/test_betrans_learning.py (changing, N=2, K=9, 5 passes, 8k env
  steps): sac, betrans;
* ``quick``, ``paper``: a run of that grid profile (``betrans reproduce --profile``) in
  ``--experiment`` (default changing): sac, betrans. ``quick`` is the quick grid's scale
  (N=2, K=9, 3 passes, 10k env steps), ``paper`` the paper's default co-pass (N=5, K=15,
  50k env steps; ``--steps`` shortens it).

``--config all`` takes the three test configurations.

Beside each configuration the scripted robots' hit rates on the same held-out humans:
oracle, stay (no memory: follows the ball, otherwise stays), reactive and random.
Each run uses one thread; ``--workers`` runs that many at a time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

METHODS = {
    "sac": ("oracle", "sac"),
    "lili": ("sac", "lili", "rnn-lili"),
    "betrans": ("sac", "betrans"),
    "quick": ("sac", "betrans"),
    "paper": ("sac", "betrans"),
}
TESTS_CONFIGS = ("sac", "lili", "betrans")
HUMANS = ["drifting", "first-wave"]


def config(
    name: str,
    method: str,
    seed: int,
    drift: bool,
    latent: dict,
    partner: str,
    sac: dict,
    steps: int | None = None,
    experiment: str = "changing",
):
    from betrans import testing
    from betrans.experiments.presets import expand
    from betrans.training import TrainConfig

    if name in ("quick", "paper"):  # the grid's own run of this cell
        (spec,) = expand([experiment], profile=name, seeds=[seed], methods=[method])
        cfg = spec.config
    elif name == "sac":
        cfg = testing.sac_learning(method, seed=seed)
    elif name == "lili":
        cfg = testing.lili_learning(method, seed)
    else:
        cfg = testing.betrans_learning(method, seed)
    d = cfg.to_dict()
    if partner == "biased":
        d["partner_options"] = {**d["partner_options"], "drift": drift}
    else:  # another partner: the biased human's options do not apply
        d["partner"], d["partner_options"] = partner, {}
    if method not in ("sac", "oracle") and latent:
        d["latent"] = {**d["latent"], **latent}
    d["sac"] = {**d["sac"], **sac}
    if steps is not None:  # a longer (or shorter) run, evaluated at its end
        d["steps"] = d["eval_every"] = steps
    return TrainConfig.from_dict(d)


def who(partner: str, drift: bool) -> str:
    """The partner's name, or which biased human (drifting / first-wave)."""
    return partner if partner != "biased" else ("drifting" if drift else "first-wave")


def run(args: tuple, keep: str | None = None) -> tuple:
    """Train one job; its run folder goes to ``keep``/<config>-<partner>-<method>-s<seed>
    (its metrics.csv has every evaluation) when given, else to a temporary folder."""
    import torch

    torch.set_num_threads(1)
    from betrans.training import Trainer

    cfg = config(*args)
    name, method, seed, drift, _, partner, *_ = args
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(keep) / f"{name}-{who(partner, drift)}-{method}-s{seed}" if keep else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        hit = Trainer(cfg, out).run(progress=False)["eval_hit_rate"]
    return args, hit, time.perf_counter() - t0


def scripted(name: str, drift: bool, partner: str, experiment: str) -> str:
    from betrans.robots import hit_rate

    env = config(name, "sac", 0, drift, {}, partner, {}, None, experiment)
    env = env.env_config(humans="eval")
    rates = {r: hit_rate(env, r, 50) for r in ("oracle", "stay", "reactive", "random")}
    return "  ".join(f"{r} {v:.2f}" for r, v in rates.items())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", choices=[*METHODS, "all"], default="all")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--humans", nargs="+", choices=HUMANS, default=HUMANS)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--latent-opt", action="append", default=[], help="KEY=VALUE, latent methods")
    p.add_argument(
        "--sac", "--sac-opt", dest="sac_opt", action="append", default=[],
        help="KEY=VALUE, SAC of every method (as betrans train --sac)",
    )  # fmt: skip
    p.add_argument("--methods", nargs="+", default=None, help="only these of each configuration")
    p.add_argument("--steps", type=int, default=None, help="env steps (default: the test's)")
    p.add_argument(
        "--experiment",
        default="changing",
        help="the grid experiment of --config quick|paper (betrans reproduce --help)",
    )
    p.add_argument(
        "--partners",
        nargs="+",
        default=["biased"],
        help="who plays the human (betrans partners); --humans applies to biased only",
    )
    p.add_argument(
        "--keep",
        default=None,
        metavar="DIR",
        help="keep each run's folder under DIR (its metrics.csv has every evaluation)",
    )
    args = p.parse_args()
    latent, sac = {}, {}
    for opts, given in ((latent, args.latent_opt), (sac, args.sac_opt)):
        for kv in given:
            k, _, v = kv.partition("=")
            opts[k] = int(v) if v.lstrip("-").isdigit() else v
    chosen = {
        n: [m for m in ms if args.methods is None or m in args.methods] for n, ms in METHODS.items()
    }
    names = list(TESTS_CONFIGS) if args.config == "all" else [args.config]
    cases = [
        (pa, h) for pa in args.partners for h in (args.humans if pa == "biased" else HUMANS[:1])
    ]
    jobs = [
        (name, m, s, h == "drifting", latent, pa, sac, args.steps, args.experiment)
        for name in names
        for pa, h in cases
        for m in chosen[name]
        for s in args.seeds
    ]
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(args.workers) as ex:
        for job in as_completed([ex.submit(run, j, args.keep) for j in jobs]):
            results.append(job.result())
            (name, m, s, d, _, pa, *_), hit, wall = results[-1]
            n = f"{len(results)}/{len(jobs)}"
            print(f"  run {n}: {name} {who(pa, d)} {m} s{s}: {hit:.3f} ({wall:.0f} s)", flush=True)
    print(f"{len(jobs)} runs in {time.perf_counter() - t0:.0f} s with {args.workers} workers")
    results.sort(key=lambda r: jobs.index(r[0]))
    for name in names:
        for pa, h in cases:
            case = f"{h} human" if pa == "biased" else f"partner {pa}"
            what = f"{name} test config" if name in TESTS_CONFIGS else f"{name} {args.experiment}"
            rule = scripted(name, h == "drifting", pa, args.experiment)
            print(f"[{what}, {case}] scripted: {rule}")
            for m in chosen[name]:
                key = (name, m, h == "drifting", pa)
                hits = [hit for (n, mm, _, d, _, q, *_), hit, _ in results if (n, mm, d, q) == key]
                per = " ".join(f"{x:.3f}" for x in hits)
                print(f"  {m:>9}: {per}   mean {sum(hits) / len(hits):.3f}")


if __name__ == "__main__":
    main()
