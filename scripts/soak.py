#!/usr/bin/env python3
"""Soak a running `expectd serve` with mixed load, then check every stream against a replay.

    expectd serve --addr 127.0.0.1:8080 --max-inflight 64 &          # the server under test
    expectd serve --addr 127.0.0.1:8081 &                             # a fresh one for the replay
    scripts/soak.py --target 127.0.0.1:8080 --replay 127.0.0.1:8081 --pid PID --minutes 30

For the whole time, interleaved: valid frames on many streams of every built-in model (each
stream's frames from one client at a time, with explicit seqs), bursts of one frame on each of
64 connections at once (more than the step queue holds: some are shed), bad inputs on the same streams
(wrong length, NaN, broken JSON, wild values that overflow the network, a decompression-bomb
PNG), clients that send their headers a byte at a time, and WebSocket clients that open, send a
few frames and go. It samples the server's RSS every 10 s.

Each accepted frame is posted at once, in its stream's order and with its seq, to the fresh
server: every reply must be byte for byte the one the soaked server gave, and at the end every
stream's summary the same, so no bad input, shed frame or churn changed any state. Prints one JSON object; exits 1
if a check fails. Standard library only.
"""

import argparse
import base64
import http.client
import json
import os
import random
import socket
import struct
import sys
import threading
import time
import zlib
from collections import Counter

MODELS = ["cross", "lane", "wafer", "hand", "hands"]


def connect(addr):
    host, port = addr.rsplit(":", 1)
    return http.client.HTTPConnection(host, int(port), timeout=30)


class Client:
    """One keep-alive connection, reopened when the server closes it."""

    def __init__(self, addr):
        self.addr = addr
        self.conn = connect(addr)

    def request(self, method, path, body=None, headers=None):
        for attempt in range(3):
            try:
                self.conn.request(method, path, body=body, headers=headers or {})
                r = self.conn.getresponse()
                return r.status, r.read(), dict(r.getheaders())
            except (http.client.HTTPException, OSError):
                self.conn.close()
                self.conn = connect(self.addr)
                if attempt == 2:
                    raise
        raise RuntimeError("unreachable")


def models(addr):
    status, body, _ = Client(addr).request("GET", "/v1/models")
    assert status == 200, body
    listed = json.loads(body)
    listed = listed.get("models", listed) if isinstance(listed, dict) else listed
    return {m["name"]: m for m in listed}


def frame_values(info, rng):
    low, high = info["input"]["range"]
    n = info["input"]["len"]
    return [round(low + (high - low) * rng.random(), 4) for _ in range(n)]


