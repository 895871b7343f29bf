"""gal serve as a real process behind uvicorn: a 256 MiB chunked body is cut off at the JSON
limit without the server's memory growing by it, a foreign Host header is refused, and the link
printed for ``--host 0.0.0.0`` is a loopback address that works.

Skipped when starlette/uvicorn are missing. The server binds 0.0.0.0 for the duration of the
module (the host check refuses every name but loopback and this machine's addresses).
"""

from __future__ import annotations

import json
import select
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from serve_data import tiny_toys  # noqa: E402


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def server(tmp_path_factory, gal_serve, serve_cache):
    if not Path("/proc/self/status").exists():
        pytest.skip("needs /proc to read the server's memory")
    tmp = tmp_path_factory.mktemp("live")
    data_dir, model_dir = tiny_toys(serve_cache, tmp / "model")
    args = [str(model_dir), "--data", str(data_dir), "--host", "0.0.0.0", "--port", "0", "--cache",
            str(tmp / "cache"), "--quiet", "--allow-host", "classroom.example"]
    with gal_serve(args, tmp, extra_lines=1) as (url, proc, printed):   # + the warning a wide bind prints
        yield url, proc, printed


def test_wildcard_bind_prints_a_loopback_link_that_works(server):
    url, _, out = server
    assert url.startswith("http://127.0.0.1:"), url
    assert "listening beyond this machine" in out and "classroom.example" in out
    with urllib.request.urlopen(url + "api/state", timeout=30) as r:
        assert "upload_token" in json.loads(r.read())
    port = int(url.rstrip("/").rsplit(":", 1)[1])
    for host, status in [(f"rebind.example:{port}", 421), (f"classroom.example:{port}", 200),
                         (f"localhost:{port}", 200)]:
        req = urllib.request.Request(url + "api/state", headers={"Host": host})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                got = r.status
        except urllib.error.HTTPError as e:
            got = e.code
        assert got == status, host


def test_a_256_mib_chunked_body_is_cut_off_without_the_memory_growing(server):
    url, proc, _ = server
    port = int(url.rstrip("/").rsplit(":", 1)[1])
    before = rss_bytes(proc.pid)
    total, chunk = 256 * 1024 * 1024, b"a" * (1024 * 1024)
    frame = b"%x\r\n" % len(chunk) + chunk + b"\r\n"
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    head = b'{"sentence": "'
    sock.sendall(b"POST /api/look HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Type: application/json\r\n"
                 b"Transfer-Encoding: chunked\r\n\r\n" % port + b"%x\r\n%s\r\n" % (len(head), head))
    sent, peak, answered = 0, before, False
    sock.setblocking(False)
    pending = memoryview(b"")
    deadline = time.monotonic() + 120
    while sent < total and time.monotonic() < deadline:
        readable, writable, _ = select.select([sock], [sock], [], 5)
        peak = max(peak, rss_bytes(proc.pid))
        if readable:
            answered = True
            break
        if writable:
            if not pending:
                pending = memoryview(frame)
            try:
                n = sock.send(pending)
            except (BrokenPipeError, ConnectionResetError):
                break
            pending = pending[n:]
            sent += n
    sock.setblocking(True)
    reply = b""
    try:
        while b"\r\n\r\n" not in reply:
            part = sock.recv(65536)
            if not part:
                break
            reply += part
    except (TimeoutError, ConnectionResetError):
        pass
    sock.close()
    peak = max(peak, rss_bytes(proc.pid))
    print(f"sent {sent / 2**20:.1f} MiB of {total / 2**20:.0f} MiB before the answer; server RSS "
          f"{before / 2**20:.0f} MiB -> peak {peak / 2**20:.0f} MiB")
    assert answered or reply, "the server neither answered nor closed"
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]
    # it stopped reading long before the 256 MiB were sent, and its memory did not take them
    assert sent < 64 * 1024 * 1024, sent
    assert peak - before < 32 * 1024 * 1024, (before, peak)
    with urllib.request.urlopen(url + "api/state", timeout=30) as r:
        assert r.status == 200  # and it is still serving
