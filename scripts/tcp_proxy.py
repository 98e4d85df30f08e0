#!/usr/bin/env python
"""A small userspace TCP proxy that adds delay and jitter and cuts connections on demand:
what netem would do, for kernels without it (used by the simulated-cluster tests).

    python scripts/tcp_proxy.py --listen 10.77.0.1:6000 --target 127.0.0.1:5555 \
        --delay-ms 20 --jitter-ms 5 [--cut-after 10] [--stats stats.json]

Each chunk read from one side is written to the other ``delay`` +- ``jitter`` ms later, in
order. SIGUSR1 (or ``--cut-after`` seconds, once) closes every open connection, as a broken
link would; clients may connect again. SIGUSR2 toggles a slow link: ``--slow-ms`` more delay
on every chunk until the next SIGUSR2. ``--stats`` writes connection and byte counts on exit.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import time


class Proxy:
    def __init__(self, target: tuple[str, int], delay: float, jitter: float, seed: int):
        self.target = target
        self.delay, self.jitter = delay, jitter
        self.extra = 0.0  # a slow spell's added delay (SIGUSR2)
        self.rng = random.Random(seed)
        self.writers: set[asyncio.StreamWriter] = set()
        self.stats = {"connections": 0, "cuts": 0, "bytes": 0}

    async def pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue = asyncio.Queue()
        last = 0.0

        async def deliver() -> None:
            while True:
                due, data = await queue.get()
                if data is None:
                    break
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()

        sender = asyncio.create_task(deliver())
        try:
            while True:
                data = await reader.read(1 << 16)
                if not data:
                    break
                self.stats["bytes"] += len(data)
                jitter = self.rng.uniform(-self.jitter, self.jitter) if self.jitter else 0.0
                last = max(last, time.monotonic() + max(0.0, self.delay + self.extra + jitter))
                queue.put_nowait((last, data))
        except (ConnectionError, OSError):
            pass
        finally:
            queue.put_nowait((0.0, None))
            try:
                await sender
            except (ConnectionError, OSError):
                pass
            writer.close()

    async def handle(self, client_r: asyncio.StreamReader,
                     client_w: asyncio.StreamWriter) -> None:
        try:
            server_r, server_w = await asyncio.open_connection(*self.target)
        except OSError:
            client_w.close()
            return
        self.stats["connections"] += 1
        self.writers |= {client_w, server_w}
        try:
            await asyncio.gather(self.pipe(client_r, server_w), self.pipe(server_r, client_w))
        finally:
            self.writers -= {client_w, server_w}

    def cut(self) -> None:
        """Drop every open connection (both sides see a reset)."""
        self.stats["cuts"] += 1
        for w in list(self.writers):
            try:
                w.transport.abort()
            except Exception:
                pass
        self.writers.clear()


def address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


async def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, type=address)
    p.add_argument("--target", required=True, type=address)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--cut-after", type=float, default=0.0,
                   help="cut every connection once, this many seconds after the first one")
    p.add_argument("--slow-ms", type=float, default=300.0,
                   help="delay added while slow (SIGUSR2 toggles)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stats", default="")
    a = p.parse_args()
    proxy = Proxy(a.target, a.delay_ms / 1000, a.jitter_ms / 1000, a.seed)
    server = await asyncio.start_server(proxy.handle, *a.listen)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGUSR1, proxy.cut)

    def toggle_slow() -> None:
        proxy.extra = 0.0 if proxy.extra else a.slow_ms / 1000

    loop.add_signal_handler(signal.SIGUSR2, toggle_slow)
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    print(f"proxy {a.listen[0]}:{a.listen[1]} -> {a.target[0]}:{a.target[1]}, delay "
          f"{a.delay_ms} ms +- {a.jitter_ms} ms", flush=True)

    async def cut_later() -> None:
        while proxy.stats["connections"] == 0:
            await asyncio.sleep(0.05)
        await asyncio.sleep(a.cut_after)
        proxy.cut()
        print(f"cut every connection after {a.cut_after} s", flush=True)

    if a.cut_after > 0:
        asyncio.create_task(cut_later())
    async with server:
        await stop.wait()
    if a.stats:
        with open(a.stats, "w") as f:
            json.dump(proxy.stats, f)


if __name__ == "__main__":
    asyncio.run(main())
