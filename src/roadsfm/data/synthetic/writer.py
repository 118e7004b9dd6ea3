"""Writes a world to disk in KITTI's odometry and raw layouts (atomically), and caches worlds by config hash."""

from __future__ import annotations

import concurrent.futures
import contextlib
import fcntl
import json
import logging
import multiprocessing
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from ...atomic import atomic_write_text
from ..io import DatasetError
from . import lidar
from .config import FRAME_RATE_HZ, GENERATOR_VERSION, WorldConfig
from .world import SequenceWorld

COMPLETE_MARKER = "COMPLETE"  # written last; a world folder without it is incomplete
# A world's splits, each a set of sequences. They are rendered on demand: training needs train and val,
# evaluation the test split (world.json's `rendered_splits`; a world written whole has all three).
SPLITS = ("train", "val", "test")
STEREO_BASELINE = 0.54  # m, KITTI's colour/grey stereo baseline (P1, P3 are written for completeness only)
CALIB_TIME = "01-Jan-2011 00:00:00"

log = logging.getLogger(__name__)


def _fmt(values, spec: str = "%.12e") -> str:
    return " ".join(spec % float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1))


def projection_matrices(K: np.ndarray) -> list[np.ndarray]:
    """P0..P3 (3, 4) of the rectified rig: cameras 0 and 2 coincide (so P2 = [K | 0]), 1 and 3 sit
    STEREO_BASELINE to the right, as KITTI writes them: P = K [I | t] with t = (-b, 0, 0)."""
    P0 = np.hstack([K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -K[0, 0] * STEREO_BASELINE
    return [P0, P1, P0.copy(), P1.copy()]


def write_odometry_calib(path: Path, K: np.ndarray) -> None:
    P = projection_matrices(K)
    Tr = lidar.cam_T_velo()[:3]
    lines = [f"P{i}: {_fmt(P[i])}" for i in range(4)] + [f"Tr: {_fmt(Tr)}"]
    path.write_text("\n".join(lines) + "\n")


def write_raw_calib(date_dir: Path, K: np.ndarray, width: int, height: int) -> None:
    """calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt in KITTI raw's text format."""
    P = projection_matrices(K)
    cam = [f"calib_time: {CALIB_TIME}", f"corner_dist: {_fmt([0.0995], '%e')}"]
    for i in range(4):
        T = [0.0, 0.0, 0.0] if i in (0, 2) else [-STEREO_BASELINE, 0.0, 0.0]
        cam += [
            f"S_{i:02d}: {_fmt([width, height], '%e')}",
            f"K_{i:02d}: {_fmt(K, '%e')}",
            f"D_{i:02d}: {_fmt(np.zeros(5), '%e')}",  # rendered images have no lens distortion
            f"R_{i:02d}: {_fmt(np.eye(3), '%e')}",
            f"T_{i:02d}: {_fmt(T, '%e')}",
            f"S_rect_{i:02d}: {_fmt([width, height], '%e')}",
            f"R_rect_{i:02d}: {_fmt(np.eye(3), '%e')}",
            f"P_rect_{i:02d}: {_fmt(P[i], '%e')}",
        ]
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(cam) + "\n")
    velo = [
        f"calib_time: {CALIB_TIME}",
        f"R: {_fmt(lidar.VELO_TO_CAM_R, '%e')}",
        f"T: {_fmt(lidar.VELO_TO_CAM_T, '%e')}",
        f"delta_f: {_fmt([0.0, 0.0], '%e')}",
        f"delta_c: {_fmt([0.0, 0.0], '%e')}",
    ]
    (date_dir / "calib_velo_to_cam.txt").write_text("\n".join(velo) + "\n")
    imu = [f"calib_time: {CALIB_TIME}", f"R: {_fmt(lidar.IMU_TO_VELO_R, '%e')}", f"T: {_fmt(lidar.IMU_TO_VELO_T, '%e')}"]
    (date_dir / "calib_imu_to_velo.txt").write_text("\n".join(imu) + "\n")


def _timestamps(date: str, n: int) -> str:
    """KITTI raw timestamps ('YYYY-MM-DD hh:mm:ss.fffffffff'), 10 Hz from noon."""
    day = date.replace("_", "-")
    lines = []
    for f in range(n):
        ns = int(round(f * 1e9 / FRAME_RATE_HZ))
        sec = 12 * 3600 + ns // 10**9
        lines.append(f"{day} {sec // 3600:02d}:{sec // 60 % 60:02d}:{sec % 60:02d}.{ns % 10**9:09d}")
    return "\n".join(lines) + "\n"


def write_depth_png(path: Path, depth: np.ndarray) -> None:
    """KITTI depth PNG: uint16, round(metres x 256), 0 = no depth. depth (H, W) float metres."""
    enc = np.clip(np.round(depth.astype(np.float64) * 256.0), 0, 65535).astype(np.uint16)
    enc[depth <= 0] = 0
    _imwrite(path, enc)


def _imwrite(path: Path, array: np.ndarray) -> None:
    if not cv2.imwrite(str(path), array):
        raise OSError(f"could not write {path}")


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def drive_name(config: WorldConfig, seq: int) -> str:
    return f"{config.raw_date}_drive_{seq + 1:04d}_sync"


def _check_splits(splits) -> tuple[str, ...]:
    splits = (splits,) if isinstance(splits, str) else tuple(splits)
    unknown = [s for s in splits if s not in SPLITS]
    if unknown:
        raise ValueError(f"splits must be among {SPLITS}, got {unknown}")
    return tuple(s for s in SPLITS if s in splits)  # canonical order, no repeats


def rendered_splits(path: str | os.PathLike) -> tuple[str, ...]:
    """The splits whose frames the world at `path` holds: world.json's `rendered_splits`, or all of them for a
    world written whole by an earlier version; () for a folder without the COMPLETE marker."""
    path = Path(path)
    if not (path / COMPLETE_MARKER).is_file():
        return ()
    meta = json.loads((path / "world.json").read_text())
    return _check_splits(meta.get("rendered_splits", SPLITS))


def world_version(path: str | os.PathLike) -> int:
    """The generator version of the world at `path`: world.json's `generator_version` (1 when the key is absent,
    the first generator's worlds), 0 without a world.json (nothing written yet). One that cannot be read, or is
    not an integer >= 1, is a DatasetError naming the file."""
    file = Path(path) / "world.json"
    if not file.is_file():
        return 0
    try:
        version = json.loads(file.read_text()).get("generator_version", 1)
    except (OSError, ValueError, AttributeError) as exc:
        raise DatasetError(f"{file} is not a readable world description: {exc}") from exc
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise DatasetError(f"{file}: generator_version must be an integer >= 1, got {version!r}")
    return version


# what each older generator version lacked (check_generator_version's note)
OLDER_VERSIONS = {1: "a level camera at the nominal height, no mounting offset, the version-2 road layout",
                  2: "straights of 40-180 m and gentle curves, fewer turns than KITTI",
                  3: "no vehicle masks"}


def check_generator_version(path: str | os.PathLike) -> int:
    """The generator version of the world at `path` (world_version), for reading it.

    Every version's GT (depth, poses, planes_2.txt) is exact for its own images, so older worlds read as
    before (version 1: a level camera at exactly the nominal height, which makes the calibrated prior
    exact; version 2: the older road layout, synthetic.config.LEGACY_LAYOUT; version 3: no vehicle masks),
    with a note; a world without a world.json, or from a newer generator than this code, is refused rather
    than read wrongly.
    """
    file = Path(path) / "world.json"
    version = world_version(path)
    if version == 0:
        raise DatasetError(f"{file} is not a readable world description: there is no such file")
    if version > GENERATOR_VERSION:
        raise DatasetError(
            f"{file} was written by a newer world generator (version {version}; this code knows up to "
            f"{GENERATOR_VERSION}): update roadsfm or regenerate it with `python -m roadsfm.data.synthetic --out {path}`"
        )
    if version < GENERATOR_VERSION:
        log.info("%s: a world of generator version %d (%s); its GT is read as before; regenerate it for the current "
                 "road-plane model and road layout", path, version, OLDER_VERSIONS.get(version, "an older model"))
    return version


def is_complete(path: str | os.PathLike, splits=SPLITS) -> bool:
    """Whether `path` is a finished world (its COMPLETE marker) holding the frames of every split in `splits`
    (() asks for the marker alone)."""
    splits = _check_splits(splits)
    done = rendered_splits(path)  # () without the marker; a complete world has at least one split
    return bool(done) and set(splits) <= set(done)


def _layout(root: Path, config: WorldConfig, seq: int) -> tuple[Path, Path]:
    """(odometry sequence folder, raw drive folder) of sequence seq."""
    return root / "odometry" / "sequences" / f"{seq:02d}", root / "raw" / config.raw_date / drive_name(config, seq)


def _write_sequence_meta(root: Path, config: WorldConfig, seq: int, n_frames: int, write: bool = True) -> dict:
    """Folders and per-sequence files (calib, times, poses, planes, timestamps); returns the world.json entry.
    write=False: the entry alone (a sequence of a split not rendered yet)."""
    world = SequenceWorld(config, seq, n_frames)
    if write:
        _write_sequence_files(root, config, world, seq, n_frames)
    traj = world.trajectory
    steps = np.linalg.norm(np.diff(traj.world_T_cam[:, :3, 3], axis=0), axis=1)
    return {
        "id": seq,
        "odometry": f"{seq:02d}",
        "raw_date": config.raw_date,
        "raw_drive": drive_name(config, seq),
        "frames": n_frames,
        "path_length_m": float(steps.sum()),
        "stopped_frames": int(np.sum(steps < 0.05)),
        "lanes": world.road.n_lanes,
        "road_width_m": world.road.width,
        "parking": list(world.road.parking),
        "static_objects": len(world.static),
        "moving_vehicles": len(world.traffic.s0),
        "lidar": config.has_lidar(seq),
    }


def _write_sequence_files(root: Path, config: WorldConfig, world: SequenceWorld, seq: int, n_frames: int) -> None:
    odo, drive = _layout(root, config, seq)
    subs = [odo / k for k in ("image_2", "depth_2", "road_2", "dynamic_2", "vehicle_2")]
    subs += [drive / "image_02" / "data", drive / "road_02" / "data", drive / "vehicle_02" / "data", drive / "oxts"]
    if config.has_lidar(seq):
        subs.append(drive / "velodyne_points" / "data")
    for d in subs:
        d.mkdir(parents=True, exist_ok=True)
    write_odometry_calib(odo / "calib.txt", world.K)
    (odo / "times.txt").write_text("".join(f"{f / FRAME_RATE_HZ:e}\n" for f in range(n_frames)))
    traj = world.trajectory
    first_inv = np.linalg.inv(traj.world_T_cam[0])
    poses = [first_inv @ T for T in traj.world_T_cam]  # camera-to-world of frame 0: 0_T_i
    (root / "odometry" / "poses").mkdir(parents=True, exist_ok=True)
    (root / "odometry" / "poses" / f"{seq:02d}.txt").write_text("".join(_fmt(T[:3], "%e") + "\n" for T in poses))
    (odo / "planes_2.txt").write_text(
        "".join(f"{n[0]:.9f} {n[1]:.9f} {n[2]:.9f} {h:.9f}\n" for n, h in zip(traj.normal, traj.height))
    )
    stamps = _timestamps(config.raw_date, n_frames)
    for sub in ("image_02", "road_02", "vehicle_02", "oxts") + (("velodyne_points",) if config.has_lidar(seq) else ()):
        (drive / sub / "timestamps.txt").write_text(stamps)


_WORLDS: dict = {}  # per process: the SequenceWorld of the last (config, seq), reused across chunks


def _write_frames(root: Path, config: WorldConfig, seq: int, n_frames: int, first: int, stop: int) -> int:
    """Render and write frames first..stop-1 of sequence seq (every frame is independent of the others,
    so chunks may run in any process and order); returns the number written."""
    key = (config, seq, n_frames)
    if key not in _WORLDS:
        _WORLDS.clear()
        _WORLDS[key] = SequenceWorld(config, seq, n_frames)
    world = _WORLDS[key]
    odo, drive = _layout(root, config, seq)
    scans = config.has_lidar(seq)
    with _torch_threads(config.threads):
        for f in range(first, stop):
            fr = world.render(f)
            name, raw_name = f"{f:06d}.png", f"{f:010d}.png"
            _imwrite(odo / "image_2" / name, np.ascontiguousarray(fr.image[..., ::-1]))
            write_depth_png(odo / "depth_2" / name, fr.depth)
            _imwrite(odo / "road_2" / name, fr.road.astype(np.uint8) * 255)
            _imwrite(odo / "dynamic_2" / name, fr.dynamic.astype(np.uint8) * 255)
            _imwrite(odo / "vehicle_2" / name, fr.vehicle.astype(np.uint8) * 255)
            _link_or_copy(odo / "image_2" / name, drive / "image_02" / "data" / raw_name)
            _link_or_copy(odo / "road_2" / name, drive / "road_02" / "data" / raw_name)
            _link_or_copy(odo / "vehicle_2" / name, drive / "vehicle_02" / "data" / raw_name)
            if scans:
                lidar.scan(world, f).tofile(drive / "velodyne_points" / "data" / f"{f:010d}.bin")
    return stop - first


CHUNK_FRAMES = 25  # frames a task in parallel generation: amortises building the sequence (~0.2 s)


def _render_all(root: Path, config: WorldConfig, bar, seqs: list[int]) -> None:
    frames = config.all_frames
    tasks = [(seq, frames[seq], f0, min(f0 + CHUNK_FRAMES, frames[seq])) for seq in seqs for f0 in range(0, frames[seq], CHUNK_FRAMES)]
    if not tasks:
        return
    if config.workers <= 1 or len(tasks) == 1:
        for seq, n, f0, f1 in tasks:
            bar.update(_write_frames(root, config, seq, n, f0, f1))
        return
    # Processes, not threads: on a shared 2-core machine two single-threaded renderers keep both
    # cores busy where one 2-thread OpenMP renderer stalls on a busy core (docs/bench/synthetic.md).
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=config.workers, mp_context=ctx) as pool:
        futures = [pool.submit(_write_frames, root, config, seq, n, f0, f1) for seq, n, f0, f1 in tasks]
        for fut in concurrent.futures.as_completed(futures):
            bar.update(fut.result())


