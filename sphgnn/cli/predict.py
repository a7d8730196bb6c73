"""Predict depth for equirectangular photos of any size.

    python scripts/predict.py pano.jpg more.png folder/ --checkpoint runs/demo/best.pt --out preds/
    python scripts/predict.py tilted.jpg --checkpoint best.pt --level   # by its GPano XMP pose
    python scripts/predict.py tilted.jpg --checkpoint best.pt --pitch 8 --roll -3

For each input: <name>_depth.png (uint16, millimetres: metres = value / 1000, at the input's size),
<name>_depth_color.png (a preview) and <name>.ply (coloured point cloud, up axis +z), written all
three or none. <name> is the file's stem; inputs that share one keep their suffix (pano_jpg,
pano_png) and, if that is not enough, their path (a__room_jpg). Existing outputs are kept unless
--overwrite. Every input is reported (written, skipped, failed) and the others go on.

Exit codes: 0 every input written; 1 some input failed (missing, unreadable, truncated, too large,
not 2:1, or an output could not be written); 3 none failed but some were skipped because their
outputs exist; 2 bad arguments or checkpoint (nothing ran).
"""

from __future__ import annotations

import math
import os
import sys
from collections import Counter
from pathlib import Path

from .._io import check_writable, real_path
from ..images import MAX_MEGAPIXELS, read_gpano_pose
from ..inference import OUTPUT_UNITS, DepthPredictor, output_paths
from . import (
    EXIT_USAGE,
    add_inference_options,
    command_parser,
    describe_error,
    error_boundary,
    keep_freed_memory,
)

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def expand(
    paths: list[str], out_dir: Path | None = None
) -> tuple[list[Path], list[tuple[Path, str]], int]:
    """The image files named or inside the named folders (sorted per folder; a file named twice
    once), the entries that cannot be predicted with the reason (a missing path, a folder named
    like an image), and how many files of a folder were left out as this command's own outputs
    (``*_depth.png``, ``*_depth_color.png`` inside ``out_dir``)."""
    files, problems, own = [], [], 0
    outputs = real_path(out_dir) if out_dir is not None else None
    for p in map(Path, paths):
        if p.is_dir():
            inside_out = outputs is not None and real_path(p) == outputs
            for f in sorted(p.iterdir()):
                if f.suffix.lower() not in IMAGE_SUFFIXES:
                    continue
                if inside_out and f.name.endswith(OUTPUT_SUFFIXES):
                    own += 1
                elif f.is_dir():
                    problems.append((f, "is a folder, not an image"))
                else:
                    files.append(f)
        elif p.exists() or os.path.lexists(p):
            files.append(p)  # a broken link is reported by the read, with its reason
        else:
            problems.append((p, "not found"))
    unique = {real_path(f): f for f in reversed(files)}  # the first mention of each file
    return [f for f in files if unique[real_path(f)] is f], problems, own


OUTPUT_SUFFIXES = tuple(p.name for p in output_paths("", "").values() if p.suffix == ".png")
"""How :meth:`~sphgnn.inference.DepthPredictor.predict_file` ends its images' names."""


def output_stems(files: list[Path]) -> list[str]:
    """A distinct output stem per input: the stem, then stem_suffix, then the path from the inputs'
    common folder (``a/room.jpg`` -> ``a__room_jpg``) for the names that still collide."""
    stems = [f.stem for f in files]
    for attempt in (1, 2):
        counts = Counter(stems)
        if all(counts[s] == 1 for s in stems):
            break
        resolved = [Path(real_path(f)) for f in files]
        base = Path(os.path.commonpath([r.parent for r in resolved])) if resolved else Path()
        for i, f in enumerate(files):
            if counts[stems[i]] > 1:
                suffixed = f"{f.stem}_{f.suffix.lstrip('.').lower()}" if f.suffix else f.stem
                if attempt == 1:
                    stems[i] = suffixed
                else:
                    parts = resolved[i].relative_to(base).parent.parts
                    stems[i] = "__".join([*parts, suffixed])
    return stems


def _camera(path: Path, args) -> tuple[float, float]:
    """The camera's ``(pitch, roll)`` to level ``path`` by: its GPano XMP pose with ``--level``
    when it states one, else ``--pitch`` / ``--roll``."""
    pose = read_gpano_pose(path) if args.level else None
    return pose if pose is not None else (args.pitch, args.roll)


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """``sphgnn-predict``: predict every input; returns the exit code (module docstring)."""
    keep_freed_memory()
    parser = command_parser(__doc__)
    parser.add_argument("inputs", nargs="+", help="images or folders of images")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--out", default="predictions")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    parser.add_argument(
        "--max-megapixels",
        type=float,
        default=MAX_MEGAPIXELS,
        help=f"refuse larger inputs before decoding them (default {MAX_MEGAPIXELS:g})",
    )
    parser.add_argument(
        "--level",
        action="store_true",
        help="level each panorama before predicting, by the camera pose its GPano XMP states "
        "(PosePitchDegrees, PoseRollDegrees), else by --pitch / --roll; depth is written in the "
        "input's own frame",
    )
    parser.add_argument(
        "--pitch", type=float, default=0.0, metavar="DEG", help="the camera's pitch (degrees)"
    )
    parser.add_argument(
        "--roll", type=float, default=0.0, metavar="DEG", help="the camera's roll (degrees)"
    )
    add_inference_options(parser, "depth map")
    args = parser.parse_args(argv)
    for name in ("pitch", "roll"):
        value = getattr(args, name)
        if not (math.isfinite(value) and abs(value) <= 180):
            print(
                f"error: --{name} must be an angle in [-180, 180], got {value:g}", file=sys.stderr
            )
            return EXIT_USAGE
    if not (math.isfinite(args.max_megapixels) and args.max_megapixels > 0):
        print(
            f"error: --max-megapixels must be a positive number, got {args.max_megapixels:g}",
            file=sys.stderr,
        )
        return EXIT_USAGE
    out_dir = check_writable(args.out, folder=True, name="--out")
    predictor = DepthPredictor(args.checkpoint, args.device, args.interpolation, args.precision)
    files, problems, own = expand(args.inputs, out_dir)
    if own:
        print(f"left out {own} files of {out_dir} that are this command's outputs", file=sys.stderr)
    for path, reason in problems:
        print(f"failed {path}: {reason}", file=sys.stderr)
    written = skipped = 0
    failed = len(problems)
    for path, stem in zip(files, output_stems(files)):
        try:
            tilt = _camera(path, args)
            out = predictor.predict_file(
                path,
                out_dir,
                stem,
                overwrite=args.overwrite,
                max_megapixels=args.max_megapixels,
                tilt=tilt,
            )
        except FileExistsError as exc:
            skipped += 1
            print(f"skipped {path}: {exc}", file=sys.stderr)
        except (ValueError, OSError, MemoryError) as exc:  # reported; the other inputs go on
            failed += 1
            print(f"failed {path}: {describe_error(exc)[0]}", file=sys.stderr)
        else:
            written += 1
            levelled = f" (levelled: pitch {tilt[0]:g}, roll {tilt[1]:g})" if any(tilt) else ""
            print(f"{path} -> {out['depth']}, {out['preview']}, {out['ply']}{levelled}")
    print(f"{written} written, {skipped} skipped, {failed} failed (outputs in {out_dir})")
    if written:
        print(OUTPUT_UNITS)
    return 1 if failed else 3 if skipped else 0


if __name__ == "__main__":
    sys.exit(main())
