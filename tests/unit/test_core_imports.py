"""agents.core is pure numpy: importing it must not load zenoh, msgspec or viser."""

import subprocess
import sys


def test_core_imports_no_io_packages():
    code = (
        "import sys\n"
        "import agents.core.law, agents.core.graph, agents.core.observer, agents.core.apf\n"
        "import agents.core.controller, agents.core.baselines, agents.core.unicycle, agents.core.reference\n"
        "bad = [m for m in ('zenoh', 'msgspec', 'viser', 'matplotlib') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == ""


def test_core_imports_with_io_packages_blocked():
    """Even with zenoh, msgspec and viser made unimportable, the core imports and runs a step."""
    code = (
        "import sys\n"
        "for m in ('zenoh', 'msgspec', 'viser'): sys.modules[m] = None\n"
        "import numpy as np\n"
        "from agents.core.law import LawParams, LawState, LawInputs, law_step\n"
        "st = LawState(est=np.zeros(5), rate=np.zeros(3), gain=np.ones(2))\n"
        "inp = LawInputs(pose=np.zeros(3), pose_age=np.zeros(()), xi=np.zeros(2), bodies=np.ones((2, 2)),\n"
        "    body_mask=np.ones(2, bool), nb_est=np.zeros((1, 5)), nb_rate=np.zeros((1, 3)), nb_weight=np.ones(1),\n"
        "    leader=np.zeros(5), leader_rate=np.zeros(3), pin=np.ones(()))\n"
        "law_step(st, inp, LawParams())\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