def _write_splits(root: Path, config: WorldConfig, seqs: dict[str, list[int]]) -> None:
    """Monodepth2 split files: raw (`<date>/<drive> <frame> l`) and odom (`<seq> <frame> l`).

    train and val list only frames whose -1 and +1 neighbours exist (Monodepth2's convention);
    test lists every frame.
    """
    frames = config.all_frames
    raw_dir, odo_dir = root / "splits" / "synthetic", root / "splits" / "synthetic_odom"
    raw_dir.mkdir(parents=True, exist_ok=True)
    odo_dir.mkdir(parents=True, exist_ok=True)
    for split, ids in seqs.items():
        raw_lines, odo_lines = [], []
        for seq in ids:
            rng = range(frames[seq]) if split == "test" else range(1, frames[seq] - 1)
            folder = f"{config.raw_date}/{drive_name(config, seq)}"
            raw_lines += [f"{folder} {f} l" for f in rng]
            odo_lines += [f"{seq} {f} l" for f in rng]
        (raw_dir / f"{split}_files.txt").write_text("\n".join(raw_lines) + "\n")
        (odo_dir / f"{split}_files.txt").write_text("\n".join(odo_lines) + "\n")


@contextlib.contextmanager
def _torch_threads(n: int):
    old = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _split_ids(config: WorldConfig, splits: tuple[str, ...], done: tuple[str, ...] = ()) -> list[int]:
    """The sequences that rendering `splits` adds to a world holding the splits `done`."""
    ids = config.split_sequences()
    have = {i for s in done for i in ids[s]}
    return sorted({i for s in splits for i in ids[s]} - have)


