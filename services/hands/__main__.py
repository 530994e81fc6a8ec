"""``veg hands``: keypoints, aperture and grasp state of the demonstrator's hand from RGB-D frames."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from services.hands.config import HandsConfig
from services.hands.mediapipe_backend import BackendError
from services.hands.node import HandsNode, make_backend
from services.hands.service import HandsService


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("hands", "Publish hand keypoints on veg/<rig>/hands/<camera>/keypoints.")
    add_dataclass_arguments(parser, HandsConfig)

    def build(a) -> tuple[HandsConfig, HandsService]:  # a bad flag, model file or MediaPipe environment: exit 2
        config = dataclass_from_args(HandsConfig, a)
        try:
            backend = make_backend(config)
        except BackendError as e:
            raise ValueError(str(e)) from None
        return config, HandsService(HandsNode(config, backend))

    args, (config, svc) = parse(parser, argv, build)
    try:
        with ServiceRuntime.from_args("hands", args) as rt:
            rt.perceive(svc, keys.camera_rgbd(rt.rig, config.camera), keys.hands_keypoints(rt.rig, config.camera), stats_every=30.0)
    finally:
        svc.node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
