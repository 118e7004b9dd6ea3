"""Vectorised ray caster and shaders (torch, float32): camera frames with supersampling, and the casts lidar.py reuses.

Rays are stored as planes DX, DY, DZ of shape (S, H, W) in world orientation, cast from one
origin; objects are given relative to that origin (float64 subtraction first, so float32 stays
exact far from the world origin). Each object is tested only on the rays of its screen
rectangle (camera) or azimuth/elevation window (lidar), which keeps the cost proportional to
screen coverage rather than to the object count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .scene import (
    DASH_LENGTH, KERB_WIDTH, KIND_BOX, KIND_CYLINDER, LANE_WIDTH, MARKING_WIDTH, MAT_BUILDING, MAT_CAR,
    MAT_CROWN, MAT_GLASS, MAT_TRUNK, MAT_WALL, Objects, Road, Textures,
)

INF = float("inf")
T_EPS = 1e-3
SUN = np.array([math.cos(math.radians(50)) * math.cos(math.radians(120)),
                math.cos(math.radians(50)) * math.sin(math.radians(120)), math.sin(math.radians(50))])
AMBIENT, DIFFUSE = 0.42, 0.7
# Ground classes (returned by shade_ground for lidar reflectance and masks).
G_ASPHALT, G_MARKING, G_KERB, G_SIDEWALK, G_GRASS = range(5)
MAX_GROUND_T = 5000.0


@dataclass
class Hits:
    """Result of a cast: t (S, H, W) ray parameter (inf = sky), ident (S, H, W) int64: -1 ground,
    -2 sky, k >= 0 row k of the objects table used for the cast."""

    t: torch.Tensor
    ident: torch.Tensor


def _box_t(DX, DY, DZ, iDZ, c, half, yaw):
    """Entry distance (same shape as DX) of rays from the origin into a yaw-rotated box (centre c relative to it)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    ox = -(c[0] * cy + c[1] * sy)
    oy = -(-c[0] * sy + c[1] * cy)
    oz = -c[2]
    lx = DX * cy + DY * sy
    ly = DY * cy - DX * sy
    ix = 1.0 / lx
    iy = 1.0 / ly
    ax = (-half[0] - ox) * ix
    bx = (half[0] - ox) * ix
    ay = (-half[1] - oy) * iy
    by = (half[1] - oy) * iy
    az = (-half[2] - oz) * iDZ
    bz = (half[2] - oz) * iDZ
    near = torch.maximum(torch.maximum(torch.minimum(ax, bx), torch.minimum(ay, by)), torch.minimum(az, bz))
    far = torch.minimum(torch.minimum(torch.maximum(ax, bx), torch.maximum(ay, by)), torch.maximum(az, bz))
    return torch.where((near <= far) & (near > T_EPS), near, INF)


def _cylinder_t(DX, DY, DZ, A, c, size):
    """Entry distance into a vertical cylinder (radius, z0, z1) centred at c (relative)."""
    r, z0, z1 = size
    ox, oy = -c[0], -c[1]
    B = (DX * ox + DY * oy) * 2.0
    C = ox * ox + oy * oy - r * r
    disc = B * B - A * (4.0 * C)
    t = (-B - torch.sqrt(torch.clamp(disc, min=0.0))) / (2.0 * A)
    # z of the hit, relative: the cylinder spans z0..z1 in world, c[2] is its middle relative to the origin
    zmid = 0.5 * (z0 + z1)
    z = t * DZ - (c[2] - zmid)
    ok = (disc > 0) & (t > T_EPS) & (z >= z0) & (z <= z1)
    return torch.where(ok, t, INF)


def _sphere_t(DX, DY, DZ, A, Az, c, r):
    B = (DX * c[0] + DY * c[1] + DZ * c[2]) * -2.0
    C = c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - r * r
    disc = B * B - (A + Az) * (4.0 * C)
    t = (-B - torch.sqrt(torch.clamp(disc, min=0.0))) / (2.0 * (A + Az))
    return torch.where((disc > 0) & (t > T_EPS), t, INF)


