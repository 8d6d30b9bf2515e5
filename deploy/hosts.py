"""`formation hosts`: the files a lab needs to run one fleet across several machines.

Given a scenario (its ``[deploy]`` table says which process runs on which host) and the address
of every host, it writes into ``--out DIR``:

* ``credentials/``: one credentials file per process and the routers' password dictionary (and
  with ``--tls`` a CA and certificates), as `formation run` makes for a local run;
* ``<host>/router.json5``: that host's router, default-deny ACL from the graph, listening on the
  host's address and linked to the routers of the hosts listed before it;
* ``<host>/start.sh``: the exact commands to start that host's router and processes; each start
  writes ``<host>/stop.sh`` beside it, which stops those of them still running and waits for
  them to end, or with ``--kill`` SIGKILLs those that outlive SIGTERM by 5 s (``--wait S``: S
  s; and a start that fails runs it).

Copy DIR to the same path on every machine (the scripts use absolute paths), then run
``sh DIR/<host>/start.sh`` on each, in the order of ``[deploy].hosts``.
"""

from __future__ import annotations

import argparse
import hashlib
import ipaddress
import os
import re
import shlex
import shutil
import sys
from pathlib import Path

from deploy.argtypes import bounded_float, make_output_dir, output_dir, port_number
from deploy.overrides import add_set_option


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (its [deploy] table places the processes)")
    p.add_argument("--host", action="append", required=True, metavar="NAME=ADDRESS",
                   help="a host of [deploy].hosts and the address its router listens on, repeatable")
    p.add_argument("--port", type=port_number, default=7447, help="router port on every host (default 7447)")
    p.add_argument("--tls", action="store_true", help="TLS with mutual authentication")
    p.add_argument("--out", type=output_dir, required=True,
                   help="output directory (refused if it holds files, unless --force)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty --out: new credentials, so copies on the hosts stop matching")
    p.add_argument("--no-mocap", action="store_true",
                   help="real robots: no simulated world; start.sh starts the `formation bridge` on the mocap's host "
                        "and a `formation driver` per robot on its host, with the lab's programs named in its lab()")
    add_set_option(p)  # (DIR/scenario.toml is then the scenario with them)
    p.add_argument("--duration", type=bounded_float(1e-4, 1e6), metavar="S",
                   help="the simulated world stops after S simulated seconds (its mocap line's --duration; default: "
                        "it runs until stop.sh); not with --no-mocap, where the lab's tracker decides")
    p.add_argument("--python", type=python_command, default=None, metavar="COMMAND",
                   help="how to call formation on the hosts (default: the absolute path of this formation, "
                        "so install the project at the same path on every host)")


def python_command(text: str) -> str:
    """--python: a shell command whose first word calls formation (a blank one, or one with an
    unclosed quote, was an IndexError or a ValueError traceback, after the credentials were written)."""
    try:
        words = shlex.split(text)
    except ValueError as exc:  # "No closing quotation", "No escaped character"
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}: give a command as the shell would read it") from None
    if not words:
        raise argparse.ArgumentTypeError(f"{text!r} names no command: give the one that calls formation on the hosts")
    return text


def default_command() -> str:
    """The `formation` of this installation, by absolute path (a venv's bin is not on PATH), or
    plain ``formation`` when it is not next to this interpreter."""
    script = Path(sys.executable).parent / "formation"
    return str(script) if script.exists() else "formation"


