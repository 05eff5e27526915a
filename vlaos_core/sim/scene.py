"""The tabletop scene, built with dm_control.mjcf: a table, a floating parallel-jaw gripper, the props a
task's layout needs, an `agentview` camera and an `eye_in_hand` wrist camera.

World frame: the table top is z=0, +x is to the right and +y away from the agentview camera (so "left" in
the image is -x and "in front" is -y). The gripper's joint origin is its tool centre point (TCP, between the
finger pads), so its x/y/z slide positions are the TCP's world position.
"""
from dataclasses import dataclass

import numpy as np
from dm_control import mjcf

# Physical sizes (metres). Graspable props are small enough for the 8 cm finger gap.
CUBE_HALF = 0.02
CAN_RADIUS, CAN_HALF_HEIGHT = 0.02, 0.035
BOWL_RADIUS, BOWL_WALL_HEIGHT = 0.062, 0.044
PLATE_RADIUS, PLATE_TOP = 0.07, 0.01
BASKET_HALF, BASKET_WALL_HEIGHT = 0.08, 0.064
ZONE_RADIUS = 0.05
# The 3d suite's receivers, whose success depends on height: two square stands of different heights, and a
# holder (a narrow, deep cup) that takes an object only straight down through its 7.2 cm opening,
# 1.5 cm wider than a cube's diagonal.
STAND_HALF = 0.04                               # half width of a stand's square top
STAND_TOPS = {"low_stand": 0.04, "high_stand": 0.09}
HOLDER_RADIUS, HOLDER_HEIGHT = 0.044, 0.05      # outer radius (walls 8 mm thick), rim height
# The assembly suite's parts (FurnitureBench's role): a square peg for a round socket (4 mm clearance at its
# corners), a lid with a knob for an open box, both to be placed within a few millimetres.
PEG_HALF = (0.011, 0.011, 0.03)                 # half sizes of the square peg
SOCKET_RADIUS, SOCKET_HEIGHT = 0.024, 0.035     # the socket's wall centre (8 mm walls: a 2 cm hole radius), rim
BOX_HALF, BOX_WALL_HEIGHT = 0.039, 0.04         # the open box's outer half width, wall top
LID_PLATE_HALF = (0.042, 0.042, 0.004)          # the lid's plate, just wider than the box
LID_KNOB_HALF = 0.01, 0.015                     # the knob the gripper holds: half width, half height
LID_ORIGIN_Z = 2 * LID_PLATE_HALF[2] + LID_KNOB_HALF[1]   # the lid's body origin (the knob's centre) above its base
# The articulated suite's objects (DexArt's role), each a fixed base with one hinged part (joint "<name>:hinge",
# site "<name>:part" where the gripper acts): a faucet lever pushed round, a cupboard door pulled open by
# its handle and pushed shut, a valve bar grasped and turned (hinges about z), and a laptop's or a toilet's lid
# and a bucket's bail lifted round hinges about x (below).
LEVER_LENGTH, LEVER_RADIUS, LEVER_Z = 0.075, 0.008, 0.07   # the faucet's lever, from its hinge axis
CUPBOARD_HALF = (0.07, 0.06, 0.06)         # the cupboard's housing; its door is the front (-y) face
DOOR_THICK = 0.006
VALVE_BAR_HALF, VALVE_Z = (0.035, 0.008, 0.008), 0.07       # the valve's bar (set 45 degrees off x) and height
# A laptop: a base and a lid hinged about x along the base's back edge, lifted by a tab at the lid's front (the
# pads pinch the tab's sides, so it pivots in the pinch as the lid turns up).
LAPTOP_HALF, LAPTOP_BASE_TOP, LID_THICK = (0.07, 0.05), 0.016, 0.008
TAB_HALF = (0.01, 0.009, 0.004)             # the lift tab, in front of the lid's front edge
# A toilet (DexArt's): a round bowl and a cistern behind it; its lid is a laptop's, hinged at the bowl's back
# edge, and stops against the cistern just past upright.
TOILET_RADIUS, TOILET_TOP, TOILET_LID_HALF, CISTERN_HALF = 0.055, 0.045, (0.05, 0.055), (0.055, 0.016, 0.05)
CISTERN_Y = TOILET_LID_HALF[1] + 0.01 + CISTERN_HALF[1]   # its centre, 1 cm behind the lid's hinge
# A chest (the dual_arm suite's fridge, PerAct2's put-bottle-in-fridge with a top-down gripper): an open box
# whose lid, hinged along its back edge, has almost no joint friction and stops short of upright, so it falls
# shut when let go: one gripper holds it open while the other puts something in.
CHEST_HALF, CHEST_TOP, CHEST_WALL, CHEST_LID_MAX = (0.075, 0.065), 0.06, 0.006, 1.45
# A bucket (a closed drum here) with a bail: pivots on its sides at the rim, lying forwards (-y) at angle 0,
# lifted upright by the grip bar across its front, 10 cm out: the open pads (4.5 cm either side) clear the drum.
BUCKET_RADIUS, BUCKET_HEIGHT, BAIL_REACH, BAIL_RADIUS = 0.045, 0.06, 0.1, 0.005
# The deformable suite's props, MuJoCo flexes (the paper's real-world rope and cloth): a rope of 16 vertices
# 1.6 cm apart (24 cm long, 1.6 cm thick), and a 4 x 4 cloth, 4 cm between vertices (a 12 cm square; its cells
# are split along the diagonal a corner-to-corner fold bends along), 30 g each. Each vertex is a body on three
# slide joints; the flex's edge equality keeps its edges at length (the scene's implicitfast integrator forbids
# flex elasticity, so the rope bends freely and the cloth has no bending stiffness).
ROPE_VERTICES, ROPE_SPACING, ROPE_RADIUS = 16, 0.016, 0.008
CLOTH_GRID, CLOTH_SPACING, CLOTH_RADIUS = 4, 0.04, 0.004
ROPE_LENGTH = (ROPE_VERTICES - 1) * ROPE_SPACING
FLEX_MASS = 0.03
# The dual_arm suite's tray (PerAct2's lift-tray): a board with an upright handle at each end (x), one per
# gripper; the pads close across a handle (along x). Held by one handle it tips over the other end, so
# lifting it level takes both grippers at once.
TRAY_HALF = (0.085, 0.05, 0.005)            # the board
TRAY_HANDLE_HALF = (0.006, 0.03, 0.02)      # each handle, standing on the board's end
TRAY_HANDLE_X = TRAY_HALF[0] - TRAY_HANDLE_HALF[0]
TRAY_HANDLE_Z = TRAY_HALF[2] + TRAY_HANDLE_HALF[2]   # the handle's centre above the board's
HANDLES = {"tray": 2, "dustpan": 1}         # graspables held by handle geoms "<name>:handle<i>" (env.handle)
# ... and its bar (PerAct2's handover): long enough for both grippers to hold it at once, BAR_GRIP either side of
# its centre. Its torsional friction (0.02 m, a pad's contact patch) keeps it from pivoting in a pinch at one end.
BAR_HALF, BAR_GRIP, BAR_TORSION = (0.075, 0.012, 0.012), 0.045, 0.02
# ... and its dustpan (PerAct2's sweep-to-dustpan): a floor with a ramp at its mouth (-y), low walls, and a
# handle behind its back wall for the holding gripper (pinched across x). It stands on four ball skids that slide on
# the table at friction 0.02 (their `priority` makes theirs the contact's); the rest of it grips at the default
# friction and does not touch the table. A cube pushed up the ramp (about 1.2 N) drives a free dustpan away
# (about 0.03 N): the other gripper must hold it. The body origin is on the table under the floor's centre.
DUSTPAN_HALF, DUSTPAN_FLOOR, DUSTPAN_RAMP, DUSTPAN_WALL, DUSTPAN_SKID = (0.06, 0.045), 0.005, 0.024, 0.012, 0.001
DUSTPAN_HANDLE_HALF = (0.006, 0.015, 0.02)
FINGER_MAX_OPENING = 0.04          # per finger; the gap is twice this
PAD_HALF = (0.012, 0.005, 0.022)   # finger pad half sizes (x along the pad, y = closing direction, z)
PAD_CENTER_Z = 0.007               # pad centre above the TCP: pads span TCP-0.015 .. TCP+0.029

