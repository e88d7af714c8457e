"""Thousands of random and mutated frames into the link handler: it stays up, answers, and no servo moves."""

import random
import socket
import threading
from pathlib import Path

from gpiozero.pins.mock import MockFactory

from robotctl.firmware.config import load_config
from robotctl.core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.firmware.robot import Robot
from robotctl.firmware.server import serve_stream
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "robotd-spider9.toml"


def test_fuzzed_link_never_moves_a_servo_and_keeps_answering(tmp_path):
    path = tmp_path / "robotd.toml"
    path.write_text(EXAMPLE.read_text().replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"'))
    config = load_config(path)
    chip = FakePCA9685()
    robot = Robot(config, config.servo_bank(i2c=FakeI2C(chip)), pin_factory=MockFactory())
    chip.history.clear()
    host, robot_end = socket.socketpair()
    robot_end.settimeout(0.05)
    closed = threading.Event()

    def read() -> bytes:
        try:
            return robot_end.recv(65536)
        except socket.timeout:
            return b""

    server = threading.Thread(target=serve_stream, args=(robot, read, robot_end.sendall, closed, "fuzz"), daemon=True)
    server.start()
    replies: list = []
    got_last = threading.Event()

    def drain() -> None:  # read replies while sending, as a host does, so neither side blocks
        decoder = Decoder()
        while not got_last.is_set():
            data = host.recv(65536)
            if not data:
                return
            for item in decoder.feed(data):
                replies.append(item)
                if isinstance(item, Frame) and item.message.get("id") == "last":
                    got_last.set()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    rng = random.Random(3)
    templates = [encode(REQUEST, {"id": k, "cmd": c}) for k, c in enumerate(["status", "hello", "list", "log", "get_calibration"])]
    for _ in range(3000):
        choice = rng.random()
        if choice < 0.4:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
        else:
            frame = bytearray(rng.choice(templates))
            for _ in range(rng.randint(1, 4)):
                frame[rng.randrange(len(frame))] = rng.getrandbits(8)
            data = bytes(frame[: rng.randint(1, len(frame))] if rng.random() < 0.3 else frame)
        host.sendall(data)
    host.sendall(b"\x00" * 16 + encode(REQUEST, {"id": "last", "cmd": "hello"}))
    assert got_last.wait(30), "the robot stopped answering"
    assert server.is_alive()
    assert any(isinstance(r, Frame) and "bad frame" in r.message.get("error", "") for r in replies)
    last = next(r for r in replies if isinstance(r, Frame) and r.message.get("id") == "last")
    assert last.kind == REPLY and last.message["ok"] and last.message["robot"] == "spider9-a"
    assert chip.history == []  # not one pulse changed
    closed.set()
    host.close()
