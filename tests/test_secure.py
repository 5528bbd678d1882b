"""The secure profile (`--secure DIR`): mutual TLS and access control, with
the certificates `qlacs certs init` makes. The mission runs as real processes over Zenoh; the
intruders are sessions opened here, each the way an intruder would try."""

from __future__ import annotations

import json
import os
import stat
import time

import pytest
import zenoh
from conftest import stop_group, wait_for

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.bus import BusSettings, close_session, open_session
from qlacs_kernel.io.security import FLEET, Identity, acl, read_fleet
from qlacs_kernel.io.signing import process_auth
from qlacs_kernel.keys import Keys

pytestmark = pytest.mark.processes

FORGED_CH4 = 99.5  # no real reading is anywhere near: a forged result would show


def _certs(qlacs, directory, *args: str) -> None:
    out = qlacs.call("certs", "init", str(directory), *args)
    assert out.returncode == 0, out.stderr


def _links(session: zenoh.Session) -> int:
    return len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))


def _plain(endpoint: str) -> zenoh.Session:
    """A session with no certificate at all (or plain TCP, given a tcp/ endpoint)."""
    conf = zenoh.Config()
    for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False),
                       ("connect/endpoints", [endpoint]), ("listen/endpoints", [])):
        conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


def test_a_secure_mission_admits_only_its_own_processes(qlacs, tmp_path):
    ca, other = tmp_path / "ca", tmp_path / "other-ca"
    _certs(qlacs, ca, "--robots", "2")
    _certs(qlacs, other, "--robots", "2")
    proc, mission, endpoint, log = qlacs.spawn_run(
        "--secure", str(ca), "--robots", "2", "--time-scale", "0.8", scheme="tls")
    keys = Keys(mission)
    opened: list[zenoh.Session] = []

    def secure(directory, name: str) -> zenoh.Session:
        s = open_session(BusSettings(connect=(endpoint,), listen=("tls/127.0.0.1:0",),
                                     identity=Identity(directory, name)))
        opened.append(s)
        return s

    try:
        wait_for(lambda: "plan epoch 1" in log.read_text(), 60, "the plan")
        # Someone of ours (the operator's certificate) gets in: the check below can tell.
        operator = secure(ca, "operator")
        wait_for(lambda: _links(operator) > 0, 10, "the operator's links")
        # A certificate from another CA, none at all, plain TCP: no link, whatever the wait.
        outsiders = {"another CA": secure(other, "R1"), "no certificate": _plain(endpoint),
                     "plain TCP": _plain(endpoint.replace("tls/", "tcp/"))}
        opened += [outsiders["no certificate"], outsiders["plain TCP"]]
        time.sleep(2.5)  # an absence, so a wait: several connection attempts of each
        assert {name: _links(s) for name, s in outsiders.items()} == dict.fromkeys(
            outsiders, 0)
        # A robot (R2's certificate) that claims R1's rooms, and publishes a plan.
        rogue = secure(ca, "R2")
        # Linked to the rendezvous, the coordinator, the sensors and both robots: their
        # subscriptions come with the links (a put goes out only to subscribers).
        wait_for(lambda: _links(rogue) >= 5, 10, lambda: f"the rogue's links ({_links(rogue)})")
        enc = p.Encoder("R1")
        for room in ("E", "G"):
            rogue.put(keys.robot_event("R1"), enc.encode(p.RoomInspected(
                robot="R1", room=room, epoch=1, step=1, cost=0.0, verdict="unsafe",
                reasons=["forged"], readings={"ch4": FORGED_CH4}, q=0.0)))
        rogue.put(keys.plan, p.Encoder("coordinator").encode(p.Abort(reason="forged")))
        # On R2's own key, which the access rules let it use, a result R2's key did not sign
        # (another CA's R2 key did): the signature check refuses it, counted as R2's.
        thief = process_auth(mission, Identity(other, "R2"), 1).encoder("R2")
        rogue.put(keys.robot_event("R2"), thief.encode(p.RoomInspected(
            robot="R2", room="A", epoch=1, step=1, cost=0.0, verdict="unsafe",
            reasons=["forged"], readings={"ch4": FORGED_CH4}, q=0.0),
            key=keys.robot_event("R2")))
        assert proc.wait(timeout=90) == 0, log.read_text()
    finally:
        for s in opened:
            close_session(s)
        stop_group(proc)
    r = json.loads((tmp_path / mission / "report.json").read_text())
    assert r["complete"] and r["duplicates"] == [] and r["missed"] == []
    assert all(len(room["inspected_by"]) == 1 for room in r["rooms"].values())
    assert r["rooms"]["E"]["inspected_by"] == ["R1"] and r["rooms"]["G"]["inspected_by"] == [
        "R1"]
    assert all(room["verdict"] == "safe" for room in r["rooms"].values()), r["rooms"]
    # No forged reading anywhere (a substring test of the JSON once matched a unix time, the
    # "at" of an inspection, ending in 99.5...).
    assert not [room for room, v in r["rooms"].items() for i in [v, *v["inspections"]]
                if FORGED_CH4 in (i["readings"] or {}).values()]
    bad = r["rejected_messages"]
    # Each forgery was refused by every process it reached (those subscribed to its key),
    # and counted: the coordinator the two results, the rendezvous (whose progress display
    # follows results and plans) the results and the plan.
    # At least once each: a forgery that reaches a process over two links (Zenoh 1.10 may keep
    # a second link of a pair for a while) is refused, and counted, on each.
    assert bad["by_process"]["coordinator"]["access-denied put"] >= 2, bad
    assert bad["by_process"]["rendezvous"]["access-denied put"] >= 3, bad
    assert bad["by_process"]["coordinator"]["refused R2: bad-signature"] >= 1, bad
    assert bad["by_kind"]["access-denied put"] + sum(
        n for k, n in bad["by_kind"].items() if k.startswith("refused R2: ")) == bad["total"]
    text = " ".join(log.read_text().split())  # the summary wraps at the terminal's width
    assert "Access control refused" in text and "Secure: every link mutual TLS" in text
    assert "message(s) claiming to be R2: bad signature" in text
    assert (f"access control and signature checks refused {bad['total']} message(s)."
            in text)


