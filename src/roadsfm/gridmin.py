"""Where a cost sampled on a grid is lowest, to within a fraction of the grid's spacing: the vertex of the
parabola through the lowest sample and its two neighbours. E_t's step sweep (losses.step_sweep) refines the
road's step length with it, and `diagnose` (evaluation.diagnose) the lowest point of a loss landscape.
"""

from __future__ import annotations

import torch


def parabola_minimum(cost: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """(B,) the vertex of the parabola through each row's lowest cost and its two neighbours.

    cost (B, n) sampled at grid (n,), increasing and of any spacing (n >= 1). The vertex is kept between
    the midpoints from the lowest grid point to its neighbours, which bound it wherever the three bend
    upwards (always, for the first lowest of finite costs). The grid point itself is returned at an end of
    the grid (a flat row's first point) and wherever the three do not bend upwards.
    """
    if cost.ndim != 2 or grid.ndim != 1 or cost.shape[1] != grid.numel():
        raise ValueError(f"cost must be (B, n) over a grid of n points, got cost {tuple(cost.shape)} and grid {tuple(grid.shape)}")
    n = grid.numel()
    if n > 1 and not bool((grid[1:] > grid[:-1]).all()):
        raise ValueError(f"the grid must increase, got {grid.tolist()}")
    k = cost.argmin(dim=1)
    if n < 3:
        return grid[k]
    inner = k.clamp(1, n - 2)
    y0, y1, y2 = (cost.gather(1, (inner + d).unsqueeze(1)).squeeze(1) for d in (-1, 0, 1))
    x0, x1, x2 = grid[inner - 1], grid[inner], grid[inner + 1]
    # the vertex of the parabola through (x0, y0), (x1, y1), (x2, y2); it bends upwards where bend < 0
    bend = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
    lean = (x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)
    upwards = bend < 0
    vertex = x1 - 0.5 * lean / torch.where(upwards, bend, torch.ones_like(bend))
    vertex = torch.minimum(torch.maximum(vertex, 0.5 * (x0 + x1)), 0.5 * (x1 + x2))
    return torch.where((k == inner) & upwards, vertex, grid[k])