def cast(DX: torch.Tensor, DY: torch.Tensor, DZ: torch.Tensor, origin_z: float, objects: Objects, rel_centre: np.ndarray,
         windows: list[list[tuple[int, int, int, int]]]) -> Hits:
    """Closest hits of rays (S, H, W) from one origin at height origin_z above the ground z = 0.

    rel_centre (n, 3) is each object's centre minus the origin; windows[k] lists (r0, r1, c0, c1)
    slices of the (H, W) ray grid where object k may be visible (empty: culled).
    """
    ground = DZ < -1e-7
    t = torch.where(ground, -origin_z / torch.where(ground, DZ, -1.0), INF)
    t = torch.where(t < MAX_GROUND_T, t, INF)
    ident = torch.where(torch.isfinite(t), -1, -2).to(torch.int64)
    iDZ = 1.0 / DZ
    A = DX * DX + DY * DY
    Az = DZ * DZ
    for k in range(len(objects)):
        kind = int(objects.kind[k])
        c = rel_centre[k]
        for r0, r1, c0, c1 in windows[k]:
            sl = (slice(None), slice(r0, r1), slice(c0, c1))
            dx, dy, dz = DX[sl], DY[sl], DZ[sl]
            if kind == KIND_BOX:
                tk = _box_t(dx, dy, dz, iDZ[sl], c, objects.size[k], float(objects.yaw[k]))
            elif kind == KIND_CYLINDER:
                tk = _cylinder_t(dx, dy, dz, A[sl], c, objects.size[k])
            else:
                tk = _sphere_t(dx, dy, dz, A[sl], Az[sl], c, float(objects.size[k, 0]))
            cur = t[sl]
            better = tk < cur
            t[sl] = torch.where(better, tk, cur)
            ident[sl] = torch.where(better, k, ident[sl])
    return Hits(t, ident)


def object_table(objects: Objects, rel_centre: np.ndarray) -> torch.Tensor:
    """Per-object attributes (n, 15) float32, gathered once per hit: rel_centre 0:3, size 3:6, yaw 6,
    kind 7, material 8, param 9, colour 10:13, dynamic 13, 0 14."""
    n = len(objects)
    tab = np.zeros((n, 15), dtype=np.float64)
    tab[:, 0:3], tab[:, 3:6], tab[:, 6] = rel_centre, objects.size, objects.yaw
    tab[:, 7], tab[:, 8], tab[:, 9] = objects.kind, objects.material, objects.param
    tab[:, 10:13], tab[:, 13] = objects.colour, objects.dynamic
    return torch.from_numpy(tab.astype(np.float32))


def object_normals(P: torch.Tensor, attr: torch.Tensor) -> torch.Tensor:
    """Unit normals (N, 3) at hit points P (N, 3) (relative to the cast origin), attr (N, 15) the
    hit objects' rows of object_table."""
    q = P - attr[:, 0:3]
    size = attr[:, 3:6]
    kind = attr[:, 7]
    # Boxes: the face whose normalised coordinate is largest.
    cy, sy = torch.cos(attr[:, 6]), torch.sin(attr[:, 6])
    lx = q[:, 0] * cy + q[:, 1] * sy
    ly = q[:, 1] * cy - q[:, 0] * sy
    rel = torch.stack([lx / size[:, 0], ly / size[:, 1], q[:, 2] / size[:, 2].clamp(min=1e-6)], 1)
    face = rel.abs().argmax(1)
    sign = torch.sign(rel.gather(1, face[:, None]))[:, 0]
    nlx = torch.where(face == 0, sign, 0.0)
    nly = torch.where(face == 1, sign, 0.0)
    nlz = torch.where(face == 2, sign, 0.0)
    box = kind == KIND_BOX
    cyl = kind == KIND_CYLINDER
    # Cylinders: radial; spheres: radial in 3D.
    qz = torch.where(cyl, 0.0, q[:, 2])
    inv = torch.rsqrt((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + qz * qz).clamp(min=1e-12))
    nx = torch.where(box, nlx * cy - nly * sy, q[:, 0] * inv)
    ny = torch.where(box, nlx * sy + nly * cy, q[:, 1] * inv)
    nz = torch.where(box, nlz, qz * inv)
    return torch.stack([nx, ny, nz], 1)


def _fade(footprint: torch.Tensor, feature: float) -> torch.Tensor:
    """Weight of a texture octave of feature size `feature` (m) seen with sample footprint (m): fades
    out before it would alias (a mip-map's job)."""
    return torch.clamp(1.5 - footprint / feature, 0.0, 1.0)


