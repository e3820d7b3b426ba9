"""`gcs-assign run` for a newcomer: careless arguments are one line and exit 2 before any slow work; the link is
watched for silence; several --connect URLs reach the Link; live console lines, silenced by --quiet."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest

from gcs_assign import console, provision
from gcs_assign.cli import main
from gcs_assign.console import ConsolePrinter, SilenceWatch, format_event
from gcs_assign.mavlink import link as link_module
from gcs_assign.station import Station

pytestmark = pytest.mark.timeout(60)
REAL_LINK = link_module.Link


class SlowWorkReachedError(Exception):
    """Raised by the stand-in for policy loading: the command got past its cheap checks."""


@pytest.fixture
def no_slow_work(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[Any]:
    """Policy loading (seconds; minutes when it solves) replaced by a recorder that fails the command."""
    calls: list[Any] = []

    def obtain(mission: Any, policies_dir: Any = None, *a: Any, **kw: Any) -> Any:
        calls.append(mission)
        raise SlowWorkReachedError("policy loading reached")

    monkeypatch.setattr(provision, "obtain_policies", obtain)
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", str(tmp_path / "state"))
    return calls


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("gcs-assign run: error: ")
    return err.strip()


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--connect", "udpin:0.0.0.0:99999"], "port 99999 is out of range"),
        (["--connect", "tcp:127.0.0.1:70000"], "out of range"),
        (["--connect", "tcp::5760"], "needs a host"),
        (["--connect", "udpout:127.0.0.1:0"], "out of range (1..65535)"),
        (["--connect", "nonsense:1:2"], "unknown link type"),
        (["--connect", "udpin:127.0.0.1:0", "--connect", "udpin:127.0.0.1:x"], "expected udpin:HOST:PORT"),
        (["--connect", "udpin:127.0.0.1:0", "--rrd", "/proc/x.rrd"], "--rrd /proc/x.rrd: cannot write"),
        (["--connect", "udpin:127.0.0.1:0", "--rrd", "/nonexistent-dir/x.rrd"], "does not exist"),
        (["--connect", "udpin:127.0.0.1:0", "--journal", "/proc/j.sqlite"], "--journal /proc/j.sqlite: cannot write"),
        (["--connect", "udpin:127.0.0.1:0", "--control", "127.0.0.1:99999"], "out of range"),
        (["--connect", "udpin:127.0.0.1:0", "--require-signing"], "--require-signing needs --signing-key"),
    ],
)
def test_careless_arguments_fail_before_policies(
    args: list[str], expect: str, no_slow_work: list[Any], capsys: pytest.CaptureFixture[str]
) -> None:
    line = _one_line_exit_2(capsys, ["run", *args, "--duration", "0"])
    assert expect in line
    assert no_slow_work == []  # never got to load (or solve) the policies


def test_unwritable_control_file_and_taken_control_port_fail_first(
    no_slow_work: list[Any], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", "/proc/gcs-assign-nope")
    line = _one_line_exit_2(capsys, ["run", "--connect", "udpin:127.0.0.1:0", "--duration", "0"])
    assert "control file" in line and "--control off" in line
    monkeypatch.delenv("GCS_ASSIGN_STATE_DIR")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        line = _one_line_exit_2(
            capsys, ["run", "--connect", "udpin:127.0.0.1:0", "--control", f"127.0.0.1:{port}", "--duration", "0"]
        )
    assert f"--control 127.0.0.1:{port}: cannot listen there" in line
    assert no_slow_work == []


def test_serial_without_pyserial_names_the_extra(
    no_slow_work: list[Any], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "serial" else real(name, *a))
    line = _one_line_exit_2(capsys, ["run", "--connect", "/dev/ttyUSB0,57600", "--duration", "0"])
    assert "pip install 'gcs-assign[serial]'" in line
    assert no_slow_work == []


def test_good_arguments_do_reach_the_policies(no_slow_work: list[Any]) -> None:
    with pytest.raises(SlowWorkReachedError):  # the checks above are not simply refusing everything
        main(["run", "--connect", "udpin:127.0.0.1:0", "--control", "off", "--duration", "0"])
    assert len(no_slow_work) == 1


def test_connect_urls_go_to_the_link_as_a_list(
    no_slow_work: list[Any], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[Any] = []

    def fake_link(target: Any, **kw: Any) -> Any:
        seen.append(target)
        raise link_module.LinkError("stand-in link")

    monkeypatch.setattr(link_module, "Link", fake_link)
    assert main(["run", "--connect", "udpin:127.0.0.1:0", "--connect", "tcp:127.0.0.1:5760", "--duration", "0"]) == 2
    assert main(["run", "--connect", "udpin:127.0.0.1:0", "--duration", "0"]) == 2
    assert seen == [["udpin:127.0.0.1:0", "tcp:127.0.0.1:5760"], ["udpin:127.0.0.1:0"]]
    assert "stand-in link" in capsys.readouterr().err
    assert no_slow_work == []  # the link is opened before the policies


def test_silence_watch_warns_once_then_notes_the_first_vehicle() -> None:
    watch = SilenceWatch(["udpin:0.0.0.0:14550"], started=100.0, window_s=10.0)
    assert watch.check(105.0, 0) == []
    [line] = watch.check(110.0, 0)
    assert "nothing heard on udpin:0.0.0.0:14550 in 10 s" in line and line.startswith("gcs-assign: warning:")
    assert watch.check(111.0, 0) == []  # once
    assert watch.check(125.0, 300, [1, 2]) == ["gcs-assign: vehicles 1, 2 heard after 25 s"]
    assert watch.check(130.0, 0) == []
    quiet = SilenceWatch(["udpin:0.0.0.0:14550"], started=0.0, window_s=10.0)
    assert quiet.check(3.0, 200, [1]) == [] and quiet.check(20.0, 200, [1]) == []  # heard in time: no warning


def test_silence_watch_names_what_was_heard_instead() -> None:
    details = {"received": 0, "rejected": {"unknown_sysid": 40, "unsigned": 0}, "sysids": [1, 2]}
    watch = SilenceWatch(["tcp:10.0.0.5:5760"], started=0.0, window_s=10.0, details=lambda: details)
    [line] = watch.check(10.0, 4000)
    assert "40 frames (4000 bytes) heard" in line and "sysids 1, 2" in line
    assert "unknown_sysid 40" in line and "sysids right" in line
    [tcp] = SilenceWatch(["tcp:10.0.0.5:5760"], started=0.0, window_s=10.0).check(10.0, 0)
    assert "is anything listening there" in tcp


def test_refused_tcp_link_warns_that_nothing_is_heard(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(provision, "obtain_policies", lambda *a, **kw: object())  # no decision without vehicles
    monkeypatch.setattr(console, "SILENCE_WARN_S", 0.5)
    with socket.socket() as s:  # a loopback port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["run", "--connect", f"tcp:127.0.0.1:{port}", "--control", "off", "--duration", "1.5"]) == 0
    err = capsys.readouterr().err
    assert f"nothing heard on tcp:127.0.0.1:{port}" in err and "is anything listening there" in err
    assert "stopped after 0 decisions" in err


def _decision(epoch: int = 3) -> dict[str, Any]:
    return {"sim": 42.0, "level": "INFO", "kind": "decision", "text": "d", "epoch": epoch, "trigger": "uav2:fault",
            "goals": [2, 2, 1], "assignment": [1, 0], "previous": [1, 2]}  # fmt: skip


def test_console_lines_for_each_event_kind() -> None:
    assert format_event(_decision()) == (
        "[t    42.0 s] decision 3 (uav2:fault): goals [2, 2, 1] -> assignment [1, 0] (was [1, 2])"
    )
    same = {**_decision(), "assignment": [1, 2]}
    assert format_event(same).endswith("assignment [1, 2] (unchanged)")
    ev = {"sim": 50.0, "level": "INFO", "kind": "goal", "goal": 1, "priority": "none", "reason": "achieved"}
    assert format_event(ev) == "[t    50.0 s] goal 1 achieved (priority now none)"
    ev = {"sim": 50.0, "kind": "goal", "goal": 2, "priority": "high", "reason": "operator"}
    assert format_event(ev).endswith("goal 2 -> high (operator)")
    ev = {"sim": 1.0, "kind": "upload_failed", "sysid": 2, "goal": 3, "result": "MAV_MISSION_DENIED"}
    assert format_event(ev).endswith("UAV 2: mission for goal 3 failed: MAV_MISSION_DENIED")
    assert "UAV 1 lost" in format_event({"sim": 1.0, "kind": "vehicle_lost", "sysid": 1})
    assert "UAV 1 back" in format_event({"sim": 1.0, "kind": "vehicle_back", "sysid": 1})
    assert "fault index 1 -> 10" in format_event({"sim": 1.0, "kind": "fault", "sysid": 2, "before": 1, "after": 10})
    assert format_event({"sim": 1.0, "level": "INFO", "kind": "info", "text": "uav1: mission uploaded"}) is None
    assert format_event({"sim": 1.0, "level": "WARN", "kind": "info", "text": "uav1: RTL refused"}).endswith(
        "WARN: uav1: RTL refused"
    )


def _run_with_one_event(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: Any, *extra: str) -> str:
    """`gcs-assign run` on an in-memory link whose station emits one decision event."""
    monkeypatch.setattr(provision, "obtain_policies", lambda *a, **kw: object())
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", str(tmp_path / "state"))
    monkeypatch.setattr(link_module, "Link", lambda target, **kw: REAL_LINK(transport=link_module.MemoryTransport(),
                                                                            **kw))  # fmt: skip

    def one_event(self: Station, until: Any = None, **kw: Any) -> None:
        self._event("INFO", "decision", kind="decision", **{k: v for k, v in _decision(1).items() if k not in (
            "sim", "level", "kind", "text")})  # fmt: skip

    monkeypatch.setattr(Station, "run", one_event)
    assert main(["run", "--connect", "udpin:127.0.0.1:0", "--duration", "0", *extra]) == 0
    return capsys.readouterr().err


def test_run_prints_live_lines_and_quiet_silences_them(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    loud = _run_with_one_event(monkeypatch, tmp_path, capsys)
    assert "decision 1 (uav2:fault): goals [2, 2, 1] -> assignment [1, 0]" in loud
    assert "control API http://127.0.0.1:" in loud
    quiet = _run_with_one_event(monkeypatch, tmp_path, capsys, "--quiet")
    assert "decision 1" not in quiet and "stopped after" in quiet


def test_console_printer_survives_a_closed_stream() -> None:
    import io

    stream = io.StringIO()
    printer = ConsolePrinter(stream, prefix="  ")
    printer(_decision())
    assert stream.getvalue().startswith("  [t    42.0 s] decision 3")
    stream.close()
    printer(_decision())  # a closed console must not stop the station
    assert printer.lines == 1


def test_bad_port_is_reported_before_the_heavy_imports(tmp_path: Path) -> None:
    # In a fresh process: the station's own imports (filterpy, pymavlink) take seconds on a busy machine.
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from gcs_assign.cli import main\n"
        "rc = main(['run', '--connect', 'udpin:0.0.0.0:99999'])\n"
        "print(rc, 'gcs_assign.station' in sys.modules, 'filterpy' in sys.modules, 'pymavlink' in sys.modules)\n"
    )
    env = dict(os.environ, GCS_ASSIGN_STATE_DIR=str(tmp_path / "state"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.stdout.split() == ["2", "False", "False", "False"], proc.stdout + proc.stderr
    assert "port 99999 is out of range" in proc.stderr


def test_console_lines_are_not_printed_twice_by_the_last_resort_log_handler() -> None:
    # In a fresh process (pytest installs log handlers of its own): a station warning reaches the console once,
    # as the printer's line, not also as Python's bare last-resort "text" line.
    import subprocess
    import sys

    code = (
        "import logging\n"
        "from gcs_assign.console import ConsolePrinter\n"
        "p = ConsolePrinter()\n"
        "logging.getLogger('gcs_assign.station').warning('uav1: PreArm: Need Position Estimate')\n"
        "p({'sim': 1.0, 'level': 'WARN', 'kind': 'warning', 'text': 'uav1: PreArm: Need Position Estimate'})\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if "PreArm" in ln]
    assert len(lines) == 1 and lines[0].startswith("[t"), proc.stderr
