"""torch.compile with sphgnn's C++ kernels: their fake implementations held to the kernels, the
compiled graphs calling them forward and backward, a compiled training step equal to the eager
one, prepare_to_compile changing nothing but caches, and train.compile in the Trainer."""

import copy
from collections import Counter

import pytest
import torch
from torch._dynamo.backends.common import aot_autograd
from torch._dynamo.utils import counters
from torch._functorch.aot_autograd import make_boxed_func

from sphgnn.losses import multi_scale_loss
from sphgnn.nn import functional, kernels
from sphgnn.nn.tracing import is_exporting, is_traced, prepare_to_compile
from sphgnn.runtime import build_model, example_input


@pytest.fixture
def built():
    namespace = kernels.ops()
    if namespace is None or kernels.isa() == "scalar":
        pytest.skip("the C++ vector kernels do not run here")
    return namespace


def _samples(ops):
    """Each operator with arguments it takes (every float input needing no gradient: the fake
    implementations are what is checked, not autograd)."""
    g = torch.Generator().manual_seed(0)
    rows, channels, out, classes = 40, 6, 5, 2
    x = torch.randn(rows, channels, generator=g)
    readers = torch.randperm(4 * rows, generator=g) % rows  # every row read 4 times
    inverse = functional.gather_inverse(readers, rows)
    weight = torch.randn(classes * out, 4 * channels, generator=g)
    bias = torch.randn(classes * out, generator=g)
    grad = torch.randn(rows, out, generator=g)
    dy = torch.randn_like(x)
    y, mean, var, invstd = ops.batch_norm_act(x, None, None, x, 1e-5, True)
    values, which = ops.max_children(x)
    stats = [torch.zeros(channels), torch.ones(channels), torch.zeros((), dtype=torch.long)]
    return [
        (ops.gather_sum, (torch.randn(4 * rows, channels, generator=g), inverse, 4)),
        (ops.max_children, (x,)),
        (ops.max_children_backward, (torch.randn_like(values), which)),
        (ops.batch_norm_act, (x, torch.rand(channels), None, x, 1e-5, True)),
        (ops.batch_norm_act, (x.double(), None, None, None, 1e-5, False)),
        (ops.batch_norm_act_backward, (dy, x, y, mean, invstd, None, True, True)),
        (ops.batch_norm_act_backward, (dy, x, None, mean, invstd, None, False, False)),
        (ops.batch_norm_act_autograd, (x, None, None, None, *stats, 0.1, 1e-5, True)),
        (ops.stencil_linear, (x, readers, weight, bias, classes)),
        (ops.stencil_linear_autograd, (x, readers, inverse, weight, None, classes, False)),
        (ops.stencil_linear_backward_input, (grad, inverse, weight, classes, rows)),
        (ops.stencil_linear_backward_weight, (grad, x, readers, classes)),
        # bf16 features (under bf16 autocast): the statistics and sums stay fp32
        (ops.gather_sum, (torch.randn(4 * rows, channels).bfloat16(), inverse, 4)),
        (ops.max_children, (x.bfloat16(),)),
        (ops.max_children_backward, (torch.randn_like(values).bfloat16(), which)),
        (ops.batch_norm_act, (x.bfloat16(), torch.rand(channels), None, None, 1e-5, True)),
        (
            ops.batch_norm_act_backward,
            (dy.bfloat16(), x.bfloat16(), None, mean, invstd, None, False, True),
        ),
        (ops.batch_norm_act_autograd, (x.bfloat16(), None, None, None, *stats, 0.1, 1e-5, False)),
    ] + (
        []
        if kernels.stencil_linear_amx_ops(weight) is None
        else [
            (ops.stencil_linear_amx, (x.bfloat16(), readers, weight, bias, classes)),
            (ops.stencil_linear_amx_backward_weight, (grad, x.bfloat16(), readers, classes)),
        ]
    )


