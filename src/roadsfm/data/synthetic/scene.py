"""Content of one road world: the centreline, the road's cross-section, static objects and textures.

World frame: x, y horizontal, z up, the ground is the plane z = 0. The road is a
tangent-continuous chain of straights and circular arcs; every position along it is
(s, d): arc length s along the centreline and signed lateral offset d (positive to the
left of the direction of travel). Traffic drives on the right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

LANE_WIDTH = 3.5  # m, a typical European lane
PARKING_WIDTH = 2.2
KERB_WIDTH = 0.25
MARKING_WIDTH = 0.15
DASH_PERIOD, DASH_LENGTH = 9.0, 3.0  # German urban centre line: 3 m dash, 6 m gap

# Materials (integers stored per object; the ground has its own shader).
MAT_BUILDING, MAT_WALL, MAT_CAR, MAT_GLASS, MAT_POLE, MAT_TRUNK, MAT_CROWN = range(7)
# Lidar reflectance of each material (and of the ground classes in lidar.py).
REFLECTANCE = {MAT_BUILDING: 0.35, MAT_WALL: 0.3, MAT_CAR: 0.5, MAT_GLASS: 0.1, MAT_POLE: 0.6, MAT_TRUNK: 0.25, MAT_CROWN: 0.2}

# Primitive kinds.
KIND_BOX, KIND_CYLINDER, KIND_SPHERE = 0, 1, 2


@dataclass
class Road:
    """A chain of segments; arrays (n,) of start point, heading, start arc length, length, curvature."""

    x0: np.ndarray
    y0: np.ndarray
    heading0: np.ndarray
    s0: np.ndarray
    length: np.ndarray
    curvature: np.ndarray
    n_lanes: int
    parking: tuple[bool, bool]  # (right, left) parking lanes

    @property
    def total_length(self) -> float:
        return float(self.s0[-1] + self.length[-1])

    @property
    def drive_half(self) -> float:
        """Half width of the driving lanes (from the centreline to the solid edge line's outside)."""
        return self.n_lanes * LANE_WIDTH / 2.0

    @property
    def edges(self) -> tuple[float, float]:
        """Lateral offsets of the right (negative) and left kerbs' road side."""
        right = -self.drive_half - (PARKING_WIDTH if self.parking[0] else 0.0)
        left = self.drive_half + (PARKING_WIDTH if self.parking[1] else 0.0)
        return right, left

    @property
    def width(self) -> float:
        r, l = self.edges
        return l - r

    def ego_offset(self) -> float:
        """Lateral offset of the centre of the rightmost driving lane."""
        return -self.drive_half + LANE_WIDTH / 2.0

    def pose_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centreline points (x, y) and heading at arc lengths s (n,), float64 numpy."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.total_length)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        u = s - self.s0[i]
        k = self.curvature[i]
        th0 = self.heading0[i]
        th = th0 + k * u
        straight = np.abs(k) < 1e-12
        ks = np.where(straight, 1.0, k)
        x = np.where(straight, self.x0[i] + u * np.cos(th0), self.x0[i] + (np.sin(th) - np.sin(th0)) / ks)
        y = np.where(straight, self.y0[i] + u * np.sin(th0), self.y0[i] - (np.cos(th) - np.cos(th0)) / ks)
        return x, y, th

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        """Curvature (n,) in 1/m of the centreline at arc lengths s (n,); > 0 turning left."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.total_length)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.s0) - 1)
        return self.curvature[i]

    def point_at(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World (x, y) and heading of road coordinates (s, d)."""
        x, y, th = self.pose_at(s)
        d = np.asarray(d, dtype=np.float64)
        return x - d * np.sin(th), y + d * np.cos(th), th

    def segments_near(self, x: float, y: float, radius: float) -> np.ndarray:
        """Indices of segments that come within `radius` of (x, y) (tested on points 5 m apart)."""
        out = []
        for i in range(len(self.s0)):
            s = np.linspace(self.s0[i], self.s0[i] + self.length[i], max(2, int(self.length[i] / 5.0) + 2))
            px, py, _ = self.pose_at(s)
            if np.min((px - x) ** 2 + (py - y) ** 2) <= radius * radius:
                out.append(i)
        return np.array(out, dtype=np.int64)

    def query(self, px: torch.Tensor, py: torch.Tensor, origin: tuple[float, float], segments: np.ndarray):
        """Road coordinates of points (N,) given relative to `origin` (world x, y of the caller's frame).

        Returns (s_mod, d): s modulo DASH_PERIOD (all the shaders need of s) and d; d is +inf
        where no listed segment's normal passes through the point.
        Work in coordinates relative to origin keeps float32 exact to well under a millimetre.
        """
        best_d = torch.full_like(px, float("inf"))
        best_s = torch.zeros_like(px)
        for i in segments:
            i = int(i)
            ox, oy = self.x0[i] - origin[0], self.y0[i] - origin[1]
            th0, k, length = self.heading0[i], self.curvature[i], self.length[i]
            c, s_ = math.cos(th0), math.sin(th0)
            s_off = float(np.fmod(self.s0[i], DASH_PERIOD))
            if abs(k) < 1e-12:
                rx, ry = px - ox, py - oy
                u = rx * c + ry * s_
                d = -rx * s_ + ry * c
            else:
                r = 1.0 / k
                cxr, cyr = ox - r * s_, oy + r * c  # centre of the arc
                rx, ry = px - cxr, py - cyr
                rho = torch.sqrt(rx * rx + ry * ry)
                d = (abs(r) - rho) * (1.0 if k > 0 else -1.0)
                # Angle of the point around the centre, measured from the start radius in the direction of travel.
                a0 = math.atan2(oy - cyr, ox - cxr)
                ang = torch.atan2(ry, rx) - a0
                ang = torch.remainder(ang * (1.0 if k > 0 else -1.0) + math.pi, 2 * math.pi) - math.pi
                u = ang * abs(r)
            valid = (u >= -1e-3) & (u <= length + 1e-3) & (d.abs() < best_d.abs())
            best_d = torch.where(valid, d, best_d)
            best_s = torch.where(valid, torch.remainder(u + s_off, DASH_PERIOD), best_s)
        return best_s, best_d


def make_road(rng: np.random.Generator, min_length: float, straight_length_m=(40.0, 180.0), curve_radius_m=(40.0, 160.0),
              curve_angle_deg=(20.0, 80.0), start_in_curve: float = 0.0) -> Road:
    """A random chain of straights and arcs at least `min_length` long, heading kept within +-70 deg of +x
    so the road never comes back near itself (objects of one stretch cannot stand on another).

    Straights and arcs alternate; their lengths, radii and turns are drawn uniformly from the ranges
    (WorldConfig's road layout), and the chain begins with an arc with probability start_in_curve.
    The defaults are generator version 2's layout; with start_in_curve 0 no extra number is drawn, so
    a version-2 world's roads come out the same."""
    n_lanes = int(rng.choice([2, 2, 3]))
    if n_lanes == 2:
        parking = [(False, False), (True, True), (True, False)][int(rng.integers(3))]
    else:
        parking = (False, False)
    xs, ys, hs, ss, ls, ks = [], [], [], [], [], []
    x = y = s = 0.0
    h = float(rng.uniform(-0.3, 0.3))
    limit = math.radians(70)
    straight = not (start_in_curve > 0 and rng.random() < start_in_curve)
    while s < min_length + 200.0:  # margin: the first and last metres are never driven
        if straight:
            length, k = float(rng.uniform(*straight_length_m)), 0.0
        else:
            radius = float(rng.uniform(*curve_radius_m))
            turn = math.radians(float(rng.uniform(*curve_angle_deg)))
            sign = 1.0 if rng.random() < 0.5 else -1.0
            if abs(h + sign * turn) > limit:
                sign = -sign
            turn = max(min(turn, limit - sign * h), math.radians(10))  # keeps |heading| <= limit
            length, k = radius * turn, sign / radius
        xs.append(x), ys.append(y), hs.append(h), ss.append(s), ls.append(length), ks.append(k)
        if k == 0.0:
            x, y = x + length * math.cos(h), y + length * math.sin(h)
        else:
            h1 = h + k * length
            x, y = x + (math.sin(h1) - math.sin(h)) / k, y - (math.cos(h1) - math.cos(h)) / k
            h = h1
        s += length
        straight = not straight
    a = lambda v: np.array(v, dtype=np.float64)
    return Road(a(xs), a(ys), a(hs), a(ss), a(ls), a(ks), n_lanes, parking)


@dataclass
class Objects:
    """Primitives as a table: one row an object.

    kind (n,) int: KIND_BOX (yaw-rotated box), KIND_CYLINDER (vertical), KIND_SPHERE.
    centre (n, 3) world; size (n, 3): box half extents (along its yaw, across, up), cylinder
    (radius, z0, z1), sphere (radius, 0, 0); yaw (n,); material (n,) int; colour (n, 3) albedo;
    param (n,) a material parameter (e.g. a facade's window spacing); dynamic (n,) bool.
    """

    kind: np.ndarray
    centre: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    material: np.ndarray
    colour: np.ndarray
    param: np.ndarray
    dynamic: np.ndarray

    @staticmethod
    def empty() -> "Objects":
        return Objects(
            np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
            np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool),
        )

    def __len__(self) -> int:
        return len(self.kind)

    @staticmethod
    def concat(parts: list["Objects"]) -> "Objects":
        parts = [p for p in parts if len(p)] or [Objects.empty()]
        return Objects(*[np.concatenate([getattr(p, f) for p in parts]) for f in Objects.__dataclass_fields__])

    def select(self, idx: np.ndarray) -> "Objects":
        return Objects(*[getattr(self, f)[idx] for f in Objects.__dataclass_fields__])

    def bounding_radius(self) -> np.ndarray:
        r = np.where(self.kind == KIND_BOX, np.linalg.norm(self.size, axis=1), self.size[:, 0])
        cyl = self.kind == KIND_CYLINDER
        r[cyl] = np.hypot(self.size[cyl, 0], 0.5 * (self.size[cyl, 2] - self.size[cyl, 1]))
        return r


