"""Ego-motion along the road (speed profile with stops, suspension pitch/roll/height) and moving vehicles."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import FRAME_RATE_HZ
from .scene import CAR_COLOURS, LANE_WIDTH, Objects, Road, _Builder, add_car

START_MARGIN = 30.0  # m of road behind the first frame, so nothing starts at the road's end
SPEED_CHANGE = 0.04  # m/frame^2: the most a drive's speed changes from one frame to the next (4 m/s^2 at 10 Hz)


def speed_profile(rng: np.random.Generator, n_frames: int, v_min: float, v_max: float, stops_per_km: float) -> np.ndarray:
    """Distance travelled between consecutive frames (n_frames,), m/frame; entry 0 is 0.

    Cruise speeds are drawn in [v_min, v_max] and changed smoothly (at most 0.04 m/frame^2,
    about 4 m/s^2 at 10 Hz); a stop brakes to 0, waits 5-15 frames and pulls away.
    """
    accel = SPEED_CHANGE
    v = float(rng.uniform(v_min, v_max))
    target = v
    out = np.zeros(n_frames)
    travelled = 0.0
    hold = 0
    next_change = int(rng.integers(30, 120))
    next_stop = float(rng.exponential(1000.0 / max(stops_per_km, 1e-6))) if stops_per_km > 0 else float("inf")
    stopping = False
    for f in range(1, n_frames):
        if hold > 0:
            hold -= 1
            v = 0.0
            if hold == 0:
                stopping = False
                target = float(rng.uniform(v_min, v_max))
        else:
            if not stopping and travelled >= next_stop:
                stopping = True
                target = 0.0
            if not stopping and f >= next_change:
                target = float(rng.uniform(v_min, v_max))
                next_change = f + int(rng.integers(30, 120))
            v = v + float(np.clip(target - v, -accel, accel))
            if stopping and v <= 1e-9:
                v = 0.0
                hold = int(rng.integers(5, 16))
                next_stop = travelled + float(rng.exponential(1000.0 / stops_per_km))
        out[f] = v
        travelled += v
    return out


def _lane_curvature(road: Road, s: np.ndarray) -> np.ndarray:
    """Curvature (n,) of the ego lane (the centreline's circle of radius 1/k - d) at arc lengths s (n,)."""
    k = road.curvature_at(s)
    return k / np.maximum(1.0 - k * road.ego_offset(), 1e-3)


def lane_positions(road: Road, step: np.ndarray) -> np.ndarray:
    """Centreline arc lengths (n,) of a car that travels step (n,) m/frame along the ego lane from START_MARGIN:
    on an arc the lane at offset d runs (1 - k d) m for each metre of the centreline."""
    d = road.ego_offset()
    ends = road.s0 + road.length
    s = np.empty(len(step))
    at = START_MARGIN
    for i, lane in enumerate(step):
        while lane > 0:  # segment by segment: a step may cross from an arc onto a straight
            seg = min(int(np.searchsorted(road.s0, at, side="right")) - 1, len(ends) - 1)
            rate = max(1.0 - float(road.curvature[seg]) * d, 1e-3)  # lane metres per centreline metre
            room = ends[seg] - at if seg < len(ends) - 1 else np.inf
            if lane <= room * rate:
                at += lane / rate
                break
            at, lane = ends[seg], lane - room * rate
        s[i] = at
    return s


def curve_speed_limit(road: Road, step: np.ndarray, max_lateral_accel: float, max_iterations: int = 50) -> np.ndarray:
    """The lane speeds `step` (n,) m/frame slowed so that v^2 |k| <= max_lateral_accel (m/s^2) on the ego lane,
    braking before a curve and pulling away after it by at most SPEED_CHANGE a frame (the profile's own limit).

    Where the car is depends on its speed, so the cap at the car's positions is applied again until they
    satisfy it (each pass keeps every cap met before, so the speeds only fall, and settle within a few
    passes; at most max_iterations). Entry 0 stays as it is (no frame before it)."""
    out = step.astype(np.float64).copy()
    for _ in range(max_iterations):
        cap = np.sqrt(max_lateral_accel / np.maximum(np.abs(_lane_curvature(road, lane_positions(road, out))), 1e-9))
        cap /= FRAME_RATE_HZ
        if np.all(out[1:] <= cap[1:] * (1.0 + 1e-6)):
            break
        out = np.minimum(out, cap)
        for i in range(len(out) - 2, 0, -1):  # brake in time for the cap ahead
            out[i] = min(out[i], out[i + 1] + SPEED_CHANGE)
        for i in range(2, len(out)):  # and pull away no faster than the profile would
            out[i] = min(out[i], out[i - 1] + SPEED_CHANGE)
    out[0] = step[0]
    return out


@dataclass
class Trajectory:
    """Per-frame camera state: world_T_cam (n, 4, 4) camera-to-world, arc length s (n,), and the
    plane of the road in each camera frame as normal (n, 3) and height (n,) (N^T P + h = 0, N up)."""

    world_T_cam: np.ndarray
    s: np.ndarray
    normal: np.ndarray
    height: np.ndarray


def _suspension(rng: np.random.Generator, n: int, amplitude: float) -> np.ndarray:
    """A smooth oscillation (n,) with peaks near `amplitude`: three sinusoids of 0.8-3 s periods at 10 Hz
    (road roughness exciting the body modes of a car, about 1 Hz, and slower swells)."""
    f = np.arange(n)
    out = np.zeros(n)
    weights = np.array([0.5, 0.3, 0.2])
    for w in weights:
        period = float(rng.uniform(8, 30))
        out += w * np.sin(2 * math.pi * f / period + float(rng.uniform(0, 2 * math.pi)))
    return np.clip(out * amplitude, -1.6 * amplitude, 1.6 * amplitude)


def body_tilts_deg(rng: np.random.Generator, step: np.ndarray, curvature: np.ndarray, cfg) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll (n,) in degrees of the road normal in the camera frame, in the convention of
    evaluation.ground.normal_tilts_deg (pitch = atan2(N_z, -N_y), roll = atan2(N_x, -N_y)).

    Each is the camera's mounting offset (a property of the car, the same for every seed) plus the
    body's response to driving: braking pitches the nose down (the normal tilts backwards, pitch < 0),
    a turn rolls the body outwards (a left turn, curvature > 0, lowers the right side: roll < 0), and
    road roughness excites both. step (n,) m/frame, curvature (n,) 1/m of the path at each frame.
    """
    v = step * FRAME_RATE_HZ  # m/s; step[0] is 0 by convention (no frame before), not a standstill
    if len(v) > 1:
        v = np.concatenate([v[1:2], v[1:]])
    accel = np.gradient(v) * FRAME_RATE_HZ  # m/s^2, > 0 speeding up
    lateral = v * v * curvature  # m/s^2, > 0 to the left
    pitch = cfg.mount_pitch_deg + _suspension(rng, len(step), cfg.pitch_amplitude_deg) + cfg.pitch_per_accel_deg * accel
    roll = cfg.mount_roll_deg + _suspension(rng, len(step), cfg.roll_amplitude_deg) - cfg.roll_per_lateral_accel_deg * lateral
    return pitch, roll


def make_trajectory(road: Road, rng: np.random.Generator, n_frames: int, cfg) -> Trajectory:
    """Drive the rightmost lane with a random speed profile; the camera's mounting and the suspension
    (braking, turning, roughness) tilt the road plane in the camera frame (body_tilts_deg)."""
    step = speed_profile(rng, n_frames, cfg.speed_min, cfg.speed_max, cfg.stops_per_km)
    if cfg.max_lateral_accel is None:  # version 2: the profile's speeds are the centreline's
        s = START_MARGIN + np.cumsum(step)
    else:  # they are the car's own, along its lane, slowed for curves
        step = curve_speed_limit(road, step, cfg.max_lateral_accel)
        s = lane_positions(road, step)
    if s[-1] > road.total_length - 60.0:
        raise ValueError(f"road of {road.total_length:.0f} m too short for a {s[-1]:.0f} m drive")
    x, y, th = road.point_at(s, np.full(n_frames, road.ego_offset()))
    k_lane = _lane_curvature(road, s)
    pitch_deg, roll_deg = body_tilts_deg(rng, step, k_lane, cfg)
    # The camera rotation world_R_cam = base R_x(a) R_z(b) gives the normal R^T e_z = (-sin b cos a,
    # -cos b cos a, sin a): pitch a, roll -b.
    pitch, roll = np.radians(pitch_deg), -np.radians(roll_deg)
    dh = _suspension(rng, n_frames, cfg.height_amplitude_m)
    T = np.zeros((n_frames, 4, 4))
    normals = np.zeros((n_frames, 3))
    heights = np.zeros(n_frames)
    for i in range(n_frames):
        c, sn = math.cos(th[i]), math.sin(th[i])
        # Level camera: x right, y down, z forward (along the heading).
        base = np.array([[sn, 0.0, c], [-c, 0.0, sn], [0.0, -1.0, 0.0]])
        cp, sp = math.cos(pitch[i]), math.sin(pitch[i])
        cr, sr = math.cos(roll[i]), math.sin(roll[i])
        rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])  # pitch about the camera's x axis
        rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])  # roll about its optical axis
        R = base @ rx @ rz
        T[i, :3, :3] = R
        T[i, :3, 3] = (x[i], y[i], cfg.camera_height + dh[i])
        T[i, 3, 3] = 1.0
        # World plane z = 0 has upward normal e_z; in the camera frame N = R^T e_z and h = camera z.
        normals[i] = R.T @ np.array([0.0, 0.0, 1.0])
        heights[i] = T[i, 2, 3]
    return Trajectory(T, s, normals, heights)


@dataclass
class Traffic:
    """Moving vehicles: start arc length s0 (m,), speed (m,) in m/frame (negative = oncoming),
    lateral offset d (m,), colour (m, 3), length (m,)."""

    s0: np.ndarray
    speed: np.ndarray
    d: np.ndarray
    colour: np.ndarray
    length: np.ndarray

    def objects_at(self, road: Road, frame: int) -> Objects:
        b = _Builder()
        for i in range(len(self.s0)):
            s = self.s0[i] + self.speed[i] * frame
            if s < 5.0 or s > road.total_length - 5.0:
                continue
            x, y, th = road.point_at(s, self.d[i])
            yaw = float(th) + (math.pi if self.speed[i] < 0 else 0.0)
            add_car(b, float(x), float(y), yaw, self.colour[i], True, float(self.length[i]))
        return b.build()


def make_traffic(road: Road, rng: np.random.Generator, per_km: float) -> Traffic:
    """Oncoming cars in the left lanes; on three-lane roads also cars overtaking in the middle lane."""
    span = road.total_length
    n = int(rng.poisson(per_km * span / 1000.0)) + 2
    s0, speed, d, colour, length = [], [], [], [], []
    for _ in range(n):
        oncoming = road.n_lanes == 2 or rng.random() < 0.6
        if oncoming:
            lane = road.drive_half - LANE_WIDTH / 2
            v = -float(rng.uniform(0.6, 1.4))
        else:
            lane = -road.drive_half + 1.5 * LANE_WIDTH  # middle lane, same direction
            v = float(rng.uniform(1.6, 2.0))  # faster than the ego car's top speed: it never rear-ends us
        s0.append(float(rng.uniform(0, span)))
        speed.append(v)
        d.append(lane)
        colour.append(CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))])
        length.append(float(rng.uniform(3.9, 4.8)))
    return Traffic(np.array(s0), np.array(speed), np.array(d), np.array(colour).reshape(-1, 3), np.array(length))