_HOSTNAME = re.compile(r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")


def _address_problem(address: str) -> str | None:
    """Why ``address`` cannot be a router's listening address (an IP address or a host name)."""
    try:
        ipaddress.ip_address(address)
        return None
    except ValueError:
        pass
    if _HOSTNAME.fullmatch(address):
        if address.rstrip(".").rsplit(".", 1)[-1].isdigit():
            # (a top-level label is never all digits: 192.168.1.300, 010.0.0.1 or 0x0a.0.0.1 is a
            # mistyped IPv4 address, which the resolver on each host read as a name, or as octal)
            return (f"{address!r} is no IP address (four numbers 0-255, no leading zeros) and no host name (its last "
                    "label is all digits)")
        return None
    return f"{address!r} is neither an IP address nor a host name"


def _same_host_key(address: str):
    """What two hosts' addresses are compared by: the IP address itself (fd00::1 is fd00:0::1),
    a host name without case or a final dot (H0.LAB is h0.lab)."""
    bare = address.strip("[]")
    try:
        return ipaddress.ip_address(bare)
    except ValueError:
        return bare.rstrip(".").lower()


def _is_loopback_name(address: str) -> bool:
    """localhost and its subdomains (RFC 6761), which resolve to a loopback address."""
    name = address.rstrip(".").lower()
    return name == "localhost" or name.endswith(".localhost")


def unresolved_names(addresses: dict[str, str]) -> list[str]:
    """The hosts whose address is a name this machine cannot resolve (a typo, or a name only the
    lab's network knows): written as given, with a warning, since the other hosts dial it by that
    name (an unresolvable name was taken without a word)."""
    from agents.transport import unresolved_hosts  # (the resolver bounded in time, as a client's error uses it)

    unresolved = set(unresolved_hosts([f"tcp/{address}:7447" for address in addresses.values()]))
    return [name for name, address in addresses.items() if address.strip("[]") in unresolved]


def _fleet_address_problem(addresses: dict[str, str]) -> str | None:
    """Why these hosts' addresses cannot make one fleet, or None: each is the address the other
    hosts dial, so it must be this host's own on the network they share: not an unspecified
    address (0.0.0.0, ::), no two alike (their routers share a port), and loopback only for all
    of them (a rehearsal on one machine: 127.0.0.1, 127.0.0.2, ...)."""
    seen: dict[str, str] = {}
    ips = {}
    for name, address in addresses.items():
        try:
            ips[name] = ipaddress.ip_address(address.strip("[]"))
        except ValueError:
            ips[name] = None  # a host name: resolved on each host
    loopback = [n for n, ip in ips.items() if (ip.is_loopback if ip is not None else _is_loopback_name(addresses[n]))]
    for name, address in addresses.items():
        ip, shown = ips[name], address.strip("[]")
        if ip is not None and ip.is_unspecified:
            return (f"--host {name}={shown}: an unspecified address, which the other hosts cannot dial: give the "
                    "address they reach this host at")
        if name in loopback and len(loopback) < len(addresses):
            return (f"--host {name}={shown}: a loopback address, which the other hosts cannot dial: give the address "
                    "they reach this host at (all hosts on loopback addresses make a rehearsal on one machine)")
        key = _same_host_key(address)
        if key in seen:
            return f"--host {name}={shown}: the address of host {seen[key]} too"
        seen[key] = name
    return None


# a process's stat after its name's closing parenthesis (field 3, its state, on), none for a zombie
_STAT = "sed -e 's/.*) //' -e '/^[ZX] /d' /proc/$1/stat 2> /dev/null"


# The body of stop.sh (start.sh appends a `stop PID START-TIME` line for each process it starts).
# A process is told by its pid and start time: a pid the system has given to another process since
# has another start time, and is passed over without a word, as is one that has ended. A lab
# program leads its own process group (setsid): while it is the program started, its group is
# signalled whole, and the group's members at that moment are tracked as processes of their own.
# It waits up to 5 s (--wait S: S) for all of them (so that `sh stop.sh && sh start.sh` restarts
# the host) and names what is left, exit 1; `--kill` SIGKILLs what is left instead, and waits 1 s more. What is
# left at its exit goes in still-running, which the next stop.sh stops too (a `sh -c` program's
# child that ignores SIGTERM outlives the program, whose pid no longer tells its group) and
# start.sh reads as a running fleet.
_STOP_SH = r"""field() { @STAT@ | cut -d ' ' -f $2; }
started() { field $1 20; }
# the live processes of process group $1 (a zombie, which kill -0 counts, is none)
members() { sed -n 's/^\([0-9]*\) (.*) [^ZX] [0-9]* \([0-9]*\) .*/\1 \2/p' /proc/[0-9]*/stat 2> /dev/null | \
  while read m g; do if [ "$g" = "$1" ]; then echo $m; fi; done; }
group_runs() { [ -n "$(members $1)" ]; }
force= wait=5
while [ $# -gt 0 ]; do
  case "$1" in
    --kill) force=1 ;;
    --wait)
      case "$2" in
        ''|*[!0-9]*) echo "stop.sh: --wait needs a whole number of seconds, got '$2'" >&2; exit 2 ;;
      esac
      wait=$2; shift ;;
    *) echo "stop.sh: unknown argument $1: give --kill (SIGKILL what is still running after the wait) and" \
         "--wait S (the seconds to wait after SIGTERM, default 5)" >&2
       exit 2 ;;
  esac
  shift
done
status=0
signalled=
stop() {
  case " $signalled " in *" $1:$2:"*) return ;; esac
  if [ -n "$2" ] && [ "$(started $1)" = "$2" ]; then
    if [ "$(field $1 3)" = "$1" ]; then
      target=-$1
      for m in $(members $1); do
        if [ $m != $1 ] && t=$(started $m) && [ -n "$t" ]; then signalled="$signalled $m:$t:$m"; fi
      done
    else
      target=$1
    fi
    if ! kill -- $target 2> /dev/null && [ "$(started $1)" = "$2" ]; then kill -- $target || status=1; fi
    signalled="$signalled $1:$2:$target"
  fi
}
# the entries of $signalled that still run (the process itself, or a group of its that has a member)
runs() { [ "$(started $1)" = "$2" ] || { [ "$3" = "-$1" ] && group_runs $1; }; }
wait_for() {
  n=0
  while :; do
    left=
    for s in $signalled; do
      p=${s%%:*}; t=${s#*:}; t=${t%:*}
      if runs $p "$t" ${s##*:}; then left="$left $s"; fi
    done
    signalled=$left
    if [ -z "$signalled" ] || [ $n -ge $1 ]; then break; fi
    n=$((n + 1)); sleep 0.1
  done
}
# what is left, by pid and command line; a group only when none of its processes is named
names() {
  groups= out=
  for s in $signalled; do
    p=${s%%:*}; t=${s#*:}; t=${t%:*}
    if [ "$(started $p)" = "$t" ]; then
      out="$out, pid $p ($(tr '\0' ' ' < /proc/$p/cmdline 2> /dev/null | sed 's/ $//'))"; groups="$groups $(field $p 3)"
    fi
  done
  for s in $signalled; do
    p=${s%%:*}; t=${s#*:}; t=${t%:*}
    if [ "$(started $p)" != "$t" ]; then
      case " $groups " in *" $p "*) ;; *) out="$out, process group $p" ;; esac
    fi
  done
  echo "${out#, }"
}
waited() {
  wait_for $((wait * 10))
  if [ -n "$signalled" ] && [ -n "$force" ]; then
    killed=$(names)
    for s in $signalled; do
      p=${s%%:*}; t=${s#*:}; t=${t%:*}
      if runs $p "$t" ${s##*:}; then kill -s KILL -- ${s##*:} 2> /dev/null || :; fi
    done
    wait_for 10
    echo "stop.sh: SIGKILLed, still running $wait s after SIGTERM: $killed" >&2
    if [ -n "$signalled" ]; then echo "stop.sh: still running after SIGKILL: $(names)" >&2; fi
  elif [ -n "$signalled" ]; then
    echo "stop.sh: still running $wait s after SIGTERM: $(names) (sh $0 --kill SIGKILLs them)" >&2
  fi
  : > @LEFT@
  for s in $signalled; do
    p=${s%%:*}; t=${s#*:}; t=${t%:*}
    if [ "$(started $p)" = "$t" ]; then echo "$p $t" >> @LEFT@; fi
  done
  if [ -n "$signalled" ]; then exit 1; fi
  exit $status
}
trap waited EXIT
# what an earlier stop.sh left running
if [ -s @LEFT@ ]; then while read p t; do stop $p $t; done < @LEFT@; fi
"""


def _lab_lines(host: str, procs: list[str], *, mocap_host: str, command: str, scenario: Path, router: str,
               credentials: dict[str, Path]) -> list[str]:
    """The --no-mocap part of a start.sh: the lab's programs, named once in lab(), which start.sh
    runs twice, first to check every program (before anything starts: a base program not found
    had the script exit 0, its driver and robot left running), then to start them. Each program
    and what feeds it or reads it is started apart on the two ends of one pipe, so that both pids
    go to pids and stop.sh (the $! of a pipeline is its last program's: the tracker's was in no
    file, and outlived the bridge that `kill $(cat pids)` stopped). The script calls lab_unnamed
    once it is past its refusals, and lab_ended after it has started them."""
    from deploy.security import driver_role

    f = shlex.quote
    robots = [0 if name == "leader" else int(name.split("-")[1]) for name in procs if name != "mocap"]
    if "mocap" not in procs and not robots:
        return []
    listed = ", ".join(map(str, robots))
    lines = ["# the lab's programs (--no-mocap; README, \"Towards real robots\"): uncomment a line of lab() below "
             "for each,",
             "# with your program's command and its arguments in place of YOUR-...-PROGRAM (a relative path is "
             "from this",
             "# script's directory). start.sh checks every program named there before it starts anything, and "
             "starts them",
             "# after this host's robots (pids in pids and lab-pids), each in its own process group, which stop.sh "
             "signals.",
             "lab() {",
             "  :",
             *(["  # tracker YOUR-TRACKER-PROGRAM"] if "mocap" in procs else []),
             *(f"  # base {robot} YOUR-BASE-PROGRAM" for robot in robots),
             "}",
             # (a name with a slash is a path, which command -v of dash takes unless it is missing)
             "need() {",
             "  case $2 in */*) [ -f \"$2\" ] && [ -x \"$2\" ] ;; ?*) command -v \"$2\" > /dev/null ;; "
             "*) false ;; esac || {",
             "    echo \"start.sh: $1 ${2:-(none named)} not found or not executable (lab() of this script): nothing "
             "was started\" >&2; exit 1; }",
             "}",
             # a line of lab() named twice started a second bridge or driver beside the first, and
             # truncated its logs
             "named=",
             "once() {",
             "  case \"|$named|\" in *\"|$1|\"*) echo \"start.sh: $1: named twice in lab()\" >&2; exit 1 ;; esac",
             "  named=\"$named|$1\"",
             "}",
             # a line left out is no error (a rehearsal without some base), but the robot has no driver
             "lab_unnamed() {",
             *(["  case \"|$named|\" in *\"|tracker|\"*) ;; *) echo \"start.sh: warning: lab() has no tracker line: "
                "no bridge is started, so the robots get no frames\" >&2 ;; esac"] if "mocap" in procs else []),
             *([f"  for robot in {' '.join(map(str, robots))}; do",
                "    case \"|$named|\" in *\"|base $robot|\"*) ;; *) echo \"start.sh: warning: lab() has no base line "
                "for robot $robot: no driver is started for it\" >&2 ;; esac",
                "  done"] if robots else []),
             "}",
             # the two ends of a pipe between two programs started apart: a fifo opened read-write first,
             # so that neither open waits for the other end (Linux), then removed (a fifo left in the
             # directory would hang an scp -r of it)
             "lab_pipe() { rm -f lab.fifo; mkfifo lab.fifo; exec 3<> lab.fifo 4< lab.fifo 5> lab.fifo 3>&-; "
             "rm lab.fifo; }",
             # a lab program leads a process group of its own (setsid: util-linux's, on every Debian),
             # which stop.sh signals whole: the children of a `sh -c '...'` program, in no file, outlived
             # it (without setsid, each program alone)
             "lab_group=",
             "if command -v setsid > /dev/null; then lab_group=setsid; fi",
             # a lab program and its bridge or driver, checked a moment after they start: one that
             # ended at once (`python3 /missing.py`, whose first word the check finds; a base program
             # that cannot open its serial port) left start.sh exiting 0, the robots running without it
             "watched=",
             # (a process that has ended by then has no start time: "ended" in its place, which no
             # start time is)
             "watch() { t=$(started $1); watched=\"$watched$(printf '\\n%s %s %s %s' $1 \"${t:-ended}\" \"$2\" "
             "\"$3\")\"; }",
             "lab_ended() {",
             "  [ -n \"$watched\" ] || return 0",
             "  sleep 1",
             "  ended=",
             "  while read p t log what; do",
             "    if [ -n \"$p\" ] && [ \"$(started $p)\" != \"$t\" ]; then",
             "      wait $p && code=0 || code=$?",
             "      echo \"start.sh: $what (pid $p) ended at once, exit status $code; $log ends:\" >&2; "
             "tail -n 3 $log >&2; ended=1",
             "    fi",
             "  done << EOF",
             "$watched",
             "EOF",
             "  [ -z \"$ended\" ]",
             "}"]
    if "mocap" in procs:
        lines += ["# tracker PROGRAM [ARGUMENT...]: the motion-capture bridge, with PROGRAM's poses as JSON lines on "
                  "its stdin",
                  # (every stream to a file, as the other lines: a program left on the caller's
                  # terminal or ssh session kept `sh start.sh | cat` and `ssh h0 sh start.sh` waiting)
                  "tracker() {",
                  "  if [ -n \"$checking\" ]; then once tracker; need 'the tracker program' \"$1\"; return; fi",
                  "  lab_pipe",
                  f"  {command} bridge {f(str(scenario))} --start-timeout forever --router {router} "
                  f"--credentials {f(str(credentials['mocap']))} <&4 4<&- 5>&- > bridge.log 2>&1 &",
                  "  fleet_pid $!; bridge=$!",
                  "  $lab_group \"$@\" 2> tracker.log < /dev/null >&5 4<&- 5>&- &",
                  "  lab_pid $!",
                  "  watch $! tracker.log 'the tracker program'; watch $bridge bridge.log 'the bridge'",
                  "  exec 4<&- 5>&-",
                  "}"]
    else:  # (it said "tracker: not found", exit 127)
        lines += ["tracker() {",
                  f"  echo \"start.sh: tracker: the mocap runs on host {mocap_host}, not on host {host}: name the "
                  f"tracker program in lab() of {mocap_host}'s start.sh\" >&2; exit 1",
                  "}"]
    if robots:
        lines += ["# base ROBOT PROGRAM [ARGUMENT...]: robot ROBOT's base, with its driver's commands as JSON lines "
                  "on PROGRAM's stdin;",
                  "# PROGRAM must stop the base as it ends (stop.sh signals it and the driver: the driver's last stop "
                  "line may not reach it)",
                  "base() {",
                  "  case $1 in",
                  *(f"    {robot}) credentials={f(str(credentials[driver_role(robot)]))} ;;" for robot in robots),
                  f"    '') echo \"start.sh: base: no robot named (base ROBOT PROGRAM ...; this host's robots: "
                  f"{listed})\" >&2; exit 1 ;;",
                  f"    *) echo \"start.sh: base $1: no robot $1 runs on host {host} (its robots: {listed})\" >&2; "
                  "exit 1 ;;",
                  "  esac",
                  "  robot=$1; shift",
                  "  if [ -n \"$checking\" ]; then once \"base $robot\"; need \"robot $robot's base program\" \"$1\"; "
                  "return; fi",
                  "  lab_pipe",
                  f"  {command} driver {f(str(scenario))} --id $robot --router {router} --credentials \"$credentials\" "
                  "2> driver-$robot.log < /dev/null >&5 4<&- 5>&- &",
                  "  fleet_pid $!; driver=$!",
                  "  $lab_group \"$@\" <&4 4<&- 5>&- > base-$robot.log 2>&1 &",
                  "  lab_pid $!",
                  "  watch $! base-$robot.log \"robot $robot's base program\"; "
                  "watch $driver driver-$robot.log \"robot $robot's driver\"",
                  "  exec 4<&- 5>&-",
                  "}"]
    else:
        lines += ["base() {",
                  f"  echo \"start.sh: base${{1:+ $1}}: no robot runs on host {host}\" >&2; exit 1",
                  "}"]
    return lines + ["checking=1; lab; checking="]


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import ScenarioError, fleet_processes, load_scenario
    from deploy.security import make_run_security

    sc = load_scenario(args.scenario, args.overrides)
    addresses: dict[str, str] = {}
    for item in args.host:
        name, sep, address = item.partition("=")
        if not sep or not address:
            raise ScenarioError(f"--host {item!r}: expected NAME=ADDRESS")
        if (problem := _address_problem(address)) is not None:
            raise ScenarioError(f"--host {item!r}: {problem}")
        if name in addresses:
            raise ScenarioError(f"--host {item!r}: host {name} is given twice")
        addresses[name] = f"[{address}]" if ":" in address else address  # an IPv6 address in an endpoint
    hosts = list(sc.spec.deploy.hosts)
    if len(addresses) > 1:
        if (problem := _fleet_address_problem(addresses)) is not None:
            raise ScenarioError(problem)
    missing = [h for h in hosts if h not in addresses]
    extra = [h for h in addresses if h not in hosts]
    if missing or extra:
        raise ScenarioError(f"{sc.source}: $.deploy.hosts: hosts {hosts}; --host gave {sorted(addresses)}"
                            + (f" (missing {missing})" if missing else "") + (f" (unknown {extra})" if extra else ""))
    if args.duration is not None:
        if args.no_mocap:
            raise ScenarioError("--duration: with --no-mocap there is no simulated world to stop; the lab's tracker "
                                "and its bridge decide how long the run is")
        sc.check_duration(args.duration)  # (its leader's reference over it, as formation run checks it)
    out = Path(args.out).resolve()
    make_output_dir(out)  # (a path that cannot be a directory: one line, before anything is written)
    if any(out.iterdir()) and not args.force:
        raise ScenarioError(f"--out {out}: not empty (it would get new credentials: add --force to replace them)")
    for name in unresolved_names(addresses):
        print(f"formation hosts: warning: --host {name}={addresses[name]}: this machine cannot resolve that name; "
              "the other hosts dial it by that name, so each of them must resolve it (DNS, mDNS or /etc/hosts), "
              "or give an IP address", file=sys.stderr)
    for line in sc.start_warnings():  # (as formation run and formation sim say them)
        print(f"formation hosts: warning: {line}", file=sys.stderr)
    if args.no_mocap and (line := sc.unsaturated_warning()) is not None:
        print(f"formation hosts: warning: {line}", file=sys.stderr)
    if sc.spec.faults:
        print(f"formation hosts: warning: {sc.source}: its {len(sc.spec.faults)} planned fault(s) are not run across "
              "machines (no launcher there: `formation run` carries out a plan)", file=sys.stderr)
    for stale in sorted(d for d in out.iterdir() if d.is_dir() and d.name not in hosts and (d / "start.sh").exists()):
        shutil.rmtree(stale)  # an earlier --out's host that this scenario no longer has: its start.sh would still run
        print(f"formation hosts: removed {stale} (host {stale.name} is not in $.deploy.hosts any more)",
              file=sys.stderr)
    scheme = "tls" if args.tls else "tcp"
    endpoint = {h: f"tcp/{addresses[h]}:{args.port}" for h in hosts}
    client = {h: f"{scheme}/{addresses[h]}:{args.port}" for h in hosts}
    sec = make_run_security(out, sc, listen=[endpoint[hosts[0]]], tls=args.tls, router_name=f"router-{hosts[0]}")
    scenario_path = out / "scenario.toml"  # the hosts read the scenario from DIR too
    data = sc.text.encode()  # (bytes: start.sh checks this digest of the file)
    scenario_path.write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    f = shlex.quote
    command = args.python or default_command()
    program = shlex.split(command)[0]
    for k, host in enumerate(hosts):
        hdir = out / host
        hdir.mkdir(parents=True, exist_ok=True)
        config = hdir / "router.json5"
        if k == 0:  # the run's router config becomes the first host's (no copy left at the top)
            sec.router_config_path.replace(config)
            os.chmod(config, 0o600)
        else:
            sec.write_router_config(config, listen=[endpoint[host]], connect=[endpoint[h] for h in hosts[:k]],
                                    name=f"router-{host}")
        procs = [name for name in fleet_processes(sc.n_followers) if sc.host_of(name) == host]
        stop = f"sh {f(str(hdir / 'stop.sh'))}"
        lab = _lab_lines(host, procs, mocap_host=sc.host_of("mocap"), command=command, scenario=scenario_path,
                         router=client[host], credentials=sec.credentials) if args.no_mocap else []
        lines = ["#!/bin/sh", f"# host {host}: its router and {', '.join(procs) or 'no process'}",
                 f"# generated by `formation hosts`; stop with: {stop} (which each start writes, and which waits for "
                 "them to end, up to 5 s (--wait S: S), or with --kill SIGKILLs what is left then: `kill $(cat pids)` stops them too, without waiting"
                 + (" and not what a lab program started" if lab else "")
                 + ", with an error for each that has already ended)", "set -e",
                 # job control off: under `sh -m` on a terminal a background job leads a process group,
                 # so setsid (a lab program's) forked and its pid, in pids, ended at once: a failed start
                 "set +m",
                 # the processes outlive the terminal or ssh session that started them (SIGHUP killed them all)
                 "trap '' HUP",
                 f"cd {f(str(hdir))}",
                 # a process's start time (field 22 of its stat, counted after its name's closing
                 # parenthesis): a pid the system has given to another process since has another; none
                 # for a process that has ended and is not yet reaped (state Z, field 3: a parent that
                 # reaps nothing left one, which counted as running)
                 f"started() {{ {_STAT} | cut -d ' ' -f 20; }}",
                 # a pid of every process started in the background: in pids (kill $(cat pids)), and in
                 # stop.sh with its start time, which stops it only while it is still that process
                 "fleet_pid() { echo $1 >> pids; echo \"stop $1 $(started $1)\" >> stop.sh; }",
                 # a lab program's pid (a base or tracker program's): also in lab-pids with its start
                 # time, which the check below reads (its command line need not name this directory)
                 "lab_pid() { fleet_pid $1; echo \"$1 $(started $1)\" >> lab-pids; }",
                 f"command -v {f(program)} > /dev/null || {{ echo \"start.sh: {program} not found: install formation "
                 "at that path on this host, or write the scripts again with formation hosts --python COMMAND\" >&2; "
                 "exit 1; }",
                 *lab,
                 # the routers' access rules were made from this scenario: an edited copy would not match them
                 f"if [ \"$(sha256sum ../scenario.toml | cut -d ' ' -f 1)\" != {digest} ]; then",
                 "  echo \"start.sh: ../scenario.toml changed since formation hosts wrote these files: the routers' "
                 "access rules come from it; run formation hosts again (--force) and copy the directory to every "
                 "host\" >&2; exit 1",
                 "fi",
                 # started twice, the first run's processes would be left running, out of the pids file
                 # (a pid of this fleet's: running, with this directory in its command line, not one
                 # the system has given to another process since)
                 "if [ -s pids ]; then",
                 "  for p in $(cat pids); do",
                 f"    if kill -0 $p 2> /dev/null && grep -qF {f(str(out))} /proc/$p/cmdline 2> /dev/null; then",
                 "      echo \"start.sh: this host's fleet is running (pid $p of pids): stop it first with "
                 f"{stop}\" >&2; exit 1",
                 "    fi",
                 "  done",
                 "fi",
                 # (and what a stop.sh left running: still-running, by start time too)
                 "for list in lab-pids still-running; do",
                 "  if [ -s $list ]; then",
                 "    while read p t; do",
                 "      if [ -n \"$t\" ] && [ \"$(started $p)\" = \"$t\" ]; then",
                 "        if [ $list = lab-pids ]; then what='a lab program'; else what='left running by stop.sh'; fi",
                 "        echo \"start.sh: this host's fleet is running (pid $p of $list, $what): stop it first with "
                 f"{stop}\" >&2; exit 1",
                 "      fi",
                 "    done < $list",
                 "  fi",
                 "done",
                 *(["lab_unnamed"] if lab else []),
                 ": > pids",
                 ": > lab-pids",
                 ": > still-running",
                 # this start's stop.sh, to which fleet_pid adds a line per process: a process that has
                 # ended is passed over without a word (`kill $(cat pids)` says "No such process" of a
                 # base program that its driver's end ended), and so is a pid the system has given to
                 # another process since (another start time)
                 "cat > stop.sh << 'EOF'",
                 "#!/bin/sh",
                 f"# host {host}: stops the processes that start.sh started last, as those still running; written by "
                 "start.sh",
                 *_STOP_SH.replace("@STAT@", _STAT).replace("@LEFT@", f(str(hdir / "still-running"))).splitlines(),
                 "EOF",
                 # executable, as start.sh is: `./stop.sh` after `./start.sh` said "Permission denied"
                 "chmod 700 stop.sh",
                 # from here on, a start that fails (a set -e error, an exit 1 below, Ctrl-C, SIGTERM)
                 # stops what it has started: the router and robots were left running
                 f"trap '[ $? = 0 ] || {{ {stop} && echo \"start.sh: failed: stopped what it had started\" >&2 || "
                 "echo \"start.sh: failed, and stop.sh did not stop all it had started\" >&2; }' EXIT",
                 "trap 'exit 1' INT TERM",
                 # emptied here, not by the router's own `> router.log` (done in its child, after the
                 # loop below may have read the file): that loop said "grep: router.log: No such file
                 # or directory" on a first start, and on a restart could read the last run's lines
                 ": > router.log",
                 f"{command} router --config {f(str(config))} --listen {client[host]} > router.log 2>&1 < /dev/null &",
                 "router=$!", "fleet_pid $router",
                 # the robots only once the router listens (its port may be taken, its config refused)
                 "n=0",
                 "until grep -q '^router: ' router.log; do",
                 "  if ! kill -0 $router 2> /dev/null || [ $n -ge 150 ]; then",
                 "    echo \"start.sh: the router did not come up; router.log ends:\" >&2; tail -n 3 router.log >&2",
                 "    exit 1",  # (the trap above stops it)
                 "  fi",
                 "  n=$((n + 1)); sleep 0.1",
                 "done"]
        if k > 0:  # it links to the hosts before it: say so if it has not within 10 s
            lines += ["n=0",
                      "until grep -q '^link: router .* up' router.log; do",
                      "  if [ $n -ge 100 ]; then",
                      f"    echo \"start.sh: warning: this router has not linked to {', '.join(hosts[:k])}'s router(s) "
                      "after 10 s (started? reachable? the same fleet's files?): the robots start anyway and join once "
                      "it links (router.log)\" >&2; break",
                      "  fi",
                      "  n=$((n + 1)); sleep 0.1",
                      "done"]
        for name in procs:
            if name == "mocap" and args.no_mocap:  # the lab's tracker instead, through the bridge (lab() above)
                continue
            zenoh_args = f"--router {client[host]} --credentials {f(str(sec.credentials[name]))}"
            if name == "mocap":  # (it waits for every robot, on whichever host: they are started by hand)
                cmd = f"mocap {f(str(scenario_path))} --start-timeout forever"
                if args.duration is not None:
                    cmd += f" --duration {args.duration:.12g}"
            elif name == "leader":
                cmd = f"leader {f(str(scenario_path))}"
            else:
                cmd = f"follower {f(str(scenario_path))} --id {name.split('-')[1]}"
            lines += [f"{command} {cmd} {zenoh_args} > {name}.log 2>&1 < /dev/null &", "fleet_pid $!"]
        if lab:  # the lab's programs of lab(), after this host's robots
            lines += ["lab", "lab_ended || exit 1"]
        lines += ["trap - EXIT INT TERM"]  # (a start that has done all it does stops nothing)
        script = hdir / "start.sh"
        script.write_text("\n".join(lines) + "\n")
        os.chmod(script, 0o700)
        print(f"{host}: {script}")
    print(f"credentials: {sec.credentials_dir} (copy {out} to the same path on every host; the dashboard uses "
          f"--credentials {sec.credentials['dashboard']} --router {client[hosts[0]]})")
    # the run's order, which the README's steps give (a user's trial: it was hard to dig out)
    starts = ", then ".join(f"sh {f(str(out / h / 'start.sh'))} on {h}" for h in hosts)
    print(f"then: {starts}; to record from the first frame, once {hosts[0]}'s start.sh has run and before the "
          f"last host's: {command} record run.mcap --scenario {f(str(scenario_path))} --router {client[hosts[0]]} "
          f"--credentials {f(str(sec.credentials['recorder']))}; stop each host with sh {f(str(out))}/<host>/stop.sh")
    return 0
