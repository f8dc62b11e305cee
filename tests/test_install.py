"""A non-editable install (issue 16, "install and versions"): the wheel built from this tree, installed
into a fresh venv that borrows this venv's third-party packages (nothing downloaded but the build
backend), works from an empty folder: ``--version``, ``plan`` and ``up`` on the configs shipped as
package data, and ``init`` writes editable copies. Measured on the shared 2-core machine: 33 s wall (162 s
under a load of 16; 25 s of CPU)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig

from conftest import REPO


def _run(argv, cwd, env, timeout=300):
    p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{argv}: {p.stdout[-1500:]} {p.stderr[-1500:]}"
    return p


def test_wheel_installed_into_a_fresh_venv_runs_from_an_empty_folder(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO)], tmp_path, env, 600)
    (wheel,) = wheels.glob("quadflock-*.whl")
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env)
    py, bin_ = venv / "bin" / "python", venv / "bin"
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path, env).stdout.strip()
    # this venv's packages behind the fresh one's (their .pth files too: pinocchio is a cmeel package)
    ours = sysconfig.get_paths()["purelib"]
    with open(os.path.join(site, "zz_borrow.pth"), "w") as f:
        f.write(f"import site; site.addsitedir({ours!r})\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
         tmp_path, env)
    empty = tmp_path / "empty"
    empty.mkdir()
    qf = str(bin_ / "quadflock")
    where = _run([str(py), "-c", "import quadflock, quadflock.common.config as c; print(quadflock.__file__); "
                  "print(c.CONFIG_DIR)"], empty, env).stdout.split()
    assert where[0].startswith(site) and where[1].startswith(site), where  # the wheel's copy, not this tree
    from quadflock import __version__

    assert _run([qf, "--version"], empty, env).stdout.strip() == f"quadflock {__version__}"
    _run([qf, "plan", "uncertain_obstacles", "-o", "plan.json"], empty, env)
    assert json.loads((empty / "plan.json").read_text())["agents"]
    _run([qf, "init", "cfg"], empty, env)
    assert (empty / "cfg" / "compose" / "demo.yaml").is_file() and (empty / "cfg" / "robots" / "a1.yaml").is_file()
    # the stand demo from the copies, each service its own process of the fresh venv, over Zenoh
    up = _run([qf, "up", "cfg/compose/demo-stand.yaml", "--runs", "runs"], empty, env, 600)
    assert "summary" in up.stdout and "log      " in up.stdout
    (summary,) = (empty / "runs").glob("demo-stand-*/summary.json")
    assert json.loads(summary.read_text())["success"]
