"""Platt scaling: a monotone map from a raw logit to a calibrated probability, fitted on held-out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# labels: Platt on the labels as they are (0.9 means 90% of the labels agree); anchored: through
# the labels' noise, estimated where the student is surest (0.9 means 90% right).
CALIBRATIONS = ("labels", "anchored")
MIN_CALIB_FRAMES = 40  # below this many sampled frames, calibration uses every training frame


def calibration_sample(n: int, fraction: float, seed: int) -> np.ndarray:
    """Indices of the training frames a student calibrates on: a seeded `fraction` of them
    (kept in training, as in the official code), or all when that is under MIN_CALIB_FRAMES."""
    k = int(round(fraction * n))
    rng = np.random.default_rng([seed, 7])
    return np.sort(rng.permutation(n)[:k]) if k >= MIN_CALIB_FRAMES else np.arange(n)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


@dataclass
class Platt:
    """p = sigmoid(a * logit + b) with a > 0, so the map is strictly increasing."""

    a: float = 1.0
    b: float = 0.0

    def __call__(self, logits: np.ndarray) -> np.ndarray:
        """Calibrated probabilities in [0, 1] (float32)."""
        return _sigmoid(self.a * np.asarray(logits, np.float64) + self.b).astype(np.float32)

    def to_dict(self) -> dict[str, float]:
        return {"a": float(self.a), "b": float(self.b)}

    @classmethod
    def from_dict(cls, d: dict) -> Platt:
        return cls(float(d["a"]), float(d["b"]))


def anchor_reliability(
    logits: np.ndarray, correct: np.ndarray, top: float = 0.1, min_n: int = 20
) -> float:
    """How often the labels confirm the predictions the model is surest of: the observed
    precision of the top `top` share of scores (at least `min_n`), in [0.5, 1].

    The anchor-point estimate of label noise (Liu & Tao 2016; Patrini et al. 2017): where the
    model is surest it is almost always right, so a label that disagrees there is the label's
    error. 1.0 when there are too few scores to tell.
    """
    z = np.asarray(logits, np.float64).reshape(-1)
    y = np.asarray(correct, bool).reshape(-1)
    k = max(min_n, int(round(top * len(z))))
    if len(z) < 2 * min_n:
        return 1.0
    best = np.argsort(-z, kind="stable")[:k]
    return float(np.clip((y[best].sum() + 0.5) / (k + 1.0), 0.5, 1.0))


def fit_noisy_platt(
    logits: np.ndarray,
    correct: np.ndarray,
    reliability: float,
    prior: float = 0.1,
    centre: Platt | None = None,
) -> Platt:
    """Platt scaling through label noise: a label confirms a right prediction with probability
    `reliability`, so P(confirmed) = reliability * sigmoid(a * logit + b) (forward correction,
    Patrini et al. 2017); the map returned is the one of the true precision."""
    from scipy.optimize import minimize

    z = np.asarray(logits, np.float64).reshape(-1)
    y = np.asarray(correct, bool).reshape(-1).astype(np.float64)
    w0 = np.array([1.0, 0.0]) if centre is None else np.array([centre.a, centre.b])
    r = float(np.clip(reliability, 1e-3, 1.0))

    def objective(w: np.ndarray) -> float:
        q = np.clip(r * _sigmoid(w[0] * z + w[1]), 1e-9, 1 - 1e-9)
        nll = -(y * np.log(q) + (1 - y) * np.log1p(-q)).sum()
        return float(nll + 0.5 * prior * ((w - w0) ** 2).sum())

    w = minimize(objective, w0, method="L-BFGS-B", bounds=[(1e-3, None), (None, None)]).x
    if not np.isfinite(w).all():
        return centre or Platt()
    return Platt(float(w[0]), float(w[1]))


def fit_platt(
    logits: np.ndarray,
    correct: np.ndarray,
    prior: float = 0.1,
    pseudo: float = 0.5,
    centre: Platt | None = None,
    iters: int = 100,
) -> Platt:
    """Fit a, b by damped Newton on smoothed targets with a Gaussian prior (weight `prior`) at centre.

    Targets are (N+ + pseudo)/(N+ + 2 pseudo) and pseudo/(N- + 2 pseudo) (Jeffreys at 0.5): with
    the prior they keep the fit finite when the scores separate perfectly. The centre defaults to
    the identity map (a=1, b=0).
    """
    z = np.asarray(logits, np.float64).reshape(-1)
    y = np.asarray(correct, bool).reshape(-1)
    if len(z) == 0:
        return centre or Platt()
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    t = np.where(y, (n_pos + pseudo) / (n_pos + 2 * pseudo), pseudo / (n_neg + 2 * pseudo))
    x = np.stack([z, np.ones_like(z)], 1)
    w0 = np.array([1.0, 0.0]) if centre is None else np.array([centre.a, centre.b])

    def objective(w: np.ndarray) -> float:
        s = x @ w
        # Cross-entropy with soft targets, written stably: log(1 + e^s) - t * s.
        return float((np.logaddexp(0.0, s) - t * s).sum() + 0.5 * prior * ((w - w0) ** 2).sum())

    w, f = w0.copy(), objective(w0)
    for _ in range(iters):
        p = _sigmoid(x @ w)
        grad = x.T @ (p - t) + prior * (w - w0)
        hess = (x * (p * (1 - p))[:, None]).T @ x + prior * np.eye(2)
        step = np.linalg.solve(hess, grad)
        # Newton with backtracking: saturated sigmoids make raw Newton steps overshoot.
        lr = 1.0
        while lr > 1e-6:
            cand = w - lr * step
            fc = objective(cand)
            if fc <= f:
                break
            lr *= 0.5
        else:
            break
        done = abs(f - fc) < 1e-10
        w, f = cand, fc
        if done:
            break
    # A decreasing map would reverse the ranking; fall back to a shift only.
    if not np.isfinite(w).all() or w[0] <= 1e-3:
        a = 1e-3 if np.isfinite(w).all() else 1.0
        return Platt(a, float(np.log(max(t.mean(), 1e-6) / max(1 - t.mean(), 1e-6)) - a * z.mean()))
    return Platt(float(w[0]), float(w[1]))


def fit_calibration(
    logits: np.ndarray,
    correct: np.ndarray,
    how: str,
    prior: float = 0.1,
    centre: Platt | None = None,
) -> Platt:
    """The Platt map of calibration `how` (one of CALIBRATIONS) for these scores."""
    if how == "anchored":
        return fit_noisy_platt(
            logits, correct, anchor_reliability(logits, correct), prior=prior, centre=centre
        )
    return fit_platt(logits, correct, prior=prior, centre=centre)
