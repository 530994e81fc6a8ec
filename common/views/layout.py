"""The Foxglove layout that opens a veg run with the useful panels, built with the ``foxglove-sdk``
package's own layout types (``foxglove.layouts``), not hand-written JSON: the robot's front camera
with its detections and the graph, the demonstrator's camera with the hand keypoints, the 3D scene
of the graph in the rig's table frame, and the cost over time.

``veg export layout OUT.json [--rig R]`` writes it; ``docs/foxglove/veg-layout.json`` is the one for
``robot-0``, the first worker of ``veg imitate`` (a test checks it is what this module builds).
In Foxglove: Layouts, Import from file.
"""

from __future__ import annotations

from common import keys


def layout_json(rig: str = "robot-0", demo_rig: str = "demo", camera: str = "front") -> str:
    import foxglove.layouts as fl

    keys.check_rig(rig)
    keys.check_rig(demo_rig)

    def image(r: str, annotations: list[str], title: str):
        rgbd = "/" + keys.camera_rgbd(r, camera)
        return fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
            image_topic=f"{rgbd}/color", calibration_topic=f"{rgbd}/calibration",
            annotations={t: fl.ImageAnnotationSettings(visible=True) for t in annotations})))

    robot_cam = image(rig, ["/" + keys.objects_detections(rig, camera) + "/annotations"], f"{rig}: {camera} camera, detections")
    demo_cam = image(demo_rig, ["/" + keys.hands_keypoints(demo_rig, camera) + "/annotations"], f"{demo_rig}: {camera} camera, hand keypoints")
    scene = "/" + keys.graph_state(rig) + "/scene"
    three = fl.ThreeDeePanel(title=f"{rig}: the graph (anchor red, objects green, gripper blue, attended edges yellow)", config=fl.ThreeDeeConfig(
        fixed_frame=f"{rig}/table", follow_tf=f"{rig}/table",
        topics={scene: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    cost = "/" + keys.graph_state(rig) + "/cost"
    plot = fl.PlotPanel(title=f"{rig}: graph cost per step (Eq. 1)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{cost}.cost", label="cost", enabled=True),
               fl.PlotSeries(value="/" + keys.sim_robot_state(rig) + "/plot.gripper", label="gripper opening (m)", enabled=True)],
        show_legend=True))
    content = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.0, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1.0, content=robot_cam), fl.SplitItem(proportion=1.0, content=demo_cam)])),
        fl.SplitItem(proportion=1.0, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2.0, content=three), fl.SplitItem(proportion=1.0, content=plot)])),
    ])
    return fl.Layout(content=content).to_json()
