"""`python -m roadsfm.data.segment`: road masks for a whole KITTI tree from a semantic segmenter.

The segmenter is any `transformers` semantic-segmentation model (default assumption: a Cityscapes-trained
SegFormer, whose label 0 is `road`), loaded from a local folder (save_pretrained) or, when online, a hub
name. Masks are written where the dataset's mask rule looks for them (default `road_02/data/` beside
`image_02/data/` for raw drives, `road_2/` beside `image_2/` for odometry), as uint8 PNG 255 = road,
atomically, skipping masks that already exist.

Example:
    python -m roadsfm.data.segment --root /data/kitti_raw --layout raw \
        --model nvidia/segformer-b0-finetuned-cityscapes-1024-1024 --batch-size 4
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .io import DatasetError, read_image, write_mask
from .masks import MaskRule

# Cityscapes' train id of `road` (SegFormer's Cityscapes checkpoints use these ids)
CITYSCAPES_ROAD_ID = 0
# The vehicle classes (the vehicle masks of E_c, losses.vehicle_contact) by name, and their Cityscapes train ids
# (car 13, truck 14, bus 15, train 16, motorcycle 17, bicycle 18) for a model whose labels do not name them.
VEHICLE_LABELS = ("car", "truck", "bus", "train", "motorcycle", "bicycle")
CITYSCAPES_VEHICLE_IDS = (13, 14, 15, 16, 17, 18)
# ImageNet statistics: SegFormer's image processor default when a model folder has no preprocessor config
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
LAYOUTS = ("raw", "odometry")
_RAW_IMAGE_DIR = re.compile(r"^image_0[23]$")
_ODOM_IMAGE_DIR = re.compile(r"^image_[23]$")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


class SegmentError(RuntimeError):
    """The segmenter cannot be loaded or used (the message says what was tried)."""


@dataclass
class SegmentReport:
    written: int
    skipped: int
    total: int


def load_segmenter(name: str, device: str = "cpu", offline: bool = False):
    """(model, mean, std) of a semantic segmenter from a local folder or, failing that, a hub name
    (offline: only the local Hugging Face cache, no network retries)."""
    try:
        from transformers import AutoModelForSemanticSegmentation
    except ImportError as exc:  # transformers is an optional extra (pip install roadsfm[segment])
        raise SegmentError("the mask command needs `transformers` (pip install 'roadsfm[segment]')") from exc
    local = Path(name).expanduser()
    tried = []
    if local.is_dir():
        tried.append(f"local folder {local.resolve()}")
    else:
        tried.append(f"local folder {local.resolve()} (does not exist)")
    try:
        model = AutoModelForSemanticSegmentation.from_pretrained(str(local) if local.is_dir() else name,
                                                                 local_files_only=offline or local.is_dir())
    except Exception as exc:  # any hub / cache / format failure becomes one clear message
        if not local.is_dir():
            tried.append(f"hub name {name!r} " + ("in the local cache only (offline)" if offline else
                                                   "(needs a network connection or a cached copy)"))
        raise SegmentError(f"cannot load the segmentation model {name!r}; tried: {'; '.join(tried)}. "
                           f"Error: {type(exc).__name__}: {exc}") from exc
    mean, std = IMAGENET_MEAN, IMAGENET_STD
    pre = local / "preprocessor_config.json"
    if pre.is_file():
        cfg = json.loads(pre.read_text())
        mean, std = tuple(cfg.get("image_mean", mean)), tuple(cfg.get("image_std", std))
    return model.to(device).eval(), mean, std


def road_ids_of(model, road_label: str | None, road_ids: list[int] | None) -> list[int]:
    """Class ids counted as road: explicit ids, else the id of `road_label` in the model's labels, else 0."""
    if road_ids:
        return [int(i) for i in road_ids]
    id2label = {int(k): str(v).lower() for k, v in (getattr(model.config, "id2label", None) or {}).items()}
    label = (road_label or "road").lower()
    hits = [i for i, name in id2label.items() if name == label]
    if hits:
        return hits
    if road_label:
        raise SegmentError(f"the model has no label {road_label!r} (labels: {sorted(set(id2label.values()))[:20]})")
    return [CITYSCAPES_ROAD_ID]


def vehicle_ids_of(model, vehicle_ids: list[int] | None = None) -> list[int]:
    """Class ids counted as vehicles: explicit ids, else those of VEHICLE_LABELS in the model's labels, else
    Cityscapes' (CITYSCAPES_VEHICLE_IDS)."""
    if vehicle_ids:
        return [int(i) for i in vehicle_ids]
    id2label = {int(k): str(v).lower() for k, v in (getattr(model.config, "id2label", None) or {}).items()}
    hits = sorted(i for i, name in id2label.items() if name in VEHICLE_LABELS)
    return hits or list(CITYSCAPES_VEHICLE_IDS)


