"""One sequence of the world: builds road, objects, traffic and trajectory from the seed, and renders its camera frames."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .config import WorldConfig
from .render import cast, lambert, object_normals, object_table, shade_ground, shade_objects, sky_colour
from .scene import KIND_BOX, KIND_CYLINDER, MAT_CAR, MAT_GLASS, Objects, Road, Textures, make_objects, make_road
from .trajectory import Trajectory, Traffic, make_traffic, make_trajectory

NEAR = 0.05  # m: corners closer than this to the camera plane make an object's screen window the full image
MAX_VIEW = 400.0  # m: road segments farther than this do not shade the ground (it is grass there)


def sample_grid(width: int, height: int, ss: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) of a frame's samples, each (S, h, w); plane 0 holds the pixel centres
    (depth and masks come from them, never averaged across supersamples).

    ss = 2: plane 1 holds the pixel corners, shared by neighbouring pixels: the quincunx pattern
    (colour = centre / 2 + corners / 8), anti-aliasing at about 2 rays a pixel. Both planes have
    (H + 1, W + 1) samples so one cast serves them; plane 0's extra row and column are discarded.
    ss >= 3: planes 1.. hold an ordered ss x ss grid inside each pixel (its centre is plane 0).
    """
    if ss == 2:
        v, u = np.meshgrid(np.arange(height + 1, dtype=np.float64), np.arange(width + 1, dtype=np.float64), indexing="ij")
        return np.stack([u, u - 0.5]), np.stack([v, v - 0.5])
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    if ss == 1:
        return u[None], v[None]
    g = (np.arange(ss) + 0.5) / ss - 0.5
    off = np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    off = np.concatenate([np.zeros((1, 2)), off[np.any(np.abs(off) > 1e-9, axis=1)]])
    return u[None] + off[:, 0, None, None], v[None] + off[:, 1, None, None]


@dataclass
class Frame:
    """A rendered camera frame: image (H, W, 3) uint8, depth (H, W) float32 z-depth (0 = none),
    road (H, W) bool, dynamic (H, W) bool (the cars that move), vehicle (H, W) bool (every car, parked or
    moving: what a segmenter's vehicle classes give, with no word on which move)."""

    image: np.ndarray
    depth: np.ndarray
    road: np.ndarray
    dynamic: np.ndarray
    vehicle: np.ndarray


