"""A `foxglove.websocket.v1` client for the live-view tests (Python `websockets`, no Foxglove
code), and the comparison of what it received with the recording (Python `mcap`).

    live_client.py listen URI OUT.json TOPIC...   subscribe to TOPICs, read until the server
                                                  closes; OUT.json: advertised channels and
                                                  received messages (log time, base64 payload)
    live_client.py slow URI OUT.json STALL_S TOPIC...
                                                  as listen, but reads nothing for STALL_S
                                                  after subscribing (4 KiB receive buffer),
                                                  then reads until the server closes
    live_client.py stall URI READY_FILE TOPIC...  subscribe, then never read again (until the
                                                  server closes the connection or 600 s pass)
    live_client.py layout LAYOUT.json REC.mcap    JSON on stdout: the layout's plotted paths
                                                  (`/topic.field`) and those whose topic or
                                                  field the recording's schemas lack
    live_client.py compare OUT.json REC.mcap      JSON on stdout: per topic received, matched
                                                  (same payload at the same log time in the
                                                  recording), mismatched, and the channel
                                                  fields compared with the recording's

Protocol (https://github.com/foxglove/ws-protocol, v1): the subprotocol header
`foxglove.websocket.v1`; the server's text ops `serverInfo` and `advertise` (channels with id,
topic, encoding, schemaName, schema, schemaEncoding); the client's `subscribe` op; binary
message data frames: opcode 0x01, u32 LE subscription id, u64 LE log time [ns], payload.
"""

import base64
import json
import socket
import struct
import sys
import time
from urllib.parse import urlparse

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

# The v1 protocol's subprotocol names: `foxglove.websocket.v1` (the spec's original name) and
# `foxglove.sdk.v1` (what the `foxglove` crate's server negotiates since the SDK renamed it;
# the same messages). `foxglove.sdk.v1.1` (schema tables) is not offered.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
OP_MESSAGE_DATA = 0x01


def open_ws(uri, max_queue, rcvbuf=None):
    sock = None
    if rcvbuf is not None:
        # A small receive buffer, set before connecting (the TCP window follows it): the
        # kernel holds little for a client that does not read.
        host, port = urlparse(uri).hostname, urlparse(uri).port
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.connect((host, port))
    ws = connect(
        uri,
        sock=sock,
        subprotocols=SUBPROTOCOLS,
        proxy=None,
        compression=None,
        max_size=None,
        max_queue=max_queue,
        open_timeout=20,
        ping_interval=None,
    )
    if ws.subprotocol not in SUBPROTOCOLS:
        raise SystemExit(f"server chose subprotocol {ws.subprotocol!r}, not one of {SUBPROTOCOLS}")
    return ws


def subscribe(ws, topics, timeout_s=20.0):
    """Reads advertisements until every topic is advertised, subscribes to them; returns the
    advertised channels by id and the subscription id -> topic map."""
    channels = {}
    deadline = time.monotonic() + timeout_s
    server_info = None
    while not all(any(c["topic"] == t for c in channels.values()) for t in topics):
        left = deadline - time.monotonic()
        if left <= 0:
            raise SystemExit(
                f"not advertised within {timeout_s} s: "
                f"{[t for t in topics if not any(c['topic'] == t for c in channels.values())]}"
            )
        msg = ws.recv(timeout=left)
        if isinstance(msg, bytes):
            continue
        op = json.loads(msg)
        if op.get("op") == "serverInfo":
            server_info = op
        elif op.get("op") == "advertise":
            for c in op["channels"]:
                channels[c["id"]] = c
        elif op.get("op") == "unadvertise":
            for cid in op["channelIds"]:
                channels.pop(cid, None)
    if server_info is None:
        raise SystemExit("no serverInfo before the advertisements")
    subs = {}
    req = []
    for i, t in enumerate(topics):
        cid = next(c["id"] for c in channels.values() if c["topic"] == t)
        subs[i + 1] = t
        req.append({"id": i + 1, "channelId": cid})
    ws.send(json.dumps({"op": "subscribe", "subscriptions": req}))
    return channels, subs


def listen(uri, out, topics, stall_s=0.0):
    if stall_s > 0:
        # A slow client: a small receive buffer and a one-frame queue, so the kernel and
        # websockets hold little, and no read at all for stall_s after subscribing.
        ws = open_ws(uri, max_queue=1, rcvbuf=4096)
    else:
        ws = open_ws(uri, max_queue=None)
    channels, subs = subscribe(ws, topics)
    if stall_s > 0:
        time.sleep(stall_s)
    received = {t: [] for t in topics}
    other_binary = 0
    while True:
        try:
            msg = ws.recv()
        except ConnectionClosed:
            break
        if not isinstance(msg, bytes):
            continue
        if len(msg) < 13 or msg[0] != OP_MESSAGE_DATA:
            other_binary += 1
            continue
        sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
        topic = subs.get(sub_id)
        if topic is None:
            raise SystemExit(f"message for unknown subscription {sub_id}")
        received[topic].append([log_time, base64.b64encode(msg[13:]).decode()])
    with open(out, "w") as f:
        json.dump(
            {
                "subprotocol": ws.subprotocol,
                "channels": [c for c in channels.values() if c["topic"] in topics],
                "received": received,
                "other_binary": other_binary,
            },
            f,
        )


