"""Packaging a reviewer can trust: what installs under which name, optional extras, start-up cost, lint."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_every_package_folder_is_installed_and_pipelines_under_bufferx_o3d():
    setup = PYPROJECT["tool"]["setuptools"]
    assert setup["package-dir"] == {"bufferx_o3d.pipelines": "pipelines"}
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "bufferx_o3d").rglob("__init__.py")}
    found |= {
        "bufferx_o3d." + ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "pipelines").rglob("__init__.py")
    }
    assert set(setup["packages"]) == found
    assert "pipelines" not in setup["packages"]  # never the generic top-level name
    for pattern in PYPROJECT["tool"]["setuptools"]["package-data"]["bufferx_o3d"]:
        assert list((ROOT / "bufferx_o3d").glob(pattern)), f"package-data pattern {pattern} matches nothing"


def test_pipelines_import_as_bufferx_o3d_pipelines_from_this_tree():
    import bufferx_o3d.pipelines as pipelines

    assert Path(pipelines.__file__).resolve() == ROOT / "pipelines" / "__init__.py"
    for name in pipelines.__all__:
        assert getattr(pipelines, name) is not None


def test_the_fpfh_baseline_works_without_gtsam_and_the_graph_names_the_extra():
    # sys.modules[name] = None makes `import name` fail as if the package were not installed
    out = _run_python(
        "import sys; sys.modules['gtsam'] = None\n"
        "import numpy as np\n"
        "from bufferx_o3d.pipelines import registration_fpfh_ransac\n"
        "pts = np.random.default_rng(0).random((2000, 3))\n"
        "print(registration_fpfh_ransac(pts, pts + [0.1, 0, 0]).fitness > 0)\n"
        "try:\n"
        "    from bufferx_o3d.pipelines import PoseGraph\n"
        "except ImportError as exc:\n"
        "    print('ImportError:', exc)\n"
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == "True"
    assert "pip install 'bufferx-o3d[pipelines]'" in out.stdout and "gtsam" in out.stdout


def test_kiss_icp_odometry_names_the_extra_when_kiss_icp_is_missing():
    out = _run_python(
        "import sys; sys.modules['kiss_icp'] = None; sys.modules['kiss_icp.config'] = None\n"
        "import numpy as np\n"
        "from bufferx_o3d.pipelines import KissOdometry\n"
        "try:\n"
        "    KissOdometry().register(np.random.default_rng(0).random((500, 3)) * 10)\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
    )
    assert out.returncode == 0, out.stderr
    assert "kiss-icp" in out.stdout and "pip install 'bufferx-o3d[pipelines]'" in out.stdout


def test_library_code_never_raises_system_exit():
    offenders = []
    for folder in ("bufferx_o3d", "pipelines"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Raise) and node.exc is not None:
                    call = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                    if isinstance(call, ast.Name) and call.id == "SystemExit":
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders


def test_the_cli_starts_without_torch_open3d_or_its_side_commands():
    out = _run_python(
        "import sys, bufferx_o3d.cli\n"
        "mods = [m for m in sys.modules if m.split('.')[0] in ('bufferx_o3d', 'pipelines', 'torch', 'open3d')]\n"
        "print(len(sys.modules)); print(' '.join(sorted(mods)))"
    )
    assert out.returncode == 0, out.stderr
    count, loaded = out.stdout.splitlines()
    assert set(loaded.split()) == {"bufferx_o3d", "bufferx_o3d.cli"}
    assert int(count) < 400  # was 1731 when every command was imported eagerly


def test_license_and_citation_are_shipped():
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert PYPROJECT["project"]["license"] == {"text": "MIT"}
    citation = (ROOT / "CITATION.cff").read_text()
    assert "cff-version:" in citation and "BUFFER-X: Towards Zero-Shot Point Cloud Registration" in citation


@pytest.mark.skipif(
    shutil.which("ruff") is None and not (Path(sys.executable).parent / "ruff").exists(),
    reason="ruff is not installed (pip install -e '.[dev]')",
)
def test_ruff_lint_and_format_pass():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    for args in (["check", "."], ["format", "--check", "."]):
        out = subprocess.run([ruff, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
