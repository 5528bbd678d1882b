"""`qlacs certs init DIR`: a development CA and one certificate per process of a secure mission.

Made with the `cryptography` package (no `openssl` command needed): ECDSA P-256 keys in PKCS#8
PEM (what Zenoh's TLS reads), the CA valid 10 years, process certificates 1 year, each with its
name as common name and subject alternative name. Private keys are written mode 0600. Running it
again on the same directory keeps what is there and issues only the missing names, signed by
the same CA; a directory holding another CA's files is refused.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import secrets
from pathlib import Path

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.io.security import (
    CA_CERT,
    CA_KEY,
    FLEET,
    SERVICES,
    USERS,
    cert_path,
    check_name,
    key_path,
    read_fleet,
    read_users,
)

CA_DAYS = 3650
CERT_DAYS = 365


def init(directory: Path, robots: int, extra: list[str]) -> tuple[list[str], list[str]]:
    """Make or complete the directory; returns (names issued now, names already there)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    names = list(SERVICES) + robot_ids(robots) if robots else list(SERVICES)
    for name in extra:
        check_name(name)
        if name not in names:
            names.append(name)
    if directory.exists() and not directory.is_dir():
        raise ConfigError(f"{directory}: exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    ca_cert_file, ca_key_file = directory / CA_CERT, directory / CA_KEY
    if ca_cert_file.exists() != ca_key_file.exists():
        raise ConfigError(f"{directory}: has {CA_CERT if ca_cert_file.exists() else CA_KEY} "
                          "but not the other: not a directory qlacs certs init made")
    if ca_cert_file.exists():
        try:
            ca_cert = x509.load_pem_x509_certificate(ca_cert_file.read_bytes())
            ca_key = serialization.load_pem_private_key(ca_key_file.read_bytes(), None)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{directory}: cannot read its CA ({exc})") from None
        if ca_key.public_key() != ca_cert.public_key():
            raise ConfigError(f"{directory}: {CA_KEY} is not the key of {CA_CERT}")
    else:
        ca_key = _new_key()
        ca_cert = _ca_certificate(ca_key)
        _write_key(ca_key_file, ca_key)
        ca_cert_file.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    users = read_users(directory / USERS) if (directory / USERS).exists() else {}
    known = read_fleet(directory) if (directory / FLEET).exists() else []
    issued, kept = [], []
    for name in names:
        if cert_path(directory, name).exists() and key_path(directory, name).exists():
            kept.append(name)
        else:
            key = _new_key()
            _write_key(key_path(directory, name), key)
            cert_path(directory, name).write_bytes(
                _leaf_certificate(name, key, ca_cert, ca_key).public_bytes(
                    serialization.Encoding.PEM))
            issued.append(name)
        users.setdefault(name, secrets.token_urlsafe(18))
    _write_private(directory / USERS,
                   "".join(f"{u}:{pw}\n" for u, pw in users.items()).encode())
    every = known + [n for n in names if n not in known]
    (directory / FLEET).write_text(json.dumps({"names": every}, indent=2) + "\n")
    return issued, kept


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization
    _write_private(path, key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))


def _name(common: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "QLACS fleet"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common)])


def _ca_certificate(key):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    now = dt.datetime.now(dt.UTC)
    name = _name(f"QLACS fleet development CA {secrets.token_hex(4)}")
    return (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))


def _leaf_certificate(name: str, key, ca_cert, ca_key):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID
    now = dt.datetime.now(dt.UTC)
    return (x509.CertificateBuilder().subject_name(_name(name))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
