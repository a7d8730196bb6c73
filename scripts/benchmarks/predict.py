"""predict.py's time and peak memory against the input size."""

from __future__ import annotations

import sys
from pathlib import Path

from sphgnn.runtime import build_model, load_config

PREDICT_WORKER = """
import json, sys, time
from sphgnn.inference import DepthPredictor
predictor = DepthPredictor(sys.argv[1], device="cpu")
start = time.perf_counter()
predictor.predict_file(sys.argv[2], sys.argv[3], overwrite=True)
seconds = time.perf_counter() - start
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the parent through fork and exec
status = open("/proc/self/status").read().split("VmHWM:")[1].split()[0]
print(json.dumps({"seconds": seconds, "peak_mib": int(status) / 1024}))
"""


def section_predict(repeat: int) -> list[str]:
    """``predict.py``'s time and peak memory (a fresh process per size) against the input size."""
    import json
    import subprocess
    import tempfile

    import cv2

    from sphgnn.data import render_panorama
    from sphgnn.runtime import save_checkpoint

    lines = [
        "## Prediction against the input size",
        "",
        "`DepthPredictor.predict_file` (what `predict.py` runs per input: read and check the file, "
        "predict at the training size, interpolate a map of at most 1024 rows, resize to the "
        "input, write the depth PNG at the input's size, a preview and a point cloud of at most "
        "2048 / 1024 rows) on a JPEG of each size, with the synthetic default's model "
        "(untrained weights), in a fresh process each: wall time of the call (the first call of "
        "the process, sampling maps included) and the process's peak resident memory (Python, "
        "torch and the model included).",
        "",
        "| input | JPEG (MB) | time (s) | peak memory (MiB) |",
        "|---|---:|---:|---:|",
    ]
    config = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ckpt = save_checkpoint(
            tmp / "model.pt",
            {"model": build_model(config).state_dict(), "config": config.to_dict()},
        )
        rgb, _ = render_panorama(0, 470, 512, 1024)
        for h in (512, 1024, 2048, 5000):
            image = tmp / f"pano_{h}.jpg"
            cv2.imwrite(str(image), cv2.resize(rgb, (2 * h, h))[..., ::-1])
            out = subprocess.run(
                [sys.executable, "-c", PREDICT_WORKER, str(ckpt), str(image), str(tmp / "out")],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            r = json.loads(out.splitlines()[-1])
            size = image.stat().st_size / 1e6
            lines.append(f"| {2 * h}x{h} | {size:.1f} | {r['seconds']:.2f} | {r['peak_mib']:.0f} |")
    lines.append("")
    return lines
