"""``veg descriptors``: dense descriptor images of camera frames, with each frame's header."""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.service import ServiceRuntime, parse, service_parser
from common.training import choose_device, set_threads
from services.descriptors.config import DescriptorsConfig
from services.descriptors.node import DescriptorsNode
from services.descriptors.service import DescriptorsService


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("descriptors", "Descriptor images of veg/<rig>/camera/<camera>/rgbd on veg/<rig>/descriptors/<camera>/image.")
    add_dataclass_arguments(parser, DescriptorsConfig)

    def build(a) -> tuple[DescriptorsConfig, DescriptorsService]:  # a bad flag or model file: exit 2
        config = dataclass_from_args(DescriptorsConfig, a)
        set_threads(config.threads)
        return config, DescriptorsService(DescriptorsNode.from_file(config.model, choose_device(config.device), config.crop_margin))

    args, (config, svc) = parse(parser, argv, build)
    with ServiceRuntime.from_args("descriptors", args) as rt:
        rt.log.info("descriptors (D=%d, model %s) of camera %s", svc.node.dim, svc.node.model_id, config.camera)
        rt.perceive(svc, keys.camera_rgbd(rt.rig, config.camera), keys.descriptors_image(rt.rig, config.camera))
    return 0


if __name__ == "__main__":
    sys.exit(main())
