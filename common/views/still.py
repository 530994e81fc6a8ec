"""``veg export still IN.mcap OUT.png``: the layout's panels drawn with matplotlib from a recording's
Foxglove view channels, each read back by the schema the file registered (common.views.read), at
one moment of the recording: the camera image with its annotations, the graph's 3D scene, the
cost and the gripper opening over time. A picture of what Foxglove shows, for the README and for
a machine without a browser; it is not a screenshot of Foxglove itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common import keys


def _ns(ts) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def _rgb(c) -> tuple[float, float, float]:
    return (c.r, c.g, c.b)


def _at(series: list[tuple[int, object]], t_ns: int):
    """The last message at or before ``t_ns`` (the first if none is)."""
    best = series[0]
    for t, m in series:
        if t <= t_ns:
            best = (t, m)
    return best[1]


def render_still(src: str | Path, out: str | Path, rig: str = "robot-0", camera: str = "front", at: float = 0.5) -> Path:
    """Draw the still of ``rig`` at fraction ``at`` (0..1) of the recording's graph steps (of its
    frames when it has no graph). ValueError naming what the recording lacks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.views.read import read_views

    rgbd = "/" + keys.camera_rgbd(rig, camera)
    scene_t, cost_t = "/" + keys.graph_state(rig) + "/scene", "/" + keys.graph_state(rig) + "/cost"
    ann_t = "/" + keys.objects_detections(rig, camera) + "/annotations"
    plot_t = "/" + keys.sim_robot_state(rig) + "/plot"
    views = read_views(src)
    if f"{rgbd}/color" not in views:
        have = sorted({t.rsplit("/", 1)[0] for t in views if t.endswith("/color")})
        raise ValueError(f"{src}: no Foxglove view {rgbd}/color (the camera images in it: {', '.join(have) or 'none'}; "
                         "veg export foxglove adds views to a recording without them)")
    base = views.get(scene_t) or views[f"{rgbd}/color"]
    t_ns = base[min(int(round(at * (len(base) - 1))), len(base) - 1)][0]
    fig = plt.figure(figsize=(13, 7.5))
    grid = fig.add_gridspec(2, 2, height_ratios=[2.2, 1])

    ax = fig.add_subplot(grid[0, 0])
    img = _at(views[f"{rgbd}/color"], t_ns)
    if hasattr(img, "format"):  # a foxglove.CompressedImage (veg record --view-images jpeg|png)
        import cv2

        ax.imshow(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1])
    else:
        ax.imshow(np.frombuffer(img.data, np.uint8).reshape(img.height, img.width, 3))
    if ann_t in views:
        a = _at(views[ann_t], t_ns)
        for p in a.points:
            xy = np.array([[q.x, q.y] for q in p.points])
            if len(xy):
                if p.fill_color.a > 0:  # a mask's outline: filled see-through, as Foxglove draws it
                    ax.fill(*xy.T, color=_rgb(p.fill_color), alpha=p.fill_color.a, lw=0)
                ax.plot(*np.vstack([xy, xy[:1]]).T, color=_rgb(p.outline_color), lw=1.5)
        for tx in a.texts:
            ax.text(tx.position.x, tx.position.y, tx.text, color=_rgb(tx.text_color), fontsize=8,
                    bbox={"facecolor": "black", "alpha": 0.5, "pad": 1, "lw": 0})
    ax.set_title(f"{rgbd}/color + {ann_t}", fontsize=8)
    ax.axis("off")

    ax3 = fig.add_subplot(grid[0, 1], projection="3d")
    if scene_t in views:
        (entity,) = _at(views[scene_t], t_ns).entities
        for line in entity.lines:
            pts = np.array([[p.x, p.y, p.z] for p in line.points]).reshape(-1, 2, 3)
            for a_, b_ in pts:
                ax3.plot(*np.stack([a_, b_]).T, color=_rgb(line.color), lw=2)
        for s in entity.spheres:
            ax3.scatter([s.pose.position.x], [s.pose.position.y], [s.pose.position.z], color=[_rgb(s.color)], s=2000 * s.size.x)
        for tx in entity.texts:
            ax3.text(tx.pose.position.x, tx.pose.position.y, tx.pose.position.z, tx.text, fontsize=8)
        pts = np.array([[q.pose.position.x, q.pose.position.y, q.pose.position.z] for q in entity.spheres]).reshape(-1, 3)
        if len(pts):  # one scale on every axis (a table-top scene is flat; matplotlib would stretch it)
            mid, half = 0.5 * (pts.min(0) + pts.max(0)), max(0.5 * float(np.ptp(pts, axis=0).max()), 0.06) * 1.15
            ax3.set_xlim(mid[0] - half, mid[0] + half)
            ax3.set_ylim(mid[1] - half, mid[1] + half)
            ax3.set_zlim(max(mid[2] - half, -0.01), max(mid[2] - half, -0.01) + 2 * half)
            ax3.set_box_aspect((1, 1, 1))
        ax3.set_title(f"{scene_t} in frame {entity.frame_id}\n(anchor red, objects green, gripper blue, attended edges yellow)", fontsize=8)
    else:
        ax3.set_title(f"no {scene_t} in this recording", fontsize=8)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.view_init(elev=25, azim=-60)

    axc = fig.add_subplot(grid[1, :])
    t0 = base[0][0]
    if cost_t in views:
        ts = np.array([(t - t0) / 1e9 for t, _ in views[cost_t]])
        cost = np.array([np.nan if m["cost"] is None else m["cost"] for _, m in views[cost_t]], float)
        axc.plot(ts, cost, ".-", color="tab:red", lw=1, ms=3, label=f"{cost_t} .cost")
    axc.set_xlabel("log time (s)")
    axc.set_ylabel("graph cost")
    if plot_t in views:
        ax2 = axc.twinx()
        ts = np.array([(t - t0) / 1e9 for t, _ in views[plot_t]])
        ax2.plot(ts, [m["gripper"] for _, m in views[plot_t]], color="tab:blue", lw=1, label=f"{plot_t} .gripper")
        ax2.set_ylabel("gripper opening (m)")
        ax2.legend(loc="upper right", fontsize=8)
    axc.axvline((t_ns - t0) / 1e9, color="k", lw=0.8, ls="--")
    if cost_t in views:
        axc.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{Path(src).name}: the Foxglove views of {rig}, drawn with matplotlib from the recording's view channels "
                 f"(t = {(t_ns - t0) / 1e9:.1f} s)", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
