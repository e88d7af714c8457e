"""The `robotctl` command line, through click's CliRunner."""

import json
import math
from xml.etree import ElementTree as ET

import cv2
import pytest
from click.testing import CliRunner

from robotctl.core.controller import load_controller
from robotctl.host.cli import cli

TABLE_2 = {
    "spider9": 18,
    "spider13": 26,
    "spider17": 34,
    "gecko7": 13,
    "gecko12": 23,
    "gecko17": 33,
    "babyA": 16,
    "babyB": 22,
    "babyC": 32,
}


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_robots_json_lists_the_suite_with_table_2_counts():
    result = run("robots", "--json")
    assert result.exit_code == 0
    rows = json.loads(result.output)
    assert {r["name"]: r["weights"] for r in rows} == TABLE_2
    spider9 = next(r for r in rows if r["name"] == "spider9")
    assert (spider9["hinges"], spider9["couplings"], spider9["bricks"]) == (8, 10, 8)
    assert spider9["mass_kg"] == pytest.approx(0.25 + 8 * 0.089 + 8 * 0.030)


def test_robots_table_uses_the_paper_era_masses_on_request():
    result = run("robots", "--modules", "revolve2019")
    assert result.exit_code == 0
    assert "spider9" in result.output and "0.257" in result.output


def test_inspect_json_is_the_documented_object(tmp_path):
    urdf = tmp_path / "gecko7.urdf"
    result = run("inspect", "gecko7", "--json", "--urdf", urdf)
    assert result.exit_code == 0
    info = json.loads(result.output)
    assert info["schema"] == "robotctl/inspect" and info["version"] == 1
    assert info["counts"] == {"modules": 13, "bricks": 6, "hinges": 6, "couplings": 7, "weights": 13}
    assert len(info["hinges"]) == 6 and len(info["couplings"]) == 7 and len(info["weights"]) == 13
    assert {h["joint"] for h in info["hinges"]} <= {"yaw", "pitch"}
    assert info["weights"][0]["name"].startswith("osc:") and info["weights"][-1]["name"].startswith("coupling:")
    robot = ET.parse(urdf).getroot()
    assert len(robot.findall("joint")) == 6


def test_inspect_a_yaml_path_and_a_bad_one(tmp_path):
    good = tmp_path / "tiny.yaml"
    good.write_text("body:\n  id: C\n  type: Core\n  children:\n    1:\n      id: H\n      type: ActiveHinge\n")
    result = run("inspect", good)
    assert result.exit_code == 0 and "H" in result.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("body:\n  id: C\n  type: Core\n  children:\n    1:\n      id: H\n      type: Wheel\n")
    result = CliRunner().invoke(cli, ["inspect", str(bad)])
    assert result.exit_code == 1
    assert "bad.yaml" in result.output and "'H'" in result.output and "Wheel" in result.output
    assert "Traceback" not in result.output


def test_controller_new_random_is_reproducible(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert run("controller", "new", "spider9", "--direction", -20, "--random", "--seed", 4, "-o", a).exit_code == 0
    assert run("controller", "new", "spider9", "--direction", -20, "--random", "--seed", 4, "-o", b).exit_code == 0
    ca, cb = load_controller(a), load_controller(b)
    assert list(ca.weights) == list(cb.weights)
    assert ca.direction_deg == -20.0 and ca.provenance["learner"] == "random" and ca.provenance["seed"] == 4
    assert ca.amplitude_rad == pytest.approx(math.radians(60))
    assert max(abs(ca.weights)) <= 1.5


def test_controller_new_with_weights_in_layout_order(tmp_path):
    out = tmp_path / "w.json"
    weights = ",".join(str(0.1 * k - 0.6) for k in range(13))
    assert (
        run(
            "controller", "new", "gecko7", "--direction", 0, "--weights", weights, "--modules", "revolve2019", "-o", out
        ).exit_code
        == 0
    )
    c = load_controller(out)
    assert c.weights[0] == pytest.approx(-0.6) and c.weights[12] == pytest.approx(0.6)
    assert c.amplitude_rad == pytest.approx(math.radians(45))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--random"], "needs --seed"),
        (["--random", "--seed", "1", "--weights", "1,2"], "exactly one"),
        ([], "exactly one"),
        (["--weights", "0.1,0.2"], "expected 18 weights"),
        (["--weights", "0.1,abc"], "not a comma-separated list"),
        (["--weights", ",".join(["2.0"] * 18)], "outside the allowed range"),
    ],
)
def test_controller_new_refuses_bad_input_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "c.json"
    result = CliRunner().invoke(cli, ["controller", "new", "spider9", "--direction", "0", *args, "-o", str(out)])
    assert (
        result.exit_code == 2
        if "exactly one" in message or "seed" in message or "comma" in message
        else result.exit_code == 1
    )
    assert message in result.output
    assert not out.exists()


def test_fitness_of_a_csv(tmp_path):
    csv = tmp_path / "straight.csv"
    csv.write_text("t,x,y\n" + "".join(f"{t},{t / 60},0\n" for t in range(61)))
    result = run("fitness", csv, "--direction", 0, "--json")
    assert result.exit_code == 0
    data = json.loads(result.output)
    assert data["fitness"] == pytest.approx(1.0, abs=1e-6)
    assert data["speed_m_per_min"] == pytest.approx(1.0)
    rotated = run("fitness", csv, "--direction", -90, "--heading", 90, "--json")
    assert json.loads(rotated.output)["fitness"] == pytest.approx(1.0, abs=1e-6)
    text = run("fitness", csv, "--direction", 0)
    assert "fitness    1.0000" in text.output


def test_fitness_of_a_bad_csv(tmp_path):
    csv = tmp_path / "bad.csv"
    csv.write_text("t,x,y\n0,0,0\n1,zero,0\n")
    result = CliRunner().invoke(cli, ["fitness", str(csv), "--direction", "0"])
    assert result.exit_code == 1
    assert "bad.csv" in result.output and "line 3" in result.output and "'x'" in result.output


def test_sim_eval_json_and_video(tmp_path):
    controller = tmp_path / "c.json"
    run("controller", "new", "spider9", "--direction", 20, "--random", "--seed", 2, "-o", controller)
    video = tmp_path / "run.mp4"
    result = CliRunner().invoke(
        cli, ["sim", "eval", "spider9", str(controller), "--duration", "2", "--json", "--video", str(video)]
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert {"fitness", "speed_m_per_min", "deviation_deg", "trajectory"} <= set(data)
    assert data["direction_deg"] == 20.0
    assert len(data["trajectory"]) == 101 and len(data["trajectory"][0]) == 4
    capture = cv2.VideoCapture(str(video))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = capture.read()
    assert ok and frame.shape == (480, 640, 3)  # the chase view
    assert frames == 26  # 2 s at 12.5 frames per second, both ends included


def test_sim_eval_gif_and_a_mismatched_controller(tmp_path):
    controller = tmp_path / "g.json"
    run("controller", "new", "gecko7", "--direction", 0, "--random", "--seed", 2, "-o", controller)
    result = CliRunner().invoke(cli, ["sim", "eval", "spider9", str(controller), "--duration", "1"])
    assert result.exit_code == 1 and "gecko7" in result.output and "spider9" in result.output
    gif = tmp_path / "run.gif"
    result = CliRunner().invoke(cli, ["sim", "eval", "gecko7", str(controller), "--duration", "1", "--video", str(gif)])
    assert result.exit_code == 0, result.output
    assert gif.read_bytes()[:6] == b"GIF89a"
