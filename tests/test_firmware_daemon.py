"""The real robotd process with the fake servo driver (tests/conftest.py), over localhost TCP and a pty
serial line, through the host's Link without retries (so no lost reply is hidden)."""

import base64
import hashlib
import json
import logging
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest
from click.testing import CliRunner
from support import TOKEN, controller_bytes, free_port, link, random_controller, robotd_config, start_robotd

from robotctl.core.body import load_body
from robotctl.core.contract import Auth, GetStatus, Hello, Log, Request, Start, Upload
from robotctl.core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.core.runtime import REST_S
from robotctl.firmware.config import load_config
from robotctl.firmware.robot import Robot
from robotctl.firmware.server import tcp_server
from robotctl.host.cli import cli
from robotctl.host.robots.link import Link, RobotRefused


def next_reply(host: Link) -> dict:
    """The next reply on the line, whatever its id (after raw writes), checked to be a good reply frame."""
    decoder, deadline = Decoder(), time.monotonic() + 10
    while time.monotonic() < deadline:
        for item in decoder.feed(host.line.read(max(1, host.line.in_waiting))):
            assert isinstance(item, Frame) and item.kind == REPLY
            return item.message
    raise TimeoutError("no reply")


def refusal(host: Link, request: Request) -> str:
    with pytest.raises(RobotRefused) as refused:
        host.send(request)
    return refused.value.error


def test_tcp_needs_the_token(robotd):
    host = link(robotd.tcp_url)
    assert "authentication required" in refusal(host, Hello())
    assert refusal(host, Auth(hmac="00" * 32)) == "authentication refused"  # no challenge yet
    with pytest.raises(RobotRefused, match="wrong token"):
        host.authenticate(b"the-wrong-secret-entirely-0000")
    assert "authentication required" in refusal(host, Start(direction=0))
    host.authenticate(TOKEN.encode())
    assert host.send(Hello()).robot == "spider9-a"
    other = link(robotd.tcp_url)  # authentication is per connection
    assert "authentication required" in refusal(other, Hello())
    robotd.process.terminate()
    robotd.process.wait(timeout=15)
    assert "authentication refused" in robotd.log.read_text()


