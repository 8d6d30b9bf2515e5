"""`formation bench fleet --floor`: what the fleet's transport costs with no control law at all.

The same topology as ``formation bench fleet`` (a router; a mocap that publishes one frame per
tick; N follower processes, each subscribed to the frame and to its neighbours' estimate keys in
the grid graph, each publishing an estimate, a command and a telemetry message per frame), but
every process is a stub: a "follower" answers each frame at once with payloads of the real
messages' sizes, and computes nothing. Its latency and CPU are therefore the floor that Python
zenoh clients on this machine put under any follower, whatever its law costs. Authentication and
the ACL are off here (the real bench has them on).

With ``--command-only`` a stub follower subscribes to the frame alone and answers it with its
command alone: the least any fleet of N processes behind one router can exchange per tick (one
frame out to N clients, N replies back), whatever protocol it speaks.

The mocap stub stamps each frame with its seq; a stub follower echoes the seq in its command, so
the latency of a command is measured from the publication of the frame it answers, and a command
that arrives after the next frame was published is a missed tick, as in the real bench.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np

from deploy.procs import cpu_rss

_SEQ = struct.Struct("<q")


def _graph_neighbours(followers: int) -> tuple[dict[int, list[int]], int]:
    """Each follower's graph neighbours in the generated grid scenario, and the frame size (bytes)."""
    from agents import wire
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    sc = parse_scenario(grid_scenario_toml(followers), "<grid>")
    frame = wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=1, stamp=1.0, wall=time.time(), bodies=[
        wire.Body(id=b, kind=wire.ROBOT, x=1.234567, y=-2.345678, theta=0.3456, valid=True, cmd_seq=1)
        for b in sc.body_ids])
    return {i: list(sc.graph.neighbours(i)) for i in range(1, followers + 1)}, len(wire.encode(frame))


def _payload_sizes() -> tuple[int, int, int]:
    """Encoded sizes of a real estimate, command and telemetry message (three links)."""
    from agents import wire

    v = wire.PROTOCOL_VERSION
    est = wire.Estimate(version=v, sender=1, seq=1, stamp=1.0, wall=time.time(), x=0.1, y=0.2, theta=0.3, v=0.4,
                        w=0.5, dx=0.6, dy=0.7, dtheta=0.8)
    cmd = wire.Command(version=v, sender=1, seq=1, stamp=1.0, wall=time.time(), v=0.1, w=0.2, frame_wall=time.time())
    tel = wire.Telemetry(version=v, sender=1, seq=1, stamp=1.0, wall=time.time(), ex=0.1, ey=0.2, x_e=0.3, y_e=0.4,
                         th_e=0.5, grad_x=0.6, grad_y=0.7, gain_min=1.0, gain_max=1.0, xi_x=0.1, xi_y=0.2,
                         links=[wire.LinkHealth(peer=p, state="fresh", age=0.01) for p in range(3)],
                         watchdog="ok", compute_ms=0.2, latency_ms=1.0, rejected=0)
    return len(wire.encode(est)), len(wire.encode(cmd)), len(wire.encode(tel))


# -- the stub processes (run as `python -m deploy.bench_floor ROLE ...`) --------------------------
def _stub_router(endpoint: str, stop: threading.Event) -> None:
    import zenoh

    from agents.transport import router_config

    with zenoh.open(router_config([endpoint], adminspace=False)):
        stop.wait()


