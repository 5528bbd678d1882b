"""End-to-end authentication of envelopes: who may sign as whom, the signed bytes, replay
windows, and the `Auth` object a core is given at construction (pure: keys and nonces come
from outside; computing or checking a signature is computation, not I/O).

What is signed: the key the message is for (``qlacs/<mission>/...``, so the mission is in it;
a plan is signed for the mission's ``plan`` key wherever it is served from), a zero byte, and
the envelope's msgpack bytes (sender, incarnation, sequence number, time, body). The signature
follows those bytes on the wire (`qlacs_kernel.codec`). Two backends sign: ECDSA P-256 with a
process's certificate key (`qlacs_kernel.io.signing`, ``--secure``) and, in the simulator, a
keyed BLAKE2b hash per identity (`KeyedHash`). A plain mission signs nothing (it has no keys):
its messages carry no signature and `Auth` checks only freshness.

Freshness: each sender stamps an incarnation (a boot nonce the shell gives: larger for a later
start) and a sequence number. A receiver keeps, per sender and incarnation, a sliding window
of sequence numbers (as IPsec's anti-replay): a number already seen is a duplicate (the network
may deliver one twice: dropped, counted as a duplicate, not an attack); one older than the
window is refused as replayed. It remembers the `INCARNATIONS_KEPT` incarnations it heard most
recently; one not newer than an incarnation it forgot is refused (`old-incarnation`). So a
restarted process is heard at once, a late message of its previous life is still taken, and
one message from a stolen key under a new incarnation does not silence the key's owner (as
"newest incarnation wins" did). Query replies are
answers served again and again by design: their signature is checked, their freshness not.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from qlacs_kernel import codec
from qlacs_kernel.defaults import INCARNATIONS_KEPT, REPLAY_WINDOW
from qlacs_kernel.errors import ProtocolError

#: The envelope senders that are not a certificate name, and the identity that signs for them.
_SIGNS_FOR = {"injector": "rendezvous", "clock": "rendezvous", "qlacs-fault": "operator"}
#: Reasons a message is refused as unauthentic (the kinds counted, with the claimed sender).
REASONS = ("unsigned", "unknown-sender", "bad-signature", "replayed", "old-incarnation")
_PREFIX = "refused "


def identity_of(sender: str) -> str:
    """The certificate name that signs for envelope sender `sender`."""
    if sender.startswith("sensors-"):
        return "sensors"
    return _SIGNS_FOR.get(sender, sender)


def refusal_kind(reason: str, sender: str) -> str:
    """How a refusal is counted in `rejected_messages`: the reason and who the message
    claimed to be from (``refused R2: bad-signature``)."""
    return f"{_PREFIX}{sender}: {reason}"


def parse_refusal(kind: str) -> tuple[str, str] | None:
    """(claimed sender, reason) of a kind `refusal_kind` made, else None."""
    if not kind.startswith(_PREFIX) or ": " not in kind:
        return None
    sender, _, reason = kind[len(_PREFIX):].partition(": ")
    return (sender, reason) if reason in REASONS else None


def refusal_lines(by_kind: dict[str, int]) -> list[str]:
    """What every view says of the authentication refusals among a report's (or snapshot's)
    rejected messages: one line per claimed sender, with its count per reason."""
    by: dict[str, dict[str, int]] = {}
    for kind, n in by_kind.items():
        found = parse_refusal(kind)
        if found is not None:
            reasons = by.setdefault(found[0], {})
            reasons[found[1]] = reasons.get(found[1], 0) + n
    return [f"refused {sum(r.values())} message(s) claiming to be {sender}: "
            + ", ".join(f"{why.replace('-', ' ')}" + (f" ({n})" if len(r) > 1 else "")
                        for why, n in sorted(r.items()))
            for sender, r in sorted(by.items())]


class AuthError(ProtocolError):
    """A message refused as unauthentic; `kind` names the reason and the claimed sender."""

    def __init__(self, reason: str, sender: str, detail: str) -> None:
        super().__init__(refusal_kind(reason, sender), detail)
        self.reason, self.sender = reason, sender


def signed_bytes(mission: str, key: str, tag: str, envelope: bytes) -> bytes:
    """What a signature covers (see the module doc)."""
    if tag == "plan":
        key = f"qlacs/{mission}/plan"
    return key.encode() + b"\0" + envelope


class Signer(Protocol):
    """Signs as one identity (only its own key is in it)."""

    identity: str

    def sign(self, data: bytes) -> bytes: ...


class Keyring(Protocol):
    """Checks signatures of the identities it knows."""

    def knows(self, identity: str) -> bool: ...

    def verify(self, identity: str, data: bytes, signature: bytes) -> bool: ...


@dataclass(frozen=True, slots=True)
class KeyedHash:
    """The simulator's signer: a keyed BLAKE2b hash under one identity's secret."""

    identity: str
    secret: bytes

    def sign(self, data: bytes) -> bytes:
        import hashlib  # see `HashKeyring.secret`

        return hashlib.blake2b(data, key=self.secret, digest_size=16).digest()


_CHECKED_LIMIT = 50_000  # answers a `HashKeyring` remembers at most


class HashKeyring:
    """The simulator's keyring: holds every identity's secret (the simulated world does), and
    only answers whether a signature is right; a node gets its own `KeyedHash` only.

    In a simulated world every receiver of a put checks the same signed bytes: each distinct
    (identity, bytes, signature) is hashed once and its answer remembered (the answer is a
    pure function of them and of the secret, so remembering it changes nothing but the cost).
    The real shells check with their certificates (`qlacs_kernel.io.signing`), every time."""

    def __init__(self, seed: int | str) -> None:
        self._seed = str(seed)
        self._secrets: dict[str, bytes] = {}
        self._checked: dict[tuple[str, bytes, bytes], bool] = {}

    def secret(self, identity: str) -> bytes:
        s = self._secrets.get(identity)
        if s is None:
            # Imported here, not at the top: hashlib loads OpenSSL's libcrypto, 3.6 MB of every
            # process that imports this module (issue 16); only the simulator signs this way.
            import hashlib

            s = hashlib.blake2b(f"qlacs sim key {self._seed} {identity}".encode(),
                                digest_size=32).digest()
            self._secrets[identity] = s
        return s

    def signer(self, identity: str) -> KeyedHash:
        return KeyedHash(identity, self.secret(identity))

    def knows(self, identity: str) -> bool:
        return True

    def verify(self, identity: str, data: bytes, signature: bytes) -> bool:
        seen = (identity, data, signature)
        ok = self._checked.get(seen)
        if ok is None:
            if len(self._checked) >= _CHECKED_LIMIT:  # a put's receivers check it together
                self._checked.clear()
            ok = self._checked[seen] = self.signer(identity).sign(data) == signature
        return ok


@dataclass(slots=True)
class _Window:
    top: int  # the greatest sequence number heard
    seen: int  # bit i: top - i was heard


@dataclass(slots=True)
class _Incarnations:
    """A sender's incarnations a receiver remembers, least recently heard first, and the
    newest it forgot: one not newer than that may be a replay it can no longer tell."""

    windows: dict[int, _Window] = field(default_factory=dict)
    floor: int = -1


@dataclass
class Auth:
    """One process's signer and checks. `signer` and `keyring` None: a plain mission (nothing
    signed, nothing checked but freshness). `incarnation`: the boot nonce, from the shell."""

    mission: str
    signer: Signer | None = None
    keyring: Keyring | None = None
    incarnation: int = 0
    window: int = REPLAY_WINDOW
    duplicates: int = 0  # messages the network delivered twice, dropped
    _windows: dict[str, _Incarnations] = field(default_factory=dict)

    def fork(self) -> Auth:
        """The same keys, with replay windows of its own (for another receiver in this
        process: each remembers what it heard)."""
        return Auth(self.mission, self.signer, self.keyring, self.incarnation, self.window)

    def encoder(self, sender: str) -> codec.Encoder:
        return codec.Encoder(sender, incarnation=self.incarnation, sign=self._sign)

    def _sign(self, key: str, tag: str, envelope: bytes) -> bytes:
        if self.signer is None:
            return b""
        return self.signer.sign(signed_bytes(self.mission, key, tag, envelope))

    def open(self, key: str, payload: bytes, *, expect=None, sender: str | None = None,
             fresh: bool = True) -> codec.Envelope | None:
        """Decode, check the signature for `key` and (`fresh`: a put, not a reply) the
        sequence number. None for a duplicate (drop it); raises ProtocolError otherwise."""
        env = codec.decode(payload, expect=expect, sender=sender)
        self.check(key, env)
        if fresh and not self._fresh(env):
            return None
        return env

    def check(self, key: str, env: codec.Envelope) -> None:
        """Raise AuthError unless `env` is signed by who it says it is from, for `key`."""
        if self.keyring is None:
            return
        who = identity_of(env.sender)
        if not env.signature:
            raise AuthError("unsigned", env.sender, f"no signature on {key}")
        if not self.keyring.knows(who):
            raise AuthError("unknown-sender", env.sender, f"no certificate for {who!r}")
        if not self.keyring.verify(who, signed_bytes(self.mission, key, env.msg.TAG,
                                                     env.signed), env.signature):
            raise AuthError("bad-signature", env.sender,
                            f"{env.msg.TAG} on {key} not signed by {who}'s key")

    def _fresh(self, env: codec.Envelope) -> bool:
        seq, inc = env.seq, env.incarnation
        kept = self._windows.get(env.sender)
        if kept is None:
            kept = self._windows[env.sender] = _Incarnations()
        w = kept.windows.pop(inc, None)
        if w is None:
            if inc <= kept.floor:
                raise AuthError("old-incarnation", env.sender, f"incarnation {inc}, not newer "
                                f"than {kept.floor}, which was forgotten")
            w = _Window(seq, 0)
            if len(kept.windows) >= INCARNATIONS_KEPT:
                gone = next(iter(kept.windows))  # the least recently heard
                kept.floor = max(kept.floor, gone)
                del kept.windows[gone]
        kept.windows[inc] = w  # the most recently heard
        if seq > w.top:
            w.seen = ((w.seen << (seq - w.top)) | 1) & ((1 << self.window) - 1)
            w.top = seq
            return True
        back = w.top - seq
        if back >= self.window:
            raise AuthError("replayed", env.sender, f"sequence number {seq}, {back} behind "
                            f"the newest heard")
        if w.seen >> back & 1:
            self.duplicates += 1
            return False
        w.seen |= 1 << back
        return True
