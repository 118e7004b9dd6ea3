"""What the Ground-CNN's features hold about the road's tilt: a linear readout of each frame's true pitch and
roll from the encoder's deepest features, pooled globally or over a grid of cells.

The head can only follow what its pooled input carries. A ridge regression is fitted on the frames of one
world and tested on other worlds (new roads): a tilt that no linear readout of the pooled features finds on
new roads is one the head will not find either (BENCHMARKS.md, issue 9 D, "The roll"). The ridge weight
is chosen on the fit frames alone, by leave-one-out error, so the test frames decide nothing.

`python -m roadsfm.evaluation.diagnose readout CKPT --fit WORLD --test WORLD [WORLD ...]` runs it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import torch

from ..models.ground import grid_pool
from .ground import normal_tilts_deg

TILT_NAMES = ("pitch", "roll")
# Ridge weights tried, as multiples of the fit frames' count (the features are standardised first).
DEFAULT_RIDGE = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
DEFAULT_GRIDS = ((1, 1), (1, 4))


def parse_grid(text: str) -> tuple[int, int]:
    """'1x4' -> (1, 4): rows x cols of a pooling grid."""
    parts = text.lower().split("x")
    try:
        rows, cols = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"a pooling grid is ROWSxCOLS, e.g. 1x4, got {text!r}") from None
    if rows < 1 or cols < 1:
        raise ValueError(f"a pooling grid needs at least one row and one column, got {text!r}")
    return rows, cols


@torch.no_grad()
def pooled_features(ground_net, images: Iterable[torch.Tensor], grids: Sequence[tuple[int, int]]) -> dict:
    """{grid: (N, C * rows * cols) float64} of the Ground-CNN's deepest features over batches of images
    (B, 3, H, W) in [0, 1], pooled over each grid's cells as the head would see them (models.ground.grid_pool)."""
    out: dict = {tuple(g): [] for g in grids}
    for batch in images:
        features = ground_net.features(batch).float()
        for grid in out:
            if features.shape[2] < grid[0] or features.shape[3] < grid[1]:
                raise ValueError(f"pooling grid {grid[0]}x{grid[1]} has more cells than the {features.shape[2]}x"
                                 f"{features.shape[3]} feature map of a {batch.shape[2]}x{batch.shape[3]} image")
            out[grid].append(grid_pool(features, grid).double().cpu().numpy())
    return {grid: np.concatenate(rows) if rows else np.zeros((0, 0)) for grid, rows in out.items()}


