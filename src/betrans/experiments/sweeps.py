"""A sweep (``betrans sweep``): the cartesian product of parameter values x methods x seeds
as the grid's runs, each parameter a TrainConfig field, a co-pass option, or ``sac.``,
``latent.`` or ``partner.`` and an option of theirs."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from betrans import methods as registry
from betrans import partners
from betrans.envs.config import HUMAN_KEYS, CoPassConfig
from betrans.experiments.presets import PROFILES, RunSpec, make_config
from betrans.options import option_table, parse_value
from betrans.rundir import config_key
from betrans.training import ENV_SET_DIRECTLY, TrainConfig


def sweep_specs(
    params: list[str],
    methods: list[str],
    seeds: list[int],
    profile: str,
    base: dict[str, Any],
    name: str,
    out: Path,
    partner: str | None = None,
) -> list[RunSpec]:
    """The runs of sweep ``name`` under ``out / name``: one per combination of the values of
    ``params`` (``"KEY=V1,V2,..."``, each value as JSON where it parses), method and seed, on
    ``profile``'s settings with ``base`` over them (``preset``, ``steps``, ...), in a variant
    folder named by the combination (``default`` without params). ``partner``: the human's
    (None: TrainConfig's) whose options ``partner.KEY`` names. A combination that gives a
    method the same config as another (``latent.kind`` for sac) runs once."""
    bad = [m for m in methods if m not in registry.names()]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; known: {registry.names()}")
    # the same field tables as `betrans train` (betrans.options)
    train_fields = {
        k
        for k, o in option_table(TrainConfig).items()
        if not (o.nested or o.is_dict) and k not in ("method", "seed", "experiment")
    }
    env_fields = set(option_table(CoPassConfig)) - set(ENV_SET_DIRECTLY)
    partner = partner or TrainConfig.partner
    env_fields |= set(HUMAN_KEYS) & set(partners.option_table(partner))  # as before 0.3.0
    tables = {
        "sac": set(option_table(option_table(TrainConfig)["sac"].type)),
        "env": env_fields,
        "latent": {k for m in methods for k in registry.get(m).option_table()},
        "partner": set(partners.option_table(partner)),
    }
    what = {
        "sac": "SAC option",
        "env": "co-pass option",
        "latent": f"latent option of {methods}",
        "partner": f"option of partner {partner!r}",
    }
    axes: list[tuple[str, list[Any]]] = []
    for text in params:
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
        parsed = [parse_value(v.strip()) for v in values.split(",") if v.strip()]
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
    settings = PROFILES[profile]
    root = out / name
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
        for method in methods:
            for seed in seeds:
                cfg = make_config(settings, method, seed, over, name)
                same = config_key(cfg.to_dict())
                if same not in seen:
                    seen.add(same)
                    specs.append(RunSpec(cfg, root / variant, name, variant))
    return specs