def find_images(root: str | os.PathLike, layout: str) -> list[Path]:
    """All colour camera images of a tree: raw `*/*/image_0{2,3}/data/*`, odometry `sequences/*/image_{2,3}/*`."""
    root = Path(root)
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if layout == "raw":
        dirs = [d / "data" for d in root.glob("*/*/image_*") if _RAW_IMAGE_DIR.match(d.name)]
    else:
        dirs = [d for d in (root / "sequences").glob("*/image_*") if _ODOM_IMAGE_DIR.match(d.name)]
    images = sorted(p for d in dirs if d.is_dir() for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise DatasetError(f"no colour camera images found under {root} for layout {layout!r}")
    return images


@torch.no_grad()
def predict_road(model, images: torch.Tensor, mean, std, road_ids: list[int],
                 inference_size: tuple[int, int] | None = None) -> torch.Tensor:
    """Road masks (B, H, W) bool for images (B, 3, H, W) float in [0, 1] (all of one size)."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
    size = tuple(images.shape[-2:])
    x = images
    if inference_size and tuple(inference_size) != size:
        x = F.interpolate(x, size=inference_size, mode="bilinear", align_corners=False, antialias=True)
    m = torch.tensor(mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    logits = model(pixel_values=(x - m) / s).logits
    logits = F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
    labels = logits.argmax(dim=1)
    return torch.isin(labels, torch.tensor(road_ids, device=labels.device))


def segment_tree(root: str | os.PathLike, layout: str, model: str, batch_size: int = 4, device: str = "cpu",
                 road_label: str | None = None, road_ids: list[int] | None = None,
                 inference_size: tuple[int, int] | None = None, mask_rule: MaskRule | None = None,
                 overwrite: bool = False, progress: bool = True, offline: bool = False, vehicles: bool = False,
                 vehicle_ids: list[int] | None = None) -> SegmentReport:
    """Write a road mask for every colour image of the tree that has none yet (all with overwrite).

    vehicles: write vehicle masks instead (the classes of vehicle_ids_of; default folder `vehicle_{cam}`, where
    data.vehicle_masks looks), the input of the vehicle contact term E_c."""
    from tqdm.auto import tqdm

    root = Path(root)
    rule = mask_rule or MaskRule(folder="vehicle_{cam}" if vehicles else "road_{cam}")
    images = find_images(root, layout)
    todo = [(p, rule.mask_path(p, root)) for p in images]
    skipped = 0 if overwrite else sum(m.is_file() for _, m in todo)
    if not overwrite:
        todo = [(p, m) for p, m in todo if not m.is_file()]
    if not todo:
        return SegmentReport(written=0, skipped=skipped, total=len(images))
    net, mean, std = load_segmenter(model, device, offline=offline)
    ids = vehicle_ids_of(net, vehicle_ids) if vehicles else road_ids_of(net, road_label, road_ids)
    written = 0
    pending: dict[tuple[int, int], list[tuple[Path, np.ndarray]]] = defaultdict(list)

    def flush(size):
        nonlocal written
        items = pending.pop(size)
        batch = torch.from_numpy(np.stack([a for _, a in items])).permute(0, 3, 1, 2).float().div_(255).to(device)
        masks = predict_road(net, batch, mean, std, ids, inference_size).cpu().numpy()
        for (mpath, _), mask in zip(items, masks):
            write_mask(mpath, mask)
        written += len(items)
        bar.update(len(items))

    # images of one size go into one batch; KITTI trees hold a handful of sizes
    with tqdm(total=len(todo), desc="vehicle masks" if vehicles else "road masks", unit="img", disable=not progress) as bar:
        for ipath, mpath in todo:
            arr = read_image(ipath)
            size = arr.shape[:2]
            pending[size].append((mpath, arr))
            if len(pending[size]) >= batch_size:
                flush(size)
        for size in list(pending):
            flush(size)
    return SegmentReport(written=written, skipped=skipped, total=len(images))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m roadsfm.data.segment", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="KITTI raw root (holds <date>/) or odometry root (holds sequences/)")
    parser.add_argument("--layout", required=True, choices=LAYOUTS)
    parser.add_argument("--model", required=True, help="local model folder (save_pretrained) or hub name (online)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--road-label", default=None, help="label name counted as road (default: 'road', else id 0)")
    parser.add_argument("--road-ids", type=int, nargs="+", default=None, help="class ids counted as road")
    parser.add_argument("--inference-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                        help="run the network at this size (default: the image's own)")
    parser.add_argument("--vehicles", action="store_true",
                        help="write vehicle masks (car, truck, bus, train, motorcycle, bicycle) instead of road masks: "
                             "the input of loss.vehicle_contact")
    parser.add_argument("--vehicle-ids", type=int, nargs="+", default=None,
                        help="class ids counted as vehicles (default: the model's labels of those classes, else Cityscapes' 13-18)")
    parser.add_argument("--mask-folder", default=None,
                        help="mask folder template replacing image_<cam> (default road_{cam}, or vehicle_{cam} with --vehicles)")
    parser.add_argument("--mask-root", default=None, help="write masks into this tree instead of beside the images")
    parser.add_argument("--overwrite", action="store_true", help="recompute masks that already exist")
    parser.add_argument("--offline", action="store_true", help="never contact the hub (local folder or cache only)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        report = segment_tree(args.root, args.layout, args.model, batch_size=args.batch_size, device=args.device,
                              road_label=args.road_label, road_ids=args.road_ids,
                              inference_size=tuple(args.inference_size) if args.inference_size else None,
                              mask_rule=MaskRule(folder=args.mask_folder or ("vehicle_{cam}" if args.vehicles else "road_{cam}"),
                                                 root=args.mask_root),
                              overwrite=args.overwrite, progress=not args.no_progress, offline=args.offline,
                              vehicles=args.vehicles, vehicle_ids=args.vehicle_ids)
    except (SegmentError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {report.written} {'vehicle' if args.vehicles else 'road'} masks, skipped {report.skipped} existing, {report.total} images")
    return 0


if __name__ == "__main__":
    sys.exit(main())