def ridge_readout(x_fit: np.ndarray, y_fit: np.ndarray, x_test: np.ndarray, y_test: np.ndarray,
                  ridge: Sequence[float] = DEFAULT_RIDGE) -> dict:
    """Ridge regression of targets y (N, T) on features x (N, D), fitted on the fit rows, scored on the test rows.

    The features are standardised with the fit rows' mean and deviation (constant features dropped) and the
    targets centred on the fit mean. The weight lambda = r * N_fit is chosen per target among `ridge` by the
    fit rows' closed-form leave-one-out error (kernel form: D may exceed N). Returns per target column:
    test correlation and rmse, the test truth's deviation (what predicting the fit mean would leave, about),
    the leave-one-out correlation on the fit rows and the chosen r.
    """
    x_fit, x_test = np.asarray(x_fit, np.float64), np.asarray(x_test, np.float64)
    y_fit, y_test = np.asarray(y_fit, np.float64), np.asarray(y_test, np.float64)
    if y_fit.ndim == 1:
        y_fit, y_test = y_fit[:, None], y_test[:, None]
    n = x_fit.shape[0]
    if n < 3 or x_fit.shape[0] != y_fit.shape[0] or x_test.shape[0] != y_test.shape[0] or x_test.shape[0] < 2:
        raise ValueError(f"need at least 3 fit and 2 test rows with one target row each, got features {x_fit.shape} / "
                         f"{x_test.shape} and targets {y_fit.shape} / {y_test.shape}")
    if x_fit.shape[1] != x_test.shape[1]:
        raise ValueError(f"fit and test features differ in width: {x_fit.shape[1]} and {x_test.shape[1]}")
    if not ridge or min(ridge) <= 0:
        raise ValueError(f"ridge weights must be positive, got {list(ridge)}")
    mean, std = x_fit.mean(0), x_fit.std(0)
    keep = std > 1e-12
    a, b = (x_fit[:, keep] - mean[keep]) / std[keep], (x_test[:, keep] - mean[keep]) / std[keep]
    y_mean = y_fit.mean(0)
    yc = y_fit - y_mean
    evals, evecs = np.linalg.eigh(a @ a.T)  # the fit rows' kernel, once for every lambda
    evals = np.clip(evals, 0.0, None)
    proj = evecs.T @ yc
    results = []
    for t in range(y_fit.shape[1]):
        best = None
        for r in ridge:
            lam = float(r) * n
            fitted = evecs @ (evals / (evals + lam) * proj[:, t])  # hat matrix H = K (K + lam I)^-1 on y
            leverage = (evecs**2) @ (evals / (evals + lam))
            loo = yc[:, t] - (yc[:, t] - fitted) / np.clip(1.0 - leverage, 1e-9, None)  # leave-one-out predictions
            loo_err = float(np.mean((yc[:, t] - loo) ** 2))
            if best is None or loo_err < best[0]:
                best = (loo_err, float(r), loo)
        _, r, loo = best
        dual = evecs @ (proj[:, t] / (evals + r * n))  # alpha = (K + lam I)^-1 y
        pred = b @ (a.T @ dual) + y_mean[t]
        truth = y_test[:, t]
        results.append({
            "test_corr": _corr(pred, truth), "test_rmse": float(np.sqrt(np.mean((pred - truth) ** 2))),
            "test_truth_std": float(truth.std()), "fit_loo_corr": _corr(loo, yc[:, t]), "ridge": r,
        })
    return {"columns": results, "fit_rows": n, "test_rows": int(x_test.shape[0]), "features": int(keep.sum())}


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.std() < 1e-12 or b.std() < 1e-12:
        return None
    return round(float(np.corrcoef(a, b)[0, 1]), 4)


def tilt_targets(gt_normals: np.ndarray) -> np.ndarray:
    """(N, 2) true pitch and roll (degrees) of the road planes' normals (N, 3) (evaluation.ground's angles)."""
    pitch, roll = normal_tilts_deg(gt_normals)
    return np.stack([pitch, roll], axis=1)


def tilt_readout(fit: tuple[Mapping, np.ndarray], tests: Mapping[str, tuple[Mapping, np.ndarray]],
                 ridge: Sequence[float] = DEFAULT_RIDGE) -> dict:
    """Per grid and test set: the pitch and roll readout (ridge_readout) fitted on `fit`.

    fit = ({grid: features (N, D)}, tilts (N, 2)); tests = {name: the same}. Returns
    {"1x4": {name: {"pitch": {...}, "roll": {...}}, ...}, ...}.
    """
    fit_x, fit_y = fit
    out = {}
    for grid, x in fit_x.items():
        key = f"{grid[0]}x{grid[1]}"
        out[key] = {}
        for name, (test_x, test_y) in tests.items():
            result = ridge_readout(x, fit_y, test_x[grid], test_y, ridge)
            out[key][name] = {tilt: dict(col, fit_rows=result["fit_rows"], test_rows=result["test_rows"])
                              for tilt, col in zip(TILT_NAMES, result["columns"])}
    return out


def format_readout(result: Mapping) -> str:
    lines = ["| pooling | test world | pitch r | pitch rmse ° (truth sd) | roll r | roll rmse ° (truth sd) | frames fit / test |",
             "| --- | --- | --- | --- | --- | --- | --- |"]

    def num(x):
        return "–" if x is None else f"{x:.2f}"

    for grid, per_test in result.items():
        for name, tilts in per_test.items():
            p, r = tilts["pitch"], tilts["roll"]
            lines.append(f"| {grid} | {name} | {num(p['test_corr'])} | {p['test_rmse']:.2f} ({p['test_truth_std']:.2f}) | "
                         f"{num(r['test_corr'])} | {r['test_rmse']:.2f} ({r['test_truth_std']:.2f}) | "
                         f"{p['fit_rows']} / {p['test_rows']} |")
    return "\n".join(lines)