def _stub_follower(endpoint: str, me: int, neighbours: list[int], stop: threading.Event,
                   command_only: bool = False) -> None:
    from agents.transport import open_client

    import zenoh

    est_n, cmd_n, tel_n = _payload_sizes()
    cond = threading.Condition()
    latest = [-1]

    def on_frame(sample) -> None:
        seq = _SEQ.unpack_from(sample.payload.to_bytes())[0]
        with cond:
            latest[0] = seq
            cond.notify_all()

    def on_estimate(sample) -> None:
        sample.payload.to_bytes()

    with open_client([endpoint]) as s:
        subs = [s.declare_subscriber("bench-floor/frame", on_frame)]
        if not command_only:
            subs += [s.declare_subscriber(f"bench-floor/est/{j}", on_estimate) for j in neighbours]
        drop = zenoh.CongestionControl.DROP
        pub_cmd = s.declare_publisher(f"bench-floor/cmd/{me}", express=True, congestion_control=drop,
                                      priority=zenoh.Priority.REAL_TIME)
        if not command_only:
            pub_est = s.declare_publisher(f"bench-floor/est/{me}", express=True, congestion_control=drop)
            pub_tel = s.declare_publisher(f"bench-floor/tel/{me}", congestion_control=drop)
        done = -1
        try:
            while not stop.is_set():
                with cond:
                    cond.wait_for(lambda: latest[0] != done or stop.is_set(), timeout=0.1)
                    seq = latest[0]
                if seq == done:
                    continue
                done = seq
                head = _SEQ.pack(seq)
                pub_cmd.put(head + bytes(cmd_n - 8))  # first, as a real follower sends it
                if not command_only:
                    pub_est.put(head + bytes(est_n - 8))
                    pub_tel.put(head + bytes(tel_n - 8))
        finally:
            for sub in subs:
                sub.undeclare()


def _stub_mocap(endpoint: str, followers: int, rate: float, frame_n: int, warmup: float, seconds: float) -> None:
    """Publishes frames for warmup + seconds, then prints the latency statistics as JSON."""
    from agents.transport import open_client

    import zenoh

    period = 1.0 / rate
    sent: dict[int, float] = {}
    lat: list[float] = []
    answered = [0]
    measuring = [False]
    lock = threading.Lock()

    def on_cmd(sample) -> None:
        now = time.perf_counter()
        seq = _SEQ.unpack_from(sample.payload.to_bytes())[0]
        with lock:
            t = sent.get(seq)
            nxt = sent.get(seq + 1)
            if t is None or not measuring[0]:
                return
            if nxt is None or now < nxt:  # answered before the next frame went out
                answered[0] += 1
            lat.append((now - t) * 1e3)

    with open_client([endpoint]) as s:
        sub = s.declare_subscriber("bench-floor/cmd/*", on_cmd)
        pub = s.declare_publisher("bench-floor/frame", express=True, congestion_control=zenoh.CongestionControl.DROP)
        t0 = time.perf_counter()
        k, measured_frames = 0, 0
        cpu0 = wall0 = None
        while True:
            now = time.perf_counter()
            elapsed = now - t0
            if elapsed >= warmup + seconds:
                break
            if cpu0 is None and elapsed >= warmup:
                cpu0, wall0 = time.process_time(), time.perf_counter()
            with lock:
                measuring[0] = elapsed >= warmup
                sent[k] = time.perf_counter()
                sent.pop(k - 1000, None)
            pub.put(_SEQ.pack(k) + bytes(max(0, frame_n - 8)))
            if measuring[0]:
                measured_frames += 1
            k += 1
            time.sleep(max(0.0, t0 + k * period - time.perf_counter()))
        cpu = 100.0 * (time.process_time() - cpu0) / (time.perf_counter() - wall0) if cpu0 is not None else None
        time.sleep(0.2)  # the last frames' answers
        sub.undeclare()
    with lock:
        arr = np.array(lat) if lat else np.array([np.nan])
        expected = measured_frames * followers
        print(json.dumps({"p50_ms": float(np.percentile(arr, 50)), "p99_ms": float(np.percentile(arr, 99)),
                          "missed_ratio": 1.0 - answered[0] / expected if expected else None,
                          "ticks": measured_frames, "cpu_percent": cpu}))


