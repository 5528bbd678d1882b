"""The `--secure` signing backend of `qlacs_kernel.auth`: each process signs its envelopes with
its own certificate's key (ECDSA P-256 over SHA-256, what `qlacs certs init` makes) and checks
its peers' with their certificates.

Certificates are public: every process loads ``<name>.pem`` for each name in ``fleet.json``
from the security directory, and only its own private key. Each certificate is checked against
the CA at load (signed by it, common name the file's name); one that is missing or fails is
not in the keyring, so what claims to come from that name is refused as from an unknown sender.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.security import CA_CERT, Identity, cert_path, key_path, read_fleet

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EcdsaSigner:
    identity: str
    key: Any  # an EllipticCurvePrivateKey

    def sign(self, data: bytes) -> bytes:
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        return self.key.sign(data, ec.ECDSA(hashes.SHA256()))


class CertKeyring:
    """The public keys of the fleet's certificates that the CA signed."""

    def __init__(self, keys: dict[str, Any]) -> None:
        self._keys = keys

    def knows(self, identity: str) -> bool:
        return identity in self._keys

    def verify(self, identity: str, data: bytes, signature: bytes) -> bool:
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec
        try:
            self._keys[identity].verify(signature, data, ec.ECDSA(hashes.SHA256()))
        except (InvalidSignature, ValueError):
            return False
        return True


def load_keyring(identity: Identity) -> CertKeyring:
    """Every fleet certificate of `identity`'s directory that the CA signed for its name."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    directory = identity.directory
    try:
        ca = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--secure {directory}: cannot read {CA_CERT} ({exc})") from None
    keys: dict[str, Any] = {}
    for name in read_fleet(directory):
        path = cert_path(directory, name)
        try:
            cert = x509.load_pem_x509_certificate(path.read_bytes())
            cert.verify_directly_issued_by(ca)
            cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        except FileNotFoundError:
            continue  # a name without a certificate here: refused if it ever signs
        except (OSError, ValueError, TypeError, Exception) as exc:
            log.warning("certificate %s not trusted: %s", path, exc)
            continue
        public = cert.public_key()
        if not cn or cn[0].value != name or not isinstance(public, ec.EllipticCurvePublicKey):
            log.warning("certificate %s is not %r's ECDSA certificate: not trusted", path, name)
            continue
        keys[name] = public
    return CertKeyring(keys)


def load_signer(identity: Identity) -> EcdsaSigner:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    path = key_path(identity.directory, identity.name)
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), None)
    except (OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"--secure {identity.directory}: cannot read {path.name} "
                          f"({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ConfigError(f"--secure {identity.directory}: {path.name} is not an ECDSA key")
    return EcdsaSigner(identity.name, key)


def process_auth(mission: str, identity: Identity | None, incarnation: int) -> Auth:
    """A process's `Auth`: signing with its certificate's key and checking its peers' in a
    secure mission; in a plain one (no identity, no keys) nothing is signed."""
    if identity is None:
        return Auth(mission, incarnation=incarnation)
    keyring = load_keyring(identity)
    signer = load_signer(identity)
    if not keyring.knows(identity.name):
        raise ConfigError(f"--secure {identity.directory}: {identity.name}.pem is not a "
                          f"certificate of this CA for {identity.name!r}")
    return Auth(mission, signer, keyring, incarnation=incarnation)


def boot_nonce() -> int:
    """This process's incarnation: microseconds since the epoch at start, so that a process
    started again later has a larger one (and the older one's messages are refused)."""
    import time
    return time.time_ns() // 1000