def test_each_kernels_fake_implementation_is_its_outputs_shapes_and_dtypes(built):
    samples = _samples(built)
    for op, args in samples:
        # fake against real outputs (shapes, dtypes, strides), also traced with symbolic sizes
        torch.library.opcheck(op, args, test_utils=("test_schema", "test_faketensor"))
    # every operator on tensors (the AMX ones where this CPU runs them)
    names = {n for n in torch._C._dispatch_get_all_op_names() if n.startswith("sphgnn::")}
    names -= {f"sphgnn::{n}" for n in ("kernel_isa", "limit_isa", "stencil_linear_amx_supported")}
    if kernels.stencil_linear_amx_ops(torch.zeros(1)) is None:
        names -= {"sphgnn::stencil_linear_amx", "sphgnn::stencil_linear_amx_backward_weight"}
    assert {op._qualified_op_name for op, _ in samples} == names


def _recording_backend():
    """An AOT backend that runs the graphs as they are and records the sphgnn operators each
    calls, and every operator: ``(backend, {"forward": [...], "backward": [...], "all forward":
    [...], "all backward": [...]})``."""
    seen = {"forward": [], "backward": [], "all forward": [], "all backward": []}

    def recorder(part):
        def compiler(gm, example_inputs):
            for node in gm.graph.nodes:
                name = getattr(node.target, "_schema", None)
                if node.op == "call_function" and name:
                    seen[f"all {part}"].append(name.name)
                    if name.name.startswith("sphgnn::"):
                        seen[part].append(name.name.removeprefix("sphgnn::"))
            return make_boxed_func(gm.forward)

        return compiler

    return aot_autograd(fw_compiler=recorder("forward"), bw_compiler=recorder("backward")), seen


def _model_and_loss(tiny_config, tmp_path, *overrides):
    config = tiny_config(tmp_path, *overrides)
    torch.manual_seed(0)
    model = build_model(config)
    x = example_input(config, 2)
    with torch.no_grad():
        shapes = [o.shape for o in model.eval()(x)]
    model.train()
    targets = [torch.rand(s) + 0.5 for s in shapes]
    masks = [torch.ones_like(t, dtype=torch.bool) for t in targets]

    def loss_of(inputs):
        return multi_scale_loss(model(inputs), targets, masks)

    return model, x, loss_of


def _step(model, loss_of, x):
    model.zero_grad(set_to_none=True)
    loss = loss_of(x)
    loss.backward()
    return loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters()}


@pytest.mark.parametrize("checkpointing", [False, True])
def test_a_compiled_step_calls_the_kernels_both_ways_and_equals_the_eager_step(
    built, tiny_config, tmp_path, kernel_call_recorder, checkpointing
):
    torch._dynamo.reset()
    overrides = [f"model.activation_checkpointing={checkpointing}"]
    model, x, loss_of = _model_and_loss(tiny_config, tmp_path, *overrides)
    start = copy.deepcopy(model.state_dict())
    with kernel_call_recorder() as eager_calls:
        eager_loss, eager_grads = _step(model, loss_of, x)
    eager_state = copy.deepcopy(model.state_dict())  # the running statistics, updated once

    model.load_state_dict(start)
    prepare_to_compile(model, x)
    backend, seen = _recording_backend()
    compiled = torch.compile(loss_of, backend=backend, fullgraph=True)  # a break raises
    loss, grads = _step(model, compiled, x)
    # the C++ autograd nodes traced through: their operators in the graphs, forward and backward
    assert set(seen["forward"]) == {"stencil_linear", "batch_norm_act", "max_children"}
    assert set(seen["backward"]) >= {
        "stencil_linear_backward_input",
        "stencil_linear_backward_weight",
        "batch_norm_act_backward",
        "max_children_backward",
        "gather_sum",
    }
    if not checkpointing:  # each layer's kernel, none on a PyTorch path (the recomputation's
        # operators are the partitioner's choice)
        assert Counter(seen["forward"] + seen["backward"]) == Counter(eager_calls.calls)
    # every gather's backward a gather (its cached inverse read), none autograd's scattered adds
    assert not [op for op in seen["all backward"] if "index_add" in op or "scatter" in op]
    torch.testing.assert_close(loss, eager_loss)
    for name, grad in eager_grads.items():
        torch.testing.assert_close(grads[name], grad, msg=name)
    state = model.state_dict()
    for name, value in eager_state.items():  # each BatchNorm's statistics moved once
        torch.testing.assert_close(state[name], value, msg=name)
    assert any(not torch.equal(start[n], v) for n, v in eager_state.items())


