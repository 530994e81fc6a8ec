# veg across hosts: a zenohd router and one container per service, each a Zenoh client of it.
#   docker compose --profile perception up      # router, sim, camera, recorder, graph, controller + perception
# The controller and the graph read /recordings/demo_graph.npz (`veg demo parse demo.mcap --out ...`);
# the objects service reads /recordings/objects.pt (`veg train objects`). Put both in the volume first.
# The router's image is pinned to the eclipse-zenoh Python package's version (1.10.2):
# version skew between router and clients breaks links.

x-veg: &veg
  build: .
  image: veg:0.1.0
  restart: unless-stopped
  depends_on: [router]
  environment: &veg-env
    VEG_BUS_MODE: client
    VEG_BUS_CONNECT: tcp/router:7447
    VEG_LOG: INFO

x-gpu: &gpu
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: 1
            capabilities: [gpu]

services:
  router:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    ports:
      - "7447:7447"
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]

  sim:
    <<: *veg
    command: ["sim", "--rig", "robot"]

  camera:
    <<: *veg
    command: ["camera", "--rig", "robot", "--source", "sim"]

  graph:
    <<: *veg
    command: ["graph", "--rig", "robot", "--demo", "/recordings/demo_graph.npz"]
    volumes:
      - recordings:/recordings

  controller:
    <<: *veg
    command: ["controller", "--rig", "robot", "--demo", "/recordings/demo_graph.npz"]
    volumes:
      - recordings:/recordings

  recorder:
    <<: *veg
    # A restart never truncates: it records to /recordings/veg.1.mcap, veg.2.mcap ... (the
    # series `veg info` / `veg replay /recordings/veg.mcap` take whole). No --overwrite here.
    command: ["record", "--out", "/recordings/veg.mcap"]
    volumes:
      - recordings:/recordings

  # Perception services: each scales on its own (docker compose up --scale objects=2).
  objects:
    <<: [*veg, *gpu]
    profiles: [perception]
    # --replicas 0: copies split the frames by membership (their liveliness tokens), so --scale objects=N just works
    command: ["objects", "--rig", "robot", "--model", "/recordings/objects.pt", "--device", "auto", "--replicas", "0"]
    volumes:
      - recordings:/recordings

  descriptors:
    <<: [*veg, *gpu]
    profiles: [perception]
    command: ["descriptors", "--rig", "robot", "--model", "/recordings/descriptors.pt", "--device", "auto"]
    volumes:
      - recordings:/recordings

  hands:
    <<: [*veg, *gpu]
    profiles: [perception]
    command: ["hands", "--rig", "demo"]

volumes:
  recordings:
