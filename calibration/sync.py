"""Camera/sensor clock synchronisation: offset plus optional drift.

Convention: a sensor timestamp maps to the camera clock as
``t_camera = offset_s + (1 + drift) * t_sensor``.

* ``led``: edges of an LED (or trigger) seen in the video (``led`` column of the
  angles CSV) matched to the ``led`` column of the sensor log; offset and drift by
  least squares over the matched edges.
* ``xcorr``: cross-correlation of the time derivatives of angle and voltage
  (resampled to a common grid and smoothed), peak refined by a parabola; for long
  recordings, local lags in several windows give the drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import correlate, correlation_lags

from .errors import CalibrationError
from .gates import GateLog

CONVENTION = "t_camera = offset_s + (1 + drift) * t_sensor"


@dataclass(frozen=True)
class SyncSettings:
    """Settings of the clock synchronisation.

    Attributes
    ----------
    method : {"auto", "led", "xcorr", "fixed"}
        ``auto`` uses ``led`` when both files have an ``led`` column, else ``xcorr``.
        ``fixed`` uses ``offset_s`` and ``drift`` as given.
    max_offset_s : float
        Largest clock offset searched (s).
    grid_hz : float
        Resampling rate of the cross-correlation (Hz).
    smooth_s : float
        Gaussian smoothing of the derivatives, sigma (s).
    drift : bool or None
        Estimate drift; ``None`` estimates it when the overlap is at least ``drift_min_s``.
    drift_min_s : float
        Shortest overlap for automatic drift estimation (s).
    windows : int
        Number of windows for the drift estimate (xcorr).
    offset_s, drift_value : float
        Offset (s) and drift (dimensionless) for ``method="fixed"``.
    min_score : float
        Smallest credible xcorr peak (overlap-normalised correlation of the standardised
        derivatives). The right session scored 1.03-1.14 on synthetic sessions, another
        session's angles 0.22-0.72; below this the sync is refused.
    min_overlap : float
        Smallest share of the sensor log's span that the synchronised video must cover
        (xcorr and led). A short stretch of video matches some stretch of a long log by
        chance: 37 of 360 frames (10 %) synced at -11.69 s against a true -0.84 s, while
        45 % of a 5.4 s session still synced within 3 ms. The committed session covers
        0.89 of its log.
    """

    method: str = "auto"
    max_offset_s: float = 30.0
    grid_hz: float = 500.0
    smooth_s: float = 0.03
    drift: bool | None = None
    drift_min_s: float = 60.0
    windows: int = 4
    offset_s: float = 0.0
    drift_value: float = 0.0
    min_score: float = 0.8
    min_overlap: float = 0.25


@dataclass(frozen=True)
class SyncResult:
    """Clock mapping found by :func:`sync_clocks`.

    Attributes
    ----------
    offset_s : float
        Camera time at sensor time zero (s).
    drift : float
        Relative rate difference of the clocks (dimensionless; 1e-6 = 1 ppm).
    method : str
        ``led``, ``xcorr`` or ``fixed``.
    score : float
        Peak normalised correlation (xcorr), or RMS edge residual in s (led).
    n_edges : int
        Matched LED edges (led only).
    overlap : float
        Share of the sensor log's span that the video covers after the sync (0-1; NaN for ``fixed``).
    """

    offset_s: float
    drift: float
    method: str
    score: float = float("nan")
    n_edges: int = 0
    overlap: float = float("nan")

    def to_camera(self, t_sensor: np.ndarray) -> np.ndarray:
        """Map sensor timestamps (s) to the camera clock (s)."""
        return self.offset_s + (1.0 + self.drift) * np.asarray(t_sensor, dtype=float)

    def to_dict(self) -> dict:
        return {"method": self.method, "offset_s": self.offset_s, "drift": self.drift,
                "score": self.score, "n_edges": self.n_edges, "overlap": self.overlap, "convention": CONVENTION}


def overlap_share(res: SyncResult, ta: np.ndarray, ts: np.ndarray) -> float:
    """Share (0-1) of the sensor log's span [ts0, ts1] that the video [ta0, ta1] covers on the camera clock."""
    s0, s1 = res.to_camera(np.array([ts[0], ts[-1]]))
    span = s1 - s0
    if not span > 0:
        return float("nan")
    return float(max(0.0, min(ta[-1], s1) - max(ta[0], s0)) / span)


