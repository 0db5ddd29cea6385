"""Small-lake mission dataflows for end-to-end tests and the fault benchmark.

:func:`write_mission` writes a complete mission (world, drivers, pilot,
planner, habitat, recorders) on the ``small`` lake, every device and router
on a free port so that a test never collides with a running ``oboat run``
(the default mission uses 7447 and 5601-5614), and every store in the given
directory.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import yaml

#: Device names of the world's ``devices`` and the driver parameter that points at each.
_DEVICES = ("gps", "heading", "sonar", "motor", "ph", "do", "ec", "rtd", "turbidity")


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports that were free a moment ago (bound to port 0, then released)."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


@dataclass(frozen=True)
class Mission:
    """A written mission: its file and where its parts listen and store."""

    path: Path
    shore_endpoint: str
    boat_endpoint: str  # "" when the boat runs no router of its own
    shore_store: Path
    boat_store: Path
    devices: dict


def write_mission(directory: Path, *, name: str = "e2e", speedup: float = 40.0,
                  split: bool = False, shore_ip: str = "127.0.0.1", boat_ip: str = "127.0.0.1",
                  planner_on: Sequence[str] = ("shore", "boat-1"),
                  habitat_on: Sequence[str] = ("shore", "boat-1"),
                  world_on: str = "", catch_up: bool = False, catch_up_period_s: float = 2.0,
                  max_restarts: int = 5, timeout_s: float = 600.0) -> Mission:
    """Write a small-lake mission dataflow into ``directory``.

    Parameters
    ----------
    directory : Path
        Where the file (``<name>.yaml``) and the stores go.
    speedup : float
        Mission seconds per wall second.
    split : bool
        The boat runs its own router on ``boat_ip`` that joins the shore's
        (``shore_ip``); otherwise the boat's operators connect to the shore's router.
    planner_on, habitat_on : sequence of str
        Placement (preference order) of the planner and the habitat model.
    world_on : str
        Host of the simulator ("" = the boat when split, else the shore):
        the devices it serves are the boat's hardware.
    catch_up : bool
        The shore recorder fetches what it lacks from the boat recorder.
    max_restarts : int
        Restarts of every operator before the launcher gives up.
    timeout_s : float
        Wall-clock limit of ``oboat run``.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    world_on = world_on or ("boat-1" if split else "shore")
    shore_port, boat_port, *dev_ports = free_ports(2 + len(_DEVICES))
    devices = dict(zip(_DEVICES, dev_ports))
    shore_ep = f"tcp/{shore_ip}:{shore_port}"
    boat_ep = f"tcp/{boat_ip}:{boat_port}" if split else ""
    hosts = {"shore": {"listen": [shore_ep]},
             "boat-1": {"boat": "b1", "connect": [shore_ep]}}
    if split:
        hosts["boat-1"]["listen"] = [boat_ep]

    def url(dev: str) -> str:
        return f"socket://127.0.0.1:{devices[dev]}"

    shore_store = directory / f"{name}-shore.db"
    boat_store = directory / f"{name}-boat.db"
    shore_rec = {"path": str(shore_store)}
    if catch_up:
        shore_rec.update(catch_up_from="store-boat", catch_up_period_s=catch_up_period_s)
    ops = {
        "world": {"run": "operators.sim.world_op", "on": world_on,
                  "with": {"speedup": speedup, "echogram": False,
                           "heading_period_s": 0.2, "sonar_period_s": 0.5,
                           "devices": devices}},
        "gps": {"run": "operators.sensors.gps", "on": "boat-1", "with": {"port": url("gps")}},
        "heading": {"run": "operators.sensors.heading", "on": "boat-1",
                    "with": {"port": url("heading")}},
        "sonar": {"run": "operators.sensors.sonar", "on": "boat-1", "with": {"port": url("sonar")}},
        "motors": {"run": "operators.sensors.thrusters", "on": "boat-1",
                   "with": {"port": url("motor")}},
        "water": {"run": "operators.sensors.water", "on": "boat-1",
                  "with": {f"{k}_url": url(k) for k in ("ph", "do", "ec", "rtd", "turbidity")}},
        "pilot": {"run": "operators.control.pilot_op", "on": "boat-1",
                  "with": {"pilot": {"motion": {"window_s": 3.0}}}},
        "planner": {"run": "operators.planner.planner_op", "on": list(planner_on),
                    "with": {"energy": {"wh_per_m": 0.03}}},
        "habitat": {"run": "operators.habitat.habitat_op", "on": list(habitat_on)},
        "store-boat": {"run": "operators.recorder.recorder_op", "on": "boat-1",
                       "with": {"path": str(boat_store), "serve": catch_up}},
        "store-shore": {"run": "operators.recorder.recorder_op", "on": "shore",
                        "with": shore_rec},
    }
    for op_id, spec in ops.items():
        spec["max_restarts"] = max_restarts
        if op_id in ("planner", "habitat", "store-boat", "store-shore"):
            spec["nice"] = 10  # as in the default dataflow
    flow = {"mission": {"name": name, "seed": 7, "area": "small", "clock": "sim",
                        "timeout_s": timeout_s},
            "hosts": hosts, "operators": ops}
    path = directory / f"{name}.yaml"
    # Oboat's loader reads only true/false as booleans, so PyYAML's plain dump is safe.
    path.write_text(yaml.safe_dump(flow, sort_keys=False, default_flow_style=None, width=120))
    return Mission(path, shore_ep, boat_ep, shore_store, boat_store, devices)


