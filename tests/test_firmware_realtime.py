"""Real time for robotd (`firmware/realtime.py`): each setting tried on its own, what is not permitted named
in the report and never raised; the gc pause of a trial undone even on an exception; the report reaches the
robot. Nothing here changes the test process's scheduling, cpus or memory locks: the real calls run in a
child process, the in-process tests replace them."""

import errno
import gc
import json
import logging
import os
import subprocess
import sys
import threading

import pytest
from support import free_port, robotd_config, start_robotd

from robotctl.core.contract import Hello
from robotctl.firmware import daemon, realtime
from robotctl.firmware.config import load_config
from robotctl.firmware.realtime import RealtimeConfig
from robotctl.host.robots.link import Link

CPUS = sorted(os.sched_getaffinity(0))


class FakeLinux:
    """os.sched_setscheduler, os.sched_setaffinity and mlockall replaced: what was asked, by which thread."""

    def __init__(
        self, monkeypatch, fifo_error: OSError | None = None, lock_refused: str | None = None, lock_errno: int = 0
    ):
        self.scheduled, self.pinned, self.locks = [], [], 0
        self.fifo_error, self.lock_errno = fifo_error, lock_errno
        monkeypatch.setattr(realtime, "_applied", None)
        monkeypatch.setattr(realtime, "_process_cpus", None)
        monkeypatch.setattr(os, "sched_setscheduler", self.setscheduler)
        monkeypatch.setattr(
            os, "sched_setaffinity", lambda pid, cpus: self.pinned.append((threading.get_ident(), set(cpus)))
        )
        monkeypatch.setattr(realtime, "_may_lock_memory", lambda: lock_refused)
        monkeypatch.setattr(realtime, "_mlockall", self.mlockall)

    def setscheduler(self, pid, policy, param):
        if self.fifo_error is not None:
            raise self.fifo_error
        self.scheduled.append((threading.get_ident(), pid, policy, param.sched_priority))

    def mlockall(self) -> int:
        self.locks += 1
        return self.lock_errno


