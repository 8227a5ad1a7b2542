"""``python -m study.settings [--pipeline simulation|experiment|twin] [--config FILE] [--set KEY=VALUE ...]
[--json-schema]``: print a pipeline's resolved settings (JSON), or its JSON schema with the one-line docs."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from study.io import StudyError


def schema(pipeline: str) -> dict:
    from pydantic import TypeAdapter

    if pipeline == "simulation":
        from study.settings.engine import json_schema
        from study.settings.simulation import StudySettings

        return json_schema(StudySettings)
    from study.rig import config as rc

    return TypeAdapter(rc.ExperimentConfig if pipeline == "experiment" else rc.TwinConfig).json_schema()


def resolved(pipeline: str, path: str | None, sets: list[str]) -> dict:
    if pipeline == "simulation":
        from study import config

        cfg = config.load(path, sets)
        return {"source": cfg.source, **cfg.data}
    from study.rig import config as rc

    cfg = rc.load_experiment(path, sets) if pipeline == "experiment" else rc.load_twin(path, sets)
    return dataclasses.asdict(cfg)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m study.settings", description=__doc__)
    p.add_argument("--pipeline", choices=("simulation", "experiment", "twin"), default="simulation")
    p.add_argument("--config", default=None, help="settings file (default: the pipeline's data/configs/*.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json-schema", action="store_true", help="print the JSON schema instead")
    args = p.parse_args(argv)
    try:
        out = schema(args.pipeline) if args.json_schema else resolved(args.pipeline, args.config, args.sets)
    except StudyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(out, indent=2, sort_keys=not args.json_schema))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
