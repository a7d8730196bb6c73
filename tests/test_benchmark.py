"""The benchmark's own pieces: the peer network, the accelerator section's code path."""

import pytest
import torch

from sphgnn.runtime import load_config


def _small_config():
    """A {3,1} model of width 0.0625 on 32x64 panoramas: steps of milliseconds."""
    return load_config(
        None,
        ["model.mr=3", "model.tr=1", "model.width=0.0625", "model.num_pools=2"]
        + ["data.height=32", "data.width=64"],
    )


def test_the_peer_is_a_resnet50_encoder_with_a_full_resolution_decoder():
    from studies.peers import RESNET50_PARAMETERS, ResNet50EncoderDecoder, encoder_parameters

    torch.manual_seed(0)
    model = ResNet50EncoderDecoder().eval()
    assert encoder_parameters(model) == RESNET50_PARAMETERS  # torchvision's resnet50 minus fc
    x = torch.randn(1, 3, 64, 128)
    with torch.no_grad():
        assert model(x).shape == (1, 1, 64, 128)
        h = model.pool(model.stem(x))
        strides = []
        for stage in model.stages:
            h = stage(h)
            strides.append((64 // h.shape[-2], h.shape[1]))
    assert strides == [(4, 256), (8, 512), (16, 1024), (32, 2048)]


def test_the_device_section_runs_its_code_path_on_the_cpu():
    from benchmarks.device import section_device

    config = _small_config()
    lines = section_device(1, "cpu", [config], batch=2)
    rows = [line for line in lines if line.startswith("| 3,1 |")]
    assert [row.split(" | ")[2] for row in rows] == ["fp32", "bf16", "fp16"]
    assert all(row.split(" | ")[5] == "n/a" for row in rows)  # peak memory: CUDA only
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match="needs a CUDA GPU"):
            section_device(1, "cuda")


def test_the_sections_find_the_configs_they_measure():
    from benchmarks.common import CONFIGS

    assert (CONFIGS / "synthetic.yaml").is_file() and CONFIGS.parent.joinpath("sphgnn").is_dir()
    load_config(CONFIGS / "synthetic.yaml")  # what the training and data sections load


@pytest.mark.slow
def test_concurrent_steps_times_one_step_per_process_with_its_threads():
    from studies.profiling import concurrent_steps

    config = _small_config()
    times = concurrent_steps(config, 2, 1, batch=2, repeat=1)
    assert len(times) == 2 and all(0 < t < 60 for t in times)


@pytest.mark.slow
def test_the_compile_table_pairs_eager_and_compiled_steps_of_one_model_in_a_fresh_process():
    from studies.profiling import compile_in_subprocess

    config = _small_config()
    pair = compile_in_subprocess(config, rounds=1, batch=2)
    assert set(pair["median"]) == {"eager", "compiled"} and pair["first"] > 0
    eager, compiled = pair["median"]["eager"], pair["median"]["compiled"]
    assert pair["ratio"] == pytest.approx(compiled / eager)  # one round: its own ratio
