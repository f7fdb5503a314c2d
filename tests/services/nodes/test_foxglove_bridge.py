"""``limitrace foxglove``: a Foxglove WebSocket client sees the views advertised in
Foxglove's schemas and receives a bus sample's view once it subscribes."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from typing import Any

import pytest

from schemas import Mode, SafetyMode, encode, key
from services.nodes.foxglove_bridge import FoxgloveBridgeNode, FoxgloveSettings, parser

pytestmark = pytest.mark.fleet


def test_cli_options() -> None:
    a = parser().parse_args(["--port", "9000", "--host", "0.0.0.0"])
    assert (a.port, a.host) == (9000, "0.0.0.0")
    with pytest.raises(ValueError, match="port"):
        FoxgloveSettings(port=70000)


def test_a_client_sees_the_views_and_receives_a_sample(
    router_endpoint: str, client_session: Any
) -> None:
    import websockets

    from services.runtime import ZenohBus, ZenohSettings

    node = FoxgloveBridgeNode(FoxgloveSettings(port=0))
    zbus = ZenohBus(ZenohSettings(connect=(router_endpoint,)), clock="wall")
    stop = threading.Event()
    runner = threading.Thread(target=zbus.run, args=(node, stop), daemon=True)
    runner.start()
    pub = client_session.declare_publisher(key("safety/mode"))
    try:
        deadline = time.monotonic() + 30
        while node.server is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.server is not None, "the server did not start"

        async def session() -> tuple[dict[str, Any], dict[str, Any]]:
            url = f"ws://127.0.0.1:{node.port}"
            async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
                channels: dict[str, Any] = {}
                while "/foxglove/safety_mode" not in channels:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    for c in m.get("channels", []) if m["op"] == "advertise" else []:
                        channels[c["topic"]] = c
                ch = channels["/foxglove/safety_mode"]
                await ws.send(
                    json.dumps(
                        {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]}
                    )
                )
                t_end = time.monotonic() + 20
                while time.monotonic() < t_end:
                    msg = SafetyMode(mode=Mode(2), reasons=["operator: test"], source="operator")
                    msg.header.stamp = 12.5
                    pub.put(encode(msg))
                    try:
                        data = await asyncio.wait_for(ws.recv(), 0.5)
                    except TimeoutError:
                        continue
                    if isinstance(data, bytes) and data[0] == 0x01:
                        (sub_id,) = struct.unpack_from("<I", data, 1)
                        assert sub_id == 7
                        return channels, json.loads(data[1 + 4 + 8 :])
                raise AssertionError("no message on the subscribed view")

        channels, got = asyncio.run(session())
    finally:
        pub.undeclare()
        stop.set()
        runner.join(timeout=10)
        zbus.close()
    kinds = {t: (c["encoding"], c["schemaName"]) for t, c in channels.items()}
    assert kinds["/foxglove/cars"] == ("protobuf", "foxglove.SceneUpdate")
    assert kinds["/foxglove/lidar"] == ("protobuf", "foxglove.PointCloud")
    assert kinds["/foxglove/candidates"] == ("protobuf", "foxglove.SceneUpdate")
    assert kinds["/foxglove/safety_mode"] == ("json", "SafetyMode")
    assert got["mode"] == 2 and got["reasons"] == ["operator: test"]
    assert got["header"]["stamp"] == 12.5
