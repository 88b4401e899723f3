"""The daemon's control socket: JSON lines over an AF_UNIX stream socket, on its own thread.

Protocol: the client writes one JSON object per line (a request, ``{"op": ...}``), the
server answers each with one JSON object per line, ``{"ok": true, ...}`` or
``{"ok": false, "error": {"kind": ..., "message": ...}}`` (see :func:`error_payload`).
A connection may carry several requests; the server closes it at EOF or after
:data:`IDLE_TIMEOUT_S` without a complete line. Requests are at most
:data:`MAX_REQUEST_BYTES` long (a job file's text travels inside the request).

The socket file is created with the site's ``control_socket.mode`` (the umask is narrowed
around ``bind`` so that it never exists with wider permissions, then ``chmod`` makes it
exact) and ``chown``-ed to ``control_socket.group`` when one is given: only the service's
user and group may talk to the daemon. A stale socket file left by a killed daemon is
replaced; a live one (another daemon answers) is an error.

The handler runs on this server's thread, one request at a time: it must be short and must
never wait on the tick thread. Nothing here is for use inside the tick.
"""

from __future__ import annotations

import contextlib
import grp
import json
import os
import socket
import stat
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Final

from daemon.config import ControlSocketConfig
from daemon.logs import get_logger
from daemon.socket_path import resolve_socket_path
from hilcore.errors import ConfigError, DaemonError, SmdobError

MAX_REQUEST_BYTES: Final = 1 << 20
IDLE_TIMEOUT_S: Final = 10.0
_ACCEPT_POLL_S: Final = 0.2
_BACKLOG: Final = 16

Request = dict[str, object]
Response = dict[str, object]
Handler = Callable[[Request], Response]


def error_payload(exc: BaseException) -> Response:
    """The ``{"ok": false, "error": ...}`` answer for ``exc``.

    ``kind`` is ``config`` (with ``file``, ``key``, ``value``, ``expected`` of the
    :class:`~hilcore.errors.ConfigError`), ``daemon`` (the daemon cannot do it now),
    ``request`` (malformed request), ``error`` (another :class:`SmdobError`) or
    ``internal`` (a bug; the message names the exception type).
    """
    error: dict[str, object]
    if isinstance(exc, ConfigError):
        value = exc.value
        try:
            json.dumps(value)
        except (TypeError, ValueError):
            value = repr(value)
        error = {
            "kind": "config",
            "message": str(exc),
            "file": exc.file,
            "key": exc.key,
            "value": value,
            "expected": exc.expected,
        }
    elif isinstance(exc, RequestError):
        error = {"kind": "request", "message": str(exc)}
    elif isinstance(exc, DaemonError):
        error = {"kind": "daemon", "message": str(exc)}
    elif isinstance(exc, SmdobError):
        error = {"kind": "error", "message": f"{type(exc).__name__}: {exc}"}
    else:
        error = {"kind": "internal", "message": f"{type(exc).__name__}: {exc}"}
    return {"ok": False, "error": error}


class RequestError(DaemonError):
    """A request that is not valid JSON or lacks what its ``op`` needs."""


def _prepare_path(path: Path) -> None:
    """Make the directory (0700 if new); remove a stale socket; refuse a live one or a
    non-socket."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise DaemonError(f"control socket path {path} exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(1.0)
        probe.connect(str(path))
    except OSError:
        path.unlink(missing_ok=True)  # nobody listens: stale
        return
    finally:
        probe.close()
    raise DaemonError(f"another daemon is listening on {path}")


def _group_id(config: ControlSocketConfig, site_file: str) -> int | None:
    if config.group is None:
        return None
    try:
        return grp.getgrnam(config.group).gr_gid
    except KeyError as exc:
        raise ConfigError(
            site_file, "control_socket.group", config.group, "the name of an existing group"
        ) from exc


class ControlServer:
    """Serves one handler on the site's control socket from a thread of its own."""

    def __init__(
        self, config: ControlSocketConfig, handler: Handler, *, site_file: str = ""
    ) -> None:
        """Serve on ``config.path`` (None: :func:`daemon.socket_path.default_socket_path`)."""
        self.config = config
        self.path = resolve_socket_path(None, config.path)
        self._handler = handler
        self._site_file = site_file
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._log = get_logger("smdob.control")
        self.requests = 0
        """Requests answered (for status)."""

    def bind(self) -> None:
        """Create the socket file with its mode and group and listen (caller's thread).

        Raises DaemonError (path in use, chown refused) or ConfigError (unknown group).
        """
        gid = _group_id(self.config, self._site_file)
        _prepare_path(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old_umask = os.umask(0o777 & ~self.config.mode)
        bound = False
        try:
            sock.bind(str(self.path))
            bound = True
            # listen at once: a client that sees the file appear may connect straight away
            # (between bind and listen it would be refused)
            sock.listen(_BACKLOG)
        except OSError as exc:
            sock.close()
            if bound:  # our own file; a bind that failed leaves whatever is there alone
                self.path.unlink(missing_ok=True)
            raise DaemonError(f"cannot create the control socket {self.path}: {exc}") from exc
        finally:
            os.umask(old_umask)
        try:
            self.path.chmod(self.config.mode)
            if gid is not None:
                os.chown(self.path, -1, gid)
        except OSError as exc:
            sock.close()
            self.path.unlink(missing_ok=True)
            raise DaemonError(
                f"cannot set mode {self.config.mode:04o} / group {self.config.group!r} "
                f"on {self.path}: {exc}"
            ) from exc
        sock.settimeout(_ACCEPT_POLL_S)
        self._sock = sock

    def start(self) -> None:
        """Bind (if not yet) and serve on a daemon thread named ``smdob-control``."""
        if self._sock is None:
            self.bind()
        self._thread = threading.Thread(target=self._serve, name="smdob-control", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop serving, close and remove the socket file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(IDLE_TIMEOUT_S + 1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            with contextlib.suppress(OSError):
                self.path.unlink()

    def _serve(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                conn, _ = sock.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            try:
                self._connection(conn)
            except Exception as exc:  # a client must never take the server down
                self._log.warning("control connection failed", error=f"{type(exc).__name__}: {exc}")
            finally:
                conn.close()

    def _connection(self, conn: socket.socket) -> None:
        conn.settimeout(IDLE_TIMEOUT_S)
        with conn.makefile("rb") as reader:
            while not self._stop.is_set():
                try:
                    line = reader.readline(MAX_REQUEST_BYTES + 1)
                except TimeoutError:
                    return
                if not line:
                    return
                if len(line) > MAX_REQUEST_BYTES:
                    self._send(conn, error_payload(RequestError("request too long")))
                    return
                self._send(conn, self._answer(line))

    def _answer(self, line: bytes) -> Response:
        self.requests += 1
        try:
            request = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            return error_payload(RequestError(f"not a JSON line: {exc}"))
        if not isinstance(request, dict) or not isinstance(request.get("op"), str):
            return error_payload(RequestError('a request is a JSON object with a string "op"'))
        try:
            return self._handler(request)
        except Exception as exc:
            return error_payload(exc)

    @staticmethod
    def _send(conn: socket.socket, response: Response) -> None:
        data = json.dumps(response, default=str).encode() + b"\n"
        conn.sendall(data)
