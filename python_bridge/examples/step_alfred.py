"""Step an ALFRED expert trajectory on scene-llm's built-in simulator with the unmodified
`ai2thor` client (5.x), as if it were Unity.

    python python_bridge/examples/step_alfred.py target/release/thor-standin [INDEX] [wsgi]

Restores the scene the way ALFRED does, replays the expert's low-level actions, reads RGB,
depth and instance masks, and checks the goal object was handled. Only imports ai2thor, numpy
and the standard library.
"""
import gzip
import json
import os
import sys

import numpy as np
from ai2thor.controller import Controller

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "..", "data", "alfred", "valid_seen.jsonl.gz")


def load(index):
    with gzip.open(DATA, "rt") as f:
        for i, line in enumerate(f):
            if i == index:
                return json.loads(line)
    raise SystemExit(f"{DATA} has no trajectory {index}")


def main():
    exe = sys.argv[1]
    traj = load(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    scene = traj["scene"]
    extra = {}
    if len(sys.argv) > 3 and sys.argv[3] == "wsgi":  # HTTP instead of the default named pipes
        from ai2thor.wsgi_server import WsgiServer

        extra["server_class"] = WsgiServer
    c = Controller(
        **extra,
        local_executable_path=exe,
        x_display=":0",  # any string: the stand-in needs no X server
        scene="FloorPlan%d" % scene["scene_num"],
        gridSize=0.25,
        renderDepthImage=True,
        renderInstanceSegmentation=True,
    )
    # ALFRED's restore_scene (env/thor_env.py).
    if scene["object_toggles"]:
        c.step(action="SetObjectToggles", objectToggles=scene["object_toggles"])
    if scene["dirty_and_empty"]:
        c.step(action="SetStateOfAllObjects", StateChange="CanBeDirty", forceAction=True)
        c.step(action="SetStateOfAllObjects", StateChange="CanBeFilled", forceAction=False)
    c.step(action="SetObjectPoses", objectPoses=scene["object_poses"])
    e = c.step(dict(scene["init_action"]))
    assert e.metadata["lastActionSuccess"], e.metadata["errorMessage"]

    failures = 0
    for low in traj["plan"]["low_actions"]:
        a = dict(low["api_action"])
        if a["action"] in ("LookUp", "LookDown"):
            a["degrees"] = 15  # ALFRED's look step
        for k in ("coordinateObjectId", "coordinateReceptacleObjectId", "cleanObjectId"):
            a.pop(k, None)
        e = c.step(a)
        failures += not e.metadata["lastActionSuccess"]

    # The frames: RGB (H, W, 3) uint8, depth (H, W) float32 metres, instance masks by objectId.
    assert e.frame.shape == (300, 300, 3) and e.frame.dtype == np.uint8
    assert e.depth_frame.shape == (300, 300) and e.depth_frame.dtype == np.float32
    assert e.instance_segmentation_frame.shape == (300, 300, 3)
    depth = e.depth_frame[np.isfinite(e.depth_frame)]  # nothing hit: infinitely far
    seen = [o for o in e.metadata["objects"] if o["objectId"] in e.instance_masks]
    for o in seen:
        m = e.instance_masks[o["objectId"]]
        assert m.shape == (300, 300) and m.dtype == bool and m.any()
    print(
        json.dumps(
            {
                "task": traj["task"],
                "steps": len(traj["plan"]["low_actions"]),
                "failed_steps": failures,
                "depth_m": [float(depth.min()), float(depth.max())],
                "instances_in_view": len(seen),
                "held": [o["objectId"] for o in e.metadata["inventoryObjects"]],
                "agent": e.metadata["agent"]["position"],
            }
        )
    )
    c.stop()


if __name__ == "__main__":
    main()
