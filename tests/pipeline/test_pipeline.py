from __future__ import annotations

import pytest
import torch

from torchhdr.calibration import calibrate_debevec
from torchhdr.core.errors import ConfigError, RegistryError
from torchhdr.fusion import fuse_mertens
from torchhdr.merge import merge_debevec
from torchhdr.pipeline import Pipeline, apply_overrides, load_config
from torchhdr.testing import synthetic_stack
from torchhdr.tonemap import tonemap_reinhard2002

BASE = {
    "version": 1,
    "inputs": ["images", "exposure"],
    "steps": [
        {"op": "calibration.debevec", "args": {"samples": 50}},
        {"op": "merge.debevec"},
        {"op": "tonemap.reinhard2002"},
    ],
    "outputs": ["radiance", "ldr"],
}


def _cfg(**changes):
    import copy

    cfg = copy.deepcopy(BASE)
    cfg.update(changes)
    return cfg


def test_data_flow_checked_at_build_time():
    cfg = _cfg(steps=[{"op": "merge.debevec"}, {"op": "tonemap.reinhard2002"}])
    with pytest.raises(ConfigError, match=r"step 0 \(merge.debevec\) needs 'response'; available: images, exposure"):
        Pipeline.from_config(cfg)


def test_missing_output_is_reported():
    cfg = _cfg(outputs=["radiance", "flow"])
    with pytest.raises(ConfigError, match="outputs 'flow' are produced by no step"):
        Pipeline.from_config(cfg)


def test_unknown_op_and_argument_fail_at_build_time():
    with pytest.raises(RegistryError, match="unknown op 'merge.debevek'; valid ops:.*merge.debevec"):
        Pipeline.from_config(_cfg(steps=[{"op": "merge.debevek"}]))
    cfg = _cfg()
    cfg["steps"][1]["args"] = {"weigths": "hat"}
    with pytest.raises(ConfigError, match=r"step 1 \(merge.debevec\): unknown argument\(s\) weigths; valid arguments:"):
        Pipeline.from_config(cfg)


def test_bad_argument_value_names_the_step():
    cfg = _cfg()
    cfg["steps"][0]["args"] = {"samples": -3}
    with pytest.raises(ConfigError, match=r"step 0 \(calibration.debevec\).*samples"):
        Pipeline.from_config(cfg)


@pytest.mark.parametrize(
    "cfg, msg",
    [
        ({**BASE, "stepz": []}, r"unknown key\(s\) stepz; valid keys: version, name"),
        ({**BASE, "version": 2}, "unsupported version 2"),
        ({**BASE, "steps": []}, "'steps' must be a non-empty list"),
        ({**BASE, "steps": [{"op": "merge.debevec", "argz": {}}]}, r"step 0: unknown key\(s\) argz"),
        ({**BASE, "inputs": "images"}, "'inputs' must be a non-empty list"),
    ],
)
def test_schema_errors(cfg, msg):
    with pytest.raises(ConfigError, match=msg):
        load_config(cfg)


def test_rename_in_and_out():
    cfg = _cfg(steps=[
        {"op": "calibration.debevec", "out": {"response": "crf"}},
        {"op": "merge.debevec", "in": {"response": "crf"}, "out": {"radiance": "hdr"}},
        {"op": "tonemap.reinhard2002", "in": {"radiance": "hdr"}},
    ], outputs=["hdr", "ldr", "crf"])
    pipe = Pipeline.from_config(cfg)
    s = synthetic_stack(height=24, width=32, generator=torch.Generator().manual_seed(0))
    out = pipe({"images": s.images, "exposure": s.exposure})
    assert set(out) == {"hdr", "ldr", "crf"}
    with pytest.raises(ConfigError, match="renames unknown op key"):
        Pipeline.from_config(_cfg(steps=[{"op": "merge.debevec", "in": {"resp": "x"}}]))


def test_overrides():
    cfg = apply_overrides(BASE, ["steps.0.args.samples=100", "steps.1.args.weights=opencv", "outputs=[radiance]"])
    assert cfg["steps"][0]["args"]["samples"] == 100
    assert cfg["steps"][1]["args"] == {"weights": "opencv"}
    assert cfg["outputs"] == ["radiance"]
    assert BASE["steps"][0]["args"]["samples"] == 50  # input config not modified
    for bad, msg in [("steps.9.args.x=1", "index 9 out of range"), ("steps.0.args", "expected KEY=VALUE"),
                     ("nokey.x=1", "no key 'nokey'"), ("steps.x.args.a=1", "must be a list index")]:
        with pytest.raises(ConfigError, match=msg):
            apply_overrides(BASE, [bad])


def test_presets(tmp_path):
    (tmp_path / "mine.yaml").write_text("op: calibration.debevec\nargs: {samples: 33, smoothness: 5.0}\n")
    cfg = _cfg()
    cfg["steps"][0] = {"op": "calibration.debevec", "preset": "mine.yaml", "args": {"samples": 44}}
    path = tmp_path / "p.yaml"
    import yaml

    path.write_text(yaml.safe_dump(cfg))
    loaded = load_config(path, ["steps.0.args.smoothness=7.5"])
    # defaults < preset < step args < --set
    assert loaded["steps"][0]["args"] == {"samples": 44, "smoothness": 7.5}
    cfg["steps"][0]["preset"] = "missing"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match="preset 'missing' not found"):
        load_config(path)


