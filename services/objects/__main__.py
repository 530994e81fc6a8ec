"""``veg objects``: detect the trained objects in camera frames, publish detections with the frame's header.

``veg objects locate ...`` (``locate.main``): where a model sees the task's objects at a robot scene's reset.
"""

from __future__ import annotations

import sys

from common import keys
from common.config import add_dataclass_arguments, dataclass_from_args
from common.perception import replica_of
from common.service import ServiceRuntime, parse, service_parser
from common.training import choose_device, set_threads
from services.objects.config import DetectConfig, ObjectsConfig
from services.objects.node import ObjectsNode
from services.objects.service import ObjectsService


def main(argv: list[str] | None = None) -> int:
    verb = sys.argv[1:] if argv is None else argv
    if verb[:1] == ["locate"]:  # veg objects locate ...: a command, not the service
        from services.objects.locate import main as locate_main

        return locate_main(list(verb[1:]))
    parser = service_parser("objects", "Detect objects in veg/<rig>/camera/<camera>/rgbd, publish veg/<rig>/objects/<camera>/detections.")
    add_dataclass_arguments(parser, ObjectsConfig)

    def build(a) -> tuple[ObjectsConfig, ObjectsService]:  # a bad flag, VEG_REPLICA or model file: exit 2
        config = dataclass_from_args(ObjectsConfig, a)
        replica, replicas = (0, 1) if config.replicas == 0 else replica_of(config.replica, a.replicas)  # 0: by membership
        set_threads(config.threads)
        node = ObjectsNode.from_file(config.model, choose_device(config.device), camera=config.camera,
                                     cfg=DetectConfig(min_score=config.min_score))
        return config, ObjectsService(node, config.snapshot, replica=replica, replicas=replicas)

    args, (config, svc) = parse(parser, argv, build)
    with ServiceRuntime.from_args("objects", args) as rt:
        warm = svc.node.warm_up()  # before the liveliness token: the first frame of a chain step is then served in time
        rt.log.info("objects %s from %s; %s; warm-up %.2f s", ", ".join(svc.node.names), config.model,
                    "replicas by membership" if config.replicas == 0 else f"replica {svc.replica} of {svc.replicas}", warm)
        rt.perceive(svc, keys.camera_rgbd(rt.rig, config.camera), keys.objects_detections(rt.rig, config.camera), membership=config.replicas == 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
