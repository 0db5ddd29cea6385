"""The dataflow file: schema (msgspec Structs), loading and validation.

A dataflow declares the mission, the hosts (who runs a router, who connects
where) and the operators (which module, on which host or hosts, with which
parameters). See docs/dataflow.md for the reference.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import msgspec
import yaml

from . import keys
from .operator import MissionContext


class DataflowError(ValueError):
    """A dataflow file that cannot run; the message names the field."""


class TlsSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """TLS material of a host (PEM files, relative to the dataflow file)."""

    ca: str
    cert: str
    key: str


class AuthSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """User/password of a host's Zenoh session (see docs/security.md)."""

    user: str
    password: str


class HostSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A machine: the shore laptop or a boat's computer.

    ``listen`` makes the host run an embedded router; ``connect`` lists the
    routers it joins. ``boat`` marks a boat host and gives its id.
    """

    boat: Optional[str] = None
    listen: list[str] = []
    connect: list[str] = []
    multicast: bool = False
    tls: Optional[TlsSpec] = None
    auth: Optional[AuthSpec] = None
    #: Router-side access rules and users for a listening host (docs/security.md).
    users: dict[str, str] = {}
    shore_users: list[str] = []
    #: Zenoh lease (ms): a silent peer (a radio link gone quiet) is declared
    #: gone, and its operators' liveliness tokens with it, after this long.
    #: Zenoh's default is 10 s; 2 s keeps failover of standbys within ~3 s.
    lease_ms: int = 2000
    #: Endpoints of ``connect`` served by a router outside this dataflow (not
    #: checked against the hosts' ``listen``).
    external: list[str] = []

    @property
    def role(self) -> str:
        return "boat" if self.boat else "shore"


class OperatorSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """An operator: module to run, placement, parameters."""

    run: str
    on: Union[str, list[str]]
    with_: dict[str, Any] = msgspec.field(default_factory=dict, name="with")
    boat: Optional[str] = None
    max_restarts: int = 5
    #: CPU niceness the operator's process adds (Linux, 0-19): batch work
    #: (model fits, planning, recording, drawing) yields the cores to the
    #: control path when both want them.
    nice: Annotated[int, msgspec.Meta(ge=0, le=19)] = 0

    @property
    def hosts(self) -> list[str]:
        return [self.on] if isinstance(self.on, str) else list(self.on)


class ReportSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The report written when `oboat run` ends: from this mission store, into this folder."""

    store: str
    out: str = "out/report"  # the maps draw the mission's area (mission.area)