def png_bomb(side=20000):
    """A valid PNG header for a side x side grey image whose data is a few hundred KB of zeros."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    raw = zlib.compress(b"\0" * (side + 1) * 2000, 9)  # the first rows only: the header is what matters
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


class Replayer:
    """Posts each accepted frame at once, in its stream's order, to the fresh server, and
    compares the replies byte for byte (keeping the frames would take gigabytes)."""

    def __init__(self, addr, totals):
        self.client = Client(addr)
        self.totals = totals

    def __call__(self, name, seq, body, reply):
        status, again, _ = self.client.request("POST", f"/v1/streams/{name}/frames", body,
                                               {"content-type": "application/json"})
        self.totals.count("replayed")
        if status != 200 or again != reply:
            same_json = status == 200 and json.loads(again) == json.loads(reply)
            self.totals.mismatch(f"{name} seq {seq}: {'same JSON, other bytes' if same_json else again[:200]!r}")


class Stats:
    def __init__(self):
        self.lock = threading.Lock()
        self.codes = Counter()
        self.mismatches = []

    def count(self, what):
        with self.lock:
            self.codes[what] += 1

    def mismatch(self, what):
        with self.lock:
            self.mismatches.append(what)


def stream_worker(addr, names, info, on_accepted, stats, stop, seed):
    """Posts frames to its own streams (so each stream's order is known), with bad ones between."""
    rng = random.Random(seed)
    client = Client(addr)
    seqs = {n: 0 for n in names}
    bomb = png_bomb()
    json_headers = {"content-type": "application/json"}
    while not stop.is_set():
        name = rng.choice(names)
        model = name.split("-")[0]
        roll = rng.random()
        if roll < 0.85:
            seq = seqs[name] + rng.choice([1, 1, 1, 1, 2])  # now and then a gap
            body = json.dumps({"model": model, "seq": seq, "frame": frame_values(info[model], rng)})
            status, reply, _ = client.request("POST", f"/v1/streams/{name}/frames", body, json_headers)
            stats.count(f"frame {status}")
            if status == 200:
                seqs[name] = seq
                on_accepted(name, seq, body, reply)
            elif status != 503:
                stats.count(f"unexpected frame {status}: {reply[:120]!r}")
            continue
        if roll < 0.90:
            bad = json.dumps({"model": model, "seq": seqs[name] + 1, "frame": [0.5] * 7})
        elif roll < 0.93:
            bad = '{"model": "%s", "frame": [NaN, 1' % model
        elif roll < 0.96:
            values = frame_values(info[model], rng)
            bad = json.dumps({"model": model, "seq": seqs[name] + 1, "frame": [v * 1e38 for v in values]})
        elif roll < 0.98 and model == "lane":
            status, _, _ = client.request("POST", f"/v1/streams/{name}/frames?model=lane", bomb,
                                          {"content-type": "image/png"})
            stats.count(f"bomb {status}")
            continue
        else:
            bad = json.dumps({"model": model, "seq": max(seqs[name] - 1, 0), "frame": frame_values(info[model], rng)})
        status, reply, _ = client.request("POST", f"/v1/streams/{name}/frames", bad, json_headers)
        stats.count(f"bad {status}")
        if status == 200:  # a stream's first frame at seq 0, or wild values a model takes: a real step
            seqs[name] = json.loads(reply)["seq"]
            on_accepted(name, seqs[name], bad, reply)


def slow_client(addr, stats, stop):
    """Sends a request's headers a byte a second, as slowloris does, until the server cuts it off."""
    host, port = addr.rsplit(":", 1)
    while not stop.is_set():
        try:
            s = socket.create_connection((host, int(port)), timeout=60)
            started = time.time()
            try:
                for b in b"GET /v1/streams HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 200:
                    s.send(bytes([b]))
                    if stop.wait(1.0):
                        break
                else:
                    stats.count("slow client not cut off")
            except OSError:
                stats.count("slow client cut off")
            finally:
                s.close()
            if time.time() - started < 0.5:
                stop.wait(1.0)
        except OSError:
            stats.count("slow client connect failed")
            stop.wait(1.0)


def bursts(addr, names, info, make_replayer, replay_addr, stats, stop):
    """Every few seconds one frame to each of its streams at once, one connection each: more
    than the step queue holds, so some are shed (503) and are sent again in the next burst."""
    seqs = {n: 0 for n in names}
    rng = random.Random(7)
    replayers = {n: make_replayer(replay_addr, stats) for n in names}

    def one(name, seq, body):
        status, reply, headers = Client(addr).request("POST", f"/v1/streams/{name}/frames", body,
                                                      {"content-type": "application/json"})
        stats.count(f"burst {status}")
        if status == 200:
            seqs[name] = seq
            replayers[name](name, seq, body, reply)
        elif status == 503 and "retry-after" not in {k.lower() for k in headers}:
            stats.count("unexpected 503 without retry-after")

    while not stop.wait(3.0):
        sent = []
        for name in names:
            model = name.split("-")[0]
            seq = seqs[name] + 1
            body = json.dumps({"model": model, "seq": seq, "frame": frame_values(info[model], rng)})
            sent.append(threading.Thread(target=one, args=(name, seq, body)))
        for t in sent:
            t.start()
        for t in sent:
            t.join()


def ws_frame(payload):
    """A masked text frame (client to server)."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536
                            else bytes([0x80 | 127]) + struct.pack(">Q", n))
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def ws_read(sock_file):
    """One unmasked server frame: (opcode, payload)."""
    b0, b1 = sock_file.read(2)
    n = b1 & 0x7F
    if n == 126:
        n = struct.unpack(">H", sock_file.read(2))[0]
    elif n == 127:
        n = struct.unpack(">Q", sock_file.read(8))[0]
    return b0 & 0x0F, sock_file.read(n)


def ws_churn(addr, names, info, on_accepted, stats, stop, seed):
    """Opens a WebSocket to one of its own streams, sends a few frames, closes; again."""
    rng = random.Random(seed)
    host, port = addr.rsplit(":", 1)
    seqs = {n: 0 for n in names}
    while not stop.is_set():
        name = rng.choice(names)
        model = name.split("-")[0]
        try:
            s = socket.create_connection((host, int(port)), timeout=30)
            key = base64.b64encode(os.urandom(16)).decode()
            s.sendall((f"GET /v1/streams/{name}/ws?model={model} HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\n"
                       f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
            f = s.makefile("rb")
            status_line = f.readline()
            while f.readline() not in (b"\r\n", b""):
                pass
            if b" 101 " not in status_line:
                stats.count(f"ws upgrade {status_line.strip()!r}")
                s.close()
                continue
            stats.count("ws opened")
            for _ in range(rng.randint(1, 5)):
                seq = seqs[name] + 1
                body = json.dumps({"seq": seq, "frame": frame_values(info[model], rng)})
                s.sendall(ws_frame(body.encode()))
                opcode, reply = ws_read(f)
                if opcode == 1 and b'"error"' not in reply:
                    seqs[name] = seq
                    on_accepted(name, seq, json.dumps({"model": model, "seq": seq, "frame": json.loads(body)["frame"]}), reply)
                    stats.count("ws frame ok")
                else:
                    stats.count(f"ws frame {reply[:60]!r}")
            s.sendall(bytes([0x88, 0x80]) + os.urandom(4))  # close, masked, empty
            s.close()
        except OSError as e:
            stats.count(f"ws error {type(e).__name__}")


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", required=True)
    p.add_argument("--replay", required=True, help="a fresh server (in-memory, no snapshot) for the replay")
    p.add_argument("--pid", type=int, help="the target's pid, for its RSS")
    p.add_argument("--minutes", type=float, default=30)
    p.add_argument("--streams", type=int, default=40, help="streams per model")
    p.add_argument("--workers", type=int, default=4)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()

    info = models(a.target)
    names = [f"{m}-{i}" for m in MODELS if m in info for i in range(a.streams)]
    rng = random.Random(a.seed)
    rng.shuffle(names)
    ws_names = names[: len(names) // 10]
    burst_names = [f"{m}-burst{i}" for m in ("cross", "wafer") if m in info for i in range(32)]
    names += burst_names
    http_names = names[len(ws_names): len(names) - len(burst_names)]
    stats, stop = Stats(), threading.Event()

    def replayer():
        return Replayer(a.replay, stats)
    threads = [threading.Thread(target=stream_worker, daemon=True,
                                args=(a.target, http_names[i:: a.workers], info, replayer(), stats, stop, a.seed * 100 + i))
               for i in range(a.workers)]
    threads.append(threading.Thread(target=bursts, args=(a.target, burst_names, info, Replayer, a.replay, stats, stop), daemon=True))
    threads += [threading.Thread(target=slow_client, args=(a.target, stats, stop), daemon=True) for _ in range(4)]
    threads += [threading.Thread(target=ws_churn, daemon=True,
                                 args=(a.target, ws_names[i::2], info, replayer(), stats, stop, a.seed * 1000 + i))
                for i in range(2)]
    for t in threads:
        t.start()
    rss = []
    end = time.time() + a.minutes * 60
    while time.time() < end:
        time.sleep(min(10, max(0.0, end - time.time())))
        if a.pid:
            rss.append(rss_kib(a.pid))
    stop.set()
    for t in threads:
        t.join(timeout=90)

    # Every accepted frame was replayed as it came; the summaries must agree too.
    target, replay = Client(a.target), Client(a.replay)
    mismatched = list(stats.mismatches)
    for name in names:
        status, body, _ = target.request("GET", f"/v1/streams/{name}")
        if status != 200:
            continue
        got, want = json.loads(body), json.loads(replay.request("GET", f"/v1/streams/{name}")[1])
        for key in ("frames_seen", "last_seq", "model"):
            if got.get(key) != want.get(key):
                mismatched.append(f"{name} summary {key}: {got.get(key)} vs {want.get(key)}")

    five_xx = {k: v for k, v in stats.codes.items() if " 5" in k and " 503" not in k}
    steady = rss[len(rss) // 6:] if rss else []  # after the first sixth: warm-up, every stream created
    report = {
        "minutes": a.minutes,
        "codes": dict(sorted(stats.codes.items())),
        "replayed_frames": stats.codes["replayed"],
        "replay_mismatches": mismatched[:20],
        "rss_kib": {"first": rss[:1], "steady_min": min(steady, default=0), "steady_max": max(steady, default=0),
                    "last": rss[-1:], "each_minute": rss[::6]},
        "five_xx_other_than_503": five_xx,
    }
    spread = (report["rss_kib"]["steady_max"] / report["rss_kib"]["steady_min"] - 1) if steady and min(steady) else 0
    report["rss_steady_spread"] = round(spread, 4)
    ok = not mismatched and not five_xx and spread <= 0.10 and not any(k.startswith("unexpected") for k in stats.codes)
    report["ok"] = ok
    print(json.dumps(report, indent=1))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
