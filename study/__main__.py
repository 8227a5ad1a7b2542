"""Command line of the study pipelines: ``python -m study <command> ...``.

Each command lives in its own module, which exposes ``add_arguments(parser)``
and ``run(args) -> int``. Modules are imported lazily so that ``--help`` is fast
and one broken pipeline never hides the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("study.simulation.command",
                 "run the five schemes of Table 1; regenerate Table 2, Figures 3-8, recording, report"),
    "figures": ("study.simulation.figures", "redraw Figures 3-8 from the parquet runs of a finished study"),
    "sensitivity": ("study.simulation.sensitivity", "rerun the study once per erratum/assumption alternative"),
    "experiment": ("study.experiment.command",
                   "run the hardware experiment on a rig (sim twin, serial board, or replay)"),
    "analyze-experiment": ("study.experiment.analysis", "recompute the experiment table and Figures 10-12 from logs"),
    "montecarlo": ("study.montecarlo", "Monte Carlo robustness study (local processes or Dask)"),
    "explain": ("study.explain.command",
                "fit the unreported settings (A1-A8, errata) to the paper's printed Table 2 (Optuna)"),
    "explain-planted": ("study.explain.planted",
                        "feed explain tables computed from readings inside its space: can it find them?"),
    "settings": ("study.settings.command", "print a pipeline's resolved settings (every default) or their JSON schema"),
}


def chosen_command(argv: list[str]) -> str | None:
    """The command ``argv`` names (its first word that is not an option; the top level has only ``-h``), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command; with ``only`` (a command name, or ``""`` for none), only that command's module
    is imported and its options added (every command is still listed, with its help line, for ``--help`` and for
    argparse's own "invalid choice" refusal): a run pays for the imports of its own pipeline, not of all nine."""
    from study.common.cli import HelpFormatter

    parser = argparse.ArgumentParser(
        prog="python -m study",
        description="softsmc study pipelines: reproduce the paper's simulation study and experiment.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        if only is not None and name != only:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            p.set_defaults(_missing=module_name)
            continue
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        words = sys.argv[1:] if argv is None else argv
        # imports the chosen command's module: seconds in which a Ctrl-C may arrive
        chosen = chosen_command(words)
        parser = build_parser(only=chosen if chosen in COMMANDS else "")  # "": none (top-level help, a typo)
        args = parser.parse_args(words)
        if args.command is None:
            parser.print_help()
            return 2
        if getattr(args, "_missing", None):
            print(f"error: command {args.command!r} is not implemented yet ({args._missing})", file=sys.stderr)
            return 2
        from study.common.cli import run_main
        from study.common.io import StudyError
    except KeyboardInterrupt:
        return interrupted_at_start()
    return run_main(lambda: args._run(args), (StudyError,), exiting=argv is None)


def interrupted_at_start() -> int:
    """A Ctrl-C during the start-up imports (I01): one line and exit 130, no traceback; nothing was written yet."""
    print("interrupted (SIGINT) while starting: nothing was written", file=sys.stderr)
    return 130


if __name__ == "__main__":
    sys.exit(main())
