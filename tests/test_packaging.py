"""The kernels are found from the editable install and from a wheel in a clean venv."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from hairocl import device

REPO = Path(__file__).resolve().parents[1]


def test_editable_install_finds_source_kernels():
    assert device.kernel_dir() == REPO / "kernels"
    import hairocl.host  # noqa: F401  (host/ is packaged as hairocl.host)
    assert Path(hairocl.host.__file__).resolve().parent == REPO / "host"


@pytest.mark.slow
def test_wheel_in_clean_venv_builds_a_kernel(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", "-w", str(dist), str(REPO)],
                   check=True, cwd=tmp_path)
    wheel = next(dist.glob("hairocl-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "hairocl/kernels/common.h" in names and "hairocl/kernels/probe.cl" in names
    assert "hairocl/host/__init__.py" in names

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                    "--no-deps", "--no-index", str(wheel)], check=True, cwd=tmp_path)
    # the dependencies come from this environment's site-packages, by a plain path entry
    # (its .pth files, the editable finder among them, are not processed from there)
    site = Path(subprocess.check_output(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        text=True).strip())
    (site / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    code = ("import hairocl, hairocl.host, hairocl.device as d; "
            "print(hairocl.__file__); print(d.kernel_dir()); print(d.probe('portable'))")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HAIROCL_KERNELS")}
    out = subprocess.run([str(py), "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=env).stdout.split("\n")
    assert out[0].startswith(str(venv)), out
    assert out[1].startswith(str(venv)), out
    assert float(out[2]) < 1e-5
    assert (venv / "bin" / "hairocl").exists()
    # the wheel registers the batch host's subcommand through its entry point
    r = subprocess.run([str(venv / "bin" / "hairocl"), "batch", "--help"], capture_output=True,
                       text=True, cwd=tmp_path, env=env)
    assert r.returncode == 0 and "MANIFEST" in r.stdout, r.stderr


def test_the_library_does_not_import_the_batch_host():
    """hairocl's command line finds `batch` through the hairocl.commands entry point, which
    the host registers (issue 15): importing hairocl or its CLI loads nothing of host/."""
    code = ("import sys, hairocl, hairocl.cli, hairocl.reconstruct, hairocl.pipeline; "
            "print([m for m in sys.modules if m.startswith('hairocl.host') or m == 'host'])")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, cwd=REPO).stdout.strip()
    assert out == "[]", out
    from click.testing import CliRunner
    from hairocl.cli import main
    r = CliRunner().invoke(main, ["batch", "--help"])
    assert r.exit_code == 0 and "MANIFEST" in r.output, r.output
    r = subprocess.run([sys.executable, "-m", "hairocl.host", "--help"], capture_output=True,
                       text=True, cwd=REPO)
    assert r.returncode == 0 and "MANIFEST" in r.stdout, r.stderr
