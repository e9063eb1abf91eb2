# The Python half of scene-llm's AI2-THOR bridge: everything that differs between ai2thor
# 2.1.0 (ALFRED's pin) and 5.x stays here, behind four calls the Rust side makes.
import importlib
import json
import os

import ai2thor
import ai2thor.controller


def version():
    return getattr(ai2thor, "__version__", "0")


def _major():
    try:
        return int(version().split(".")[0])
    except ValueError:
        return 0


def start(config_json):
    """A started Controller with ALFRED's settings (gen/constants.py, env/thor_env.py)."""
    cfg = json.loads(config_json)
    if cfg.get("home"):
        os.environ["HOME"] = cfg["home"]
    major = _major()
    if major == 2:
        c = ai2thor.controller.Controller(quality=cfg["quality"])
        if cfg.get("executable"):
            c.local_executable_path = cfg["executable"]
        c.start(
            x_display=cfg["x_display"],
            player_screen_width=cfg["width"],
            player_screen_height=cfg["height"],
        )
        return c
    if major >= 3:
        kwargs = dict(
            quality=cfg["quality"],
            width=cfg["width"],
            height=cfg["height"],
            x_display=cfg["x_display"],
            gridSize=0.25,
            renderDepthImage=True,
            renderInstanceSegmentation=True,
            visibilityDistance=1.5,
            server_timeout=cfg["server_timeout_s"],
        )
        if cfg.get("executable"):
            kwargs["local_executable_path"] = cfg["executable"]
        if cfg.get("platform"):
            platforms = importlib.import_module("ai2thor.platform")
            kwargs["platform"] = getattr(platforms, cfg["platform"])
        return ai2thor.controller.Controller(**kwargs)
    raise RuntimeError("ai2thor %s is not supported (2.1.0 and 5.x are)" % version())


def restore(c, scene_json):
    """ALFRED's reset + restore_scene + init_action; returns the last event."""
    scene = json.loads(scene_json)
    name = "FloorPlan%d" % scene["scene_num"]
    if _major() == 2:
        c.reset(name)
        init = dict(
            action="Initialize",
            gridSize=0.25,
            cameraY=0.75,
            renderImage=True,
            renderDepthImage=True,
            renderClassImage=True,
            renderObjectImage=True,
            visibility_distance=1.5,
            makeAgentsVisible=False,
        )
        c.step(init)
        c.step(init)
    else:
        c.reset(name)
    if scene["object_toggles"]:
        c.step(dict(action="SetObjectToggles", objectToggles=scene["object_toggles"]))
    if scene["dirty_and_empty"]:
        c.step(dict(action="SetStateOfAllObjects", StateChange="CanBeDirty", forceAction=True))
        c.step(dict(action="SetStateOfAllObjects", StateChange="CanBeFilled", forceAction=False))
    c.step(dict(action="SetObjectPoses", objectPoses=scene["object_poses"]))
    return step(c, json.dumps(dict(scene["init_action"], action="TeleportFull")))


def step(c, action_json):
    """One action; THOR's refusals (ValueError for invalid actions) come back as events."""
    action = json.loads(action_json)
    # ai2thor spins until its read timeout (100 s) on a dead simulator's pipe: check first.
    proc = getattr(getattr(c, "server", None), "unity_proc", None)
    if proc is not None and proc.poll() is not None:
        raise RuntimeError("the simulator process has exited (status %s)" % proc.returncode)
    try:
        return c.step(action)
    except ValueError:
        return c.last_event


def look_action(event, degrees):
    """ALFRED's look: 2.1.0 has no 15° LookUp/LookDown, so it teleports with horizon ± 15."""
    if _major() == 2:
        agent = event.metadata["agent"]
        p = agent["position"]
        return dict(
            action="TeleportFull",
            x=p["x"],
            y=p["y"],
            z=p["z"],
            rotation=agent["rotation"]["y"],
            horizon=agent["cameraHorizon"] + degrees,
            rotateOnTeleport=True,
        )
    return dict(action="LookDown" if degrees > 0 else "LookUp", degrees=abs(degrees))


def _scalar(o):
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o).__name__)


# The object fields ALFRED's goal checks and scene-llm read (docs/ai2thor.md §4.1).
OBJECT_KEYS = (
    "objectId", "objectType", "position", "pickupable", "receptacle", "openable",
    "toggleable", "sliceable", "isOpen", "isToggled", "isSliced", "isDirty", "visible",
    "receptacleObjectIds", "parentReceptacles",
)


def metadata(event):
    """The metadata the Rust side reads, as JSON (the rest is left in Python: it is large)."""
    m = event.metadata
    small = dict(
        agent=m["agent"],
        inventoryObjects=m.get("inventoryObjects") or [],
        lastActionSuccess=m["lastActionSuccess"],
        errorMessage=m.get("errorMessage") or "",
        objects=[{k: o.get(k) for k in OBJECT_KEYS} for o in m["objects"]],
    )
    return json.dumps(small, default=_scalar)


def frames(event):
    """RGB (H,W,3) u8, depth (H,W) f32 in metres, ids (H,W,3) u8, and the colour table."""
    depth = event.depth_frame
    if depth is not None and _major() == 2:
        depth = depth / 1000.0  # 2.1.0 sends millimetres
    if depth is not None and depth.dtype.name != "float32":
        depth = depth.astype("float32")
    colors = [(list(map(int, k)), v) for k, v in event.color_to_object_id.items()]
    return event.frame, depth, event.instance_segmentation_frame, colors
