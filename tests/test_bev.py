"""The bird's-eye view's geometry: metric cells of the road plane land where they should in the image and back."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roadsfm.data.kitti.calib import read_odometry_calib
from roadsfm.data.kitti.odometry import read_planes
from roadsfm.geometry import resize_intrinsics
from roadsfm.geometry.bev import BevGrid, bev_pixels, bird_eye_view


def test_grid_size_and_cell_centres_follow_the_documented_layout():
    grid = BevGrid(x_range=(-10.0, 10.0), z_range=(3.0, 40.0), resolution=0.05)
    assert grid.size == (740, 400)
    centres = grid.cell_centres()
    assert centres[0, 0].tolist() == pytest.approx([-9.975, 39.975])  # top-left: far left
    assert centres[-1, -1].tolist() == pytest.approx([9.975, 3.025])  # bottom-right: near right
    assert grid.column_of(0.0) == pytest.approx(199.5) and grid.row_of(3.025) == pytest.approx(739.0)


def test_a_level_plane_maps_a_cell_to_the_pinhole_projection_of_its_point():
    K = torch.tensor([[[700.0, 0.0, 600.0], [0.0, 700.0, 180.0], [0.0, 0.0, 1.0]]])
    normal, height = torch.tensor([[0.0, -1.0, 0.0]]), torch.tensor([1.65])
    grid = BevGrid(x_range=(-2.0, 2.0), z_range=(9.0, 11.0), resolution=0.5)
    pix, front = bev_pixels(K, normal, height, grid)
    row, col = 1, 5  # centre x = 0.75 m, z = 10.25 m
    x, z = grid.cell_centres()[row, col].tolist()
    assert (x, z) == pytest.approx((0.75, 10.25))
    assert pix[0, row, col].tolist() == pytest.approx([600 + 700 * x / z, 180 + 700 * 1.65 / z], abs=1e-3)
    assert bool(front.all())


def _render_plane(K: np.ndarray, normal: np.ndarray, height: float, size: tuple[int, int], paint) -> np.ndarray:
    """A grey image (H, W) of the plane N^T P + h = 0 seen through K, each pixel's ray cast onto the plane and
    painted by paint(lateral, forward) of its hit point (metres along the camera x axis projected onto the
    plane, and along N x that axis, from the camera's foot), 0 where the ray misses the plane."""
    h, w = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    t = -height / (rays @ normal)
    hit = t > 0
    P = rays * np.where(hit, t, np.nan)[..., None]
    e_x = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    e_x /= np.linalg.norm(e_x)
    e_z = np.cross(normal, e_x)
    rel = P + height * normal
    value = paint(rel @ e_x, rel @ e_z)
    return np.where(hit, value, 0.0)


def test_a_road_marking_lands_at_its_lateral_offset_under_the_synthetic_worlds_exact_plane(tiny_world):
    """Through a synthetic frame's exact plane (planes_2.txt, tilted by the car's suspension) and its camera
    (calib.txt, at 4x the world's resolution), a 15 cm line 1.75 m to the right and a 50 cm transverse band
    10 m ahead (a thinner one would cover under a pixel there) land in the BEV column and row of those distances."""
    seq = tiny_world / "odometry" / "sequences" / "00"
    plane = read_planes(seq / "planes_2.txt")[5]
    normal, height = plane[:3], float(plane[3])
    assert abs(normal[0]) + abs(normal[2]) > 1e-3  # a tilted plane, not the nominal one
    from PIL import Image

    h0, w0 = np.asarray(Image.open(seq / "image_2" / "000005.png")).shape[:2]
    size = (4 * h0, 4 * w0)
    K = resize_intrinsics(read_odometry_calib(seq / "calib.txt").K(2), (h0, w0), size)
    lateral, ahead = 1.75, 10.0
    image = _render_plane(K, normal, height, size,
                          lambda x, z: np.where((np.abs(x - lateral) < 0.075) | (np.abs(z - ahead) < 0.25), 1.0, 0.3))
    grid = BevGrid(x_range=(-4.0, 4.0), z_range=(5.0, 25.0), resolution=0.05)
    tensor = torch.as_tensor(image, dtype=torch.float32)[None, None]
    view, valid = bird_eye_view(tensor, torch.as_tensor(K, dtype=torch.float32)[None],
                                torch.as_tensor(normal, dtype=torch.float32)[None], torch.tensor([height], dtype=torch.float32), grid)
    view = view[0, 0].numpy()
    column = int(round(grid.column_of(lateral)))
    for r in [int(grid.row_of(z)) for z in (8.0, 12.0, 15.0)]:
        assert valid[0, 0, r, column - 20: column + 20].all()  # the marking and its surroundings are in view
        bright = np.flatnonzero(view[r] > 0.65)
        assert bright.size > 0
        assert bright.mean() == pytest.approx(grid.column_of(lateral), abs=1.0)
    column = int(grid.column_of(-1.0))
    bright_rows = np.flatnonzero(view[:, column] > 0.65)
    assert bright_rows.mean() == pytest.approx(grid.row_of(ahead), abs=1.0)


def test_cells_behind_the_camera_are_black():
    K = torch.tensor([[[100.0, 0.0, 80.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]])
    image = torch.ones(1, 3, 64, 160)
    grid = BevGrid(x_range=(-2.0, 2.0), z_range=(-3.0, 40.0), resolution=0.5)
    view, valid = bird_eye_view(image, K, torch.tensor([[0.0, -1.0, 0.0]]), torch.tensor([1.65]), grid)
    behind = grid.cell_centres()[..., 1] < 0
    assert bool((view[0][:, behind] == 0).all()) and bool((valid[0, 0][behind] == 0).all())
    assert float(view[0][:, ~behind].max()) == 1.0


def test_bad_grid_is_a_clear_error():
    with pytest.raises(ValueError, match="BEV ranges"):
        BevGrid(x_range=(5.0, -5.0))
    with pytest.raises(ValueError, match="resolution"):
        BevGrid(resolution=0.0)
