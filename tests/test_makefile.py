"""What each make target installs, read from `make -n` (nothing runs) against a venv that does not
exist: `make demo` and `make app` install the package, the detector and the app, never the test,
edge or INT8 stacks; `make test` adds those."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def dry_run(target: str, venv: Path) -> list[str]:
    """The pip installs ``make TARGET`` would run, without the venv's path."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", target, f"VENV={venv}"], cwd=ROOT, capture_output=True, text=True, check=True)
    return [line.split(" pip install ", 1)[1] for line in out.stdout.splitlines() if " pip install " in line]


def test_make_demo_and_app_install_what_they_need_and_make_test_the_rest(tmp_path):
    venv = tmp_path / "venv"
    for target in ("demo", "app", "venv", "model", "loop"):
        installs = dry_run(target, venv)
        assert installs[-1] == "-q -e '.[yolo,app]'", installs
        assert any(line.startswith("-q torch==") for line in installs)
    tests = dry_run("test", venv)
    assert tests[-3:] == ["-q -e '.[yolo,app]'", f"-q {tests[1].removeprefix('-q ')} -e '.[test,edge,int8,pg]'",
                          "-q --no-deps 'sahi>=0.11' 'ensemble-boxes>=1.0.9'"]  # the peers, without GUI OpenCV
    assert tests[1].startswith("-q torch==")  # the pins again with the test stacks: they stay
    assert dry_run("lint", venv) == tests


def test_the_app_extra_carries_what_logins_and_the_learned_review_order_need():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert {"streamlit-authenticator>=0.4", "scikit-learn>=1.3"} <= set(extras["app"])
    assert not {"nncf", "openvino", "onnx", "ncnn", "jupyterlab", "playwright"} & {
        d.split(">")[0].split("[")[0] for name in ("yolo", "app") for d in extras[name]}
