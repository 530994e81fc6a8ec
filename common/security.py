"""A bus where only authenticated processes join and each role does only its part.

With ``--certs DIR`` (``VEG_BUS_CERTS``; the folder ``veg certs make`` writes) a process speaks TLS
with mutual authentication: it shows ``DIR/<role>.pem`` (its role: the service's name, ``veg`` for
a person's commands, ``VEG_BUS_ROLE`` to choose) and trusts only peers signed by ``DIR/ca.pem``;
a process without such a certificate cannot join. ``veg router --certs DIR`` also enforces Zenoh's
access control by certificate common name (:func:`access_control`):

* only the ``controller`` (and ``replay``) may publish actions or call the simulator's
  state-changing procedures (``reset``, ``step``, ``demo_step``) on robot rigs;
* only the ``graph`` may publish graph states; only ``objects``, ``hands``, ``descriptors``, ``tcn`` their
  perception streams; only ``sim`` and ``camera`` camera frames;
* a liveliness token ``veg/<rig>/@alive/<service>/...`` only by that service's role.

* camera frames are delivered only to the roles that use them (:data:`FRAME_READERS`): a subscription
  to ``veg/*/camera/**`` from any other (the simulator, the camera, replay) is refused, and no frame
  is sent to it.

Not restricted yet: who may read the other streams, the demo rig's procedures, and ``replay`` (it
republishes anything). Everything else is allowed to every authenticated role.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

# The roles a certificate can be made for (``veg certs make``), each with its rights below; "veg" is
# a person at the CLI, "router" the router's own.
ROLES = ("router", "controller", "sim", "camera", "objects", "hands", "descriptors", "tcn", "graph", "recorder", "replay", "veg")

ROBOT_RIGS = "veg/robot$*"  # robot, robot-1, ... (a Zenoh key expression's chunk wildcard)
ANY_RIG = "veg/*"

# rule id -> (message kinds, key expressions, the roles allowed to do it: every other role is denied)
OWNED: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "actions": (("put",), (f"{ANY_RIG}/sim/robot/action",), ("controller", "replay")),
    "sim-state-changes": (("query",), tuple(f"{ROBOT_RIGS}/@rpc/sim/{p}" for p in ("reset", "step", "demo_step")), ("controller",)),
    "graph-states": (("put",), (f"{ANY_RIG}/graph/**",), ("graph", "replay")),
    "objects": (("put",), (f"{ANY_RIG}/objects/**",), ("objects", "replay")),
    "hands": (("put",), (f"{ANY_RIG}/hands/**",), ("hands", "replay")),
    "descriptors": (("put",), (f"{ANY_RIG}/descriptors/**",), ("descriptors", "replay")),
    "tcn": (("put",), (f"{ANY_RIG}/tcn/**",), ("tcn", "replay")),
    "frames": (("put",), (f"{ANY_RIG}/camera/**",), ("sim", "camera", "replay")),
}
# Who may read camera frames: the services that use them, the recorder and the controller (its final
# rollouts' recording), and a person at the CLI (veg echo, veg view); the simulator and the camera
# publish them and have no business subscribing.
FRAME_READERS = ("objects", "hands", "descriptors", "tcn", "graph", "recorder", "controller", "veg")
TOKEN_OWNERS = ("sim", "camera", "objects", "hands", "descriptors", "tcn", "graph", "recorder", "controller", "replay")


def check_certs(folder: str, role: str | None = None) -> None:
    """ValueError naming what is missing in ``folder`` (the CA; ``role``'s certificate and key where
    given), before any work starts."""
    d = Path(folder)
    if role is not None and role not in ROLES:
        raise ValueError(f"bus role {role!r}: expected one of {', '.join(ROLES)} (VEG_BUS_ROLE)")
    for name in ("ca.pem",) + ((f"{role}.pem", f"{role}.key") if role else ()):
        if not (d / name).is_file():
            raise ValueError(f"--certs {folder}: no {name} (make them with `veg certs make {folder}`)")


def insert_tls(conf: Any, folder: str, role: str, listen: bool) -> None:
    """TLS with mutual authentication into a ``zenoh.Config``: the role's key and certificate, the CA."""
    d = Path(folder).resolve()
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(d / "ca.pem")))
    conf.insert_json5("transport/link/tls/enable_mtls", "true")
    side = "listen" if listen else "connect"
    conf.insert_json5(f"transport/link/tls/{side}_private_key", json.dumps(str(d / f"{role}.key")))
    conf.insert_json5(f"transport/link/tls/{side}_certificate", json.dumps(str(d / f"{role}.pem")))


def access_control() -> dict:
    """The router's Zenoh access control: allowed by default, each owned action denied to every
    role but its owners (module docstring)."""
    rules: list[dict] = []
    policies: list[dict] = []
    subjects = [{"id": role, "cert_common_names": [role]} for role in ROLES]
    for rule_id, (messages, key_exprs, owners) in OWNED.items():
        rules.append({"id": rule_id, "messages": list(messages), "flows": ["ingress"], "permission": "deny", "key_exprs": list(key_exprs)})
        policies.append({"rules": [rule_id], "subjects": [r for r in ROLES if r not in owners]})
    # reading frames: neither a subscription from, nor a frame to, a role that does not use them
    rules.append({"id": "frames-subscribe", "messages": ["declare_subscriber"], "flows": ["ingress"], "permission": "deny",
                  "key_exprs": [f"{ANY_RIG}/camera/**"]})
    rules.append({"id": "frames-deliver", "messages": ["put"], "flows": ["egress"], "permission": "deny", "key_exprs": [f"{ANY_RIG}/camera/**"]})
    policies.append({"rules": ["frames-subscribe", "frames-deliver"], "subjects": [r for r in ROLES if r not in FRAME_READERS and r != "router"]})
    for owner in TOKEN_OWNERS:
        rule_id = f"token-{owner}"
        rules.append({"id": rule_id, "messages": ["liveliness_token"], "flows": ["ingress"], "permission": "deny",
                      "key_exprs": [f"{ANY_RIG}/@alive/{owner}/**"]})
        policies.append({"rules": [rule_id], "subjects": [r for r in ROLES if r != owner]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects, "policies": policies}
