"""Figures 3-8 of ``python -m study simulate`` in a forked child: :class:`FigureChild`.

The child is a :class:`study.common.forked.Forked` with deferred arguments: it imports matplotlib and pandas
(:mod:`study.simulation.figures`) while the parent works, then draws as soon as :meth:`FigureChild.send` gives
it the study's own runs (the ablations and the refinement runs still going). It needs nothing of the
parent's registry: the parent sends, beside the plotted columns, the rows of Table 2 the figures mark
(divergence, reaching time) and each scheme's label, colour and surface unit.

**Forked at start-up** (issue 24): on the real command line (``python -m study simulate``, not a test calling
``main([...])``), ``study.__main__`` calls :func:`fork_early` before anything heavy is imported, so that the
child's imports run on the second core while the parent imports numba and pandas, loads the compiled loop
and reads the configuration: about a second in which the parent alone works. :meth:`FigureChild.take` hands
that child to the command (or forks one there, in any other caller), and :func:`discard_early` kills a child
no command took (a command line that failed to parse). This module imports only the standard library, so
that forking it costs nothing.
"""

from __future__ import annotations

from pathlib import Path

#: the run-table columns the child gets: those Figures 3-8 plot (:mod:`study.simulation.figures`)
FIGURE_COLUMNS = ("t", "p", "s", "q", "qd", "qdot", "qd_dot", "err_q", "err_qdot")

_early: list[FigureChild] = []


def _draw(frames, marks, looks, folder: Path, study_config: dict) -> None:
    """In the child: Figures 3-8 into ``folder`` (matplotlib is imported here, never in the parent)."""
    from study.simulation import figures

    figures.draw_all(frames, folder, study_config, marks, looks=looks)


def _prepare() -> None:
    """The child's imports (matplotlib, pandas), done while the parent simulates."""
    import study.simulation.figures  # noqa: F401


class FigureChild:
    """Figures 3-8 in a forked child, forked before the runs start; see the module docstring."""

    def __init__(self) -> None:
        from study.common.forked import Forked

        self.job = Forked("Figures 3-8", _draw, deferred=True, prepare=_prepare)

    @classmethod
    def take(cls) -> FigureChild:
        """The child :func:`fork_early` forked for this command, or a new one."""
        return _early.pop() if _early else cls()

    def send(self, folder: Path, study_config: dict, runs: dict) -> None:
        """Draw ``runs`` (scheme -> (run table, metadata), the study's schemes in order) into ``folder/figures``:
        the child gets their plotted columns, the rows of Table 2 that come from the runs alone
        (:func:`study.simulation.tables.run_rows`) and the schemes' :func:`looks`."""
        from study.simulation import tables

        frames = {s: df for s, (df, _) in runs.items()}
        marks = tables.run_rows(frames, study_config, {s: meta["stats"] for s, (_, meta) in runs.items()})
        plotted = {s: df[[c for c in df.columns if c in FIGURE_COLUMNS]] for s, df in frames.items()}
        self.job.send(plotted, marks, looks(frames), Path(folder) / "figures", study_config)

    def __enter__(self) -> FigureChild:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.job.__exit__(exc_type, exc, tb)


def looks(schemes) -> dict[str, dict[str, str]]:
    """Each scheme's label, colour and surface unit (:class:`softsmc.schemes.SchemeSpec`), as the figures show them."""
    import softsmc

    return {s: {"label": (spec := softsmc.get_scheme(s)).label, "color": spec.color, "surface_unit": spec.surface_unit}
            for s in schemes}


def fork_early() -> None:
    """Fork the figure child of the command about to run (``study.__main__``, before the command's imports)."""
    if not _early:
        _early.append(FigureChild())


def discard_early() -> None:
    """Kill a child :func:`fork_early` forked that no command took (it leaves no file behind)."""
    while _early:
        _early.pop().job.kill()
