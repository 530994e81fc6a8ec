"""``veg camera``: publish RGB-D frames with calibration from the simulator, a recording or a folder."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.errors import BusError
from common.messages import RenderRequest, RGBDFrame
from common.procedures import SIM
from common.service import ServiceRuntime, parse, service_parser
from services.camera.config import CameraConfig
from services.camera.node import FrameSource, make_source, run


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("camera", "Publish RGB-D frames on veg/<rig>/camera/<camera>/rgbd.")
    add_dataclass_arguments(parser, CameraConfig)

    def build(a) -> tuple[CameraConfig, FrameSource | None]:
        config = dataclass_from_args(CameraConfig, a)
        return config, None if config.source == "sim" else make_source(config)  # bad folders/files fail here

    args, (config, source) = parse(parser, argv, build)
    with ServiceRuntime.from_args("camera", args) as rt:
        if source is None:
            source = make_source(config, lambda camera: rt.bus.call_procedure(
                rt.rig, SIM.render, RenderRequest(camera=camera), timeout=config.render_timeout_s), rt.stop)
        key = keys.camera_rgbd(rt.rig, config.camera)
        # A live simulator stream is best effort (a slow subscriber gets the latest frame); files, and a
        # capture of --count frames, are delivered whole: reliable and blocking, once a subscriber is matched.
        whole = config.source != "sim" or config.count > 0
        pub = rt.bus.publisher(key, RGBDFrame, reliable=whole)
        if whole and not pub.wait_matched(5.0):
            rt.log.info("no subscriber on %s yet; publishing anyway", key)
        rt.ready()
        try:
            n = run(source, pub.publish, rt.stop, config.rate_hz, config.count)
        except ValueError as e:  # declared by SIM.render: an unknown camera is a config error, no restart
            rt.log.error("the simulator refused: %s", e)
            return 2
        except BusError as e:
            rt.log.error("%s", e)
            return 1
        rt.log.info("published %d frames on %s", n, key)
    return 0


if __name__ == "__main__":
    sys.exit(main())
