"""Security in one flag: a lab CA, one certificate per identity, Zenoh over mutual TLS and Zenoh access control.

Threat model: a mistaken or hostile machine on the lab network (a laptop on the wrong bus, a script replaying old data).
TLS+ACL protects: only holders of a certificate from the lab CA can join the bus, links are encrypted, and each
identity may put only on its own keys. It does not protect against a stolen key (an operator key can e-stop) or root.

Layout of a secure directory (:func:`make_certs`): ``ca.pem``/``ca.key`` (the lab CA) and ``<identity>.pem``/
``<identity>.key`` per identity, CN = identity. :func:`config_entries` turns one identity into the Zenoh config
entries that make a session use them, ``transport/link/tls/*`` and an ``access_control`` built from
:data:`IDENTITIES`.

How Zenoh applies the ACL (zenoh/src/net/routing/interceptor/access_control.rs, and tests/common/test_secure.py):
every session that enables it filters each unicast transport, peer or router, by the remote's certificate CN;
``ingress`` is what the remote sends us (its puts), ``egress`` what we send it (puts to its subscribers). A routed
message is judged twice: at the router by the sender's rights (ingress) and the receiver's (egress); the next hop
then sees it coming from the router, so the router has full rights and every router must run this ACL. Peers do not
relay (nor does a 1.10 router between two peers: they link directly, found by gossip), so on a peer link the
receiving session's own ACL is what refuses a put. A link without a certificate CN (tcp) matches no subject: denied.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import secrets
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.common.keys import ROOT, WORLD_ROAD, WORLD_TRAFFIC

CA_NAME = "ca"
CA_DAYS_MIN = 3650
"""The CA lives at least ten years, so identities added later are not cut short by it."""

_C = f"{ROOT}/*"  # the cabin prefix, any cabin: one ACL serves every cabin
ALL_KEYS = f"{ROOT}/**"
QUERY_KEYS = (f"{_C}/*/status", f"{_C}/*/params", WORLD_ROAD)
"""What anybody may query: every status, the road geometry."""

MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


class SecureError(ValueError):
    """A certificate problem, in one line: a missing/unreadable/expired file, a key that does not match, an
    unknown identity."""


@dataclass(frozen=True, slots=True)
class Identity:
    """What one certificate may do on the bus."""

    puts: tuple[str, ...] = ()
    """Key expressions it may put (and delete) on."""
    nodes: tuple[str, ...] = ()
    """Node service names it runs: each declares ``<c>/<node>/status`` (and replies) and ``<c>/alive/<node>``."""
    queryables: tuple[str, ...] = ()
    """Other key expressions it declares queryables on and replies from."""
    full: bool = False
    """Every message on every key, both ways (the router: it forwards what others send)."""
    what: str = ""


def _svc(name: str, *puts: str, queryables: tuple[str, ...] = (), what: str = "") -> Identity:
    return Identity(puts=puts, nodes=(name,), queryables=queryables, what=what)


IDENTITIES: Mapping[str, Identity] = {
    "vehicle": _svc("vehicle", f"{_C}/vehicle/state", what="vehicle dynamics"),
    "driver": _svc("driver", f"{_C}/driver/input", what="driver model"),
    "traffic": _svc("traffic", WORLD_TRAFFIC, queryables=(WORLD_ROAD,), what="SUMO traffic, road geometry"),
    "cueing": _svc("cueing", f"{_C}/cueing/platform_setpoint", what="motion cueing"),
    "seat": _svc("seat", f"{_C}/seat/setpoint", what="seat cueing"),
    "haptics": _svc("haptics", f"{_C}/haptics/torque", what="steering-wheel feel"),
    "gateway_can": _svc("gateway_can", f"{_C}/drives/state", f"{_C}/haptics/torque", f"{_C}/driver/input",
                        f"{_C}/safety/estop", what="CANopen gateway: drives, wheel loop, pedals, e-stop button"),
    "drives": _svc("drives", what="drive emulators"),
    "recorder": _svc("recorder", what="MCAP recorder"),
    # minisim-av (node audio_visual): it watches; a desk's driver/input needs an identity with that put (not this)
    "av": Identity(nodes=("audio_visual",), what="audio-visual display server"),
    "router": Identity(full=True, what="discovery router (routes everything)"),
    "up": _svc("up", what="minisim up's status session"),
    "operator": Identity(puts=(f"{_C}/safety/estop", f"{_C}/gateway_can/command"), nodes=("operator", "gateway_cli"),
                         what="operator CLI: e-stop, gateway commands"),
    "display": Identity(what="viewer: subscribe and query only"),
    "replay": Identity(puts=(ALL_KEYS,), nodes=("replay",), queryables=(WORLD_ROAD,),
                       what="replays a recording onto the bus and serves its road (lab tool)"),
}
"""Every identity and its rights: the one source of truth for certificates and the ACL. Everybody may subscribe,
query (:data:`QUERY_KEYS`), declare liveliness subscribers and liveliness queries on ``minisim/**``."""


def identity_of(service: str) -> str:
    """The identity whose certificate a node named ``service`` uses (``gateway_cli`` → ``operator``); the name itself
    when no identity lists it (then :func:`check_files` says it is unknown)."""
    return next((name for name, ident in IDENTITIES.items() if service in ident.nodes), service)


def check_identity(name: str) -> Identity:
    """The rights of ``name``, or :class:`SecureError` naming the known identities."""
    try:
        return IDENTITIES[name]
    except KeyError:
        raise SecureError(f"unknown identity {name!r}: expected one of {', '.join(IDENTITIES)}") from None


# --- access control --------------------------------------------------------------------------------


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str], keys: Sequence[str]) -> dict[str, object]:
    return {"id": rid, "messages": list(messages), "flows": list(flows), "permission": "allow", "key_exprs": list(keys)}


def acl_config() -> dict[str, object]:
    """Zenoh's ``access_control`` object for :data:`IDENTITIES` (default deny; subjects by certificate CN)."""
    rules = [
        # anybody may watch: subscribe, liveliness subscribe and query
        _rule("observe", ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"),
              ("ingress", "egress"), (ALL_KEYS,)),
        _rule("ask", ("query",), ("ingress", "egress"), QUERY_KEYS),
        # what we send anybody: data to its subscribers, replies to its queries, the declarations it must know
        _rule("deliver", ("put", "delete", "reply", "declare_queryable", "liveliness_token"), ("egress",),
              (ALL_KEYS,)),
    ]
    common = ["observe", "ask", "deliver"]
    subjects: list[dict[str, object]] = []
    policies: list[dict[str, object]] = []
    for name, ident in IDENTITIES.items():
        own: list[str] = []
        if ident.full:
            rules.append(_rule(f"{name}-all", MESSAGES, ("ingress", "egress"), ("**",)))
            own.append(f"{name}-all")
        puts = [*ident.puts, *(f"{_C}/{n}/log" for n in ident.nodes)]   # every node publishes its log records
        if puts:
            rules.append(_rule(f"{name}-put", ("put", "delete"), ("ingress",), puts))
            own.append(f"{name}-put")
        serve = [f"{_C}/{n}/{q}" for n in ident.nodes for q in ("status", "params")] + list(ident.queryables)
        if serve:
            rules.append(_rule(f"{name}-serve", ("declare_queryable", "reply"), ("ingress",), serve))
            own.append(f"{name}-serve")
        if ident.nodes:
            rules.append(_rule(f"{name}-alive", ("liveliness_token",), ("ingress",),
                               [f"{_C}/alive/{n}" for n in ident.nodes]))
            own.append(f"{name}-alive")
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": common + own, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --- reading and checking files --------------------------------------------------------------------


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise SecureError(f"{what} {path}: file not found") from None
    except OSError as exc:
        raise SecureError(f"{what} {path}: cannot read: {exc.strerror}") from None


def _load_cert(path: Path, what: str) -> x509.Certificate:
    data = _read(path, what)  # outside the try: SecureError is a ValueError too
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise SecureError(f"{what} {path}: not a PEM certificate") from None


def _load_key(path: Path, what: str) -> ec.EllipticCurvePrivateKey:
    data = _read(path, what)
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError):
        raise SecureError(f"{what} {path}: not an unencrypted PEM private key") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise SecureError(f"{what} {path}: expected an ECDSA key, got {type(key).__name__}")
    return key


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _check_dates(cert: x509.Certificate, path: Path, what: str) -> None:
    now = _now()
    if now > cert.not_valid_after_utc:
        raise SecureError(f"{what} {path}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if now < cert.not_valid_before_utc:
        raise SecureError(f"{what} {path}: not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")


def _same_key(cert: x509.Certificate, key: ec.EllipticCurvePrivateKey) -> bool:
    fmt = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    return cert.public_key().public_bytes(*fmt) == key.public_key().public_bytes(*fmt)


def _signed_by(cert: x509.Certificate, ca: x509.Certificate) -> bool:
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return False
    return True


def _common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def _load_pair(directory: Path, name: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    what = "CA certificate" if name == CA_NAME else f"{name} certificate"
    pem, keyf = directory / f"{name}.pem", directory / f"{name}.key"
    cert = _load_cert(pem, what)
    key = _load_key(keyf, what.replace("certificate", "key"))
    if not _same_key(cert, key):
        raise SecureError(f"{keyf}: key does not match the certificate {pem}")
    return cert, key


def check_files(secure_dir: str | Path, identity: str) -> tuple[Path, Path, Path]:
    """``(ca.pem, <identity>.pem, <identity>.key)`` of ``secure_dir`` (absolute), after checking that they are
    readable, current, matching, signed by the CA and named ``identity``; :class:`SecureError` otherwise."""
    check_identity(identity)
    d = Path(secure_dir).expanduser().absolute()
    if not d.is_dir():
        raise SecureError(f"secure directory {d}: {'not a directory' if d.exists() else 'not found'}"
                          f" (create it with: minisim certs --out {d})")
    ca_pem = d / f"{CA_NAME}.pem"
    ca = _load_cert(ca_pem, "CA certificate")
    _check_dates(ca, ca_pem, "CA certificate")
    pem, key = d / f"{identity}.pem", d / f"{identity}.key"
    if not pem.exists():
        raise SecureError(f"{identity} certificate {pem}: file not found"
                          f" (create it with: minisim certs --out {d} --identity {identity})")
    cert, _ = _load_pair(d, identity)
    _check_dates(cert, pem, f"{identity} certificate")
    if not _signed_by(cert, ca):
        raise SecureError(f"{identity} certificate {pem}: not signed by the CA {ca_pem}")
    if (cn := _common_name(cert)) != identity:
        raise SecureError(f"{identity} certificate {pem}: its common name is {cn!r}, not {identity!r}")
    return ca_pem, pem, key


def config_entries(secure_dir: str | Path, identity: str, *, listen: bool) -> list[tuple[str, object]]:
    """Zenoh config entries ``(path, JSON value)`` for a session of ``identity``: mutual TLS with the lab CA and the
    ACL of :data:`IDENTITIES`. ``listen``: the session listens (a peer or the router), so it needs the listen pair
    too. Endpoints (``tls/HOST:PORT``) are the caller's. Apply with ``cfg.insert_json5(k, json.dumps(v))``."""
    ca, pem, key = check_files(secure_dir, identity)
    tls = "transport/link/tls"
    entries: list[tuple[str, object]] = [
        (f"{tls}/root_ca_certificate", str(ca)),
        (f"{tls}/enable_mtls", True),
        (f"{tls}/connect_certificate", str(pem)),
        (f"{tls}/connect_private_key", str(key)),
        (f"{tls}/verify_name_on_connect", True),
        (f"{tls}/close_link_on_expiration", True),
    ]
    if listen:
        entries += [(f"{tls}/listen_certificate", str(pem)), (f"{tls}/listen_private_key", str(key))]
    entries.append(("access_control", acl_config()))
    return entries


# --- making certificates ---------------------------------------------------------------------------

_DNS = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}"
                  r"[A-Za-z0-9])?)*\.?$")


def _san(hosts: Sequence[str]) -> list[x509.GeneralName]:
    names: list[str] = ["localhost", "127.0.0.1", "::1"]
    hostname = socket.gethostname()
    if hostname and _DNS.match(hostname):
        names.append(hostname)
    names += list(hosts)
    out: list[x509.GeneralName] = []
    seen: set[str] = set()
    for h in names:
        h = h.strip().strip("[]")
        try:
            gn: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(h))
        except ValueError:
            if not _DNS.match(h):
                raise SecureError(f"invalid host {h!r}: expected an IP address or a DNS name") from None
            gn = x509.DNSName(h.rstrip(".").lower())
        if (k := repr(gn)) not in seen:
            seen.add(k)
            out.append(gn)
    return out


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` atomically with permission ``mode`` (a key is never readable by others)."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise SecureError(f"cannot write {path}: {exc.strerror}") from None


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _new_ca(days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    # a unique name: a certificate of another lab's CA is then an unknown issuer, not a bad signature
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "minisim"),
                      x509.NameAttribute(NameOID.COMMON_NAME, f"minisim lab CA {secrets.token_hex(4)}")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name).issuer_name(name).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=max(days, CA_DAYS_MIN)))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _new_identity(name: str, ca: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey, days: int,
                  san: list[x509.GeneralName]) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "minisim"),
                                 x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca.not_valid_after_utc))  # never outlives its CA
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        # a Zenoh peer both listens (server) and connects (client)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                       critical=False)
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def make_certs(out: Path, hosts: Sequence[str] = (), days: int = 825, identities: Sequence[str] | None = None,
               overwrite: bool = False) -> list[Path]:
    """Write the lab CA (``ca.pem``, ``ca.key``) and one ECDSA P-256 certificate per identity (``<name>.pem``,
    ``<name>.key``; CN = name; SAN localhost, 127.0.0.1, ::1, this hostname and ``hosts``) into ``out``.

    An existing CA is kept unless ``overwrite``: new identities are signed with it and existing identity files
    (signed by it) are left alone; delete one identity's files to reissue it. Returns the paths written; keys are
    mode 0600. ``identities=None``: all of :data:`IDENTITIES`.
    """
    if days < 1:
        raise SecureError(f"invalid validity {days} days: must be at least 1")
    names = list(dict.fromkeys(IDENTITIES if identities is None else identities))
    for n in names:
        check_identity(n)
    san = _san(hosts)
    out = Path(out).expanduser()
    if out.exists() and not out.is_dir():
        raise SecureError(f"{out}: not a directory")
    ca_files = [out / f"{CA_NAME}.pem", out / f"{CA_NAME}.key"]
    keep_ca = not overwrite and any(p.exists() for p in ca_files)
    ca: x509.Certificate | None = None
    ca_key: ec.EllipticCurvePrivateKey | None = None
    if keep_ca:
        ca, ca_key = _load_pair(out, CA_NAME)
        _check_dates(ca, ca_files[0], "CA certificate")
    todo: list[str] = []
    for n in names:
        files = [out / f"{n}.pem", out / f"{n}.key"]
        if overwrite or not any(p.exists() for p in files):
            todo.append(n)
            continue
        # left alone: check now that it belongs to this CA, before anything is written
        cert, _ = _load_pair(out, n)
        if ca is None or not _signed_by(cert, ca):
            raise SecureError(f"{files[0]} exists but is not signed by {'the CA ' + str(ca_files[0]) if ca else 'a CA'}"
                              f" in {out}: delete it or pass overwrite (--overwrite) to make a new CA")
    try:
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise SecureError(f"cannot create {out}: {exc.strerror}") from None
    written: list[Path] = []
    if ca is None or ca_key is None:
        ca, ca_key = _new_ca(days)
        _write(ca_files[1], _key_pem(ca_key), 0o600)
        _write(ca_files[0], ca.public_bytes(serialization.Encoding.PEM), 0o644)
        written += [ca_files[0], ca_files[1]]
    for n in todo:
        cert, key = _new_identity(n, ca, ca_key, days, san)
        pem, keyf = out / f"{n}.pem", out / f"{n}.key"
        _write(keyf, _key_pem(key), 0o600)
        _write(pem, cert.public_bytes(serialization.Encoding.PEM), 0o644)
        written += [pem, keyf]
    return written