# Cabinet: a housing with one drawer sliding out towards -y. Offsets are in the cabinet body frame.
CABINET_HALF = (0.11, 0.09, 0.055)       # outer half extents x, y, z
DRAWER_INNER_HALF = (0.09, 0.075)        # inner half extents x, y
DRAWER_BOTTOM_Z, DRAWER_WALL_TOP_Z = 0.012, 0.075
DRAWER_TRAVEL = 0.13                     # slide range: 0 closed .. DRAWER_TRAVEL fully open
HANDLE_STANDOFF, HANDLE_Z = 0.035, 0.045 # vertical bar in front of the drawer front

GRASPABLE_KINDS = ("cube", "can", "peg", "lid", "tray", "bar", "dustpan")
SQUARE_KINDS = ("cube", "peg", "lid", "bar")   # graspables with faces: their yaw matters to a grasp
CONTAINER_KINDS = ("bowl", "plate", "basket", *STAND_TOPS, "holder", "socket", "box")
ARTICULATED_KINDS = ("faucet", "cupboard", "valve", "laptop", "bucket", "toilet", "chest")
DEFORMABLE_KINDS = ("rope", "cloth")
KINDS = GRASPABLE_KINDS + CONTAINER_KINDS + ("cabinet", "zone") + ARTICULATED_KINDS + DEFORMABLE_KINDS

COLORS = {
    "red": (0.85, 0.12, 0.1), "green": (0.15, 0.7, 0.2), "blue": (0.12, 0.3, 0.9),
    "yellow": (0.95, 0.85, 0.1), "purple": (0.55, 0.2, 0.75), "orange": (1.0, 0.5, 0.05),
    "white": (0.92, 0.92, 0.9), "pink": (1.0, 0.45, 0.7), "cyan": (0.1, 0.8, 0.85),
    "brown": (0.5, 0.3, 0.15), "gray": (0.55, 0.55, 0.58), "black": (0.12, 0.12, 0.12),
}


@dataclass(frozen=True)
class PropGeometry:
    """What the env needs to know about a prop's shape without looking it up in the model."""
    kind: str
    half_height: float     # centre height above the table when resting (graspables), 0 for fixed props
    radius: float          # footprint radius used to keep props apart at init


def prop_geometry(kind: str) -> PropGeometry:
    return {
        "cube": PropGeometry("cube", CUBE_HALF, CUBE_HALF * 1.42),
        "can": PropGeometry("can", CAN_HALF_HEIGHT, CAN_RADIUS),
        "bowl": PropGeometry("bowl", 0.0, BOWL_RADIUS + 0.004),
        "plate": PropGeometry("plate", 0.0, PLATE_RADIUS),
        "basket": PropGeometry("basket", 0.0, BASKET_HALF * 1.3),
        "zone": PropGeometry("zone", 0.0, ZONE_RADIUS),
        "low_stand": PropGeometry("low_stand", 0.0, STAND_HALF * 1.42),
        "high_stand": PropGeometry("high_stand", 0.0, STAND_HALF * 1.42),
        "holder": PropGeometry("holder", 0.0, HOLDER_RADIUS + 0.004),
        "peg": PropGeometry("peg", PEG_HALF[2], PEG_HALF[0] * 1.42),
        "lid": PropGeometry("lid", LID_ORIGIN_Z, LID_PLATE_HALF[0] * 1.42),
        "bar": PropGeometry("bar", BAR_HALF[2], BAR_HALF[0]),
        "tray": PropGeometry("tray", TRAY_HALF[2], np.hypot(TRAY_HALF[0], TRAY_HALF[1])),
        "dustpan": PropGeometry("dustpan", 0.0, np.hypot(DUSTPAN_HALF[0], DUSTPAN_HALF[1] + DUSTPAN_RAMP)),
        "socket": PropGeometry("socket", 0.0, SOCKET_RADIUS + 0.008),
        "box": PropGeometry("box", 0.0, BOX_HALF * 1.42),
        "faucet": PropGeometry("faucet", 0.0, LEVER_LENGTH + 0.01),
        "cupboard": PropGeometry("cupboard", 0.0, 2 * CUPBOARD_HALF[0] + 0.02),   # the door's sweep included
        "valve": PropGeometry("valve", 0.0, VALVE_BAR_HALF[0] + 0.01),
        "laptop": PropGeometry("laptop", 0.0, np.hypot(LAPTOP_HALF[0], LAPTOP_HALF[1] + 2 * TAB_HALF[1])),
        "bucket": PropGeometry("bucket", 0.0, BAIL_REACH + 0.01),
        "toilet": PropGeometry("toilet", 0.0, np.hypot(CISTERN_HALF[0], CISTERN_Y + CISTERN_HALF[1])),
        "chest": PropGeometry("chest", 0.0, np.hypot(CHEST_HALF[0], CHEST_HALF[1] + 2 * TAB_HALF[1])),
        "cabinet": PropGeometry("cabinet", 0.0, CABINET_HALF[0] * 1.3),
        "rope": PropGeometry("rope", ROPE_RADIUS, ROPE_LENGTH / 2),
        "cloth": PropGeometry("cloth", CLOTH_RADIUS, (CLOTH_GRID - 1) * CLOTH_SPACING / np.sqrt(2)),   # half diagonal
    }[kind]


