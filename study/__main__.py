"""Command line of the study pipelines: ``python -m study <command> ...``.

Each command lives in its own module, which exposes ``add_arguments(parser)``
and ``run(args) -> int``. Modules are imported lazily so that ``--help`` is fast
and one broken pipeline never hides the others.
"""

from __future__ import annotations

import argparse
import importlib
import os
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


#: commands that fork a helper before their module's imports, on the real command line only: command -> (module,
#: fork function, discard function), a module that imports only the standard library (issue 24: the figure child
#: of ``simulate`` imports matplotlib while the parent imports numba and pandas)
EARLY: dict[str, tuple[str, str, str]] = {
    "simulate": ("study.simulation.drawing", "fork_early", "discard_early"),
}

#: commands run with one OpenBLAS thread (set before numpy is imported, unless the caller set it): their linear
#: algebra is a few tiny fits, and the idle worker threads OpenBLAS starts (numpy's and scipy's, one per core)
#: spin; in ``simulate`` one thread saved 0.5 of 8.6 CPU seconds and 0.2 s of wall time (medians of 5 runs each way,
#: alternated, Dec 24; issue 24)
ONE_BLAS_THREAD = ("simulate",)

#: the commands that take ``--plugin PATH.py``: a user's module registering its own parts and schemes
PLUGIN_COMMANDS = ("simulate", "montecarlo", "explain", "experiment", "settings")


def _add_plugin_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plugin", action="append", default=[], metavar="PATH.py",
                        help="load a Python file that registers parts, schemes and gains (softsmc.register, "
                             "docs/architecture.md 'Adding your own controller') before the run; repeatable")


def load_plugins(paths: list[str]) -> None:
    """Load each ``--plugin`` file (:func:`softsmc.load_plugin`); any failure is one StudyError line."""
    if not paths:
        return
    import softsmc
    from study.common.io import StudyError

    for path in paths:
        try:
            softsmc.load_plugin(path)
        except ValueError as exc:
            raise StudyError(f"--plugin: {exc}") from None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line; ``only``: import and set up that command's module alone (the others get their
    one-line help, which is all ``python -m study --help`` shows: a run pays for its own pipeline's imports,
    not for matplotlib, scipy.optimize, optuna or the rig's). None: every command's (``""``: none)."""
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
        if name in PLUGIN_COMMANDS:
            _add_plugin_argument(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    command = command_of(sys.argv[1:] if argv is None else argv)
    if command in ONE_BLAS_THREAD and "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    early = _early_helper(command, sys.argv[1:]) if argv is None else None
    try:
        return _main(argv, command)
    finally:
        if early is not None:  # a helper the command did not take (it failed to parse, or stopped before)
            getattr(early, EARLY[command][2])()


def _early_helper(command: str, argv: list[str]):
    """Fork the helper of ``command`` (:data:`EARLY`) unless only its help is asked for; its module, or None."""
    if command not in EARLY or any(a in ("-h", "--help") for a in argv):
        return None
    module_name, fork, _ = EARLY[command]
    module = importlib.import_module(module_name)
    getattr(module, fork)()
    return module


def _main(argv: list[str] | None, command: str) -> int:
    try:
        # imports the command's module (seconds in which a Ctrl-C may arrive), not the other commands'
        parser = build_parser(only=command)
        args = parser.parse_args(argv)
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

    def run() -> int:
        load_plugins(getattr(args, "plugin", []))
        return args._run(args)

    return run_main(run, (StudyError,), exiting=argv is None)


def command_of(argv: list[str]) -> str:
    """The command an argument list names (its first word that is not an option), "" for none or an unknown one."""
    word = next((a for a in argv if not a.startswith("-")), "")
    return word if word in COMMANDS else ""


def interrupted_at_start() -> int:
    """A Ctrl-C during the start-up imports (I01): one line and exit 130, no traceback; nothing was written yet."""
    print("interrupted (SIGINT) while starting: nothing was written", file=sys.stderr)
    return 130


if __name__ == "__main__":
    sys.exit(main())