def _world_meta(config: WorldConfig, sequences: list[dict], K: np.ndarray, splits: tuple[str, ...]) -> str:
    meta = {
        "name": config.name,
        "generator_version": GENERATOR_VERSION,
        "config": config.to_dict(),
        "hash": config.short_hash(),
        "splits": config.split_sequences(),
        "rendered_splits": list(splits),
        "sequences": sequences,
        "image_size": {"width": config.width, "height": config.height},
        "K": K.tolist(),
        "camera_height": config.camera_height,
        "frame_rate_hz": FRAME_RATE_HZ,
    }
    return json.dumps(meta, indent=2, sort_keys=True) + "\n"


def generate_world(out_dir: str | os.PathLike, config: WorldConfig, progress: bool = True, splits=SPLITS) -> Path:
    """Render `config` into out_dir (odometry/, raw/, splits/, world.json); returns out_dir.

    splits: which splits' sequences to render (default all); `add_splits` renders the others later, and
    the frames come out the same either way (each sequence is seeded by the world's seed and its index).
    Atomic: everything goes into a temporary sibling folder, the COMPLETE marker is written last,
    then the folder is renamed into place (replacing an existing out_dir).
    """
    splits = _check_splits(splits)
    if not splits:
        raise ValueError("splits must name at least one of train, val, test")
    out_dir = Path(out_dir).absolute()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    start = time.time()
    try:
        with _torch_threads(config.threads):
            date_dir = tmp / "raw" / config.raw_date
            date_dir.mkdir(parents=True)
            K = config.intrinsics()
            write_raw_calib(date_dir, K, config.width, config.height)
            frames = config.all_frames
            render = _split_ids(config, splits)
            bar = tqdm(total=sum(frames[i] for i in render), desc=f"synthetic world {out_dir.name}", unit="frame",
                       disable=not progress)
            sequences = [_write_sequence_meta(tmp, config, i, n, write=i in render) for i, n in enumerate(frames)]
            _render_all(tmp, config, bar, render)
            bar.close()
            seqs = config.split_sequences()
            _write_splits(tmp, config, {s: seqs[s] for s in splits})
            (tmp / "world.json").write_text(_world_meta(config, sequences, K, splits))
            (tmp / COMPLETE_MARKER).write_text(config.short_hash() + "\n")
        if out_dir.exists():
            old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
            out_dir.rename(old)
            tmp.rename(out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if progress:
        print(f"wrote {out_dir} in {time.time() - start:.1f} s")
    return out_dir


def add_splits(path: str | os.PathLike, config: WorldConfig, splits, progress: bool = True) -> Path:
    """Render the sequences of `splits` that the complete world at `path` (of `config`) lacks; returns path.

    They are rendered into a temporary folder inside the world and moved into place, then the split files
    are written, and world.json's `rendered_splits` last: an interrupted call leaves the world as it was
    (the next call renders those sequences again). Callers hold `_world_lock(path)` (ensure_world and
    complete_world do).
    """
    path = Path(path).absolute()
    splits = _check_splits(splits)
    done = rendered_splits(path)
    if not done:
        raise ValueError(f"{path} is not a complete synthetic world (no {COMPLETE_MARKER} marker)")
    meta = json.loads((path / "world.json").read_text())
    if meta.get("hash") != config.short_hash():
        raise ValueError(f"{path} holds the world of config hash {meta.get('hash')}, not {config.short_hash()}")
    new = tuple(s for s in splits if s not in done)
    if not new:
        return path
    start = time.time()
    tmp = path / f".add-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        render = _split_ids(config, new, done)
        frames = config.all_frames
        with _torch_threads(config.threads):
            bar = tqdm(total=sum(frames[i] for i in render), desc=f"synthetic world {path.name} ({', '.join(new)})",
                       unit="frame", disable=not progress)
            for i in render:
                _write_sequence_meta(tmp, config, i, frames[i])
            _render_all(tmp, config, bar, render)
            bar.close()
        for i in render:
            odo, drive = _layout(Path(), config, i)
            for rel in (odo, drive, Path("odometry") / "poses" / f"{i:02d}.txt"):
                dst = path / rel
                if dst.is_dir():
                    shutil.rmtree(dst)  # left by an interrupted call
                dst.parent.mkdir(parents=True, exist_ok=True)
                (tmp / rel).replace(dst)
        _write_splits(path, config, {s: config.split_sequences()[s] for s in new})
        meta["rendered_splits"] = list(_check_splits(done + new))
        atomic_write_text(path / "world.json", json.dumps(meta, indent=2, sort_keys=True) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if progress:
        print(f"added the {', '.join(new)} split(s) to {path} in {time.time() - start:.1f} s")
    return path


def world_path(root: str | os.PathLike, config: WorldConfig) -> Path:
    """Where ensure_world keeps `config`: root/<name>-<short hash>."""
    return Path(root).absolute() / f"{config.name}-{config.short_hash()}"


@contextlib.contextmanager
def _world_lock(path: Path):
    """An exclusive flock on path's sibling .<name>.lock: one process at a time writes the world at path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f".{path.name}.lock", "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


def complete_world(path: str | os.PathLike, splits=SPLITS, progress: bool = True) -> Path:
    """The complete world folder at `path` with `splits` rendered: the ones it lacks are added from its own
    world.json config (a cached world first used for training gets its test split this way)."""
    path = Path(path).absolute()
    splits = _check_splits(splits)
    if is_complete(path, splits):
        return path
    if not is_complete(path, ()):
        raise ValueError(f"{path} is not a complete synthetic world (no {COMPLETE_MARKER} marker); regenerate it")
    with _world_lock(path):
        if not is_complete(path, splits):
            config = WorldConfig.from_dict(json.loads((path / "world.json").read_text())["config"])
            add_splits(path, config, splits, progress=progress)
    return path


def ensure_world(root: str | os.PathLike, config: WorldConfig, progress: bool = True, splits=SPLITS) -> Path:
    """The cached world of `config` under root holding `splits` (default all): generated with just those if
    missing, incomplete or written by an older generator version, the missing splits added if it lacks them
    (`add_splits`), never regenerated when complete and current. Safe for concurrent callers (e.g. DDP ranks): an exclusive flock on root/.<name>-<hash>.lock
    serialises them, and whoever comes second finds the world complete."""
    splits = _check_splits(splits)
    path = world_path(root, config)
    if is_complete(path, splits) and world_version(path) == GENERATOR_VERSION:
        return path
    with _world_lock(path):
        version = world_version(path)
        if version > GENERATOR_VERSION:
            check_generator_version(path)  # refused: another roadsfm's cache, never overwritten or read wrongly
        if not is_complete(path, ()) or version < GENERATOR_VERSION:
            # a cache folder is this code's to write: one of an older generator (e.g. without vehicle masks) is
            # rendered anew, the same config's frames with what the current version writes beside them
            generate_world(path, config, progress=progress, splits=splits)
        elif not is_complete(path, splits):
            add_splits(path, config, splits, progress=progress)
    return path
