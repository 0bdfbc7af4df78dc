"""Test session set-up: isolated state, a real local Prefect server, an MLflow SQLite store.

The Prefect server is started here (``prefect server start`` as a subprocess on a free loopback port,
its own PREFECT_HOME under a temp folder) in ``pytest_configure``, before any test module imports Prefect,
and stopped at the end. Nothing assumes a warm machine.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
_SERVER: dict[str, object] = {}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_prefect_server(state: Path) -> None:
    port = _free_port()
    env = dict(os.environ)
    env.update(
        PREFECT_HOME=str(state / "prefect-server"),
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_UI_ENABLED="false",
        PREFECT_API_URL="",
    )
    log = open(state / "prefect-server.log", "wb")
    exe = Path(sys.executable).with_name("prefect")
    proc = subprocess.Popen(
        [str(exe), "server", "start", "--host", "127.0.0.1", "--port", str(port), "--no-services"],
        env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}/api"
    deadline = time.time() + 180
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"prefect server exited with {proc.returncode}; see {state / 'prefect-server.log'}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            time.sleep(0.5)
    else:
        proc.kill()
        raise RuntimeError("prefect server did not become healthy in 180 s")
    os.environ["PREFECT_API_URL"] = url
    _SERVER.update(proc=proc, url=url, log=log)


def pytest_configure(config: pytest.Config) -> None:
    state = Path(tempfile.mkdtemp(prefix="garmage-tests-"))
    _SERVER["state"] = state
    os.environ["GARMAGE_STATE"] = str(state / "state")
    os.environ["PREFECT_HOME"] = str(state / "prefect-client")
    # warp's kernel cache is content-addressed, not state: every test (and the DAG runs they start) shares the
    # checkout's, so newton's kernels compile once per checkout, not once per test session or subprocess
    os.environ["WARP_CACHE_PATH"] = str(REPO / ".state" / "warp")
    os.environ["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
    os.environ["PREFECT_LOGGING_LEVEL"] = "WARNING"
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{state / 'mlflow.db'}"
    os.environ["MLFLOW_LOGGING_LEVEL"] = "WARNING"
    # Started before any test module imports Prefect: Prefect captures its API URL in its settings
    # context at first use, and the flow runs a Runner spawns must talk to the same server.
    _start_prefect_server(state)


def pytest_unconfigure(config: pytest.Config) -> None:
    proc = _SERVER.get("proc")
    if proc is not None:
        try:
            os.killpg(proc.pid, 15)
            proc.wait(timeout=20)
        except Exception:
            proc.kill()
    state = _SERVER.get("state")
    if state is not None and not os.environ.get("GARMAGE_KEEP_TEST_STATE"):
        shutil.rmtree(state, ignore_errors=True)


@pytest.fixture(scope="session")
def prefect_server() -> str:
    """URL of the real local Prefect server of this test session."""
    return str(_SERVER["url"])


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED.is_dir():
        pytest.skip("shared sample data not present")
    return SHARED


def make_grid_panel(pid: str, label: str, nx: int = 6, ny: int = 5, size=(0.4, 0.6), offset=(0.0, 1.0, 0.1),
                    rng: np.random.Generator | None = None):
    """A rectangular panel: (nx x ny) vertex grid, 2D in metres, 3D a gently curved copy (plus noise)."""
    from garmage.garment import Panel

    xs, ys = np.meshgrid(np.linspace(0, size[0], nx), np.linspace(0, size[1], ny))
    uv = np.c_[xs.ravel(), ys.ravel()]
    z = 0.05 * np.sin(uv[:, 0] / size[0] * np.pi)
    xyz = np.c_[uv[:, 0] + offset[0], uv[:, 1] + offset[1], z + offset[2]]
    if rng is not None:
        xyz = xyz + rng.normal(0, 1e-3, xyz.shape)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    return Panel(pid, label, uv, xyz, faces)


@pytest.fixture
def two_panel_garment():
    """A front and a back panel stitched along both side edges; captioned; 3D with noise."""
    from garmage.garment import Garment, GarmentMeta

    rng = np.random.default_rng(0)
    f = make_grid_panel("front", "body_front", rng=rng)
    b = make_grid_panel("back", "body_back", offset=(0.0, 1.0, -0.1), rng=rng)
    nx, ny = 6, 5
    left = np.arange(ny) * nx
    right = left + nx - 1
    st = [[[0, int(i)], [1, int(i)]] for i in left] + [[[0, int(i)], [1, int(i)]] for i in right]
    return Garment("g-001", (f, b), np.array(st), GarmentMeta("tops", {"sleeve": "none"}, "tops, boxy, sleeveless", "test"))
