"""Operator control API: a small HTTP JSON server (127.0.0.1, bearer token for changes) and its client.

Endpoints and the status schema are documented in docs/control.md.
"""

from __future__ import annotations

import contextlib
import hmac
import http.client
import ipaddress
import json
import logging
import math
import os
import re
import secrets
import socket
import threading
from collections.abc import Callable, Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from typing import Any, Self
from urllib.parse import urlsplit

from gcs_assign.goals import PRIORITY_NAMES, PRIORITY_VALUES, parse_priority

__all__ = [
    "MAX_BODY_BYTES",
    "PRIORITY_NAMES",
    "PRIORITY_VALUES",
    "RUNTIME_FILE",
    "ControlClient",
    "ControlError",
    "ControlServer",
    "default_state_dir",
    "find_runtime_files",
    "normalise_url",
    "parse_priority",
    "read_runtime_file",
    "remove_runtime_file",
    "resolve_client",
    "runtime_file_name",
    "station_views",
    "validate_status",
    "write_runtime_file",
]

log = logging.getLogger(__name__)

MAX_BODY_BYTES = 64 * 1024
MAX_CONNECTIONS = 32
REQUEST_TIMEOUT_S = 5.0
DRAIN_LIMIT = 1024 * 1024
RUNTIME_FILE = "control.json"  # the single file of stations before per-address files; still read
RUNTIME_PREFIX = "control-"
REJECT_COUNTERS = ("unsigned", "bad_signature", "unknown_sysid", "malformed")
VEHICLE_FIELDS = ("soc", "range_flags", "fault_index", "available", "region", "assignment", "last_heartbeat_age_s")

StatusFn = Callable[[], dict[str, Any]]
GoalsFn = Callable[[], list[dict[str, Any]]]
SetGoalFn = Callable[[int, int], dict[str, Any]]
ChargedFn = Callable[[int], dict[str, Any]]


class ControlError(Exception):
    """A control API failure: one line for the user; `status` is the HTTP status when there was a reply."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


def _jsonable(value: Any) -> Any:
    """Make a callback's result strict JSON: NaN/inf -> null, tuples -> lists, unknown objects -> str."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item"):  # numpy scalars
        with contextlib.suppress(Exception):
            return _jsonable(value.item())
    return str(value)


def validate_status(status: Any) -> list[str]:
    """List what is wrong with a `GET /status` document against the schema in docs/control.md (empty: valid)."""
    problems: list[str] = []
    if not isinstance(status, Mapping):
        return ["status is not an object"]
    goals = status.get("goals")
    if not isinstance(goals, list):
        problems.append("goals: not a list")
    else:
        for i, goal in enumerate(goals):
            problems.extend(f"goals[{i}]: {p}" for p in _goal_problems(goal))
    vehicles = status.get("vehicles")
    if not isinstance(vehicles, Mapping):
        problems.append("vehicles: not an object")
    else:
        for key, vehicle in vehicles.items():
            if not str(key).isdigit():
                problems.append(f"vehicles: key {key!r} is not a sysid")
            if not isinstance(vehicle, Mapping):
                problems.append(f"vehicles[{key}]: not an object")
                continue
            problems.extend(f"vehicles[{key}]: missing {f}" for f in VEHICLE_FIELDS if f not in vehicle)
            soc = vehicle.get("soc")
            if soc is not None and not isinstance(soc, int | float):
                problems.append(f"vehicles[{key}]: soc is not a number")
            if "range_flags" in vehicle and not isinstance(vehicle["range_flags"], list):
                problems.append(f"vehicles[{key}]: range_flags is not a list")
            if "available" in vehicle and not isinstance(vehicle["available"], bool):
                problems.append(f"vehicles[{key}]: available is not a bool")
    link = status.get("link")
    if not isinstance(link, Mapping):
        problems.append("link: not an object")
    else:
        if not isinstance(link.get("received"), int):
            problems.append("link: received is not an integer")
        rejected = link.get("rejected")
        if not isinstance(rejected, Mapping):
            problems.append("link: rejected is not an object")
        else:
            problems.extend(
                f"link.rejected: {c} is not an integer" for c in REJECT_COUNTERS if not isinstance(rejected.get(c), int)
            )
    return problems


