"""Authentication, access control and certificates for boat <-> shore links.

- **Who may connect**: a listening host with ``users`` requires Zenoh
  user/password authentication; the dictionary is written to a private
  temporary file for the router.
- **Who may command**: only the ``shore_users`` may publish on
  ``oboat/*/cmd/**``. A boat host's own user may publish its own boat's
  commands (its pilot drives its thrusters, its planner takes over after a
  link loss) and no other boat's. Any other user may publish data but no
  command. Zenoh gives a matching deny rule precedence over an allow rule,
  so the rules are written as denies only (docs/security.md).
- **Encryption**: ``tls/`` endpoints with mutual TLS; ``oboat certs`` makes
  a CA and one certificate per host.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import tempfile
from pathlib import Path

import zenoh

from .dataflow import Dataflow, HostSpec


def _set(conf: zenoh.Config, key: str, value) -> None:
    conf.insert_json5(key, json.dumps(value))


def access_rules(host: HostSpec, boat_users: dict[str, str]) -> dict:
    """The ``access_control`` section of a listening host's router.

    Parameters
    ----------
    host : HostSpec
        The router's host (its ``users`` and ``shore_users``).
    boat_users : dict
        user name -> boat id, for the users that are boat hosts.
    """
    rules, subjects, policies = [], [], []
    boats = sorted(set(boat_users.values()))
    for user in sorted(host.users):
        if user in host.shore_users:
            continue
        own = boat_users.get(user)
        denied = ["oboat/*/cmd/**"] if own is None else [f"oboat/{b}/cmd/**" for b in boats if b != own]
        if not denied:
            continue
        rid, sid = f"no-cmd-{user}", f"user-{user}"
        rules.append({"id": rid, "permission": "deny", "flows": ["ingress"],
                      "messages": ["put", "delete"], "key_exprs": denied})
        subjects.append({"id": sid, "usernames": [user]})
        policies.append({"rules": [rid], "subjects": [sid]})
    return {"enabled": True, "default_permission": "allow", "rules": rules,
            "subjects": subjects, "policies": policies}


def apply_router_security(conf: zenoh.Config, host: HostSpec, flow: Dataflow | None = None) -> None:
    """Require user/password on the router and restrict who may publish commands."""
    fd, path = tempfile.mkstemp(prefix="oboat-users-", suffix=".txt")
    with os.fdopen(fd, "w") as f:
        for user, password in sorted(host.users.items()):
            f.write(f"{user}:{password}\n")
    os.chmod(path, 0o600)
    _set(conf, "transport/auth/usrpwd/dictionary_file", path)
    if host.auth is not None:  # the router's own credentials towards other routers
        _set(conf, "transport/auth/usrpwd/user", host.auth.user)
        _set(conf, "transport/auth/usrpwd/password", host.auth.password)
    boat_users = {}
    if flow is not None:
        boat_users = {h.auth.user: h.boat for h in flow.hosts.values() if h.boat and h.auth}
    _set(conf, "access_control", access_rules(host, boat_users))


# ------------------------------------------------------------------ certificates


def make_certs(out_dir: Path, hosts: list[str], ips: list[str] = ("127.0.0.1",), days: int = 825) -> dict:
    """Write ``ca.pem``/``ca.key`` and ``<host>.pem``/``<host>.key`` for each host.

    Each host certificate names the host (CN and DNS SAN) and the given IP
    addresses, and serves both as server and client certificate (mutual TLS).
    Returns the written paths.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)

    def write_key(key, path: Path):
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
        os.chmod(path, 0o600)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "Oboat CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    paths = {"ca": out / "ca.pem"}
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    write_key(ca_key, out / "ca.key")
    for h in hosts:
        key = ec.generate_private_key(ec.SECP256R1())
        san = [x509.DNSName(h), x509.DNSName("localhost")] + [
            x509.IPAddress(ipaddress.ip_address(ip)) for ip in ips]
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, h)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.SubjectAlternativeName(san), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{h}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_key(key, out / f"{h}.key")
        paths[h] = out / f"{h}.pem"
    return paths
