"""Secure deployment profile: a per-user certificate authority, per-device certificates, mTLS Zenoh configs.

Certificates are made with the ``cryptography`` library (ECDSA P-256, SHA-256; no hand-rolled crypto):

- the user's CA: self-signed, ``CN = gazegrasp CA <user>``, BasicConstraints ca (path length 0);
- one certificate per device, signed by the CA: ``CN = gazegrasp:<user>:<device>``
  (:func:`edge.access_control.common_name`, the identity access control matches on), serverAuth + clientAuth
  (every device both listens and connects), subject alternative names ``localhost``, ``127.0.0.1`` and any
  host names / addresses given for the device (checked by ``verify_name_on_connect``).

A deployment directory (``gazegrasp certs --user U --out DIR``) holds ``ca.pem`` (public), ``ca.key``
(secret: keep it off the devices, needed only to add devices later) and one directory per device with
``ca.pem``, ``cert.pem``, ``key.pem`` (mode 0600), ``zenoh.json5`` (the device's Zenoh config for
``-c FILE``) and, for the actuator, ``fusion-cert.pem`` (to verify command signatures), and
``deployment.json`` (devices, roles, certificate names, revoked devices, addresses: what the configs are
rebuilt from, :func:`write_configs`). Copy a device's directory to the device (``deploy_dir``: the directory
it will live in there). Several users on one router, revocation: :mod:`peers.runtime.site`. The configs give:

- TLS on every link, mutual (``enable_mtls``), only the ``tls`` protocol accepted (a plain ``tcp`` client
  cannot even open a link), the user's CA as the only root: a certificate of another user's CA, or none,
  fails the handshake;
- the user's access-control rules (:func:`edge.access_control.acl_config`) in every config;
- multicast scouting off (peers find each other through the router's gossip), ``close_link_on_expiration``.

Also here: :class:`CommandSigner` / :class:`CommandVerifier`, the actuator's defence in depth. The fusion
peer signs every grasp-command payload with its device key (ECDSA) and sends the signature as the
Zenoh attachment; the actuator verifies it against the fusion certificate (checked against the CA and the
expected common name at start-up) and rejects unsigned or wrongly signed commands, and
commands naming another model. This holds even if access control is misconfigured or bypassed.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from edge.access_control import acl_config, common_name, name_generation, same_device
from edge.keys import Keys

DEFAULT_ROUTER_PORT = 7447
_SIG = ec.ECDSA(hashes.SHA256())


# ------------------------------------------------------------------------------------------- certificates
def _key_usage(*, sign_certs: bool) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                         data_encipherment=False, key_agreement=False, key_cert_sign=sign_certs,
                         crl_sign=sign_certs, encipher_only=False, decipher_only=False)


def _validity(days: float) -> tuple[datetime.datetime, datetime.datetime]:
    now = datetime.datetime.now(datetime.timezone.utc)
    end = now + datetime.timedelta(days=days)
    return min(now - datetime.timedelta(minutes=5), end - datetime.timedelta(days=1)), end  # days < 0: expired


def make_ca(user: str, days: float = 3650) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A new self-signed CA for ``user`` (valid ``days`` days)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"gazegrasp CA {user}")])
    start, end = _validity(days)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_key_usage(sign_certs=True), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_device_cert(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, user: str, device: str,
                     hosts: tuple[str, ...] = (), days: float = 825, generation: int = 0,
                     ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """Key and certificate of ``device`` of ``user`` signed by the CA; SANs localhost, 127.0.0.1, ``hosts``;
    common name :func:`edge.access_control.common_name` (``generation``: re-issued after a revocation)."""
    key = ec.generate_private_key(ec.SECP256R1())
    names = list(dict.fromkeys(("localhost", "127.0.0.1", *hosts)))
    start, end = _validity(days)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                                        common_name(user, device, generation))]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(sign_certs=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName([_san(h) for h in names]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    """PKCS#8 PEM, unencrypted (devices start unattended), created with mode 0600."""
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def write_cert(cert: x509.Certificate, path: Path) -> None:
    Path(path).write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def load_cert(path: str | Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(Path(path).read_bytes())


def load_key(path: str | Path) -> ec.EllipticCurvePrivateKey:
    key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ValueError(f"{path}: expected an EC private key")
    return key


def cert_common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def check_issued_by(cert: x509.Certificate, ca_cert: x509.Certificate) -> None:
    """Raise ValueError unless ``cert`` is signed by ``ca_cert`` and valid now."""
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise ValueError(f"certificate {cert_common_name(cert)!r} is not issued by "
                         f"{cert_common_name(ca_cert)!r}: {exc}") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise ValueError(f"certificate {cert_common_name(cert)!r} is not valid now")


# ------------------------------------------------------------------------------------------- zenoh config
@dataclass(frozen=True)
class TlsFiles:
    """Paths (as the device will see them) of the CA certificate and the device's certificate and key."""

    ca: str
    cert: str
    key: str


def tls_section(files: TlsFiles, verify_name: bool = True) -> dict:
    """``transport/link/tls``: mTLS with the device's certificate on both listening and connecting links."""
    return {"root_ca_certificate": files.ca, "listen_private_key": files.key, "listen_certificate": files.cert,
            "enable_mtls": True, "connect_private_key": files.key, "connect_certificate": files.cert,
            "verify_name_on_connect": verify_name, "close_link_on_expiration": True}


def secure_config(files: TlsFiles, *, mode: str, listen: list[str], connect: list[str],
                  access_control: dict | None, verify_name: bool = True) -> dict:
    """A whole Zenoh config (JSON-able dict) for the secure profile."""
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise ValueError(f"secure profile endpoints must be tls/..., got {endpoint!r}")
    config: dict = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        # Retry a lost router quickly (Zenoh's default backs off to 4 s): reconnect within ~0.5 s of its return.
        "connect": {"endpoints": list(connect),
                    "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls_section(files, verify_name)}},
    }
    if access_control is not None:
        config["access_control"] = access_control
    return config


@dataclass(frozen=True)
class Deployment:
    """What ``gazegrasp certs`` writes: directory, user, devices (name -> role), router endpoint."""

    out: Path
    user: str
    devices: dict[str, str]
    router: str

    def config_path(self, device: str) -> Path:
        return self.out / device / "zenoh.json5"


RECORD = "deployment.json"  # what a deployment directory holds (devices, names, revocations): re-writes configs


def load_record(out: str | Path) -> dict:
    """The ``deployment.json`` of a deployment directory (ValueError if it has none)."""
    path = Path(out) / RECORD
    if not path.exists():
        raise ValueError(f"{out}: no {RECORD} (not a deployment made by gazegrasp certs)")
    return json.loads(path.read_text())


def write_deployment(out: str | Path, user: str, devices: dict[str, str], *, prefix: str = "gazegrasp",
                     router: str = f"127.0.0.1:{DEFAULT_ROUTER_PORT}", router_listen: str | None = None,
                     peer_listen: str = "127.0.0.1:0", hosts: dict[str, tuple[str, ...]] | None = None,
                     deploy_dir: str | None = None, verify_name: bool = True, peer_mode: str = "peer",
                     days: float = 825, ca: tuple[ec.EllipticCurvePrivateKey, x509.Certificate] | None = None,
                     router_cn: str | None = None, router_ca_pem: bytes | None = None) -> Deployment:
    """Create the CA (unless ``ca`` is given), device certificates and configs under ``out``.

    ``router``: address the devices connect to (``host:port``); ``router_listen``: where the router listens
    (default: the port of ``router`` on all interfaces, ``0.0.0.0``; loopback if ``router`` is loopback);
    ``peer_listen``: where peers listen for direct peer links (``host:0`` picks a free port); ``hosts``:
    extra SAN names/addresses per device; ``deploy_dir``: directory a device's files will live in on the
    device, ``{device}`` replaced by the device name (default: the absolute path of ``out/<device>``);
    ``peer_mode``: ``peer`` (direct links found by gossip, rules enforced in every node) or ``client``
    (everything through the router). ``router_cn`` + ``router_ca_pem``: the devices join another
    deployment's router (:mod:`peers.runtime.site`): no router device here; the router is trusted by its
    certificate name in the rules and its CA certificate, appended to each device's ``ca.pem``.

    With ``ca`` (``--reuse-ca``) an existing deployment grows: ``devices`` are (re-)issued, the others kept,
    and every device's config is rewritten (the rules name them all). A revoked device name is re-issued
    under a new generation of its common name, so the lost certificate stays locked out. The directory's
    ``deployment.json`` records all of it (:func:`write_configs` rebuilds the configs from it).
    """
    out = Path(out).resolve()
    Keys(prefix=prefix, user=user)  # validates user and prefix
    previous = load_record(out) if ca is not None and (out / RECORD).exists() else None
    if previous is not None:  # growing a deployment: its devices keep connecting where they did
        if previous["user"] != user:
            raise ValueError(f"{out} is the deployment of user {previous['user']!r}, not {user!r}")
        router, router_listen = previous["router"], previous["router_listen"]
        router_cn = router_cn or previous.get("router_cn")
    roles = {**(previous["devices"] if previous else {}), **devices}.values()
    if router_cn is None and "router" not in roles:
        raise ValueError("a deployment needs a device with the router role")
    if router_cn is not None and "router" in roles:
        raise ValueError("devices joining another deployment's router cannot have a router of their own")
    hosts = hosts or {}
    unknown = set(hosts) - set(devices)
    if unknown:
        raise ValueError(f"--host names unknown devices: {sorted(unknown)}")
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca_cert = ca or make_ca(user)
    write_cert(ca_cert, out / "ca.pem")
    if ca is None:
        write_key(ca_key, out / "ca.key")
    router_host, _, router_port = router.rpartition(":")
    if router_listen is None:
        loop = router_host in ("127.0.0.1", "localhost", "[::1]")
        router_listen = f"{'127.0.0.1' if loop else '0.0.0.0'}:{router_port}"
    record = {"user": user, "prefix": prefix, "devices": {}, "names": {}, "revoked": {}, "router": router,
              "router_listen": router_listen, "peer_listen": peer_listen, "deploy_dir": deploy_dir,
              "verify_name": verify_name, "peer_mode": peer_mode, "router_cn": router_cn}
    if previous is not None:
        for k in ("devices", "names", "revoked"):
            record[k] = dict(previous[k])
    trust = ca_cert.public_bytes(serialization.Encoding.PEM) + (router_ca_pem or b"")
    for device, role in devices.items():
        ddir = out / device
        ddir.mkdir(exist_ok=True)
        generation = record["revoked"].pop(device, -1) + 1 if device in record["revoked"] else 0
        if previous is not None and device in previous["names"] and device not in previous["revoked"]:
            generation = name_generation(previous["names"][device])  # re-issued in place: same name, same rules
        key, cert = make_device_cert(ca_key, ca_cert, user, device, tuple(hosts.get(device, ())), days, generation)
        write_key(key, ddir / "key.pem")
        write_cert(cert, ddir / "cert.pem")
        (ddir / "ca.pem").write_bytes(trust)
        record["devices"][device] = role
        record["names"][device] = common_name(user, device, generation)
    (out / RECORD).write_text(json.dumps(record, indent=1) + "\n")
    write_configs(out)
    return Deployment(out, user, dict(record["devices"]), router)


def deployment_acl(record: dict, id_prefix: str = "") -> dict:
    """The access rules of one deployment record: its active devices (and a joined router, by name)."""
    keys = Keys(prefix=record["prefix"], user=record["user"])
    devices = {d: r for d, r in record["devices"].items() if d not in record["revoked"]}
    names = {d: record["names"][d] for d in devices}
    if record.get("router_cn"):
        devices["router"], names["router"] = "router", record["router_cn"]
    return acl_config(keys, devices, names=names, id_prefix=id_prefix)


def write_configs(out: str | Path, router_acl: dict | None = None) -> list[str]:
    """(Re)write every active device's ``zenoh.json5`` from ``deployment.json``; returns the devices written.

    ``router_acl``: the rules for this deployment's router (several users' merged, :mod:`peers.runtime.site`);
    default: this deployment's own."""
    out = Path(out).resolve()
    record = load_record(out)
    acl = deployment_acl(record)
    written = []
    for device, role in record["devices"].items():
        if device in record["revoked"]:
            continue
        ddir = out / device
        base = Path(record["deploy_dir"].replace("{device}", device)) if record["deploy_dir"] else ddir
        files = TlsFiles(ca=str(base / "ca.pem"), cert=str(base / "cert.pem"), key=str(base / "key.pem"))
        if role == "router":
            config = secure_config(files, mode="router", listen=[f"tls/{record['router_listen']}"], connect=[],
                                   access_control=router_acl or acl, verify_name=record["verify_name"])
        else:
            listen = [f"tls/{record['peer_listen']}"] if record["peer_mode"] == "peer" else []
            config = secure_config(files, mode=record["peer_mode"], listen=listen,
                                   connect=[f"tls/{record['router']}"], access_control=acl,
                                   verify_name=record["verify_name"])
        (ddir / "zenoh.json5").write_text(json.dumps(config, indent=2) + "\n")
        written.append(device)
    fusions = [d for d in written if record["devices"][d] == "fusion"]
    for device in (d for d in written if record["devices"][d] == "actuator" and len(fusions) == 1):
        # the actuator verifies command signatures against the fusion peer's (public) certificate
        (out / device / "fusion-cert.pem").write_bytes((out / fusions[0] / "cert.pem").read_bytes())
    return written


# ------------------------------------------------------------------------------- command origin (actuator)
class CommandSigner:
    """Signs command payloads with the fusion peer's device key; the signature travels as the attachment."""

    def __init__(self, key_path: str | Path):
        self._key = load_key(key_path)

    def sign(self, payload: bytes) -> bytes:
        return self._key.sign(bytes(payload), _SIG)


class CommandVerifier:
    """Accepts a command only if signed by the expected device of the user's CA (and, optionally, model).

    ``cert_path``: the fusion peer's certificate (public); it must be issued by ``ca_path`` and carry the
    common name ``expected_cn`` (checked once, here; ValueError otherwise). ``check`` returns ``None`` for
    an accepted command or the reason for rejecting it (the caller counts it).
    """

    def __init__(self, cert_path: str | Path, ca_path: str | Path, expected_cn: str,
                 expected_model: str | None = None):
        cert = load_cert(cert_path)
        check_issued_by(cert, load_cert(ca_path))
        if not same_device(cert_common_name(cert), expected_cn):  # a re-issued fusion peer: a later generation
            raise ValueError(f"{cert_path}: common name {cert_common_name(cert)!r}, expected {expected_cn!r}")
        public = cert.public_key()
        if not isinstance(public, ec.EllipticCurvePublicKey):
            raise ValueError(f"{cert_path}: expected an EC certificate")
        self._public = public
        self.expected_model = expected_model

    def check(self, payload: bytes, attachment: bytes | None, model_id: str | None = None) -> str | None:
        if not attachment:
            return "unsigned"
        try:
            self._public.verify(bytes(attachment), bytes(payload), _SIG)
        except InvalidSignature:
            return "bad-signature"
        if self.expected_model is not None and model_id != self.expected_model:
            return "wrong-model"
        return None
