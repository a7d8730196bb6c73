"""Panorama depth datasets: one base class, the three real datasets of the paper.

Every dataset yields the same sample: :class:`sphgnn.data.sample.ToSphere`'s dict when a
``to_sphere`` is given, else ``{"rgb", "gt", "name"}``. Depth is range in metres with 0 = invalid.

On-disk layouts (the community's split lists have one ``<rgb> <depth>`` pair per line, relative to
the dataset root; they are published with UniFuse, ``UniFuse/datasets/``):

* Stanford2D3D:
  ``area_X/pano/{rgb,depth}/camera_<hash>_<room>_<k>_frame_equirectangular_domain_{rgb,depth}.png``;
  depth uint16, metres = value / 512, 65535 = invalid. Without a list, the official fold 1 by area
  (train: areas 1, 2, 3, 4, 6; test: 5a, 5b).
* Matterport3D: ``<scene>/pano_skybox_color/<pano>.jpg`` + ``<scene>/pano_depth/<pano>.png``;
  depth uint16, metres = value / 4000, 0 = invalid.
* 3D60: ``<Set>/<i>_<house>_color_0_Left_Down_<angle>.png`` + ``..._depth_0_Left_Down_<angle>.exr``;
  float depth in metres, 0 / inf / NaN invalid. The angle suffix of the ECCV'18 lists names a yaw:
  the ``_0.0`` files are read and rolled right by ``W * angle / 360`` columns.
"""

from __future__ import annotations

import logging
import math
import os
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from .._checks import check_size
from .._io import real_path
from ..images import check_panorama, image_header, read_rgb
from ..metrics import MIN_DEPTH
from .transforms import resize

log = logging.getLogger(__name__)

"""A panorama's width / height may differ from 2 by this much (real 360 cameras give 1183x591)."""


@dataclass(frozen=True)
class SplitEntry:
    """One listed (colour, depth) pair of paths and where it was listed, for error messages."""

    rgb: Path
    depth: Path
    where: str  # "split.txt:12" or the folder it was found in, for error messages


def read_split_file(path: str | Path, root: str | Path) -> list[SplitEntry]:
    """Parse a ``<rgb> <depth>`` list (blank lines and ``#`` comments skipped), paths under
    ``root``."""
    path, root = Path(path), Path(root)
    if not path.is_file():
        raise FileNotFoundError(f"split file {path} not found")
    entries = []
    lines = path.read_text(encoding="utf-8-sig").splitlines()  # a BOM is not part of a path
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.split()
        if len(fields) != 2:
            raise ValueError(
                f"{path}:{number}: expected '<rgb path> <depth path>', got {line.strip()!r}"
            )
        for field in fields:
            if Path(field).is_absolute() or not _inside(root / field, root):
                raise ValueError(
                    f"{path}:{number}: {field!r} is not a path inside the dataset root {root} "
                    "(split lists name files relative to the root)"
                )
        entries.append(SplitEntry(root / fields[0], root / fields[1], f"{path}:{number}"))
    if not entries:
        raise ValueError(f"split file {path} lists no panoramas")
    return entries


def _inside(path: Path, root: Path) -> bool:
    """Whether ``path`` lies under ``root`` by its name (``..`` resolved, links not followed: a
    scene folder may be a symbolic link to another disk)."""
    return os.path.normpath(path.absolute()).startswith(os.path.normpath(root.absolute()) + os.sep)


def _check_exists(path: Path, where: str) -> None:
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found (listed at {where})")


def read_color(path: Path, where: str) -> np.ndarray:
    """RGB uint8 [H, W, 3] (grey and alpha are converted) with predict's checks
    (:func:`sphgnn.images.read_rgb`: truncation, size from the header), or a clear error naming
    the file and where it is listed."""
    try:
        return read_rgb(path)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{exc} (listed at {where})") from None
    except ValueError as exc:
        raise ValueError(f"colour image {exc} (listed at {where})") from None


def read_depth(
    path: Path, where: str, scale: float = 1.0, invalid: float | None = None
) -> np.ndarray:
    """Depth float32 [H, W] in metres: ``stored / scale``, with ``invalid`` (stored value)
    set to 0."""
    _check_exists(path, where)
    data = path.read_bytes()
    header = image_header(data)
    if header is not None and not header.complete:
        raise ValueError(
            f"depth image {path} (listed at {where}) is truncated (the file ends before the image "
            "does)"
        )
    try:
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    except cv2.error:
        raw = None
    if raw is None:
        raise ValueError(
            f"cannot read depth image {path} (listed at {where}): unreadable or truncated file"
        )
    if raw.ndim == 3:
        raw = raw[..., 0]
    if raw.dtype == np.uint8:
        raise ValueError(
            f"depth image {path} (listed at {where}) is 8-bit: depth is stored as 16-bit integers "
            f"(metres = value / {scale:g}) or floats, an 8-bit image is a picture of depth"
        )
    depth = raw.astype(np.float32) / np.float32(scale)
    if invalid is not None:
        depth[raw == invalid] = 0.0
    return depth


