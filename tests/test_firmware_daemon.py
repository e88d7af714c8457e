"""The real robotd process with the fake servo driver, over localhost TCP and a pty serial line."""

import base64
import hashlib
import json
import hmac
import os
import re
import select
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path

import numpy as np
import pytest
import serial

from robotctl.firmware.controller import Controller
from robotctl.firmware.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.sim.body import load_body
from robotctl.sim.topology import topology

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "robotd-spider9.toml"
TOKEN = "a-shared-secret-of-the-lab-1234"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A host-side link through pyserial's one open call: socket://host:port or a device path."""

    def __init__(self, url: str):
        self.line = serial.serial_for_url(url, timeout=5)
        self.decoder = Decoder()
        self.next_id = 0

    def authenticate(self, token: str) -> dict:
        nonce = bytes.fromhex(self.call("challenge")["nonce"])
        return self.call("auth", hmac=hmac.new(token.encode(), nonce, hashlib.sha256).hexdigest())

    def call(self, cmd: str, **args) -> dict:
        self.next_id += 1
        self.line.write(encode(REQUEST, {"id": self.next_id, "cmd": cmd, **args}))
        return self.reply(self.next_id)

    def reply(self, wanted=None) -> dict:
        """The next reply (with id `wanted`, if given: earlier replies still in flight are skipped)."""
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            for item in self.decoder.feed(self.line.read(self.line.in_waiting or 1)):
                assert isinstance(item, Frame) and item.kind == REPLY
                if wanted is None or item.message.get("id") == wanted:
                    return item.message
        raise TimeoutError("no reply")


