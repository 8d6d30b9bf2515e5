"""Every subcommand of `formation` builds its parser and answers --help (catches a broken import
or parser in a command no other test starts)."""

import subprocess
import sys

import pytest

from deploy.cli import COMMANDS


@pytest.mark.parametrize("argv", [[name] for name in COMMANDS] + [["bench", t] for t in ("sim", "fleet", "dashboard")],
                         ids=" ".join)
def test_help(argv):
    out = subprocess.run([sys.executable, "-m", "deploy.cli", *argv, "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage: formation" in out.stdout