def stall(uri, ready, topics):
    # max_queue=1: once one frame waits unread, websockets stops reading the socket, so the
    # kernel buffers fill and the server's sends to this client back up.
    ws = open_ws(uri, max_queue=1, rcvbuf=4096)
    subscribe(ws, topics)
    with open(ready, "w") as f:
        f.write("subscribed\n")
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        time.sleep(0.2)
        if ws.protocol.state.name == "CLOSED":
            break


def compare(out, rec):
    from mcap.reader import make_reader

    with open(out) as f:
        got = json.load(f)
    topics = list(got["received"].keys())
    by_topic = {t: {} for t in topics}
    rec_channels = {}
    with open(rec, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics):
            by_topic[channel.topic].setdefault(message.log_time, []).append(message.data)
            rec_channels[channel.topic] = {
                "encoding": channel.message_encoding,
                "schemaName": schema.name if schema else "",
                "schemaEncoding": schema.encoding if schema else "",
                "schema": schema.data if schema else b"",
            }
    result = {"topics": {}, "channels": {}, "subprotocol": got["subprotocol"]}
    for t in topics:
        recs = by_topic[t]
        matched = mismatched = 0
        first_mismatch = None
        times = []
        for log_time, b64 in got["received"][t]:
            data = base64.b64decode(b64)
            times.append(log_time)
            if data in recs.get(log_time, []):
                matched += 1
            else:
                mismatched += 1
                if first_mismatch is None:
                    first_mismatch = {
                        "log_time": log_time,
                        "live": data[:200].hex(),
                        "recorded": [d[:200].hex() for d in recs.get(log_time, [])],
                    }
        window = 0
        if times:
            lo, hi = min(times), max(times)
            window = sum(len(v) for k, v in recs.items() if lo <= k <= hi)
        result["topics"][t] = {
            "received": len(got["received"][t]),
            "matched": matched,
            "mismatched": mismatched,
            "first_mismatch": first_mismatch,
            "recorded_total": sum(len(v) for v in recs.values()),
            "recorded_in_window": window,
            "in_order": times == sorted(times),
        }
    for c in got["channels"]:
        r = rec_channels.get(c["topic"])
        if r is None:
            result["channels"][c["topic"]] = {"equal": False, "why": "not in the recording"}
            continue
        if c.get("schemaEncoding") == "protobuf":
            live_schema = base64.b64decode(c["schema"])
        else:
            live_schema = c["schema"].encode()
        diffs = [
            k
            for k, a, b in [
                ("encoding", c["encoding"], r["encoding"]),
                ("schemaName", c["schemaName"], r["schemaName"]),
                ("schemaEncoding", c.get("schemaEncoding"), r["schemaEncoding"]),
                ("schema", live_schema, r["schema"]),
            ]
            if a != b
        ]
        result["channels"][c["topic"]] = {"equal": not diffs, "differs": diffs}
    json.dump(result, sys.stdout)


def layout(path, rec):
    from mcap.reader import make_reader

    with open(path) as f:
        lay = json.load(f)
    paths = []
    for panel in lay["configById"].values():
        for p in panel.get("paths", []):
            paths.append(p["value"])
        if "topicPath" in panel:
            paths.append(panel["topicPath"])
    props = {}
    with open(rec, "rb") as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        if schema is None:
            props[ch.topic] = set()
        elif schema.encoding == "jsonschema":
            props[ch.topic] = set(json.loads(schema.data).get("properties", {}).keys())
        elif schema.encoding == "protobuf":
            from google.protobuf import descriptor_pb2

            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            package, _, name = schema.name.rpartition(".")
            props[ch.topic] = {
                f.name
                for fd in fds.file
                if fd.package == package
                for m in fd.message_type
                if m.name == name
                for f in m.field
            }
        else:
            props[ch.topic] = set()
    missing = []
    for p in paths:
        topic, _, field = p.partition(".")
        if topic not in props or (field and field.split(".")[0] not in props[topic]):
            missing.append(p)
    json.dump({"paths": paths, "missing": missing}, sys.stdout)


def main():
    mode = sys.argv[1]
    if mode == "listen":
        listen(sys.argv[2], sys.argv[3], sys.argv[4:])
    elif mode == "slow":
        listen(sys.argv[2], sys.argv[3], sys.argv[5:], stall_s=float(sys.argv[4]))
    elif mode == "stall":
        stall(sys.argv[2], sys.argv[3], sys.argv[4:])
    elif mode == "layout":
        layout(sys.argv[2], sys.argv[3])
    elif mode == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown mode {mode}")


if __name__ == "__main__":
    main()
