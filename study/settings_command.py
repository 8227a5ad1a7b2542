"""``python -m study settings``: print a pipeline's resolved settings, or their JSON schema.

The resolved settings show every default (the config files state only what differs);
the schema carries each key's type, bound, unit and one-line doc. This command reads
the pipelines' loaders, so it lives beside them, not in the :mod:`study.settings` service.
"""

from __future__ import annotations

import dataclasses
import json

PIPELINES = ("simulation", "montecarlo", "experiment", "twin")


def add_arguments(p) -> None:
    p.add_argument("--pipeline", choices=PIPELINES, default="simulation", help="whose settings")
    p.add_argument("--config", default=None, help="settings file (default: the pipeline's data/configs/*.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, as on the pipeline's own command line")
    p.add_argument("--json-schema", action="store_true", help="print the JSON schema instead")


def schema(pipeline: str) -> dict:
    from pydantic import TypeAdapter

    from study.settings.engine import json_schema

    if pipeline == "simulation":
        from study.settings.simulation import StudySettings

        return json_schema(StudySettings)
    if pipeline == "montecarlo":
        from study.settings.montecarlo import MonteCarloSettings

        return json_schema(MonteCarloSettings)
    from study.rig import config as rc

    return TypeAdapter(rc.ExperimentConfig if pipeline == "experiment" else rc.TwinConfig).json_schema()


def resolved(pipeline: str, path: str | None, sets: list[str]) -> dict:
    if pipeline == "simulation":
        from study import config

        cfg = config.load(path, sets)
        return {"source": cfg.source, **cfg.data}
    if pipeline == "montecarlo":
        from study.montecarlo.config import load_config

        return dataclasses.asdict(load_config(path, sets))
    from study.rig import config as rc

    cfg = rc.load_experiment(path, sets) if pipeline == "experiment" else rc.load_twin(path, sets)
    return dataclasses.asdict(cfg)


def run(args) -> int:
    out = schema(args.pipeline) if args.json_schema else resolved(args.pipeline, args.config, args.sets)
    print(json.dumps(out, indent=2, sort_keys=not args.json_schema, default=str))
    return 0
