from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys

import pytest
import torch
import yaml

from torchhdr.cli.main import main
from torchhdr.io import read_exr, read_image, read_stack
from torchhdr.pipeline import Pipeline


@pytest.fixture(scope="module")
def memorial(data_dir) -> pathlib.Path:
    p = data_dir / "stacks" / "memorial"
    if not p.is_dir():
        pytest.skip(f"memorial stack missing at {p}")
    return p


def _write_stack(folder: pathlib.Path, seed: int = 0, size=(24, 32), moving_objects: int = 0):
    """A synthetic stack written as 8-bit PNGs + stack.yaml; returns the SyntheticStack."""
    from torchhdr.io import write_image
    from torchhdr.testing import synthetic_stack

    s = synthetic_stack(height=size[0], width=size[1], moving_objects=moving_objects,
                        generator=torch.Generator().manual_seed(seed))
    folder.mkdir(parents=True)
    names = []
    for n in range(s.images.shape[1]):
        names.append(f"f{n}.png")
        write_image(folder / names[-1], s.images[0, n], bits=8)
    (folder / "stack.yaml").write_text(yaml.safe_dump({"images": names,
                                                       "exposure_times": s.exposure[0].tolist()}))
    return s


def _small_stack(folder: pathlib.Path, seed: int = 0, size=(24, 32)) -> pathlib.Path:
    _write_stack(folder, seed, size)
    return folder


def test_run_on_memorial_writes_outputs_that_read_back(memorial, tmp_path):
    out = tmp_path / "out"
    rc = main(["run", "merge_debevec", str(memorial), "--out", str(out), "--quiet"])
    assert rc == 0
    assert {p.name for p in out.iterdir()} >= {"memorial.exr", "memorial.png", "resolved_config.yaml", "run.json"}
    report = json.loads((out / "run.json").read_text())
    assert report["stacks"][0]["status"] == "ok" and report["device"] == "cpu"
    assert report["versions"]["torch"] == torch.__version__
    # the EXR holds exactly the radiance the pipeline computes
    stack = read_stack(memorial)
    pipe = Pipeline.from_config(out / "resolved_config.yaml")
    with torch.no_grad():
        expect = pipe({"images": stack.images[None], "exposure": stack.exposure[None].float()})
    got = read_exr(out / "memorial.exr")
    torch.testing.assert_close(got, expect["radiance"][0].float(), rtol=0, atol=0)
    png = read_image(out / "memorial.png")
    assert png.shape == (3, 768, 512)
    assert (png - expect["ldr"][0]).abs().max() <= 0.5 / 255 + 1e-6


def test_run_reports_bad_stack_and_continues(tmp_path):
    root = tmp_path / "stacks"
    _small_stack(root / "a", 0)
    _small_stack(root / "b", 1)
    bad = root / "c_bad"
    bad.mkdir()
    (bad / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    (bad / "y.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    rc = main(["run", "merge_debevec", str(root), "--out", str(out), "--quiet"])
    assert rc == 1
    statuses = {s["name"]: s for s in json.loads((out / "run.json").read_text())["stacks"]}
    assert statuses["a"]["status"] == "ok" and statuses["b"]["status"] == "ok"
    assert statuses["a"]["batch_size"] == 2  # same-size stacks run batched
    assert statuses["c_bad"]["status"] == "error" and "StackReadError" in statuses["c_bad"]["error"]
    assert (out / "a.exr").exists() and (out / "b.png").exists() and not (out / "c_bad.exr").exists()


def test_run_set_override_lands_in_resolved_config(tmp_path):
    _small_stack(tmp_path / "s")
    out = tmp_path / "out"
    rc = main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(out), "--quiet",
               "--set", "steps.0.args.smoothness=20.0"])
    assert rc == 0
    cfg = yaml.safe_load((out / "resolved_config.yaml").read_text())
    assert cfg["steps"][0]["args"]["smoothness"] == 20.0


