"""parabola_minimum: the lowest point of a sampled cost, for E_t's step sweep and diagnose's landscapes."""

import pytest
import torch

from roadsfm.gridmin import parabola_minimum


def test_the_vertex_of_a_sampled_parabola_on_a_uniform_grid():
    grid = torch.arange(0, 2.01, 0.1, dtype=torch.float64)
    cost = (grid - 0.73) ** 2 + 0.2
    assert torch.isclose(parabola_minimum(cost[None], grid), torch.tensor([0.73], dtype=torch.float64))


def test_the_vertex_on_a_grid_of_uneven_spacing():
    # diagnose's --offsets may be uneven: the lowest three here are -0.5, 0.1 and 1.0
    grid = torch.tensor([-2.0, -1.0, -0.5, 0.1, 1.0, 3.0], dtype=torch.float64)
    cost = 3.0 * (grid - 0.2) ** 2 + 1.0
    assert float(parabola_minimum(cost[None], grid)) == pytest.approx(0.2, abs=1e-12)


def test_each_row_gets_its_own_vertex():
    grid = torch.linspace(-1.0, 1.0, 9, dtype=torch.float64)
    truth = torch.tensor([-0.33, 0.0, 0.61], dtype=torch.float64)
    cost = (grid[None] - truth[:, None]) ** 2
    assert torch.allclose(parabola_minimum(cost, grid), truth)


def test_an_end_of_the_grid_gives_the_grid_point_and_a_flat_row_its_first():
    grid = torch.arange(0, 1.01, 0.1, dtype=torch.float64)
    assert float(parabola_minimum(grid[None], grid)) == 0.0
    assert float(parabola_minimum(-grid[None], grid)) == pytest.approx(1.0)
    assert float(parabola_minimum(torch.ones(1, 11, dtype=torch.float64), grid)) == 0.0
    # two equal lowest samples: the parabola through them and the higher neighbour is lowest halfway
    shelf = torch.tensor([[2.0, 1.0, 1.0, 1.5, 3.0]], dtype=torch.float64)
    assert float(parabola_minimum(shelf, grid[:5])) == pytest.approx(0.15)


def test_the_vertex_stays_between_the_midpoints_to_the_neighbours():
    # a kink, not a parabola: the fitted vertex would lie beyond the midpoint to the right neighbour
    grid = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)
    vertex = float(parabola_minimum(torch.tensor([[10.0, 0.0, 0.0001]], dtype=torch.float64), grid))
    assert 1.0 <= vertex <= 1.5


def test_bad_shapes_and_a_grid_that_does_not_increase_are_refused():
    grid = torch.tensor([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="cost must be"):
        parabola_minimum(torch.zeros(3), grid)
    with pytest.raises(ValueError, match="must increase"):
        parabola_minimum(torch.zeros(1, 3), torch.tensor([0.0, 2.0, 1.0]))
