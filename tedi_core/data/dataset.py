"""From a folder of BVH files to training windows.

folder -> clips (parsed, resampled to the target fps, encoded to features, cached on disk)
-> a deterministic train/validation split by file -> windows of K frames with a stride.

The cache lives in $TEDI_CACHE_DIR (default ~/.cache/tedi-stream) and is keyed by every file's
path, size and modification time plus the settings, so editing a file or changing fps
rebuilds it; it stores only tensors and plain data and loads with weights_only=True.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset
from tqdm import tqdm

from tedi_core.data.augment import Mirror, turn
from tedi_core.data.bvh import read_bvh
from tedi_core.data.contacts import ContactThresholds, foot_contacts
from tedi_core.data.features import encode
from tedi_core.data.motion import Motion, snap_fps
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.skeleton import Skeleton, find_root_joint

log = logging.getLogger(__name__)

CACHE_VERSION = 2
LABEL_KEYS = ("content", "style")


@dataclass(frozen=True)
class ClipInfo:
    path: str  # relative to the corpus folder, '/'-separated
    source_fps: float
    source_frames: int
    labels: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Corpus:
    """Every usable clip of a folder, encoded at one fps, sharing one skeleton."""

    root: str
    fps: float
    skeleton: Skeleton
    clips: tuple[ClipInfo, ...]
    features: tuple[Tensor, ...]  # per clip (N_i, C) float32
    skipped: tuple[str, ...]  # files left out, each with its reason

    @property
    def num_frames(self) -> int:
        return sum(int(f.shape[0]) for f in self.features)

    def split(self, val_fraction: float = 0.1) -> tuple[list[int], list[int]]:
        """(train, validation) clip indices, fixed by each file's path alone."""
        train: list[int] = []
        val: list[int] = []
        for i, clip in enumerate(self.clips):
            (val if is_validation_file(clip.path, val_fraction) else train).append(i)
        return train, val


def is_validation_file(relpath: str, val_fraction: float) -> bool:
    digest = hashlib.sha1(relpath.encode()).hexdigest()
    return int(digest[:8], 16) % 1000 < round(val_fraction * 1000)


def find_bvh_files(folder: str | os.PathLike[str]) -> list[Path]:
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"no such folder: {root}")
    return sorted(p for p in root.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file())


