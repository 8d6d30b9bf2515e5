"""`formation bench dashboard --json` prints one JSON object on standard output and nothing else
(viser's banner and its "Server stopped" line go to standard error)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_json_output_is_only_json():
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "bench", "dashboard", "--no-browser", "--robots", "3",
                        "--seconds", "2", "--warmup", "1", "--json"], capture_output=True, text=True, timeout=180,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["followers"] == 3 and out["browser"] is False and out["scene_updates_per_s"] > 0


def test_sigterm_unwinds_it_and_stops_its_router_and_publisher(tmp_path):
    """SIGTERM used to end it at once and leave its router and publisher running: it unwinds
    (exit 128 + 15, not death by the signal), stops both and removes its temporary directory."""
    import os
    import signal

    from tests.support import children_of, pid_alive, stop_process, wait_until

    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "bench", "dashboard", "--no-browser", "--robots", "3",
                             "--seconds", "120", "--warmup", "1"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, cwd=ROOT,
                            env={**os.environ, "TMPDIR": str(tmp_path)})
    kids: dict[int, str] = {}
    try:
        kids = wait_until(lambda: (lambda c: c if any("--publish" in a for a in c.values()) else None)(children_of(proc.pid)),
                          60.0, "the bench's router and publisher")
        assert len(kids) == 2 and any(" router " in a for a in kids.values()), kids
        assert len(list(tmp_path.glob("formation-bench-dashboard-*"))) == 1
        os.kill(proc.pid, signal.SIGTERM)
        assert proc.wait(30) == 128 + signal.SIGTERM
        wait_until(lambda: not any(pid_alive(k) for k in kids), 10.0, "the router and publisher to stop")
        assert list(tmp_path.glob("formation-bench-dashboard-*")) == []
    finally:
        stop_process(proc)
        for k in kids:
            if pid_alive(k):
                os.kill(k, signal.SIGKILL)