def _goal_problems(goal: Any) -> list[str]:
    if not isinstance(goal, Mapping):
        return ["not an object"]
    problems = []
    if not isinstance(goal.get("id"), int) or isinstance(goal.get("id"), bool):
        problems.append("id is not an integer")
    if goal.get("priority") not in PRIORITY_NAMES.values():
        problems.append("priority is not none/low/high")
    return problems


# -- runtime file -----------------------------------------------------------------------------------------


def default_state_dir() -> Path:
    """`$GCS_ASSIGN_STATE_DIR`, else `$XDG_RUNTIME_DIR/gcs-assign`, else `~/.cache/gcs-assign`."""
    if os.environ.get("GCS_ASSIGN_STATE_DIR"):
        return Path(os.environ["GCS_ASSIGN_STATE_DIR"])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "gcs-assign"
    return Path.home() / ".cache" / "gcs-assign"


def runtime_file_name(url: str) -> str:
    """The runtime file of the station serving `url`: `control-HOST-PORT.json` (one per control address)."""
    parts = urlsplit(normalise_url(url))
    host = (parts.hostname or "127.0.0.1").replace(":", "_")  # an IPv6 address stays one safe file name
    return f"{RUNTIME_PREFIX}{host}-{parts.port}.json"


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OSError:
        return False
    return True


def _prune_stale(folder: Path, keep: Path) -> None:
    """Remove the runtime files of stations that died without cleaning up (killed: their pid is gone), so that
    ephemeral-port files do not pile up and clients are not sent to dead addresses."""
    for path in folder.glob(f"{RUNTIME_PREFIX}*.json"):
        if path == keep:
            continue
        with contextlib.suppress(OSError, ValueError, AttributeError):
            pid = json.loads(path.read_text(encoding="utf-8")).get("pid")
            if isinstance(pid, int) and not isinstance(pid, bool) and not _pid_alive(pid):
                path.unlink()


