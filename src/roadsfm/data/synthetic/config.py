"""Parameters of a synthetic road world (`WorldConfig`), its named presets and its cache hash."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

# KITTI's normalised intrinsics (Monodepth2 uses fx/W = 0.58, fy/H = 1.92).
KITTI_FX_FACTOR = 0.58
KITTI_FY_FACTOR = 1.92
# KITTI's camera height above the road (Geiger et al. 2013, the ego car's setup).
KITTI_CAMERA_HEIGHT = 1.65
# KITTI records at 10 Hz.
FRAME_RATE_HZ = 10.0
# The road normal's mean pitch and roll in KITTI's rectified camera frame (road benchmark
# Tr_cam_to_road over 239 calibration files; METHOD.md, "The road plane on KITTI").
KITTI_MOUNT_PITCH_DEG = 0.07
KITTI_MOUNT_ROLL_DEG = 0.87
# What the generator writes; world.json records it. Version 1 (no field) had a level camera.
# 4: vehicle masks (vehicle_2: every car, parked or moving; its frames are version 3's, pixel for pixel);
# 3: the road layout (shorter straights, tighter curves taken slower, drives that may start in a curve);
# 2: the camera's mounting and body motion tilt the road plane; 1: a level camera at the nominal height.
GENERATOR_VERSION = 4
# The road layout before version 3, which world.json files of versions 1 and 2 do not record: straights
# of 40-180 m, arcs of 40-160 m radius turning 20-80 deg, every drive starting on a straight.
LEGACY_LAYOUT = {"straight_length_m": (40.0, 180.0), "curve_radius_m": (40.0, 160.0), "curve_angle_deg": (20.0, 80.0),
                 "start_in_curve": 0.0, "max_lateral_accel": None}
MIN_CURVE_RADIUS_M = 15.0  # tighter arcs would fold the kerbside objects' placement onto itself
MAX_CURVE_ANGLE_DEG = 70.0 * 2  # an arc may turn at most this much (the heading is kept within +-70 deg anyway)
# Bounds of the plane model's flags (a camera tilted further is no driving car's).
MAX_MOUNT_DEG = 10.0
MAX_AMPLITUDE_DEG = 5.0
MAX_BODY_GAIN_DEG = 2.0


@dataclass(frozen=True)
class WorldConfig:
    """Everything that decides the content of a world: equal configs give byte-identical files.

    Sequences are listed per split as frame counts; their ids are assigned in the order
    train, val, test (so `train_frames=(300, 300)` gives sequences 00 and 01 for training).
    An empty val or test part makes that split reuse the last sequence that exists
    (a one-sequence world serves every split).
    """

    name: str = "custom"
    width: int = 640
    height: int = 192
    train_frames: tuple[int, ...] = (200, 200)
    val_frames: tuple[int, ...] = (100,)
    test_frames: tuple[int, ...] = (200,)
    seed: int = 0
    camera_height: float = KITTI_CAMERA_HEIGHT
    fx_factor: float = KITTI_FX_FACTOR
    fy_factor: float = KITTI_FY_FACTOR
    # Absolute overrides in pixels; None keeps fx = fx_factor W, cx = (W - 1) / 2 (the centre
    # under the pixel-centre convention of docs/DESIGN.md), and likewise for y.
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    supersample: int = 2  # s x s colour samples a pixel; depth and masks come from the pixel centre
    lidar: bool = True
    # Splits whose sequences get velodyne scans: depth evaluation (Eigen path) needs them on val and
    # test; on the training part they would be ~1.7 MB a frame that nothing reads.
    lidar_splits: tuple[str, ...] = ("val", "test")
    lidar_azimuth_step_deg: float = 0.2  # HDL-64E spins at 10 Hz with about 0.08-0.17 deg steps; 0.2 halves the files
    # Motion and suspension.
    speed_min: float = 0.3  # m/frame while moving (KITTI at 10 Hz: about 3-15 m/s)
    speed_max: float = 1.5
    stops_per_km: float = 2.0
    # The road plane in the camera frame (trajectory.body_tilts_deg), in the tilts of
    # evaluation.ground.normal_tilts_deg. The mounting is the car's, not the seed's: every world with
    # these values is new roads under the same car. Defaults from KITTI's road benchmark
    # (Tr_cam_to_road of 239 calibration files, METHOD.md): pitch +0.07 deg, roll +0.87 deg.
    mount_pitch_deg: float = KITTI_MOUNT_PITCH_DEG
    mount_roll_deg: float = KITTI_MOUNT_ROLL_DEG
    # Road roughness: peaks of the body's oscillation (sd about 0.44 x the amplitude).
    pitch_amplitude_deg: float = 1.6
    roll_amplitude_deg: float = 0.8
    height_amplitude_m: float = 0.03
    # Body response: nose down under braking, outward roll in turns (a passenger car: about
    # 2-4 deg/g of pitch and 4-7 deg/g of roll, g = 9.81 m/s^2).
    pitch_per_accel_deg: float = 0.25  # deg per m/s^2 of longitudinal acceleration
    roll_per_lateral_accel_deg: float = 0.5  # deg per m/s^2 of lateral acceleration
    moving_vehicles_per_km: float = 12.0
    # Road layout: a chain of straights and circular arcs, alternating (scene.make_road). KITTI's odometry drives
    # turn: over GT sequences 00-10 the per-frame yaw of moving pairs has an sd of 1.0 deg, and 27 % of them turn
    # by more than 0.5 deg, 18 % by more than 1 deg. Version 2's layout (LEGACY_LAYOUT) gave the default world's
    # training drives 0.27 deg, 7 % and 2 %, with six of its ten drives straight, and its Pose-CNN learnt a fifth
    # of the yaw; these defaults give 0.59-0.82 deg, 34-43 % and 11-24 % over four seeds (BENCHMARKS.md, issue 9 D).
    straight_length_m: tuple[float, float] = (15.0, 100.0)  # range of a straight's length, m
    curve_radius_m: tuple[float, float] = (15.0, 80.0)  # range of an arc's radius, m (>= MIN_CURVE_RADIUS_M)
    curve_angle_deg: tuple[float, float] = (20.0, 80.0)  # range of the heading change along one arc, deg
    start_in_curve: float = 0.5  # probability that a drive's road begins with an arc rather than a straight
    # The driver slows for curves: speed at most sqrt(a R) on an arc of radius R, braking and pulling away at the
    # speed profile's 4 m/s^2 (trajectory.curve_speed_limit); None: speeds ignore the road (version 2).
    max_lateral_accel: float | None = 3.0  # m/s^2; a comfortable 0.3 g
    max_render_distance: float = 160.0  # objects beyond this are culled; the ground goes on
    max_depth: float = 200.0  # depth PNG pixels beyond this are written as 0 (no depth)
    raw_date: str = "2011_01_01"  # KITTI-raw-like date folder of the synthetic drives
    threads: int = 1  # torch threads while generating; 1 is robust on a shared 2-core machine (see docs/bench/synthetic.md)
    workers: int = 1  # processes rendering in parallel (frames are independent: same bytes for any value)
    extra: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            value = getattr(self, key)
            if not isinstance(value, int) or value < 16:
                raise ValueError(f"{key} must be an integer >= 16, got {value!r}")
        if self.camera_height <= 0.3:
            raise ValueError(f"camera_height must be above 0.3 m, got {self.camera_height}")
        for split in self.lidar_splits:
            if split not in ("train", "val", "test"):
                raise ValueError(f"lidar_splits holds train, val or test, got {split!r}")
        if self.supersample < 1 or self.supersample > 4:
            raise ValueError(f"supersample must be in 1..4, got {self.supersample}")
        for key, bound in (("mount_pitch_deg", MAX_MOUNT_DEG), ("mount_roll_deg", MAX_MOUNT_DEG)):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and abs(value) <= bound):
                raise ValueError(f"{key} must be a finite angle within +-{bound} deg, got {value!r}")
        for key, bound in (("pitch_amplitude_deg", MAX_AMPLITUDE_DEG), ("roll_amplitude_deg", MAX_AMPLITUDE_DEG),
                           ("pitch_per_accel_deg", MAX_BODY_GAIN_DEG), ("roll_per_lateral_accel_deg", MAX_BODY_GAIN_DEG)):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= bound):
                raise ValueError(f"{key} must lie in [0, {bound}], got {value!r}")
        if not (isinstance(self.height_amplitude_m, (int, float)) and self.height_amplitude_m >= 0):
            raise ValueError(f"height_amplitude_m must be >= 0, got {self.height_amplitude_m!r}")
        # The suspension's heave is clipped at 1.6 x its amplitude (trajectory._suspension).
        if self.camera_height - 1.6 * self.height_amplitude_m <= 0.3:
            raise ValueError(
                f"height_amplitude_m={self.height_amplitude_m} with camera_height={self.camera_height} would put the "
                "camera within 0.3 m of the road (or under it): lower height_amplitude_m or raise camera_height"
            )
        for key, low in (("straight_length_m", 1.0), ("curve_radius_m", MIN_CURVE_RADIUS_M), ("curve_angle_deg", 1.0)):
            value = getattr(self, key)
            if not (isinstance(value, (tuple, list)) and len(value) == 2
                    and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
                    and low <= value[0] <= value[1]):
                raise ValueError(f"{key} must be a range (low, high) with {low:g} <= low <= high, got {value!r}")
        if self.curve_angle_deg[1] > MAX_CURVE_ANGLE_DEG:
            raise ValueError(f"curve_angle_deg must not exceed {MAX_CURVE_ANGLE_DEG:g} deg, got {self.curve_angle_deg!r}")
        if not (isinstance(self.start_in_curve, (int, float)) and 0.0 <= self.start_in_curve <= 1.0):
            raise ValueError(f"start_in_curve must be a probability in [0, 1], got {self.start_in_curve!r}")
        if self.max_lateral_accel is not None and not (
                isinstance(self.max_lateral_accel, (int, float)) and math.isfinite(self.max_lateral_accel) and self.max_lateral_accel > 0):
            raise ValueError(f"max_lateral_accel must be > 0 m/s^2 or None, got {self.max_lateral_accel!r}")
        if not 0 < self.speed_min <= self.speed_max:
            raise ValueError(f"need 0 < speed_min <= speed_max, got {self.speed_min}, {self.speed_max}")
        frames = self.all_frames
        if not frames:
            raise ValueError("a world needs at least one sequence (train_frames, val_frames, test_frames all empty)")
        for n in frames:
            if int(n) < 3:
                raise ValueError(f"every sequence needs at least 3 frames, got {n}")
        if len(frames) > 100:
            raise ValueError(f"at most 100 sequences (odometry ids 00..99), got {len(frames)}")

    @property
    def all_frames(self) -> tuple[int, ...]:
        return tuple(self.train_frames) + tuple(self.val_frames) + tuple(self.test_frames)

    def split_sequences(self) -> dict[str, list[int]]:
        """Sequence ids of each split (train, val, test)."""
        n_tr, n_va, n_te = len(self.train_frames), len(self.val_frames), len(self.test_frames)
        ids = {
            "train": list(range(n_tr)),
            "val": list(range(n_tr, n_tr + n_va)),
            "test": list(range(n_tr + n_va, n_tr + n_va + n_te)),
        }
        last = n_tr + n_va + n_te - 1
        for key in ("val", "test", "train"):
            if not ids[key]:
                ids[key] = [last]
        return ids

    def has_lidar(self, seq: int) -> bool:
        """Whether sequence `seq` gets velodyne scans."""
        ids = self.split_sequences()
        return self.lidar and any(seq in ids[split] for split in self.lidar_splits)

    def intrinsics(self) -> np.ndarray:
        """K (3, 3) in pixels of the rendered images; pixel centres at integer coordinates."""
        fx = self.fx if self.fx is not None else self.fx_factor * self.width
        fy = self.fy if self.fy is not None else self.fy_factor * self.height
        cx = self.cx if self.cx is not None else (self.width - 1) / 2.0
        cy = self.cy if self.cy is not None else (self.height - 1) / 2.0
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("threads")  # how fast, not what: excluded from the hash
        d.pop("workers")
        d.pop("extra")
        for key in ("train_frames", "val_frames", "test_frames"):
            d[key] = [int(n) for n in d[key]]
        for key in ("straight_length_m", "curve_radius_m", "curve_angle_deg"):
            d[key] = [float(v) for v in d[key]]
        d["lidar_splits"] = list(d["lidar_splits"])
        return d

    @classmethod
    def from_dict(cls, values: dict) -> "WorldConfig":
        """The config whose `to_dict` is `values` (world.json's `config`). A config without the road layout's
        keys (generator versions 1 and 2) gets the layout those versions drew its roads with (LEGACY_LAYOUT)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown world config keys {unknown}")
        values = {**LEGACY_LAYOUT, **values} if not set(LEGACY_LAYOUT) & set(values) else values
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def short_hash(self) -> str:
        """8 hex digits identifying the world's content (used as the cache folder suffix)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:8]

    def replace(self, **changes) -> "WorldConfig":
        return dataclasses.replace(self, **changes)


def preset(name: str) -> WorldConfig:
    """Named worlds.

    - "default": 640x192, 10 training sequences of 120 frames, a validation sequence of 150 and a
      1200-frame test sequence whose path (935 m) exceeds 800 m, the longest KITTI odometry segment;
      2550 frames, a few minutes on 2 cores (docs/bench/synthetic.md).
    - "tiny": 160x64, three short sequences, for tests (seconds), on version 2's road layout.
    """
    if name == "default":
        return WorldConfig(
            name="default",
            width=640,
            height=192,
            train_frames=(120,) * 10,  # ten roads rather than six longer ones: variety for new roads
            val_frames=(150,),
            test_frames=(1200,),  # 935 m (slower in curves than version 2): the KITTI odometry metric needs segments up to 800 m
            seed=2024,
            workers=2,
        )
    if name == "tiny":
        return WorldConfig(
            name="tiny",
            width=160,
            height=64,
            train_frames=(12, 12),
            val_frames=(8,),
            test_frames=(10,),
            seed=7,
            lidar_splits=("train", "val", "test"),
            lidar_azimuth_step_deg=0.4,
            **LEGACY_LAYOUT,  # the version-2 road layout: the tests' pinned figures are measured on these drives
        )
    raise ValueError(f"unknown preset {name!r}; known presets: 'default', 'tiny'")
