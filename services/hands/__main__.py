"""``veg hands``: keypoints, aperture and grasp state of the demonstrator's hand from RGB-D frames."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.messages import HandKeypoints, RGBDFrame, encode
from common.service import ServiceRuntime, parse_service_args, service_parser
from common.training import ModelFileError
from services.hands.config import HandsConfig
from services.hands.mediapipe_backend import BackendError
from services.hands.node import HandsNode, make_backend


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("hands", "Publish hand keypoints on veg/<rig>/hands/<camera>/keypoints.")
    add_dataclass_arguments(parser, HandsConfig)
    args = parse_service_args(parser, argv)
    try:
        config = dataclass_from_args(HandsConfig, args)
        backend = make_backend(config)  # a missing/damaged model file or MediaPipe environment fails here
    except (ValueError, ModelFileError, BackendError) as e:
        parser.error(str(e))
    node = HandsNode(config, backend)
    bad = {"frames": 0}
    with ServiceRuntime.from_args("hands", args) as rt:
        out_key = keys.hands_keypoints(args.rig, config.camera)
        pub = rt.bus.publisher(out_key, HandKeypoints)

        def on_frame(frame: RGBDFrame) -> None:
            try:
                msg = node.process(frame)
            except ValueError as e:
                bad["frames"] += 1
                rt.log.warning("dropped frame seq %d: %s (%d so far)", frame.header.seq, e, bad["frames"])
                return
            pub.put_raw(encode(msg), HandKeypoints.encoding())  # keeps the source frame's header (seq)

        sub = rt.bus.subscribe(keys.camera_rgbd(args.rig, config.camera), RGBDFrame, on_frame, mode="latest")
        rt.wait(stats_every=30.0, stats=lambda: {**sub.stats.as_dict(), "unreadable_frames": bad["frames"]})
    node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
