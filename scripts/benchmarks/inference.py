"""The inference levers at batch 1."""

from __future__ import annotations

from pathlib import Path

import torch

from sphgnn.runtime import example_input
from studies.profiling import (
    INFERENCE_VARIANTS,
    inference_in_subprocess,
    inference_model,
)

from .common import model_config, ms


def section_inference(repeat: int) -> list[str]:
    """The inference levers at batch 1 against fp32, each in a fresh process."""
    import tempfile

    from sphgnn.runtime.onnx import export_onnx

    calls = max(3, repeat // 2)
    lines = [
        "## Inference levers",
        "",
        "Batch 1, width 1.0, random weights (seed 0), eval, no grad; each variant in a fresh "
        f"process, median of {calls} calls after a warm-up. *fp32*: the default: the fused "
        "stencil product (`sphgnn.backend.stencil_linear`) up to 128 channels, and wider "
        "layers' stencils gathered and multiplied 1024 rows at a time when there is no "
        "autograd; *no chunks*: those wider layers' stencils gathered whole before one "
        "product (`sphgnn.backend.chunk_rows = 0`, as in training); *bf16 autocast*: "
        "`--precision bf16` of predict and evaluate; *bf16 weights*: the model and input cast"
        " to bfloat16; *ONNX Runtime*: `sphgnn-export`'s file (fp32) run by onnxruntime, as "
        "`--checkpoint model.onnx` does. Difference: the largest absolute difference from "
        "fp32 over every output, relative to the largest fp32 output.",
        "",
        "| MR,TR | variant | forward (ms) | vs fp32 | difference |",
        "|---|---|---:|---:|---:|",
    ]
    for mr in (5, 6):
        config = model_config(mr, 2, 1.0)
        x = example_input(config, 1)
        with tempfile.TemporaryDirectory() as tmp:
            onnx_path = Path(tmp) / "model.onnx"
            variants = list(INFERENCE_VARIANTS)
            try:
                export_onnx(inference_model(config, "fp32"), config, onnx_path, check=False)
            except ImportError:  # onnx / onnxruntime not installed: pip install sphgnn[onnx]
                variants.remove("ONNX Runtime")
            with torch.no_grad():
                expect = inference_model(config, "fp32")(x)
                scale = max(float(e.abs().max()) for e in expect)
                results = {}
                for variant in variants:
                    got = inference_model(config, variant, str(onnx_path))(x)
                    error = max(float((g.float() - e).abs().max()) for g, e in zip(got, expect))
                    timing = inference_in_subprocess(config, 1, calls, variant, str(onnx_path))
                    results[variant] = (timing["forward"], error / scale)
        reference = results["fp32"][0]
        for variant, (t, error) in results.items():
            lines.append(f"| {mr},2 | {variant} | {ms(t)} | {t / reference:.2f}x | {error:.1e} |")
    lines.append("")
    return lines
