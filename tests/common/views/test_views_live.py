"""``veg view``: a WebSocket client (the ``websockets`` package, speaking the Foxglove protocol as the
app does) connects, is advertised the view channels of what flows on the bus, subscribes, and
decodes the camera image it receives with the schema the server advertised."""

import asyncio
import base64
import json
import struct
import time

import numpy as np
import pytest

from common import keys
from common.messages import CameraCalibration, Header, RawImage, RGBDFrame, RobotState
from tests.helpers.ws import connect
from tests.conftest import free_port
from common.views.read import message_class

W, H = 40, 30


def frame(seq: int) -> RGBDFrame:
    color = np.full((H, W, 3), seq % 255, np.uint8)
    return RGBDFrame(header=Header(time.time_ns(), "front_optical", seq), color=RawImage.of(color, "rgb8"),
                     depth=RawImage.of(np.full((H, W), 700, np.uint16), "16UC1"),
                     calibration=CameraCalibration.pinhole(np.array([[40.0, 0, 20], [0, 40.0, 15], [0, 0, 1]]), W, H))


async def client(port: int, want: set[str], timeout: float = 30.0) -> tuple[dict[str, dict], bytes]:
    deadline = time.monotonic() + timeout
    ws = await connect(port, timeout)
    async with ws:
        channels: dict[str, dict] = {}
        subscribed = False
        while time.monotonic() < deadline:
            m = await asyncio.wait_for(ws.recv(), max(deadline - time.monotonic(), 0.1))
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
                if not subscribed and want <= channels.keys():
                    sub = [{"id": 1, "channelId": channels[f"/{keys.camera_rgbd('robot', 'front')}/color"]["id"]}]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                    subscribed = True
            elif subscribed and m[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                sub_id, _ = struct.unpack_from("<IQ", m, 1)
                assert sub_id == 1
                return channels, m[13:]
        raise AssertionError(f"advertised {sorted(channels)}, wanted {sorted(want)}")


@pytest.mark.process
def test_a_websocket_client_is_advertised_the_views_and_decodes_a_live_frame(procs, bus):
    port = free_port()
    view = procs.veg("view", "--port", str(port))
    rgbd = keys.camera_rgbd("robot", "front")
    cam, state = bus.publisher(rgbd, RGBDFrame), bus.publisher(keys.sim_robot_state("robot"), RobotState, reliable=True)
    assert cam.wait_matched(30), view.stdout.read() if view.poll() is not None else "veg view did not subscribe"
    want = {f"/{rgbd}/color", f"/{rgbd}/depth", f"/{rgbd}/calibration", "/tf", "/veg/robot/sim/robot/state/plot"}
    result: dict = {}

    def run_client():
        result["got"] = asyncio.run(client(port, want))

    import threading

    t = threading.Thread(target=run_client, daemon=True)
    t.start()
    seq = 0
    while t.is_alive() and seq < 400:  # the client needs a message after it subscribed
        cam.publish(frame(seq))
        state.publish(RobotState(header=Header.now("table"), t=seq, ee_position=np.array([0.1, 0.0, 0.2])))
        seq += 1
        t.join(0.1)
    assert "got" in result, "no image reached the WebSocket client"
    channels, payload = result["got"]
    color = channels[f"/{rgbd}/color"]
    assert (color["encoding"], color["schemaName"], color["schemaEncoding"]) == ("protobuf", "foxglove.RawImage", "protobuf")
    assert channels["/veg/robot/sim/robot/state/plot"]["encoding"] == "json"
    img = message_class("foxglove.RawImage", base64.b64decode(color["schema"])).FromString(payload)
    assert (img.width, img.height, img.encoding, img.frame_id) == (W, H, "rgb8", "robot/front_optical")
    assert len(img.data) == W * H * 3
    view.terminate()
    out, _ = view.communicate(timeout=30)
    assert view.returncode == 0 and "serving Foxglove views on ws://127.0.0.1" in out and "views out on" in out, out


@pytest.mark.unit
def test_view_refuses_bad_flags_before_serving(veg, tmp_path):
    r = veg("view", "--file", str(tmp_path / "none.mcap"))
    assert r.returncode == 2 and "no such recording" in r.stderr
    r = veg("view", "--port", "70000")
    assert r.returncode == 2 and "not a port" in r.stderr
    r = veg("view", "--topics", "veg//x")
    assert r.returncode == 2
