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
