"""Train SphereDepth (or the equirectangular baseline): ``sphgnn-train``, ``scripts/train.py``.

python scripts/train.py                         # the synthetic default: CPU-sized, minutes
python scripts/train.py --config configs/3d60.yaml --set data.root=/data/3d60 ...
python scripts/train.py --resume runs/synthetic  # continue exactly where it stopped
python scripts/train.py --model equirect_unet --set model.width=0.1667 output.name=baseline
torchrun --nproc_per_node 4 scripts/train.py --config configs/matterport3d.yaml ...
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..runtime import Config, apply_overrides, load_checkpoint, load_config
from ..runtime.checkpoint import checkpoint_config
from ..training import Trainer
from . import command_parser, error_boundary, keep_freed_memory, setup_logging


@error_boundary
def main(argv: list[str] | None = None) -> int:
    """``sphgnn-train``: train or resume a run; returns the exit code (:mod:`sphgnn.cli`)."""
    keep_freed_memory()
    parser = command_parser(__doc__)
    parser.add_argument(
        "--config",
        default=None,
        help="YAML config (default: the built-in synthetic default, "
        "configs/synthetic.yaml, or the resumed run's own config)",
    )
    parser.add_argument(
        "--set",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override config keys (repeatable)",
    )
    parser.add_argument("--resume", help="a run folder or checkpoint to continue")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start again in a run folder that already holds a run (its files are removed)",
    )
    parser.add_argument(
        "--model",
        choices=("spheredepth", "equirect_unet", "fusion"),
        help="shortcut for --set model.name=... (equirect_unet: the 2-D baseline; fusion: both)",
    )
    args = parser.parse_args(argv)
    if args.model:
        args.set = [*args.set, f"model.name={args.model}"]
    resume, overrides = args.resume, list(args.set)
    # read once: the run's config (unless --config) and the state to restore
    if resume is not None:
        if args.overwrite:
            raise ValueError(
                "--resume continues a run and --overwrite starts it again: pass one of them"
            )
        path = Path(resume)
        run_dir = path if path.is_dir() else path.parent
        checkpoint = path / "last.pt" if path.is_dir() else path
        if path.is_dir() and not checkpoint.is_file():
            raise FileNotFoundError(
                f"--resume {path}: not a run folder (it has no last.pt); start a run there "
                "without --resume"
            )
        resume = load_checkpoint(checkpoint)
        # the folder named is the run's folder, whatever the checkpoint recorded (a copied or
        # renamed run must never write into the original)
        overrides += [f"output.dir={run_dir.parent}", f"output.name={run_dir.name}"]
    if resume is not None and args.config is None:
        config: Config = apply_overrides(checkpoint_config(resume, args.resume), overrides)
    else:
        config = load_config(args.config, overrides)
    setup_logging()
    trainer = Trainer(config, resume=resume, overwrite=args.overwrite)
    trainer.fit()  # a stop signal or a diverged loss: the boundary's exit code (module docstring)
    if trainer.main:
        saved = [str(trainer.run_dir / n) for n in ("last.pt", "best.pt")]
        print(f"checkpoints: {', '.join(p for p in saved if Path(p).is_file())}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