class PanoramaDataset(torch.utils.data.Dataset):
    """Base class: ``read(i)`` gives a (colour, depth) pair at any size; ``__getitem__`` checks it,
    resizes it to ``(height, width)``, augments it with ``transform`` and samples it to the sphere.

    Args:
        height, width: size every panorama is brought to (colour area/cubic, depth nearest).
        transform: ``t(rgb, depth, rng)`` (see :mod:`sphgnn.data.transforms`). Its generator is
            ``numpy.random.default_rng([augment_seed, epoch, i])``: the augmentation of a sample
            depends only on the seed, the epoch (:meth:`set_epoch`) and the index, whatever the
            number of workers or where a resumed run starts.
        to_sphere: e.g. :class:`sphgnn.data.ToSphere` (panorama -> sphere inputs and targets).
        augment_seed: seed of the augmentations.
    """

    max_depth: float = 16.0
    """Evaluation cap of the dataset's protocol (metres)."""
    expected_median_depth: tuple[float, float] | None = (1.0, 8.0)
    """Where the median depth of a sample of indoor panoramas lies (metres): outside it,
    :meth:`check` warns that the depth files may be in another unit (``None``: no check)."""
    depth_unit = "metres"
    """How the depth files store depth, for messages."""
    nonfinite_is_invalid = False
    """Whether inf / NaN are the dataset's own invalid marker (else they are masked with a
    warning)."""

    def __init__(
        self,
        height: int,
        width: int,
        transform: Callable | None = None,
        to_sphere: Callable | None = None,
        augment_seed: int = 0,
    ):
        self.height, self.width = check_size(height, width)
        self.transform, self.to_sphere = transform, to_sphere
        self.augment_seed, self.epoch = int(augment_seed), 0

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentations of ``epoch``."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        raise NotImplementedError

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample ``i`` as stored, at any size: RGB uint8 [H, W, 3] and depth float32 [H, W] (m)."""
        raise NotImplementedError

    def name(self, i: int) -> str:
        """The name of sample ``i`` (e.g. its file stem)."""
        raise NotImplementedError

    def where(self, i: int) -> str:
        """Where sample ``i`` comes from, for error messages."""
        return self.name(i)

    def checked(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``read(i)`` validated: same size, near 2:1, finite non-negative depth (bad values
        masked)."""
        rgb, depth = self.read(i)
        where = self.where(i)
        h, w = rgb.shape[:2]
        if depth.shape != (h, w):
            raise ValueError(
                f"{where}: depth is {depth.shape[0]}x{depth.shape[1]} but colour is {h}x{w}"
            )
        check_panorama(h, w, where)
        bad = ~np.isfinite(depth)
        if bad.any():
            if not self.nonfinite_is_invalid:
                warnings.warn(
                    f"{where}: {int(bad.sum())} NaN or infinite depth values masked as invalid",
                    RuntimeWarning,
                    stacklevel=2,
                )
            depth = np.where(bad, 0.0, depth).astype(np.float32)
        if (depth < 0).any():
            depth = np.maximum(depth, 0.0)
        return rgb, depth

    def check(
        self, min_depth: float = MIN_DEPTH, max_depth: float = 16.0, samples: int = 8
    ) -> None:
        """Check the data before a run uses it: every listed file exists (all of them), and
        ``samples`` panoramas spread over the set read, fit, and hold valid depth in
        ``(min_depth, max_depth]``. Raises ``FileNotFoundError`` / ``ValueError`` naming the
        file."""
        missing = self.missing_files()
        if missing:
            shown = "; ".join(missing[:3])
            raise FileNotFoundError(
                f"{len(missing)} listed file(s) of {type(self).__name__} not found: {shown}"
                + (" ..." if len(missing) > 3 else "")
            )
        n = len(self)
        medians = []
        for i in sorted({int(k) for k in np.linspace(0, n - 1, min(samples, n))} if n else ()):
            _, depth = self.checked(i)
            valid = (depth > min_depth) & (depth <= max_depth)
            if not valid.any():
                positive = depth[depth > 0]
                seen = f"median {np.median(positive):.3g} m" if positive.size else "all zero"
                raise ValueError(
                    f"{self.where(i)}: no depth in ({min_depth:g}, {max_depth:g}] m ({seen}): "
                    "check data.max_depth and the depth files' scale"
                )
            medians.append(float(np.median(depth[depth > 0])))
        low, high = self.expected_median_depth or (0.0, math.inf)
        median = float(np.median(medians)) if medians else None
        if median is not None and not low <= median <= high:
            log.warning(
                "%s: the median depth of %d panoramas is %.3g m, outside the %g-%g m of indoor "
                "panoramas: are the depth files in the unit this dataset stores (%s)?",
                type(self).__name__,
                len(medians),
                median,
                low,
                high,
                self.depth_unit,
            )

    def shared_panoramas(self, other: PanoramaDataset) -> list[Path]:
        """The panoramas this dataset and ``other`` both hold (none by default: generated
        splits are disjoint by construction)."""
        return []

    def missing_files(self) -> list[str]:
        """The listed files that do not exist, with where they were listed (none by default)."""
        return []

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range for {type(self).__name__} of {len(self)}")
        rgb, depth = resize(*self.checked(i), self.height, self.width)
        if self.transform is not None:
            rng = np.random.default_rng([self.augment_seed, self.epoch, i])
            rgb, depth = self.transform(rgb, depth, rng)
        if self.to_sphere is not None:
            return self.to_sphere(rgb, depth, self.name(i))
        return {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb)),
            "gt": torch.from_numpy(np.ascontiguousarray(depth)),
            "name": self.name(i),
        }