# --------------------------------------------------- boat and shore in namespaces

SHORE_IP, BOAT_IP = "10.77.0.1", "10.77.0.2"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def netns_available() -> str:
    """"" when this process may create network namespaces, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"obprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
    except (subprocess.CalledProcessError, OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns add` failed: {getattr(exc, 'stderr', '') or exc}"
    return ""


class Netns:
    """Two namespaces, shore and boat, joined by a veth pair (SHORE_IP <-> BOAT_IP, /24).

    Only addresses inside these namespaces are used; :meth:`close` kills what
    still runs in them and deletes them (the veth pair goes with them).
    """

    def __init__(self, tag: str = ""):
        tag = tag or str(os.getpid() % 100000)
        self.shore, self.boat = f"obs{tag}", f"obb{tag}"
        self.veth_shore, self.veth_boat = f"obvs{tag}", f"obvb{tag}"
        self.created: list[str] = []
        try:
            for ns in (self.shore, self.boat):
                _ip("netns", "add", ns)
                self.created.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            _ip("link", "add", self.veth_shore, "netns", self.shore, "type", "veth",
                "peer", "name", self.veth_boat, "netns", self.boat)
            _ip("-n", self.shore, "addr", "add", f"{SHORE_IP}/24", "dev", self.veth_shore)
            _ip("-n", self.boat, "addr", "add", f"{BOAT_IP}/24", "dev", self.veth_boat)
            self.link(True)
        except BaseException:
            self.close()
            raise

    def link(self, up: bool) -> None:
        """Bring the boat's radio link up or down (both ends)."""
        state = "up" if up else "down"
        _ip("-n", self.boat, "link", "set", self.veth_boat, state)
        _ip("-n", self.shore, "link", "set", self.veth_shore, state)

    def popen(self, ns: str, argv: list[str], **kw) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", ns, *argv], **kw)

    def close(self) -> None:
        for ns in self.created:
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)
        self.created = []


class Lines:
    """A process's output lines with the wall time (monotonic) each arrived."""

    def __init__(self, proc: subprocess.Popen, path: Path):
        self.lines: list[tuple[float, str]] = []
        self._file = open(path, "w", buffering=1)
        self._th = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._th.start()

    def _read(self, proc):
        for line in proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))
            self._file.write(line)
        self._file.close()

    def first(self, *words: str, after: float = 0.0):
        """Wall time of the first line after ``after`` containing every word, or None."""
        for t, line in list(self.lines):
            if t >= after and all(w in line for w in words):
                return t
        return None


def store_mission_t(path: Path) -> float:
    """Newest mission time stored in a mission file (0 before any)."""
    if not Path(path).exists():
        return 0.0
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        return float(db.execute("SELECT COALESCE(MAX(t), 0) FROM messages").fetchone()[0])
    except sqlite3.OperationalError:  # schema not created yet
        return 0.0
    finally:
        db.close()


def sensor_rows(path: Path, upto_t: float = float("inf")) -> list[bytes]:
    """uids of the sensor messages (``oboat/<boat>/sensor/...``) of a mission file, up to a mission time."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        return [r[0] for r in db.execute(
            "SELECT uid FROM messages WHERE key GLOB 'oboat/*/sensor/*' AND t <= ?", (upto_t,))]
    finally:
        db.close()


def repeated_samples(path: Path) -> int:
    """Sensor rows beyond the first with the same key and mission time (a sample stored twice)."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        n, distinct = db.execute(
            "SELECT COUNT(*), COUNT(DISTINCT key || '@' || t) FROM messages "
            "WHERE key GLOB 'oboat/*/sensor/*'").fetchone()
    finally:
        db.close()
    return n - distinct


