"""One settings layer for every pipeline: pydantic schemas derived from the library's dataclasses,
one ``--set`` parser, unknown keys rejected everywhere, one-line errors naming key, bound and unit.

- :mod:`study.settings.engine`: the engine (sections from dataclasses, ``--set``, errors, JSON schema);
- :mod:`study.settings.simulation`: ``simulation.toml`` (simulate, sensitivity);
- :mod:`study.settings.montecarlo`: ``montecarlo.toml`` (:class:`MonteCarloSettings`, ``python -m study montecarlo``);
- :mod:`study.settings.experiment`: ``experiment.toml`` and ``twin.toml`` (the rig: frozen pydantic dataclasses with
  their TOML table layout, checked by this engine and worded by its one error formatter).
"""

from study.settings.engine import (
    STRICT,
    Section,
    apply_sets,
    attribute_docs,
    bound_text,
    check,
    describe,
    json_schema,
    library_error,
    section_from,
    set_origin,
    setting,
    split_set,
)


def __getattr__(name: str):
    """:class:`MonteCarloSettings` on first use: the other pipelines (``simulate``) do not import its models."""
    if name == "MonteCarloSettings":
        from study.settings.montecarlo import MonteCarloSettings

        return MonteCarloSettings
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["STRICT", "MonteCarloSettings", "Section", "apply_sets", "attribute_docs", "bound_text", "check", "describe",
           "json_schema", "library_error", "section_from", "set_origin", "setting", "split_set"]