@pytest.fixture
def daemon(tmp_path):
    port = free_port()
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    text = EXAMPLE.read_text()
    text = text.replace('type = "pca9685"', f'type = "fake"\nrecord = "{tmp_path / "pulses.json"}"')
    text = text.replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    text = text.replace('tcp_port = 7531', f"tcp_port = {port}").replace('tcp_interface = "0.0.0.0"', 'tcp_interface = "127.0.0.1"')
    text = text.replace('serial = "/dev/ttyGS0"', f'serial = "{os.ttyname(slave)}"')
    token = tmp_path / "robotd.token"
    token.write_text(TOKEN)
    text = text.replace('token_file = "/etc/robotd.token"', f'token_file = "{token}"')
    config = tmp_path / "robotd.toml"
    config.write_text(text)
    process = subprocess.Popen([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "robotd ready" in process.stdout.readline()
    yield {"process": process, "port": port, "master": master, "record": tmp_path / "pulses.json"}
    if process.poll() is None:
        process.terminate()
        process.wait(timeout=10)
    os.close(master)
    os.close(slave)


def controller_bytes(direction=-20.0) -> bytes:
    topo = topology(load_body("spider9"))
    weights = np.random.default_rng(1).uniform(-1.5, 1.5, topo.n_weights)
    return Controller(topo, weights, direction, np.radians(60)).dumps().encode()


def test_tcp_needs_the_token(daemon):
    host = Client(f"socket://127.0.0.1:{daemon['port']}")
    assert "authentication required" in host.call("hello")["error"]
    assert host.call("auth", hmac="00" * 32)["ok"] is False  # no challenge yet
    assert host.authenticate("the-wrong-secret-entirely-0000")["ok"] is False
    assert "authentication required" in host.call("start", direction=0)["error"]
    assert host.authenticate(TOKEN)["ok"] is True
    assert host.call("hello")["ok"] is True
    other = Client(f"socket://127.0.0.1:{daemon['port']}")  # authentication is per connection
    assert "authentication required" in other.call("hello")["error"]
    daemon["process"].terminate()
    daemon["process"].wait(timeout=15)
    assert "authentication refused" in daemon["process"].stderr.read()


def test_a_full_cycle_over_tcp_and_a_clean_sigterm(daemon):
    host = Client(f"socket://127.0.0.1:{daemon['port']}")
    assert host.authenticate(TOKEN)["ok"]
    hello = host.call("hello")
    assert hello["ok"] and hello["robot"] == "spider9-a" and hello["controllers"] == {}
    data = controller_bytes()
    for index in range(0, 3):
        piece = data[index * len(data) // 3 : (index + 1) * len(data) // 3]
        reply = host.call("upload", name="m20", sha256=hashlib.sha256(data).hexdigest(), index=index,
                          data=base64.b64encode(piece).decode(), last=index == 2)
    assert reply["ok"] and reply["stored"] == "m20"
    started = host.call("start", direction=-20, duration=1.0)
    assert started["ok"]
    assert host.call("status")["running"] is True
    deadline = time.monotonic() + 15  # ramp out, 1 s of trial, ramp back
    while (status := host.call("status"))["running"] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert status["running"] is False and status["stopped_by"] == "end"
    log = host.call("log")["log"]
    assert log["ticks"] > 40 and abs(log["start_wall"] - started["start_time"]) < 1.0
    host.call("start", name="m20", duration=30)
    time.sleep(0.3)
    daemon["process"].send_signal(15)  # SIGTERM mid-trial
    assert daemon["process"].wait(timeout=15) == 0
    assert "neutral, then relaxed" in daemon["process"].stderr.read()
    history = json.loads(daemon["record"].read_text())["0x40"]
    for channel in range(8):
        widths = [w for _, c, w in history if c == channel]
        assert widths[-1] == 0.0  # relaxed last
        assert widths[-2] == pytest.approx(1510.0 if channel == 1 else 1533.0, abs=5.0)  # after neutral


def test_garbage_gets_an_error_reply_and_the_daemon_keeps_answering(daemon):
    host = Client(f"socket://127.0.0.1:{daemon['port']}")
    good = encode(REQUEST, {"id": 1, "cmd": "status"})
    broken = bytearray(good)
    broken[9] ^= 0xFF
    assert host.authenticate(TOKEN)["ok"]
    host.line.write(b"\x00garbage" + bytes(broken))
    assert "bad frame" in host.reply()["error"]
    assert host.call("hello")["ok"]
    assert "unknown command" in host.call("launch")["error"]


def test_the_serial_link_over_a_pty(daemon):
    """robotd opens the pty's device path like a real serial port; the host end is the master side."""
    master = daemon["master"]
    os.write(master, encode(REQUEST, {"id": 5, "cmd": "hello"}))
    decoder, deadline = Decoder(), time.monotonic() + 10
    replies = []
    while not replies and time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            replies = list(decoder.feed(os.read(master, 4096)))
    assert replies and replies[0].message["id"] == 5 and replies[0].message["body"] == "spider9"


def test_a_serial_device_that_cannot_be_opened_is_a_clear_error(tmp_path):
    text = EXAMPLE.read_text().replace('type = "pca9685"', 'type = "fake"').replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    text = re.sub(r"\ntcp_port = .*", "", text).replace('"/dev/ttyGS0"', '"/dev/ttyNOPE9"')
    config = tmp_path / "robotd.toml"
    config.write_text(text)
    result = subprocess.run([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "/dev/ttyNOPE9" in result.stderr and "Traceback" not in result.stderr


def test_an_open_tcp_interface_needs_a_token_file(tmp_path):
    text = EXAMPLE.read_text().replace('type = "pca9685"', 'type = "fake"').replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    text = text.replace('token_file = "/etc/robotd.token"\n', "")
    config = tmp_path / "robotd.toml"
    config.write_text(text)  # tcp_interface = "0.0.0.0", no token
    result = subprocess.run([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "not loopback" in result.stderr and "token_file" in result.stderr


def test_kill_9_during_uploads_leaves_the_old_or_the_new_controller(tmp_path):
    """50 times: start robotd, upload a new version in small chunks, kill -9 it at a random moment. The
    stored controller is always a whole, valid file: the previous version or the new one."""
    import random

    from robotctl.firmware.controller import parse_controller

    port = free_port()
    token = tmp_path / "robotd.token"
    token.write_text(TOKEN)
    text = EXAMPLE.read_text().replace('type = "pca9685"', 'type = "fake"').replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    text = text.replace('tcp_port = 7531', f"tcp_port = {port}").replace('tcp_interface = "0.0.0.0"', 'tcp_interface = "127.0.0.1"')
    text = re.sub(r'\nserial = "/dev/ttyGS0".*', "", text).replace('token_file = "/etc/robotd.token"', f'token_file = "{token}"')
    config = tmp_path / "robotd.toml"
    config.write_text(text)
    topo = topology(load_body("spider9"))
    versions = {}
    rng = random.Random(5)
    stored = tmp_path / "controllers" / "c.json"
    for attempt in range(51):
        process = subprocess.Popen([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert "robotd ready" in process.stdout.readline()
        weights = np.random.default_rng(attempt).uniform(-1.5, 1.5, topo.n_weights)
        data = Controller(topo, weights, 0.0, np.radians(60), provenance={"attempt": attempt}).dumps().encode()
        versions[attempt] = data
        host = Client(f"socket://127.0.0.1:{port}")
        host.authenticate(TOKEN)
        pieces = [data[i : i + 64] for i in range(0, len(data), 64)]
        kill_after = len(pieces) + 1 if attempt == 0 else rng.randint(1, len(pieces) + 1)  # the first upload completes
        for index, piece in enumerate(pieces[:kill_after]):
            host.line.write(encode(REQUEST, {"id": index, "cmd": "upload", "name": "c", "sha256": hashlib.sha256(data).hexdigest(),
                                             "index": index, "data": base64.b64encode(piece).decode(), "last": index == len(pieces) - 1}))
        if attempt == 0:  # the first version must be stored whole: wait for every reply
            replies = [host.reply() for _ in pieces]
            assert replies[-1]["ok"] and replies[-1]["stored"] == "c"
        elif kill_after > len(pieces):
            time.sleep(rng.uniform(0.0, 0.05))  # the last chunk is in: validation and the atomic write are under way
        process.kill()
        process.wait()
        content = stored.read_bytes()
        parse_controller(content.decode(), str(stored))  # whole and valid
        assert content in versions.values()
        assert [p.name for p in stored.parent.iterdir() if p.name.startswith(".")] in ([], [p.name for p in stored.parent.glob(".*.tmp")])


def test_the_daemon_process_survives_a_fuzz_and_moves_no_servo(daemon):
    """Thousands of random and mutated frames into the running robotd over TCP (authenticated, so they reach
    the command handler): it keeps answering, and its fake chip records not one pulse."""
    import random

    host = Client(f"socket://127.0.0.1:{daemon['port']}")
    assert host.authenticate(TOKEN)["ok"]
    rng = random.Random(11)
    templates = [encode(REQUEST, {"id": k, "cmd": c}) for k, c in enumerate(["status", "hello", "list", "get_calibration"])]
    for k in range(3000):
        if rng.random() < 0.4:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
        else:
            frame = bytearray(rng.choice(templates))
            for _ in range(rng.randint(1, 4)):
                frame[rng.randrange(len(frame))] = rng.getrandbits(8)
            data = bytes(frame)
        host.line.write(data)
        if k % 50 == 0:
            host.line.read(host.line.in_waiting)  # a host reads its replies, so neither side blocks
    time.sleep(1.0)  # the line goes idle: partial frames are given up
    host.line.read(host.line.in_waiting)
    assert daemon["process"].poll() is None
    host.line.write(b"\x00" * 8)
    reply = host.call("hello")
    assert reply["ok"] and reply["robot"] == "spider9-a"
    daemon["process"].terminate()
    assert daemon["process"].wait(timeout=15) == 0
    assert json.loads(daemon["record"].read_text())["0x40"] == []  # no servo moved