def test_apply_on_this_machine_names_what_it_could_not_do_and_does_not_raise():
    """In a child process, for real: an impossible cpu is a fallback; SCHED_FIFO and mlockall are either in
    effect or named among the fallbacks; the calling thread keeps the normal scheduler (the probe thread had
    the FIFO); one INFO line per fallback."""
    code = (
        "import json, logging, os\n"
        "from robotctl.firmware import realtime\n"
        "logging.basicConfig(level=logging.INFO, format='%(levelname)s %(message)s')\n"
        "report = realtime.apply(realtime.RealtimeConfig(priority=10, cpu=4096))\n"
        "print(json.dumps({'report': report, 'policy': os.sched_getscheduler(0)}))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    out = json.loads(result.stdout)
    report, fallbacks = out["report"], out["report"]["fallbacks"]
    assert report["affinity"] is None and report["other_threads"] is None
    assert any(f.startswith("affinity: cpu 4096 is not one of this process's cpus") for f in fallbacks), fallbacks
    assert report["sched_fifo"] == 10 or any(f.startswith("sched_fifo: ") for f in fallbacks), report
    assert report["mlockall"] is True or any(f.startswith("mlockall: ") for f in fallbacks), report
    assert report["gc"] == "frozen"
    assert out["policy"] == os.SCHED_OTHER
    info = [line for line in result.stderr.splitlines() if line.startswith("INFO real time: ")]
    assert len(info) == len(fallbacks) + 1 and all(f in result.stderr for f in fallbacks), result.stderr


def test_permitted_sched_fifo_affinity_and_mlockall_are_reported(monkeypatch):
    linux = FakeLinux(monkeypatch)
    caller = threading.get_ident()
    report = realtime.apply(RealtimeConfig(priority=70, cpu=CPUS[-1]))
    assert report == {
        "sched_fifo": 70,
        "affinity": [CPUS[-1]],
        "other_threads": CPUS[:-1] or None,
        "mlockall": True,
        "gc": "frozen",
        "fallbacks": [],
    }
    [(thread, pid, policy, priority)] = linux.scheduled
    assert thread != caller and pid == 0 and policy == os.SCHED_FIFO and priority == 70  # on the probe thread only
    assert linux.pinned[0] == (thread, {CPUS[-1]})
    if len(CPUS) > 1:  # the caller, and the threads it starts later, off the trial's cpu
        assert linux.pinned[1] == (caller, set(CPUS[:-1]))
    assert linux.locks == 1


def test_not_permitted_is_a_fallback_and_one_info_line_each(monkeypatch, caplog):
    FakeLinux(
        monkeypatch,
        fifo_error=PermissionError(errno.EPERM, "Operation not permitted"),
        lock_refused="not permitted: RLIMIT_MEMLOCK is 8192 KiB and no CAP_IPC_LOCK",
    )
    with caplog.at_level(logging.INFO, logger="robotd"):
        report = realtime.apply(RealtimeConfig(priority=50, cpu=4096))
    assert report["sched_fifo"] is False and report["affinity"] is None and report["mlockall"] is False
    fallbacks = report["fallbacks"]
    assert fallbacks[0].startswith("sched_fifo: not permitted (EPERM): needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 50")
    assert fallbacks[1].startswith("affinity: cpu 4096 is not one of this process's cpus")
    assert fallbacks[2] == "mlockall: not permitted: RLIMIT_MEMLOCK is 8192 KiB and no CAP_IPC_LOCK"
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
    assert lines[:3] == [f"real time: {f}" for f in fallbacks]
    assert lines[3] == "real time: trials at normal scheduling on any cpu; memory not locked; gc off during trials"


def test_a_failing_mlockall_is_named_with_its_errno(monkeypatch):
    FakeLinux(monkeypatch, lock_errno=errno.ENOMEM)
    report = realtime.apply(RealtimeConfig(), log_now=False)
    assert report["mlockall"] is False and report["fallbacks"] == ["mlockall: failed (ENOMEM: Cannot allocate memory)"]


def test_what_is_turned_off_is_neither_tried_nor_a_fallback(monkeypatch):
    linux = FakeLinux(monkeypatch, fifo_error=PermissionError(errno.EPERM, "no"))
    report = realtime.apply(RealtimeConfig(priority=0, cpu=None, lock_memory=False, pause_gc=False), log_now=False)
    assert report == {
        "sched_fifo": False,
        "affinity": None,
        "other_threads": None,
        "mlockall": False,
        "gc": "normal",
        "fallbacks": [],
    }
    assert linux.scheduled == [] and linux.pinned == [] and linux.locks == 0


def test_the_trial_thread_gets_what_apply_was_given(monkeypatch):
    linux = FakeLinux(monkeypatch)
    assert realtime.apply_to_current_thread() == {
        "sched_fifo": False,
        "affinity": None,
        "fallbacks": [],
    }  # before apply()
    assert linux.scheduled == [] and linux.pinned == []
    realtime.apply(RealtimeConfig(priority=60, cpu=CPUS[0]), log_now=False)
    linux.scheduled.clear()
    linux.pinned.clear()
    replies = []
    trial = threading.Thread(target=lambda: replies.append((threading.get_ident(), realtime.apply_to_current_thread())))
    trial.start()
    trial.join()
    [(ident, reply)] = replies
    assert reply == {"sched_fifo": 60, "affinity": [CPUS[0]], "fallbacks": []}
    assert linux.scheduled == [(ident, 0, os.SCHED_FIFO, 60)] and linux.pinned == [(ident, {CPUS[0]})]


def test_trial_gc_pauses_collection_inside_and_restores_it_even_on_an_exception():
    assert gc.isenabled()
    try:
        with realtime.trial_gc(True):
            assert not gc.isenabled() and gc.get_freeze_count() > 0
        assert gc.isenabled() and gc.get_freeze_count() == 0
        with pytest.raises(RuntimeError, match="servo"):
            with realtime.trial_gc(True):
                assert not gc.isenabled()
                raise RuntimeError("servo bus lost")
        assert gc.isenabled() and gc.get_freeze_count() == 0
        gc.disable()  # a collector that was off stays off
        with realtime.trial_gc(True):
            pass
        assert not gc.isenabled() and gc.get_freeze_count() == 0
        gc.enable()
        with realtime.trial_gc(False):  # pause_gc = false
            assert gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
        gc.enable()


def test_trial_gc_follows_the_applied_pause_gc(monkeypatch):
    FakeLinux(monkeypatch)
    realtime.apply(RealtimeConfig(pause_gc=False), log_now=False)
    with realtime.trial_gc():
        assert gc.isenabled()
    realtime.apply(RealtimeConfig(pause_gc=True), log_now=False)
    with realtime.trial_gc():
        assert not gc.isenabled()
    assert gc.isenabled()


def test_the_daemon_hands_the_report_to_the_robot(tmp_path, monkeypatch):
    linux = FakeLinux(monkeypatch, fifo_error=PermissionError(errno.EPERM, "no"))
    text = (
        robotd_config(tmp_path, tcp_port=free_port(), token=None).read_text().replace("# cpu = 3", f"cpu = {CPUS[0]}")
    )
    (tmp_path / "robotd.toml").write_text(text)
    robot = daemon.make_robot(load_config(tmp_path / "robotd.toml"))
    try:
        assert (
            robot.realtime["sched_fifo"] is False
            and robot.realtime["affinity"] == [CPUS[0]]
            and robot.realtime["mlockall"] is True
        )
        assert robot.realtime["fallbacks"][0].startswith("sched_fifo: not permitted (EPERM)")
        assert realtime._applied == load_config(tmp_path / "robotd.toml").realtime and linux.locks == 1
    finally:
        robot.shutdown()


def test_robotd_logs_its_real_time_and_hello_reports_it(tmp_path):
    """The real daemon, real calls (cpu 4096 is a sure fallback); `hello` carries the report once the robot
    replies with it."""
    port = free_port()
    config = robotd_config(tmp_path, tcp_port=port, token=None)
    config.write_text(config.read_text().replace("# cpu = 3", "cpu = 4096"))
    process = start_robotd(config, tmp_path / "robotd.log")
    try:
        with Link(f"socket://127.0.0.1:{port}", timeout=10, retries=0) as host:
            hello = host.send(Hello())
    finally:
        process.terminate()
        process.wait(timeout=15)
    log = (tmp_path / "robotd.log").read_text()
    assert "real time: affinity: cpu 4096 is not one of this process's cpus" in log and "real time: trials at " in log
    assert hello.realtime["affinity"] is None
    assert any(f.startswith("affinity: cpu 4096") for f in hello.realtime["fallbacks"])
