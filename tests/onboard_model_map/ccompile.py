"""Compile and run a small C program (gcc), for the tests that check what headers mean."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

GCC = shutil.which("gcc")

needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not installed")


def compile_and_run(
    source: str, workdir: Path, include_dirs: list[Path], extra_flags: list[str] | None = None
) -> str:
    """Build ``source`` with the given include folders and return its stdout."""
    assert GCC is not None
    c_file = workdir / "probe.c"
    exe = workdir / "probe"
    c_file.write_text(source)
    cmd = [GCC, "-std=c11", "-O0", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(c_file)]
    cmd += [f"-I{d}" for d in include_dirs] + (extra_flags or [])
    build = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, cwd=workdir)
    assert run.returncode == 0, run.stderr
    return run.stdout
