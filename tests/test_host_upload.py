"""`robotctl upload`, `status` and `stop` end to end against the real robotd process (fake servos), over a
localhost socket and a pty serial line; every refusal leaves the robot's previous controller in place."""

import json
import os
import socket
import threading
import tty

import pytest
from click.testing import CliRunner
from support import free_port, random_controller

import robotctl.host.robots.upload
from robotctl.core.contract import (
    Delete,
    GetStatus,
    List,
    Start,
    Stop,
    StoredController,
)
from robotctl.core.controller import ControllerError
from robotctl.core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.core.schema import dump
from robotctl.host.cli import cli
from robotctl.host.robots.link import Link, LinkError, NoReply, RobotRefused, connect
from robotctl.host.robots.registry import RegistryError, load_registry
from robotctl.host.robots.upload import direction_name, upload_controllers


def controller_file(path, direction=-20.0, seed=1, body="spider9", fitness=0.5):
    random_controller(body, seed, direction, provenance={"sim_fitness": fitness}).save(path)
    return path


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def held(robotd) -> dict[str, StoredController]:
    """What the robot stores, asked over a fresh connection."""
    (directory := robotd.state_dir.parent / "check").mkdir(exist_ok=True)
    with connect(load_registry(robotd.registry(directory)).robot(None)) as link:
        return link.send(List()).controllers


@pytest.fixture
def stored(robotd, tmp_path):
    """The robot already holds a controller for -20 degrees; returns what `list` says of it."""
    result = run(
        "upload", "spider9-a", controller_file(tmp_path / "old.json", seed=7), "--registry", robotd.registry(tmp_path)
    )
    assert result.exit_code == 0, result.output
    return held(robotd)


def test_direction_names():
    assert [direction_name(d) for d in (-20.0, 40.0, 0.0, -0.0, 12.5)] == ["d-20", "d40", "d0", "d0", "d12.5"]


@pytest.mark.parametrize("over", ["tcp", "pty"])
def test_upload_through_the_cli_then_status_shows_it(robotd, tmp_path, over):
    registry = robotd.registry(tmp_path, link=robotd.tcp_url if over == "tcp" else robotd.serial_url)
    files = [
        controller_file(tmp_path / "m20.json", -20.0, fitness=0.5),
        controller_file(tmp_path / "p40.json", 40.0, seed=2, fitness=None),
    ]
    result = run("upload", "spider9-a", *files, "--registry", registry)
    assert result.exit_code == 0, result.output
    assert (
        "spider9-a now holds:" in result.output
        and "d-20" in result.output
        and "d40" in result.output
        and "0.5000" in result.output
    )
    assert (robotd.state_dir / "controllers" / "d-20.json").read_bytes() == files[0].read_bytes()
    result = run("status", "--registry", registry, "--json")
    assert result.exit_code == 0, result.output
    status = json.loads(result.output)
    assert status["robot"] == "spider9-a" and status["body"] == "spider9" and status["calibrated"] is False
    assert (
        status["controllers"]["d-20"]["direction_deg"] == -20.0 and status["controllers"]["d40"]["sim_fitness"] is None
    )
    assert status["running"] is False and status["stopped_by"] == ""
    text = run("status", "--registry", registry).output
    assert (
        "body spider9" in text
        and "d40" in text
        and "40 deg" in text
        and "calibrated: no" in text
        and "no trial has run" in text
    )


def test_upload_through_the_library_replaces_a_directions_controller(robotd, tmp_path):
    entry = load_registry(robotd.registry(tmp_path)).robot("spider9-a")
    with connect(entry) as link:
        assert link.hello.robot == "spider9-a" and link.hello.time > 0
        first = upload_controllers(link, entry, [controller_file(tmp_path / "a.json", seed=1)]).controllers
        second = upload_controllers(link, entry, [controller_file(tmp_path / "b.json", seed=2)]).controllers
        named = upload_controllers(link, entry, [tmp_path / "a.json"], names=["keep"], replace=True).controllers
    assert list(first) == list(second) == ["d-20"] and first["d-20"].weights_sha256 != second["d-20"].weights_sha256
    assert named == {"keep": first["d-20"]}  # one controller per direction: the replaced d-20 is gone