def routes(path: Path) -> list[tuple[int, bytes]]:
    """(route_id, payload) of every Route in a mission file, in store order."""
    from oboat import codec
    from oboat.messages import Route

    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        rows = db.execute("SELECT payload FROM messages WHERE type = 'Route' ORDER BY id").fetchall()
    finally:
        db.close()
    return [(codec.decode(p, Route).route_id, p) for (p,) in rows]


@dataclass
class LinkCut:
    """What a link-cut mission measured (wall s unless named ``_mission_s``)."""

    boat_code: int
    shore_code: int
    cut_at_mission_s: float
    cut_mission_s: float
    cut_wall_s: float
    planner_failover_s: Optional[float]
    habitat_failover_s: Optional[float]
    reconnect_s: Optional[float]
    failsafe_s_in_cut: float  # wall s the pilot spent in a heading/GPS failsafe during the cut
    boat_sensor_rows: int
    lost: int
    tail: int
    duplicated: int
    route_ids: list[int]
    conflicting_routes: int
    accepted_route_ids: list[int]  # routes the pilot took up, in order
    boat_done: bool
    wall_s: float
    speedup: float
    logs: tuple[Path, Path]


def run_link_cut(directory: Path, *, speedup: float = 20.0, cut_at_s: float = 150.0,
                 cut_mission_s: float = 60.0, cut_min_wall_s: float = 14.0,
                 catch_up: bool = True, timeout_s: float = 400.0) -> LinkCut:
    """Run a split mission in two namespaces and cut the boat's link once.

    The link goes down at ``cut_at_s`` of mission time and comes back after
    ``cut_mission_s`` of mission time, or ``cut_min_wall_s`` of wall time if
    that is longer (Zenoh notices a silent link only when its lease expires).
    ``catch_up`` False runs the shore recorder without catch-up (for comparison).
    """
    directory = Path(directory)
    m = write_mission(directory, name="netns", speedup=speedup, split=True, shore_ip=SHORE_IP,
                      boat_ip=BOAT_IP, catch_up=catch_up, catch_up_period_s=2.0, timeout_s=timeout_s)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")]))
    ns = Netns()
    procs = []
    try:
        t0 = time.monotonic()
        run = [sys.executable, "-m", "oboat.cli", "run", str(m.path), "--host"]
        kw = dict(stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                  cwd=str(directory))
        shore = ns.popen(ns.shore, run + ["shore"], **kw)
        procs.append(shore)
        boat = ns.popen(ns.boat, run + ["boat-1"], **kw)
        procs.append(boat)
        shore_out = Lines(shore, directory / "shore.log")
        boat_out = Lines(boat, directory / "boat.log")

        def wait(cond, limit_s, what):
            end = time.monotonic() + limit_s
            while not cond():
                if time.monotonic() > end:
                    raise TimeoutError(f"{what} not met within {limit_s} s "
                                       f"(logs in {directory})")
                if boat.poll() is not None:
                    raise RuntimeError(f"boat run ended early (code {boat.returncode}), "
                                       f"logs in {directory}")
                time.sleep(0.05)

        wait(lambda: store_mission_t(m.boat_store) >= cut_at_s, 120, f"mission time {cut_at_s} s")
        ns.link(False)
        t_cut = time.monotonic()
        t_cut_mission = store_mission_t(m.boat_store)
        wait(lambda: (store_mission_t(m.boat_store) >= t_cut_mission + cut_mission_s
                      and time.monotonic() - t_cut >= cut_min_wall_s), 120, "end of the cut")
        ns.link(True)
        t_up = time.monotonic()
        cut_mission = store_mission_t(m.boat_store) - t_cut_mission
        boat.wait(timeout=timeout_s)
        shore.wait(timeout=60)
        wall = time.monotonic() - t0
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        ns.close()

    def since(t_event, t_ref):
        return None if t_event is None else t_event - t_ref

    # The boat's sensors sample until its run stops, which may be after the
    # shore's recorder took its last batch: rows after the mission's "done"
    # are the tail, counted apart; every row up to it must be on shore.
    t_done = _done_t(m.boat_store)
    boat_rows, shore_rows = sensor_rows(m.boat_store), set(sensor_rows(m.shore_store))
    mission_rows = set(sensor_rows(m.boat_store, t_done))
    rids = routes(m.boat_store)
    by_id: dict[int, set] = {}
    for rid, payload in rids:
        by_id.setdefault(rid, set()).add(payload)
    status_done = _last_status(m.boat_store) == "done"
    return LinkCut(
        boat_code=boat.returncode, shore_code=shore.returncode,
        cut_at_mission_s=t_cut_mission, cut_mission_s=cut_mission, cut_wall_s=t_up - t_cut,
        planner_failover_s=since(boat_out.first("planner@boat-1", ": active", after=t_cut), t_cut),
        habitat_failover_s=since(boat_out.first("habitat@boat-1", ": active", after=t_cut), t_cut),
        reconnect_s=since(boat_out.first("standby (handed over)", after=t_up), t_up),
        failsafe_s_in_cut=_failsafe_s(boat_out.lines, t_cut, t_up + 5.0),
        boat_sensor_rows=len(boat_rows), lost=len(mission_rows - shore_rows),
        tail=len(set(boat_rows) - mission_rows - shore_rows),
        # uids are unique in a store, so a duplicate is the same sample stored
        # twice under two encodings: same key and time, more often than on the boat.
        duplicated=max(0, repeated_samples(m.shore_store) - repeated_samples(m.boat_store)),
        route_ids=[r for r, _ in rids], conflicting_routes=sum(len(v) > 1 for v in by_id.values()),
        accepted_route_ids=accepted_route_ids(line for _, line in boat_out.lines),
        boat_done=status_done, wall_s=wall, speedup=speedup,
        logs=(directory / "boat.log", directory / "shore.log"))


