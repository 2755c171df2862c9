"""The numbers every identified parameter carries (:class:`Estimate`, or :class:`NotIdentified`
with the reason) and the least-squares fit they come from (:func:`least_squares`).

Intervals are 95 % Student-t intervals from the LS covariance σ̂² (XᵀX)⁻¹, σ̂² = RSS/(n − p)
(χ²-scaled: the residuals set the noise level, not an assumed sensor σ).  Samples of a recorded
signal are not independent — filtered derivatives and slowly varying model error make the
residuals correlated — so n is replaced by the effective sample count
n_eff = n (1 − ρ₁)/(1 + ρ₁) from the residuals' lag-1 autocorrelation ρ₁ (AR(1) variance
inflation), which widens the interval by √(n / n_eff) when the residuals are correlated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import stats


@dataclass
class Estimate:
    """One identified parameter: value, 95 % interval, unit, and the fit's residuals (for the
    figure: ``residual_t`` against ``residual``, in ``residual_unit``)."""

    name: str
    value: float
    ci95: tuple[float, float]
    unit: str
    residual_rms: float
    residual_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual_unit: str = ""
    n: int = 0                       # samples (or repetitions) behind it
    method: str = ""

    def contains(self, x: float) -> bool:
        return self.ci95[0] <= x <= self.ci95[1]


@dataclass
class NotIdentified:
    name: str
    why: str


@dataclass
class LinearFit:
    coef: np.ndarray                 # (p,)
    cov: np.ndarray                  # (p, p), χ²- and correlation-scaled
    residual: np.ndarray             # (n,) y − X coef
    n: int
    n_eff: float
    dof: float                       # n_eff − p (≥ 1)

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residual ** 2))) if self.n else math.nan

    def ci95(self, i: int) -> tuple[float, float]:
        half = stats.t.ppf(0.975, self.dof) * math.sqrt(max(self.cov[i, i], 0.0))
        return float(self.coef[i] - half), float(self.coef[i] + half)


def lag1_autocorrelation(r: np.ndarray, groups: np.ndarray | None = None) -> float:
    """ρ₁ of the residuals (within each group: segments are not adjacent in time), in [0, 1)."""
    r = np.asarray(r, float)
    if groups is None:
        groups = np.zeros(len(r), int)
    num = den = 0.0
    for g in np.unique(groups):
        x = r[groups == g]
        x = x - x.mean()
        num += float(np.sum(x[1:] * x[:-1]))
        den += float(np.sum(x * x))
    if den <= 0.0:
        return 0.0
    return float(min(max(num / den, 0.0), 0.99))


def least_squares(X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> LinearFit:
    """y ≈ X β by least squares, with the scaled covariance of the module docstring.  ``groups``
    labels contiguous segments (for the autocorrelation); raises ValueError when X has not full
    column rank or n ≤ p."""
    X, y = np.asarray(X, float), np.asarray(y, float)
    n, p = X.shape
    if n <= p:
        raise ValueError(f"{n} samples for {p} unknowns")
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    if np.linalg.matrix_rank(Xs) < p:
        raise ValueError("the regressors are linearly dependent (the data do not excite them)")
    coef_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    r = y - Xs @ coef_s
    rho = lag1_autocorrelation(r, groups)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), p + 1.0)
    dof = max(n_eff - p, 1.0)
    sigma2 = float(np.sum(r ** 2)) / max(n - p, 1)
    cov_s = sigma2 * np.linalg.inv(Xs.T @ Xs) * (n / n_eff)
    coef = coef_s / scale
    cov = cov_s / np.outer(scale, scale)
    return LinearFit(coef=coef, cov=cov, residual=r, n=n, n_eff=n_eff, dof=dof)


def mean_interval(values) -> tuple[float, tuple[float, float]]:
    """Mean of independent values (repetitions) and its 95 % t interval (NaN with one)."""
    v = np.asarray(values, float)
    m = float(np.mean(v))
    if len(v) < 2:
        return m, (math.nan, math.nan)
    half = stats.t.ppf(0.975, len(v) - 1) * float(np.std(v, ddof=1)) / math.sqrt(len(v))
    return m, (m - half, m + half)
