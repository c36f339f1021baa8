#!/usr/bin/env python3
"""Reliability benchmark of `cutpose serve` on the demo repository (a benchmark, not a test).

    python scripts/bench_reliability.py [--bin target/release/cutpose] [--only NAME ...]

Each scenario starts its own server on free ports, drives it from this process (standard
library only: sockets, threads, http.client) and prints one JSON line of figures:

- overload   4x capacity: 4*M clients post the demo frame in a loop for 10 s against
             --max-in-flight M; counts by status, latency of the 200s, /health/live latency.
- soak       3,000 requests (4 clients); RSS at start-up, every 500 requests, at the end and after 12 s idle.
- slow       32 connections each announce a 31 MiB body, send 1 MiB and stall
             (--max-in-flight 2): answers by status, peak RSS, /health/live meanwhile.
- bombs      4 PNGs declaring 8192x8192 RGBA16 at once: status and peak RSS.
- idle       2,000 idle TCP connections: /health/live latency, open fds, RSS.
- fd         `ulimit -n 256`, 1,000 connections to each port: /health/live, CPU use of the
             server over 5 s, "Too many open files" lines in its log.
- sigterm    SIGTERM under load (8 clients) plus one upload that trickles forever: time to
             exit, exit status, how the requests in flight ended.

RSS and fds are read from /proc/<pid>; CPU from /proc/<pid>/stat.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FRAME = ROOT / "examples" / "frame"
BOUNDARY = "benchReliabilityBoundary"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def multipart(parts: list[tuple[str, bytes]]) -> bytes:
    out = b""
    for name, data in parts:
        out += (
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{name}"; filename="{name}"\r\n\r\n'
        ).encode() + data + b"\r\n"
    return out + f"--{BOUNDARY}--\r\n".encode()


def demo_body() -> bytes:
    return multipart(
        [(n, (FRAME / f).read_bytes()) for n, f in [("rgb", "rgb.png"), ("depth", "depth.png"), ("camera", "camera.json")]]
    )


EXTRA_ARGS: list[str] = []
EXTRA_ENV: dict[str, str] = {}


class Server:
    def __init__(self, binary: str, args: list[str], nofile: int | None = None):
        args = [*args, *EXTRA_ARGS]
        self.http_port, self.grpc_port = free_port(), free_port()
        self.log = tempfile.NamedTemporaryFile(prefix="cutpose-bench-", suffix=".log", delete=False)
        cmd = [binary, "serve", "--models", str(ROOT / "models"), "--http", f"127.0.0.1:{self.http_port}",
               "--grpc", f"127.0.0.1:{self.grpc_port}", *args]
        if nofile:
            cmd = ["sh", "-c", f'ulimit -n {nofile} && exec "$0" "$@"', *cmd]
        env = {**os.environ, **EXTRA_ENV}
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self.log, cwd=ROOT, env=env)
        deadline = time.time() + 60
        while time.time() < deadline:
            if self.get("/health/ready", timeout=1)[0] == 200:
                self.start_rss = self.rss_mb()
                return
            time.sleep(0.1)
        raise RuntimeError("server did not become ready")

    def get(self, path: str, timeout: float = 5) -> tuple[int | None, float]:
        t0 = time.perf_counter()
        try:
            c = http.client.HTTPConnection("127.0.0.1", self.http_port, timeout=timeout)
            c.request("GET", path)
            status = c.getresponse().status
            c.close()
        except OSError:
            status = None
        return status, (time.perf_counter() - t0) * 1e3

    def post(self, body: bytes, timeout: float = 60) -> tuple[int | None, float]:
        t0 = time.perf_counter()
        try:
            c = http.client.HTTPConnection("127.0.0.1", self.http_port, timeout=timeout)
            c.request("POST", "/v1/cut-poses", body, {"Content-Type": f"multipart/form-data; boundary={BOUNDARY}"})
            r = c.getresponse()
            r.read()
            status = r.status
            c.close()
        except OSError:
            status = None
        return status, (time.perf_counter() - t0) * 1e3

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return float("nan")

    def rss_split_mb(self) -> dict[str, float]:
        """Anonymous (heap, arenas) and file-backed (code, mapped libraries) resident MB."""
        out = {}
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            key = line.split(":")[0]
            if key in ("RssAnon", "RssFile"):
                out[key] = round(int(line.split()[1]) / 1024, 1)
        return out

    def fds(self) -> int:
        return len(os.listdir(f"/proc/{self.proc.pid}/fd"))

    def cpu_s(self) -> float:
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def log_text(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        os.unlink(self.log.name)


class RssSampler(threading.Thread):
    """Peak RSS while a scenario runs."""

    def __init__(self, server: Server):
        super().__init__(daemon=True)
        self.server, self.peak, self.done = server, 0.0, threading.Event()
        self.start()

    def run(self) -> None:
        while not self.done.is_set():
            try:
                self.peak = max(self.peak, self.server.rss_mb())
            except OSError:
                return
            time.sleep(0.02)

    def stop(self) -> float:
        self.done.set()
        self.join()
        return round(self.peak, 1)


def pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return round(values[min(len(values) - 1, int(q * len(values)))], 1)


def load(server: Server, body: bytes, clients: int, seconds: float | None = None, total: int | None = None,
         stop: threading.Event | None = None):
    """Clients posting `body` in a loop; returns (statuses, latencies of the 200s)."""
    statuses: dict[str, int] = {}
    ok_ms: list[float] = []
    lock = threading.Lock()
    count = [0]
    end = time.time() + seconds if seconds else None

    def client() -> None:
        while True:
            with lock:
                if (end and time.time() >= end) or (total and count[0] >= total) or (stop and stop.is_set()):
                    return
                count[0] += 1
            status, ms = server.post(body)
            with lock:
                statuses[str(status)] = statuses.get(str(status), 0) + 1
                if status == 200:
                    ok_ms.append(ms)

    threads = [threading.Thread(target=client, daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    return threads, statuses, ok_ms


def overload(binary: str) -> dict:
    m = 2
    s = Server(binary, ["--max-in-flight", str(m)])
    try:
        body = demo_body()
        sampler = RssSampler(s)
        threads, statuses, ok_ms = load(s, body, 4 * m, seconds=10)
        live_ms = []
        while any(t.is_alive() for t in threads):
            status, ms = s.get("/health/live")
            live_ms.append(ms if status == 200 else float("inf"))
            time.sleep(0.1)
        return {"max_in_flight": m, "clients": 4 * m, "seconds": 10, "statuses": statuses,
                "ok_per_s": round(len(ok_ms) / 10, 1), "ok_p50_ms": pct(ok_ms, 0.5), "ok_p99_ms": pct(ok_ms, 0.99),
                "live_p50_ms": pct(live_ms, 0.5), "live_max_ms": pct(live_ms, 1.0),
                "rss_start_mb": round(s.start_rss, 1), "rss_peak_mb": sampler.stop()}
    finally:
        s.stop()


def soak(binary: str, total: int = 3000) -> dict:
    s = Server(binary, [])
    try:
        body = demo_body()
        samples = [(0, round(s.start_rss, 1))]
        split_start = s.rss_split_mb()
        threads, statuses, ok_ms = load(s, body, 4, total=total)
        next_mark = 500
        while any(t.is_alive() for t in threads):
            done = sum(statuses.values())
            if done >= next_mark:
                samples.append((done, round(s.rss_mb(), 1)))
                next_mark += 500
            time.sleep(0.05)
        samples.append((sum(statuses.values()), round(s.rss_mb(), 1)))
        split_end = s.rss_split_mb()
        # jemalloc returns dirty pages after its decay period (10 s) on a background thread.
        time.sleep(12)
        return {"requests": total, "clients": 4, "statuses": statuses, "rss_mb_by_requests": samples,
                "rss_mb_after_12s_idle": round(s.rss_mb(), 1),
                "rss_split_start_mb": split_start, "rss_split_end_mb": split_end,
                "ok_p50_ms": pct(ok_ms, 0.5)}
    finally:
        s.stop()


def raw_post_head(length: int) -> bytes:
    return (f"POST /v1/cut-poses HTTP/1.1\r\nHost: bench\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}"
            f"\r\nContent-Length: {length}\r\n\r\n").encode()


def read_status(sock: socket.socket, timeout: float) -> str:
    sock.settimeout(timeout)
    try:
        data = sock.recv(200)
        return data.split(b" ", 2)[1].decode() if data.startswith(b"HTTP/") else "closed"
    except (TimeoutError, socket.timeout):
        return "no answer"
    except OSError:
        return "reset"


def slow(binary: str) -> dict:
    s = Server(binary, ["--max-in-flight", "2"])
    try:
        sampler = RssSampler(s)
        socks = []
        part = f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="rgb"\r\n\r\n'.encode()
        for _ in range(32):
            c = socket.create_connection(("127.0.0.1", s.http_port))
            c.sendall(raw_post_head(31 * 1024 * 1024) + part)
            try:
                c.settimeout(2)
                c.sendall(b"\0" * (1024 * 1024))
            except OSError:
                pass
            socks.append(c)
        time.sleep(1)
        live = s.get("/health/live")
        answers: dict[str, int] = {}
        t0 = time.time()
        for c in socks:
            status = read_status(c, max(0.1, 15 - (time.time() - t0)))
            answers[status] = answers.get(status, 0) + 1
        waited = round(time.time() - t0, 1)
        for c in socks:
            c.close()
        return {"connections": 32, "announced_mib": 31, "sent_mib": 1, "answers": answers,
                "answers_within_s": waited, "live_during": {"status": live[0], "ms": round(live[1], 1)},
                "rss_start_mb": round(s.start_rss, 1), "rss_peak_mb": sampler.stop()}
    finally:
        s.stop()


def png_chunk(kind: bytes, data: bytes) -> bytes:
    import zlib

    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def bombs(binary: str) -> dict:
    import zlib

    # 8192x8192 RGBA16 of zeros: ~0.5 MB of deflate for 512 MiB of pixels.
    w = h = 8192
    row = b"\0" + b"\0" * (w * 8)
    comp = zlib.compressobj(9)
    idat = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    png = (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([16, 6, 0, 0, 0]))
           + png_chunk(b"IDAT", idat) + png_chunk(b"IEND", b""))
    s = Server(binary, [])
    try:
        body = multipart([("rgb", png)])
        sampler = RssSampler(s)
        results: list[int | None] = []
        threads = [threading.Thread(target=lambda: results.append(s.post(body)[0])) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return {"png_kb": len(png) // 1024, "declared": "8192x8192 RGBA16", "concurrent": 4,
                "statuses": {str(x): results.count(x) for x in set(results)},
                "rss_start_mb": round(s.start_rss, 1), "rss_peak_mb": sampler.stop()}
    finally:
        s.stop()


def idle(binary: str, n: int = 2000) -> dict:
    s = Server(binary, [])
    try:
        socks = [socket.create_connection(("127.0.0.1", s.http_port)) for _ in range(n)]
        time.sleep(1)
        lat = [s.get("/health/live")[1] for _ in range(20)]
        result = {"idle_connections": n, "cap": "default --max-connections",
                  "live_p50_ms": pct(lat, 0.5), "live_max_ms": pct(lat, 1.0),
                  "server_fds": s.fds(), "rss_start_mb": round(s.start_rss, 1), "rss_mb": round(s.rss_mb(), 1)}
        t0 = time.time()
        open_after = n
        while time.time() - t0 < 15 and open_after:
            time.sleep(0.5)
            open_after = s.fds()
            if open_after < 64:
                break
        result["server_fds_after_header_timeout"] = s.fds()
        result["seconds_to_close"] = round(time.time() - t0, 1)
        for c in socks:
            c.close()
        return result
    finally:
        s.stop()


def fd_exhaustion(binary: str) -> dict:
    s = Server(binary, [], nofile=256)
    try:
        socks = []
        for port in (s.http_port, s.grpc_port):
            for _ in range(1000):
                try:
                    socks.append(socket.create_connection(("127.0.0.1", port), timeout=2))
                except OSError:
                    break
        time.sleep(1)
        cpu0 = s.cpu_s()
        lat = []
        for _ in range(10):
            status, ms = s.get("/health/live", timeout=3)
            lat.append(ms if status == 200 else float("inf"))
            time.sleep(0.5)
        cpu = (s.cpu_s() - cpu0) / 5
        body = demo_body()
        frame = s.post(body)[0]
        for c in socks:
            c.close()
        return {"nofile": 256, "connections_opened": len(socks), "live_ok": sum(x != float("inf") for x in lat),
                "live_of": len(lat), "live_p50_ms": pct(lat, 0.5), "server_cpu_share": round(cpu, 3),
                "frame_status": frame, "emfile_log_lines": s.log_text().count("Too many open files")}
    finally:
        s.stop()


def sigterm(binary: str) -> dict:
    s = Server(binary, [])
    try:
        body = demo_body()
        # The trickling upload takes its place first, then 8 clients load the server.
        trickler = socket.create_connection(("127.0.0.1", s.http_port))
        trickler.sendall(raw_post_head(1 << 20) + f"--{BOUNDARY}\r\n".encode())

        def trickle() -> None:
            try:
                while True:
                    trickler.sendall(b"x")
                    time.sleep(0.5)
            except OSError:
                pass

        threading.Thread(target=trickle, daemon=True).start()
        time.sleep(0.5)
        stop = threading.Event()
        threads, statuses, _ = load(s, body, 8, stop=stop)
        time.sleep(2)
        before = dict(statuses)
        t0 = time.time()
        s.proc.send_signal(signal.SIGTERM)
        code = s.proc.wait(timeout=60)
        exit_s = round(time.time() - t0, 2)
        stop.set()
        for t in threads:
            t.join(timeout=5)
        after = {k: statuses.get(k, 0) - before.get(k, 0) for k in statuses}
        return {"clients": 8, "trickling_uploads": 1, "grace_s": 10, "exit_status": code,
                "seconds_to_exit": exit_s, "answers_after_sigterm (None: refused, listener closed)": after}
    finally:
        s.stop()


SCENARIOS = {"overload": overload, "soak": soak, "slow": slow, "bombs": bombs, "idle": idle,
             "fd": fd_exhaustion, "sigterm": sigterm}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin", default=str(ROOT / "target" / "release" / "cutpose"))
    p.add_argument("--only", nargs="*", choices=list(SCENARIOS), default=list(SCENARIOS))
    p.add_argument("--soak-requests", type=int, default=3000)
    p.add_argument("--serve-arg", action="append", default=[], help="extra `cutpose serve` argument (repeat)")
    p.add_argument("--env", action="append", default=[], help="KEY=VALUE for the server's environment (repeat)")
    args = p.parse_args()
    EXTRA_ARGS.extend(args.serve_arg)
    EXTRA_ENV.update(kv.split("=", 1) for kv in args.env)
    SCENARIOS["soak"] = lambda binary: soak(binary, args.soak_requests)
    for name in args.only:
        t0 = time.time()
        result = SCENARIOS[name](args.bin)
        extra = {"serve_args": EXTRA_ARGS, "env": EXTRA_ENV} if EXTRA_ARGS or EXTRA_ENV else {}
        print(json.dumps({"scenario": name, **extra, **result, "wall_s": round(time.time() - t0, 1)}), flush=True)


if __name__ == "__main__":
    sys.exit(main())