def accepted_route_ids(lines) -> list[int]:
    """Route ids the pilot took up (its ``route_accepted`` log lines), in order."""
    return [int(m.group(1)) for line in lines
            if (m := re.search(r"route_accepted: route (\d+)", line))]


def _failsafe_s(lines: list[tuple[float, str]], t0: float, t1: float) -> float:
    """Wall s within [t0, t1] the pilot spent in heading or GPS failsafes raised in that window."""
    total, since = 0.0, {}
    for t, line in lines:
        if t > t1:
            break
        for what in ("heading lost", "gps lost"):
            if f"failsafe: {what}" in line and t >= t0:
                since.setdefault(what, t)
            elif f"failsafe_cleared: {what}" in line and what in since:
                total += t - since.pop(what)
    return total + sum(t1 - a for a in since.values())


def _done_t(path: Path) -> float:
    """Mission time of the first "done" MissionStatus in a mission file (inf if none)."""
    from oboat import codec
    from oboat.messages import MissionStatus

    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        rows = db.execute("SELECT payload FROM messages WHERE type = 'MissionStatus' ORDER BY t").fetchall()
    finally:
        db.close()
    done = [s.t for s in (codec.decode(p, MissionStatus) for (p,) in rows) if s.state == "done"]
    return done[0] if done else float("inf")


def _last_status(path: Path) -> str:
    from oboat import codec
    from oboat.messages import MissionStatus

    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        row = db.execute("SELECT payload FROM messages WHERE type = 'MissionStatus' "
                         "ORDER BY t DESC, id DESC LIMIT 1").fetchone()
    finally:
        db.close()
    return codec.decode(row[0], MissionStatus).state if row else ""


# ------------------------------------------------------------------------ fleets

def _free_device_ports(n_boats: int) -> dict:
    """Device ports for the world's ``devices``: each free for boats 0..n-1 (the world adds 100 k)."""
    while True:
        ports = free_ports(len(_DEVICES))
        probe = []
        try:
            for p in ports:
                for k in range(1, n_boats):
                    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    probe.append(s)
                    s.bind(("127.0.0.1", p + 100 * k))
        except OSError:
            continue
        finally:
            for s in probe:
                s.close()
        return dict(zip(_DEVICES, ports))


