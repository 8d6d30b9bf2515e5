"""`formation run` prints where its dashboard serves, also when the port asked for was busy."""

import socket
import subprocess
import sys
from pathlib import Path

from tests.support import free_port

ROOT = Path(__file__).resolve().parents[2]


def test_the_dashboard_address_is_printed_with_the_port_it_really_took(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        out = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(ROOT / "deploy/scenarios/paper-formation.toml"),
                              "--duration", "12", "--speed", "2", "--port", str(free_port()),
                              "--dashboard-port", str(taken), "--run-dir", str(tmp_path / "run")],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [line for line in out.stdout.splitlines() if line.startswith("dashboard: http://127.0.0.1:")]
    assert len(lines) == 1, out.stdout
    port = int(lines[0].split()[1].rsplit(":", 1)[1])
    assert port != taken and f"(port {taken} was busy)" in lines[0]
