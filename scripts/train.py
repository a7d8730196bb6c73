"""Train SphereDepth.

    python scripts/train.py                                   # configs/synthetic.yaml: CPU-sized, minutes
    python scripts/train.py --config configs/3d60.yaml --set data.root=/data/3d60 data.train_split=...
    python scripts/train.py --resume runs/synthetic           # continue exactly where it stopped
    python scripts/train.py --model equirect_unet --set model.width=0.1667 output.name=baseline
    torchrun --nproc_per_node 4 scripts/train.py --config configs/matterport3d.yaml ...
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sphgnn.training import ConfigError, Trainer, load_checkpoint, load_config
from sphgnn.training.config import apply_overrides

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "synthetic.yaml"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=None, help=f"YAML config (default: {DEFAULT_CONFIG.name}, or the "
                                                        "resumed run's own config)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="override config keys")
    parser.add_argument("--resume", help="a run folder or checkpoint to continue")
    parser.add_argument("--model", choices=("spheredepth", "equirect_unet"),
                        help="shortcut for --set model.name=... (equirect_unet: the 2-D baseline)")
    args = parser.parse_args(argv)
    if args.model:
        args.set = [*args.set, f"model.name={args.model}"]
    try:
        resume = args.resume
        if resume is not None:  # read once: the run's config (unless --config) and the state to restore
            path = Path(resume)
            resume = load_checkpoint(path / "last.pt" if path.is_dir() else path)
        if resume is not None and args.config is None:
            config = apply_overrides(resume["config"], args.set)
        else:
            config = load_config(args.config or DEFAULT_CONFIG, args.set)
        trainer = Trainer(config, resume=resume)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if trainer.main:
        print(f"run folder: {trainer.run_dir}  (device {trainer.device}, {trainer.world} process(es))", flush=True)
    trainer.fit()
    if trainer.main:
        print(f"checkpoints: {trainer.run_dir / 'last.pt'}, {trainer.run_dir / 'best.pt'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
