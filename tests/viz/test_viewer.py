"""The viewer launcher: argv, errors, process-group cleanup, web serving, headless PNG."""

from __future__ import annotations

import time
import urllib.request
from pathlib import Path

import pytest

from rad2cli.errors import Rad2InputError
from rad2cli.viz.inspect import rerun_executable
from rad2cli.viz.recording import Recorder
from rad2cli.viz.scene import log_rollout
from rad2cli.viz.viewer import (
    SCREENSHOT_PACKAGE,
    ViewerUnavailable,
    command_for,
    free_port,
    launch,
    open_viewer,
    stop,
)


@pytest.fixture
def rrd(tmp_path, make_trace) -> Path:
    with Recorder(tmp_path, "view", "sim") as rec:
        log_rollout(rec, make_trace())
    return tmp_path / "recording.rrd"


def _group_alive(pgid: int) -> bool:
    """Any live (non-zombie) process in group ``pgid``? Zombies count as dead: whether
    they are reaped depends on the machine's init, not on us."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            return True
    return False


def test_command_for(tmp_path):
    exe = str(rerun_executable())
    assert Path(exe).is_file()
    native = command_for(tmp_path / "r.rrd")
    assert native[:2] == [exe, str(tmp_path / "r.rrd")]
    assert native[native.index("--bind") + 1] == "127.0.0.1"
    web = command_for("r.rrd", web=True, port=9191)
    assert "--web-viewer" in web and web[web.index("--web-viewer-port") + 1] == "9191"
    assert web[web.index("--bind") + 1] == "127.0.0.1"
    shot = command_for("r.rrd", screenshot=tmp_path / "x.png", window_size="640x480", grpc_port=1234)
    assert "--headless" in shot and shot[shot.index("--port") + 1] == "1234"
    assert shot[shot.index("--window-size") + 1] == "640x480"
    assert shot[shot.index("--bind") + 1] == "127.0.0.1"


def test_missing_recording_is_an_input_error(tmp_path):
    with pytest.raises(Rad2InputError, match="recording not found"):
        open_viewer(tmp_path / "nope.rrd")


def test_native_without_display_is_a_clear_error(rrd, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerUnavailable, match="--web"):
        open_viewer(rrd)


def test_stop_kills_the_whole_group():
    proc = launch(["sh", "-c", "sleep 60 & sleep 60"])
    time.sleep(0.2)
    assert _group_alive(proc.pid)
    stop(proc, grace_s=1.0)
    assert proc.poll() is not None
    time.sleep(0.1)
    assert not _group_alive(proc.pid)


def test_web_viewer_serves_on_localhost(rrd):
    port = free_port()
    proc = launch(command_for(rrd, web=True, port=port))
    try:
        deadline, body = time.monotonic() + 20, b""
        while time.monotonic() < deadline and not body:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    body = r.read()
            except OSError:
                assert proc.poll() is None, "the web viewer exited"
                time.sleep(0.2)
        assert b"<html" in body.lower() or b"<!doctype" in body.lower()
    finally:
        stop(proc)
    assert not _group_alive(proc.pid)


def test_screenshot_png_or_clear_error(rrd, tmp_path):
    out = tmp_path / "shot.png"
    try:
        rc = open_viewer(rrd, screenshot=out, window_size="800x600", at_s=1.0, timeout_s=60)
    except ViewerUnavailable as err:
        # only acceptable where no software Vulkan is installed; the error must name it
        assert SCREENSHOT_PACKAGE in str(err)
        assert not any(Path(d).glob("lvp_icd*.json") for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")
                       if Path(d).is_dir()), f"lavapipe is installed but the screenshot failed: {err}"
        return
    assert rc == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000


def test_screenshot_without_vulkan_names_the_package(rrd, tmp_path, monkeypatch):
    # hide every Vulkan driver: rerun cannot find an adapter and exits
    monkeypatch.setenv("VK_ICD_FILENAMES", str(tmp_path / "none.json"))
    monkeypatch.setenv("VK_DRIVER_FILES", str(tmp_path / "none.json"))
    monkeypatch.setenv("WGPU_BACKEND", "vulkan")
    with pytest.raises(ViewerUnavailable, match=SCREENSHOT_PACKAGE):
        open_viewer(rrd, screenshot=tmp_path / "x.png", timeout_s=60)
    assert not (tmp_path / "x.png").exists()
