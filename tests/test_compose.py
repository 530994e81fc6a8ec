"""compose.yaml, checked by parsing (no Docker engine here; `docker compose config` needs one)."""

from importlib.metadata import version

import pytest
import yaml

from common.bus import BusConfig
from common.cli import COMMANDS
from common.launcher import PLANNED
from tests.conftest import ROOT

pytestmark = pytest.mark.unit

COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]


def test_router_is_pinned_to_the_python_package_version():
    assert SERVICES["router"]["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"


def test_every_veg_service_is_a_client_of_the_router():
    for name, svc in SERVICES.items():
        if name == "router":
            continue
        env = svc["environment"]
        config = BusConfig.from_env(env)
        assert config.mode == "client" and config.connect == ("tcp/router:7447",), name
        assert "router" in svc["depends_on"], name
        command = svc["command"][0]
        assert command in COMMANDS or command in PLANNED, f"{name}: {command} is no veg command"


def test_gpu_reservations_for_perception_and_a_volume_for_the_recorder():
    for name in ("objects", "descriptors", "hands"):
        devices = SERVICES[name]["deploy"]["resources"]["reservations"]["devices"]
        assert devices[0]["capabilities"] == ["gpu"], name
    for name in ("sim", "camera", "graph", "controller", "recorder"):
        assert "deploy" not in SERVICES[name], name
    assert any(v.endswith(":/recordings") for v in SERVICES["recorder"]["volumes"])
    assert "recordings" in COMPOSE["volumes"]


def test_graph_and_controller_read_one_demonstration_and_the_detector_a_model():
    # `veg controller` on the graph cost with learned perception exits 2 without --demo; the
    # objects service without --model has nothing to run.
    def flag(name: str, f: str) -> str:
        cmd = SERVICES[name]["command"]
        assert f in cmd, f"{name}: no {f}"
        return cmd[cmd.index(f) + 1]
    assert flag("controller", "--demo") == flag("graph", "--demo")
    assert flag("controller", "--demo").endswith(".npz")
    assert flag("objects", "--model").startswith("/recordings/")
    for name in ("graph", "controller", "objects"):
        assert any(v.endswith(":/recordings") for v in SERVICES[name]["volumes"]), name


def test_scaled_objects_copies_split_frames_by_membership():
    """``docker compose up --scale objects=2`` starts identical containers: the command must not fix
    an index (both said "replica 0 of 1" and detected every frame twice), and its flags must parse."""
    from services.objects.config import ObjectsConfig

    cmd = SERVICES["objects"]["command"]
    assert cmd[cmd.index("--replicas") + 1] == "0" and "--replica" not in cmd
    ObjectsConfig(model="m.pt", replicas=0)  # by membership: accepted