def write_runtime_file(
    directory: str | Path, url: str, token: str, *, warn: Callable[[str], None] | None = None
) -> Path:
    """Atomically write this station's runtime file ({url, token, pid}, mode 0600, named by `runtime_file_name`)
    in `directory` (made 0700); return its path. If another live process holds that file, say so through `warn`
    (default: the log) and take it over. Files of stations whose process is gone are removed."""
    folder = Path(directory)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    target = folder / runtime_file_name(url)
    with contextlib.suppress(OSError, ValueError, AttributeError):
        held = json.loads(target.read_text(encoding="utf-8"))
        pid = held.get("pid")
        if pid != os.getpid() and _pid_alive(pid):
            (warn or log.warning)(
                f"{target} is held by another live process (pid {pid}, {held.get('url')}): taking it over; "
                "`gcs-assign status` now reaches this station"
            )
    _prune_stale(folder, keep=target)
    tmp = folder / f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump({"url": url, "token": token, "pid": os.getpid()}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return target


def _load_runtime(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ControlError(f"no running station found ({path} does not exist); is `gcs-assign run` running?") from None
    except (OSError, ValueError) as exc:
        raise ControlError(f"{path}: unreadable station runtime file ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("url"), str) or not isinstance(data.get("token"), str):
        raise ControlError(f"{path}: malformed station runtime file (needs url and token)")
    return data


def find_runtime_files(directory: str | Path) -> list[Path]:
    """The station runtime files in `directory`: `control-*.json`, and an old single `control.json`."""
    folder = Path(directory)
    found = sorted(folder.glob(f"{RUNTIME_PREFIX}*.json")) if folder.is_dir() else []
    legacy = folder / RUNTIME_FILE
    return [*found, legacy] if legacy.is_file() else found


def read_runtime_file(directory: str | Path, url: str | None = None) -> dict[str, Any]:
    """Read a station's runtime file from `directory`: {"url", "token", "pid"}; with `url`, that station's file;
    without, the only live station's (ControlError if none, or several: then --control picks one)."""
    folder = Path(directory)
    if url is not None:
        return _load_runtime(folder / runtime_file_name(url))
    files = find_runtime_files(folder)
    if not files:
        pattern = folder / f"{RUNTIME_PREFIX}HOST-PORT.json"
        raise ControlError(f"no running station found (no {pattern}); is `gcs-assign run` running?")
    if len(files) == 1:
        return _load_runtime(files[0])
    infos = []
    for path in files:
        with contextlib.suppress(ControlError):
            infos.append(_load_runtime(path))
    live = [i for i in infos if _pid_alive(i.get("pid"))]
    if len(live) == 1:
        return live[0]
    if not live and infos:
        return infos[-1]
    if not live:
        return _load_runtime(files[0])  # the reason the first is unreadable
    urls = ", ".join(sorted(str(i["url"]) for i in live))
    raise ControlError(f"{len(live)} stations are running ({urls}): choose one with --control HOST:PORT")


def remove_runtime_file(directory: str | Path, url: str | None = None) -> None:
    """Remove the station's runtime file at shutdown (with `url`: only if it still names `url` and this process)."""
    folder = Path(directory)
    paths = [folder / runtime_file_name(url)] if url is not None else find_runtime_files(folder)
    for path in paths:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            data = json.loads(path.read_text(encoding="utf-8"))
            if url is not None and data.get("url") != url:
                continue
            if url is not None and data.get("pid") not in (None, os.getpid()):
                continue  # another station took this address's file over (and warned): it is theirs now
            path.unlink()


# -- server -----------------------------------------------------------------------------------------------

_GOAL_ROUTE = re.compile(r"^/goals/([^/]+)$")
_CHARGED_ROUTE = re.compile(r"^/vehicles/([^/]+)/charged$")


class _HttpError(Exception):
    def __init__(self, status: int, message: str, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.headers = dict(headers or {})


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 64
    control: ControlServer

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler], family: int) -> None:
        self.address_family = family
        super().__init__(address, handler)
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)

    def process_request(self, request: Any, client_address: Any) -> None:
        """Refuse a connection beyond MAX_CONNECTIONS at once (503) instead of spawning without bound."""
        if not self._slots.acquire(blocking=False):
            with contextlib.suppress(OSError):
                request.sendall(b"HTTP/1.0 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def handle_error(self, request: Any, client_address: Any) -> None:
        log.debug("control API: error on a connection from %s", client_address, exc_info=True)


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    server_version = "gcs-assign-control/1"
    sys_version = ""
    protocol_version = "HTTP/1.0"
    timeout = REQUEST_TIMEOUT_S

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("control API %s: " + format, self.address_string(), *args)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """Errors raised by the HTTP parser itself (bad request line, unknown method) as JSON too."""
        self.close_connection = True
        text = message or self.responses.get(code, ("error",))[0]
        self._reply(code, {"error": text, "status": code})

    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_PUT(self) -> None:
        self._dispatch("PUT")

    def do_POST(self) -> None:
        self._dispatch("POST")

    def do_DELETE(self) -> None:
        self._dispatch("DELETE")

    def do_PATCH(self) -> None:
        self._dispatch("PATCH")

    def do_HEAD(self) -> None:
        self._dispatch("HEAD")

    def _dispatch(self, method: str) -> None:
        try:
            status, body = self._route(method)
            self._reply(status, body)
        except _HttpError as err:
            self._reply(err.status, {"error": err.message, "status": err.status}, err.headers)
        except (TimeoutError, ConnectionError):
            self.close_connection = True
        except Exception as exc:  # never let a request take the station down
            log.exception("control API: unexpected error")
            self._reply(500, {"error": f"internal error: {type(exc).__name__}: {exc}", "status": 500})

    def _reply(self, status: int, body: Any, headers: Mapping[str, str] | None = None) -> None:
        data = (json.dumps(_jsonable(body), allow_nan=False) + "\n").encode()
        self._drain()
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for key, value in (headers or {}).items():
                self.send_header(key, value)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(data)
        except OSError:
            self.close_connection = True

    def _route(self, method: str) -> tuple[int, Any]:
        control = self.server.control
        self._check_host(control)
        path = urlsplit(self.path).path
        if len(path) > 1:
            path = path.rstrip("/")
        if path == "/status":
            allowed, route = ("GET", "HEAD"), "status"
        elif path == "/goals":
            allowed, route = ("GET", "HEAD"), "goals"
        elif match := _GOAL_ROUTE.match(path):
            allowed, route = ("GET", "HEAD", "PUT"), "goal"
        elif (match := _CHARGED_ROUTE.match(path)) and control._mark_charged is not None:
            allowed, route = ("POST",), "charged"
        else:
            raise _HttpError(
                404,
                f"no such endpoint: {path} "
                "(try GET /status, GET /goals, PUT /goals/<j>, POST /vehicles/<sysid>/charged)",
            )
        if method not in allowed:
            raise _HttpError(405, f"{method} not allowed on {path}", {"Allow": ", ".join(allowed)})
        raw = self._read_body() if method == "PUT" else b""
        if method in ("PUT", "POST") or control.require_token_for_reads:
            self._check_token(control.token)
        if route == "charged":
            text = match.group(1)
            if not text.isdigit() or not 1 <= int(text) <= 255:
                raise _HttpError(404, f"unknown vehicle {text!r}: a sysid is 1..255")
            return 200, control._call("mark_charged", control._mark_charged, int(text))
        if route == "status":
            return 200, control._call("get_status", control._get_status)
        goals = control._call("get_goals", control._get_goals)
        if route == "goals":
            return 200, {"goals": goals}
        goal_id = self._goal_id(match.group(1), goals)
        if method == "PUT":
            priority = self._read_priority(raw)
            return 200, control._call("set_goal", control._set_goal, goal_id, priority)
        return 200, next(g for g in goals if isinstance(g, Mapping) and g.get("id") == goal_id)

    def _check_host(self, control: ControlServer) -> None:
        """Against DNS rebinding: on a loopback bind, only accept Host headers that name the loopback."""
        if not control.loopback:
            return
        host = (self.headers.get("Host") or "").strip().lower()
        if not host:
            return
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if name.strip("[]") not in ("127.0.0.1", "localhost", "::1") and not name.startswith("127."):
            raise _HttpError(403, f"host {host!r} not allowed: the control API answers on loopback names only")

    def _check_token(self, token: str) -> None:
        header = self.headers.get("Authorization")
        if not header:
            raise _HttpError(401, "missing token: send 'Authorization: Bearer <token>'", {"WWW-Authenticate": "Bearer"})
        scheme, _, given = header.strip().partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(given.strip().encode(), token.encode()):
            raise _HttpError(403, "wrong token", {"WWW-Authenticate": 'Bearer error="invalid_token"'})

    @staticmethod
    def _goal_id(text: str, goals: Any) -> int:
        if not isinstance(goals, list):
            raise _HttpError(500, "internal error: get_goals did not return a list")
        known = {g.get("id") for g in goals if isinstance(g, Mapping)}
        if not text.isdigit() or int(text) not in known:
            ids = ", ".join(str(i) for i in sorted(k for k in known if isinstance(k, int)))
            raise _HttpError(404, f"unknown goal {text!r} (goals: {ids or 'none'})")
        return int(text)

    def _content_length(self) -> int:
        if self.headers.get("Transfer-Encoding"):
            raise _HttpError(411, "chunked bodies are not supported: send Content-Length")
        length_text = self.headers.get("Content-Length")
        if length_text is None:
            raise _HttpError(411, "missing Content-Length")
        if not length_text.strip().isdigit():
            raise _HttpError(400, f"bad Content-Length {length_text!r}")
        return int(length_text)

    def _read_body(self) -> bytes:
        """Read the request body (at most MAX_BODY_BYTES; 411/413/400 otherwise)."""
        length = self._content_length()
        if length > MAX_BODY_BYTES:
            raise _HttpError(413, f"body too large: {length} bytes (limit {MAX_BODY_BYTES})")
        raw = self.rfile.read(length)
        self._body_done = True
        if len(raw) < length:
            raise _HttpError(400, "body shorter than Content-Length")
        return raw

    def _drain(self) -> None:
        """Discard an unread body (up to DRAIN_LIMIT) so that closing does not reset the connection under the reply."""
        if getattr(self, "_body_done", False) or self.command in (None, "GET", "HEAD"):
            return
        self._body_done = True
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            return
        if 0 < length <= DRAIN_LIMIT:
            with contextlib.suppress(OSError):
                self.connection.settimeout(1.0)
                while length > 0:
                    chunk = self.rfile.read(min(length, 65536))
                    if not chunk:
                        break
                    length -= len(chunk)
        else:
            self.close_connection = True

    def _read_priority(self, raw: bytes) -> int:
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise _HttpError(400, f"bad JSON body: {exc}") from None
        if not isinstance(body, dict) or "priority" not in body:
            raise _HttpError(400, 'body must be a JSON object like {"priority": "high"}')
        extra = sorted(set(body) - {"priority"})
        if extra:
            raise _HttpError(400, f"unknown field(s): {', '.join(extra)}")
        try:
            return parse_priority(body["priority"])
        except ValueError as exc:
            raise _HttpError(400, str(exc)) from None


class ControlServer:
    """The station's HTTP JSON control API on a daemon thread; the callbacks supply and change the state.

    `set_goal(j, priority)` returns the updated goal; it may raise LookupError (-> 404) or ValueError (-> 400);
    any other exception becomes a 500 with its message and the server keeps serving. `mark_charged(sysid)`
    (optional) serves `POST /vehicles/{sysid}/charged` (token needed), with the same error mapping.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        token: str | None = None,
        get_status: StatusFn,
        get_goals: GoalsFn,
        set_goal: SetGoalFn,
        mark_charged: ChargedFn | None = None,
        require_token_for_reads: bool | None = None,
    ) -> None:
        self.host = host
        self.port = int(port)
        self.token = token or secrets.token_urlsafe(32)
        self._get_status = get_status
        self._get_goals = get_goals
        self._set_goal = set_goal
        self._mark_charged = mark_charged
        self.loopback = _is_loopback(host)
        # Reads are open on loopback (read-only, local users); elsewhere they need the token too.
        self.require_token_for_reads = (
            (not self.loopback) if require_token_for_reads is None else require_token_for_reads
        )
        self._httpd: _Server | None = None
        self._thread: threading.Thread | None = None
        self._state_lock = threading.Lock()

    def _call(self, name: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a callback; map LookupError -> 404, ValueError -> 400, anything else -> 500."""
        try:
            return fn(*args)
        except LookupError as exc:
            raise _HttpError(404, f"{name}: {exc}") from None
        except ValueError as exc:
            raise _HttpError(400, f"{name}: {exc}") from None
        except Exception as exc:
            log.exception("control API: callback %s failed", name)
            raise _HttpError(500, f"internal error in {name}: {type(exc).__name__}: {exc}") from None

    def start(self) -> Self:
        """Bind and serve on a daemon thread; ControlError if the address cannot be bound."""
        with self._state_lock:
            if self._httpd is not None:
                return self
            family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            try:
                httpd = _Server((self.host, self.port), _Handler, family)
            except OSError as exc:
                raise ControlError(
                    f"cannot bind control API on {self.host}:{self.port}: {exc.strerror or exc}"
                ) from None
            httpd.control = self
            self._httpd = httpd
            self._thread = threading.Thread(
                target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, name="gcs-control", daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the socket (idempotent)."""
        with self._state_lock:
            httpd, thread = self._httpd, self._thread
            self._httpd = self._thread = None
        if httpd is not None:
            httpd.shutdown()
            httpd.server_close()
        if thread is not None:
            thread.join(timeout=5.0)

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) actually bound; RuntimeError before start()."""
        if self._httpd is None:
            raise RuntimeError("control server not started")
        host, port = self._httpd.server_address[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        """Base URL, e.g. http://127.0.0.1:8123."""
        host, port = self.address
        return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def _is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# -- station adapter --------------------------------------------------------------------------------------


def _with_goal_views(
    goals: list[dict[str, Any]], regions: Mapping[int, int], assigned: Mapping[int, list[int]]
) -> list[dict[str, Any]]:
    """Each goal plus `region` (the mission region it lies in) and `assigned` (sysids currently on it)."""
    return [{**g, "region": regions.get(g.get("id")), "assigned": assigned.get(g.get("id"), [])} for g in goals]


def station_views(station: Any) -> dict[str, Callable[..., Any]]:
    """The ControlServer callbacks for a Station: its status and goals as the operator views need them (each goal
    with its region and assigned vehicles, the station's own identity), set_goal, and mark_charged if it has one."""
    regions = {j: g.region for j, g in enumerate(station.mission.goals, start=1)}

    def assigned_now() -> dict[int, list[int]]:
        by_goal: dict[int, list[int]] = {}
        for slot in sorted(station.vehicles.values(), key=lambda s: s.sysid):
            j = station.assignment[slot.index]
            if j > 0:
                by_goal.setdefault(j, []).append(slot.sysid)
        return by_goal

    def get_status() -> dict[str, Any]:
        with station.lock:
            status = dict(station.status())
            by_goal = assigned_now()
        status["goals"] = _with_goal_views(status.get("goals") or [], regions, by_goal)
        link = getattr(station, "link", None)
        status.setdefault("station", {"sysid": getattr(link, "sysid", None), "compid": getattr(link, "compid", None)})
        return status

    def get_goals() -> list[dict[str, Any]]:
        with station.lock:
            return _with_goal_views(station.goal_list(), regions, assigned_now())

    def set_goal(j: int, priority: int) -> dict[str, Any]:
        goal = station.set_goal(j, priority)
        with station.lock:
            return _with_goal_views([goal], regions, assigned_now())[0]

    views: dict[str, Callable[..., Any]] = {"get_status": get_status, "get_goals": get_goals, "set_goal": set_goal}
    mark = getattr(station, "mark_charged", None)
    if callable(mark):
        views["mark_charged"] = mark
    return views


# -- client -----------------------------------------------------------------------------------------------


def normalise_url(address: str) -> str:
    """Accept `HOST:PORT`, `:PORT`, `PORT` or `http://HOST:PORT` and return `http://HOST:PORT`."""
    text = address.strip()
    if text.isdigit():
        text = f"127.0.0.1:{text}"
    if text.startswith(":"):
        text = f"127.0.0.1{text}"
    if "://" not in text:
        text = f"http://{text}"
    parts = urlsplit(text)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "http" or not parts.hostname or port is None:
        raise ControlError(f"bad control address {address!r}: expected HOST:PORT or http://HOST:PORT")
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"http://{host}:{port}"


class ControlClient:
    """Client of a station's control API (plain http.client, no proxies)."""

    def __init__(self, url: str, token: str | None = None, *, timeout: float = 5.0) -> None:
        self.url = normalise_url(url)
        self.token = token
        self.timeout = timeout
        parts = urlsplit(self.url)
        self._host = parts.hostname or "127.0.0.1"
        self._port = int(parts.port or 80)

    def request(self, method: str, path: str, body: Any = None) -> Any:
        """Send one request and return the decoded JSON reply; ControlError on any failure (one line)."""
        headers = {"Accept": "application/json"}
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        if self.token:  # harmless on reads, needed where reads require it
            headers["Authorization"] = f"Bearer {self.token}"
        conn = http.client.HTTPConnection(self._host, self._port, timeout=self.timeout)
        try:
            conn.request(method, path, body=data, headers=headers)
            resp = conn.getresponse()
            raw = resp.read()
        except ConnectionRefusedError:
            raise ControlError(
                f"no station control API at {self.url} (connection refused); is the station running?"
            ) from None
        except TimeoutError:
            raise ControlError(f"station control API at {self.url} did not answer within {self.timeout:g} s") from None
        except (OSError, http.client.HTTPException) as exc:
            raise ControlError(f"cannot talk to the station control API at {self.url}: {exc}") from None
        finally:
            conn.close()
        try:
            payload = json.loads(raw.decode("utf-8")) if raw else None
        except (UnicodeDecodeError, ValueError):
            payload = None
        if resp.status >= 400:
            message = payload.get("error") if isinstance(payload, dict) else None
            message = message or resp.reason or "error"
            if resp.status == 401:
                message += " (pass --token, or run on the station's machine so control.json is found)"
            raise ControlError(f"{method} {path}: HTTP {resp.status}: {message}", status=resp.status)
        if payload is None:
            raise ControlError(f"{method} {path}: the station's reply is not JSON")
        return payload

    def get_status(self) -> dict[str, Any]:
        """GET /status."""
        result = self.request("GET", "/status")
        if not isinstance(result, dict):
            raise ControlError("GET /status: the reply is not a JSON object")
        return result

    def get_goals(self) -> list[dict[str, Any]]:
        """GET /goals -> the list of goals."""
        result = self.request("GET", "/goals")
        goals = result.get("goals") if isinstance(result, dict) else None
        if not isinstance(goals, list):
            raise ControlError('GET /goals: the reply has no "goals" list')
        return goals

    def set_goal(self, j: int, priority: str | int) -> dict[str, Any]:
        """PUT /goals/{j} {"priority": ...} -> the updated goal."""
        result = self.request("PUT", f"/goals/{int(j)}", {"priority": priority})
        if not isinstance(result, dict):
            raise ControlError(f"PUT /goals/{j}: the reply is not a JSON object")
        return result

    def mark_charged(self, sysid: int) -> dict[str, Any]:
        """POST /vehicles/{sysid}/charged (the vehicle's battery swap is done) -> the station's answer."""
        result = self.request("POST", f"/vehicles/{int(sysid)}/charged", {})
        if not isinstance(result, dict):
            raise ControlError(f"POST /vehicles/{sysid}/charged: the reply is not a JSON object")
        return result


def resolve_client(
    control: str | None = None, token: str | None = None, *, state_dir: str | Path | None = None, timeout: float = 5.0
) -> ControlClient:
    """A client for the CLI: `control` (HOST:PORT) or the runtime file's URL; token from the argument,
    `$GCS_ASSIGN_TOKEN`, or the runtime file (when it names the same URL)."""
    folder = Path(state_dir) if state_dir is not None else default_state_dir()
    token = token or os.environ.get("GCS_ASSIGN_TOKEN") or None
    if control is None:
        info = read_runtime_file(folder)
        return ControlClient(info["url"], token or info["token"], timeout=timeout)
    url = normalise_url(control)
    if token is None:
        with contextlib.suppress(ControlError):
            info = read_runtime_file(folder, url)
            if normalise_url(info["url"]) == url:
                token = info["token"]
    return ControlClient(url, token, timeout=timeout)
