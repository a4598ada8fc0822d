"""The secured Zenoh config (``deploy/zenoh/swarm-tls.json5``): mutual TLS plus access control.

A throwaway PKI is made with the ``openssl`` CLI: the swarm CA with drone-1, drone-2, drone-3,
ground-station and an ``intruder`` CN (not in the ACL), and a rogue CA that signs a forged
``drone-1``. Each process gets the template with its placeholders filled in, as a deployment
would. Every exchange is two ``python -m flightapp.peer`` processes on loopback (multicast
scouting off, explicit tls endpoints): drone-2, which listens to drone 1, and a sender that
publishes correctly encoded states as drone 1 on ``swarm/test/drone/1/state``, so only the
transport authentication or the ACL can stop a forger. Each refusal has a control that
differs in that one respect (the certificate, the ACL) and shows the forged states accepted.
The ground station's commands are checked with two sessions of the test process itself.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from comms import keys, payloads
from comms.payloads import Command, CommandCode, NeighbourState, Status
from comms.session import DEPLOY_ZENOH, LOOPBACK_CONFIG, loopback, open_session
from tests.support import free_tcp_port

TEMPLATE = DEPLOY_ZENOH / "swarm-tls.json5"
CERTS = "/etc/flightapp/certs/"
SWARM = "test"
SEND_S = 1.5  # the sender publishes at 100 Hz for this long
MIN_ACCEPTED = 50  # what "delivered" means: half a second's worth, whatever the start order

pytestmark = [
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI"),
    pytest.mark.slow,  # real processes: not in make check
]


# --- a throwaway PKI ------------------------------------------------------------------------


def openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)


@dataclass(frozen=True)
class Identity:
    ca: Path  # the CA certificate this process trusts
    cert: Path
    key: Path


def make_ca(folder: Path) -> Path:
    folder.mkdir()
    openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", str(folder / "ca.key"), "-out", str(folder / "ca.pem"), "-days", "1",
        "-subj", f"/CN={folder.name}", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )  # fmt: skip
    return folder


def make_cert(ca: Path, cn: str) -> tuple[Path, Path]:
    """A certificate and key with common name ``cn`` signed by the CA in folder ``ca``."""
    cert, key, csr, ext = (ca / f"{cn}.{s}" for s in ("pem", "key", "csr", "ext"))
    ext.write_text(
        "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:{cn}\n"
    )
    openssl(
        "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}",
    )  # fmt: skip
    openssl(
        "x509", "-req", "-in", str(csr), "-CA", str(ca / "ca.pem"), "-CAkey", str(ca / "ca.key"),
        "-CAcreateserial", "-days", "1", "-extfile", str(ext), "-out", str(cert),
    )  # fmt: skip
    return cert, key


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Identity]:
    root = tmp_path_factory.mktemp("pki")
    swarm_ca, rogue_ca = make_ca(root / "swarm-ca"), make_ca(root / "rogue-ca")
    ids = {
        cn: Identity(swarm_ca / "ca.pem", *make_cert(swarm_ca, cn))
        for cn in ("drone-1", "drone-2", "drone-3", "ground-station", "intruder")
    }
    # The forger knows the swarm CA's public certificate and an allowed CN, not the CA's key.
    ids["rogue drone-1"] = Identity(swarm_ca / "ca.pem", *make_cert(rogue_ca, "drone-1"))
    return ids


# --- per-process configs from the template ---------------------------------------------------

# Only for the process that dials drone-2: retry every 0.1 s rather than after 1 s, so the
# start order of the two processes does not matter.
FAST_RETRY = "{period_init_ms: 100, period_max_ms: 100, period_increase_factor: 1}"


def write_config(path: Path, text: str, **changes: str) -> Path:
    """``text`` with ``changes`` ({"a__b": json5}: key path a/b) applied, as a config file."""
    config = zenoh.Config.from_json5(text)
    for key, value in changes.items():
        config.insert_json5(key.replace("__", "/"), value)
    path.write_text(str(config), encoding="utf-8")  # str(Config) is the whole config as JSON
    return path


def swarm_config(path: Path, who: Identity, **changes: str) -> Path:
    """The template with its placeholders replaced, as deploy/zenoh/README.md says to."""
    text = TEMPLATE.read_text(encoding="utf-8").replace("SWARM_NAME", SWARM)
    for placeholder, real in (("ca.pem", who.ca), ("node.pem", who.cert), ("node.key", who.key)):
        text = text.replace(CERTS + placeholder, str(real))
    assert f'"{CERTS}' not in text  # every path placeholder filled in
    return write_config(path, text, **changes)


# What an attacker, who writes its own config, runs: no ACL of its own to get in its way.
NO_ACL = {"access_control__enabled": "false"}
NO_CLIENT_CERT = {
    "transport__link__tls__connect_certificate": "null",
    "transport__link__tls__connect_private_key": "null",
}


# --- two flightapp.peer processes -----------------------------------------------------------------


@dataclass(frozen=True)
class Exchange:
    drone2: dict[str, Any]  # drone-2's report: what it accepted from "drone 1"
    sender: dict[str, Any]  # the report of the process publishing as drone 1

    def accepted(self) -> int:
        return int(self.drone2["accepted"])


@contextmanager
def peer_process(tmp: Path, name: str, args: list[str]) -> Iterator[subprocess.Popen[bytes]]:
    cmd = [sys.executable, "-m", "flightapp.peer", "--swarm", SWARM, *args]
    cmd += ["--report", str(tmp / f"{name}.json")]
    with (tmp / f"{name}.log").open("wb") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log)
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)


def exchange(
    tmp: Path, drone2_config: Path, sender_config: Path, protocol: str = "tls"
) -> Exchange:
    """drone-2 listening (to drone 1), and a sender that dials it and publishes as drone 1 for
    ``SEND_S`` while listening to drone 2; both started at once, the reports of both."""
    p2, p1 = free_tcp_port(), free_tcp_port()
    common = ["--members", "1,2", "--protocol", protocol]
    drone2_args = [*common, "--id", "2", "--listens", "1", "--listen-port", str(p2)]
    drone2_args += ["--duration", "0", "--zenoh-config", str(drone2_config)]
    sender_args = [*common, "--id", "1", "--listens", "2", "--listen-port", str(p1)]
    sender_args += ["--connect", str(p2), "--duration", str(SEND_S)]
    sender_args += ["--zenoh-config", str(sender_config)]
    with ExitStack() as stack:
        drone2 = stack.enter_context(peer_process(tmp, "drone2", drone2_args))
        sender = stack.enter_context(peer_process(tmp, "sender", sender_args))
        assert sender.wait(timeout=SEND_S + 15) == 0, (tmp / "sender.log").read_text()
        drone2.send_signal(signal.SIGTERM)  # flightapp.peer stops cleanly and writes its report
        assert drone2.wait(timeout=10) == 0, (tmp / "drone2.log").read_text()
    return Exchange(
        json.loads((tmp / "drone2.json").read_text()),
        json.loads((tmp / "sender.json").read_text()),
    )


def secured(tmp: Path, pki: dict[str, Identity], name: str, **changes: str) -> Path:
    return swarm_config(tmp / f"{name.replace(' ', '-')}.json5", pki[name], **changes)


def sender(tmp: Path, pki: dict[str, Identity], name: str, **changes: str) -> Path:
    return secured(tmp, pki, name, connect__retry=FAST_RETRY, **changes)


# --- the template ----------------------------------------------------------------------------


def test_template_loads_and_has_tls_and_a_deny_by_default_acl() -> None:
    config = zenoh.Config.from_file(str(TEMPLATE))
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True
    assert {tls[k] for k in ("listen_certificate", "connect_certificate")} == {CERTS + "node.pem"}
    assert tls["root_ca_certificate"] == CERTS + "ca.pem"
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    acl = json.loads(config.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


# --- delivery and the controls ---------------------------------------------------------------


def test_drone_states_flow_over_mutual_tls_with_the_acl_on(
    tmp_path: Path, pki: dict[str, Identity]
) -> None:
    got = exchange(tmp_path, secured(tmp_path, pki, "drone-2"), sender(tmp_path, pki, "drone-1"))
    assert got.accepted() >= MIN_ACCEPTED, got
    assert got.sender["accepted"] >= MIN_ACCEPTED, got  # and drone-2's states the other way
    assert got.drone2["rejections"] == {} and got.sender["rejections"] == {}, got
    assert got.drone2["peers"] == 1 and got.sender["peers"] == 1, got
    assert got.drone2["departures"] == 1, got  # drone-1's liveliness token came, then went


def test_control_a_forged_state_is_accepted_on_the_unsecured_config(tmp_path: Path) -> None:
    """Without TLS and ACL, any process publishing as drone 1 is believed: what the secured
    config must stop, and proof that the refusals below are not a broken exchange."""
    text = LOOPBACK_CONFIG.read_text(encoding="utf-8")
    forger = write_config(tmp_path / "forger.json5", text, connect__retry=FAST_RETRY)
    got = exchange(tmp_path, LOOPBACK_CONFIG, forger, protocol="tcp")
    assert got.accepted() >= MIN_ACCEPTED, got


# --- refusals --------------------------------------------------------------------------------


@pytest.mark.parametrize("client_cert", [True, False], ids=["cert-from-another-ca", "no-cert"])
def test_an_intruder_without_a_valid_certificate_cannot_link(
    tmp_path: Path, pki: dict[str, Identity], client_cert: bool
) -> None:
    """A drone-1 certificate signed by another CA, or none at all: drone-2 refuses the TLS
    handshake, so nothing the intruder publishes reaches it. The control is the delivery
    test: the same CN signed by the swarm CA is accepted."""
    changes = NO_ACL if client_cert else NO_ACL | NO_CLIENT_CERT
    forger = sender(tmp_path, pki, "rogue drone-1", **changes)
    got = exchange(tmp_path, secured(tmp_path, pki, "drone-2"), forger)
    assert got.sender["published"] >= 100, got  # it did try
    assert got.sender["peers"] == 0 and got.drone2["peers"] == 0, got
    assert got.accepted() == 0 and got.drone2["rejections"] == {}, got
    assert got.sender["accepted"] == 0, got


@pytest.mark.parametrize("intruder", ["intruder", "drone-3"])
def test_a_swarm_ca_certificate_may_not_publish_another_drones_state(
    tmp_path: Path, pki: dict[str, Identity], intruder: str
) -> None:
    """Signed by the swarm CA, so the link comes up, but the ACL of drone-2 lets no CN except
    drone-1 put on drone 1's keys: not a CN outside the swarm, not another drone."""
    forger = sender(tmp_path, pki, intruder, **NO_ACL)
    got = exchange(tmp_path, secured(tmp_path, pki, "drone-2"), forger)
    assert got.sender["peers"] == 1 and got.drone2["peers"] == 1, got  # authenticated
    assert got.sender["published"] >= 100, got
    assert got.accepted() == 0 and got.drone2["rejections"] == {}, got
    assert got.drone2["departures"] == 0, got  # its liveliness token was denied too
    if intruder == "intruder":  # a CN outside the swarm may not even subscribe
        assert got.sender["accepted"] == 0, got