def shade_ground(tex: Textures, road: Road, px: torch.Tensor, py: torch.Tensor, world_xy: tuple[float, float],
                 segments: np.ndarray, footprint: torch.Tensor | None, sidewalk_width: float):
    """Albedo (N, 3) and class (N,) of ground points given relative to world_xy (N,) each.

    Asphalt is deliberately weak texture: about +-2 grey levels of multi-scale noise, with sparse
    repaired patches, cracks and tyre polish as the few features a matcher can hold on to.
    footprint None (lidar) skips the albedo and returns only the class.
    """
    s_mod, d = road.query(px, py, world_xy, segments)
    right, left = road.edges
    half = road.drive_half
    cls = torch.full_like(px, G_GRASS, dtype=torch.int64)
    on_road = (d >= right) & (d <= left)
    kerb = ((d < right) & (d >= right - KERB_WIDTH)) | ((d > left) & (d <= left + KERB_WIDTH))
    walk = ((d < right - KERB_WIDTH) & (d >= right - KERB_WIDTH - sidewalk_width)) | (
        (d > left + KERB_WIDTH) & (d <= left + KERB_WIDTH + sidewalk_width))
    # Markings: solid edge lines inside the driving lanes' outer borders, dashed dividers between lanes.
    edge_line = ((d >= -half) & (d <= -half + MARKING_WIDTH)) | ((d <= half) & (d >= half - MARKING_WIDTH))
    marking = edge_line
    dashes = s_mod < DASH_LENGTH
    for k in range(1, road.n_lanes):
        dk = -half + k * LANE_WIDTH
        marking = marking | (((d - dk).abs() <= MARKING_WIDTH / 2) & dashes)
    cls = torch.where(walk, G_SIDEWALK, cls)
    cls = torch.where(kerb, G_KERB, cls)
    cls = torch.where(on_road, torch.where(marking, G_MARKING, G_ASPHALT), cls)
    if footprint is None:
        return None, cls, on_road
    fine, med, big, patch_n, crack_n, crack_gate = tex.sample(
        [(0, 0.012, 0.3),  # 3-4 cm grain
         (2, 0.04, 1.1),  # 25 cm mottling
         (6, 0.2, 2.0),  # a few metres of shade variation
         (8, 0.3, 0.7),  # ~15 m blobs: repaired patches
         (4, 0.06, 2.6),  # crack lines
         (9, 0.5, 0.2)],  # where cracks are (sparse, uneven)
        px, py, world_xy)
    xy = world_xy
    asphalt = 0.345 + 0.018 * fine * _fade(footprint, 0.03) + 0.01 * med * _fade(footprint, 0.1) + 0.012 * big
    patch = torch.sigmoid((patch_n - 1.3) * 25.0)  # sharp-edged, anti-aliased by supersampling
    asphalt = asphalt - 0.035 * patch
    crack = torch.clamp(1.0 - crack_n.abs() / 0.06, 0.0, 1.0) * (crack_gate > 1.0).float() * _fade(footprint, 0.04)
    asphalt = asphalt - 0.09 * crack
    lane_x = torch.remainder(d + half, LANE_WIDTH) - LANE_WIDTH / 2
    tyre = torch.exp(-0.5 * ((lane_x.abs() - 0.8) / 0.22) ** 2) * (0.6 + 0.4 * med)
    asphalt = asphalt - 0.02 * tyre * (d.abs() <= half).float()
    paint = 0.82 - 0.08 * med.abs() - 0.05 * fine * _fade(footprint, 0.03)
    grass_v = 0.75 + 0.15 * med + 0.1 * big + 0.1 * fine * _fade(footprint, 0.03)
    tile = torch.remainder(px + float(np.fmod(xy[0], 0.6)), 0.6).sub(0.3).abs() > 0.28
    tile = tile | (torch.remainder(py + float(np.fmod(xy[1], 0.6)), 0.6).sub(0.3).abs() > 0.28)
    walk_v = 0.56 + 0.03 * med + 0.02 * big - 0.08 * tile.float() * _fade(footprint, 0.05)
    kerb_v = 0.62 + 0.03 * fine * _fade(footprint, 0.03) + 0.02 * big
    grey = torch.where(cls == G_ASPHALT, asphalt, torch.where(cls == G_MARKING, paint, torch.where(cls == G_KERB, kerb_v, walk_v)))
    g3 = grey[:, None] * torch.tensor([0.98, 0.99, 1.0])
    grass = grass_v[:, None] * torch.tensor([0.27, 0.38, 0.16])
    albedo = torch.where((cls == G_GRASS)[:, None], grass, g3)
    return albedo, cls, on_road


