"""Tests that render skip, with the reason, where the system has no OpenGL for MuJoCo."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_gl_tests_skip_with_the_reason_without_opengl(tmp_path: Path) -> None:
    # A folder of "libraries" that are not libraries hides the system's EGL/OSMesa from the loader.
    fake = tmp_path / "nogl"
    fake.mkdir()
    for name in ("libEGL.so.1", "libEGL.so", "libOSMesa.so.8", "libOSMesa.so", "libGL.so.1", "libOpenGL.so.0"):
        (fake / name).write_text("not a library")
    probe = tmp_path / "test_probe.py"
    probe.write_text("import pytest\n\n@pytest.mark.gl\ndef test_renders():\n    raise AssertionError('ran')\n\n"
                     "def test_plain():\n    pass\n")
    conftest = Path(__file__).parents[1] / "conftest.py"  # the suite's top-level conftest
    (tmp_path / "conftest.py").write_text(conftest.read_text())
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(probe)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300,
                          env={"PATH": "/usr/bin:/bin", "LD_LIBRARY_PATH": str(fake), "MUJOCO_GL": "egl",
                               "HOME": str(tmp_path)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 passed, 1 skipped" in proc.stdout
    assert "no offscreen rendering" in proc.stdout and "libegl1" in proc.stdout