class SequenceWorld:
    """Everything of sequence `index`: drawn from seed (config.seed, index) so sequences are independent."""

    def __init__(self, config: WorldConfig, index: int, n_frames: int) -> None:
        self.config = config
        self.index = index
        self.n_frames = n_frames
        rng = np.random.default_rng([config.seed, index, 0xD15C])
        # Enough road for the fastest possible drive plus margins.
        self.road: Road = make_road(rng, 40.0 + n_frames * config.speed_max, config.straight_length_m, config.curve_radius_m,
                                    config.curve_angle_deg, config.start_in_curve)
        self.sidewalk_width = float(rng.uniform(2.0, 3.5))
        self.static: Objects = make_objects(self.road, rng)
        self.textures = Textures(rng)
        self.trajectory: Trajectory = make_trajectory(self.road, rng, n_frames, config)
        self.traffic: Traffic = make_traffic(self.road, rng, config.moving_vehicles_per_km)
        self.static_radius = self.static.bounding_radius()
        self.K = config.intrinsics()
        H, W = config.height, config.width
        Ki = np.linalg.inv(self.K)
        # Camera-frame ray of each sample, z = 1, so the cast's t is the z-depth.
        us, vs = sample_grid(W, H, config.supersample)
        self.cam_rays = (
            torch.from_numpy((Ki[0, 0] * us + Ki[0, 1] * vs + Ki[0, 2]).astype(np.float32)),
            torch.from_numpy((Ki[1, 1] * vs + Ki[1, 2]).astype(np.float32)),
            torch.ones(us.shape, dtype=torch.float32),
        )

    # --- object selection -------------------------------------------------------------------------
    def objects_at(self, frame: int, origin: np.ndarray, max_dist: float) -> Objects:
        """Static objects within max_dist of origin, plus the moving vehicles at this frame."""
        dist = np.linalg.norm(self.static.centre[:, :2] - origin[None, :2], axis=1) - self.static_radius
        near = self.static.select(np.nonzero(dist < max_dist)[0])
        return Objects.concat([near, self.traffic.objects_at(self.road, frame)])

    @staticmethod
    def corners(objects: Objects) -> np.ndarray:
        """Bounding-box corners (n, 8, 3) in world coordinates (boxes: exact; cylinders, spheres: enclosing boxes)."""
        n = len(objects)
        signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], dtype=np.float64)
        half = objects.size.copy()
        yaw = objects.yaw.copy()
        cyl = objects.kind == KIND_CYLINDER
        sph = ~cyl & (objects.kind != KIND_BOX)
        half[cyl] = np.stack([objects.size[cyl, 0], objects.size[cyl, 0], 0.5 * (objects.size[cyl, 2] - objects.size[cyl, 1])], 1)
        half[sph] = objects.size[sph, 0:1].repeat(3, 1)
        yaw[~(objects.kind == KIND_BOX)] = 0.0
        local = signs[None] * half[:, None, :] * 1.02  # a hair larger: float32 hits at the very edge
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        out = np.empty((n, 8, 3))
        out[..., 0] = objects.centre[:, None, 0] + local[..., 0] * c - local[..., 1] * s
        out[..., 1] = objects.centre[:, None, 1] + local[..., 0] * s + local[..., 1] * c
        out[..., 2] = objects.centre[:, None, 2] + local[..., 2]
        return out

    def screen_windows(self, objects: Objects, world_T_cam: np.ndarray) -> list[list[tuple[int, int, int, int]]]:
        """Pixel-row/column slices of the image where each object may appear (its projected bounding box)."""
        H, W = self.config.height, self.config.width
        R, C = world_T_cam[:3, :3], world_T_cam[:3, 3]
        pc = (self.corners(objects) - C) @ R  # camera frame: R^T (P - C)
        out = []
        for k in range(len(objects)):
            z = pc[k, :, 2]
            if np.all(z < NEAR):
                out.append([])
                continue
            if np.any(z < NEAR):
                out.append([(0, H, 0, W)])
                continue
            u = self.K[0, 0] * pc[k, :, 0] / z + self.K[0, 2]
            v = self.K[1, 1] * pc[k, :, 1] / z + self.K[1, 2]
            c0, c1 = int(math.floor(u.min())) - 1, int(math.ceil(u.max())) + 2
            r0, r1 = int(math.floor(v.min())) - 1, int(math.ceil(v.max())) + 2
            c0, c1, r0, r1 = max(c0, 0), min(c1, W), max(r0, 0), min(r1, H)
            out.append([(r0, r1, c0, c1)] if (c0 < c1 and r0 < r1) else [])
        return out

    # --- rendering --------------------------------------------------------------------------------
    def render(self, frame: int) -> Frame:
        """Render camera frame `frame`: all samples cast and shaded together, then filtered to pixels."""
        cfg = self.config
        H, W = cfg.height, cfg.width
        T = self.trajectory.world_T_cam[frame]
        R, C = T[:3, :3].astype(np.float64), T[:3, 3]
        objects = self.objects_at(frame, C, cfg.max_render_distance)
        rel = objects.centre - C[None]
        windows = self.screen_windows(objects, T)
        xc, yc, zc = self.cam_rays
        S, h, w = xc.shape
        if (h, w) != (H, W):  # the quincunx grid: windows reach one more row and column of corners
            windows = [[(r0, r1 + 1, c0, c1 + 1) for r0, r1, c0, c1 in win] for win in windows]
        # World-oriented ray directions, elementwise (bit-reproducible, no BLAS).
        DX = xc * float(R[0, 0]) + yc * float(R[0, 1]) + float(R[0, 2])
        DY = xc * float(R[1, 0]) + yc * float(R[1, 1]) + float(R[1, 2])
        DZ = xc * float(R[2, 0]) + yc * float(R[2, 1]) + float(R[2, 2])
        hits = cast(DX, DY, DZ, float(C[2]), objects, rel, windows)
        segs = self.road.segments_near(float(C[0]), float(C[1]), MAX_VIEW)
        xy = (float(C[0]), float(C[1]))
        table = object_table(objects, rel)

        # Centre samples (plane 0): depth and masks.
        depth = hits.t[0, :H, :W].numpy().copy()
        depth[~np.isfinite(depth) | (depth > cfg.max_depth)] = 0.0
        id0 = hits.ident[0, :H, :W]
        if len(objects):
            attr = table[id0.clamp(min=0)]
            dynamic = (id0 >= 0) & (attr[..., 13] > 0)
            vehicle = (id0 >= 0) & ((attr[..., 8] == MAT_CAR) | (attr[..., 8] == MAT_GLASS))
        else:
            dynamic = vehicle = torch.zeros((H, W), dtype=torch.bool)

        t = hits.t.reshape(-1)
        ident = hits.ident.reshape(-1)
        dx, dy, dz = DX.reshape(-1), DY.reshape(-1), DZ.reshape(-1)
        colour = torch.empty((t.numel(), 3))
        norm = torch.sqrt(dx * dx + dy * dy + dz * dz)
        # Footprint of one sample on the surface, before the incidence term: distance x angular spacing.
        spacing = 1.0 / (max(self.K[0, 0], self.K[1, 1]) * math.sqrt(S))

        sky = torch.nonzero(ident == -2)[:, 0]
        colour[sky] = sky_colour(dx[sky], dy[sky], dz[sky])

        g = torch.nonzero(ident == -1)[:, 0]
        tg = t[g]
        px, py = tg * dx[g], tg * dy[g]
        cos_inc = (dz[g].abs() / norm[g]).clamp(min=0.05)
        fp = tg * norm[g] * spacing / cos_inc
        alb, _, on_road = shade_ground(self.textures, self.road, px, py, xy, segs, fp, self.sidewalk_width)
        colour[g] = lambert(alb, torch.tensor([[0.0, 0.0, 1.0]]))
        road_all = torch.zeros(t.numel(), dtype=torch.bool)
        road_all[g] = on_road
        road = road_all.reshape(S, h, w)[0, :H, :W]

        o = torch.nonzero(ident >= 0)[:, 0]
        if len(o):
            to, io = t[o], ident[o]
            P = torch.stack([to * dx[o], to * dy[o], to * dz[o]], 1)
            attr = table[io]
            n = object_normals(P, attr)
            cos_o = ((P * n).sum(1).abs() / (to * norm[o]).clamp(min=1e-6)).clamp(min=0.05)
            fpo = to * norm[o] * spacing / cos_o
            colour[o] = lambert(shade_objects(self.textures, P, P[:, 2] + float(C[2]), n, attr, fpo), n)

        planes = colour.reshape(S, h, w, 3)
        centre = planes[0, :H, :W]
        if S == 1:
            img = centre
        elif cfg.supersample == 2:
            c = planes[1]
            img = centre * 0.5 + (c[:-1, :-1] + c[:-1, 1:] + c[1:, :-1] + c[1:, 1:]) * 0.125
        else:
            img = planes.mean(0)
        image = (img.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).numpy()
        return Frame(image, depth.astype(np.float32), road.numpy().copy(), dynamic.numpy().copy(), vehicle.numpy().copy())
