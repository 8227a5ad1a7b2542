"""Voltage -> angle fit: polynomial with cross-validated degree, optional hysteresis branches."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import CalibrationError
from .model import VoltageToAngle


@dataclass(frozen=True)
class FitSettings:
    """Settings of the polynomial fit.

    Attributes
    ----------
    degree : int or None
        Fixed degree; None chooses it by cross-validation up to ``max_degree``.
    max_degree : int
        Largest degree tried by cross-validation.
    folds : int
        Number of cross-validation folds.
    block_s : float
        Samples are grouped in time blocks of this length (s); blocks are dealt to
        the folds in turn, so neighbouring (correlated) frames share a fold.
    tolerance : float
        Choose the smallest degree whose CV RMSE is within this fraction of the best.
    branches : bool
        Also fit separate inflate and deflate polynomials (hysteresis).
    min_rate_deg_s : float
        Bend rate (deg/s) above which a frame counts as moving; a still frame keeps
        the branch of the last motion.
    """

    degree: int | None = None
    max_degree: int = 7
    folds: int = 5
    block_s: float = 0.5
    tolerance: float = 0.02
    branches: bool = False
    min_rate_deg_s: float = 5.0


@dataclass(frozen=True)
class PolyFit:
    """A polynomial in the scaled voltage and its cross-validation scores.

    Attributes
    ----------
    coefficients : ndarray
        Lowest power first (deg).
    cv_rmse : dict[int, float]
        CV RMSE (deg) by degree (empty for a fixed degree).
    """

    coefficients: np.ndarray
    cv_rmse: dict[int, float]

    @property
    def degree(self) -> int:
        return self.coefficients.size - 1


def _polyfit(x: np.ndarray, y: np.ndarray, deg: int) -> np.ndarray:
    return np.polynomial.polynomial.polyfit(x, y, deg)


def fit_poly(x: np.ndarray, y: np.ndarray, t: np.ndarray, st: FitSettings,
             what: str = "fit") -> PolyFit:
    """Fit ``y(x)`` (scaled volts -> deg); degree fixed or by blocked K-fold CV.

    Raises
    ------
    CalibrationError
        Too few points for the requested degree.
    """
    n = x.size
    if st.degree is not None:
        need = st.degree + 2
        if n < need:
            raise CalibrationError(f"{what}: too few points ({n}) for degree {st.degree}; "
                                   f"need at least {need}")
        return PolyFit(_polyfit(x, y, st.degree), {})
    if n < 3 * st.folds:
        raise CalibrationError(f"{what}: too few points ({n}) for {st.folds}-fold "
                               f"cross-validation; need at least {3 * st.folds}")
    blocks = np.floor((t - t.min()) / st.block_s).astype(int)
    _, blocks = np.unique(blocks, return_inverse=True)
    fold = blocks % st.folds
    if np.unique(fold).size < st.folds:
        fold = np.arange(n) % st.folds
    cv: dict[int, float] = {}
    for deg in range(1, st.max_degree + 1):
        sq = 0.0
        ok = True
        for k in range(st.folds):
            tr, te = fold != k, fold == k
            if tr.sum() < deg + 2 or np.unique(x[tr]).size <= deg:
                ok = False
                break
            c = _polyfit(x[tr], y[tr], deg)
            # predictions outside the training range are clamped to it: CV judges
            # interpolation, not wild extrapolation of high degrees
            xe = np.clip(x[te], x[tr].min(), x[tr].max())
            sq += float(np.sum((np.polynomial.polynomial.polyval(xe, c) - y[te]) ** 2))
        if not ok:
            break
        cv[deg] = float(np.sqrt(sq / n))
    if not cv:
        raise CalibrationError(f"{what}: too few distinct voltages ({np.unique(x).size}) "
                               "for even a degree-1 fit")
    best = min(cv.values())
    deg = min(d for d, v in cv.items() if v <= best * (1 + st.tolerance))
    return PolyFit(_polyfit(x, y, deg), cv)


def branch_labels(t: np.ndarray, angle: np.ndarray, min_rate: float) -> np.ndarray:
    """+1 (inflate) / -1 (deflate) per sample from the sign of the bend rate.

    Samples slower than ``min_rate`` (deg/s) keep the label of the last motion.
    """
    if t.size < 3:
        return np.ones(t.size, int)
    dt = np.median(np.diff(t))
    k = max(1, int(round(0.1 / dt)))     # ~0.1 s moving average before differencing
    sm = np.convolve(angle, np.ones(2 * k + 1) / (2 * k + 1), mode="same")
    sm[:k], sm[-k:] = angle[:k], angle[-k:]
    rate = np.gradient(sm, t)
    lab = np.zeros(t.size, int)
    lab[rate > min_rate] = 1
    lab[rate < -min_rate] = -1
    last = 1
    for i in range(t.size):
        if lab[i] == 0:
            lab[i] = last
        else:
            last = lab[i]
    return lab


@dataclass(frozen=True)
class FitResult:
    """Model plus the data it was fitted to.

    Attributes
    ----------
    model : VoltageToAngle
        The calibration.
    t, volts, angle, branch : ndarray
        Paired samples used (camera time s, V, deg, +1/-1 branch label).
    predicted : ndarray
        Model prediction at each sample (deg): branch polynomials if fitted.
    """

    model: VoltageToAngle
    t: np.ndarray
    volts: np.ndarray
    angle: np.ndarray
    branch: np.ndarray
    predicted: np.ndarray


def fit_voltage_to_angle(t: np.ndarray, volts: np.ndarray, angle: np.ndarray,
                         settings: FitSettings = FitSettings(), sync: dict | None = None,
                         sources: dict | None = None) -> FitResult:
    """Fit the calibration to paired samples (camera time s, V, deg).

    Returns the model with statistics: ``rmse_deg``, ``max_error_deg`` (residuals of
    the model that is used: branches when fitted), ``rmse_single_deg``,
    ``hysteresis_width_deg`` (mean inflate-minus-deflate gap over the common range;
    NaN without branches), ``n_points`` and the CV scores.
    """
    st = settings
    ok = np.isfinite(volts) & np.isfinite(angle) & np.isfinite(t)
    t, volts, angle = t[ok], volts[ok], angle[ok]
    if st.degree is not None and st.degree < 1:
        raise CalibrationError(f"--degree must be at least 1, got {st.degree}")
    if t.size < 3:
        raise CalibrationError(f"too few paired points ({t.size}) to fit")
    lo, hi = float(volts.min()), float(volts.max())
    if hi - lo <= 0:
        raise CalibrationError(f"sensor voltage is constant ({lo:.4f} V) over the recording")
    vc, vs = 0.5 * (lo + hi), 0.5 * (hi - lo)
    x = (volts - vc) / vs
    main = fit_poly(x, angle, t, st, "fit")
    pred_single = np.polynomial.polynomial.polyval(x, main.coefficients)
    lab = branch_labels(t, angle, st.min_rate_deg_s)
    branches: dict[str, tuple[float, ...]] = {}
    stats: dict = {"n_points": int(t.size), "degree": main.degree,
                   "cv_rmse_by_degree": {str(k): v for k, v in main.cv_rmse.items()}}
    pred = pred_single
    if st.branches:
        pred = pred_single.copy()
        for name, sign in (("inflate", 1), ("deflate", -1)):
            m = lab == sign
            bf = fit_poly(x[m], angle[m], t[m], st, f"{name} branch")
            branches[name] = tuple(float(c) for c in bf.coefficients)
            pred[m] = np.polynomial.polynomial.polyval(x[m], bf.coefficients)
            stats[f"{name}_degree"] = bf.degree
            stats[f"{name}_n_points"] = int(m.sum())
            stats[f"{name}_volts"] = [float(volts[m].min()), float(volts[m].max())]
        glo = max(stats["inflate_volts"][0], stats["deflate_volts"][0])
        ghi = min(stats["inflate_volts"][1], stats["deflate_volts"][1])
        if ghi > glo:
            xv = (np.linspace(glo, ghi, 200) - vc) / vs
            gap = (np.polynomial.polynomial.polyval(xv, branches["inflate"])
                   - np.polynomial.polynomial.polyval(xv, branches["deflate"]))
            stats["hysteresis_width_deg"] = float(np.mean(gap))
            stats["hysteresis_width_max_deg"] = float(np.max(np.abs(gap)))
        else:
            stats["hysteresis_width_deg"] = float("nan")
    else:
        stats["hysteresis_width_deg"] = float("nan")
    res = angle - pred
    stats["rmse_deg"] = float(np.sqrt(np.mean(res ** 2)))
    stats["max_error_deg"] = float(np.max(np.abs(res)))
    stats["rmse_single_deg"] = float(np.sqrt(np.mean((angle - pred_single) ** 2)))
    stats["angle_range_deg"] = [float(angle.min()), float(angle.max())]
    model = VoltageToAngle(kind="branches" if st.branches else "poly",
                           coefficients=tuple(float(c) for c in main.coefficients),
                           v_center=vc, v_scale=vs, valid_volts=(lo, hi), branches=branches,
                           sync=sync or {}, stats=stats, sources=sources or {})
    return FitResult(model, t, volts, angle, lab, pred)


def pair_samples(t_cam: np.ndarray, angle: np.ndarray, t_sensor_on_cam: np.ndarray,
                 volts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor voltage interpolated at each frame with an angle (both on the camera clock).

    Frames outside the sensor's (mapped) time range are dropped.
    Returns ``(t, volts, angle)``.
    """
    ok = np.isfinite(angle) & (t_cam >= t_sensor_on_cam[0]) & (t_cam <= t_sensor_on_cam[-1])
    return t_cam[ok], np.interp(t_cam[ok], t_sensor_on_cam, volts), angle[ok]
