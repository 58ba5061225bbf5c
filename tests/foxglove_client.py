"""A Foxglove WebSocket client for the tests of live views (``polyform run/fly/swarm/robot
--live``): it subscribes to every channel the server advertises and keeps what arrives,
decoded."""

import asyncio
import base64
import json
import struct
import threading
import time
import types

import numpy as np
import websockets

from polyformation.viz.record import read_points


class Client:
    """A Foxglove WebSocket client: subscribes to every advertised channel and keeps what
    arrives, decoded (protobuf through mcap-protobuf-support, JSON as JSON)."""

    def __init__(self, port: int) -> None:
        self.port, self.channels, self.got = port, {}, {}
        self.ready, self.stop = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()
        assert self.ready.wait(20), "no advertise from the server"

    async def _run(self) -> None:
        from mcap_protobuf.decoder import DecoderFactory

        dec = DecoderFactory()
        async with websockets.connect(f"ws://127.0.0.1:{self.port}",
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            subs = {}
            while not self.stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.2)
                except asyncio.TimeoutError:
                    continue
                except websockets.ConnectionClosed:  # the server stopped
                    return
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg.get("op") == "advertise":
                        for c in msg["channels"]:
                            sid = len(subs) + 1
                            subs[sid] = c
                            schema = types.SimpleNamespace(
                                id=c["id"], name=c.get("schemaName", ""),
                                encoding=c.get("schemaEncoding", ""),
                                data=(base64.b64decode(c["schema"])
                                      if c.get("encoding") == "protobuf" else b""))
                            c["decode"] = (json.loads if c["encoding"] == "json" else
                                           dec.decoder_for("protobuf", schema))
                            self.channels[c["topic"]] = c
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": sid, "channelId": c["id"]} for sid, c in subs.items()]}))
                        self.ready.set()
                elif raw[0] == 1:  # message data: subscription, log time, payload
                    sid, ns = struct.unpack_from("<IQ", raw, 1)
                    c = subs[sid]
                    self.got.setdefault(c["topic"], []).append((ns, c["decode"](raw[13:])))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


def _positions(msgs):
    return np.array([read_points(m.data) for _, m in msgs])


def _wait_for(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.05)
    return cond()
