"""The typed run config: dataclasses are the schema, checks in one place, YAML and --set kept."""

import dataclasses
import re
import typing

import pytest

from sphgnn.runtime import Config, ConfigError, apply_overrides, load_config
from sphgnn.runtime.config import _coerce, dump_config


def test_the_defaults_are_the_synthetic_default_file(root):
    built_in, from_file = load_config(), load_config(root / "configs" / "synthetic.yaml")
    assert built_in == from_file  # configs/synthetic.yaml spells the defaults out
    assert built_in.output.name == "synthetic" and built_in.model.mr + built_in.model.tr == 5


def test_attribute_access_and_a_plain_dict_round_trip():
    overrides = ["train.lr=2e-3", "model.kernel=mesh", "data.synthetic_sizes=[4,2,2]"]
    config = load_config(None, overrides)
    # "2e-3" is a string to YAML 1.1: read as the float the schema asks for
    assert config.train.lr == 0.002 and isinstance(config.train.lr, float)
    assert config.model.kernel == "mesh" and config.data.synthetic_sizes == [4, 2, 2]
    tree = config.to_dict()
    assert tree["train"]["lr"] == 0.002 and isinstance(tree["model"], dict)
    assert Config.from_dict(tree) == config
    assert load_config(None).to_dict() != tree
    assert "activation_checkpointing: false" in dump_config(config)


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.epoch=3", r"unknown config key 'train.epoch'; did you mean train.epochs"),
        (
            "model.kernel=meshh",
            r"'model.kernel' must be one of 'mesh', 'oriented', 'subdivnet', got 'meshh'; "
            r"did you mean 'mesh'\?",
        ),
        ("loss.kind=l2", r"'loss.kind' must be one of 'log', 'abs', 'berhu'"),
        ("train.batch_size=2.5", r"'train.batch_size' expects int, got 2.5"),
        ("data.jitter=1", r"'data.jitter' expects bool, got 1"),
        ("train.epochs=0", r"'train.epochs' must be a positive number, got 0"),
        ("train.batch_size=0", r"'train.batch_size' must be a positive number"),
        ("train.lr=-1", r"'train.lr' must be a positive number"),
        ("train.max_steps=0", r"'train.max_steps' must be null \(no limit\) or >= 1"),
        ("data.min_depth=20", r"data.min_depth \(20\) must be below data.max_depth \(16\)"),
        ("data.max_depth=-1", r"'data.max_depth' must be a positive number"),
        ("data.memory_cache_mb=-1", r"'data.memory_cache_mb' must be >= 0, got -1"),
        ("data.width=100", r"data.width must be 2 x data.height"),
        (
            "model.tr=2",
            r"model.mr \+ model.tr = 4 \+ 2 exceeds the spherical resolution of data.height=64 "
            r"\(SR 5.*raise data.height to 128",
        ),
        ("model.num_pools=5", r"model.num_pools must be in 1..model.mr = 4"),
        ("loss.weights=[1.0]", r"loss.weights needs 3 non-negative entries"),
        ("loss.weights=[0,0,0]", r"loss.weights needs 3 non-negative entries"),
        ("train.best_metric=accuracy", r"train.best_metric must be one of"),
        ("train.device=gpu", r"train.device must be auto, cpu, cuda or cuda:N"),
        (
            "data.synthetic_sizes=[0,1,1]",
            r"data.synthetic_sizes must be \[train, val, test\] counts",
        ),
        ("data.dataset=matterport3d", r"data.root \(the dataset folder\) is required"),
        ("model", r"must look like key.sub=value"),
        ("model=3", r"config key 'model' is a section"),
    ],
)
def test_every_bad_value_is_one_clear_error_naming_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, [override])


def test_a_coarser_sphere_than_the_image_is_allowed():
    # SR 4 on SR-5 images, as the paper's {5,1} ablation at SR 7
    config = load_config(None, ["model.mr=3"])
    assert config.model.mr + config.model.tr < 5


def test_real_datasets_need_their_split_lists(root):
    with pytest.raises(
        ConfigError, match=r"data.train_split \(a split list file\) is required for 3d60"
    ):
        load_config(root / "configs" / "3d60.yaml", ["data.root=/data"])
    # Stanford2D3D has official folds: no lists needed
    config = load_config(root / "configs" / "stanford2d3d.yaml", ["data.root=/data"])
    assert config.data.dataset == "stanford2d3d" and config.model.mr == 6


@pytest.mark.parametrize("name", ["../elsewhere", "a/b", "..", "."])
def test_the_run_folder_stays_inside_output_dir(name):
    with pytest.raises(ConfigError, match="output.name must be one folder name"):
        load_config(None, [f"output.name={name}"])
    assert load_config(None, ["output.name=run-2_b"]).output.name == "run-2_b"


def test_overrides_are_validated_again():
    config = load_config()
    with pytest.raises(ConfigError, match="train.epochs"):
        apply_overrides(config, ["train.epochs=-2"])


def test_the_yaml_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  lr: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml is not valid YAML"):
        load_config(bad)
    bad.write_text("train:\n  epohcs: 3\n")
    with pytest.raises(ConfigError, match="bad.yaml: unknown config key 'train.epohcs'"):
        load_config(bad)
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        load_config(bad)


def test_every_field_is_typed_and_its_type_is_enforced():
    """Every leaf field has a resolvable annotation that its own default satisfies, and a value of
    no fitting type (a mapping) is refused naming the key."""
    for section in dataclasses.fields(Config):
        if section.name == "seed":
            continue
        cls = type(getattr(Config(), section.name))
        assert cls.__doc__ and dataclasses.is_dataclass(cls)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key = f"{section.name}.{f.name}"
            default = getattr(getattr(Config(), section.name), f.name)
            assert _coerce(key, hints[f.name], default) == default, key
            with pytest.raises(ConfigError, match=re.escape(repr(key))):
                _coerce(key, hints[f.name], {"not": "a value"})


def test_the_schemas_choices_are_the_registries(monkeypatch):
    from sphgnn.nn import KERNELS, MeshConv

    with pytest.raises(ConfigError, match="'model.kernel' must be one of"):
        load_config(None, ["model.kernel=mine"])
    monkeypatch.setitem(KERNELS, "mine", MeshConv)  # a kernel registered: a valid config value
    assert load_config(None, ["model.kernel=mine"]).model.kernel == "mine"