def test_prepare_to_compile_fills_the_caches_and_changes_nothing_else(tiny_config, tmp_path):
    model, x, _ = _model_and_loss(tiny_config, tmp_path)
    layouts = [m for m in model.modules() if hasattr(m, "_gathers")]
    for layout in layouts:
        layout._gathers.clear()
    state = copy.deepcopy(model.state_dict())
    rng = torch.get_rng_state()
    prepare_to_compile(model, x)
    assert model.training  # its mode restored
    assert torch.equal(torch.get_rng_state(), rng)
    for name, value in model.state_dict().items():
        assert torch.equal(value, state[name]), name
    stencils = [
        gather
        for layout in layouts
        for key, gather in layout._gathers.items()
        if key[0] == "stencil" and key[1] == x.size(0)
    ]
    assert stencils and all(inverse is not None for _, inverse in stencils)
    model.eval()
    prepare_to_compile(model, x)
    assert not model.training


def test_only_an_export_is_kept_from_the_kernels():
    assert not is_traced() and not is_exporting()
    seen = {}

    def probe(x):
        seen["compiling"] = (is_traced(), is_exporting())
        return x + 1

    torch._dynamo.reset()
    torch.compile(probe, backend="eager", fullgraph=True)(torch.zeros(2))
    assert seen["compiling"] == (True, False)

    class Probe(torch.nn.Module):
        def forward(self, x):
            return probe(x)

    torch.export.export(Probe(), (torch.zeros(2),))
    assert seen["compiling"] == (True, True)


@pytest.mark.slow
def test_train_compile_trains_as_the_eager_trainer_does(built, tiny_config, tmp_path):
    from sphgnn.training import Trainer

    torch._dynamo.reset()
    eager, compiled = (
        Trainer(tiny_config(tmp_path / str(c), f"train.compile={c}"), progress=False)
        for c in (False, True)
    )  # batches of 2
    batch = next(iter(eager._loader(eager.train_set)))
    counters.clear()
    eager_loss = eager.train_step(batch)
    assert counters["stats"]["unique_graphs"] == 0
    torch.testing.assert_close(compiled.train_step(batch), eager_loss)
    assert counters["stats"]["unique_graphs"] == 1  # the forward pass and the loss, one graph
    assert compiled._prepared == {tuple(batch["x"].shape)} and eager._prepared == set()
    for (name, p), q in zip(eager.model.named_parameters(), compiled.model.parameters()):
        torch.testing.assert_close(q.grad, p.grad, rtol=1e-4, atol=1e-6, msg=name)
    for trainer in (compiled, eager):
        trainer.close()
    # a whole run, batches of 3 and an epoch's last of 2, validation included
    config = tiny_config(tmp_path / "fit", "train.compile=true", "train.batch_size=3")
    trainer = Trainer(config, progress=False)
    assert trainer.fit()["equirect"]["MRE"] < 1.0 and trainer.step == 6
    # one graph more, of 3: the first trainer's (of 2) serves this one's model (the parameters
    # are inputs); none after a validation
    assert counters["stats"]["unique_graphs"] == 2
    shape = tuple(batch["x"].shape)
    assert trainer._prepared == {shape, (3, *shape[1:])}  # each shape prepared once
    trainer.close()


def test_compiling_before_any_eager_call_takes_the_pytorch_path_and_builds_nothing(
    built, monkeypatch
):
    torch._dynamo.reset()
    monkeypatch.setattr(kernels, "_state", {})  # as in a fresh process: nothing loaded yet
    x = torch.randn(64, 5)
    pooled = torch.compile(functional.max_of_children, fullgraph=True)(x)  # a build would break
    torch.testing.assert_close(pooled, x.view(16, 4, 5).max(dim=1).values)
    assert kernels._state == {}
    assert kernels.ops() is built  # the next eager call loads them
