"""The control API: routes, token, 4xx on bad input, 500 on failing callbacks, and it keeps serving."""

from __future__ import annotations

import http.client
import json
import os
import socket
import stat
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from gcs_assign.control import (
    MAX_BODY_BYTES,
    PRIORITY_NAMES,
    ControlClient,
    ControlError,
    ControlServer,
    default_state_dir,
    normalise_url,
    parse_priority,
    read_runtime_file,
    remove_runtime_file,
    validate_status,
    write_runtime_file,
)

TOKEN = "test-token-123"


class FakeStation:
    """Thread-safe fake provider of the callbacks, with switches to make them fail. Its documents have the shape
    the real station sends through `station_views` (test_newcomer_status.py checks that against a real Station)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.goals = [
            {"id": 1, "priority": "high", "value": 2, "achieved": 0, "recurs_at": None, "region": 2, "assigned": [3]},
            {"id": 2, "priority": "low", "value": 1, "achieved": 0, "recurs_at": None, "region": 4, "assigned": []},
            {"id": 3, "priority": "none", "value": 0, "achieved": 1, "recurs_at": None, "region": 5, "assigned": []},
        ]
        self.fail_status: Exception | None = None
        self.fail_set: Exception | None = None
        self.set_calls: list[tuple[int, int]] = []
        self.charged: list[int] = []

    def get_status(self) -> dict[str, Any]:
        if self.fail_status is not None:
            raise self.fail_status
        with self.lock:
            return {
                "station": {"sysid": 254, "compid": 191},
                "sim_time": 12.5,
                "epoch": 4,
                "assignment": [1, 0],
                "uploads": {"ok": 2, "failed": 1, "retried": 0},
                "goals": [dict(g) for g in self.goals],
                "vehicles": {
                    "3": {
                        "soc": 0.81,
                        "range_flags": [1, 1, 0],
                        "fault_index": 1,
                        "available": True,
                        "region": 2,
                        "assignment": 1,
                        "last_heartbeat_age_s": 0.4,
                        "preference": "goal1",
                        "mode": "AUTO",
                        "task": {"kind": "goal", "goal": 1},
                    },
                    "7": {
                        "soc": float("nan"),
                        "range_flags": [0, 0, 0],
                        "fault_index": 10,
                        "available": False,
                        "region": 0,
                        "assignment": 0,
                        "last_heartbeat_age_s": float("inf"),
                        "preference": "serv",
                        "mode": None,
                        "task": None,
                    },
                },
                "link": {
                    "received": 1234,
                    "rejected": {"unsigned": 0, "bad_signature": 1, "unknown_sysid": 2, "malformed": 3},
                },
            }

    def get_goals(self) -> list[dict[str, Any]]:
        with self.lock:
            return [dict(g) for g in self.goals]

    def set_goal(self, j: int, priority: int) -> dict[str, Any]:
        if self.fail_set is not None:
            raise self.fail_set
        with self.lock:
            self.set_calls.append((j, priority))
            goal = self.goals[j - 1]
            goal["priority"], goal["value"] = PRIORITY_NAMES[priority], priority
            return dict(goal)

    def mark_charged(self, sysid: int) -> dict[str, Any]:
        """As Station.mark_charged: KeyError for a sysid that is not in the mission."""
        if sysid not in (3, 7):
            raise KeyError(f"no vehicle {sysid} in this mission")
        with self.lock:
            self.charged.append(sysid)
        return {"sysid": sysid, "charged": True}


@pytest.fixture
def station() -> FakeStation:
    return FakeStation()


@pytest.fixture
def server(station: FakeStation) -> Iterator[ControlServer]:
    srv = ControlServer(
        token=TOKEN, get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal
    )
    with srv:
        yield srv


def raw(
    server: ControlServer, method: str, path: str, body: bytes | None = None, headers: dict[str, str] | None = None
) -> tuple[int, dict[str, str], Any]:
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        resp = conn.getresponse()
        data = resp.read()
    finally:
        conn.close()
    text = data.decode()
    assert "NaN" not in text and "Infinity" not in text
    return resp.status, dict(resp.getheaders()), (json.loads(text) if text else None)


def put(server: ControlServer, j: Any, body: Any, token: str | None = TOKEN) -> tuple[int, dict[str, str], Any]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    return raw(server, "PUT", f"/goals/{j}", data, headers)


def test_binds_loopback_ephemeral_port_and_generates_a_token(station: FakeStation) -> None:
    srv = ControlServer(get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal)
    with srv:
        host, port = srv.address
        assert host == "127.0.0.1" and port > 0
        assert srv.url == f"http://127.0.0.1:{port}"
        assert len(srv.token) >= 32
    other = ControlServer(get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal)
    assert other.token != srv.token
    assert other.require_token_for_reads is False
    exposed = ControlServer(
        "0.0.0.0", get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal
    )
    assert exposed.require_token_for_reads is True  # not started: only the policy is checked


def test_get_status_needs_no_token_and_matches_the_schema(server: ControlServer) -> None:
    status, headers, body = raw(server, "GET", "/status")
    assert status == 200 and headers["Content-Type"] == "application/json"
    assert validate_status(body) == []
    assert body["vehicles"]["7"]["soc"] is None  # NaN -> null: strict JSON
    assert body["vehicles"]["7"]["last_heartbeat_age_s"] is None
    assert body["link"]["rejected"]["malformed"] == 3


def test_get_goals_and_one_goal(server: ControlServer) -> None:
    status, _, body = raw(server, "GET", "/goals")
    assert status == 200 and [g["id"] for g in body["goals"]] == [1, 2, 3]
    status, _, body = raw(server, "GET", "/goals/2/")
    assert status == 200 and body["priority"] == "low"


def test_put_changes_priority_with_token(server: ControlServer, station: FakeStation) -> None:
    status, _, body = put(server, 2, {"priority": "high"})
    assert status == 200 and body["priority"] == "high"
    status, _, body = put(server, 1, {"priority": 0})
    assert status == 200 and body["priority"] == "none"
    status, _, body = put(server, 3, {"priority": "LOW"})
    assert status == 200
    assert station.set_calls == [(2, 2), (1, 0), (3, 1)]


def test_put_without_or_with_wrong_token_is_refused(server: ControlServer, station: FakeStation) -> None:
    status, headers, body = put(server, 2, {"priority": "high"}, token=None)
    assert status == 401 and "token" in body["error"] and headers.get("WWW-Authenticate", "").startswith("Bearer")
    status, _, body = put(server, 2, {"priority": "high"}, token="nope")
    assert status == 403 and body["error"] == "wrong token"
    status, _, _ = raw(server, "PUT", "/goals/2", b'{"priority": "high"}', {"Authorization": f"Basic {TOKEN}"})
    assert status == 403
    assert station.set_calls == []
    assert station.goals[1]["priority"] == "low"


@pytest.mark.parametrize(
    "body",
    [
        b"{not json",
        b"",
        b"\xff\xfe",
        b'"high"',
        b"[1]",
        b"{}",
        b'{"priority": "urgent"}',
        b'{"priority": 3}',
        b'{"priority": true}',
        b'{"priority": null}',
        b'{"priority": 1.5}',
        b'{"priority": "high", "x": 1}',
    ],
)
def test_put_bad_bodies_are_400(server: ControlServer, station: FakeStation, body: bytes) -> None:
    status, _, reply = put(server, 2, body)
    assert status == 400, reply
    assert reply["status"] == 400 and reply["error"]
    assert station.set_calls == []


def test_unknown_goal_route_and_method(server: ControlServer) -> None:
    for j in (0, 4, 99, "abc", "-1", "1.0"):
        status, _, body = put(server, j, {"priority": "high"})
        assert status == 404 and "unknown goal" in body["error"], (j, body)
    status, _, body = raw(server, "GET", "/goals/42")
    assert status == 404
    status, _, body = raw(server, "GET", "/nope")
    assert status == 404 and "no such endpoint" in body["error"]
    status, _, body = raw(server, "GET", "/goals/1/extra")
    assert status == 404
    status, headers, body = raw(server, "POST", "/status", b"{}", {"Content-Type": "application/json"})
    assert status == 405 and headers["Allow"] == "GET, HEAD"
    status, headers, _ = raw(server, "DELETE", "/goals/1")
    assert status == 405 and "PUT" in headers["Allow"]
    status, _, _ = raw(server, "PUT", "/goals", b"{}")
    assert status == 405


def test_body_limits(server: ControlServer, station: FakeStation) -> None:
    big = json.dumps({"priority": "high", "pad": "x" * (MAX_BODY_BYTES + 10)}).encode()
    status, _, body = put(server, 2, big)
    assert status == 413 and "too large" in body["error"]
    try:  # far beyond the limit: a 413 or a dropped connection, never a crash
        status, _, _ = put(server, 2, b" " * (8 * 1024 * 1024))
        assert status == 413
    except (ConnectionError, OSError):
        pass
    host, port = server.address
    with socket.create_connection((host, port), timeout=5) as s:  # no Content-Length
        s.sendall(f"PUT /goals/2 HTTP/1.0\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n\r\n".encode())
        assert s.recv(100).startswith(b"HTTP/1.0 411")
    assert station.set_calls == []
    assert raw(server, "GET", "/status")[0] == 200


def test_callback_errors_become_500_and_the_server_keeps_serving(server: ControlServer, station: FakeStation) -> None:
    station.fail_status = RuntimeError("estimator exploded")
    status, _, body = raw(server, "GET", "/status")
    assert status == 500 and "RuntimeError: estimator exploded" in body["error"]
    station.fail_status = None
    assert raw(server, "GET", "/status")[0] == 200
    station.fail_set = KeyError("unknown goal 2")
    assert put(server, 2, {"priority": "high"})[0] == 404
    station.fail_set = ValueError("goal 2 cannot be raised now")
    status, _, body = put(server, 2, {"priority": "high"})
    assert status == 400 and "cannot be raised" in body["error"]
    station.fail_set = ZeroDivisionError("boom")
    assert put(server, 2, {"priority": "high"})[0] == 500
    station.fail_set = None
    assert put(server, 2, {"priority": "high"})[0] == 200


def test_garbage_and_slow_clients_do_not_stop_the_server(server: ControlServer) -> None:
    host, port = server.address
    slow = socket.create_connection((host, port), timeout=5)
    slow.sendall(b"GET /sta")  # never finishes its request line
    with socket.create_connection((host, port), timeout=5) as s:
        s.sendall(b"\x00\xff garbage \r\n\r\n")
        assert b"error" in s.recv(200)  # an HTTP/0.9-style line gets a bare body, then the socket closes
    with socket.create_connection((host, port), timeout=5) as s:
        s.sendall(b"GET /status HTTP/9.9\r\n\r\n")
        assert b'"status": 505' in s.recv(200)
    with socket.create_connection((host, port), timeout=5) as s:
        s.sendall(b"BREW /status HTTP/1.0\r\n\r\n")
        assert s.recv(100).startswith(b"HTTP/1.0 501")
    assert raw(server, "GET", "/status")[0] == 200
    slow.close()


def test_dns_rebinding_host_is_refused(server: ControlServer) -> None:
    status, _, body = raw(server, "GET", "/status", headers={"Host": "evil.example:80"})
    assert status == 403 and "host" in body["error"]
    assert raw(server, "GET", "/status", headers={"Host": f"localhost:{server.address[1]}"})[0] == 200


def test_concurrent_requests(server: ControlServer, station: FakeStation) -> None:
    def job(i: int) -> int:
        if i % 3 == 0:
            return put(server, 1 + i % 3, {"priority": ["none", "low", "high"][i % 3]})[0]
        return raw(server, "GET", "/status" if i % 2 else "/goals")[0]

    with ThreadPoolExecutor(max_workers=16) as pool:
        codes = list(pool.map(job, range(120)))
    assert codes == [200] * 120
    assert len(station.set_calls) == 40


def test_token_for_reads_when_required(station: FakeStation) -> None:
    srv = ControlServer(
        token=TOKEN,
        get_status=station.get_status,
        get_goals=station.get_goals,
        set_goal=station.set_goal,
        require_token_for_reads=True,
    )
    with srv:
        assert raw(srv, "GET", "/status")[0] == 401
        assert raw(srv, "GET", "/status", headers={"Authorization": f"Bearer {TOKEN}"})[0] == 200
        assert ControlClient(srv.url, TOKEN).get_status()["epoch"] == 4


def test_client_round_trip_and_errors(server: ControlServer) -> None:
    client = ControlClient(server.url, TOKEN)
    assert validate_status(client.get_status()) == []
    assert [g["priority"] for g in client.get_goals()] == ["high", "low", "none"]
    assert client.set_goal(3, "high")["priority"] == "high"
    with pytest.raises(ControlError, match="HTTP 401") as exc:
        ControlClient(server.url).set_goal(3, "low")
    assert exc.value.status == 401
    with pytest.raises(ControlError, match="HTTP 403"):
        ControlClient(server.url, "bad").set_goal(3, "low")
    with pytest.raises(ControlError, match="HTTP 404"):
        client.set_goal(9, "low")
    with pytest.raises(ControlError, match="HTTP 400"):
        client.set_goal(1, "urgent")
    url = server.url
    server.stop()
    with pytest.raises(ControlError, match="connection refused"):
        ControlClient(url, TOKEN).get_status()


def test_start_on_a_busy_port_is_a_control_error(server: ControlServer, station: FakeStation) -> None:
    other = ControlServer(
        port=server.address[1], get_status=station.get_status, get_goals=station.get_goals, set_goal=station.set_goal
    )
    with pytest.raises(ControlError, match="cannot bind"):
        other.start()


def test_validate_status_finds_problems() -> None:
    assert validate_status([]) == ["status is not an object"]
    problems = validate_status(
        {
            "goals": [{"id": "1", "priority": "urgent"}],
            "vehicles": {"x": {"soc": "full"}},
            "link": {"received": 1, "rejected": {"unsigned": 0}},
        }
    )
    text = "\n".join(problems)
    for fragment in (
        "id is not an integer",
        "priority is not",
        "key 'x' is not a sysid",
        "missing fault_index",
        "soc is not a number",
        "bad_signature is not an integer",
    ):
        assert fragment in text


def test_parse_priority() -> None:
    assert [parse_priority(v) for v in ("none", "Low", " HIGH ", 0, 1, 2, "2")] == [0, 1, 2, 0, 1, 2, 2]
    for bad in (True, False, 3, -1, 1.0, "urgent", None, [1]):
        with pytest.raises(ValueError):
            parse_priority(bad)


def test_normalise_url() -> None:
    assert normalise_url("127.0.0.1:8123") == "http://127.0.0.1:8123"
    assert normalise_url(":8123") == normalise_url("8123") == "http://127.0.0.1:8123"
    assert normalise_url("http://localhost:9/") == "http://localhost:9"
    for bad in ("localhost", "https://h:1", "h:port", ""):
        with pytest.raises(ControlError):
            normalise_url(bad)


def test_runtime_file_round_trip_and_permissions(tmp_path: Path) -> None:
    folder = tmp_path / "state"
    path = write_runtime_file(folder, "http://127.0.0.1:5555", "tok")
    assert path.name == "control-127.0.0.1-5555.json"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    info = read_runtime_file(folder)
    assert info["url"] == "http://127.0.0.1:5555" and info["token"] == "tok" and info["pid"] == os.getpid()
    write_runtime_file(folder, "http://127.0.0.1:5555", "tok2")  # replaced atomically, no temp files left
    assert [p.name for p in folder.iterdir()] == ["control-127.0.0.1-5555.json"]
    assert read_runtime_file(folder)["token"] == "tok2"
    remove_runtime_file(folder, "http://127.0.0.1:6666")  # another station's address: this file is kept
    assert read_runtime_file(folder)["token"] == "tok2"
    remove_runtime_file(folder, "http://127.0.0.1:5555")
    with pytest.raises(ControlError, match="no running station"):
        read_runtime_file(folder)
    (folder / "control-127.0.0.1-1.json").write_text("{broken")
    with pytest.raises(ControlError, match="unreadable"):
        read_runtime_file(folder)
    (folder / "control-127.0.0.1-1.json").write_text('{"url": 5}')
    with pytest.raises(ControlError, match="malformed"):
        read_runtime_file(folder)


def test_default_state_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("GCS_ASSIGN_STATE_DIR", str(tmp_path / "override"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "xdg"))
    assert default_state_dir() == tmp_path / "override"
    monkeypatch.delenv("GCS_ASSIGN_STATE_DIR")
    assert default_state_dir() == tmp_path / "xdg" / "gcs-assign"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_state_dir() == tmp_path / "home" / ".cache" / "gcs-assign"


def test_connection_cap_answers_503_then_recovers(server: ControlServer) -> None:
    from gcs_assign.control import MAX_CONNECTIONS

    host, port = server.address
    hogs = []
    try:
        for _ in range(MAX_CONNECTIONS):
            s = socket.create_connection((host, port), timeout=5)
            s.sendall(b"GET /status HTTP/1.0\r\n")  # headers never finished
            hogs.append(s)
        deadline = time.monotonic() + 5
        while True:  # the server takes the hogs in order; wait until the cap is reached
            with socket.create_connection((host, port), timeout=5) as s:
                s.sendall(b"GET /status HTTP/1.0\r\n\r\n")
                reply = s.recv(100)
            if reply.startswith(b"HTTP/1.0 503") or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        assert reply.startswith(b"HTTP/1.0 503"), reply
    finally:
        for s in hogs:
            s.close()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            if raw(server, "GET", "/status")[0] == 200:
                break
        except (ConnectionError, OSError, http.client.HTTPException):
            pass
        time.sleep(0.02)
    assert raw(server, "GET", "/status")[0] == 200


def test_head_has_headers_only(server: ControlServer) -> None:
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request("HEAD", "/goals")
    resp = conn.getresponse()
    assert resp.status == 200 and int(resp.getheader("Content-Length")) > 0 and resp.read() == b""
    conn.close()