def test_user_errors_exit_2_with_message(tmp_path, capsys):
    _small_stack(tmp_path / "s")
    assert main(["run", "no_such_config", str(tmp_path / "s"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file and not a shipped pipeline" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\ninputs: [images, exposure]\nsteps: [{op: merge.nope}]\noutputs: [radiance]\n")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown op 'merge.nope'" in err and "merge.debevec" in err
    assert main(["run", "merge_debevec", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(tmp_path / "o"),
                     "--device", "cuda"]) == 2
        assert "CUDA is not available" in capsys.readouterr().err


def test_calibrate_writes_csv_and_plot(memorial, tmp_path):
    csv, plot = tmp_path / "response.csv", tmp_path / "curve.png"
    assert main(["calibrate", str(memorial), "--method", "debevec", "--out", str(csv), "--plot", str(plot)]) == 0
    rows = [list(map(float, ln.split(","))) for ln in csv.read_text().splitlines()]
    g = torch.tensor(rows)
    assert g.shape == (256, 3)
    assert torch.allclose(g[128], torch.ones(3, dtype=g.dtype), atol=1e-6)  # scaled to 1 at mid-grey (level 128)
    assert (g[1:] >= g[:-1]).all()  # monotone
    assert read_image(plot).shape[0] == 3


def test_list_describe_validate(capsys):
    assert main(["list-ops"]) == 0
    out = capsys.readouterr().out
    assert "calibration.debevec" in out and "tonemap.reinhard2002" in out
    assert main(["describe", "merge.debevec"]) == 0
    out = capsys.readouterr().out
    assert "reads:   images, exposure, response" in out and "weights" in out
    assert main(["validate", "merge_debevec", "--show"]) == 0
    assert "calibration.debevec" in capsys.readouterr().out


def test_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--width", "96", "--height", "64"]) == 0
    for name in ("demo_stack.exr", "demo_stack.png", "report.txt", "run.json", "resolved_config.yaml"):
        assert (out / name).exists(), name
    report = (out / "report.txt").read_text()
    psnr = float(report.split("PSNR-mu of the radiance vs ground truth:")[1].split("dB")[0])
    assert psnr > 30.0, report


def test_console_script_runs(tmp_path):
    exe = shutil.which("torchhdr") or str(pathlib.Path(sys.executable).with_name("torchhdr"))
    res = subprocess.run([exe, "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and "torchhdr" in res.stdout


def test_run_isolates_a_stack_that_fails_inside_the_pipeline(tmp_path):
    """Same-size stacks run as one batch; when the batch fails inside the pipeline it is retried stack by stack, so
    only the culprit is reported and the others are still written."""
    from torchhdr.cli.main import run_stacks
    from torchhdr.core.errors import ValueRangeError

    class Picky(torch.nn.Module):  # a stand-in pipeline that refuses stacks whose first pixel is dark
        inputs = ["images", "exposure"]
        outputs = ["radiance"]
        last_timings: list = []

        def forward(self, sample, return_all=False):
            if bool((sample["images"][:, 0, 0, 0, 0] < 0.02).any()):
                raise ValueRangeError("images: picky pipeline refuses dark corners")
            return {"radiance": sample["images"].mean(dim=1)}

    root = tmp_path / "stacks"
    paths = [_small_stack(root / f"s{i}", i) for i in range(3)]
    dark = read_stack(paths[1])
    from torchhdr.io import write_image

    img = dark.images[0].clone()
    img[:, 0, 0] = 0.0
    write_image(paths[1] / dark.names[0], img, bits=8)
    statuses = {s["name"]: s for s in run_stacks(Picky(), paths, tmp_path / "out", device=torch.device("cpu"),
                                                   progress=False)}
    bright = [n for n in ("s0", "s2") if float(read_stack(root / n).images[0, 0, 0, 0]) >= 0.02]
    assert statuses["s1"]["status"] == "error" and "dark corners" in statuses["s1"]["error"]
    for n in bright:
        assert statuses[n]["status"] == "ok" and (tmp_path / "out" / f"{n}.exr").exists()
    assert bright, "test set-up: expected at least one stack with a bright first pixel"


def _read_csv(path):
    return torch.tensor([list(map(float, ln.split(","))) for ln in path.read_text().splitlines()])


@pytest.mark.parametrize("method", ["lee", "badki"])
def test_calibrate_rank_methods(memorial, tmp_path, method):
    out = tmp_path / f"{method}.csv"
    assert main(["calibrate", str(memorial), "--method", method, "--out", str(out), "--plot",
                 str(tmp_path / "p.png")]) == 0
    g = _read_csv(out)
    assert g.shape == (256, 3) and bool((g[1:] >= g[:-1]).all())
    assert torch.allclose(g[128], torch.ones(3, dtype=g.dtype), atol=1e-6)
    assert read_image(tmp_path / "p.png").shape[0] == 3


def test_calibrate_estimates_exposures_without_exif(tmp_path, capsys):
    from torchhdr.io import write_image
    from torchhdr.metrics import inverse_crf_rmse
    from torchhdr.testing import synthetic_stack

    s = synthetic_stack(generator=3, frames=3, stops=1.0, height=64, width=96, response="gamma")
    folder = tmp_path / "noexif"
    folder.mkdir()
    for n in range(3):
        write_image(folder / f"f{n}.png", s.images[0, n])
    out = tmp_path / "g.csv"
    assert main(["calibrate", str(folder), "--method", "debevec", "--out", str(out)]) == 2  # no times: an error
    assert "missing exposure" in capsys.readouterr().err
    assert main(["calibrate", str(folder), "--method", "badki", "--estimate-exposures", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    ratios = [float(v) for v in text.split("f2.png):")[1].split("\n")[0].split(",")]
    assert ratios[1] == pytest.approx(1.0)
    assert ratios[0] < 1.0 < ratios[2]  # frames ordered short to long, true 0.5, 1, 2
    g = _read_csv(out)
    assert g.shape == (256, 3) and bool((g[1:] >= g[:-1]).all())
    # without times the exponent is fixed by g(0.5) = 0.2 (seed 001 eq. 8): the right family, not the right gamma
    fam = min(float(inverse_crf_rmse(g.t().double().clamp_min(0) ** gm, s.inverse_response[0].double()))
              for gm in torch.linspace(0.3, 3.0, 271).tolist())
    assert fam < 0.02, fam


def test_run_save_weights_writes_one_map_per_frame(tmp_path):
    """--save weights inserts merge.weights with the merge's arguments: N maps that sum to 1 (8-bit rounding)."""
    _small_stack(tmp_path / "s")
    out = tmp_path / "out"
    rc = main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(out), "--quiet", "--save", "weights",
               "--set", "steps.1.args.weight_mode=luminance"])
    assert rc == 0
    maps = [read_image(out / f"s_weights_{n}.png") for n in range(3)]
    assert all(m.shape == (1, 24, 32) for m in maps)
    total = torch.stack(maps).sum(0)
    covered = total > 0
    assert float(covered.float().mean()) > 0.9
    assert float((total[covered] - 1).abs().max()) <= 1.5 / 255 + 1e-6
    cfg = yaml.safe_load((out / "resolved_config.yaml").read_text())
    assert cfg["steps"][1]["op"] == "merge.weights" and cfg["steps"][1]["args"]["estimator"] == "log"
    assert cfg["steps"][1]["args"]["weight_mode"] == "luminance" and "weights" in cfg["outputs"]
    nothing = tmp_path / "align_only.yaml"
    nothing.write_text(yaml.safe_dump({"version": 1, "inputs": ["images"], "steps": [{"op": "align.mtb"}],
                                       "outputs": ["shifts"]}))
    assert main(["run", str(nothing), str(tmp_path / "s"), "--out", str(tmp_path / "o2"), "--quiet",
                 "--save", "weights"]) == 2  # no merge or fusion to take weights from: a user error


def test_run_fuse_mertens_needs_no_exposure_times_and_saves_its_weights(tmp_path):
    """fuse_mertens runs on frames without any exposure information (no sidecar, no EXIF, no --exposures), which
    a merge still rejects; --save weights inserts fusion.mertens_weights with the fusion's arguments: N maps, the
    weights the fusion blends with (8-bit rounding), summing to 1."""
    from torchhdr.fusion import fuse_mertens, mertens_weights
    from torchhdr.io import write_image
    from torchhdr.testing import synthetic_stack

    s = synthetic_stack(height=40, width=56, generator=torch.Generator().manual_seed(4))
    folder = tmp_path / "bare"
    folder.mkdir()
    for n in range(3):
        write_image(folder / f"f{n}.png", s.images[0, n], bits=8)
    out = tmp_path / "out"
    rc = main(["run", "fuse_mertens", str(folder), "--out", str(out), "--quiet", "--save", "weights",
               "--set", "steps.0.args.exposedness=0.5"])
    assert rc == 0
    frames = read_stack(folder, require_exposure=False).images[None]
    args = {"contrast": 1.0, "saturation": 1.0, "exposedness": 0.5, "sigma": 0.2, "grey": "bt601",
            "arithmetic": "default"}
    fused = read_image(out / "bare.png")
    assert float((fused - fuse_mertens(frames, **args)[0]).abs().max()) <= 0.5 / 255 + 1e-6
    expect = mertens_weights(frames, **args)[0]
    maps = torch.stack([read_image(out / f"bare_weights_{n}.png") for n in range(3)])
    assert maps.shape == (3, 1, 40, 56)
    assert float((maps - expect).abs().max()) <= 0.5 / 255 + 1e-6
    assert float((maps.sum(0) - 1).abs().max()) <= 1.5 / 255 + 1e-6
    cfg = yaml.safe_load((out / "resolved_config.yaml").read_text())
    assert cfg["steps"][0] == {"op": "fusion.mertens_weights", "args": args} and "weights" in cfg["outputs"]
    report = json.loads((out / "run.json").read_text())["stacks"][0]
    assert report["status"] == "ok" and report["exposure_source"] == "none"
    assert main(["run", "merge_debevec", str(folder), "--out", str(tmp_path / "o3"), "--quiet"]) == 1
    report = json.loads((tmp_path / "o3" / "run.json").read_text())["stacks"][0]
    assert report["status"] == "error" and "missing exposure" in report["error"]


def test_run_keeps_8_bit_stacks_as_codes_only_when_every_images_reader_takes_them(tmp_path):
    """takes_codes: every shipped pipeline (fusion, calibrate + merge, aligned and deghosting ones) gets 8-bit
    stacks as uint8 codes, anything with a step that reads ``images`` as floats (patchmatch.search, renamed inputs)
    gets float32; the fused result is the same, the merged one the same to float32 rounding, with or without
    alignment."""
    from torchhdr.cli.main import run_stacks, takes_codes
    from torchhdr.fusion import fuse_mertens

    assert takes_codes(Pipeline.from_config("fuse_mertens"))
    mtb_fuse = {"version": 1, "inputs": ["images"], "steps": [{"op": "align.mtb"}, {"op": "fusion.mertens"}],
                "outputs": ["ldr", "shifts"]}
    assert takes_codes(Pipeline.from_config(mtb_fuse))
    for name in ("merge_debevec", "merge_robertson", "merge_granados"):
        assert takes_codes(Pipeline.from_config(name)), name
    from torchhdr.pipeline.config import shipped_configs

    for name in shipped_configs():
        assert takes_codes(Pipeline.from_config(name)), name
    consistency = {"version": 1, "inputs": ["images"], "outputs": ["mask"],
                   "steps": [{"op": "flow.gradient_constancy"}, {"op": "flow.consistency"}]}
    assert takes_codes(Pipeline.from_config(consistency))
    search = {"version": 1, "inputs": ["ldr", "images"], "outputs": ["nnf"], "steps": [{"op": "patchmatch.search"}]}
    assert not takes_codes(Pipeline.from_config(search))  # patchmatch.search reads float sources
    renamed = {"version": 1, "inputs": ["images", "ldr"], "outputs": ["weights"],
               "steps": [{"op": "fusion.mertens_weights", "in": {"images": "ldr"}}, {"op": "fusion.mertens_weights",
                                                                                    "in": {"mask": "images"}}]}
    assert not takes_codes(Pipeline.from_config(renamed))  # 'images' read as a mask
    folder = _small_stack(tmp_path / "s")
    got: dict = {}
    statuses = run_stacks(Pipeline.from_config("fuse_mertens"), [folder], tmp_path / "out",
                          device=torch.device("cpu"), progress=False, collect=got)
    assert statuses[0]["status"] == "ok"
    assert got["s"]["images"].dtype == torch.uint8
    frames = read_stack(folder).images[None]
    assert torch.equal(got["s"]["images"].to(torch.float32) / 255.0, frames[0])
    torch.testing.assert_close(got["s"]["ldr"], fuse_mertens(frames)[0], rtol=0, atol=0)
    merged: dict = {}
    run_stacks(Pipeline.from_config("merge_debevec"), [folder], tmp_path / "o2", device=torch.device("cpu"),
               progress=False, collect=merged)
    assert merged["s"]["images"].dtype == torch.uint8
    floats = Pipeline.from_config("merge_debevec")({"images": frames, "exposure": merged["s"]["exposure"][None]})
    torch.testing.assert_close(merged["s"]["radiance"], floats["radiance"][0], rtol=2e-6, atol=0.0)
    for name in ("merge_debevec_aligned", "merge_debevec_rotation", "fuse_mertens_aligned"):
        aligned: dict = {}
        run_stacks(Pipeline.from_config(name), [folder], tmp_path / name, device=torch.device("cpu"),
                   progress=False, collect=aligned)
        assert aligned["s"]["images"].dtype == (torch.float32 if name.endswith("rotation") else torch.uint8), name
        sample = {"images": frames, "exposure": aligned["s"]["exposure"][None]}
        floats = Pipeline.from_config(name)(sample)
        key = "ldr" if name.startswith("fuse") else "radiance"
        torch.testing.assert_close(aligned["s"][key], floats[key][0], rtol=2e-6, atol=0.0, msg=name)


def test_run_fuse_mertens_opencv_preset_on_real_frames_matches_cv2(data_dir, tmp_path):
    """The real fusion scenes have no EXIF exposure times (fusion needs none); ``--set steps.0.preset=opencv``
    makes the shipped pipeline cv2.MergeMertens: the written PNG is within 3/255 + the 8-bit rounding of it."""
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    scene = data_dir / "fusion" / "SeaRock"
    if not scene.is_dir():
        pytest.skip(f"real test data missing: {scene}")
    out = tmp_path / "out"
    rc = main(["run", "fuse_mertens", str(scene), "--out", str(out), "--quiet", "--set", "steps.0.preset=opencv"])
    assert rc == 0
    ref = cv2.createMergeMertens().process([cv2.imread(str(f)) for f in sorted(scene.glob("*.jpg"))])
    ref = torch.from_numpy(np.ascontiguousarray(ref[..., ::-1])).permute(2, 0, 1).clamp(0, 1)
    ours = read_image(out / "SeaRock.png")
    assert ours.shape == ref.shape
    assert float((ours - ref).abs().max()) * 255 <= 3.0 + 0.5 + 1e-3
    cfg = yaml.safe_load((out / "resolved_config.yaml").read_text())
    assert cfg["steps"][0]["args"]["arithmetic"] == "opencv" and cfg["steps"][0]["args"]["exposedness"] == 0.0


def test_run_deghost_flow_saves_flow_and_aligned_frames(tmp_path):
    """deghost_flow runs end to end; --save flow writes one colour map per frame (the reference's is flat white:
    zero flow), --save aligned one frame per exposure; both listed in run.json."""
    from torchhdr.flow import flow_to_color

    s = _write_stack(tmp_path / "d", size=(48, 64), moving_objects=2)
    out = tmp_path / "out"
    rc = main(["run", "deghost_flow", str(tmp_path / "d"), "--out", str(out), "--quiet", "--save", "flow",
               "--save", "aligned", "--set", "steps.3.args.warps=1", "--set", "steps.3.args.sor_iterations=2"])
    assert rc == 0
    report = json.loads((out / "run.json").read_text())
    written = report["stacks"][0]["outputs"]
    assert {"d.exr", "d.png", "d_flow_0.png", "d_flow_2.png", "d_aligned_0.png", "d_aligned_1.png"} <= set(written)
    ref_flow = read_image(out / "d_flow_1.png")
    assert ref_flow.shape == (3, 48, 64)
    white = flow_to_color(torch.zeros(1, 2, 2, 2))[0, :, 0, 0]
    assert torch.allclose(ref_flow[:, 0, 0], white, atol=1 / 255)
    # the reference frame is not moved by the shift alignment
    assert torch.allclose(read_image(out / "d_aligned_1.png"), s.images[0, 1], atol=0.5 / 255)
    rad = read_exr(out / "d.exr")
    assert torch.isfinite(rad).all() and float(rad.min()) >= 0


def test_run_save_flow_without_a_flow_step_is_a_config_error(tmp_path):
    _small_stack(tmp_path / "s")
    assert main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(tmp_path / "o"), "--quiet",
                 "--save", "flow"]) == 2
    assert main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(tmp_path / "o"), "--quiet",
                 "--save", "aligned"]) == 2


