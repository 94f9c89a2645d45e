"""The second renderer (hdlr.diagrams.render_engines): RenderEngineGl renders the same scenes as
RenderEngineVtk, the same masks and depth; `--renderer gl` starts its own virtual X display
(hdlr.diagrams.virtual_display) and stops it after the process; the two engines are never mixed in
one process.

Every GL render runs in a subprocess without DISPLAY: with Mesa, a GL (GLX) context in a process
that holds VTK's (EGL) ends it with an X error, and this test process renders with VTK. The tests
are skipped, saying why, only where no X server can be started.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hdlr.experiments.dataset import generate_dataset
from hdlr.perception import bop
from hdlr.perception.dataset_config import DatasetConfig

ROOT = Path(__file__).resolve().parents[1]
# Small images and the ideal camera (the renders as they are); the command line's other defaults.
SMALL = DatasetConfig(images=4, seed=21, width=320, height=180, images_per_chunk=4,
                      sensing="ideal")


def _environment(keep_display: bool = False) -> dict:
    env = {k: v for k, v in os.environ.items() if keep_display or k != "DISPLAY"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.fixture(scope="module")
def gl_environment():
    """The environment a GL subprocess runs in: without DISPLAY (hdlr starts Xvfb), or with the
    DISPLAY this process has where Xvfb is missing; skips where neither gives an X server."""
    if shutil.which("Xvfb") is None:
        if not os.environ.get("DISPLAY"):
            pytest.skip("no X server can be started: DISPLAY is unset and Xvfb is not installed "
                        "(apt-get install xvfb, or `make install`)")
        return _environment(keep_display=True)
    probe = subprocess.run(
        [sys.executable, "-c", "from hdlr.diagrams.virtual_display import start_virtual_display as s; s().stop()"],
        env=_environment(), capture_output=True, text=True, timeout=60)
    if probe.returncode != 0:
        pytest.skip(f"no X server can be started: {probe.stderr.strip().splitlines()[-1:]}")
    return _environment()


def _run(args, env, timeout):
    result = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "XIO" not in result.stderr and "X Error" not in result.stderr, result.stderr[-2000:]
    return result


def _iou(a, b):
    union = np.logical_or(a, b).sum()
    return np.logical_and(a, b).sum() / union if union else 1.0


@pytest.mark.parametrize("appearance", ["train", "unseen"])
def test_gl_renders_the_same_masks_and_depth_as_vtk(tmp_path, gl_environment, appearance):
    """`hdlr dataset --renderer gl`, typed as is (no xvfb-run, no DISPLAY): the same poses as VTK's
    dataset of that seed, and the same visible masks (IoU >= 0.98) and depth."""
    config = DatasetConfig(**{**SMALL.__dict__, "appearance": appearance})
    generate_dataset(config, tmp_path / "vtk", workers=1, progress=False)
    _run([sys.executable, "-m", "hdlr.cli", "dataset", "--out", str(tmp_path / "gl"), "--images", "4",
          "--seed", "21", "--width", "320", "--height", "180", "--images-per-chunk", "4", "--sensing", "ideal",
          "--workers", "1", "--no-progress", "--renderer", "gl", "--appearance", appearance], gl_environment, 120)
    record = json.loads((tmp_path / "gl" / "dataset_config.json").read_text())
    assert record["renderer"] == "gl" and record["appearance"] == appearance
    scene = "train_pbr/000000"
    assert bop.read_json(tmp_path / "gl" / scene / "scene_gt.json") == bop.read_json(
        tmp_path / "vtk" / scene / "scene_gt.json")
    ious = []
    for vtk, gl in zip(bop.iter_samples(tmp_path / "vtk"), bop.iter_samples(tmp_path / "gl"), strict=True):
        for k, (a, b) in enumerate(zip(vtk.masks_visib, gl.masks_visib)):
            if a.sum() + b.sum() > 100:
                ious.append(_iou(a, b))
                assert ious[-1] >= 0.98, (vtk.im_id, k, ious[-1])
        both = (vtk.depth_mm > 0) & (gl.depth_mm > 0)
        assert both.mean() > 0.9
        assert np.median(np.abs(vtk.depth_mm[both] - gl.depth_mm[both])) < 1.0  # mm
        assert not np.array_equal(vtk.rgb, gl.rgb)  # another renderer, not a copy
    assert len(ious) >= 4, ious


def _process_gone(pid: int, timeout_s: float = 10.0) -> bool:
    """Whether process `pid` has ended (gone, or a zombie waiting for init to reap it)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.1)
    return False


def test_the_virtual_display_starts_where_none_is_set_and_stops_with_the_process(gl_environment):
    if "DISPLAY" in gl_environment:
        pytest.skip("Xvfb is not installed: the GL tests use this process's DISPLAY")
    script = """
import os
from hdlr.diagrams.virtual_display import _started, ensure_display, virtual_display
display = ensure_display()
assert os.environ["DISPLAY"] == display and ensure_display() == display and len(_started) == 1
print(display, _started[0].server.pid)
del os.environ["DISPLAY"]
with virtual_display() as other:
    assert os.environ["DISPLAY"] == other != display and len(_started) == 1
assert "DISPLAY" not in os.environ
"""
    result = _run([sys.executable, "-c", script], gl_environment, 60)
    display, pid = result.stdout.split()
    assert display.startswith(":")
    assert _process_gone(int(pid)), "the virtual display outlived its process"


def test_mixing_the_two_engines_in_one_process_is_refused():
    from hdlr.diagrams.render_engines import make_render_engine
    from hdlr.perception.appearance import LightSpec

    make_render_engine("vtk", [0.5] * 3, [LightSpec("directional", "camera")])
    with pytest.raises(RuntimeError, match="cannot share a process"):
        make_render_engine("gl", [0.5] * 3, [LightSpec("directional", "camera")])
    with pytest.raises(ValueError, match="renderer must be one of vtk, gl, got 'ogre'"):
        make_render_engine("ogre", [0.5] * 3, [])


def test_a_gl_rendered_closed_loop_case_runs_end_to_end(tmp_path, gl_environment):
    """`hdlr run --renderer gl --appearance unseen` with the oracles (the loop, not perception, is
    what this checks): the case finishes, its images rendered by GL in the unseen family."""
    out = tmp_path / "run"
    _run([sys.executable, "-m", "hdlr.cli", "run", "--out", str(out), "--renderer", "gl", "--appearance", "unseen",
          "--estimator", "oracle", "--odometry", "oracle", "--no-replay", "--quiet"], gl_environment, 300)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["renderer"] == "gl" and summary["appearance"] == "unseen"
    assert summary["success"], summary["reason"]
    assert "renderer gl, appearance unseen" in (out / "report.md").read_text()
