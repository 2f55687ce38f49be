"""The wheel: one import name (``anfis_torch``), the URDF and the configs inside, and the
installed package finds them from any directory (``pip install`` without a checkout).

The wheel is built offline from a copy of the sources (the installed setuptools, no build
isolation), so a stale ``build/`` folder in the checkout cannot leak into it. The full
check (a fresh venv, a smoke training and a deploy run) is in ``.ci/run``.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from anfis_torch import resources

REPO = Path(__file__).resolve().parents[1]
#: repository folder -> where the wheel puts it (pyproject.toml's package-dir)
MAPPED = {"anfis_torch": "anfis_torch", "deploy": "anfis_torch/deploy", "configs": "anfis_torch/configs",
          "urdf": "anfis_torch/urdf"}
SCRIPTS = {"anfis-train": "anfis_torch.train:main", "anfis-deploy": "anfis_torch.deploy.run:main",
           "anfis-fis": "anfis_torch.fis.cli:main"}


def _sources(pattern: str) -> set[str]:
    """Files of the mapped folders that match ``pattern``, as the wheel names them."""
    out = set()
    for src, dst in MAPPED.items():
        for f in (REPO / src).rglob(pattern):
            if "__pycache__" not in f.parts:
                out.add(f"{dst}/{f.relative_to(REPO / src).as_posix()}")
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built from a copy of the sources."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for name in MAPPED:
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                        "-w", str(root / "dist"), str(src)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    (found,) = (root / "dist").glob("anfis_torch-*.whl")
    return found


def test_wheel_claims_one_import_name(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        info = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
        assert z.read(info).decode().split() == ["anfis_torch"]
    tops = {n.split("/", 1)[0] for n in names if ".dist-info/" not in n}
    assert tops == {"anfis_torch"}, f"expected only anfis_torch at the top of the wheel, got {sorted(tops)}"


def test_wheel_carries_urdf_configs_and_every_module(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert "anfis_torch/urdf/allegro_hand_right/allegro_hand_right.urdf" in names
    assert "anfis_torch/urdf/allegro_hand_right/README.md" in names
    assert "anfis_torch/configs/train.yaml" in names and "anfis_torch/configs/deploy/deploy.yaml" in names
    # the native training kernel's C source (anfis_torch/native.py builds it at first use)
    assert {"anfis_torch/native_epoch.c", "anfis_torch/native_epoch.inc"} <= names
    for pattern in ("*.yaml", "*.urdf"):
        missing = _sources(pattern) - names
        assert not missing, f"expected every {pattern} in the wheel, missing {sorted(missing)}"
    # every module of anfis_torch/ and deploy/ (a package left out of pyproject.toml's list shows here)
    code = {n for n in _sources("*.py") if not n.endswith("/make_urdf.py")}  # the URDF's generator stays in the repo
    missing = code - names
    assert not missing, f"expected every module in the wheel, missing {sorted(missing)} (pyproject.toml packages)"


def test_wheel_console_scripts(wheel):
    with zipfile.ZipFile(wheel) as z:
        entry = next(n for n in z.namelist() if n.endswith(".dist-info/entry_points.txt"))
        lines = z.read(entry).decode().splitlines()
        scripts = dict(ln.replace(" ", "").split("=", 1) for ln in lines[lines.index("[console_scripts]") + 1:] if "=" in ln)
        assert scripts == SCRIPTS
        for target in scripts.values():  # each target is a function of a module in the wheel
            module, func = target.split(":")
            tree = ast.parse(z.read(module.replace(".", "/") + ".py"))
            assert func in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}, target


def test_installed_package_finds_its_files_from_any_directory(wheel, tmp_path):
    """Installed alone (no checkout on the path), from an empty directory: the URDF, the
    configs of both commands (composed by Hydra from the installed copy), no ``deploy`` claimed."""
    site = tmp_path / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-compile",
                        "--target", str(site), str(wheel)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    work = tmp_path / "work"
    work.mkdir()
    probe = f"""
import importlib.util, sys
from pathlib import Path
site = Path({str(site)!r})
import anfis_torch
from anfis_torch.hand import URDF_PATH
from anfis_torch.resources import resource_dir
assert Path(anfis_torch.__file__).is_relative_to(site), anfis_torch.__file__
assert URDF_PATH == site / "anfis_torch/urdf/allegro_hand_right/allegro_hand_right.urdf" and URDF_PATH.is_file(), URDF_PATH
assert resource_dir("configs") == site / "anfis_torch/configs", resource_dir("configs")
import anfis_torch.deploy.run
spec = importlib.util.find_spec("deploy")
assert spec is None or not Path(spec.origin or "").is_relative_to(site), spec
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)

    def run(*args: str, status: int = 0) -> str:
        q = subprocess.run([sys.executable, *args], cwd=work, env=env, capture_output=True, text=True, timeout=300)
        assert q.returncode == status, q.stdout + q.stderr
        return q.stdout

    assert run("-c", probe).strip() == "ok"
    installed = str(site / "anfis_torch" / "configs")
    train = run("-m", "anfis_torch.train", "--cfg", "hydra", "experiment=smoke")
    assert f"path: {installed}\n" in train, train
    deploy = run("-m", "anfis_torch.deploy.run", "--cfg", "hydra", "planner=x.pt", status=1)  # 1: no run
    assert f"path: {installed}/deploy\n" in deploy, deploy
    assert sorted(p.name for p in work.iterdir()) == []  # composing a config writes nothing


def test_resource_dir_prefers_the_checkout():
    assert resources.resource_dir("configs") == REPO / "configs"
    assert resources.resource_dir("urdf") == REPO / "urdf"
    with pytest.raises(ValueError, match=r"expected a resource folder name in \('configs', 'urdf'\), got 'data'"):
        resources.resource_dir("data")  # type: ignore[arg-type]


def test_resource_dir_without_a_checkout(monkeypatch, tmp_path):
    """Away from a checkout the installed package data are used, and their absence is named."""
    monkeypatch.setattr(resources, "_ROOT", tmp_path)  # no pyproject.toml there
    installed = tmp_path / "site" / "anfis_torch" / "urdf"
    installed.mkdir(parents=True)

    def files(name: str) -> Path:
        if name != "anfis_torch.urdf":
            raise ModuleNotFoundError(f"No module named {name!r}")
        return installed

    monkeypatch.setattr(resources.importlib.resources, "files", files)
    assert resources.resource_dir("urdf") == installed
    with pytest.raises(FileNotFoundError, match=r"expected the project's configs/ folder .* got neither"):
        resources.resource_dir("configs")