# Fixed albedos that replace an object's colour: index 0 keeps it.
_OVERRIDE = torch.tensor([[0.0, 0.0, 0.0], [0.12, 0.14, 0.17], [0.3, 0.29, 0.28], [0.06, 0.06, 0.06], [0.07, 0.08, 0.1]])
OV_NONE, OV_WINDOW, OV_ROOF, OV_SILL, OV_CABIN = range(5)


def shade_objects(tex: Textures, P: torch.Tensor, z_world: torch.Tensor, n: torch.Tensor, attr: torch.Tensor,
                  footprint: torch.Tensor) -> torch.Tensor:
    """Albedo (N, 3) of object hits at points P (N, 3) relative to the cast origin, whose world height is
    z_world (N,), with normals n (N, 3), attr (N, 15) their object_table rows, footprint (N,) metres a sample.

    Textures are functions of the hit point in the object's own frame (offset from its centre, and
    height), so static surfaces look the same from every frame and a moving car carries its texture along.
    """
    mat = attr[:, 8]
    colour = attr[:, 10:13]
    q = P - attr[:, 0:3]
    z = z_world
    # Facade coordinate along the face (tangent of its normal), from the object's centre.
    u = q[:, 0] * (-n[:, 1]) + q[:, 1] * n[:, 0]
    grain, blot = tex.sample([(1, 0.02, 0.4), (3, 0.15, 1.3)], u, z)
    # Foliage: a 3D-looking pattern on the crown spheres (a face-aligned u would streak there).
    leaf = tex.sample([(1, 0.05, 0.9)], q[:, 0] + q[:, 2], q[:, 1] - 0.7 * q[:, 2])[0]
    grain = grain * _fade(footprint, 0.05)
    roof = n[:, 2] > 0.5
    # Scalar brightness factor per material.
    f = 1.0 + 0.04 * grain + 0.05 * blot
    f = torch.where(mat == MAT_TRUNK, 1.0 + 0.2 * grain + 0.1 * blot, f)
    f = torch.where(mat == MAT_CROWN, 0.75 + 0.25 * leaf + 0.1 * blot, f)
    joint = (torch.remainder(z, 0.5) < 0.03) * _fade(footprint, 0.05)  # wall mortar every 0.5 m
    f = torch.where(mat == MAT_WALL, f * (1.0 - 0.25 * joint), f)
    # Buildings: windows on a grid of param metres by 3 m floors above the ground floor's doors;
    # cars: dark sills low down, glass cabins with a body-coloured roof.
    wu = torch.remainder(u / attr[:, 9].clamp(min=1.0), 1.0)
    wz = torch.remainder(z * (1.0 / 3.0), 1.0)
    window = (wu > 0.25) & (wu < 0.75) & (wz > 0.3) & (wz < 0.8) & (z > 2.5) & (n[:, 2].abs() < 0.5)
    b = mat == MAT_BUILDING
    ov = torch.zeros_like(mat, dtype=torch.int64)
    ov = torch.where(b & window, OV_WINDOW, ov)
    ov = torch.where(b & roof, OV_ROOF, ov)
    ov = torch.where((mat == MAT_CAR) & (z < 0.42), OV_SILL, ov)
    ov = torch.where((mat == MAT_GLASS) & ~roof, OV_CABIN, ov)
    f = torch.where(ov == OV_WINDOW, 1.0 + 0.3 * blot, f)
    alb = torch.where((ov > 0)[:, None], _OVERRIDE[ov], colour) * f[:, None]
    return alb


def sky_colour(DX: torch.Tensor, DY: torch.Tensor, DZ: torch.Tensor) -> torch.Tensor:
    """Sky radiance (N, 3) of unnormalised ray directions (N,): a horizon-to-zenith gradient (a point at
    infinity: depends on direction only, so it is consistent between frames)."""
    e = DZ / torch.sqrt(DX * DX + DY * DY + DZ * DZ)
    w = torch.clamp(e * 3.0, 0.0, 1.0)[:, None]
    horizon = torch.tensor([0.78, 0.83, 0.88])
    zenith = torch.tensor([0.42, 0.6, 0.85])
    return horizon + (zenith - horizon) * w


def lambert(albedo: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Radiance (N, 3) of Lambertian albedo (N, 3) with normals (N, 3) under the fixed sun and sky light."""
    sun = torch.from_numpy(SUN.astype(np.float32))
    cos = torch.clamp(n @ sun, min=0.0)
    return albedo * (AMBIENT + DIFFUSE * cos)[:, None]