def _stub_main(argv: list[str]) -> int:
    from agents.transport import StopFlag

    stop = StopFlag()  # (its handler does not take the lock that its wait may hold)
    role, endpoint = argv[0], argv[1]
    if role == "router":
        _stub_router(endpoint, stop)
    elif role == "follower":
        _stub_follower(endpoint, int(argv[2]), [int(j) for j in argv[3].split(",") if j], stop,
                       command_only=argv[4:5] == ["command-only"])
    elif role == "mocap":
        _stub_mocap(endpoint, int(argv[2]), float(argv[3]), int(argv[4]), float(argv[5]), float(argv[6]))
    else:
        raise SystemExit(f"unknown stub role {role}")
    return 0


# -- the benchmark ----------------------------------------------------------------------------
def measure_floor(followers: int, rate: float, seconds: float, warmup: float = 3.0,
                  command_only: bool = False) -> dict:
    """Run the stub fleet once; latency and missed ticks as in the real bench, CPU per process."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    neighbours, frame_n = _graph_neighbours(followers)
    stub = [sys.executable, "-m", "deploy.bench_floor"]
    from agents.transport import die_with_parent

    quiet = {"stdin": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "preexec_fn": die_with_parent}
    procs: list[subprocess.Popen] = []
    try:
        router = subprocess.Popen(stub + ["router", endpoint], stdout=subprocess.DEVNULL, **quiet)
        procs.append(router)
        time.sleep(1.0)
        mode = ["command-only"] if command_only else []
        nodes = [subprocess.Popen(stub + ["follower", endpoint, str(i), ",".join(map(str, neighbours[i]))] + mode,
                                  stdout=subprocess.DEVNULL, **quiet) for i in range(1, followers + 1)]
        procs += nodes
        time.sleep(2.0 + 0.05 * followers)  # every stub connected and subscribed
        mocap = subprocess.Popen(stub + ["mocap", endpoint, str(followers), str(rate), str(frame_n), str(warmup),
                                         str(seconds)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 stdin=subprocess.DEVNULL, text=True, preexec_fn=die_with_parent)
        procs.append(mocap)
        time.sleep(warmup)
        watched = {"router": [router.pid], "follower": [p.pid for p in nodes]}
        start = {pid: cpu_rss(pid) for pids in watched.values() for pid in pids}
        t0 = time.monotonic()
        out, err = mocap.communicate(timeout=seconds + 60)
        wall = time.monotonic() - t0
        end = {pid: cpu_rss(pid) for pids in watched.values() for pid in pids}
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    if mocap.returncode != 0 or not out.strip():
        last = (err or "").strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"the mocap stub failed (exit {mocap.returncode}): {last[0]}")
    stats = json.loads(out.strip().splitlines()[-1])
    cpu = {}
    for role, pids in watched.items():
        pcts = [100.0 * (end[p][0] - start[p][0]) / wall for p in pids if start.get(p) and end.get(p)]
        cpu[role] = round(sum(pcts) / len(pcts), 1) if pcts else None
    cpu["mocap"] = None if stats["cpu_percent"] is None else round(stats["cpu_percent"], 1)
    return {"followers": followers, "rate_hz": rate, "seconds": round(wall, 1), "ticks": stats["ticks"],
            "p50_ms": stats["p50_ms"], "p99_ms": stats["p99_ms"], "missed_ratio": stats["missed_ratio"],
            "cpu_percent_mean": cpu, "floor": True, "command_only": command_only}


def run_floor(args: argparse.Namespace) -> int:
    r = measure_floor(args.followers, args.rate, args.seconds, command_only=args.command_only)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    if r["command_only"]:
        print("stubs exchange the frame and the commands only (--command-only)")
    print("| followers | rate (Hz) | p50 (ms) | p99 (ms) | missed | CPU % per stub follower | router CPU % | mocap CPU % |")
    print("|---|---|---|---|---|---|---|---|")
    c = r["cpu_percent_mean"]
    print(f"| {r['followers']} | {r['rate_hz']:g} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
          f"{100 * r['missed_ratio']:.2f} % | {c['follower']} | {c['router']} | {c['mocap']} |")
    return 0


if __name__ == "__main__":
    sys.exit(_stub_main(sys.argv[1:]))