def flex_rest_vertices(kind: str) -> np.ndarray:
    """[n, 3] a flex's vertices at rest in its body frame, centred on the origin: the rope straight along x,
    the cloth flat, row by row from its -x, -y corner."""
    if kind == "rope":
        x = (np.arange(ROPE_VERTICES) - (ROPE_VERTICES - 1) / 2) * ROPE_SPACING
        return np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    ticks = (np.arange(CLOTH_GRID) - (CLOTH_GRID - 1) / 2) * CLOTH_SPACING
    y, x = np.meshgrid(ticks, ticks, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def physics_timestep(kinds) -> float:
    """2 ms; 4 ms in a scene with a rope or a cloth, whose Newton solve over the vertices' 48 extra dofs
    dominates a step: measured with the expert (physics only, 10 seeds, each solved either way), the rope's
    scene steps at 425 control steps per CPU second at 2 ms and 767 at 4 ms (a 5 x 5 cloth's: 253 and 457)."""
    return 0.004 if set(kinds) & set(DEFORMABLE_KINDS) else 0.002


def flex_vertex_body(name: str, i: int) -> str:
    return f"{name.replace(' ', '_')}:v{i}"    # the flex lists its bodies space-separated


def flex_skin(name: str) -> str:
    """The skin that draws a rope (scene._add_ball_chain_skin)."""
    return f"{name.replace(' ', '_')}:skin"


def _rgba(color: str, alpha: float = 1.0) -> tuple:
    return (*COLORS[color], alpha)


def look_at_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> list:
    """MuJoCo camera `xyaxes` for a camera at pos looking at target (cameras look along their -z)."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    x_axis = np.cross(forward, up)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return list(np.round(np.concatenate([x_axis, y_axis]), 6))


AGENTVIEW_POS = (0.0, -0.46, 0.44)
AGENTVIEW_TARGET = (0.0, 0.04, 0.0)
AGENTVIEW_FOVY = 45
WRIST_CAMERA_POS = (0.0, -0.01, 0.044)


ARM_PREFIXES = ("", "arm2:")   # the first gripper's names carry no prefix (as before there was a second)


def _add_gripper(root: mjcf.RootElement, prefix: str = "") -> None:
    """A floating gripper; every name it adds starts with `prefix` (ARM_PREFIXES)."""
    p = prefix
    # gravcomp=1 cancels gravity on the gripper so the position servos only fight contacts and payloads.
    grip = root.worldbody.add("body", name=f"{p}gripper", pos=[0, 0, 0], gravcomp=1)
    for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1])):
        grip.add("joint", name=f"{p}ee_{axis_name}", type="slide", axis=axis, damping=60, range=[-1, 1])
    grip.add("joint", name=f"{p}ee_yaw", type="hinge", axis=[0, 0, 1], damping=0.5, armature=0.01,
             range=[-3.2, 3.2])
    grip.add("geom", name=f"{p}palm", type="box", size=[0.02, 0.052, 0.012], pos=[0, 0, 0.06], mass=0.3,
             rgba=[0.25, 0.25, 0.28, 1])
    grip.add("site", name=f"{p}tcp", pos=[0, 0, 0], size=[0.004], rgba=[1, 0, 0, 0], group=4)
    # Wrist camera: under the palm between the fingers, tilted slightly forward: pads at the sides, the object
    # being grasped in the middle.
    grip.add("camera", name=f"{p}eye_in_hand", pos=list(WRIST_CAMERA_POS), fovy=85,
             xyaxes=look_at_xyaxes(WRIST_CAMERA_POS, [0, 0.03, 0.0], up=[0, 1, 0]))
    for side, sign in (("left", 1), ("right", -1)):
        finger = grip.add("body", name=f"{p}finger_{side}", pos=[0, sign * PAD_HALF[1], 0], gravcomp=1)
        finger.add("joint", name=f"{p}finger_{side}", type="slide", axis=[0, sign, 0], damping=8,
                   range=[0, FINGER_MAX_OPENING])
        finger.add("geom", name=f"{p}pad_{side}", type="box", size=list(PAD_HALF), pos=[0, 0, PAD_CENTER_Z],
                   mass=0.05, rgba=[0.8, 0.8, 0.82, 1])
        finger.add("geom", name=f"{p}link_{side}", type="box", size=[0.008, 0.004, 0.013],
                   pos=[0, sign * 0.001, 0.042], mass=0.01, rgba=[0.6, 0.6, 0.62, 1],
                   contype=0, conaffinity=0)
    for axis_name in ("x", "y", "z"):
        root.actuator.add("position", name=f"{p}act_{axis_name}", joint=f"{p}ee_{axis_name}", kp=2000,
                          forcerange=[-40, 40], forcelimited=True)
    root.actuator.add("position", name=f"{p}act_yaw", joint=f"{p}ee_yaw", kp=5, forcerange=[-3, 3],
                      forcelimited=True)
    # Closed pads press on each other; that contact does nothing useful and costs solver time.
    root.contact.add("exclude", body1=f"{p}finger_left", body2=f"{p}finger_right")
    for side in ("left", "right"):
        root.actuator.add("position", name=f"{p}act_finger_{side}", joint=f"{p}finger_{side}", kp=300,
                          forcerange=[-8, 8], forcelimited=True)


def _add_graspable(root, name, kind, color):
    body = root.worldbody.add("body", name=name)
    body.add("freejoint", name=name)
    if kind == "cube":
        body.add("geom", name=name, type="box", size=[CUBE_HALF] * 3, mass=0.05, rgba=_rgba(color))
    elif kind == "peg":
        body.add("geom", name=name, type="box", size=list(PEG_HALF), mass=0.04, rgba=_rgba(color))
    elif kind == "lid":   # the body origin is the knob's centre, where the gripper holds it
        body.add("geom", name=name, type="box", size=[LID_KNOB_HALF[0]] * 2 + [LID_KNOB_HALF[1]], mass=0.02,
                 rgba=_rgba(color))
        body.add("geom", name=f"{name}:plate", type="box", size=list(LID_PLATE_HALF),
                 pos=[0, 0, -LID_KNOB_HALF[1] - LID_PLATE_HALF[2]], mass=0.05, rgba=_rgba(color))
    elif kind == "bar":
        body.add("geom", name=name, type="box", size=list(BAR_HALF), mass=0.06, rgba=_rgba(color),
                 friction=[1.5, BAR_TORSION, 0.0001])
    elif kind == "tray":   # the body origin is the board's centre; geom "<name>:handle<arm>" is what arm holds
        body.add("geom", name=name, type="box", size=list(TRAY_HALF), mass=0.15, rgba=_rgba(color))
        for arm, sign in enumerate((-1, 1)):
            body.add("geom", name=f"{name}:handle{arm}", type="box", size=list(TRAY_HANDLE_HALF),
                     pos=[sign * TRAY_HANDLE_X, 0, TRAY_HANDLE_Z], mass=0.02, rgba=_rgba(color))
    elif kind == "dustpan":   # geom "<name>:handle0" is what the holding arm pinches
        (hx, hy), floor, wall, skid = DUSTPAN_HALF, DUSTPAN_FLOOR, DUSTPAN_WALL, DUSTPAN_SKID
        hidden = dict(rgba=_rgba(color), group=COLLISION_ONLY_GROUP)   # drawn as one mesh, below
        for i, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
            body.add("geom", name=f"{name}:skid{i}", type="sphere", size=[skid / 2],   # one contact each
                     pos=[sx * (hx - 0.01), sy * (hy - 0.01), skid / 2], priority=1, friction=[0.02, 0.005, 0.0001],
                     mass=0.005, **hidden)
        top, hh = skid + floor, DUSTPAN_HANDLE_HALF
        parts = [(name, [hx, hy, floor / 2], [0, 0, skid + floor / 2], 0.05),
                 (f"{name}:back", [hx, 0.003, wall / 2], [0, hy - 0.003, top + wall / 2], 0.01),
                 (f"{name}:side0", [0.003, hy, wall / 2], [-hx + 0.003, 0, top + wall / 2], 0.01),
                 (f"{name}:side1", [0.003, hy, wall / 2], [hx - 0.003, 0, top + wall / 2], 0.01)]
        for part, size, pos, mass in parts:
            body.add("geom", name=part, type="box", size=size, pos=pos, mass=mass, contype=0, conaffinity=1, **hidden)
        slope, t = np.arctan2(top, DUSTPAN_RAMP), 0.0005   # its top face rises from the table to the floor's top
        body.add("geom", name=f"{name}:ramp", type="box", size=[hx, DUSTPAN_RAMP / 2 / np.cos(slope), t],
                 pos=[0, -hy - DUSTPAN_RAMP / 2 + t * np.sin(slope), top / 2 - t * np.cos(slope)],
                 euler=[slope, 0, 0], mass=0.005, contype=0, conaffinity=1, rgba=_rgba(color))
        handle = (list(hh), [0, hy + hh[1], hh[2]])
        body.add("geom", name=f"{name}:handle0", type="box", size=handle[0], pos=handle[1], mass=0.01, **hidden)
        _add_mesh(body, f"{name}:mesh", "dustpan", boxes_mesh([(size, pos) for _, size, pos, _ in parts] + [handle]),
                  _rgba(color))
    else:
        body.add("geom", name=name, type="cylinder", size=[CAN_RADIUS, CAN_HALF_HEIGHT], mass=0.05,
                 rgba=_rgba(color))


def _add_flex(root, name, kind, color):
    """A rope (dim 1) or a cloth (dim 2): a static body named after the prop holding one body per vertex. The
    rope is drawn as a chain of balls on its vertices, one skin (MuJoCo draws a 1-D flex as a hairline, and 16
    drawn spheres cost 16 draw calls: 1.3 ms a 64 px frame against the skin's 0.4); the cloth is drawn by its
    flex surface. The vertex spheres are hidden and only carry the vertices' mass: the flex collides, its edges
    thickened to its radius."""
    holder = root.worldbody.add("body", name=name)
    vertices = flex_rest_vertices(kind)
    rope = kind == "rope"
    radius = ROPE_RADIUS if rope else CLOTH_RADIUS
    bodies = []
    for i, pos in enumerate(vertices):
        bodies.append(flex_vertex_body(name, i))
        body = holder.add("body", name=bodies[-1], pos=list(pos))
        for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
            body.add("joint", type="slide", axis=list(axis), damping=0.002)
        body.add("geom", type="sphere", size=[radius], mass=FLEX_MASS / len(vertices), contype=0, conaffinity=0,
                 rgba=_rgba(color), group=HIDDEN_GROUP)
    if rope:
        _add_ball_chain_skin(root, name, bodies, vertices, radius, color)
        elements = [k for i in range(ROPE_VERTICES - 1) for k in (i, i + 1)]
    else:
        n = CLOTH_GRID
        elements = [k for r in range(n - 1) for c in range(n - 1)
                    for k in (r * n + c, r * n + c + 1, (r + 1) * n + c, r * n + c + 1, (r + 1) * n + c + 1,
                              (r + 1) * n + c)]
    flex = root.deformable.add("flex", name=name.replace(" ", "_"), dim=1 if rope else 2, body=" ".join(bodies),
                               element=elements, radius=radius, rgba=_rgba(color, 0.0 if rope else 1.0))
    # Tuning deformables (MuJoCo's docs): no self-collision; soft contacts like the rigid props'.
    flex.contact.condim = 3
    flex.contact.friction = [1.0, 0.005, 0.0001]
    flex.contact.solref = [0.01, 1]
    flex.contact.selfcollide = "none"
    # Stiff, so the edges barely stretch as it is dragged: MuJoCo's stiffest stable time constant, 2 timesteps.
    root.equality.add("flex", flex=flex, solref=[2 * physics_timestep([kind]), 1])


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """(vertices [12, 3] on the unit sphere, outward triangles [20, 3])."""
    t = (1 + 5 ** 0.5) / 2
    vertices = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                      [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                      [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return vertices / np.linalg.norm(vertices[0]), faces


def _add_ball_chain_skin(root, name, bodies, centres, radius, color):
    """One skin of a small ball (an icosahedron of `radius`) on each body, bound where the body rests."""
    ball, ball_faces = icosahedron()
    n = len(ball)
    vertices = np.concatenate([centre + radius * ball for centre in centres])
    faces = np.concatenate([ball_faces + n * i for i in range(len(centres))])
    skin = root.deformable.add("skin", name=flex_skin(name), vertex=vertices.ravel().tolist(),
                               face=faces.ravel().tolist(), rgba=_rgba(color))
    for i, (body, centre) in enumerate(zip(bodies, centres)):
        skin.add("bone", body=body, bindpos=list(centre), bindquat=[1, 0, 0, 0], vertid=list(range(n * i, n * i + n)),
                 vertweight=[1.0] * n)


def _add_fixed_prop(root, name, kind, color):
    """Containers, zones and the cabinet are mocap bodies: immovable, but placed anew at every reset."""
    body = root.worldbody.add("body", name=name, mocap=True)
    rgba = _rgba(color)
    if kind == "bowl":
        _add_cup(body, name, "bowl_wall", BOWL_RADIUS, BOWL_WALL_HEIGHT, 0.0205, rgba)
    elif kind == "holder":
        _add_cup(body, name, "holder_wall", HOLDER_RADIUS - 0.004, HOLDER_HEIGHT, 0.0145, rgba)
    elif kind == "socket":
        _add_cup(body, name, "socket_wall", SOCKET_RADIUS, SOCKET_HEIGHT, 0.0085, rgba)
    elif kind == "box":
        h, t, wall = BOX_HALF, 0.004, BOX_WALL_HEIGHT / 2
        _add_rigid_boxes(body, name, "box", [("bottom", [h, h, t], [0, 0, t])] + [
            (f"wall{i}", [sx, sy, wall], [x, y, wall])
            for i, (x, y, sx, sy) in enumerate(((h - t, 0, t, h), (-h + t, 0, t, h), (0, h - t, h, t),
                                                (0, -h + t, h, t)))],
            rgba)
    elif kind in STAND_TOPS:
        top = STAND_TOPS[kind]
        body.add("geom", name=f"{name}:block", type="box", size=[STAND_HALF, STAND_HALF, top / 2], pos=[0, 0, top / 2],
                 rgba=rgba)
    elif kind == "plate":
        body.add("geom", name=f"{name}:top", type="cylinder", size=[PLATE_RADIUS, PLATE_TOP / 2],
                 pos=[0, 0, PLATE_TOP / 2], rgba=rgba)
    elif kind == "basket":
        h, t, wall = BASKET_HALF, 0.004, BASKET_WALL_HEIGHT / 2
        parts = [("bottom", [h, h, t], [0, 0, t])]
        parts += [(f"wall{i}", [sx, sy, wall], [x, y, wall])
                  for i, (x, y, sx, sy) in enumerate(((h, 0, t, h), (-h, 0, t, h), (0, h, h, t), (0, -h, h, t)))]
        _add_rigid_boxes(body, name, "basket", parts, rgba)
    elif kind == "zone":
        # Visual only: a flat disc that marks the push target region.
        body.add("geom", name=f"{name}:disc", type="cylinder", size=[ZONE_RADIUS, 0.0008],
                 pos=[0, 0, 0.0008], rgba=_rgba(color, 0.9), contype=0, conaffinity=0)
    elif kind == "cabinet":
        _add_cabinet_geoms(body, name, rgba)
    elif kind in ARTICULATED_KINDS:
        _add_articulated(body, name, kind, rgba)
    else:
        raise ValueError(f"unknown prop kind {kind!r}; expected one of {KINDS}")


def _add_cup(body, name: str, mesh_name: str, radius: float, height: float, segment_half: float, rgba):
    """A bottom disc and a wall of 8 mm centred on `radius`. Ten boxes (half width `segment_half` along the
    wall, enough to overlap: no gap a cube could pass) collide but are hidden; one tube mesh is drawn."""
    body.add("geom", name=f"{name}:bottom", type="cylinder", size=[radius, 0.004], pos=[0, 0, 0.004], rgba=rgba)
    n_segments = 10
    for i in range(n_segments):
        angle = 2 * np.pi * i / n_segments
        body.add("geom", name=f"{name}:wall{i}", type="box", size=[0.004, segment_half, height / 2],
                 pos=[radius * np.cos(angle), radius * np.sin(angle), height / 2],
                 euler=[0, 0, angle], rgba=rgba, group=COLLISION_ONLY_GROUP)
    _add_mesh(body, f"{name}:wall", mesh_name, tube_mesh(radius - 0.004, radius + 0.004, height), rgba)


def _add_mesh(body, geom_name: str, mesh_name: str, mesh: tuple[list, list], rgba):
    """A drawn-only mesh geom. Every drawn geom is one draw call, and at 64 px draw calls dominate a software
    (Mesa) render, so a rigid group of collision boxes is hidden (group 3) and drawn as one mesh instead."""
    root = body.root
    if root.asset.find("mesh", mesh_name) is None:
        vertices, faces = mesh
        root.asset.add("mesh", name=mesh_name, vertex=vertices, face=faces)
    body.add("geom", name=geom_name, type="mesh", mesh=mesh_name, rgba=rgba, contype=0, conaffinity=0, mass=0)


def _add_rigid_boxes(body, name: str, mesh_name: str, parts, rgba, **box_attrs):
    """Boxes (part, half-size, pos) of one rigid body: hidden collision boxes plus one drawn mesh."""
    for part, size, pos in parts:
        body.add("geom", name=f"{name}:{part}", type="box", size=size, pos=pos, rgba=rgba, group=COLLISION_ONLY_GROUP,
                 **box_attrs)
    _add_mesh(body, f"{name}:{mesh_name}_mesh", mesh_name, boxes_mesh([(size, pos) for _, size, pos in parts]), rgba)


def boxes_mesh(boxes) -> tuple[list, list]:
    """The union of axis-aligned boxes (half-size, centre) as one mesh (vertices, outward triangles)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    vertices, faces = [], []
    for k, (half, centre) in enumerate(boxes):
        vertices += (np.asarray(centre) + corners * np.asarray(half)).tolist()
        for a, b, c, d in quads:
            faces += [[8 * k + a, 8 * k + b, 8 * k + c], [8 * k + a, 8 * k + c, 8 * k + d]]
    return np.ravel(vertices).tolist(), np.ravel(faces).tolist()


def tube_mesh(inner: float, outer: float, height: float, n: int = 24) -> tuple[list, list]:
    """A closed thick-walled tube (vertices, triangles with outward normals): a bowl wall in one draw call."""
    angles = 2 * np.pi * np.arange(n) / n
    rings = [(outer, 0.0), (outer, height), (inner, height), (inner, 0.0)]   # walk around the wall's section
    vertices = [[r * np.cos(a), r * np.sin(a), z] for r, z in rings for a in angles]
    faces = []
    for k in range(4):
        lo, hi = k * n, ((k + 1) % 4) * n
        for i in range(n):
            j = (i + 1) % n
            faces += [[lo + i, lo + j, hi + j], [lo + i, hi + j, hi + i]]
    return np.ravel(vertices).tolist(), np.ravel(faces).tolist()


def _add_cabinet_geoms(body, name, rgba):
    hx, hy, hz = CABINET_HALF
    t = 0.006
    _add_rigid_boxes(body, name, "cabinet", [
        ("top", [hx, hy, t], [0, 0, 2 * hz - t]),
        ("bottom", [hx, hy, t], [0, 0, t]),
        ("back", [hx, t, hz], [0, hy - t, hz]),
        ("side_l", [t, hy, hz], [-hx + t, 0, hz]),
        ("side_r", [t, hy, hz], [hx - t, 0, hz])], rgba)
    # The drawer is a child of the cabinet: MuJoCo skips parent-child contacts, so it slides freely on its
    # joint and only collides with the gripper and the objects.
    ix, iy = DRAWER_INNER_HALF
    front_y = -hy + t               # centre of the drawer front plate when closed
    centre_y = front_y + t + iy     # centre of the drawer interior
    drawer = body.add("body", name="drawer", pos=[0, 0, 0])
    drawer.add("joint", name="drawer", type="slide", axis=[0, -1, 0], range=[0, DRAWER_TRAVEL],
               damping=4, frictionloss=0.3)
    wall_half_z = (DRAWER_WALL_TOP_Z - DRAWER_BOTTOM_Z) / 2
    wall_z = DRAWER_BOTTOM_Z + wall_half_z
    drawer_rgba = [min(1.0, c * 1.15) for c in rgba[:3]] + [1]
    _add_rigid_boxes(drawer, name, "drawer", [
        ("drawer_bottom", [ix + t, iy + t, 0.004], [0, centre_y, DRAWER_BOTTOM_Z - 0.004]),
        ("drawer_front", [hx - 2 * t, t, hz - 2 * t], [0, front_y, hz]),
        ("drawer_back", [ix, t, wall_half_z], [0, centre_y + iy + t, wall_z]),
        ("drawer_side_l", [t, iy, wall_half_z], [-ix - t, centre_y, wall_z]),
        ("drawer_side_r", [t, iy, wall_half_z], [ix + t, centre_y, wall_z])], drawer_rgba, mass=0.1)
    handle_y = front_y - t - HANDLE_STANDOFF
    drawer.add("geom", name=f"{name}:handle", type="capsule", size=[0.007, 0.02], pos=[0, handle_y, HANDLE_Z],
               rgba=[0.2, 0.2, 0.22, 1], mass=0.02)
    posts = [([0.004, HANDLE_STANDOFF / 2, 0.004], [0, front_y - t - HANDLE_STANDOFF / 2, HANDLE_Z + dz])
             for dz in (-0.018, 0.018)]
    _add_mesh(drawer, f"{name}:handle_posts", "handle_posts", boxes_mesh(posts), [0.2, 0.2, 0.22, 1])
    drawer.add("site", name="handle", pos=[0, handle_y, HANDLE_Z], size=[0.004], group=4)
    drawer.add("site", name="drawer_interior", pos=[0, centre_y, DRAWER_BOTTOM_Z], size=[0.004], group=4)


def _add_hinged_lid(body, name: str, lid: str, half, top: float, max_angle: float, lid_rgba, tab_rgba,
                    friction: float = 0.05, damping: float = 0.2):
    """A lid (geom "<name>:<lid>", half sizes `half` in x, y) lying closed at height `top`, hinged about x along
    its back (+y) edge, and the tab in front of it that the gripper lifts it by (site "<name>:part"). The
    default joint friction holds the lid where it is let go, as a laptop's; a lid with less falls shut."""
    hx, hy = half
    part = body.add("body", name=f"{name}:lid", pos=[0, hy, top])
    # about -x: a positive angle lifts the front
    part.add("joint", name=f"{name}:hinge", type="hinge", axis=[-1, 0, 0], range=[0, max_angle], damping=damping,
             frictionloss=friction)
    part.add("geom", name=f"{name}:{lid}", type="box", size=[hx, hy, LID_THICK / 2], pos=[0, -hy, LID_THICK / 2],
             rgba=lid_rgba, mass=0.1)
    tab_y = -2 * hy - TAB_HALF[1]
    part.add("geom", name=f"{name}:tab", type="box", size=list(TAB_HALF), pos=[0, tab_y, LID_THICK / 2],
             rgba=tab_rgba, mass=0.005)
    part.add("site", name=f"{name}:part", pos=[0, tab_y, LID_THICK / 2], size=[0.004], group=4)


def _add_articulated(body, name: str, kind: str, rgba):
    """A fixed base and one part on a hinge (about z; a laptop's or a toilet's lid and a bucket's bail about x);
    the part's site marks where the gripper acts."""
    ARTICULATED_BUILDERS[kind](body, name, rgba, dark=[0.2, 0.2, 0.22, 1])


def _add_spindle(body, name: str, rgba, post: str, radius: float, height: float, part_name: str, turn: float,
                 damping: float, friction: float):
    """A cylinder `post` of `radius` and `height` with the `part_name` body on top, hinged about z for up to `turn`
    rad: the faucet's and the valve's base; the caller adds the part's geom and site."""
    body.add("geom", name=f"{name}:{post}", type="cylinder", size=[radius, height / 2], pos=[0, 0, height / 2],
             rgba=rgba)
    part = body.add("body", name=f"{name}:{part_name}", pos=[0, 0, height])
    part.add("joint", name=f"{name}:hinge", type="hinge", axis=[0, 0, 1], range=[0, turn], damping=damping,
             frictionloss=friction)
    return part


def _add_faucet(body, name: str, rgba, dark):
    """A spout column; the lever points along +x when off and turns counter-clockwise."""
    part = _add_spindle(body, name, rgba, "column", 0.018, LEVER_Z, "lever", 1.7, damping=0.3, friction=0.02)
    part.add("geom", name=f"{name}:arm", type="capsule", fromto=[0, 0, 0, LEVER_LENGTH, 0, 0],
             size=[LEVER_RADIUS], rgba=dark, mass=0.02)
    part.add("site", name=f"{name}:part", pos=[LEVER_LENGTH - 0.01, 0, 0], size=[0.004], group=4)


def _add_valve(body, name: str, rgba, dark):
    """A thin post; the bar sits 45 degrees off x so a quarter turn stays in the wrist's range."""
    part = _add_spindle(body, name, rgba, "post", 0.006, VALVE_Z, "wheel", 1.8, damping=0.2, friction=0.03)
    part.add("geom", name=f"{name}:bar", type="box", size=list(VALVE_BAR_HALF), euler=[0, 0, -np.pi / 4],
             rgba=[0.8, 0.15, 0.1, 1], mass=0.02)
    part.add("site", name=f"{name}:part", pos=[0, 0, 0], size=[0.004], group=4)


def _add_laptop(body, name: str, rgba, dark):
    """The lid lies closed on the base, its hinge along the base's back (+y) edge."""
    hx, hy = LAPTOP_HALF
    body.add("geom", name=f"{name}:base", type="box", size=[hx, hy, LAPTOP_BASE_TOP / 2],
             pos=[0, 0, LAPTOP_BASE_TOP / 2], rgba=rgba)
    _add_hinged_lid(body, name, "screen", LAPTOP_HALF, LAPTOP_BASE_TOP, 1.9, dark, rgba)


def _add_toilet(body, name: str, rgba, dark):
    """A bowl with a cistern behind it; the lid, hinged at the bowl's back, leans on the cistern."""
    body.add("geom", name=f"{name}:bowl", type="cylinder", size=[TOILET_RADIUS, TOILET_TOP / 2],
             pos=[0, 0, TOILET_TOP / 2], rgba=rgba)
    body.add("geom", name=f"{name}:cistern", type="box", size=list(CISTERN_HALF),
             pos=[0, CISTERN_Y, CISTERN_HALF[2]], rgba=rgba)
    _add_hinged_lid(body, name, "seat", TOILET_LID_HALF, TOILET_TOP, 1.75, rgba, dark)


def _add_chest(body, name: str, rgba, dark):
    """Four walls on a floor (one drawn mesh), the lid on top."""
    (hx, hy), t, wall = CHEST_HALF, CHEST_WALL, CHEST_TOP / 2
    _add_rigid_boxes(body, name, "chest", [("floor", [hx, hy, t / 2], [0, 0, t / 2])] + [
        (f"wall{i}", [sx, sy, wall], [x, y, wall])
        for i, (x, y, sx, sy) in enumerate(((hx - t, 0, t, hy), (-hx + t, 0, t, hy), (0, hy - t, hx, t),
                                            (0, -hy + t, hx, t)))], rgba)
    # gravity's pull on the open lid (about 9 mN m at 80 degrees) beats the joint friction, and the light
    # damping lets it fall shut within about a second
    _add_hinged_lid(body, name, "top", CHEST_HALF, CHEST_TOP, CHEST_LID_MAX, rgba, dark, friction=0.002,
                    damping=0.01)


def _add_bucket(body, name: str, rgba, dark):
    """A drum; the bail, hinged at its rim about x, lies flat towards -y until lifted."""
    body.add("geom", name=f"{name}:drum", type="cylinder", size=[BUCKET_RADIUS, BUCKET_HEIGHT / 2],
             pos=[0, 0, BUCKET_HEIGHT / 2], rgba=rgba)
    part = body.add("body", name=f"{name}:bail", pos=[0, 0, BUCKET_HEIGHT])
    part.add("joint", name=f"{name}:hinge", type="hinge", axis=[-1, 0, 0], range=[0, 1.7], damping=0.05,
             frictionloss=0.02)
    side = BUCKET_RADIUS + BAIL_RADIUS
    for sign in (-1, 1):
        part.add("geom", name=f"{name}:arm{'lr'[sign > 0]}", type="capsule", size=[BAIL_RADIUS],
                 fromto=[sign * side, 0, 0, sign * side, -BAIL_REACH, 0], rgba=dark, mass=0.005)
    part.add("geom", name=f"{name}:grip", type="capsule", size=[BAIL_RADIUS],
             fromto=[-side, -BAIL_REACH, 0, side, -BAIL_REACH, 0], rgba=dark, mass=0.01)
    part.add("site", name=f"{name}:part", pos=[0, -BAIL_REACH, 0], size=[0.004], group=4)


def _add_cupboard(body, name: str, rgba, dark):
    """A housing open at the front; the door hangs on its left front edge and opens towards -y."""
    hx, hy, hz = CUPBOARD_HALF
    t = 0.006
    _add_rigid_boxes(body, name, "cupboard", [
        ("top", [hx, hy, t], [0, 0, 2 * hz - t]), ("bottom", [hx, hy, t], [0, 0, t]),
        ("back", [hx, t, hz], [0, hy - t, hz]), ("side_l", [t, hy, hz], [-hx + t, 0, hz]),
        ("side_r", [t, hy, hz], [hx - t, 0, hz])], rgba)
    door = body.add("body", name=f"{name}:door", pos=[-hx, -hy - DOOR_THICK / 2, 0])
    door.add("joint", name=f"{name}:hinge", type="hinge", axis=[0, 0, -1], range=[0, 1.7], damping=0.5,
             frictionloss=0.05)
    door_rgba = [min(1.0, c * 1.15) for c in rgba[:3]] + [1]
    door.add("geom", name=f"{name}:panel", type="box", size=[hx, DOOR_THICK / 2, hz - 0.004], pos=[hx, 0, hz],
             rgba=door_rgba, mass=0.1)
    handle_x, handle_y = 2 * hx - 0.02, -DOOR_THICK / 2 - HANDLE_STANDOFF
    door.add("geom", name=f"{name}:handle", type="capsule", size=[0.007, 0.02], pos=[handle_x, handle_y, HANDLE_Z],
             rgba=dark, mass=0.02)
    for dz in (-0.018, 0.018):
        door.add("geom", name=f"{name}:post{'lo' if dz < 0 else 'hi'}", type="box",
                 size=[0.004, HANDLE_STANDOFF / 2, 0.004], pos=[handle_x, -DOOR_THICK / 2 - HANDLE_STANDOFF / 2,
                                                           HANDLE_Z + dz], rgba=dark, mass=0.005)
    door.add("site", name=f"{name}:part", pos=[handle_x, handle_y, HANDLE_Z], size=[0.004], group=4)
    door.add("site", name=f"{name}:panel", pos=[hx, -DOOR_THICK / 2, hz], size=[0.004], group=4)


ARTICULATED_BUILDERS = {"faucet": _add_faucet, "valve": _add_valve, "laptop": _add_laptop, "toilet": _add_toilet,
                        "chest": _add_chest, "bucket": _add_bucket, "cupboard": _add_cupboard}


# Textured materials the texture perturbations (perturb.py) switch geoms to: (builtin, rgb1, rgb2).
TEXTURES = (("checker", [0.85, 0.3, 0.2], [0.95, 0.85, 0.3]), ("gradient", [0.2, 0.45, 0.85], [0.9, 0.9, 0.95]),
            ("checker", [0.25, 0.6, 0.3], [0.15, 0.15, 0.2]), ("flat", [0.7, 0.4, 0.75], [0.3, 0.3, 0.3]),
            ("gradient", [0.95, 0.6, 0.1], [0.3, 0.1, 0.05]), ("checker", [0.9, 0.9, 0.9], [0.4, 0.45, 0.5]))
PERTURB_TEXTURES = len(TEXTURES)
HIDDEN_GROUP = 5          # geoms the renderer skips (MuJoCo draws groups 0-2 by default)
COLLISION_ONLY_GROUP = 3  # the hidden collision boxes of a prop drawn as one mesh (_add_rigid_boxes, _add_cup)
BACKDROP = ("backdrop", "backdrop_left", "backdrop_right")
BACKDROP_BOXES = (([1.2, 0.01, 0.6], [0, 0.75, 0.3]), ([0.01, 0.8, 0.6], [-0.9, 0, 0.3]),   # (half size, centre)
                  ([0.01, 0.8, 0.6], [0.9, 0, 0.3]))


def build_scene(props: list[tuple[str, str, str]], image_size: int, arms: int = 1) -> mjcf.RootElement:
    """props: (name, kind, colour) for each prop the task's layout needs (distractors included); arms: 1 or 2
    floating grippers."""
    root = mjcf.RootElement(model="vlaos_tabletop")
    root.compiler.angle = "radian"
    root.option.timestep = physics_timestep([kind for _, kind, _ in props])
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    root.option.impratio = 10
    # Shadow maps and multisampling dominate offscreen render time at small resolutions.
    root.visual.quality.shadowsize = 0
    root.visual.quality.offsamples = 0
    root.visual.map.znear = 0.01
    root.visual.headlight.ambient = [0.35, 0.35, 0.35]
    root.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    # An offscreen buffer larger than the images costs time on every frame (measured: 0.85 -> 0.59 ms).
    getattr(root.visual, "global").offwidth = int(image_size)
    getattr(root.visual, "global").offheight = int(image_size)
    root.default.geom.condim = 4
    root.default.geom.friction = [1.5, 0.005, 0.0001]
    root.default.geom.solref = [0.01, 1]

    root.asset.add("texture", name="floor_tex", type="2d", builtin="checker", width=64, height=64,
                   rgb1=[0.3, 0.32, 0.35], rgb2=[0.25, 0.27, 0.3])
    root.asset.add("material", name="floor_mat", texture="floor_tex", texrepeat=[8, 8])
    for i, (builtin, rgb1, rgb2) in enumerate(TEXTURES):   # unused until a texture perturbation picks one
        root.asset.add("texture", name=f"perturb_tex{i}", type="2d", builtin=builtin, width=32, height=32,
                       rgb1=rgb1, rgb2=rgb2, mark="random", random=0.05)
        root.asset.add("material", name=f"perturb_mat{i}", texture=f"perturb_tex{i}", texrepeat=[4, 4])
    root.worldbody.add("light", name="main_light", pos=[0.3, -0.4, 1.2], dir=[-0.25, 0.35, -1],
                       directional=True, castshadow=False, diffuse=[0.6, 0.6, 0.6], specular=[0.1, 0.1, 0.1])
    # A plane is drawn as a grid of quads at its third size (the spacing); at 5 cm that grid cost a quarter
    # of every 64 px frame.
    root.worldbody.add("geom", name="floor", type="plane", size=[2, 2, 1.0], pos=[0, 0, -0.75],
                       material="floor_mat", contype=0, conaffinity=0)
    # The table collides as a plane (cheaper than box-box contacts); the box is only what the cameras see.
    root.worldbody.add("geom", name="table", type="box", size=[0.45, 0.4, 0.02], pos=[0, 0.05, -0.02],
                       rgba=[0.62, 0.5, 0.38, 1], contype=0, conaffinity=0)
    # contype 2, not the default 1: a geom of contype 0 and conaffinity 1 (a dustpan's floor) touches every
    # prop but not the table; every other pair collides as before
    root.worldbody.add("geom", name="table_surface", type="plane", size=[0.45, 0.4, 0.01], pos=[0, 0.05, 0],
                       group=3, contype=2, conaffinity=1)
    # A backdrop behind the table that only background_texture shows (perturb.py moves it into place from a
    # speck under the table, in a geom group the cameras do not draw). Built at full size it would enlarge the
    # model's extent, which scales the depth range, and change every unperturbed image by a few pixels.
    for name in BACKDROP:
        root.worldbody.add("geom", name=name, type="box", size=[0.001] * 3, pos=[0, 0, -0.1], rgba=[0.4, 0.4, 0.42, 1],
                           group=HIDDEN_GROUP, contype=0, conaffinity=0)
    root.worldbody.add("camera", name="agentview", pos=list(AGENTVIEW_POS), fovy=AGENTVIEW_FOVY,
                       xyaxes=look_at_xyaxes(AGENTVIEW_POS, AGENTVIEW_TARGET))
    for prefix in ARM_PREFIXES[:arms]:
        _add_gripper(root, prefix)
    for name, kind, color in props:
        if kind in GRASPABLE_KINDS:
            _add_graspable(root, name, kind, color)
        elif kind in DEFORMABLE_KINDS:
            _add_flex(root, name, kind, color)
        else:
            _add_fixed_prop(root, name, kind, color)
    return root