def _check_overlap(res: SyncResult, ta: np.ndarray, ts: np.ndarray, st: SyncSettings, gates: GateLog) -> SyncResult:
    """The ``sync_overlap`` gate: a sync found on a small part of the log is refused (or, forced, flagged)."""
    import dataclasses

    share = overlap_share(res, ta, ts)
    res = dataclasses.replace(res, overlap=share)
    gates.check(
        not share < st.min_overlap, "sync_overlap",
        f"{res.method} sync at offset {res.offset_s:+.3f} s uses only {share:.0%} of the sensor log (the video "
        f"covers {ta[-1] - ta[0]:.3g} s of its {ts[-1] - ts[0]:.3g} s; at least {st.min_overlap:.0%} is needed): a "
        "short stretch matches by chance; record the whole session, or give --sync fixed --offset S")
    return res


def _fill_nan(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(y)
    return t[ok], y[ok]


def _resampled_derivative(t: np.ndarray, y: np.ndarray, t0: float, dt: float, n: int,
                          smooth_s: float) -> np.ndarray:
    grid = t0 + dt * np.arange(n)
    g = np.interp(grid, t, y)
    d = np.gradient(gaussian_filter1d(g, max(smooth_s / dt, 0.5)), dt)
    d -= d.mean()
    s = d.std()
    return d / s if s > 0 else d


def _xcorr_offset(ta: np.ndarray, a: np.ndarray, ts: np.ndarray, v: np.ndarray,
                  st: SyncSettings, center: float | None = None,
                  half_width: float | None = None) -> tuple[float, float]:
    """Offset (camera minus sensor time, s) maximising |corr| of the derivatives."""
    dt = 1.0 / st.grid_hz
    na = int((ta[-1] - ta[0]) / dt) + 1
    nv = int((ts[-1] - ts[0]) / dt) + 1
    da = _resampled_derivative(ta, a, ta[0], dt, na, st.smooth_s)
    dv = _resampled_derivative(ts, v, ts[0], dt, nv, st.smooth_s)
    c = correlate(da, dv, mode="full", method="fft")
    lags = correlation_lags(na, nv, mode="full")
    offsets = ta[0] - ts[0] + lags * dt
    overlap = np.minimum(np.minimum(na, nv), np.minimum(na - lags, nv + lags))
    allowed = (np.abs(offsets) <= st.max_offset_s) & (overlap >= 0.3 * min(na, nv))
    if center is not None:
        allowed &= np.abs(offsets - center) <= half_width
    if not allowed.any():
        return float("nan"), float("nan")
    # raw (biased) correlation: favours large overlaps, so a short stretch that happens
    # to match well cannot beat the true alignment of the whole recording
    raw = np.where(allowed, np.abs(c), -np.inf)
    k0 = int(np.argmax(raw))
    # refine with the overlap-normalised correlation near the coarse peak (removes the
    # bias of the raw sum towards lags of larger overlap)
    near = allowed & (np.abs(offsets - offsets[k0]) <= 0.5)
    score = np.where(near, np.abs(c) / np.maximum(overlap, 1), -np.inf)
    k = int(np.argmax(score))
    frac = 0.0
    if 0 < k < c.size - 1 and np.isfinite(score[k - 1]) and np.isfinite(score[k + 1]):
        y0, y1, y2 = score[k - 1], score[k], score[k + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(offsets[k] + frac * dt), float(score[k])


def _edges(t: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times (midpoints between samples) and polarity (+1 rising, -1 falling) of edges."""
    ok = np.isfinite(state)
    t, s = t[ok], (state[ok] > 0.5).astype(int)
    d = np.diff(s)
    k = np.flatnonzero(d != 0)
    return 0.5 * (t[k] + t[k + 1]), d[k]


def _led_sync(ta, la, ts, ls, st: SyncSettings, fit_drift: bool) -> SyncResult:
    ea, pa = _edges(ta, la)
    es, ps = _edges(ts, ls)
    if ea.size < 2 or es.size < 2:
        raise CalibrationError(f"LED sync: found {ea.size} edge(s) in the video and {es.size} "
                               "in the sensor log; need at least 2 of each")
    # a consistent pairing has all offsets equal up to the sampling jitter
    tol = 1.5 * max(np.median(np.diff(ta)), np.median(np.diff(ts)))
    best = None
    for shift in range(-es.size + 2, ea.size - 1):
        ia = np.arange(max(0, shift), min(ea.size, es.size + shift))
        isn = ia - shift
        if ia.size < 2 or np.any(pa[ia] != ps[isn]):
            continue
        off = ea[ia] - es[isn]
        if np.abs(np.median(off)) > st.max_offset_s:
            continue
        spread = float(np.std(off))
        if spread > tol:
            continue
        if best is None or (-ia.size, spread) < (-best[1].size, best[0]):
            best = (spread, ia, isn)
    if best is None:
        raise CalibrationError("LED sync: video and sensor LED edges could not be matched "
                               "consistently")
    _, ia, isn = best
    x, y = es[isn], ea[ia] - es[isn]
    if fit_drift and ia.size >= 3:
        slope, inter = np.polyfit(x, y, 1)
    else:
        slope, inter = 0.0, float(np.mean(y))
    res = y - (inter + slope * x)
    return SyncResult(offset_s=float(inter), drift=float(slope), method="led",
                      score=float(np.sqrt(np.mean(res ** 2))), n_edges=int(ia.size))


def sync_clocks(t_cam: np.ndarray, angle: np.ndarray, t_sensor: np.ndarray, volts: np.ndarray,
                led_cam: np.ndarray | None = None, led_sensor: np.ndarray | None = None,
                settings: SyncSettings = SyncSettings(), gates: GateLog | None = None) -> SyncResult:
    """Find the mapping from sensor to camera time.

    The credibility of a cross-correlation peak is a quality gate (``sync_score``,
    ``sync_edge``; :mod:`calibration.gates`): refused, or with a forcing ``gates`` recorded.

    Parameters
    ----------
    t_cam, angle : arrays
        Camera frame times (s) and angles (deg; NaN allowed).
    t_sensor, volts : arrays
        Sensor times (s, increasing) and voltages (V).
    led_cam, led_sensor : arrays or None
        LED state (0/1) per frame and per sensor sample, if recorded.

    Raises
    ------
    CalibrationError
        If no alignment with a usable overlap exists.
    """
    st = settings
    ta, a = _fill_nan(np.asarray(t_cam, float), np.asarray(angle, float))
    ts, v = np.asarray(t_sensor, float), np.asarray(volts, float)
    if ta.size < 3:
        raise CalibrationError(f"only {ta.size} frame(s) with an angle; cannot synchronise")
    method = st.method
    have_led = led_cam is not None and led_sensor is not None
    if method == "auto":
        method = "led" if have_led else "xcorr"
    if method == "fixed":
        return SyncResult(st.offset_s, st.drift_value, "fixed")
    span = min(ta[-1] - ta[0], ts[-1] - ts[0])
    fit_drift = st.drift if st.drift is not None else span >= st.drift_min_s
    gates = gates if gates is not None else GateLog()
    if method == "led":
        if not have_led:
            raise CalibrationError("--sync led needs an 'led' column in both the angles CSV "
                                   "(angles --led-roi) and the sensor CSV")
        res = _led_sync(np.asarray(t_cam, float), np.asarray(led_cam, float), ts,
                        np.asarray(led_sensor, float), st, fit_drift)
        return _check_overlap(res, ta, ts, st, gates)
    if method != "xcorr":
        raise CalibrationError(f"--sync: unknown method {method!r} (auto, led, xcorr, fixed)")
    offset, score = _xcorr_offset(ta, a, ts, v, st)
    if not np.isfinite(offset):
        raise CalibrationError(
            f"angle time range {ta[0]:.3f}-{ta[-1]:.3f} s and sensor time range "
            f"{ts[0]:.3f}-{ts[-1]:.3f} s do not overlap, even allowing a clock offset of "
            f"±{st.max_offset_s:g} s (use --max-offset or --offset)")
    gates.check(
        score >= st.min_score, "sync_score",
        f"xcorr sync found no credible correlation peak (score {score:.2f} < {st.min_score:g} at offset "
        f"{offset:+.3f} s): the angles and the sensor log do not look like the same session "
        "(use --sync fixed --offset S if they are)")
    gates.check(
        abs(offset) <= 0.98 * st.max_offset_s, "sync_edge",
        f"xcorr sync peak at offset {offset:+.3f} s, at the edge of the search (±{st.max_offset_s:g} s): "
        "ambiguous; widen --max-offset or give --sync fixed --offset S")
    drift = 0.0
    if fit_drift and st.windows >= 2:
        edges = np.linspace(ta[0], ta[-1], st.windows + 1)
        centres, local = [], []
        for w0, w1 in zip(edges[:-1], edges[1:], strict=True):
            m = (ta >= w0) & (ta <= w1)
            if m.sum() < 10:
                continue
            o, _ = _xcorr_offset(ta[m], a[m], ts, v, st, center=offset, half_width=1.0)
            if np.isfinite(o):
                centres.append(0.5 * (w0 + w1) - o)   # sensor time of window centre
                local.append(o)
        if len(local) >= 2:
            drift, offset = (float(x) for x in np.polyfit(centres, local, 1))
    return _check_overlap(SyncResult(offset_s=float(offset), drift=float(drift), method="xcorr", score=score),
                          ta, ts, st, gates)
