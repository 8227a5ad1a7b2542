"""``python -m study settings``: print a pipeline's resolved settings, or their JSON schema.

The resolved settings show every default (the config files state only what differs), one
``key = value  # doc (unit) [range]`` line each, grouped by table; ``--json`` prints them as
bare JSON for programs, ``--json-schema`` the schema (type, bound, unit and one-line doc of
every key). This command reads
the pipelines' loaders, so it lives beside them, not in the :mod:`study.settings` service.
"""

from __future__ import annotations

import dataclasses
import json

PIPELINES = ("simulation", "montecarlo", "experiment", "twin", "explain")


def add_arguments(p) -> None:
    p.add_argument("--pipeline", choices=PIPELINES, default="simulation", help="whose settings")
    p.add_argument("--config", default=None, help="settings file (default: the pipeline's data/configs/*.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, as on the pipeline's own command line")
    p.add_argument("--json", action="store_true", help="print the resolved settings as bare JSON (for programs)")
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
    if pipeline == "explain":
        from study.settings.explain import SpaceFile

        return json_schema(SpaceFile)
    from study.settings import experiment as rc

    return TypeAdapter(rc.ExperimentConfig if pipeline == "experiment" else rc.TwinConfig).json_schema()


def resolved(pipeline: str, path: str | None, sets: list[str]) -> dict:
    if pipeline == "simulation":
        from study.simulation import config

        cfg = config.load(path, sets)
        return {"source": cfg.source, **cfg.data}
    if pipeline == "montecarlo":
        from study.montecarlo.config import load_config

        return dataclasses.asdict(load_config(path, sets))
    if pipeline == "explain":
        from study.explain import space

        return space.resolved(path, sets)
    from study.settings import experiment as rc

    cfg = rc.load_experiment(path, sets) if pipeline == "experiment" else rc.load_twin(path, sets)
    return dataclasses.asdict(cfg)


def run(args) -> int:
    if args.json_schema:
        print(json.dumps(schema(args.pipeline), indent=2, default=str))
    elif getattr(args, "json", False):
        print(json.dumps(resolved(args.pipeline, args.config, args.sets), indent=2, sort_keys=True, default=str))
    else:
        print("\n".join(annotated(resolved(args.pipeline, args.config, args.sets), schema(args.pipeline))))
    return 0


def annotated(values: dict, sch: dict) -> list[str]:
    """``key = value  # doc (unit) [range]`` lines of resolved settings, tables as ``[a.b]`` headers; the doc,
    unit and range come from the JSON schema ``sch``."""
    defs = sch.get("$defs", {})

    def node(n: dict, value=None) -> dict:
        while "$ref" in n:
            n = defs[n["$ref"].split("/")[-1]]
        if "oneOf" in n and isinstance(value, dict):  # a tagged union: the member whose tag the value holds
            tag = n.get("discriminator", {}).get("mapping", {}).get(str(value.get("kind")))
            if tag:
                return node({"$ref": tag})
        for alt in n.get("anyOf", []):
            alt = node(alt)
            if alt.get("type") != "null":
                return {**alt, **{k: v for k, v in n.items() if k != "anyOf"}}
        return n

    def note(n: dict) -> str:
        doc = n.get("description") or n.get("doc") or ""
        lo = ("[" + _num(n["minimum"])) if "minimum" in n else ("(" + _num(n["exclusiveMinimum"])) \
            if "exclusiveMinimum" in n else None
        hi = (_num(n["maximum"]) + "]") if "maximum" in n else (_num(n["exclusiveMaximum"]) + ")") \
            if "exclusiveMaximum" in n else None
        if lo and hi:
            rng = f" {lo}, {hi}"
        elif lo:
            rng = f" {'>=' if lo[0] == '[' else '>'} {lo[1:]}"
        elif hi:
            rng = f" {'<=' if hi[-1] == ']' else '<'} {hi[:-1]}"
        else:
            rng = ""
        if "enum" in n:
            rng = f" one of {n['enum']}"
        text = f"{doc}{rng}".strip()
        return f"  # {text}" if text else ""

    lines: list[str] = []

    def walk(vals: dict, props: dict, path: tuple[str, ...], items: dict | None = None) -> None:
        """``items``: the schema of every key of a table of tables (``[params.NAME]``)."""
        items = items or {}
        scalars = [(k, v) for k, v in vals.items() if not isinstance(v, dict)]
        tables = [(k, v) for k, v in vals.items() if isinstance(v, dict)]
        if scalars and path:
            lines.append(f"\n[{'.'.join(path)}]")
        width = max((len(k) for k, _ in scalars), default=0)
        for k, v in scalars:
            n = node(props.get(k, {}))
            lines.append(f"{k.ljust(width)} = {json.dumps(v, default=str)}{note(n)}")
        for k, v in tables:
            n = node(props.get(k, items), v)
            extra = n.get("additionalProperties")
            walk(v, n.get("properties", {}), (*path, k), extra if isinstance(extra, dict) else None)

    walk(values, node(sch).get("properties", {}), ())
    return lines


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)
