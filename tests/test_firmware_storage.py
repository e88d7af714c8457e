"""Atomic files survive kill -9 at any instant: the file is always the old or the new version, whole."""

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time

from robotctl.core.files import remove_stale_temporaries, write_atomic

WRITER = """
import json, sys, hashlib
from robotctl.core.files import write_atomic
path = sys.argv[1]
version = 0
while True:
    version += 1
    body = ("x" * 200000 + str(version))  # large enough that a write takes a while
    doc = {"version": version, "body": body, "sha256": hashlib.sha256(body.encode()).hexdigest()}
    write_atomic(path, json.dumps(doc).encode())
    print(version, flush=True)
"""


def valid(path) -> int:
    doc = json.loads(path.read_text())
    assert hashlib.sha256(doc["body"].encode()).hexdigest() == doc["sha256"]
    return doc["version"]


def test_write_atomic_replaces_the_whole_file(tmp_path):
    path = tmp_path / "controller.json"
    write_atomic(path, b"old")
    write_atomic(path, b"new")
    assert path.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["controller.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "calibration.json"
    write_atomic(path, b"old")

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    try:
        write_atomic(path, b"new")
    except OSError:
        pass
    monkeypatch.undo()
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.json"]


def test_kill_9_at_random_moments_never_leaves_a_broken_file(tmp_path):
    path = tmp_path / "controller.json"
    write_atomic(path, json.dumps({"version": 0, "body": "", "sha256": hashlib.sha256(b"").hexdigest()}).encode())
    rng = random.Random(7)
    seen = 0
    for attempt in range(50):
        writer = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        writer.stdout.readline()  # it has started writing
        time.sleep(rng.uniform(0.0, 0.05))
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        version = valid(path)  # whole and consistent, whatever the moment of the kill
        assert version >= 1
        seen = max(seen, version)
        remove_stale_temporaries(tmp_path)
        assert [p.name for p in tmp_path.iterdir()] == ["controller.json"]
    assert seen > 1
