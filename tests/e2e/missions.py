"""Small-lake mission dataflows for end-to-end tests and the fault benchmark.

:func:`write_mission` writes a complete mission (world, drivers, pilot,
planner, habitat, recorders) on the ``small`` lake, every device and router
on a free port so that a test never collides with a running ``oboat run``
(the default mission uses 7447 and 5601-5614), and every store in the given
directory.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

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
                  "with": {"lake": "small", "speedup": speedup, "echogram": False,
                           "heading_period_s": 0.2, "sonar_period_s": 0.5,
                           "world": {"battery_wh": 250}, "devices": devices}},
        "gps": {"run": "operators.sensors.gps", "on": "boat-1", "with": {"port": url("gps")}},
        "heading": {"run": "operators.sensors.heading", "on": "boat-1",
                    "with": {"port": url("heading")}},
        "sonar": {"run": "operators.sensors.sonar", "on": "boat-1", "with": {"port": url("sonar")}},
        "motors": {"run": "operators.sensors.thrusters", "on": "boat-1",
                   "with": {"port": url("motor")}},
        "water": {"run": "operators.sensors.water", "on": "boat-1",
                  "with": {f"{k}_url": url(k) for k in ("ph", "do", "ec", "rtd", "turbidity")}},
        "pilot": {"run": "operators.control.pilot_op", "on": "boat-1",
                  "with": {"lake": "small",
                           "pilot": {"heading_hold_after_s": 3.0, "heading_stop_after_s": 6.0,
                                     "gps_hold_after_s": 3.0, "gps_stop_after_s": 8.0}}},
        "planner": {"run": "operators.planner.planner_op", "on": list(planner_on),
                    "with": {"lake": "small", "energy": {"wh_per_m": 0.03}}},
        "habitat": {"run": "operators.habitat.habitat_op", "on": list(habitat_on)},
        "store-boat": {"run": "operators.recorder.recorder_op", "on": "boat-1",
                       "with": {"path": str(boat_store), "serve": catch_up}},
        "store-shore": {"run": "operators.recorder.recorder_op", "on": "shore",
                        "with": shore_rec},
    }
    for spec in ops.values():
        spec["max_restarts"] = max_restarts
    flow = {"mission": {"name": name, "seed": 7, "clock": "sim", "timeout_s": timeout_s},
            "hosts": hosts, "operators": ops}
    path = directory / f"{name}.yaml"
    # Oboat's loader reads only true/false as booleans, so PyYAML's plain dump is safe.
    path.write_text(yaml.safe_dump(flow, sort_keys=False, default_flow_style=None, width=120))
    return Mission(path, shore_ep, boat_ep, shore_store, boat_store, devices)