class ComputeCost(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Mission time one declared job costs: ``job_s + per_sample_s * samples`` (s)."""

    job_s: float = 0.0
    per_sample_s: float = 0.0

    def __post_init__(self):
        for name in ("job_s", "per_sample_s"):
            v = getattr(self, name)
            if not (v >= 0 and v < 1e6):
                raise ValueError(f"{name} must be in [0, 1e6) s, got {v}")


def _default_costs() -> dict[str, ComputeCost]:
    # Calibrated at 1x on the 2-core reference machine: the least-squares fit
    # of bench/lockstep.py's "jobs" table (the default mission's fits and plans,
    # wall time in the lockstep process), 2026-12-18; docs/simulator.md,
    # "What long work costs".
    return {"habitat-fit": ComputeCost(job_s=0.78, per_sample_s=0.001),
            "plan": ComputeCost(job_s=0.22, per_sample_s=0.0),
            "default": ComputeCost(job_s=0.5)}


class ComputeSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the operators' declared long jobs (fits, plans) cost in simulated time.

    ``charge``: ``model`` (the default) charges ``costs[kind]``, the same in
    every run; ``free`` charges nothing; ``measured`` charges the wall time the
    job took on this machine, which makes runs differ.
    """

    charge: Literal["model", "free", "measured"] = "model"
    costs: dict[str, ComputeCost] = msgspec.field(default_factory=_default_costs)


#: A mission name: it names files and folders (stores, reports), so no path separators or `..`.
_MISSION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class MissionSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    seed: int = 0
    #: "sim": every operator follows the simulator's clock; "utc": the wall clock;
    #: "lockstep": every operator in one process on one scheduler (docs/simulator.md).
    #: Default: "sim" when an operator runs a module of operators.sim.
    clock: Optional[Literal["sim", "utc", "lockstep"]] = None
    #: The survey area, declared once for every operator that needs it: a
    #: simulator lake name (demo, small, big) or a GeoJSON path.
    area: Optional[str] = None
    #: The boat description (hull, thrusters, battery) file; unset: the shipped default.
    boat: Optional[str] = None
    #: The cost of long jobs in simulated time (lockstep).
    compute: ComputeSpec = msgspec.field(default_factory=ComputeSpec)
    #: End `oboat run` when every boat's mission reports done.
    end_when_done: bool = True
    #: Wall-clock limit for `oboat run` (s); 0 = none; unset = derived from the
    #: mission (:func:`mission_timeout_s`, docs/dataflow.md).
    timeout_s: Optional[float] = None
    #: Longest wait (wall s) for a boat's final model metrics after its route is done.
    final_wait_s: float = 120.0
    #: Write a report at the end of `oboat run`.
    report: Optional[ReportSpec] = None

    def context(self) -> MissionContext:
        """The declarations every operator is handed (``Operator.mission``)."""
        return MissionContext(name=self.name, seed=self.seed, area=self.area, boat=self.boat)

    def __post_init__(self):
        for name in ("timeout_s", "final_wait_s"):
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ValueError(f"{name} must be >= 0 s, got {value}")


class Dataflow(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mission: MissionSpec
    hosts: dict[str, HostSpec]
    operators: dict[str, OperatorSpec]
    #: The file it was read from (set by load; not part of the file).
    source: str = ""

    @property
    def clock(self) -> str:
        if self.mission.clock:
            return self.mission.clock
        sim = any(op.run.startswith("operators.sim") for op in self.operators.values())
        return "sim" if sim else "utc"

    def boat_of(self, op_name: str) -> str:
        """The boat an operator serves: explicit, else its hosts', else the only boat."""
        op = self.operators[op_name]
        if op.boat:
            return op.boat
        boats = {self.hosts[h].boat for h in op.hosts if self.hosts[h].boat}
        if len(boats) == 1:
            return boats.pop()
        all_boats = sorted({h.boat for h in self.hosts.values() if h.boat})
        if len(all_boats) == 1:
            return all_boats[0]
        return keys.FLEET

    def boats(self) -> list[str]:
        return sorted({h.boat for h in self.hosts.values() if h.boat})


_ENDPOINT = re.compile(
    r"^(tcp|udp|tls|quic|ws|unixsock-stream)/"
    r"(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.-]+):(\d{1,5})$"
)
#: Listen addresses that accept connections on every interface.
_ANY_ADDRESS = ("0.0.0.0", "[::]")


def check_endpoint(value: str, where: str) -> None:
    m = _ENDPOINT.match(value) if isinstance(value, str) else None
    if not m or int(m.group(3)) > 65535:
        raise DataflowError(
            f"{where}: bad endpoint {value!r}: expected PROTO/HOST:PORT with PROTO one of "
            "tcp, udp, tls, quic, ws (e.g. 'tcp/127.0.0.1:7447')"
        )


def _serves(listen: str, connect: str) -> bool:
    """Whether a router listening on ``listen`` is reached at ``connect`` (same
    protocol and port; the same address, or a listener on every interface)."""
    lp, _, laddr = listen.partition("/")
    cp, _, caddr = connect.partition("/")
    lhost, _, lport = laddr.rpartition(":")
    chost, _, cport = caddr.rpartition(":")
    return lp == cp and lport == cport and (lhost == chost or lhost in _ANY_ADDRESS)


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML silently keeps the last of duplicate keys; a dataflow must not."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class _DuplicateKey(Exception):
    def __init__(self, key, line: int):
        super().__init__(key, line)
        self.key, self.line = key, line


# YAML 1.1 reads `on`, `off`, `yes`, `no` as booleans, which would turn the
# `on:` placement key into True; a dataflow takes only true/false as booleans.
_UniqueKeyLoader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:bool"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))

#: Line of each field of each file read (source -> path tuple -> 1-based line).
_LINES: dict[str, dict[tuple, int]] = {}


def read_yaml(text: str, source: str = "<string>"):
    """The dataflow YAML as plain data, read the way Oboat reads it (no
    duplicate keys; only true/false are booleans, so ``on:`` stays a key)."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except _DuplicateKey as exc:
        raise DataflowError(
            f"{source}:{exc.line}: duplicate key {exc.key!r}: every host and operator id "
            "must be unique") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        what = " ".join(str(p) for p in (getattr(exc, "context", None),
                                          getattr(exc, "problem", None)) if p) or str(exc)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise DataflowError(f"{source}{line}: not valid YAML: {what}") from None


def _line_map(text: str) -> dict[tuple, int]:
    """Path (keys and list indices) -> line of every node of a YAML text that parsed."""
    out: dict[tuple, int] = {}

    def walk(node, path):
        out.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                out[path + (k.value,)] = k.start_mark.line + 1
                walk(v, path + (k.value,))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                walk(v, path + (i,))

    root = yaml.compose(text, Loader=_UniqueKeyLoader)
    if root is not None:
        walk(root, ())
    return out


def dotted(path: tuple) -> str:
    """``("hosts", "boat-1", "connect", 0)`` -> ``hosts.boat-1.connect[0]``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def where(flow_or_source: Union["Dataflow", str], *path) -> str:
    """``FILE:LINE: dotted.path`` of a field (the line of its nearest ancestor that the file has)."""
    src = flow_or_source if isinstance(flow_or_source, str) else (flow_or_source.source or "<dataflow>")
    lines = _LINES.get(src, {})
    p = tuple(path)
    while p and p not in lines:
        p = p[:-1]
    line = f":{lines[p]}" if p in lines else ""
    return f"{src}{line}: {dotted(tuple(path))}" if path else f"{src}{line}"


_AT = re.compile(r"^(.*?)(?: - at `\$([^`]*)`)?$", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+)\]|\[\.\.\.\]")


def _split(exc: msgspec.ValidationError) -> tuple[str, tuple]:
    """A msgspec error as (reason, path inside the converted value)."""
    m = _AT.match(str(exc))
    path = []
    for step in _STEP.finditer(m.group(2) or ""):
        if step.group(1) is not None:
            path.append(step.group(1))
        elif step.group(2) is not None:
            path.append(int(step.group(2)))
    reason = m.group(1)
    unknown = re.match(r"Object contains unknown field `([^`]+)`", reason)
    if unknown:  # the line of the stray field itself
        path.append(unknown.group(1))
    return reason, tuple(path)


def _convert(flow_src: str, raw: Any, typ: type, path: tuple) -> Any:
    try:
        return msgspec.convert(raw, typ)
    except msgspec.ValidationError as exc:
        reason, sub = _split(exc)
        full = path + sub
        raise DataflowError(f"{where(flow_src, *full)}: {reason}" if full
                            else f"{where(flow_src)}: {reason}") from None


def parse(text: str, source: str = "<string>", check_modules: bool = True) -> Dataflow:
    """Parse and validate dataflow YAML text; raise DataflowError on the first problem.

    Every error starts with ``SOURCE:LINE: path.of.the.field:`` (docs/dataflow.md).
    """
    raw = read_yaml(text, source)
    _LINES[source] = _line_map(text)
    if not isinstance(raw, dict):
        raise DataflowError(f"{source}: expected a mapping with mission, hosts, operators")
    # Hosts and operators one by one: msgspec names a dict's entries `[...]`, the file names them.
    for section, typ in (("hosts", HostSpec), ("operators", OperatorSpec)):
        entries = raw.get(section)
        if isinstance(entries, dict):
            for name, entry in entries.items():
                _convert(source, entry, typ, (section, name))
    flow = _convert(source, raw, Dataflow, ())
    flow = msgspec.structs.replace(flow, source=source)
    validate(flow, check_modules=check_modules)
    return flow


def load(path: Union[str, Path], check_modules: bool = True) -> Dataflow:
    """Read and validate a dataflow file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise DataflowError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise DataflowError(f"{path}: not a text file: {exc.reason}") from None
    return parse(text, str(p), check_modules=check_modules)


def validate(flow: Dataflow, check_modules: bool = True) -> None:
    """Cross-field checks that the schema alone cannot express.

    With ``check_modules``, each operator's module is imported and its
    parameters decoded and checked (``Operator.check``).
    """
    src = flow.source or "<dataflow>"

    def at(*path) -> str:
        return where(src, *path)

    name = flow.mission.name
    if not _MISSION_NAME.match(name) or ".." in name:
        raise DataflowError(
            f"{at('mission', 'name')}: {name!r} is not a safe mission name: it names files, so "
            "letters, digits, '.', '_' and '-' only (no '/', no '..'), starting with a letter or digit")
    if not flow.hosts:
        raise DataflowError(f"{at('hosts')}: at least one host is needed")
    if not flow.operators:
        raise DataflowError(f"{at('operators')}: at least one operator is needed")
    boats_seen: dict[str, str] = {}
    for hname, host in flow.hosts.items():
        _check(lambda: keys.check_id(hname, "host name"), at("hosts", hname))
        if host.boat is not None:
            _check(lambda: keys.check_id(host.boat, "boat id"), at("hosts", hname, "boat"))
            if host.boat == keys.FLEET:
                raise DataflowError(f"{at('hosts', hname, 'boat')}: 'fleet' is reserved for fleet-wide keys")
            if host.boat in boats_seen:
                raise DataflowError(
                    f"{at('hosts', hname, 'boat')}: boat {host.boat!r} is already the boat of host "
                    f"{boats_seen[host.boat]!r}"
                )
            boats_seen[host.boat] = hname
        for i, ep in enumerate(host.listen):
            check_endpoint(ep, at("hosts", hname, "listen", i))
        for i, ep in enumerate(host.connect):
            check_endpoint(ep, at("hosts", hname, "connect", i))
        for i, ep in enumerate(host.external):
            if ep not in host.connect:
                raise DataflowError(f"{at('hosts', hname, 'external', i)}: {ep!r} is not in connect")
        if not host.listen and not host.connect:
            raise DataflowError(
                f"{at('hosts', hname)}: neither listen nor connect: a host must run a router or join one"
            )
        for u in host.shore_users:
            if u not in host.users:
                raise DataflowError(f"{at('hosts', hname, 'shore_users')}: {u!r} is not in users")
    _check_links(flow, at)
    for oname, op in flow.operators.items():
        _check(lambda: keys.check_id(oname, "operator id"), at("operators", oname))
        hosts = op.hosts
        if not hosts:
            raise DataflowError(f"{at('operators', oname, 'on')}: empty placement: name at least one host")
        if len(set(hosts)) != len(hosts):
            raise DataflowError(f"{at('operators', oname, 'on')}: a host is listed twice in {hosts}")
        for h in hosts:
            if h not in flow.hosts:
                raise DataflowError(
                    f"{at('operators', oname, 'on')}: host {h!r} is not declared under hosts "
                    f"(declared: {', '.join(flow.hosts)})"
                )
        if op.boat is not None:
            _check(lambda: keys.check_boat(op.boat), at("operators", oname, "boat"))
        if op.max_restarts < 0:
            raise DataflowError(f"{at('operators', oname, 'max_restarts')}: must be >= 0")
        if check_modules:
            operator_params(flow, oname, _operator_class(op.run, at("operators", oname, "run")))


def _check_links(flow: Dataflow, at) -> None:
    """Every ``connect`` reaches some host's ``listen``, unless it is marked ``external``.

    A dataflow in which no host listens runs against routers of its own
    (a test's, a shore started by hand): its endpoints are all external.
    """
    listens = [(h, ep) for h, spec in flow.hosts.items() for ep in spec.listen]
    if not listens:
        return
    for hname, host in flow.hosts.items():
        for i, ep in enumerate(host.connect):
            if ep in host.external or any(_serves(lep, ep) for h, lep in listens if h != hname):
                continue
            declared = ", ".join(f"{h} {lep}" for h, lep in listens)
            raise DataflowError(
                f"{at('hosts', hname, 'connect', i)}: no host listens on {ep!r} (listening: "
                f"{declared}); list it under external if a router outside this dataflow serves it")


def operator_params(flow: Dataflow, name: str, cls=None) -> Any:
    """Decode and check operator ``name``'s parameters; DataflowError names the file, line and field."""
    from .operator import ParamError

    spec = flow.operators[name]
    cls = cls or operator_class(flow, name)
    base = ("operators", name, "with")
    try:
        params = cls.decode_params(spec.with_)
    except msgspec.ValidationError as exc:
        reason, sub = _split(exc)
        # A __post_init__ check says "rate_hz must be > 0": point at that field's line.
        field = re.match(r"(\w+) ", reason)
        if not sub and field and field.group(1) in getattr(cls.Params, "__struct_fields__", ()):
            sub = (field.group(1),)
        raise DataflowError(f"{where(flow, *base, *sub)}: {reason}") from None
    except (ValueError, TypeError) as exc:
        raise DataflowError(f"{where(flow, *base)}: {exc}") from None
    try:
        cls.check(params, flow.mission.context())
    except ParamError as exc:
        path = tuple(int(p) if p.isdigit() else p for p in exc.field.split(".")) if exc.field else ()
        if path[:1] == ("mission",):
            # A mission declaration (the area, the boat) this operator cannot use.
            raise DataflowError(f"{where(flow, *path)}: {exc.reason} (operators.{name})") from None
        raise DataflowError(f"{where(flow, *base, *path)}: {exc.reason}") from None
    except ValueError as exc:
        raise DataflowError(f"{where(flow, *base)}: {exc}") from None
    return params


def _check(fn, where: str) -> None:
    try:
        fn()
    except ValueError as exc:
        raise DataflowError(f"{where}: {exc}") from None


def _operator_class(module_name: str, where: str):
    from .operator import find_operator

    if not re.match(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*$", module_name):
        raise DataflowError(f"{where}: {module_name!r} is not a Python module path")
    try:
        spec = importlib.util.find_spec(module_name)
    except ModuleNotFoundError:
        spec = None
    if spec is None:
        raise DataflowError(f"{where}: no module named {module_name!r}")
    try:
        module = importlib.import_module(module_name)
        return find_operator(module)
    except TypeError as exc:
        raise DataflowError(f"{where}: {exc}") from None


def operator_class(flow: Dataflow, name: str):
    """Import and return the Operator class of operator ``name``."""
    return _operator_class(flow.operators[name].run, where(flow, "operators", name, "run"))


def placement(flow: Dataflow, hosts: Optional[list[str]] = None) -> list[tuple[str, str]]:
    """(operator, host) pairs to start for the given hosts (all when None)."""
    wanted = list(flow.hosts) if hosts is None else hosts
    for h in wanted:
        if h not in flow.hosts:
            raise DataflowError(f"--host {h!r}: not declared (declared: {', '.join(flow.hosts)})")
    return [(name, h) for name, op in flow.operators.items() for h in op.hosts if h in wanted]
