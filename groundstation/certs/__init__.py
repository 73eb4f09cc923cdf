"""The fleet CA: certificates for mutual TLS between drones and the base station.

``init_fleet(out_dir, names)`` creates a CA and one certificate per name, laid
out as :mod:`missions.proto.rpc` reads them (``ca.pem``, ``<name>.pem``,
``<name>.key``). Keys are EC P-256; private keys are written 0600. Every
certificate names the party (CN and a DNS SAN) plus the loopback host and
address, so fleets emulated on one machine verify too, and its fleet role in
the subject's OU (``cd``, ``sd`` or ``bs``), which servers check every call
against (:mod:`missions.proto.roles`). A name's role is its prefix (``cd0``,
``sd12``, ``bs``) or given as ``ROLE:NAME`` (``cd:alpha``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from missions.errors import InputError
from missions.proto.roles import ROLES, caller_from_pem

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")


class CertError(InputError):
    """Certificate names or files are unusable."""


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _san(name: str, hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    entries: list[x509.GeneralName] = [x509.DNSName(name)]
    for h in hosts:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            entries.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(entries)


def role_of(name: str) -> tuple[str, str]:
    """``(role, name)`` of ``ROLE:NAME`` or of a name starting with its role (``cd0``)."""
    name = name.strip()
    if ":" in name:
        role, _, rest = name.partition(":")
        if role not in ROLES:
            raise CertError(f"{name!r}: role {role!r} is not one of {', '.join(ROLES)}")
        return role, rest.strip()
    for role in ROLES:
        if name.lower().startswith(role):
            return role, name
    raise CertError(
        f"cannot tell the fleet role of {name!r}: start it with cd, sd or bs "
        f"(cd0, sd3, bs) or write ROLE:NAME (cd:{name})"
    )


def check_names(names: Sequence[str]) -> list[str]:
    """The names without their ``ROLE:`` prefix, checked (see :func:`check_members`)."""
    return [n for _, n in check_members(names)]


def check_members(names: Sequence[str]) -> list[tuple[str, str]]:
    """``(role, name)`` of every entry; refuses bad, reserved and repeated names."""
    out: list[str] = []
    roles: list[str] = []
    for entry in names:
        role, n = role_of(entry)
        if not _NAME_RE.match(n):
            raise CertError(f"drone name {n!r} must be 1-63 of letters, digits, '_', '-', '.'")
        if n == "ca":
            raise CertError("'ca' is reserved for the fleet CA's own files")
        if n in out:
            raise CertError(f"drone name {n!r} is listed twice")
        out.append(n)
        roles.append(role)
    if not out:
        raise CertError("no drone names given")
    return list(zip(roles, out, strict=True))


def init_fleet(
    out_dir: str | Path,
    names: Sequence[str],
    *,
    days: int = 365,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    fleet: str = "aeroresq",
) -> list[Path]:
    """Create a fleet CA in ``out_dir`` and one certificate + key per name; returns the files."""
    members = check_members(names)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, fleet),
            x509.NameAttribute(NameOID.COMMON_NAME, f"{fleet} fleet CA"),
        ]
    )
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    files = [out / "ca.pem", out / "ca.key"]
    files[0].write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    _write_key(files[1], ca_key)
    for role, name in members:
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, fleet),
                x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
                x509.NameAttribute(NameOID.COMMON_NAME, name),
            ]
        )
        cert = (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_san(name, hosts), critical=False)
            # Every party is both a server (its own service) and a client (of its peers').
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(out / f"{name}.key", key)
        files += [out / f"{name}.pem", out / f"{name}.key"]
    return files


def fleet_roster(certs_dir: str | Path) -> dict[str, str]:
    """Drone id -> role of every certificate in ``certs_dir`` issued with a role (not the CA)."""
    roster: dict[str, str] = {}
    for pem in sorted(Path(certs_dir).glob("*.pem")):
        if pem.name == "ca.pem":
            continue
        try:
            caller = caller_from_pem(pem.read_bytes())
        except ValueError as exc:
            raise CertError(f"{pem}: not a PEM certificate ({exc})") from None
        if caller.role:
            roster[caller.id] = caller.role
    return roster