def test_a_full_cycle_over_tcp_and_a_clean_sigterm(robotd):
    host = link(robotd.tcp_url)
    host.authenticate(TOKEN.encode())
    hello = host.send(Hello())
    assert hello.robot == "spider9-a" and hello.controllers == {}
    data = controller_bytes()
    for index in range(0, 3):
        piece = data[index * len(data) // 3 : (index + 1) * len(data) // 3]
        reply = host.send(
            Upload(
                name="m20",
                sha256=hashlib.sha256(data).hexdigest(),
                index=index,
                data=base64.b64encode(piece).decode(),
                last=index == 2,
            )
        )
    assert reply.stored == "m20"
    started = host.send(Start(direction=-20, duration=1.0))
    assert host.send(GetStatus()).running is True
    deadline = time.monotonic() + 15  # ramp out, 1 s of trial, ramp back
    while (status := host.send(GetStatus())).running and time.monotonic() < deadline:
        time.sleep(0.1)
    assert status.running is False and status.stopped_by == "end"
    log = host.send(Log()).log
    assert log.ticks > 40 and 0 <= log.rest_wall - started.start_time < 1.0  # the ramp in, then the rest
    assert log.start_wall - log.rest_wall == pytest.approx(REST_S, abs=0.05)
    host.send(Start(name="m20", duration=30))
    time.sleep(0.3)
    robotd.process.send_signal(15)  # SIGTERM mid-trial
    assert robotd.process.wait(timeout=15) == 0
    assert "neutral, then relaxed" in robotd.log.read_text()
    history = json.loads(robotd.record.read_text())["0x40"]
    for channel in range(8):
        widths = [w for _, c, w in history if c == channel]
        assert widths[-1] == 0.0  # relaxed last
        assert widths[-2] == pytest.approx(1510.0 if channel == 1 else 1533.0, abs=5.0)  # after neutral


def test_garbage_gets_an_error_reply_and_the_daemon_keeps_answering(robotd):
    host = link(robotd.tcp_url)
    good = encode(REQUEST, {"id": 1, "cmd": "status"})
    broken = bytearray(good)
    broken[9] ^= 0xFF
    host.authenticate(TOKEN.encode())
    host.line.write(b"\x00garbage" + bytes(broken))
    reply = next_reply(host)
    assert reply["id"] is None and "bad frame" in reply["error"]
    host.send(Hello())
    with pytest.raises(RobotRefused, match="unknown command"):
        host._exchange("launch", {}, retry=False)  # no request type has it


def test_the_serial_link_over_a_pty(robotd):
    """robotd opens its pty's device path like a real serial port, and so does the host (the null modem of
    tests/conftest.py joins them); the serial line needs no token."""
    with link(robotd.serial_url) as host:
        hello = host.send(Hello())
    assert hello.robot == "spider9-a" and hello.body == "spider9"


def test_a_serial_device_that_cannot_be_opened_is_a_clear_error(tmp_path):
    config = robotd_config(tmp_path, serial="/dev/ttyNOPE9", token=None)
    result = subprocess.run(
        [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "/dev/ttyNOPE9" in result.stderr and "Traceback" not in result.stderr


def test_an_open_tcp_interface_needs_a_token_file(tmp_path):
    config = robotd_config(tmp_path, tcp_port=free_port(), token=None, interface="0.0.0.0")
    result = subprocess.run(
        [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "not loopback" in result.stderr and "token_file" in result.stderr


def test_kill_9_during_uploads_leaves_the_old_or_the_new_controller(tmp_path, quick_socket_close):
    """50 times: start robotd, upload a new version in small chunks, kill -9 it at a random moment. The
    stored controller is always a whole, valid file: the previous version or the new one."""
    import random

    from robotctl.core.controller import parse_controller

    port = free_port()
    config = robotd_config(tmp_path, tcp_port=port)
    versions = {}
    rng = random.Random(5)
    stored = tmp_path / "controllers" / "c.json"
    for attempt in range(51):
        process = start_robotd(config, tmp_path / "robotd.log")
        data = random_controller(seed=attempt, direction=0.0, provenance={"attempt": attempt}).dumps().encode()
        versions[attempt] = data
        with link(f"socket://127.0.0.1:{port}") as host:
            host.authenticate(TOKEN.encode())
            pieces = [data[i : i + 64] for i in range(0, len(data), 64)]
            requests = [
                {
                    "name": "c",
                    "sha256": hashlib.sha256(data).hexdigest(),
                    "index": index,
                    "data": base64.b64encode(piece).decode(),
                    "last": index == len(pieces) - 1,
                }
                for index, piece in enumerate(pieces)
            ]
            if attempt == 0:  # the first version must be stored whole: every reply is awaited
                replies = [host.send(Upload(**request)) for request in requests]
                assert replies[-1].stored == "c"
            else:  # the chunks up to a random one are sent without waiting, then robotd is killed
                kill_after = rng.randint(1, len(pieces) + 1)
                for request in requests[:kill_after]:
                    host.line.write(encode(REQUEST, {"id": request["index"], "cmd": "upload", **request}))
                if kill_after > len(pieces):
                    time.sleep(
                        rng.uniform(0.0, 0.05)
                    )  # the last chunk is in: validation and the atomic write are under way
            process.kill()
            process.wait()
        content = stored.read_bytes()
        parse_controller(content.decode(), str(stored))  # whole and valid
        assert content in versions.values()
        assert [p.name for p in stored.parent.iterdir() if p.name.startswith(".")] in (
            [],
            [p.name for p in stored.parent.glob(".*.tmp")],
        )


def daemon_config(tmp_path, **replace) -> Path:
    """The example robotd.toml on the fake chip, state in tmp_path, loopback TCP without a token."""
    text = (Path(__file__).resolve().parent.parent / "examples" / "robotd-spider9.toml").read_text()
    text = text.replace('type = "pca9685"', 'type = "fake"').replace(
        'state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"'
    )
    text = text.replace("[status]", '[status]\npin_factory = "mock"', 1).replace('"0.0.0.0"', '"127.0.0.1"')
    text = text.replace('token_file = "/etc/robotd.token"\n', "")
    for old, new in replace.items():
        text = text.replace(old, new)
    path = tmp_path / "robotd.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "replace, line",
    [
        (
            {'serial = "/dev/ttyGS0"': 'serial = "/dev/no-such-tty"'},
            r"robotd\.toml: field 'link\.serial': cannot open /dev/no-such-tty: ",
        ),
        (
            {"tcp_port = 7531": "tcp_port = PORT"},
            r"robotd\.toml: field 'link\.tcp_port': cannot open 127\.0\.0\.1:\d+: Address already in use",
        ),
        (
            {'tcp_interface = "127.0.0.1"': 'tcp_interface = "127.0.0.1"\ntoken_file = "/no/such.token"'},
            r"robotd\.toml: field 'link\.token_file': /no/such\.token: No such file or directory",
        ),
    ],
)
def test_a_link_that_cannot_be_opened_is_one_line_naming_its_key(tmp_path, replace, line):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        replace = {k: v.replace("PORT", str(taken.getsockname()[1])) for k, v in replace.items()}
        config = daemon_config(tmp_path, **replace)
        result = subprocess.run(
            [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert re.match(r"robotd: " + str(tmp_path) + "/" + line, result.stderr), result.stderr


@pytest.mark.parametrize(
    "replace, key",
    [
        (
            {
                'type = "fake"': 'type = "gpio"',
                "i2c_bus = 1 ": "# i2c_bus = 1 ",
                "address = 0x40\n": "",
                "channels = [0, 1, 2, 3, 4, 5, 6, 7]": "pins = [5, 6, 12, 13, 16, 19, 20, 21]",
                '[status]\npin_factory = "mock"': "[status]",
            },
            "driver",
        ),
        ({'[status]\npin_factory = "mock"': "[status]"}, "status"),  # the example's led_pin and button_pin
    ],
)
def test_gpio_on_a_machine_without_gpio_is_one_line_naming_the_fix(tmp_path, replace, key):
    """This machine has no GPIO, like a lab machine: gpiozero finds no pin factory. robotd says so in one line
    (no traceback, none of gpiozero's fallback warnings) and names the fix."""
    config = daemon_config(tmp_path, **replace)
    env = {k: v for k, v in os.environ.items() if k != "GPIOZERO_PIN_FACTORY"}
    result = subprocess.run(
        [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.startswith(f"robotd: {config}: field '{key}': this machine has no GPIO"), result.stderr
    assert f'{key}.pin_factory = "mock"' in result.stderr


def test_a_missing_configuration_names_the_option_that_gives_it(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(tmp_path / "robotd.toml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert f"{tmp_path}/robotd.toml: no such file" in result.stderr and "--config FILE" in result.stderr


def test_a_client_that_hangs_up_is_one_log_line(tmp_path, caplog, capsys):
    """A client that sends requests and resets the connection before reading the replies: robotd logs one
    line for it, prints no traceback, and answers the next client."""
    robot = Robot(load_config(daemon_config(tmp_path, **{'serial = "/dev/ttyGS0"\n': ""})))
    server = tcp_server(robot, "127.0.0.1", 0, None)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with caplog.at_level(logging.INFO, logger="robotd"):
            for _ in range(5):
                client = socket.create_connection(server.server_address)
                client.sendall(b"".join(encode(REQUEST, {"id": i, "cmd": "hello"}) for i in range(300)))
                client.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close = reset
                client.close()
            with Link(f"socket://127.0.0.1:{server.server_address[1]}") as link:
                assert link.send(Hello()).body == "spider9"
        lost = [r for r in caplog.records if "connection lost" in r.getMessage()]
        assert 1 <= len(lost) <= 5 and all("\n" not in r.getMessage() for r in lost)
        assert "Traceback" not in capsys.readouterr().err
    finally:
        server.shutdown()
        robot.shutdown()


def test_robotd_starts_with_a_broken_calibration_and_status_says_how_to_fix_it(tmp_path):
    """Issue 12: a calibration.json robotd cannot use (here a string offset) no longer stops it at every
    start (a systemd restart loop): it starts and `robotctl status` says what is wrong and what to do."""
    port, state = free_port(), tmp_path / "robot"
    config = robotd_config(state, tcp_port=port, token=None)
    hinges = [h.id for h in load_body("spider9").hinges]
    (state / "calibration.json").write_text(
        json.dumps({"servos": {h: {"offset_us": "12", "direction": 1} for h in hinges}})
    )
    process = start_robotd(config, state / "robotd.log")  # asserts the ready line
    try:
        (tmp_path / "robots.toml").write_text(
            f'[robots.spider9-a]\nbody = "spider9"\nlink = "socket://127.0.0.1:{port}"\n'
        )
        result = CliRunner().invoke(cli, ["status", "--registry", str(tmp_path / "robots.toml")])
        assert result.exit_code == 0, result.output
        assert (
            "calibration BROKEN, trials refused" in result.output
            and "offset_us': '12' is not a finite number" in result.output
        )
        assert "robotctl calibrate servos spider9-a" in result.output
        assert process.poll() is None
    finally:
        process.terminate()
        process.wait(timeout=15)


def test_a_serial_line_that_fails_ends_robotd_with_an_error_for_its_supervisor(tmp_path):
    """The device goes away under robotd (the pty's other side closes: reads fail with EIO): robotd must not
    run on deaf, it exits 1 so that systemd (Restart=on-failure) starts it again."""
    master, slave = os.openpty()
    tty.setraw(master)
    config = robotd_config(tmp_path, serial=os.ttyname(slave), token=None)
    process = start_robotd(config, tmp_path / "robotd.log")
    os.close(master)
    os.close(slave)
    assert process.wait(timeout=15) == 1
    log = (tmp_path / "robotd.log").read_text()
    assert "robotd ERROR serial line /dev/pts/" in log and "failed" in log and "Traceback" not in log
