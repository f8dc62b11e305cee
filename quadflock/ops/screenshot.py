"""A headless screenshot of a dashboard ``.rrd``: the native Rerun viewer on a virtual X display
(Xvfb) with software Vulkan (Mesa lavapipe), ``rerun --screenshot-to``.

Needs ``Xvfb`` unless a display is already set, and a Vulkan driver (Debian: ``apt-get
install xvfb mesa-vulkan-drivers``; Mesa's software OpenGL lacks the R32Float render target
the viewer needs); the viewer is the ``rerun`` executable of the installed rerun-sdk.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


class ScreenshotError(RuntimeError):
    pass


def _rerun_exe() -> str:
    cand = Path(sys.executable).parent / "rerun"
    if cand.exists():
        return str(cand)
    found = shutil.which("rerun")
    if not found:
        raise ScreenshotError("screenshot: the rerun viewer executable was not found (pip install rerun-sdk)")
    return found


def _free_display() -> int:
    for n in range(99, 199):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise ScreenshotError("screenshot: no free X display number")


def screenshot_rrd(rrd: Path, png: Path, size: str = "1600x900", timeout_s: float = 180.0,
                   renderer: str = "vulkan") -> Path:
    """Open ``rrd`` in the viewer (its blueprint: the 3D view and the panels) and save ``png``."""
    rrd, png = Path(rrd), Path(png)
    if not rrd.exists():
        raise ScreenshotError(f"screenshot: {rrd}: no such file")
    png.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.setdefault("LIBGL_ALWAYS_SOFTWARE", "1")
    lvp = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")
    if renderer == "vulkan" and lvp.exists():
        env.setdefault("VK_ICD_FILENAMES", str(lvp))  # Mesa's software Vulkan (lavapipe)
    env["RERUN_ANALYTICS"] = "0"
    xvfb = None
    try:
        if not env.get("DISPLAY"):
            exe = shutil.which("Xvfb")
            if exe is None:
                raise ScreenshotError("screenshot: no display and no Xvfb (apt-get install xvfb)")
            n = _free_display()
            w, h = (int(v) for v in size.split("x"))
            xvfb = subprocess.Popen([exe, f":{n}", "-screen", "0", f"{w + 64}x{h + 64}x24", "-nolisten", "tcp"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            deadline = time.monotonic() + 20
            while not Path(f"/tmp/.X11-unix/X{n}").exists():
                if xvfb.poll() is not None or time.monotonic() > deadline:
                    raise ScreenshotError("screenshot: Xvfb did not start")
                time.sleep(0.1)
            env["DISPLAY"] = f":{n}"
        with tempfile.TemporaryDirectory() as home:
            env["HOME"] = home  # a fresh viewer: no remembered layout or state
            env["XDG_DATA_HOME"] = env["XDG_CONFIG_HOME"] = env["XDG_CACHE_HOME"] = home
            cmd = [_rerun_exe(), "--renderer", renderer, "--window-size", size, "--hide-welcome-screen",
                   "--screenshot-to", str(png), str(rrd)]
            try:
                r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise ScreenshotError(f"screenshot: the viewer took more than {timeout_s:.0f} s") from None
        if r.returncode != 0 or not png.exists():
            tail = (r.stderr or r.stdout or "").strip().splitlines()[-1:] or ["no output"]
            raise ScreenshotError(f"screenshot: the viewer failed (exit {r.returncode}): {tail[0][:200]}")
        return png
    finally:
        if xvfb is not None:
            xvfb.terminate()
            try:
                xvfb.wait(5)
            except subprocess.TimeoutExpired:
                xvfb.kill()
