"""A Foxglove WebSocket client for the tests and the bench: the protocol as the Foxglove app speaks it
(the subprotocol ``foxglove.sdk.v1`` that foxglove-sdk 0.30 serves, the ws-protocol of
https://github.com/foxglove/ws-protocol), with protobuf messages decoded from the schemas
the server advertises (``google.protobuf``).  Real sockets, no mocks."""

from __future__ import annotations

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"


class FoxgloveClient:
    def __init__(self, url: str, origin: str | None = None, headers: dict | None = None):
        extra = dict(headers or {})
        self.ws = connect(url, subprotocols=[SUBPROTOCOL], origin=origin, additional_headers=extra, open_timeout=10)
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # id → the advertised channel
        self.status: list[dict] = []
        self._subs: dict[int, int] = {}  # subscription id → channel id
        self._types: dict[int, type] = {}
        self.received: list[tuple[str, int, bytes]] = []  # (topic, log time ns, payload)

    def close(self) -> None:
        self.ws.close()

    def pump(self, seconds: float, until=None) -> None:
        """Read messages for ``seconds`` (or until ``until()`` is true)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            try:
                m = self.ws.recv(timeout=max(0.01, min(0.2, end - time.monotonic())))
            except TimeoutError:
                continue
            if isinstance(m, str):
                j = json.loads(m)
                op = j.get("op")
                if op == "serverInfo":
                    self.server_info = j
                elif op == "advertise":
                    for c in j["channels"]:
                        self.channels[c["id"]] = c
                elif op == "unadvertise":
                    for i in j["channelIds"]:
                        self.channels.pop(i, None)
                elif op == "status":
                    self.status.append(j)
            elif m and m[0] == 0x01:
                sub, t = struct.unpack_from("<IQ", m, 1)
                ch = self._subs.get(sub)
                if ch is not None and ch in self.channels:
                    self.received.append((self.channels[ch]["topic"], t, bytes(m[13:])))

    def topic_id(self, topic: str) -> int:
        return next(i for i, c in self.channels.items() if c["topic"] == topic)

    def subscribe(self, topics) -> None:
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = self.topic_id(topic)
            subs.append({"id": sid, "channelId": self._subs[sid]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, topic: str, payload: bytes):
        """A received payload as a protobuf message (protobuf channels) or a dict (JSON channels)."""
        ch = self.channels[self.topic_id(topic)]
        if ch["encoding"] == "json":
            return json.loads(payload)
        cid = ch["id"]
        if cid not in self._types:
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for f in fds.file:
                pool.Add(f)
            self._types[cid] = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return self._types[cid].FromString(payload)

    def messages(self, topic: str) -> list:
        return [(t, self.decode(topic, p)) for tp, t, p in self.received if tp == topic]

    def advertise(self, topic: str, schema_name: str = "foxglove.Point3", cid: int = 1) -> int:
        self.ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [{"id": cid, "topic": topic, "encoding": "json", "schemaName": schema_name}],
                }
            )
        )
        return cid

    def publish(self, cid: int, msg) -> None:
        data = msg if isinstance(msg, bytes) else json.dumps(msg).encode()
        self.ws.send(b"\x01" + struct.pack("<I", cid) + data)
