"""A 64-beam spinning lidar (Velodyne HDL-64E, mounted as on KITTI's car) cast into the synthetic world.

The scan is taken at the camera frame's instant (no rolling motion distortion), so projected
through the calib files it agrees exactly with the rendered depth: a ground-truth tool.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .render import G_ASPHALT, G_GRASS, G_KERB, G_MARKING, G_SIDEWALK, cast, shade_ground
from .scene import REFLECTANCE

# HDL-64E: 64 beams from +2 deg to -24.8 deg elevation (KITTI setup, Geiger et al. 2013).
BEAM_TOP_DEG, BEAM_BOTTOM_DEG, N_BEAMS = 2.0, -24.8, 64
MAX_RANGE = 120.0  # m, the HDL-64E's rated range
MIN_RANGE = 0.9  # m: returns off the ego car's own roof are discarded by the sensor
# Velodyne -> camera 0 on KITTI (2011_09_26 calib_velo_to_cam, rounded to an exact axis permutation):
# the lidar sits 8 cm above and 27 cm behind the camera. P_cam = R P_velo + T.
VELO_TO_CAM_R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VELO_TO_CAM_T = np.array([0.0, -0.08, -0.27])
# IMU/GPS -> velodyne on KITTI (rounded): the OXTS unit sits 0.81 m behind, 0.32 m left of, 0.80 m below it.
IMU_TO_VELO_R = np.eye(3)
IMU_TO_VELO_T = np.array([-0.81, 0.32, -0.80])
GROUND_REFLECTANCE = {G_ASPHALT: 0.22, G_MARKING: 0.75, G_KERB: 0.4, G_SIDEWALK: 0.35, G_GRASS: 0.15}


def beam_directions(azimuth_step_deg: float) -> np.ndarray:
    """Unit directions (64, A, 3) in the velodyne frame (x forward, y left, z up), beam 0 the top one,
    azimuth from +180 deg down (the sensor spins clockwise seen from above)."""
    el = np.radians(np.linspace(BEAM_TOP_DEG, BEAM_BOTTOM_DEG, N_BEAMS))
    n_az = int(round(360.0 / azimuth_step_deg))
    az = np.radians(180.0 - (np.arange(n_az) + 0.5) * (360.0 / n_az))
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    return np.stack([ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (N_BEAMS, n_az))], -1)


def cam_T_velo() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = VELO_TO_CAM_R, VELO_TO_CAM_T
    return T


def _windows(rel_velo: np.ndarray, radius: np.ndarray, n_az: int) -> list[list[tuple[int, int, int, int]]]:
    """Beam-row / azimuth-column slices (wrapping at +-180 deg) where each bounding sphere may be hit."""
    out = []
    step = 360.0 / n_az
    el_step = (BEAM_TOP_DEG - BEAM_BOTTOM_DEG) / (N_BEAMS - 1)
    for c, r in zip(rel_velo, radius):
        dist = float(np.linalg.norm(c))
        if dist <= r + 0.5:
            out.append([(0, N_BEAMS, 0, n_az)])
            continue
        half = math.degrees(math.asin(min(1.0, r / dist))) + 2 * step
        az = math.degrees(math.atan2(c[1], c[0]))
        el = math.degrees(math.atan2(c[2], math.hypot(c[0], c[1])))
        r0 = max(0, int(math.floor((BEAM_TOP_DEG - (el + half)) / el_step)))
        r1 = min(N_BEAMS, int(math.ceil((BEAM_TOP_DEG - (el - half)) / el_step)) + 1)
        if r0 >= r1:
            out.append([])
            continue
        # column j has azimuth 180 - (j + 0.5) step
        j0 = int(math.floor((180.0 - (az + half)) / step))
        j1 = int(math.ceil((180.0 - (az - half)) / step)) + 1
        if j1 - j0 >= n_az:
            out.append([(r0, r1, 0, n_az)])
        elif j0 < 0:
            out.append([(r0, r1, 0, j1), (r0, r1, n_az + j0, n_az)])
        elif j1 > n_az:
            out.append([(r0, r1, j0, n_az), (r0, r1, 0, j1 - n_az)])
        else:
            out.append([(r0, r1, j0, j1)])
    return out


def scan(world, frame: int) -> np.ndarray:
    """Lidar returns (N, 4) float32: x, y, z in the velodyne frame and reflectance in [0, 1]."""
    cfg = world.config
    dirs_v = beam_directions(cfg.lidar_azimuth_step_deg)
    world_T_cam = world.trajectory.world_T_cam[frame]
    world_T_velo = world_T_cam @ cam_T_velo()
    R, C = world_T_velo[:3, :3], world_T_velo[:3, 3]
    dv = torch.from_numpy(dirs_v.astype(np.float32))
    DX = (dv[..., 0] * float(R[0, 0]) + dv[..., 1] * float(R[0, 1]) + dv[..., 2] * float(R[0, 2]))[None]
    DY = (dv[..., 0] * float(R[1, 0]) + dv[..., 1] * float(R[1, 1]) + dv[..., 2] * float(R[1, 2]))[None]
    DZ = (dv[..., 0] * float(R[2, 0]) + dv[..., 1] * float(R[2, 1]) + dv[..., 2] * float(R[2, 2]))[None]
    objects = world.objects_at(frame, C, MAX_RANGE + 10.0)
    rel = objects.centre - C[None]
    rel_velo = rel @ R  # R^T (P - C): object centres in the velodyne frame, for the angular windows
    hits = cast(DX, DY, DZ, float(C[2]), objects, rel, _windows(rel_velo, objects.bounding_radius(), dirs_v.shape[1]))
    t = hits.t[0].reshape(-1)
    ident = hits.ident[0].reshape(-1)
    keep = torch.nonzero((t >= MIN_RANGE) & (t <= MAX_RANGE))[:, 0]
    t, ident = t[keep], ident[keep]
    refl = torch.zeros_like(t)
    g = torch.nonzero(ident == -1)[:, 0]
    if len(g):
        segs = world.road.segments_near(float(C[0]), float(C[1]), MAX_RANGE + 50.0)
        px = t[g] * DX.reshape(-1)[keep][g]
        py = t[g] * DY.reshape(-1)[keep][g]
        _, cls, _ = shade_ground(world.textures, world.road, px, py, (float(C[0]), float(C[1])), segs, None, world.sidewalk_width)
        table = torch.tensor([GROUND_REFLECTANCE[k] for k in range(5)])
        refl[g] = table[cls]
    o = torch.nonzero(ident >= 0)[:, 0]
    if len(o):
        table = torch.tensor([REFLECTANCE[k] for k in range(len(REFLECTANCE))])
        refl[o] = table[torch.from_numpy(objects.material)[ident[o]]]
    pts = dv.reshape(-1, 3)[keep] * t[:, None]
    return torch.cat([pts, refl[:, None]], 1).numpy().astype(np.float32)