def test_preset_override(tmp_path, monkeypatch):
    """--set steps.N.preset=NAME applies the preset over the file's step args and under the other --set
    overrides, whatever their order; it used to be accepted and silently ignored."""
    import yaml

    from torchhdr.pipeline.config import CONFIG_DIR

    opencv = yaml.safe_load((CONFIG_DIR / "ops" / "fusion" / "opencv.yaml").read_text())["args"]
    shipped = load_config("fuse_mertens")["steps"][0]["args"]
    assert shipped["exposedness"] == 1.0 and shipped["clip"] is True  # the file restates defaults the preset changes
    loaded = load_config("fuse_mertens", ["steps.0.preset=opencv"])
    assert loaded["steps"][0]["args"] == {**shipped, **opencv} and "preset" not in loaded["steps"][0]
    clip_then_preset = ["steps.0.args.clip=true", "steps.0.preset=opencv"]
    for order in (clip_then_preset, clip_then_preset[::-1]):
        args = load_config("fuse_mertens", order)["steps"][0]["args"]
        assert args["clip"] is True and args["exposedness"] == 0.0 and args["arithmetic"] == "opencv"
    fused = Pipeline.from_config("fuse_mertens", ["steps.0.preset=opencv"])
    x = synthetic_stack(height=24, width=32, generator=torch.Generator().manual_seed(1)).images
    torch.testing.assert_close(fused({"images": x})["ldr"], fuse_mertens(x, **opencv), rtol=0, atol=0)
    (tmp_path / "mine.yaml").write_text("args: {exposedness: 0.25}\n")
    monkeypatch.chdir(tmp_path)  # a path given on the command line is relative to the working directory
    assert load_config("fuse_mertens", ["steps.0.preset=mine.yaml"])["steps"][0]["args"]["exposedness"] == 0.25
    for bad, msg in [("steps.0.preset=nope", "preset 'nope' not found; presets for 'fusion': opencv"),
                     ("steps.3.preset=opencv", "index 3 out of range"), ("steps.0.preset=[1]", "name or path")]:
        with pytest.raises(ConfigError, match=msg):
            load_config("fuse_mertens", [bad])
    with pytest.raises(ConfigError, match="presets are resolved by load_config"):
        apply_overrides(BASE, ["steps.0.preset=opencv"])
    # swapping a step's operator: op and whole args first, then the preset (for the new op), then single args
    swap = ["steps.2.args.gamma=2.2", "steps.2.preset=drago_opencv", "steps.2.args={}", "steps.2.op=tonemap.drago2003"]
    step = load_config("merge_debevec", swap)["steps"][2]
    assert step["op"] == "tonemap.drago2003"
    assert step["args"] == {"variant": "opencv", "gamma": 2.2, "saturation": 1.0, "bias": 0.85}
    with pytest.raises(ConfigError, match="is for op 'tonemap.drago2003'"):
        load_config("merge_debevec", ["steps.2.preset=drago_opencv"])  # still tonemap.reinhard2002


def test_pipeline_equals_direct_calls_and_round_trips():
    s = synthetic_stack(batch=2, height=32, width=40, generator=torch.Generator().manual_seed(3))
    pipe = Pipeline.from_config(BASE)
    out = pipe({"images": s.images, "exposure": s.exposure}, return_all=True)
    g = calibrate_debevec(s.images, s.exposure, samples=50)
    rad, valid = merge_debevec(s.images, s.exposure, g)
    torch.testing.assert_close(out["response"], g)
    torch.testing.assert_close(out["radiance"], rad)
    torch.testing.assert_close(out["mask"], valid)
    torch.testing.assert_close(out["ldr"], tonemap_reinhard2002(rad))
    assert [n for n, _ in pipe.last_timings] == ["calibration.debevec", "merge.debevec", "tonemap.reinhard2002"]
    again = Pipeline.from_config(pipe.to_config())
    assert again.to_config() == pipe.to_config()
    torch.testing.assert_close(again({"images": s.images, "exposure": s.exposure})["ldr"], out["ldr"])


def test_missing_sample_key_at_run_time():
    pipe = Pipeline.from_config(BASE)
    with pytest.raises(ConfigError, match="pipeline input.*'exposure' missing"):
        pipe({"images": torch.rand(1, 3, 3, 8, 8)})


def test_step_errors_name_the_step():
    pipe = Pipeline.from_config(BASE)
    from torchhdr.core.errors import ExposureError

    with pytest.raises(ExposureError, match=r"step 0 \(calibration.debevec\)"):
        pipe({"images": torch.rand(1, 3, 3, 8, 8), "exposure": torch.tensor([[1.0, -1.0, 2.0]])})


def test_pipeline_moves_with_to(device):
    pipe = Pipeline.from_config(BASE).to(device)
    s = synthetic_stack(height=24, width=32, device=device, generator=torch.Generator().manual_seed(0))
    out = pipe({"images": s.images, "exposure": s.exposure})
    assert out["radiance"].device.type == device.type