def test_control_the_acl_is_what_stops_the_swarm_ca_intruder(
    tmp_path: Path, pki: dict[str, Identity]
) -> None:
    """The same intruder with drone-2's ACL switched off gets its forged states accepted."""
    forger = sender(tmp_path, pki, "intruder", **NO_ACL)
    got = exchange(tmp_path, secured(tmp_path, pki, "drone-2", **NO_ACL), forger)
    assert got.accepted() >= MIN_ACCEPTED, got


# --- the operator -----------------------------------------------------------------------------


def test_the_ground_station_may_command_but_not_publish_states(
    tmp_path: Path, pki: dict[str, Identity]
) -> None:
    """Two sessions of this process over a real mutual-TLS link: drone-2 receives the ground
    station's commands (to all, and to drone 2) and never its forged drone-1 state."""
    p2, pg = free_tcp_port(), free_tcp_port()
    t = time.time()
    z = np.zeros(3)
    puts = {
        keys.broadcast_command_key(SWARM): payloads.encode(Command(CommandCode.HOLD, 0), 0, 0, t),
        keys.command_key(SWARM, 2): payloads.encode(Command(CommandCode.LAND, 2), 0, 0, t),
        keys.state_key(SWARM, 1): payloads.encode(
            NeighbourState(z, z, z, z, Status.FLYING, t), 1, 0, t
        ),
    }
    got: list[tuple[str, bytes]] = []
    with ExitStack() as stack:
        drone2 = open_session(loopback(p2, protocol="tls"), secured(tmp_path, pki, "drone-2"))
        stack.callback(drone2.close)
        sub = drone2.declare_subscriber(
            f"swarm/{SWARM}/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
        )
        stack.callback(sub.undeclare)
        config = sender(tmp_path, pki, "ground-station")
        ground = open_session(loopback(pg, [p2], "tls"), config)
        stack.callback(ground.close)
        deadline = time.monotonic() + 5.0
        while len({k for k, _ in got}) < 2 and time.monotonic() < deadline:
            for key, data in puts.items():
                ground.put(key, data)
            time.sleep(0.05)
        time.sleep(0.2)  # room for a late forged state to arrive
    received = {k for k, _ in got}
    assert received == {keys.broadcast_command_key(SWARM), keys.command_key(SWARM, 2)}, received
    bodies = {payloads.decode(data)[1] for _, data in got}
    assert bodies == {Command(CommandCode.HOLD, 0), Command(CommandCode.LAND, 2)}
