"""The wheel carries its data: ``softsmc.data`` (the repository's ``data/``) is package data.

The wheel is built from a copy of the working tree (so the build never writes into the
repository), once per session. The install-and-run test puts it into a fresh venv that borrows
only the third-party dependencies of the running interpreter (a ``.pth`` line; ``.pth`` files of
that folder, such as the editable finder, are not processed), and runs the study from an empty
folder outside the repository.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
#: what the build needs from the working tree
SOURCES = ("pyproject.toml", "README.md", "softsmc", "study", "calibration", "data")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "*.nbi", "*.nbc")


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def _data_files() -> set[str]:
    """Every committed data file, relative to data/ (what the wheel must hold under softsmc/data/)."""
    return {
        p.relative_to(DATA).as_posix()
        for p in DATA.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".nbi", ".nbc")
    }


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=IGNORE)
        else:
            shutil.copy2(ROOT / name, src / name)
    dist = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist), str(src)])
    (whl,) = dist.glob("softsmc-*.whl")
    return whl


def test_the_wheel_holds_every_data_file(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    shipped = {n.removeprefix("softsmc/data/") for n in names if n.startswith("softsmc/data/")}
    for need in ("paper/gains.toml", "paper/table2.csv", "paper/experiment_rmse.csv", "configs/simulation.toml",
                 "configs/experiment.toml", "configs/twin.toml", "configs/montecarlo.toml"):  # fmt: skip
        assert need in shipped
    assert _data_files() - shipped == set(), "data files the package-data globs of pyproject.toml miss"
    assert "softsmc/py.typed" in names
    assert not any(n.startswith("data/") for n in names), "data/ must ship inside softsmc, not as a top-level"


def test_every_package_is_listed_in_pyproject():
    """``[tool.setuptools] packages`` is a list (discovery cannot see softsmc.data): keep it complete."""
    with open(ROOT / "pyproject.toml", "rb") as fh:
        listed = set(tomllib.load(fh)["tool"]["setuptools"]["packages"])
    found = {  # any folder of Python files, as the namespace discovery this list replaced would find it
        p.parent.relative_to(ROOT).as_posix().replace("/", ".")
        for top in ("softsmc", "study", "calibration")
        for p in (ROOT / top).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    found |= {"softsmc.data"} | {
        "softsmc.data." + p.relative_to(DATA).as_posix().replace("/", ".")
        for p in DATA.rglob("*")
        if p.is_dir() and "__pycache__" not in p.parts
    }
    assert listed == found


def test_data_dir_is_a_real_folder_with_the_data(monkeypatch):
    from softsmc.params import data_dir

    monkeypatch.delenv("SOFTSMC_DATA", raising=False)
    d = data_dir()
    assert isinstance(d, Path) and d.is_dir()
    assert (d / "paper" / "gains.toml").is_file()
    assert (d / "configs" / "simulation.toml").is_file()
    monkeypatch.setenv("SOFTSMC_DATA", "/elsewhere")
    assert data_dir() == Path("/elsewhere")


def test_a_zipped_install_is_copied_out_to_a_folder(tmp_path, monkeypatch):
    from softsmc import _resources

    archive = tmp_path / "pkg.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("softsmc/data/__init__.py", "")
        zf.writestr("softsmc/data/paper/gains.toml", "x = 1\n")
    monkeypatch.setattr(_resources, "files", lambda _name: zipfile.Path(archive, "softsmc/data/"))
    _resources.package_data_dir.cache_clear()
    try:
        d = _resources.package_data_dir()
        assert isinstance(d, Path) and (d / "paper" / "gains.toml").read_text() == "x = 1\n"
    finally:
        _resources.package_data_dir.cache_clear()


@pytest.mark.slow  # a fresh venv and a study from an empty folder (make check-wheel runs it too)
def test_the_wheel_installs_into_a_fresh_venv_and_runs_from_an_empty_folder(wheel, tmp_path):
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    py = venv / "bin" / "python"
    purelib = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # the third-party dependencies of the running interpreter, appended after the venv's own site-packages
    (purelib / "_softsmc_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--quiet", str(wheel)])

    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SOFTSMC_DATA")}
    where = _run(
        [str(py), "-c", "import sys, softsmc, study, softsmc.params as p; "
         "assert 'softsmc.data' not in sys.modules, 'import softsmc reads its data'; "
         "print(softsmc.__file__, study.__file__, p.data_dir(), sep='\\n')"],
        cwd=empty, env=env,
    ).stdout.split()  # fmt: skip
    for path in where:
        assert Path(path).is_relative_to(purelib), f"{path} is not inside the fresh venv"

    _run([str(py), "-m", "study", "simulate", "--set", "simulation.T=0.5", "--set", "refinement.T=0.1",
          "--out", "OUT"], cwd=empty, env=env)  # fmt: skip
    assert sorted(p.name for p in empty.iterdir()) == ["OUT"]
    for name in ("table2.csv", "report.md"):
        assert (empty / "OUT" / name).is_file()
