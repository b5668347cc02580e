"""The ``scanloc`` group's own error boundary: one line for a bad option before the command."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("args,fragment", [
    (["--bogus", "info", "x.mcap"], "No such option '--bogus'"),
    (["bogus"], "No such command 'bogus'"),
])
def test_a_bad_global_option_or_command_is_one_line(args: list[str], fragment: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "scanloc_cli.main", *args], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"scanloc: error: {fragment}."]
    assert proc.stdout == ""
