"""TLS with certificates, user/password authentication and command access control."""

import json
import socket
import textwrap

import pytest
import zenoh

from oboat import codec, dataflow as df
from oboat.messages import Route, Waypoint
from oboat.security import make_certs
from oboat.session import client_config, router_config
from oboat.testing import wait_until


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _conf(mode, **kv):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in kv.items():
        c.insert_json5(k.replace("__", "/"), json.dumps(v))
    return c


def test_tls_needs_a_certificate_from_our_ca(tmp_path):
    make_certs(tmp_path / "certs", ["shore", "boat-1"])
    port = _free_port()
    (tmp_path / "flow.yaml").write_text(textwrap.dedent(f"""
        mission: {{name: t, clock: utc}}
        hosts:
          shore: {{listen: ["tls/127.0.0.1:{port}"], tls: {{ca: certs/ca.pem, cert: certs/shore.pem, key: certs/shore.key}}}}
          boat-1: {{boat: b1, connect: ["tls/127.0.0.1:{port}"], tls: {{ca: certs/ca.pem, cert: certs/boat-1.pem, key: certs/boat-1.key}}}}
        operators:
          relay: {{run: tests.runtime.opmods.relay, on: shore}}
        """))
    flow = df.load(tmp_path / "flow.yaml")
    router = zenoh.open(router_config(flow, "shore"))
    try:
        got = []
        sub = router.declare_subscriber("oboat/**", lambda s: got.append(s.payload.to_bytes()))
        boat = zenoh.open(client_config(flow, "boat-1"))
        wait_until(lambda: (boat.put("oboat/b1/sensor/gps", b"ok"), got)[1], 10, what="data over TLS")
        boat.close()

        # A client whose certificate comes from another CA cannot connect.
        make_certs(tmp_path / "rogue", ["boat-1"])
        rogue = _conf("client", connect__endpoints=[f"tls/127.0.0.1:{port}"], connect__timeout_ms=2000,
                      transport__link__tls__root_ca_certificate=str(tmp_path / "certs/ca.pem"),
                      transport__link__tls__connect_certificate=str(tmp_path / "rogue/boat-1.pem"),
                      transport__link__tls__connect_private_key=str(tmp_path / "rogue/boat-1.key"),
                      transport__link__tls__enable_mtls=True,
                      transport__link__tls__verify_name_on_connect=False)
        with pytest.raises(zenoh.ZError):
            zenoh.open(rogue)
        # Nor can one without any certificate.
        bare = _conf("client", connect__endpoints=[f"tls/127.0.0.1:{port}"], connect__timeout_ms=2000,
                     transport__link__tls__root_ca_certificate=str(tmp_path / "certs/ca.pem"),
                     transport__link__tls__verify_name_on_connect=False)
        with pytest.raises(zenoh.ZError):
            zenoh.open(bare)
        sub.undeclare()
    finally:
        router.close()


def test_only_shore_may_command_and_a_wrong_password_cannot_connect(tmp_path):
    port = _free_port()
    (tmp_path / "flow.yaml").write_text(textwrap.dedent(f"""
        mission: {{name: t, clock: utc}}
        hosts:
          shore:
            listen: ["tcp/127.0.0.1:{port}"]
            auth: {{user: shore, password: s3cret}}
            users: {{shore: s3cret, boat1: b0at, boat2: b0at2, guest: visitor}}
            shore_users: [shore]
          boat-1: {{boat: b1, connect: ["tcp/127.0.0.1:{port}"], auth: {{user: boat1, password: b0at}}}}
          boat-2: {{boat: b2, connect: ["tcp/127.0.0.1:{port}"], auth: {{user: boat2, password: b0at2}}}}
        operators:
          relay: {{run: tests.runtime.opmods.relay, on: shore}}
        """))
    flow = df.load(tmp_path / "flow.yaml")
    router = zenoh.open(router_config(flow, "shore"))
    try:
        got = []
        sub = router.declare_subscriber("oboat/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        route = codec.encode(Route(boat="b1", t=0.0, route_id=1, stage=1, waypoints=[Waypoint(1.0, 2.0)]))

        def sends(session, tag):
            session.put("oboat/b1/cmd/route", route + tag)
            session.put("oboat/b1/cmd/thrusters", tag)
            session.put("oboat/b1/sensor/gps", tag)
            # Data is always allowed; one session's puts arrive in order, so once
            # the data is seen every command that was let through is seen too.
            wait_until(lambda: ("oboat/b1/sensor/gps", tag) in got, 10, what=f"{tag} data")
            return {k for k, v in got if v.endswith(tag) and "/cmd/" in k}

        shore = zenoh.open(client_config(flow, "shore", [f"tcp/127.0.0.1:{port}"]))
        assert sends(shore, b"S") == {"oboat/b1/cmd/route", "oboat/b1/cmd/thrusters"}
        boat1 = zenoh.open(client_config(flow, "boat-1"))
        assert sends(boat1, b"B1") == {"oboat/b1/cmd/route", "oboat/b1/cmd/thrusters"}  # its own boat
        boat2 = zenoh.open(client_config(flow, "boat-2"))
        assert sends(boat2, b"B2") == set()  # another boat's commands: rejected
        guest = _conf("client", connect__endpoints=[f"tcp/127.0.0.1:{port}"],
                      transport__auth__usrpwd__user="guest", transport__auth__usrpwd__password="visitor")
        g = zenoh.open(guest)
        assert sends(g, b"G") == set()
        for s in (shore, boat1, boat2, g):
            s.close()
        wrong = _conf("client", connect__endpoints=[f"tcp/127.0.0.1:{port}"], connect__timeout_ms=2000,
                      transport__auth__usrpwd__user="boat1", transport__auth__usrpwd__password="nope")
        with pytest.raises(zenoh.ZError):
            zenoh.open(wrong)
        sub.undeclare()
    finally:
        router.close()