def warn_shared(train: PanoramaDataset, other: PanoramaDataset, split: str) -> list[Path]:
    """Warn once when the ``split`` set lists panoramas of the training set (a panorama trained
    on inflates every measure of it); returns them."""
    shared = train.shared_panoramas(other)
    if shared:
        log.warning(
            "%d panorama(s) of the %s split are also in the training split (first: %s): its "
            "measures are not of unseen panoramas; check the split lists",
            len(shared),
            split,
            shared[0],
        )
    return shared


class ListedPanoramas(PanoramaDataset):
    """A dataset given by :class:`SplitEntry` pairs; subclasses say how depth is stored."""

    depth_scale: float = 1.0
    depth_invalid: float | None = None

    @property
    def depth_unit(self) -> str:
        """How the depth files store depth (``metres = stored value / depth_scale``)."""
        if self.depth_scale == 1.0:
            return "metres"
        return f"metres = stored value / {self.depth_scale:g}"

    def shared_panoramas(self, other: PanoramaDataset) -> list[Path]:
        """The colour files this dataset and ``other`` both list."""
        if not isinstance(other, ListedPanoramas):
            return []
        mine = {real_path(e.rgb): e.rgb for e in self.entries}
        return sorted(mine[r] for r in {real_path(e.rgb) for e in other.entries} if r in mine)

    def __init__(self, entries: list[SplitEntry], height: int, width: int, **kwargs):
        super().__init__(height, width, **kwargs)
        self.entries = entries

    def __len__(self) -> int:
        return len(self.entries)

    def name(self, i: int) -> str:
        return self.entries[i].rgb.stem

    def where(self, i: int) -> str:
        e = self.entries[i]
        return f"{e.rgb} (listed at {e.where})"

    def missing_files(self) -> list[str]:
        """The listed colour and depth files that do not exist, with where they were listed."""
        return [
            f"{p} (listed at {e.where})"
            for e in self.entries
            for p in self._files(e)
            if not p.is_file()
        ]

    def _files(self, e: SplitEntry) -> tuple[Path, ...]:
        return e.rgb, e.depth

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        e = self.entries[i]
        return read_color(e.rgb, e.where), read_depth(
            e.depth, e.where, self.depth_scale, self.depth_invalid
        )


def blank_bands(rgb: np.ndarray, level: int = 2, share: float = 0.99) -> tuple[int, int]:
    """The numbers of rows at the top and at the bottom of a panorama [H, W, 3] that are blank:
    at least ``share`` of their pixels at most ``level`` in every channel (Stanford2D3D's
    panoramas have such bands where the camera saw nothing)."""
    dark = (rgb.max(axis=2) <= level).mean(axis=1) >= share
    top = int(np.argmin(dark)) if not dark.all() else len(dark)
    bottom = int(np.argmin(dark[::-1])) if not dark.all() else 0
    return top, bottom