def test_certs_init_makes_a_ca_and_certificates_and_adds_without_replacing(qlacs, tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    d = tmp_path / "certs"
    _certs(qlacs, d, "--robots", "2")
    first = (d / "R1.pem").read_bytes()
    _certs(qlacs, d, "--robots", "3", "--name", "scout-7")
    assert (d / "R1.pem").read_bytes() == first  # kept, not issued again
    assert read_fleet(d) == ["rendezvous", "relay", "coordinator", "sensors", "operator", "R1",
                             "R2", "R3", "scout-7"]
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    for name in read_fleet(d):
        cert = x509.load_pem_x509_certificate((d / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                               ec.ECDSA(cert.signature_hash_algorithm))  # signed by this CA
        assert stat.S_IMODE((d / f"{name}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((d / "ca.key").stat().st_mode) == 0o600
    assert not (d / "users.txt").exists()  # no passwords: see docs/security.md
    # Another CA's key beside this certificate: refused, nothing written.
    (d / "ca.key").write_bytes(b"garbage")
    out = qlacs.call("certs", "init", str(d), "--name", "R9")
    assert out.returncode == 2 and "cannot read its CA" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and not (d / "R9.pem").exists()


def _modes(directory):
    return {p.name: stat.S_IMODE(p.stat().st_mode) for p in [directory, *directory.iterdir()]}


def test_certs_are_private_whatever_the_umask_and_an_export_holds_only_its_keys(qlacs,
                                                                                 tmp_path):
    d, host = tmp_path / "certs", tmp_path / "host-a"
    old = os.umask(0)
    try:
        _certs(qlacs, d, "--robots", "2")
        out = qlacs.call("certs", "export", str(d), "R1,R2", str(host))
    finally:
        os.umask(old)
    assert out.returncode == 0 and "private key(s) R1.key, R2.key" in out.stdout, out.stderr
    names = read_fleet(d)
    assert _modes(d) == {"certs": 0o700, "ca.key": 0o600, "ca.pem": 0o644, "fleet.json": 0o644,
                         **{f"{n}.pem": 0o644 for n in names},
                         **{f"{n}.key": 0o600 for n in names}}
    # The host gets the CA certificate, every public certificate (to check its peers' signatures)
    # and its own processes' keys: never ca.key, never another process's key.
    assert _modes(host) == {"host-a": 0o700, "ca.pem": 0o644, "fleet.json": 0o644,
                            **{f"{n}.pem": 0o644 for n in names}, "R1.key": 0o600,
                            "R2.key": 0o600}
    Identity(host, "R2").settings()  # enough to run R2
    with pytest.raises(ConfigError, match="private key coordinator.key for 'coordinator' is "
                       "missing"):
        Identity(host, "coordinator").settings()
    again = qlacs.call("certs", "export", str(d), "R1", str(host))
    assert again.returncode == 2 and "not an empty directory" in again.stderr
    nobody = qlacs.call("certs", "export", str(d), "R7", str(tmp_path / "x"))
    assert nobody.returncode == 2 and "no certificate for 'R7'" in nobody.stderr


@pytest.mark.parametrize(("path", "mode", "says"), [
    ("", 0o777, "directory .* is writable by others"),
    ("rendezvous.key", 0o640, "private key .*rendezvous.key is open to others"),
    ("rendezvous.key", 0o604, "private key .*rendezvous.key is open to others"),
    ("ca.pem", 0o666, "file .*ca.pem is writable by others"),
])
def test_a_process_refuses_a_security_directory_others_may_change_or_read(qlacs, tmp_path,
                                                                          path, mode, says):
    d = tmp_path / "certs"
    _certs(qlacs, d, "--robots", "1")
    os.chmod(d / path, mode)
    with pytest.raises(ConfigError, match=says):
        Identity(d, "rendezvous").settings()
    out = qlacs.call("run", "--secure", str(d), "--robots", "1")  # checked before it starts
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "by others" in out.stderr or "to others" in out.stderr, out.stderr


def test_the_access_rules_bind_each_robot_to_its_own_keys():
    rules = acl(["rendezvous", "coordinator", "sensors", "operator", "R1", "R2"])
    by_id = {r["id"]: r for r in rules["rules"]}
    policy = {pol["subjects"][0]: pol["rules"] for pol in rules["policies"]}
    assert rules["default_permission"] == "deny"
    keys = {k for rid in policy["R2"] for k in by_id[rid]["key_exprs"]
            if "put" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]}
    assert keys == {"qlacs/*/robot/R2/*", "qlacs/*/clock/wait/R2"}
    plan_writers = [who for who, ids in policy.items() for rid in ids
                    if "put" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]
                    and any(k in ("qlacs/*/plan", "qlacs/**") for k in by_id[rid]["key_exprs"])]
    # The routed topology's rendezvous forwards everyone's messages; a mesh's publishes only
    # its own (faults, the clock), never a plan or an abort.
    assert sorted(plan_writers) == ["coordinator", "relay"]
    assert {k for rid in policy["rendezvous"] for k in by_id[rid]["key_exprs"]
            if "put" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]} == {
        "qlacs/*/fault/**", "qlacs/*/clock/tick"}


def test_secure_settings_name_what_is_missing_or_wrong(qlacs, tmp_path):
    d = tmp_path / "certs"
    _certs(qlacs, d, "--robots", "1")
    with pytest.raises(ConfigError, match="certificate R5.pem for 'R5' is missing"):
        Identity(d, "R5").settings()
    with pytest.raises(ConfigError, match="tls/ endpoints only"):
        BusSettings(connect=("tcp/127.0.0.1:7447",), listen=("tls/127.0.0.1:0",),
                    identity=Identity(d, "R1")).zenoh_config()
    (d / FLEET).write_text("{not json")
    with pytest.raises(ConfigError, match="not a fleet list"):
        Identity(d, "R1").settings()
    out = qlacs.call("run", "--secure", str(tmp_path / "nowhere"))
    assert out.returncode == 2 and "qlacs certs init" in out.stderr and "Traceback" not in (
        out.stderr)
    _certs(qlacs, tmp_path / "two", "--robots", "2")
    out = qlacs.call("run", "--secure", str(tmp_path / "two"), "--robots", "3")
    assert out.returncode == 2 and "no certificate for robot(s) R3" in out.stderr, out.stderr