def write_fleet_mission(directory: Path, *, boats: Sequence[str] = ("b1", "b2", "b3"),
                        speedup: float = 40.0, lost_after_s: float = 20.0,
                        final_wait_s: float = 10.0, timeout_s: float = 600.0) -> Mission:
    """Write a small-lake fleet mission: one shore host, one host per boat.

    The shore runs the router, the world (every boat), the fleet planner,
    one habitat model per boat and the fleet's store; each boat host runs
    its drivers and pilot (no store of its own: the shore's keeps all).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (shore_port,) = free_ports(1)
    devices = _free_device_ports(len(boats))
    shore_ep = f"tcp/127.0.0.1:{shore_port}"
    hosts = {"shore": {"listen": [shore_ep]}}
    store = directory / "fleet-shore.db"
    ops = {
        "world": {"run": "operators.sim.world_op", "on": "shore", "boat": boats[0],
                  "with": {"speedup": speedup, "echogram": False,
                           "heading_period_s": 0.2, "sonar_period_s": 0.5, "boats": list(boats),
                           "devices": devices}},
        "planner": {"run": "operators.planner.fleet_op", "on": "shore", "boat": "fleet", "nice": 10,
                    # The model fits run at nice 10 beside ~20 processes at
                    # nice 0: at 15x they take hundreds of mission seconds.
                    "with": {"boats": list(boats), "lost_after_s": lost_after_s,
                             "sites_wait_s": 1200.0,
                             "planner": {"energy": {"wh_per_m": 0.03}}}},
        "store-shore": {"run": "operators.recorder.recorder_op", "on": "shore", "boat": "*",
                        "nice": 10, "with": {"path": str(store)}},
    }
    for k, b in enumerate(boats):
        host = f"boat-{k + 1}"
        hosts[host] = {"boat": b, "connect": [shore_ep]}

        def url(dev: str, k=k) -> str:
            return f"socket://127.0.0.1:{devices[dev] + 100 * k}"

        ops.update({
            f"gps-{b}": {"run": "operators.sensors.gps", "on": host, "with": {"port": url("gps")}},
            f"heading-{b}": {"run": "operators.sensors.heading", "on": host,
                             "with": {"port": url("heading")}},
            f"sonar-{b}": {"run": "operators.sensors.sonar", "on": host,
                           "with": {"port": url("sonar")}},
            f"motors-{b}": {"run": "operators.sensors.thrusters", "on": host,
                            "with": {"port": url("motor")}},
            f"water-{b}": {"run": "operators.sensors.water", "on": host,
                           "with": {f"{d}_url": url(d) for d in ("ph", "do", "ec", "rtd",
                                                                 "turbidity")}},
            f"pilot-{b}": {"run": "operators.control.pilot_op", "on": host,
                           "with": {"pilot": {"motion": {"window_s": 3.0}}}},
            f"habitat-{b}": {"run": "operators.habitat.habitat_op", "on": "shore", "boat": b,
                             "nice": 10},
        })
    flow = {"mission": {"name": "fleet", "seed": 7, "area": "small", "clock": "sim",
                        "timeout_s": timeout_s,
                        "final_wait_s": final_wait_s},
            "hosts": hosts, "operators": ops}
    path = directory / "fleet.yaml"
    path.write_text(yaml.safe_dump(flow, sort_keys=False, default_flow_style=None, width=120))
    return Mission(path, shore_ep, "", store, store, devices)


def boat_messages(path: Path, boat: str, type_name: str, since_t: float = -1.0) -> list:
    """One boat's messages of one type in a mission file, by mission time ([] before any)."""
    from oboat import codec
    from oboat.messages import BY_NAME

    if not Path(path).exists():
        return []
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        rows = db.execute("SELECT payload FROM messages WHERE type = ? AND boat = ? AND t > ? "
                          "ORDER BY t, id", (type_name, boat, since_t)).fetchall()
    except sqlite3.OperationalError:  # schema not created yet
        return []
    finally:
        db.close()
    return [codec.decode(p, BY_NAME[type_name]) for (p,) in rows]


def fleet_plans(path: Path) -> list:
    """Every FleetPlan in a mission file, by mission time."""
    return boat_messages(path, "fleet", "FleetPlan")


@dataclass
class FleetRun:
    """What a fleet mission with one boat stopped measured."""

    shore_code: int
    boat_codes: dict
    stopped: str  # the boat whose host was killed
    stopped_at_s: float  # mission time of the kill
    before: object  # the fleet plan in force when it was killed
    final: object  # the last fleet plan
    wall_s: float
    store: Path
    logs: list