class Stanford2D3D(ListedPanoramas):
    """Stanford2D3D panoramas (depth / 512 m, 65535 invalid), 512x1024 by default.

    ``split_file`` (a UniFuse-style list) wins; without it ``split`` picks from the official fold 1
    by area: ``"test"`` is areas 5a and 5b; ``"val"`` every 20th panorama of the training areas
    (the 20th, 40th, ... sorted by path) and ``"train"`` the others, so that a model is never
    selected on test data.

    The panoramas' blank top and bottom bands (:func:`blank_bands`: no colour was captured there)
    are made invalid in the depth, so that no model is asked, or scored, for depth it cannot see;
    ``blank_bands_invalid=False`` keeps their depth.
    """

    VAL_EVERY = 20
    """Without a list, the validation set is every 20th panorama of the training areas."""

    FOLD1 = {
        "train": ("area_1", "area_2", "area_3", "area_4", "area_6"),
        "test": ("area_5a", "area_5b"),
    }
    depth_scale = 512.0
    depth_invalid = 65535

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        split_file: str | Path | None = None,
        height: int = 512,
        width: int = 1024,
        blank_bands_invalid: bool = True,
        **kwargs,
    ):
        root = Path(root)
        self.blank_bands_invalid = blank_bands_invalid
        if split_file is not None:
            entries = read_split_file(split_file, root)
        else:
            if split not in ("train", "val", "test"):
                raise ValueError(
                    f"split must be 'train', 'val' or 'test' (official fold 1), got {split!r}"
                )
            entries = []
            for area in self.FOLD1["test" if split == "test" else "train"]:
                folder = root / area / "pano" / "rgb"
                for rgb in sorted(folder.glob("*_rgb.png")):
                    depth = rgb.parent.parent / "depth" / rgb.name.replace("_rgb.png", "_depth.png")
                    entries.append(SplitEntry(rgb, depth, str(folder)))
            if not entries:
                raise FileNotFoundError(
                    f"no Stanford2D3D panoramas under {root} for split {split!r}: expected "
                    f"{root}/<area>/pano/rgb/*_rgb.png for areas "
                    f"{', '.join(self.FOLD1['test' if split == 'test' else 'train'])}"
                )
            if split != "test":
                held_out = [k % self.VAL_EVERY == self.VAL_EVERY - 1 for k in range(len(entries))]
                entries = [e for e, out in zip(entries, held_out) if out == (split == "val")]
        super().__init__(entries, height, width, **kwargs)

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Panorama ``i``'s colour and depth, the blank bands' depth invalid (0)."""
        rgb, depth = super().read(i)
        if self.blank_bands_invalid:
            top, bottom = blank_bands(rgb)
            depth = depth.copy()
            depth[:top] = 0.0
            depth[depth.shape[0] - bottom :] = 0.0
        return rgb, depth


class Matterport3D(ListedPanoramas):
    """Matterport3D panoramas (UniFuse stitching; depth / 4000 m, 0 invalid), 512x1024 by
    default."""

    depth_scale = 4000.0
    depth_invalid = None  # 0 stays 0

    def __init__(
        self,
        root: str | Path,
        split_file: str | Path,
        height: int = 512,
        width: int = 1024,
        **kwargs,
    ):
        super().__init__(read_split_file(split_file, Path(root)), height, width, **kwargs)


_ANGLE = re.compile(r"_(-?\d+(?:\.\d+)?)$")


class ThreeD60(ListedPanoramas):
    """3D60 (360D) panoramas: colour PNG, float EXR depth (0 / inf / NaN invalid), 256x512 by
    default.

    A list line whose files end in ``_<angle>`` (0.0, 90.0, 180.0, 270.0) is read from the ``_0.0``
    files and rolled right by ``W * angle / 360`` columns.
    """

    max_depth = 10.0
    nonfinite_is_invalid = True

    def __init__(
        self,
        root: str | Path,
        split_file: str | Path,
        height: int = 256,
        width: int = 512,
        **kwargs,
    ):
        super().__init__(read_split_file(split_file, Path(root)), height, width, **kwargs)

    @staticmethod
    def angle(path: Path) -> tuple[Path, float]:
        """``(the _0.0 file, angle in degrees)`` of a listed path (angle 0 when there is no
        suffix)."""
        match = _ANGLE.search(path.stem)
        if match is None:
            return path, 0.0
        return path.with_name(path.stem[: match.start()] + "_0.0" + path.suffix), float(
            match.group(1)
        )

    def _files(self, e: SplitEntry) -> tuple[Path, ...]:
        return self.angle(e.rgb)[0], self.angle(e.depth)[0]

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Entry ``i`` read from its ``_0.0`` files and rolled right by its listed angle."""
        e = self.entries[i]
        rgb_path, angle = self.angle(e.rgb)
        depth_path, depth_angle = self.angle(e.depth)
        if angle != depth_angle:
            raise ValueError(
                f"{e.where}: colour and depth name different rotations ({angle} and {depth_angle})"
            )
        rgb = read_color(rgb_path, e.where)
        depth = read_depth(depth_path, e.where)
        shift = int(round(rgb.shape[1] * angle / 360.0))
        return np.roll(rgb, shift, axis=1), np.roll(depth, shift, axis=1)


__all__ = [
    "Matterport3D",
    "PanoramaDataset",
    "SplitEntry",
    "Stanford2D3D",
    "ThreeD60",
    "blank_bands",
    "read_color",
    "read_depth",
    "read_split_file",
    "warn_shared",
]
