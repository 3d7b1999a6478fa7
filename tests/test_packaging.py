"""The wheel: it holds every module and data file of the package, every shipped recipe and the
Darknet cfg they name, and an installed copy resolves a recipe by name from any folder."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# What a build reads: the copy keeps pip's build/ and egg-info out of the working tree.
SOURCES = ("pyproject.toml", "README.md", "toolchain", "recipes")



def test_pyproject_lists_every_package_folder_and_the_recipes():
    """A package folder left out of pyproject's list would be missing from every wheel."""
    tomllib = pytest.importorskip("tomllib")     # Python 3.11 on
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    folders = sorted(".".join(init.parent.relative_to(ROOT).parts) for init in (ROOT / "toolchain").rglob("__init__.py"))
    assert sorted(listed) == sorted(folders + ["toolchain.recipes"])


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("setuptools", reason="pip wheel --no-build-isolation builds with the installed setuptools")
    source = tmp_path_factory.mktemp("source")
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(ROOT / name, source / name)
    folder = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "--no-build-isolation",
                           "--no-index", "-q", "-w", str(folder)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (built,) = folder.glob("toolchain-*.whl")
    return built


def package_files() -> list[Path]:
    return sorted(path for path in (ROOT / "toolchain").rglob("*")
                  if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc")


@pytest.mark.slow
def test_the_wheel_holds_the_package_the_recipes_and_the_cfg(wheel):
    with zipfile.ZipFile(wheel) as archive:
        held = {name: archive.read(name) for name in archive.namelist() if not name.endswith("/")}
    recipes = sorted((ROOT / "recipes").glob("*.yaml"))
    assert len(recipes) >= 10
    for path in recipes + [ROOT / "recipes" / "cfg" / "yolov3-tiny.cfg"]:
        name = "toolchain/recipes/" + path.relative_to(ROOT / "recipes").as_posix()
        assert held.get(name) == path.read_bytes(), f"{name} is not in the wheel as it is in recipes/"
    missing = [path.relative_to(ROOT).as_posix() for path in package_files()
               if path.relative_to(ROOT).as_posix() not in held]
    assert not missing, f"not in the wheel (a package or its package-data left out of pyproject): {missing}"
    assert not [name for name in held if name.startswith(("recipes/", "tests/", "benchmarks/"))]


@pytest.mark.slow
def test_an_installed_copy_resolves_a_recipe_by_name_from_any_folder(wheel, tmp_path):
    site, elsewhere = tmp_path / "site", tmp_path / "elsewhere"
    elsewhere.mkdir()
    with zipfile.ZipFile(wheel) as archive:
        archive.extractall(site)
    script = "\n".join([
        "import toolchain, toolchain.shipped_recipes as shipped",
        "from toolchain import recipe",
        "from toolchain.pipelines import SCHEMAS",
        "detector = recipe.load(shipped.resolve('yolov3-tiny-smoke'), [], SCHEMAS)",
        "print(toolchain.__file__)",
        "print(shipped.resolve('chaincode-mlp'))",
        "print((detector.source.parent / detector.model.cfg).resolve())",   # as the detector's stages find it
    ])
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=elsewhere, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    package, chaincode, cfg = map(Path, done.stdout.split("\n")[:3])
    installed = (site / "toolchain").resolve()
    assert package.parent == installed
    assert chaincode == installed / "recipes" / "chaincode-mlp.yaml" and chaincode.is_file()
    assert cfg == installed / "recipes" / "cfg" / "yolov3-tiny.cfg" and cfg.is_file()
    done = subprocess.run([sys.executable, "-m", "toolchain", "validate", "tydet-smoke"], capture_output=True,
                          text=True, cwd=elsewhere, env=env)
    assert done.returncode == 0 and done.stdout == "ok: tydet-smoke is a valid detector recipe (132 keys)\n", done.stderr
    assert not any(elsewhere.iterdir())