def default_cache_dir() -> Path:
    env = os.environ.get("TEDI_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "tedi-stream"


def load_corpus(
    folder: str | os.PathLike[str],
    fps: float = 30.0,
    thresholds: ContactThresholds | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> Corpus:
    """Load (or read from the cache) every BVH clip under `folder`, resampled to `fps`."""
    th = thresholds or ContactThresholds()
    files = find_bvh_files(folder)
    if not files:
        raise FileNotFoundError(f"no .bvh files under {folder}")
    root = Path(folder)
    key = _cache_key(root, files, fps, th)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cached = cache / f"corpus-{key}.pt"
    if cached.exists():
        try:
            return _from_cache(torch.load(cached, weights_only=True))
        except (RuntimeError, KeyError, ValueError, EOFError) as err:
            log.warning("ignoring unreadable cache %s: %s", cached, err)
    corpus = _build(root, files, fps, th, progress)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = cached.with_suffix(f".{os.getpid()}.tmp")  # several processes may build it at once
    torch.save(_to_cache(corpus), tmp)
    tmp.replace(cached)
    return corpus


def _build(
    root: Path, files: list[Path], fps: float, th: ContactThresholds, progress: bool
) -> Corpus:
    labels = read_labels(root)
    parsed = []
    skipped: list[str] = []
    for path in tqdm(files, desc="reading BVH", unit="file", disable=not progress):
        try:
            parsed.append((path, read_bvh(path)))
        except ValueError as err:  # BvhError is a ValueError
            skipped.append(f"{path.relative_to(root).as_posix()}: {err}")
    if not parsed:
        raise ValueError(f"no readable BVH file under {root}: {skipped[:3]}")
    roots = Counter(find_root_joint(bvh) for _, bvh in parsed)
    root_joint = roots.most_common(1)[0][0]
    skeleton = Skeleton.from_bvh(parsed[0][1], root_joint)
    tol = 1e-3 * skeleton.size()
    clips, feats = [], []
    for path, bvh in tqdm(parsed, desc="encoding", unit="clip", disable=not progress):
        rel = path.relative_to(root).as_posix()
        motion = Motion.from_bvh(bvh, root_joint)
        if not motion.skeleton.is_compatible(skeleton, tol):
            skipped.append(f"{rel}: skeleton differs from {parsed[0][0].name}'s")
            continue
        motion = Motion(skeleton, motion.rotations, motion.root_positions, motion.fps).resample(fps)
        contacts = foot_contacts(motion.global_positions(), skeleton, fps, th)
        feats.append(encode(motion, contacts).float())
        clips.append(ClipInfo(rel, snap_fps(bvh.fps), bvh.num_frames, labels.get(rel, {})))
    for reason in skipped:
        log.warning("skipped %s", reason)
    return Corpus(str(root), fps, skeleton, tuple(clips), tuple(feats), tuple(skipped))


def read_labels(root: Path) -> dict[str, dict[str, str]]:
    """Per-file labels: MANIFEST.csv (path, content, style columns) or each clip's .json."""
    out: dict[str, dict[str, str]] = {}
    manifest = root / "MANIFEST.csv"
    if manifest.exists():
        with manifest.open(newline="", encoding="utf-8") as fh:
            for row in csv.DictReader(fh):
                if "path" in row:
                    out[row["path"]] = {k: row[k] for k in LABEL_KEYS if row.get(k)}
        return out
    for sidecar in root.rglob("*.json"):
        bvh = sidecar.with_suffix(".bvh")
        if not bvh.exists():
            continue
        try:
            data = json.loads(sidecar.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(data, dict):
            rel = bvh.relative_to(root).as_posix()
            out[rel] = {k: str(data[k]) for k in LABEL_KEYS if k in data}
    return out


def _cache_key(root: Path, files: list[Path], fps: float, th: ContactThresholds) -> str:
    h = hashlib.sha256()
    h.update(json.dumps([CACHE_VERSION, fps, asdict(th)]).encode())
    for path in files:
        st = path.stat()
        h.update(f"{path.relative_to(root).as_posix()}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    manifest = root / "MANIFEST.csv"
    if manifest.exists():
        h.update(manifest.read_bytes())
    return h.hexdigest()[:24]


def _to_cache(corpus: Corpus) -> dict[str, Any]:
    return {
        "version": CACHE_VERSION,
        "root": corpus.root,
        "fps": corpus.fps,
        "skeleton": corpus.skeleton.to_dict(),
        "clips": [asdict(c) for c in corpus.clips],
        "features": list(corpus.features),
        "skipped": list(corpus.skipped),
    }


def _from_cache(data: dict[str, Any]) -> Corpus:
    if data.get("version") != CACHE_VERSION:
        raise ValueError("cache version mismatch")
    return Corpus(
        root=data["root"],
        fps=float(data["fps"]),
        skeleton=Skeleton.from_dict(data["skeleton"]),
        clips=tuple(ClipInfo(**c) for c in data["clips"]),
        features=tuple(data["features"]),
        skipped=tuple(data["skipped"]),
    )


def count_windows(lengths: Sequence[int], window: int, stride: int) -> tuple[int, int, int]:
    """(clips kept, frames in them, windows) for windows of `window` frames every `stride`."""
    kept = [n for n in lengths if n >= window]
    return len(kept), sum(kept), sum((n - window) // stride + 1 for n in kept)


class WindowDataset(Dataset[Tensor]):
    """Windows (C, K) of the chosen clips, optionally mirrored and turned at random.

    Windows are normalised with `normalizer`; with None they come raw (the trainer augments
    and normalises whole batches at once).
    """

    def __init__(
        self,
        features: Sequence[Tensor],
        window: int,
        stride: int,
        normalizer: Normalizer | None,
        mirror: Mirror | None = None,
        top_joints: Sequence[int] = (),
        turn_augment: bool = False,
    ) -> None:
        if window < 1 or stride < 1:
            raise ValueError("window and stride must be positive")
        self.features = list(features)
        self.window = window
        self.normalizer = normalizer
        self.mirror = mirror
        self.top_joints = list(top_joints)
        self.turn_augment = turn_augment
        self.index = [
            (c, s)
            for c, f in enumerate(self.features)
            for s in range(0, int(f.shape[0]) - window + 1, stride)
        ]
        if not self.index:
            raise ValueError(f"no clip is at least {window} frames long")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Tensor:
        clip, start = self.index[i]
        x = self.features[clip][start : start + self.window]  # (K, C)
        if self.mirror is not None and bool(torch.rand(()) < 0.5):
            x = self.mirror(x)
        if self.turn_augment:
            x = turn(x, torch.rand(()) * 2 * torch.pi, self.top_joints)
        if self.normalizer is not None:
            x = self.normalizer.normalize(x)
        return x.T.contiguous()  # (C, K)
