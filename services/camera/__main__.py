"""``veg camera``: publish RGB-D frames with calibration from the simulator, a recording or a folder."""

from __future__ import annotations

import sys

from common import keys
from common.bus import BusError, RemoteError
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import RenderRequest, RGBDFrame
from common.service import ServiceRuntime, parse_service_args, service_parser
from services.camera.config import CameraConfig
from services.camera.node import SourceError, make_source, run


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("camera", "Publish RGB-D frames on veg/<rig>/camera/<camera>/rgbd.")
    add_dataclass_arguments(parser, CameraConfig)
    args = parse_service_args(parser, argv)
    try:
        config = dataclass_from_args(CameraConfig, args)
        source = None if config.source == "sim" else make_source(config)  # bad folders/files fail here
    except (ValueError, SourceError) as e:
        parser.error(str(e))
    with ServiceRuntime.from_args("camera", args) as rt:
        if source is None:
            render_key = keys.rpc(args.rig, "sim", "render")

            def render(camera: str) -> RGBDFrame:
                return rt.bus.call(render_key, RenderRequest(camera=camera), RGBDFrame, timeout=config.render_timeout_s)

            source = make_source(config, render, rt.stop)
        key = keys.camera_rgbd(args.rig, config.camera)
        pub = rt.bus.publisher(key, RGBDFrame, reliable=config.source != "sim")
        if config.source != "sim" and not pub.wait_matched(5.0):
            rt.log.info("no subscriber on %s yet; publishing anyway", key)
        rt.ready()
        try:
            n = run(source, pub.publish, rt.stop, config.rate_hz, config.count)
        except RemoteError as e:
            rt.log.error("the simulator refused: %s", e)
            return 2 if e.kind == "ValueError" else 1  # an unknown camera is a config error: no restart
        except BusError as e:
            rt.log.error("%s", e)
            return 1
        rt.log.info("published %d frames on %s", n, key)
    return 0


if __name__ == "__main__":
    sys.exit(main())