class _Builder:
    """Accumulates object rows."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def box(self, c, half, yaw, mat, colour, param=0.0, dynamic=False):
        self.rows.append((KIND_BOX, c, half, yaw, mat, colour, param, dynamic))

    def cylinder(self, x, y, radius, z0, z1, mat, colour):
        self.rows.append((KIND_CYLINDER, (x, y, 0.5 * (z0 + z1)), (radius, z0, z1), 0.0, mat, colour, 0.0, False))

    def sphere(self, c, radius, mat, colour):
        self.rows.append((KIND_SPHERE, c, (radius, 0.0, 0.0), 0.0, mat, colour, 0.0, False))

    def build(self) -> Objects:
        if not self.rows:
            return Objects.empty()
        cols = list(zip(*self.rows))
        return Objects(
            np.array(cols[0], np.int64), np.array(cols[1], np.float64), np.array(cols[2], np.float64),
            np.array(cols[3], np.float64), np.array(cols[4], np.int64), np.array(cols[5], np.float64),
            np.array(cols[6], np.float64), np.array(cols[7], bool),
        )


CAR_COLOURS = np.array(
    [[0.75, 0.75, 0.78], [0.12, 0.12, 0.14], [0.55, 0.08, 0.07], [0.15, 0.22, 0.45], [0.85, 0.85, 0.82],
     [0.4, 0.42, 0.45], [0.2, 0.35, 0.25], [0.6, 0.5, 0.3]]
)
FACADE_COLOURS = np.array(
    [[0.72, 0.66, 0.56], [0.62, 0.6, 0.58], [0.7, 0.52, 0.42], [0.8, 0.78, 0.7], [0.5, 0.45, 0.42],
     [0.66, 0.7, 0.72], [0.58, 0.4, 0.32]]
)


def add_car(b: _Builder, x: float, y: float, yaw: float, colour, dynamic: bool, length: float = 4.3) -> None:
    """A car as a body box and a glass cabin box (two primitives sharing `dynamic`)."""
    b.box((x, y, 0.65), (length / 2, 0.9, 0.4), yaw, MAT_CAR, colour, 0.0, dynamic)
    back = -0.25  # cabin sits a little behind the middle
    cx, cy = x + back * math.cos(yaw), y + back * math.sin(yaw)
    b.box((cx, cy, 1.3), (length * 0.27, 0.82, 0.25), yaw, MAT_GLASS, colour, 0.0, dynamic)


def make_objects(road: Road, rng: np.random.Generator) -> Objects:
    """Static content beside the road: buildings, walls, trees, poles, parked cars."""
    b = _Builder()
    right, left = road.edges
    total = road.total_length
    # Longest frontage whose middle-to-end sagitta stays under 1 m on the sharpest curve.
    max_block = math.sqrt(8.0 * 1.0 / max(float(np.max(np.abs(road.curvature))), 1e-6))
    for side, edge in ((-1.0, right), (1.0, left)):
        outer = abs(edge) + KERB_WIDTH + float(rng.uniform(2.0, 3.5))  # sidewalk's outer edge
        s = float(rng.uniform(0, 10))
        # Frontage blocks: buildings, walls or open stretches with trees.
        while s < total:
            kind = rng.choice(["building", "building", "wall", "open"])
            if kind == "building":
                length = float(rng.uniform(8, 28))
                depth = float(rng.uniform(8, 16))
                tall = float(rng.uniform(5, 18))
                setback = float(rng.uniform(0.5, 4.0))
                length = min(length, max_block)
                x, y, th = road.point_at(s + length / 2, side * (outer + setback + depth / 2))
                colour = FACADE_COLOURS[int(rng.integers(len(FACADE_COLOURS)))] * float(rng.uniform(0.85, 1.1))
                spacing = float(rng.uniform(2.2, 3.6))
                b.box((float(x), float(y), tall / 2), (length / 2, depth / 2, tall / 2), float(th), MAT_BUILDING, colour, spacing)
                s += length + float(rng.uniform(0.0, 6.0))
            elif kind == "wall":
                length = float(rng.uniform(6, 14))
                tall = float(rng.uniform(1.2, 2.6))
                x, y, th = road.point_at(s + length / 2, side * (outer + 0.3))
                colour = np.array([0.62, 0.6, 0.57]) * float(rng.uniform(0.8, 1.1))
                b.box((float(x), float(y), tall / 2), (length / 2, 0.2, tall / 2), float(th), MAT_WALL, colour)
                s += length + float(rng.uniform(0.0, 3.0))
            else:
                length = float(rng.uniform(15, 40))
                for st in np.arange(s + 3, s + length, float(rng.uniform(6, 10))):
                    d = side * (outer + float(rng.uniform(1.5, 6.0)))
                    x, y, _ = road.point_at(st, d)
                    trunk = float(rng.uniform(2.2, 3.5))
                    crown = float(rng.uniform(1.4, 2.6))
                    b.cylinder(float(x), float(y), float(rng.uniform(0.12, 0.25)), 0.0, trunk + crown * 0.5, MAT_TRUNK, np.array([0.32, 0.24, 0.17]))
                    green = np.array([0.2, 0.36, 0.13]) * float(rng.uniform(0.7, 1.2))
                    b.sphere((float(x), float(y), trunk + crown), crown, MAT_CROWN, green)
                s += length
        # Poles (street lights, signs) at the kerb side of the sidewalk.
        for st in np.arange(float(rng.uniform(5, 20)), total, float(rng.uniform(25, 45))):
            x, y, _ = road.point_at(st, side * (abs(edge) + KERB_WIDTH + 0.5))
            b.cylinder(float(x), float(y), float(rng.uniform(0.07, 0.12)), 0.0, float(rng.uniform(4.5, 8.0)), MAT_POLE, np.array([0.45, 0.46, 0.47]))
        # Parked cars in parking lanes, in irregular rows.
        has_parking = road.parking[0] if side < 0 else road.parking[1]
        if has_parking:
            st = float(rng.uniform(5, 20))
            while st < total:
                if rng.random() < 0.7:
                    length = float(rng.uniform(3.8, 4.8))
                    x, y, th = road.point_at(st, side * (road.drive_half + PARKING_WIDTH / 2))
                    add_car(b, float(x), float(y), float(th) + (math.pi if rng.random() < 0.3 else 0.0),
                            CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))], False, length)
                    st += length + float(rng.uniform(0.8, 3.0))
                else:
                    st += float(rng.uniform(6, 30))
    objects = b.build()
    return objects.select(_clear_of_road(road, objects))


def _clear_of_road(road: Road, objects: Objects) -> np.ndarray:
    """Indices of objects whose footprint keeps off the carriageway (parked cars excepted)."""
    keep = []
    right, left = road.edges
    for i in range(len(objects)):
        if objects.material[i] in (MAT_CAR, MAT_GLASS):
            keep.append(i)
            continue
        c = objects.centre[i]
        if objects.kind[i] == KIND_BOX:
            a, bb = objects.size[i, 0], objects.size[i, 1]
            cy, sy = math.cos(objects.yaw[i]), math.sin(objects.yaw[i])
            pts = [(c[0] + u * a * cy - v * bb * sy, c[1] + u * a * sy + v * bb * cy) for u in (-1, 0, 1) for v in (-1, 0, 1)]
            margin = 0.0
        else:
            pts = [(c[0], c[1])]
            # trunks and poles keep their radius off the kerb; crowns may overhang the road a little
            margin = objects.size[i, 0] if objects.kind[i] == KIND_CYLINDER else 0.3 * objects.size[i, 0]
        segs = np.arange(len(road.s0))
        px = torch.tensor([p[0] for p in pts], dtype=torch.float64)
        py = torch.tensor([p[1] for p in pts], dtype=torch.float64)
        _, d = road.query(px, py, (0.0, 0.0), segs)
        d = d.numpy()
        finite = np.isfinite(d)
        if np.all((d[finite] < right - KERB_WIDTH - margin) | (d[finite] > left + KERB_WIDTH + margin)):
            # Also reject boxes straddling the road (corners on both sides).
            if not (np.any(d[finite] < right) and np.any(d[finite] > left)):
                keep.append(i)
    return np.array(keep, dtype=np.int64)


def periodic_noise(rng: np.random.Generator, size: int, wavelength: float) -> np.ndarray:
    """Tileable band-limited noise (size, size), zero mean, unit std, features about `wavelength` texels."""
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    fr = np.hypot(f[:, None], f[None, :])
    f0 = 1.0 / wavelength
    spectrum = np.exp(-0.5 * ((fr - f0) / (0.6 * f0)) ** 2) + np.exp(-0.5 * (fr / (0.5 * f0)) ** 2) * 0.5
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * spectrum))
    out -= out.mean()
    return (out / (out.std() + 1e-12)).astype(np.float32)


TEXTURE_SIZE = 256


class Textures:
    """A bank of tileable noise tiles sampled bilinearly at world coordinates (so surfaces look the same
    from every frame). Tiles are (TEXTURE_SIZE, TEXTURE_SIZE) with features of WAVELENGTHS texels, two each."""

    WAVELENGTHS = (3.0, 6.0, 12.0, 24.0, 48.0)

    def __init__(self, rng: np.random.Generator) -> None:
        tiles = np.stack([periodic_noise(rng, TEXTURE_SIZE, w) for w in self.WAVELENGTHS for _ in range(2)])
        # One texel of wrap-around padding, so bilinear sampling with align_corners=True is exactly periodic.
        padded = np.concatenate([tiles, tiles[:, :1]], axis=1)
        padded = np.concatenate([padded, padded[:, :, :1]], axis=2)
        self.bank = torch.from_numpy(np.ascontiguousarray(padded))[:, None]  # (n, 1, T + 1, T + 1)

    def sample(self, layers: list[tuple[int, float, float]], x: torch.Tensor, y: torch.Tensor,
               offset: tuple[float, float] = (0.0, 0.0)) -> torch.Tensor:
        """Bilinear, wrapped samples (L, N) of several layers at points (x, y) (N,) in metres.

        Each layer is (tile, texel size in m, angle in rad): the angle rotates the tile so octaves
        do not align. `offset` is the world position of the points' origin (float64; folded into
        one tile period before it meets float32). One grid_sample call for all layers.
        """
        T = TEXTURE_SIZE
        grids = []
        for _, texel, angle in layers:
            ca, sa = math.cos(angle), math.sin(angle)
            ox = float(np.fmod((offset[0] * ca + offset[1] * sa) / texel, T))
            oy = float(np.fmod((-offset[0] * sa + offset[1] * ca) / texel, T))
            u = torch.remainder((x * ca + y * sa) * (1.0 / texel) + ox, float(T))
            v = torch.remainder((y * ca - x * sa) * (1.0 / texel) + oy, float(T))
            grids.append(torch.stack([u, v], -1))
        grid = torch.stack(grids)[:, None] * (2.0 / T) - 1.0  # (L, 1, N, 2), align_corners=True on T + 1 texels
        tiles = self.bank[[tile for tile, _, _ in layers]]
        out = torch.nn.functional.grid_sample(tiles, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return out[:, 0, 0]
