"""The control socket server and client: protocol, errors, permissions, stale sockets."""

from __future__ import annotations

import grp
import json
import os
import shutil
import socket
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon import client
from daemon.config import ControlSocketConfig
from daemon.control_socket import ControlServer, Request, Response
from hilcore.errors import ConfigError, DaemonError


@pytest.fixture
def sock_dir() -> Iterator[Path]:
    directory = Path(tempfile.mkdtemp(prefix="smdob-ctl-"))
    try:
        yield directory
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def echo(request: Request) -> Response:
    if request["op"] == "boom":
        raise RuntimeError("handler bug")
    if request["op"] == "config":
        raise ConfigError("job.yaml", "duration_s", -1.0, "a duration > 0 s")
    if request["op"] == "busy":
        raise DaemonError("the drives are unavailable")
    return {"ok": True, "echo": request}


@pytest.fixture
def server(sock_dir: Path) -> Iterator[ControlServer]:
    srv = ControlServer(ControlSocketConfig(path=sock_dir / "s.sock", mode=0o660), echo)
    srv.start()
    try:
        yield srv
    finally:
        srv.close()


def raw_exchange(path: Path, lines: list[bytes]) -> list[dict[str, object]]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5.0)
        s.connect(str(path))
        s.sendall(b"".join(lines))
        s.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    return [json.loads(line) for line in data.splitlines()]


def test_several_json_lines_on_one_connection(server: ControlServer) -> None:
    answers = raw_exchange(server.path, [b'{"op": "a"}\n', b'{"op": "b", "x": 1}\n'])
    assert answers == [
        {"ok": True, "echo": {"op": "a"}},
        {"ok": True, "echo": {"op": "b", "x": 1}},
    ]


def test_malformed_requests_get_request_errors_and_the_server_keeps_serving(
    server: ControlServer,
) -> None:
    answers = raw_exchange(server.path, [b"not json\n", b'["op"]\n', b'{"op": "boom"}\n'])
    assert [a["ok"] for a in answers] == [False, False, False]
    kinds = [a["error"]["kind"] for a in answers]  # type: ignore[index]
    assert kinds == ["request", "request", "internal"]
    assert "RuntimeError: handler bug" in answers[2]["error"]["message"]  # type: ignore[index]
    assert client.request(server.path, {"op": "still"})["echo"] == {"op": "still"}


def test_errors_are_raised_by_the_client_as_the_project_errors(server: ControlServer) -> None:
    with pytest.raises(ConfigError) as info:
        client.request(server.path, {"op": "config"})
    assert (info.value.file, info.value.key, info.value.value) == ("job.yaml", "duration_s", -1.0)
    assert info.value.expected == "a duration > 0 s"
    with pytest.raises(DaemonError, match="unavailable"):
        client.request(server.path, {"op": "busy"})


def test_no_daemon_is_a_clear_error(sock_dir: Path) -> None:
    with pytest.raises(DaemonError, match="cannot connect to the daemon at"):
        client.status(sock_dir / "nobody.sock")


@pytest.mark.parametrize("mode", [0o660, 0o600, 0o640])
def test_the_socket_gets_the_configured_mode(sock_dir: Path, mode: int) -> None:
    srv = ControlServer(ControlSocketConfig(path=sock_dir / "m.sock", mode=mode), echo)
    srv.bind()
    try:
        st = srv.path.stat()
        assert stat.S_ISSOCK(st.st_mode)
        assert stat.S_IMODE(st.st_mode) == mode
    finally:
        srv.close()
    assert not srv.path.exists()


def test_the_socket_is_chowned_to_the_configured_group(sock_dir: Path) -> None:
    group = grp.getgrgid(os.getgid()).gr_name
    srv = ControlServer(ControlSocketConfig(path=sock_dir / "g.sock", group=group), echo)
    srv.bind()
    try:
        assert srv.path.stat().st_gid == os.getgid()
    finally:
        srv.close()


def test_an_unknown_group_is_a_config_error(sock_dir: Path) -> None:
    path = sock_dir / "x.sock"
    cfg = ControlSocketConfig(path=path, group="no-such-group-smdob")
    srv = ControlServer(cfg, echo, site_file="site.yaml")
    with pytest.raises(ConfigError) as info:
        srv.bind()
    assert info.value.file == "site.yaml"
    assert info.value.key == "control_socket.group"
    assert not path.exists()


def test_a_stale_socket_is_replaced_and_a_live_one_refused(
    sock_dir: Path, server: ControlServer
) -> None:
    live = ControlServer(ControlSocketConfig(path=server.path), echo)
    with pytest.raises(DaemonError, match="another daemon"):
        live.bind()
    stale_path = sock_dir / "stale.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(stale_path))
    stale.close()  # the file stays, nobody listens
    srv = ControlServer(ControlSocketConfig(path=stale_path), echo)
    srv.start()
    try:
        assert client.request(stale_path, {"op": "hi"})["echo"] == {"op": "hi"}
    finally:
        srv.close()
    regular = sock_dir / "file"
    regular.write_text("x")
    with pytest.raises(DaemonError, match="not a socket"):
        ControlServer(ControlSocketConfig(path=regular), echo).bind()


def test_the_socket_accepts_connections_as_soon_as_its_file_exists(
    sock_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A client that sees the file appear may connect at once: the server listens before
    it sets the file's mode and group (a connection between bind and listen is refused)."""
    path = sock_dir / "early.sock"
    seen: list[str] = []
    real_chmod = Path.chmod

    def chmod_after_a_connect(self: Path, mode: int) -> None:
        if self == path:  # the file exists now: a client that saw it connects
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(str(path))
                seen.append("connected")
            except OSError as exc:
                seen.append(f"refused: {exc}")
            finally:
                probe.close()
        real_chmod(self, mode)

    monkeypatch.setattr(Path, "chmod", chmod_after_a_connect)
    srv = ControlServer(ControlSocketConfig(path=path, mode=0o660), echo)
    srv.bind()
    srv.close()
    assert seen == ["connected"]
