"""Contract tests over the registry and every shipped config, so nothing rots."""

from __future__ import annotations

import inspect

import pytest

from torchhdr.core.errors import ConfigError, RegistryError
from torchhdr.core.registry import HDROp
from torchhdr.pipeline import Pipeline, build_op, get_op, list_ops, load_config
from torchhdr.pipeline.config import CONFIG_DIR, shipped_configs

OPS = list_ops()


def test_registry_has_the_foundation_ops():
    for name in ("calibration.debevec", "merge.debevec", "merge.linear", "tonemap.reinhard2002"):
        assert name in OPS


@pytest.mark.parametrize("name", OPS)
def test_module_arguments_equal_function_keywords(name):
    spec = get_op(name)
    assert issubclass(spec.cls, HDROp)
    assert spec.function is not None, f"{name} registers no functional form"
    fn_kw = {
        k: p.default
        for k, p in inspect.signature(spec.function).parameters.items()
        if p.kind == p.KEYWORD_ONLY
    }
    mod_args = spec.arguments()
    assert set(mod_args) == set(fn_kw), f"{name}: module args {sorted(mod_args)} != function kwargs {sorted(fn_kw)}"
    for k, default in mod_args.items():
        assert default == fn_kw[k], f"{name}.{k}: module default {default!r} != function default {fn_kw[k]!r}"


@pytest.mark.parametrize("name", OPS)
def test_module_defaults_build_and_report_config(name):
    spec = get_op(name)
    op = build_op(name)
    assert op.op_name == name
    cfg = op.get_config()
    assert set(cfg) == set(spec.arguments())
    rebuilt = build_op(name, cfg)
    assert rebuilt.get_config() == cfg
    for k in cfg:
        assert f"{k}=" in op.extra_repr()


@pytest.mark.parametrize("name", OPS)
def test_unknown_argument_lists_valid_ones(name):
    spec = get_op(name)
    with pytest.raises(ConfigError, match="unknown argument.*no_such_arg.*valid arguments"):
        build_op(name, {"no_such_arg": 1})
    assert spec.inputs and spec.outputs
    assert spec.summary, f"{name} has no docstring summary"


CODES_OPS = [n for n in OPS if get_op(n).codes]


def test_codes_ops_are_the_ones_that_take_8_bit_stacks():
    assert set(CODES_OPS) == {"align.mtb", "align.row_column", "align.mtb_rotation", "align.homography",
                              "align.warp", "fusion.mertens", "fusion.mertens_weights",
                              "merge.debevec", "merge.linear", "merge.robertson", "merge.weights", "merge.flow",
                              "calibration.debevec", "calibration.robertson", "calibration.mitsunaga_nayar",
                              "calibration.grossberg_nayar", "calibration.lee", "calibration.badki", "imf.histogram",
                              "imf.reexpose", "imf.robust", "flow.gradient_constancy", "flow.consistency",
                              "deghost.sen2012"}


@pytest.mark.parametrize("name", CODES_OPS)
def test_codes_ops_give_the_float_result_for_uint8_codes(name):
    """An op registered with codes=True takes uint8 codes z for ``images`` with the result of the float frames
    z / 255 (what ``torchhdr run`` relies on when it keeps 8-bit stacks as codes): bit for bit, except the merges'
    values, to float32 rounding (their fast path reads per-code tables made by the float path's own operations;
    ATen's vector and scalar loops may round ``log`` an ulp apart: a few ulp of the estimate). An ``images``
    output that stays codes (align.warp by integer shifts only moves pixels) holds the codes of that result."""
    import torch

    from torchhdr.testing import synthetic_stack

    spec = get_op(name)
    shifts = [[2, -1], [0, 0], [-3, 1]]
    stack = synthetic_stack(height=40, width=57, shifts=shifts, generator=torch.Generator().manual_seed(5))
    x = stack.images
    z = x.mul(255.0).round_().to(torch.uint8)
    extra = {"exposure": stack.exposure, "response": stack.inverse_response, "shifts": stack.shifts,
             "flow": torch.zeros(*x.shape[:2], 2, *x.shape[3:])}
    assert spec.inputs[0] == "images" and set(spec.inputs[1:]) <= set(extra)
    args = [extra[k] for k in spec.inputs[1:]]
    kwargs = {k: extra[k] for k in spec.optional_inputs if k in extra}  # e.g. imf.reexpose's response
    config = {}
    if name == "calibration.grossberg_nayar":  # needs the real inverse EMoR basis
        from .conftest import DATA

        path = DATA / "crf" / "emor" / "invemor.txt"
        if not path.is_file():
            pytest.skip(f"real test data missing: {path}")
        config = {"basis": str(path)}
    op = build_op(name, config)
    with torch.inference_mode():
        got, want = op(z, *args, **kwargs), op(z.to(torch.float32) / 255.0, *args, **kwargs)
    got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
    for key, g, w in zip(spec.outputs, got, want):
        if key == "images" and g.dtype == torch.uint8:  # codes kept as codes: those of the float frames' result
            assert w.dtype == torch.float32 and torch.equal(g.to(torch.float32) / 255.0, w)
            continue
        assert g.dtype == w.dtype and g.shape == w.shape
        if name.startswith("merge.") and g.is_floating_point() and name != "merge.weights":
            torch.testing.assert_close(g, w, rtol=2e-6, atol=0.0)
        else:
            assert torch.equal(g, w)


