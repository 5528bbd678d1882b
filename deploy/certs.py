"""`qlacs certs init DIR`: a development CA and one certificate per process of a secure mission.

Made with the `cryptography` package (no `openssl` command needed): ECDSA P-256 keys in PKCS#8
PEM (what Zenoh's TLS reads), the CA valid 10 years, process certificates 1 year, each with its
name as common name and subject alternative name. The directory is made 0700, private keys
0600, certificates and the fleet list 0644, whatever the umask. Running it again on the same
directory keeps what is there and issues only the missing names, signed by the same CA; a
directory holding another CA's files is refused.

`qlacs certs export DIR NAMES OUT`: what one host needs and nothing more: the CA's certificate,
every public certificate of the fleet (a receiver checks its peers' signatures with them), the
fleet list, and the private keys of the names that run there; never `ca.key`.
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
    cert_path,
    check_name,
    check_permissions,
    key_path,
    read_fleet,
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
    os.chmod(directory, 0o700)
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
        _write_public(ca_cert_file, ca_cert.public_bytes(serialization.Encoding.PEM))
    known = read_fleet(directory) if (directory / FLEET).exists() else []
    issued, kept = [], []
    for name in names:
        if cert_path(directory, name).exists() and key_path(directory, name).exists():
            kept.append(name)
        else:
            key = _new_key()
            _write_key(key_path(directory, name), key)
            _write_public(cert_path(directory, name),
                          _leaf_certificate(name, key, ca_cert, ca_key).public_bytes(
                              serialization.Encoding.PEM))
            issued.append(name)
    every = known + [n for n in names if n not in known]
    _write_public(directory / FLEET, (json.dumps({"names": every}, indent=2) + "\n").encode())
    return issued, kept


def export(directory: Path, names: list[str], out: Path) -> list[Path]:
    """Write to `out` (made 0700; it must not exist, or be empty) one host's part of
    `directory`: see the module doc. Returns the files written."""
    if not names:
        raise ConfigError("certs export: name at least one process (NAME, or NAME,NAME...)")
    fleet = read_fleet(directory)
    for name in names:
        check_name(name)
        if name not in fleet:
            raise ConfigError(f"{directory}: no certificate for {name!r} in {FLEET} (issue it "
                              f"with: qlacs certs init {directory} --name {name})")
    public = [directory / CA_CERT, directory / FLEET] + [cert_path(directory, n) for n in fleet]
    for path in public + [key_path(directory, n) for n in names]:
        if not path.is_file():
            raise ConfigError(f"{directory}: {path.name} is missing (make it with: qlacs certs "
                              f"init {directory})")
    check_permissions(directory, public, [key_path(directory, n) for n in names])
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"{out}: exists and is not an empty directory (an export is "
                          "written whole, never over another)")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    written = []
    for path in public:
        _write_public(out / path.name, path.read_bytes())
        written.append(out / path.name)
    for name in names:
        _write_private(key_path(out, name), key_path(directory, name).read_bytes())
        written.append(key_path(out, name))
    return written


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    os.chmod(path, 0o644)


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