def run_fleet_with_a_boat_stopped(directory: Path, *, speedup: float = 15.0,
                                  lost_after_s: float = 30.0, stop_after_s: float = 10.0,
                                  timeout_s: float = 420.0,
                                  stage2_within_s: float = 420.0) -> FleetRun:
    """Run the fleet mission, one launcher per host, and kill one boat's host in stage 2.

    The boat with the most ROIs in the stage-2 plan in force is stopped (its host's
    launcher and every operator of it, SIGKILL) ``stop_after_s`` of mission
    time after that plan, which must come within ``stage2_within_s`` of wall time.
    """
    directory = Path(directory)
    m = write_fleet_mission(directory, speedup=speedup, lost_after_s=lost_after_s,
                            timeout_s=timeout_s)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")]))
    run = [sys.executable, "-m", "oboat.cli", "run", str(m.path), "--host"]
    # A process group per host, to kill one host's processes at once; not a
    # session per host: Linux schedules each session as one group (autogroup),
    # and the shore's niced model fits then took whole seconds of CPU from the
    # boats' drivers (docs/dataflow.md, "CPU priority").
    kw = dict(stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
              cwd=str(directory), process_group=0)
    hosts = ["shore", "boat-1", "boat-2", "boat-3"]
    procs: dict[str, subprocess.Popen] = {}
    outs = {}
    t0 = time.monotonic()
    try:
        for h in hosts:
            procs[h] = subprocess.Popen(run + [h], **kw)
            outs[h] = Lines(procs[h], directory / f"{h}.log")

        def wait(cond, limit_s, what):
            end = time.monotonic() + limit_s
            while not (value := cond()):
                if time.monotonic() > end:
                    # The shore's last lines (the boats' progress, the world's
                    # warnings) say where it stuck when only this message is seen.
                    tail = "\n".join(line for _, line in outs["shore"].lines[-15:])
                    raise TimeoutError(f"{what} not met within {limit_s} s (logs in {directory})"
                                       f"; the shore's last lines:\n{tail}")
                if procs["shore"].poll() is not None:
                    raise RuntimeError(f"shore run ended early (code {procs['shore'].returncode})"
                                       f", logs in {directory}")
                time.sleep(0.1)
            return value

        stage2 = wait(lambda: next((p for p in fleet_plans(m.shore_store) if p.stage == 2), None),
                      stage2_within_s, "the stage-2 fleet plan")
        wait(lambda: store_mission_t(m.shore_store) >= stage2.t + stop_after_s, 120,
             "time to set off on stage 2")
        # Chosen from the plan in force now, not the first stage-2 plan: a
        # replan meanwhile (a boat behind its energy plan, on a busy machine)
        # may have moved ROIs between boats.
        before = fleet_plans(m.shore_store)[-1]
        live = [s for s in before.shares if not s.lost and s.roi_ids]
        if not live:
            raise RuntimeError(f"no boat left to stop: {before.detail!r}, shares "
                               f"{[(s.boat, s.roi_ids, s.lost) for s in before.shares]}"
                               f" (logs in {directory})")
        stopped = max(live, key=lambda s: len(s.roi_ids)).boat
        from oboat import dataflow as df

        host = next(h for h, spec in df.load(m.path, check_modules=False).hosts.items()
                    if spec.boat == stopped)
        os.killpg(procs[host].pid, signal.SIGKILL)
        stopped_at = store_mission_t(m.shore_store)
        procs["shore"].wait(timeout=timeout_s)
        for h in hosts[1:]:
            if h != host:
                procs[h].wait(timeout=60)
        wall = time.monotonic() - t0
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
    return FleetRun(shore_code=procs["shore"].returncode,
                    boat_codes={h: procs[h].returncode for h in hosts[1:]},
                    stopped=stopped, stopped_at_s=stopped_at, before=before,
                    final=fleet_plans(m.shore_store)[-1], wall_s=wall, store=m.shore_store,
                    logs=[directory / f"{h}.log" for h in hosts])


def closest_approach_m(path: Path, boat: str, roi, since_t: float = -1.0) -> float:
    """How close (m) a boat's GPS fixes after ``since_t`` came to a ROI's centre."""
    import numpy as np

    from operators.geodesy import LocalFrame

    fixes = boat_messages(path, boat, "GpsFix", since_t=since_t)
    if not fixes:
        return float("inf")
    e, n = LocalFrame(roi.lat_deg, roi.lon_deg).to_local(
        np.array([f.lat_deg for f in fixes]), np.array([f.lon_deg for f in fixes]))
    return float(np.min(np.hypot(e, n)))
