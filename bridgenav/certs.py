"""Certificates and logins for the secure deployment (``bridgenav certs``).

One throw-away-or-not certificate authority and what the ``*.secure.json5`` configs name:

- ``ca.pem`` (public) and ``ca-key.pem`` (the CA's key: keep it off both machines);
- ``robot-cert.pem`` / ``robot-key.pem``: common name ``bridgenav-robot``, subjectAltName the
  robot's address or host name (the base hub checks it, ``verify_name_on_connect``);
- ``base-cert.pem`` / ``base-key.pem``: common name ``bridgenav-base``, which the robot's
  access control matches;
- ``robot-users.txt`` (the robot's dictionary: ``robot`` for its services, ``base`` for the
  base hub), ``base-users.txt`` (the base station's: ``base-service``), one
  ``user:password`` line each, with fresh random passwords, and ``passwords.json`` with the
  same passwords, to fill in the configs' ``change-me`` fields.

Keys: EC P-256. Private keys, users files and passwords are written mode 0600, certificates
0644. Files are created exclusively: an existing CA is never overwritten by accident.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from bridgenav.errors import InvalidInputError

__all__ = ["BASE_CN", "ROBOT_CN", "CertificateSet", "write_certificates"]

ROBOT_CN = "bridgenav-robot"
BASE_CN = "bridgenav-base"
_USERS = {"robot": ("robot", "base"), "base": ("base-service",)}


@dataclass(frozen=True, slots=True)
class CertificateSet:
    """What :func:`write_certificates` wrote.

    Attributes
    ----------
    directory : where.
    files : the names written, in order.
    passwords : user name -> password (also in ``passwords.json``).
    """

    directory: Path
    files: tuple[str, ...]
    passwords: dict[str, str]


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)  # the umask may have cleared bits of the mode asked for


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def write_certificates(
    directory: str | os.PathLike[str],
    robot_host: str,
    *,
    days: int = 365,
    now: dt.datetime | None = None,
) -> CertificateSet:
    """Write a CA, the robot's and the base station's certificates and the users files.

    Parameters
    ----------
    directory : created if missing; none of the files may exist in it yet.
    robot_host : the robot's address (IPv4/IPv6) or host name as the base hub connects to
        it; it becomes the robot certificate's subjectAltName.
    days : validity of every certificate.
    now : the start of validity (default: the current UTC time); for reproducible tests.

    Returns
    -------
    CertificateSet

    Raises
    ------
    InvalidInputError
        An empty host, a non-positive ``days``, or a file that already exists.

    Notes
    -----
    Three EC P-256 key pairs and three signatures: a few milliseconds.
    """
    if not robot_host or any(c.isspace() for c in robot_host):
        raise InvalidInputError(f"robot_host {robot_host!r} is not an address or host name")
    if days <= 0:
        raise InvalidInputError(f"days = {days}; expected > 0")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    names = ("ca.pem", "ca-key.pem", "robot-cert.pem", "robot-key.pem", "base-cert.pem",
             "base-key.pem", "robot-users.txt", "base-users.txt", "passwords.json")
    existing = [n for n in names if (out / n).exists()]
    if existing:
        raise InvalidInputError(f"{out} already holds {', '.join(existing)}; not overwritten")
    start = (now or dt.datetime.now(dt.UTC)) - dt.timedelta(minutes=5)  # clock skew
    end = start + dt.timedelta(days=days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("bridgenav-ca")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, key_cert_sign=True, crl_sign=True,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), 0o644)
    _write(out / "ca-key.pem", _key_pem(ca_key), 0o600)

    for who, cn, san in (("robot", ROBOT_CN, [_san(robot_host), x509.DNSName(ROBOT_CN)]),
                         ("base", BASE_CN, [x509.DNSName(BASE_CN)])):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName(san), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write(out / f"{who}-cert.pem", cert.public_bytes(serialization.Encoding.PEM), 0o644)
        _write(out / f"{who}-key.pem", _key_pem(key), 0o600)

    passwords = {user: secrets.token_urlsafe(24) for users in _USERS.values() for user in users}
    for side, users in _USERS.items():
        text = "".join(f"{u}:{passwords[u]}\n" for u in users)
        _write(out / f"{side}-users.txt", text.encode(), 0o600)
    _write(out / "passwords.json", (json.dumps(passwords, indent=2) + "\n").encode(), 0o600)
    return CertificateSet(out, names, passwords)