def test_run_threads_sets_torch_threads_for_the_run_and_restores_them(tmp_path, monkeypatch, capsys):
    """``--threads N`` runs the pipeline with N intra-op threads (recorded in run.json) and gives the caller's
    setting back afterwards (main() also runs in-process); the output does not depend on it."""
    _small_stack(tmp_path / "s")
    before = torch.get_num_threads()
    seen = []
    cli = sys.modules[main.__module__]  # the module (torchhdr.cli re-exports the function under its name)
    real = cli.run_stacks

    def spy(*a, **k):
        seen.append(torch.get_num_threads())
        return real(*a, **k)

    monkeypatch.setattr(cli, "run_stacks", spy)
    assert main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(tmp_path / "o1"), "--quiet",
                 "--threads", "1"]) == 0
    assert seen == [1] and torch.get_num_threads() == before
    assert json.loads((tmp_path / "o1" / "run.json").read_text())["threads"] == 1
    assert main(["run", "merge_debevec", str(tmp_path / "s"), "--out", str(tmp_path / "o2"), "--quiet"]) == 0
    assert seen == [1, before]
    a, b = read_exr(tmp_path / "o1" / "s.exr"), read_exr(tmp_path / "o2" / "s.exr")
    assert torch.equal(a, b)


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_threads_must_be_a_positive_integer(tmp_path, value, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "merge_debevec", str(tmp_path), "--out", str(tmp_path / "o"), "--threads", value])
    assert exc.value.code == 2
    assert "expected a positive integer number of CPU threads" in capsys.readouterr().err