def test_unknown_op_lists_valid_ones():
    with pytest.raises(RegistryError, match=r"unknown op 'merge.nope'; valid ops: .*merge.debevec"):
        get_op("merge.nope")


CONFIGS = sorted(shipped_configs().items())


@pytest.mark.parametrize("name,path", CONFIGS, ids=[n for n, _ in CONFIGS])
def test_shipped_config_builds_and_round_trips(name, path):
    pipe = Pipeline.from_config(path)
    again = Pipeline.from_config(pipe.to_config())
    assert again.to_config() == pipe.to_config()
    assert load_config(path)["outputs"] == pipe.outputs


PRESETS = sorted(CONFIG_DIR.glob("ops/*/*.yaml"))


@pytest.mark.parametrize("path", PRESETS, ids=[f"{p.parent.name}/{p.stem}" for p in PRESETS])
def test_op_presets_build(path):
    import yaml

    preset = yaml.safe_load(path.read_text())
    assert isinstance(preset, dict) and "op" in preset and "args" in preset, f"{path}: needs 'op' and 'args'"
    assert preset["op"].split(".")[0] == path.parent.name
    op = build_op(preset["op"], preset["args"])
    for k, v in preset["args"].items():
        assert op.get_config()[k] == v


def test_every_op_is_in_the_readme_table():
    import pathlib

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    for name in OPS:
        assert f"| `{name}` |" in readme, f"{name} missing from README's op table"


def _diff_inputs():
    import torch

    g = torch.Generator().manual_seed(11)
    return {
        "radiance": torch.rand(1, 3, 6, 7, generator=g, dtype=torch.float64) * 4 + 0.05,
        "images": torch.rand(1, 3, 3, 6, 7, generator=g, dtype=torch.float64) * 0.8 + 0.1,
        "exposure": torch.tensor([[1 / 60, 1 / 15, 1 / 4]], dtype=torch.float64),
        "response": torch.linspace(1e-3, 1.0, 256, dtype=torch.float64).pow(2.2).expand(1, 3, 256).contiguous(),
    }


def _presets_of(name):
    import yaml

    return [q for q in PRESETS if yaml.safe_load(q.read_text()).get("op") == name]


DIFF_CASES = [
    (n, p) for n in OPS if get_op(n).differentiable and set(get_op(n).inputs) <= set(_diff_inputs())
    for p in [None, *_presets_of(n)]
]


@pytest.mark.parametrize("name,preset", DIFF_CASES,
                         ids=[f"{n}-{'defaults' if p is None else p.stem}" for n, p in DIFF_CASES])
def test_differentiable_ops_backpropagate_with_defaults_and_every_preset(name, preset):
    """An op registered differentiable=True runs with inputs that require grad, with its defaults and with every
    shipped preset of it, and gives finite, non-zero gradients (the Drago ``opencv`` variant raised here)."""
    import torch
    import yaml

    spec = get_op(name)
    args = {} if preset is None else yaml.safe_load(preset.read_text())["args"]
    op = build_op(name, args)
    inputs = {k: v.clone() for k, v in _diff_inputs().items() if k in spec.inputs}
    for k in ("radiance", "images", "response"):
        if k in inputs:
            inputs[k].requires_grad_(True)
    extra = {"align.warp": {"shifts": torch.tensor([[[1, 0], [0, 0], [-1, 1]]])},
             "imf.reexpose": {"response": _diff_inputs()["response"].requires_grad_(True)}}.get(name, {})
    inputs.update({k: v for k, v in extra.items() if v.requires_grad})
    out = op(*[inputs[k] for k in spec.inputs], **extra)
    outs = [o for o in (out if isinstance(out, (tuple, list)) else [out]) if torch.is_tensor(o) and o.requires_grad]
    assert outs, f"{name}: no output requires grad"
    sum(o.sum() for o in outs).backward()
    grads = {k: v.grad for k, v in inputs.items() if v.requires_grad and v.grad is not None}  # None: unused input
    assert all(bool(torch.isfinite(gr).all()) for gr in grads.values()), (name, list(grads))
    assert any(bool((gr != 0).any()) for gr in grads.values()), name
