"""Figures 3-8 of the paper, drawn from the parquet run tables alone.

``python -m study figures --from results/simulation`` redraws them without simulating.
Full-horizon curves plot every ``output.figure_stride``-th recorded sample (200 Hz by
default, which keeps drawing fast); the zoomed insets use every recorded sample. Each
scheme has the colour of its :class:`softsmc.schemes.SchemeSpec`, as in the recording.
A diverged scheme's curves stop where it diverged (marked with x), and the y range is
set by the schemes that did not diverge.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from study.common.errors import StudyError  # noqa: E402

RAD2DEG = 180.0 / math.pi
#: settings that make drawing cheaper without changing a pixel (issue 24): the axes titles at the top of their
#: axes (where matplotlib's automatic placement puts them here, nothing being above the axes) instead of placed
#: by measuring every tick label at each draw
FAST = {"axes.titley": 1.0}
#: zlib level of the PNG files: the same pixels as the default 6, in about half the encoding time
PNG_LEVEL = 1
FIGURES = ("fig3_pressure", "fig4_pressure_insets", "fig5_surfaces", "fig6_position",
           "fig7_hosm_ftsm", "fig8_velocity")  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--from", dest="source", default="results/simulation",
                   help="folder of a finished study (holds runs/)")
    p.add_argument("--out", default=None,
                   help="figure folder (default <from>/figures). Replaced atomically if empty or written by this "
                        "package; refused if it holds other files, or is, contains or lies inside <from>/runs")


def run(args) -> int:
    from study.common.io import atomic_dir, check_out
    from study.simulation.tables import load_runs, table2

    source = Path(args.source)
    out = check_out(args.out or source / "figures", inputs=[source / "runs"], within=source)
    if args.out and Path(args.out).expanduser().resolve() == source.expanduser().resolve():
        raise StudyError(f"--out {out} is the --from folder; figures go into a folder of their own "
                         "(default <from>/figures)")
    runs, refinement, cfg, stats = load_runs(args.source)
    t2 = table2(runs, refinement, cfg, stats)
    with atomic_dir(out, command="python -m study figures", inputs=[source / "runs"], within=source) as tmp:
        paths = draw_all(runs, tmp, cfg, t2)
    print(f"wrote {out}/: " + ", ".join(p.name for p in paths))
    return 0


class _Style:
    def __init__(self, runs: dict[str, pd.DataFrame], study_config: dict, t2: pd.DataFrame | None,
                 looks: dict[str, dict[str, str]]):
        self.looks = looks
        o = study_config["output"]
        self.size = (o["figure_width_px"] / o["figure_dpi"], o["figure_height_px"] / o["figure_dpi"])
        self.dpi = o["figure_dpi"]
        self.stride = o["figure_stride"]
        self.runs = runs
        self.T = study_config["simulation"]["T"]
        self.diverged: dict[str, float] = {}
        self.reaching: dict[str, float] = {}
        if t2 is not None:
            for _, r in t2.iterrows():
                if r["diverged"]:
                    self.diverged[r["scheme"]] = float(r["t_diverged_s"])
                self.reaching[r["scheme"]] = float(r["reaching_time_s"])

    def figure(self, title: str) -> Figure:
        # fixed margins: constrained layout would cost a third of the drawing time
        fig = Figure(figsize=self.size, dpi=self.dpi)
        fig.subplots_adjust(left=0.06, right=0.985, bottom=0.065, top=0.92, hspace=0.28, wspace=0.14)
        fig.suptitle(title, fontsize=14)
        return fig

    def label(self, scheme: str) -> str:
        lab = self.looks[scheme]["label"]
        if scheme in self.diverged:
            lab += f" (diverged at t = {self.diverged[scheme]:.3g} s)"
        return lab


def _window(df: pd.DataFrame, lo: float | None, hi: float | None, stride: int) -> pd.DataFrame:
    if lo is None:
        return df.iloc[::stride]
    t = df["t"].to_numpy()
    return df[(t >= lo) & (t <= hi)]


def _plot_schemes(ax, st: _Style, y: str, scale: float = 1.0, window=(None, None), schemes=None) -> None:
    """One curve per scheme of column ``y`` times ``scale``; y range from the schemes that did not diverge."""
    lo, hi = window
    keep = []
    for scheme in schemes or st.runs:
        df = _window(st.runs[scheme], lo, hi, st.stride)
        if df.empty:
            continue
        color = st.looks[scheme]["color"]
        vals = df[y].to_numpy() * scale
        ax.plot(df["t"].to_numpy(), vals, color=color, lw=1.2, label=st.label(scheme))
        if scheme in st.diverged:
            ax.plot(df["t"].iloc[-1], vals[-1], "x", color=color, ms=10, mew=2)
        else:
            keep.append(vals[np.isfinite(vals)])
    if keep and any(k.size for k in keep) and len(keep) < len(schemes or st.runs):
        v = np.concatenate(keep)
        pad = 0.05 * (v.max() - v.min() or 1.0)
        ax.set_ylim(v.min() - pad, v.max() + pad)
    if lo is not None:
        ax.set_xlim(lo, hi)
    ax.grid(True, alpha=0.3)


def _reference(ax, st: _Style, y: str, scale: float = 1.0, window=(None, None), label="reference") -> None:
    if not st.runs:
        return
    df = max(st.runs.values(), key=len)  # the reference is the same in every run; take the longest
    df = _window(df, *window, st.stride)
    ax.plot(df["t"].to_numpy(), df[y].to_numpy() * scale, "k--", lw=1.2, label=label)


def _inset(ax, st: _Style, window, draw, where=(0.55, 0.55, 0.42, 0.4)) -> None:
    """A zoomed inset over ``window`` (s), if the runs reach into it."""
    lo, hi = window
    if lo >= st.T:
        return
    hi = min(hi, st.T)
    ins = ax.inset_axes(list(where))
    draw(ins, (lo, hi))
    ins.set_title(f"t ∈ [{lo:g}, {hi:g}] s", fontsize=9)
    ins.tick_params(labelsize=8)
    ax.indicate_inset_zoom(ins, edgecolor="0.4")


def fig3(st: _Style) -> Figure:
    fig = st.figure("Fig. 3  Control input pressure of the five schemes")
    ftsm = "hosm-ftsm" in st.runs
    axes = fig.subplots(2 if ftsm else 1, 1, squeeze=False)[:, 0]
    _plot_schemes(axes[0], st, "p", 1e-3)
    axes[0].set_title("(a) all schemes")
    axes[0].legend(loc="upper right")
    if ftsm:
        _plot_schemes(axes[1], st, "p", 1e-3, schemes=["hosm-ftsm"])
        axes[1].set_title("(b) HOSM+FTSM")
        axes[1].legend(loc="upper right")
    for ax in axes:
        ax.set_ylabel("pressure p (kPa)")
    axes[-1].set_xlabel("t (s)")
    return fig


def fig4(st: _Style) -> Figure:
    fig = st.figure("Fig. 4  Insets of the input pressure")
    axes = fig.subplots(1, 2)
    for ax, (lo, hi), tag in zip(axes, [(0.0, 10.0), (28.0, 35.0)], "ab", strict=True):
        hi = min(hi, st.T)
        if lo < st.T:
            _plot_schemes(ax, st, "p", 1e-3, window=(lo, hi))
        ax.set_title(f"({tag}) t ∈ [{lo:g}, {hi:g}] s")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("pressure p (kPa)")
    axes[0].legend(loc="best")
    return fig


def fig5(st: _Style) -> Figure:
    fig = st.figure("Fig. 5  Sliding surfaces (each in its own unit; dashed: reaching time, A6)")
    schemes = list(st.runs)
    axes = fig.subplots(len(schemes), 2, squeeze=False, sharex="col")
    zoom = (0.0, min(10.0, st.T))
    for i, scheme in enumerate(schemes):
        for j, window in enumerate([(None, None), zoom]):
            ax = axes[i, j]
            _plot_schemes(ax, st, "s", window=window, schemes=[scheme])
            tr = st.reaching.get(scheme, math.nan)
            if np.isfinite(tr):
                ax.axvline(tr, color="k", ls="--", lw=1)
            if j == 0:
                unit = st.looks[scheme]["surface_unit"]
                ax.set_ylabel(f"s ({unit})")
                ax.legend(loc="upper right", fontsize=9)
    axes[0, 0].set_title("(a) whole run")
    axes[0, 1].set_title(f"(b) t ∈ [0, {zoom[1]:g}] s")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    return fig


def _tracking(st: _Style, title: str, y: str, yd: str, err: str, scale: float, unit: str, err_unit: str,
              schemes=None, insets=((0.0, 3.5), (40.0, 44.0)), inset_a_where=(0.2, 0.06, 0.28, 0.4)) -> Figure:
    """Tracking (a) and error (b) with zoomed insets; ``inset_a_where`` puts (a)'s inset
    (axes fractions x, y, width, height) where the reference leaves room."""
    fig = st.figure(title)
    ax_a, ax_b = fig.subplots(2, 1, sharex=True)

    def draw_a(ax, window=(None, None)):
        _reference(ax, st, yd, scale, window, label="desired")
        _plot_schemes(ax, st, y, scale, window=window, schemes=schemes)

    def draw_b(ax, window=(None, None)):
        _plot_schemes(ax, st, err, RAD2DEG, window=window, schemes=schemes)
        ax.axhline(0.0, color="k", lw=0.6)

    draw_a(ax_a)
    draw_b(ax_b)
    if insets[0] is not None:
        _inset(ax_a, st, insets[0], draw_a, where=inset_a_where)
    if insets[1] is not None:
        _inset(ax_b, st, insets[1], draw_b, where=(0.58, 0.5, 0.4, 0.45))
    ax_a.set_ylabel(unit)
    ax_b.set_ylabel(err_unit)
    ax_b.set_xlabel("t (s)")
    ax_a.set_title("(a) tracking")
    ax_b.set_title("(b) tracking error")
    ax_a.legend(loc="upper left", fontsize=9)
    return fig


def fig6(st: _Style) -> Figure:
    # inset below the crest of q_d (t = 8-24 s, where q > 0.8 rad)
    return _tracking(st, "Fig. 6  Position tracking and errors", "q", "qd", "err_q", 1.0,
                     "bending angle q (rad)", "q - q_d (deg)")


def fig7(st: _Style) -> Figure:
    if "hosm-ftsm" not in st.runs:
        fig = st.figure("Fig. 7  HOSM+FTSM (not run)")
        fig.text(0.5, 0.5, "HOSM+FTSM is not among the schemes of this study", ha="center")
        return fig
    return _tracking(st, "Fig. 7  HOSM+FTSM: tracking (a) and error (b)", "q", "qd", "err_q", 1.0,
                     "bending angle q (rad)", "q - q_d (deg)", schemes=["hosm-ftsm"], insets=((0.0, 3.5), None))


def fig8(st: _Style) -> Figure:
    # inset above the trough of q_d' (t = 15-33 s, where q_d' < 5 deg/s)
    return _tracking(st, "Fig. 8  Velocity tracking and errors", "qdot", "qd_dot", "err_qdot", RAD2DEG,
                     "velocity q' (deg/s)", "q' - q_d' (deg/s)", insets=((0.0, 3.5), (40.0, 44.0)),
                     inset_a_where=(0.33, 0.55, 0.28, 0.36))


#: the columns the figures plot; a run where one holds no finite value would be drawn as an empty curve
PLOTTED = ("q", "qd", "qdot", "p")


def empty_curves(runs: dict[str, pd.DataFrame], diverged: dict[str, float]) -> list[str]:
    """One line per plotted column a run holds no finite value of, or holds NaN in before it diverged (G09: a run
    whose q was all NaN was plotted, with no word, as a missing curve)."""
    notes = []
    for scheme, df in runs.items():
        for col in PLOTTED:
            if col not in df:
                continue
            v = df[col].to_numpy(dtype=float)
            bad = ~np.isfinite(v)
            if bad.all():
                notes.append(f"{scheme}: column {col!r} holds no finite value ({len(v)} samples): its curves are "
                             "missing from the figures")
            elif bad.any() and scheme not in diverged:
                first = float(df["t"].to_numpy()[np.flatnonzero(bad)[0]]) if "t" in df else math.nan
                notes.append(f"{scheme}: column {col!r} is not finite in {int(bad.sum())} of {len(v)} samples "
                             f"(first at t = {first:.4g} s) though the run did not diverge: gaps in its curves")
    return notes


def draw_all(runs: dict[str, pd.DataFrame], out: str | Path, study_config: dict,
             t2: pd.DataFrame | None = None, looks: dict[str, dict[str, str]] | None = None) -> list[Path]:
    """Draw Figures 3-8 into ``out`` as PNG files of the configured size; returns the paths. ``looks``: each
    scheme's label, colour and surface unit (:func:`study.simulation.drawing.looks`, from the registry if not
    given: the figure child gets them from its parent)."""
    from study.simulation.drawing import looks as registry_looks

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    st = _Style(runs, study_config, t2, looks if looks is not None else registry_looks(runs))
    for note in empty_curves(runs, st.diverged):
        print(f"warning: {note}", file=sys.stderr)
    paths = []
    with matplotlib.rc_context(FAST):
        for name, fn in zip(FIGURES, (fig3, fig4, fig5, fig6, fig7, fig8), strict=True):
            fig = fn(st)
            path = out / f"{name}.png"
            fig.savefig(path, dpi=st.dpi, pil_kwargs={"compress_level": PNG_LEVEL})
            paths.append(path)
    return paths
