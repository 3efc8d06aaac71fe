"""`make lab`: JupyterLab over notebooks/ from the project's environment, with the kernel the notebooks name.

Starts it headless (``make lab`` with a loopback port and a token in ``LAB_ARGS``), asks its REST API for the
contents of its root and its kernel specs, and stops it.
"""

import json
import os
import secrets
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CHAPTER_NOTEBOOKS = ("01_novgrid.ipynb", "02_exploration.ipynb", "04_worldcloner.ipynb")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, token: str):
    request = urllib.request.Request(url, headers={"Authorization": f"token {token}"})
    with urllib.request.urlopen(request, timeout=5) as response:
        return json.load(response)


@pytest.fixture
def lab(tmp_path):
    if not (REPO / ".venv" / "bin" / "jupyter-lab").exists():
        pytest.skip("no .venv with JupyterLab (make setup)")
    port, token = _free_port(), secrets.token_hex(16)
    args = (f"--no-browser --ServerApp.ip=127.0.0.1 --ServerApp.port={port} --ServerApp.port_retries=0 "
            f"--IdentityProvider.token={token}")
    # the user's own Jupyter config and runtime files stay out of it; -o: never rebuild the environment here
    env = {**os.environ, "JUPYTER_CONFIG_DIR": str(tmp_path / "config"), "JUPYTER_RUNTIME_DIR": str(tmp_path / "run")}
    log = (tmp_path / "lab.log").open("w")
    process = subprocess.Popen(["make", "--no-print-directory", "-o", ".venv/.installed", "lab", f"LAB_ARGS={args}"],
                               cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 25
        while True:
            try:
                _get(f"{base}/api/status", token)
                break
            except OSError:
                if process.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"JupyterLab did not answer on {base}: {(tmp_path / 'lab.log').read_text()[-2000:]}")
                time.sleep(0.3)
        yield base, token
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGTERM)  # make and the server it started: this test's own group
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
        log.close()


def test_make_lab_serves_the_chapter_notebooks_with_their_kernel(lab):
    base, token = lab
    listed = {item["name"]: item for item in _get(f"{base}/api/contents", token)["content"]}
    assert set(CHAPTER_NOTEBOOKS) <= set(listed), sorted(listed)
    assert all(listed[name]["type"] == "notebook" for name in CHAPTER_NOTEBOOKS)
    notebook = _get(f"{base}/api/contents/{CHAPTER_NOTEBOOKS[0]}", token)["content"]
    named = notebook["metadata"]["kernelspec"]["name"]
    specs = _get(f"{base}/api/kernelspecs", token)
    assert specs["default"] == named and named in specs["kernelspecs"]
    # the kernel is this environment's Python, not whatever python3 the user's PATH has
    argv = specs["kernelspecs"][named]["spec"]["argv"]
    assert Path(argv[0]).resolve().parent == (REPO / ".venv" / "bin").resolve() or \
        Path(argv[0]).resolve() == (REPO / ".venv" / "bin" / "python").resolve(), argv
    # and without the token nothing is served
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(f"{base}/api/contents", timeout=5)