def test_upload_json_and_a_name(robotd, tmp_path):
    result = run(
        "upload",
        "spider9-a",
        controller_file(tmp_path / "c.json", 0.0),
        "--name",
        "zero",
        "--json",
        "--registry",
        robotd.registry(tmp_path),
    )
    assert result.exit_code == 0, result.output
    assert list(json.loads(result.output)["controllers"]) == ["zero"]
    assert (
        run(
            "upload",
            "spider9-a",
            tmp_path / "c.json",
            "--name",
            "a",
            "--name",
            "b",
            "--registry",
            robotd.registry(tmp_path),
        ).exit_code
        == 2
    )


def test_stop_ends_a_running_trial(robotd, tmp_path, stored):
    registry = robotd.registry(tmp_path)
    with connect(load_registry(registry).robot(None)) as link:
        link.send(Start(direction=-20, duration=60))
        assert link.send(GetStatus()).running is True
    result = run("stop", "spider9-a", "--registry", registry)
    assert result.exit_code == 0 and "spider9-a: trial stopped" in result.output
    status = json.loads(run("status", "--registry", registry, "--json").output)
    assert status["running"] is False and status["stopped_by"] == "stop"
    assert "no trial was running" in run("stop", "--registry", registry).output


def refused(result, *parts) -> str:
    """A refusal through the CLI: exit status 1, one line naming what is wrong, no traceback."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1, result.output
    for part in parts:
        assert part in result.output
    return result.output


def test_a_registry_body_that_is_not_the_robots_is_refused(robotd, tmp_path, stored):
    registry = robotd.registry(tmp_path, body="gecko7")
    refused(
        run("upload", "spider9-a", controller_file(tmp_path / "g.json", body="gecko7"), "--registry", registry),
        "robot spider9-a",
        "runs body 'spider9'",
        "robots.spider9-a.body",
        "'gecko7'",
        str(registry),
    )
    assert held(robotd) == stored


def test_a_registry_naming_an_unknown_body_is_a_clear_error(robotd, tmp_path):
    registry = robotd.registry(tmp_path, body="spider10")
    refused(
        run("status", "--registry", registry),
        str(registry),
        "robots.spider9-a.body",
        "'spider10' is not a suite robot (spider9, spider13",
    )


@pytest.mark.parametrize(
    "content, message",
    [
        (lambda good: good[: len(good) // 2], "not valid JSON"),
        (
            lambda good: good.replace(b'"direction_deg": -20.0', b'"direction_deg": 200.0'),
            "field 'direction_deg': 200.0 is not an angle",
        ),
        (lambda good: good.replace(b'"Leg00Joint"', b'"Leg99Joint"'), "the file was edited or corrupted"),
    ],
)
def test_a_corrupt_controller_file_is_refused_and_nothing_is_sent(robotd, tmp_path, stored, content, message):
    good = controller_file(tmp_path / "good.json", 40.0, seed=3)
    bad = tmp_path / "bad.json"
    bad.write_bytes(content(controller_file(tmp_path / "new.json", seed=4).read_bytes()))
    refused(run("upload", "spider9-a", good, bad, "--registry", robotd.registry(tmp_path)), str(bad), message)
    assert held(robotd) == stored  # not even the good file went


def test_a_controller_for_another_body_and_two_for_one_direction_are_refused(robotd, tmp_path, stored):
    registry = robotd.registry(tmp_path)
    refused(
        run("upload", "spider9-a", controller_file(tmp_path / "g.json", body="gecko7"), "--registry", registry),
        "g.json",
        "body.fingerprint",
        "gecko7",
        "spider9",
    )
    refused(
        run(
            "upload",
            "spider9-a",
            controller_file(tmp_path / "a.json", seed=5),
            controller_file(tmp_path / "b.json", seed=6),
            "--registry",
            registry,
        ),
        "a.json and",
        "b.json are both for direction -20 deg",
    )
    assert held(robotd) == stored


def test_a_wrong_or_missing_token_is_refused(robotd, tmp_path, stored):
    wrong = tmp_path / "wrong.token"
    wrong.write_text("not-the-secret-of-this-robot-at-all")
    new = controller_file(tmp_path / "new.json", seed=8)
    refused(
        run("upload", "spider9-a", new, "--registry", robotd.registry(tmp_path, token_file=str(wrong))),
        f"wrong token for robot spider9-a (token file {wrong})",
    )
    refused(
        run("upload", "spider9-a", new, "--registry", robotd.registry(tmp_path, token_file=None)),
        "robot spider9-a requires a token",
        "robots.spider9-a.token_file",
    )
    refused(
        run("upload", "spider9-a", new, "--registry", robotd.registry(tmp_path, token_file="nope.token")),
        "robots.spider9-a.token_file",
        str(tmp_path / "nope.token"),
    )
    assert held(robotd) == stored


def test_a_closed_port_is_a_clear_error(tmp_path, robotd):
    registry = robotd.registry(tmp_path, link=f"socket://127.0.0.1:{free_port()}")
    refused(
        run("status", "--registry", registry),
        "robot spider9-a: cannot open the link socket://127.0.0.1:",
        "robotd is running",
    )


def test_a_pty_nobody_serves_does_not_answer(tmp_path, robotd):
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        entry = load_registry(robotd.registry(tmp_path, link=os.ttyname(slave))).robot(None)
        with pytest.raises(
            NoReply,
            match=r"robot spider9-a at /dev/\S+ does not answer 'hello' \(2 attempt\(s\) of 0.5 s\); check the cable",
        ):
            connect(entry, timeout=0.5, retries=1)
    finally:
        os.close(master)
        os.close(slave)


class ReplyEater:
    """A TCP proxy in front of robotd that loses (or corrupts) the reply to the first request `victim`
    picks, and passes everything else through: a transient link error."""

    def __init__(self, port: int, victim, corrupt: bool = False) -> None:
        self.target, self.victim, self.corrupt = port, victim, corrupt
        self.victim_id = None
        self.eaten = 0
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            host, _ = self.server.accept()
            robot = socket.create_connection(("127.0.0.1", self.target))
            threading.Thread(target=self._requests, args=(host, robot), daemon=True).start()
            threading.Thread(target=self._replies, args=(robot, host), daemon=True).start()

    def _requests(self, host: socket.socket, robot: socket.socket) -> None:
        decoder = Decoder()
        while data := host.recv(65536):
            for item in decoder.feed(data):
                if (
                    isinstance(item, Frame)
                    and item.kind == REQUEST
                    and self.victim_id is None
                    and self.victim(item.message)
                ):
                    self.victim_id = item.message["id"]
            robot.sendall(data)

    def _replies(self, robot: socket.socket, host: socket.socket) -> None:
        decoder = Decoder()
        while data := robot.recv(65536):
            for item in decoder.feed(data):
                frame = encode(REPLY, item.message)
                if self.eaten == 0 and self.victim_id is not None and item.message.get("id") == self.victim_id:
                    self.eaten += 1
                    if not self.corrupt:
                        continue
                    frame = frame[:12] + bytes([frame[12] ^ 0xFF]) + frame[13:]
                host.sendall(frame)


@pytest.mark.parametrize(
    "victim, corrupt",
    [
        (lambda m: m["cmd"] == "hello", False),
        (lambda m: m["cmd"] == "upload" and m["index"] == 1, False),
        (lambda m: m["cmd"] == "upload" and m["index"] == 1, True),
        (lambda m: m["cmd"] == "upload" and m["last"], True),
        (lambda m: m["cmd"] == "list", True),
    ],
    ids=["hello lost", "chunk lost", "chunk corrupted", "last chunk corrupted", "list corrupted"],
)
def test_a_transient_link_error_is_retried_and_the_upload_succeeds(robotd, tmp_path, monkeypatch, victim, corrupt):
    monkeypatch.setattr(robotctl.host.robots.upload, "CHUNK", 512)  # several chunks per file
    proxy = ReplyEater(int(robotd.tcp_url.rsplit(":", 1)[1]), victim, corrupt)
    entry = load_registry(robotd.registry(tmp_path, link=proxy.url)).robot(None)
    path = controller_file(tmp_path / "c.json", 40.0)
    with connect(entry, timeout=1) as link:  # a lost reply costs one timeout
        controllers = upload_controllers(link, entry, [path]).controllers
    assert proxy.eaten == 1
    assert (
        list(controllers) == ["d40"]
        and (robotd.state_dir / "controllers" / "d40.json").read_bytes() == path.read_bytes()
    )


def test_a_start_is_not_sent_twice(robotd, tmp_path, stored):
    """`start` is not idempotent: a lost reply is reported, never repeated."""
    proxy = ReplyEater(int(robotd.tcp_url.rsplit(":", 1)[1]), lambda m: m["cmd"] == "start")
    entry = load_registry(robotd.registry(tmp_path, link=proxy.url)).robot(None)
    with connect(entry, timeout=1) as link:  # a lost reply costs one timeout
        with pytest.raises(NoReply, match="'start' may or may not have been carried out"):
            link.send(Start(direction=-20, duration=60))
        assert link.send(GetStatus()).running is True  # it was: the reply alone was lost
        link.send(Stop())


def test_the_errors_are_the_documented_types(robotd, tmp_path):
    assert issubclass(NoReply, LinkError) and issubclass(LinkError, OSError)
    assert issubclass(RegistryError, ValueError) and issubclass(RobotRefused, RuntimeError)
    with Link(robotd.serial_url, timeout=5) as link, pytest.raises(RobotRefused) as refusal:
        link.send(Delete("nothing-here"))
    assert refusal.value.error == "no controller named 'nothing-here'" and "refused 'delete'" in str(refusal.value)
    entry = load_registry(robotd.registry(tmp_path)).robot(None)
    with connect(entry) as link, pytest.raises(ControllerError, match="cannot read controller file"):
        upload_controllers(link, entry, [tmp_path / "missing.json"])


def test_a_second_controller_for_a_direction_is_refused_unless_it_replaces(robotd, tmp_path, stored):
    """Issue 12: a robot holds one controller per direction, so `trial --direction` always knows which."""
    registry = robotd.registry(tmp_path)
    new = controller_file(tmp_path / "new.json", seed=9)
    refused(
        run("upload", "spider9-a", new, "--name", "gait2", "--registry", registry),
        "new.json: the robot holds 'd-20' for direction -20 deg",
        "give --replace",
        "--name d-20",
    )
    assert held(robotd) == stored  # nothing was sent
    result = run("upload", "spider9-a", new, "--name", "gait2", "--replace", "--json", "--registry", registry)
    assert result.exit_code == 0, result.output
    now = json.loads(result.output)["controllers"]
    assert list(now) == ["gait2"] and now["gait2"]["weights_sha256"] != stored["d-20"].weights_sha256
    assert dump(held(robotd)) == now


def test_delete_removes_named_controllers_and_refuses_unknown_ones(robotd, tmp_path, stored):
    registry = robotd.registry(tmp_path)
    assert (
        run("upload", "spider9-a", controller_file(tmp_path / "p40.json", 40.0), "--registry", registry).exit_code == 0
    )
    refused(
        run("delete", "spider9-a", "d40", "nope", "--registry", registry),
        "the robot holds no controller named 'nope'",
        "d-20",
        "d40",
    )
    assert set(held(robotd)) == {"d-20", "d40"}  # nothing deleted when one name is wrong
    result = run("delete", "spider9-a", "d-20", "--registry", registry)
    assert result.exit_code == 0 and "spider9-a now holds:" in result.output and "d40" in result.output
    assert list(held(robotd)) == ["d40"]
