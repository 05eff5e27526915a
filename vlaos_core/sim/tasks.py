"""Tasks are data: an instruction, a layout (which props, where, how much they vary at reset), a canonical
plan of subtasks, and per-primitive success predicates. Five suites mirror LIBERO's: spatial, object, goal,
long (10 tasks each) and pretrain (the LIBERO-90 analogue, disjoint from long). Five more stand in for the
paper's other benchmark families: 3d (10 tasks, COLOSSEUM's role: success depends on height and depth),
assembly (5, FurnitureBench's: millimetre fits), articulated (8, DexArt's: hinged parts), deformable (4, the
paper's real-world rope and cloth tasks: MuJoCo flexes) and dual_arm (8, PerAct2's: two grippers at once,
each on its own subtasks or both on one tray, bar, chest or dustpan).

Layout coordinates are table-top metres (see scene.py: +x right, +y away from the agentview camera).
"""
import difflib
import re
from dataclasses import asdict, dataclass, replace

from .scene import KINDS

PRIMITIVES = ("pick_place", "stack", "push", "open_drawer", "close_drawer", "put_in_drawer", "twist",
              "turn_faucet", "open_door", "close_door", "turn_valve", "open_lid", "lift_handle",
              "straighten_rope", "bend_rope", "fold_cloth", "lift_tray", "hand_over", "hold_lid",
              "hold_dustpan", "sweep")
FLEX_INITS = ("rest", "curved")   # a rope or cloth starts at rest (straight, flat), or a rope bent (layout.curved_rope)


class UnknownTaskError(ValueError):
    pass


@dataclass(frozen=True)
class Subtask:
    primitive: str
    obj: str            # the prop it moves ("cabinet" for drawer primitives)
    target: str = ""    # container / bottom cube / zone; "" for drawer primitives
    description: str = ""
    arm: int = 0        # which gripper does it (a dual-arm task's second is 1)

    def __post_init__(self):
        if self.primitive not in PRIMITIVES:
            raise ValueError(f"unknown primitive {self.primitive!r}; expected one of {PRIMITIVES}")
        if not self.description:
            object.__setattr__(self, "description", describe(self.primitive, self.obj, self.target))


@dataclass(frozen=True)
class Prop:
    name: str
    kind: str
    color: str
    xy: tuple[float, float]     # nominal position
    jitter: float = 0.025       # uniform +-jitter on x and y at every reset

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"prop {self.name!r}: unknown kind {self.kind!r}; expected one of {KINDS}")


@dataclass(frozen=True)
class Task:
    name: str                           # "<suite>/<slug>"
    suite: str
    instruction: str
    plan: tuple[Subtask, ...]
    max_steps: int
    props: tuple[Prop, ...]
    drawer_open_init: tuple[float, float] = (0.0, 0.0)   # range of the drawer's initial open fraction
    cube_yaw_range: float = 0.6                           # cubes start at a uniform yaw in +-this (rad)
    joint_init: tuple[float, float] = (0.0, 0.0)          # range of a hinged prop's initial angle (rad)
    flex_init: str = "rest"                               # a rope's or cloth's initial shape (FLEX_INITS)
    arms: int = 1                                         # floating grippers in the scene (1 or 2)

    def __post_init__(self):
        if self.flex_init not in FLEX_INITS:
            raise ValueError(f"task {self.name}: flex_init={self.flex_init!r}; expected one of {FLEX_INITS}")
        if self.arms not in (1, 2) or any(not 0 <= s.arm < self.arms for s in self.plan):
            raise ValueError(f"task {self.name}: arms={self.arms!r} with subtasks for arms "
                             f"{sorted({s.arm for s in self.plan})}; expected 1 or 2 arms, each subtask's arm below it")

    def prop(self, name: str) -> Prop:
        for p in self.props:
            if p.name == name:
                return p
        raise KeyError(f"task {self.name}: no prop {name!r}; props are {[p.name for p in self.props]}")

    def to_dict(self) -> dict:
        d = asdict(self)
        if tuple(self.joint_init) == (0.0, 0.0):   # added later: absent means 0, so earlier files' settings match
            del d["joint_init"]
        if self.flex_init == "rest":               # added later too
            del d["flex_init"]
        if self.arms == 1:                         # and the second arm
            del d["arms"]
            for sub in d["plan"]:
                del sub["arm"]
        return d


def _on(target: str) -> bool:
    """Whether an object goes "on" the target (a plate, a stand) rather than "in" it."""
    return target.startswith("plate") or " plate" in target or "stand" in target


def describe(primitive: str, obj: str, target: str) -> str:
    preposition = "on" if _on(target) else "in"
    return {
        "pick_place": f"pick up the {obj} and place it {preposition} the {target}",
        "stack": f"stack the {obj} on the {target}",
        "push": f"push the {obj} to the {target}",
        "open_drawer": "open the drawer of the cabinet",
        "close_drawer": "close the drawer of the cabinet",
        "put_in_drawer": f"put the {obj} in the drawer",
        "twist": f"twist the {obj} in the {target} to lock it",
        "turn_faucet": f"turn on the {obj}",
        "open_door": f"open the door of the {obj}",
        "close_door": f"close the door of the {obj}",
        "turn_valve": f"turn the {obj} a quarter turn",
        "open_lid": f"open the lid of the {obj}",
        "lift_handle": f"lift the handle of the {obj} upright",
        "straighten_rope": f"straighten the {obj}",
        "bend_rope": f"bend the {obj} into a U",
        "fold_cloth": f"fold the {obj} corner to corner",
        "lift_tray": f"lift the {obj} level with the other gripper",
        "hand_over": f"hand the {obj} over to the other gripper",
        "hold_lid": f"open the lid of the {obj} and hold it open",
        "hold_dustpan": f"hold the {obj} still",
        "sweep": f"sweep the {obj} into the {target}",
    }[primitive]


def short_name(s: Subtask) -> str:
    """Compact slug part of a subtask, e.g. put_red_cube_in_bowl, open_drawer."""
    preposition = "on" if _on(s.target) else "in"
    return slugify({"pick_place": f"put {s.obj} {preposition} {s.target}", "stack": f"stack {s.obj} on {s.target}",
                    "push": f"push {s.obj} to {s.target}", "open_drawer": "open drawer",
                    "close_drawer": "close drawer", "put_in_drawer": f"put {s.obj} in drawer",
                    "twist": f"twist {s.obj}", "turn_faucet": f"turn on {s.obj}", "open_door": f"open {s.obj}",
                    "close_door": f"close {s.obj}", "turn_valve": f"turn {s.obj}", "open_lid": f"open {s.obj}",
                    "lift_handle": f"lift {s.obj} handle",
                    "straighten_rope": f"straighten {s.obj}", "bend_rope": f"bend {s.obj} into u",
                    "fold_cloth": f"fold {s.obj}", "lift_tray": f"lift {s.obj}",
                    "hand_over": f"hand over {s.obj}", "hold_lid": f"hold {s.obj} open",
                    "hold_dustpan": f"hold {s.obj}", "sweep": f"sweep {s.obj} into {s.target}"}[s.primitive])


def slugify(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


# Per-subtask step budgets; a task's max_steps is their sum (the expert needs roughly half).
STEP_BUDGET = {"pick_place": 110, "stack": 110, "push": 130, "open_drawer": 90, "close_drawer": 80,
               "put_in_drawer": 120, "twist": 80, "turn_faucet": 90, "open_door": 110, "close_door": 90,
               "turn_valve": 80, "open_lid": 90, "lift_handle": 90, "straighten_rope": 130, "bend_rope": 90,
               "fold_cloth": 90, "lift_tray": 80, "hand_over": 100, "hold_lid": 90,
               "hold_dustpan": 60, "sweep": 130}


def make_task(suite: str, plan: list[Subtask], props: list[Prop], instruction: str = "", slug: str = "",
              **kwargs) -> Task:
    instruction = instruction or " then ".join(s.description for s in plan)
    names = {p.name for p in props}
    for s in plan:
        for needed in (s.obj, s.target):
            if needed and needed not in names:
                raise ValueError(f"task {instruction!r}: plan uses {needed!r} but the layout has {sorted(names)}")
    slug = slug or "_then_".join(short_name(s) for s in plan)
    return Task(name=f"{suite}/{slug}", suite=suite, instruction=instruction,
                plan=tuple(plan), max_steps=sum(STEP_BUDGET[s.primitive] for s in plan), props=tuple(props),
                **kwargs)


def cube(color, xy, jitter=0.025, name=""):
    return Prop(name or f"{color} cube", "cube", color, xy, jitter)


def can(color, xy, jitter=0.025):
    return Prop(f"{color} can", "can", color, xy, jitter)


def fixed(kind, xy, color, jitter=0.02, name=""):
    return Prop(name or kind, kind, color, xy, jitter)


def pick(obj, target):
    return Subtask("pick_place", obj, target)


# ---------------------------------------------------------------- spatial: same objects, target by relation
def _spatial_suite() -> list[Task]:
    # (relation, container to place in, bowl xy, plate xy, target cube xy, other cube xy)
    rows = [
        ("left of the bowl", "plate", (0.0, 0.10), (0.12, -0.08), (-0.13, 0.10), (0.13, 0.10)),
        ("right of the bowl", "plate", (0.0, 0.10), (-0.12, -0.08), (0.13, 0.10), (-0.13, 0.10)),
        ("in front of the bowl", "plate", (-0.06, 0.15), (0.14, -0.02), (-0.06, 0.01), (0.09, 0.16)),
        ("behind the bowl", "plate", (-0.06, 0.0), (0.13, 0.14), (-0.06, 0.14), (0.09, -0.03)),
        ("left of the plate", "bowl", (0.0, -0.09), (0.0, 0.09), (-0.15, 0.09), (0.15, 0.09)),
        ("right of the plate", "bowl", (0.0, -0.09), (0.0, 0.09), (0.15, 0.09), (-0.15, 0.09)),
        ("in front of the plate", "bowl", (-0.13, -0.03), (0.06, 0.15), (0.06, 0.0), (-0.10, 0.15)),
        ("behind the plate", "bowl", (-0.13, 0.15), (0.06, 0.0), (0.06, 0.15), (-0.10, -0.03)),
        ("between the bowl and the plate", "plate", (-0.16, 0.06), (0.16, 0.06), (0.0, 0.06), (0.0, -0.09)),
        ("next to the plate", "bowl", (-0.08, -0.07), (0.13, 0.10), (0.13, -0.05), (-0.15, 0.11)),
    ]
    tasks = []
    for relation, container, bowl_xy, plate_xy, target_xy, other_xy in rows:
        # Both cubes look the same; only the relation tells them apart, so jitter stays small.
        props = [fixed("bowl", bowl_xy, "white", 0.012), fixed("plate", plate_xy, "gray", 0.012),
                 cube("red", target_xy, 0.012), cube("red", other_xy, 0.012, name="red cube 2")]
        where = "on" if container == "plate" else "in"
        sentence = f"pick up the red cube {relation} and place it {where} the {container}"
        plan = [Subtask("pick_place", "red cube", container, sentence)]
        tasks.append(make_task("spatial", plan, props, instruction=sentence, slug=slugify(sentence)))
    return tasks


# ---------------------------------------------------------------- object: different target objects
OBJECT_SUITE_ITEMS = [("cube", c) for c in ("red", "green", "blue", "yellow", "purple", "orange")] + \
                     [("can", c) for c in ("white", "red", "green", "blue")]


def _object_suite() -> list[Task]:
    slots = [(-0.16, 0.10), (-0.04, -0.07), (0.15, -0.08)]
    tasks = []
    n = len(OBJECT_SUITE_ITEMS)
    for i in range(n):
        chosen = [OBJECT_SUITE_ITEMS[(i + k * 3) % n] for k in range(3)]
        order = [(i + k) % 3 for k in range(3)]   # the target visits every slot across the suite
        props = [fixed("basket", (0.10, 0.12), "brown", 0.015)]
        for (kind, color), slot in zip(chosen, order):
            props.append(cube(color, slots[slot], 0.02) if kind == "cube" else can(color, slots[slot], 0.02))
        target = props[1].name
        tasks.append(make_task("object", [pick(target, "basket")], props))
    return tasks


# ---------------------------------------------------------------- goal: one layout, different goals
def _goal_layout() -> list[Prop]:
    # The drawer sweeps x in [0.01, 0.25], y < 0.11; push paths (cube -> zone) cross no other prop.
    return [fixed("cabinet", (0.13, 0.21), "brown", 0.01), fixed("bowl", (-0.17, 0.13), "white"),
            fixed("plate", (0.16, -0.15), "gray"), fixed("zone", (-0.15, -0.11), "green", name="green zone"),
            cube("red", (-0.08, 0.04), 0.02), cube("blue", (0.02, -0.08), 0.02)]


def _goal_suite() -> list[Task]:
    plans = [[pick("red cube", "bowl")], [pick("red cube", "plate")], [pick("blue cube", "bowl")],
             [pick("blue cube", "plate")], [Subtask("stack", "red cube", "blue cube")],
             [Subtask("stack", "blue cube", "red cube")], [Subtask("open_drawer", "cabinet")],
             [Subtask("close_drawer", "cabinet")], [Subtask("push", "blue cube", "green zone")],
             [Subtask("push", "red cube", "green zone")]]
    # The drawer starts half open so that both opening and closing it are goals of the same layout.
    return [make_task("goal", plan, _goal_layout(), drawer_open_init=(0.4, 0.6)) for plan in plans]


# ---------------------------------------------------------------- long: two or three subtasks
def _long_suite() -> list[Task]:
    open_, close = Subtask("open_drawer", "cabinet"), Subtask("close_drawer", "cabinet")
    specs = [
        ([pick("red cube", "bowl"), close],
         [fixed("cabinet", (0.12, 0.21), "brown", 0.01), fixed("bowl", (-0.15, 0.1), "white"),
          cube("red", (-0.1, -0.08))], (0.9, 1.0)),
        ([open_, Subtask("put_in_drawer", "yellow cube", "")],
         [fixed("cabinet", (0.1, 0.21), "brown", 0.01), cube("yellow", (-0.12, -0.06)),
          cube("green", (-0.16, 0.12))], (0.0, 0.0)),
        ([pick("red cube", "bowl"), pick("blue cube", "plate")],
         [cube("red", (-0.15, -0.06)), cube("blue", (0.15, -0.06)), fixed("bowl", (-0.08, 0.13), "white"),
          fixed("plate", (0.1, 0.13), "gray")], (0.0, 0.0)),
        ([Subtask("stack", "red cube", "blue cube"), pick("green cube", "bowl")],
         [cube("red", (-0.14, -0.07)), cube("blue", (-0.06, 0.12)), cube("green", (0.14, -0.07)),
          fixed("bowl", (0.1, 0.12), "white")], (0.0, 0.0)),
        ([open_, Subtask("put_in_drawer", "red cube", ""), close],
         [fixed("cabinet", (-0.08, 0.21), "brown", 0.01), cube("red", (0.14, -0.06))], (0.0, 0.0)),
        ([pick("green cube", "plate"), pick("red cube", "basket")],
         [cube("green", (-0.17, -0.08)), cube("red", (0.0, -0.1)), fixed("plate", (-0.12, 0.12), "gray"),
          fixed("basket", (0.14, 0.1), "brown")], (0.0, 0.0)),
        ([Subtask("push", "blue cube", "green zone"), pick("red cube", "bowl")],
         [cube("blue", (-0.1, 0.02)), fixed("zone", (-0.1, -0.13), "green", name="green zone"),
          cube("red", (0.13, -0.07)), fixed("bowl", (0.1, 0.13), "white")], (0.0, 0.0)),
        ([pick("white can", "basket"), close],
         [fixed("cabinet", (-0.1, 0.21), "brown", 0.01), can("white", (0.15, -0.1)),
          fixed("basket", (0.13, 0.11), "brown")], (0.9, 1.0)),
        ([pick("red cube", "basket"), pick("blue cube", "basket")],
         [cube("red", (-0.15, -0.07)), cube("blue", (0.15, -0.07)), fixed("basket", (0.0, 0.12), "brown")],
         (0.0, 0.0)),
        ([pick("yellow cube", "bowl"), pick("green cube", "plate"), pick("red cube", "basket")],
         [cube("yellow", (-0.19, -0.08)), cube("green", (0.0, -0.1)), cube("red", (0.19, -0.08)),
          fixed("bowl", (-0.19, 0.1), "white"), fixed("plate", (-0.02, 0.13), "gray"),
          fixed("basket", (0.18, 0.11), "brown")], (0.0, 0.0)),
    ]
    return [make_task("long", plan, props, drawer_open_init=drawer) for plan, props, drawer in specs]


# ---------------------------------------------------------------- pretrain: other layouts and combinations
def _pretrain_suite() -> list[Task]:
    open_, close = Subtask("open_drawer", "cabinet"), Subtask("close_drawer", "cabinet")
    closed, opened = (0.0, 0.0), (0.9, 1.0)
    scenes = {
        "scene_a": ([cube("red", (-0.16, -0.06)), cube("blue", (0.0, -0.1)), cube("yellow", (0.16, -0.06)),
                     fixed("bowl", (-0.1, 0.13), "white"), fixed("plate", (0.1, 0.13), "gray")],
                    [([pick(c, t)], closed) for c in ("red cube", "blue cube", "yellow cube")
                     for t in ("bowl", "plate")]
                    + [([Subtask("stack", a, b)], closed) for a, b in
                       (("red cube", "blue cube"), ("blue cube", "yellow cube"), ("yellow cube", "red cube"))]),
        "scene_b": ([cube("green", (-0.14, 0.02)), can("white", (-0.17, -0.12)), cube("purple", (0.14, 0.02)),
                     fixed("basket", (0.01, -0.12), "brown"), fixed("zone", (0.0, 0.16), "blue", name="blue zone")],
                    [([pick(o, "basket")], closed) for o in ("green cube", "white can", "purple cube")]
                    + [([Subtask("push", o, "blue zone")], closed) for o in ("green cube", "purple cube")]
                    + [([Subtask("stack", "purple cube", "green cube")], closed),
                       ([pick("green cube", "basket"), pick("purple cube", "basket")], closed)]),
        "scene_c": ([fixed("cabinet", (0.11, 0.21), "gray", 0.01), cube("orange", (-0.14, -0.05)),
                     can("red", (-0.03, -0.12)), fixed("plate", (-0.15, 0.12), "white")],
                    [([open_], closed), ([close], opened), ([Subtask("put_in_drawer", "orange cube")], opened),
                     ([Subtask("put_in_drawer", "red can")], opened), ([pick("orange cube", "plate")], closed),
                     ([pick("red can", "plate")], closed),
                     ([open_, Subtask("put_in_drawer", "orange cube")], closed)]),
        "scene_d": ([cube("blue", (-0.15, -0.08)), cube("green", (0.15, -0.08)), fixed("bowl", (-0.12, 0.12), "white"),
                     fixed("basket", (0.12, 0.12), "brown"),
                     fixed("zone", (0.0, -0.17), "yellow", 0.015, name="yellow zone")],
                    [([pick(c, t)], closed) for c in ("blue cube", "green cube") for t in ("bowl", "basket")]
                    + [([Subtask("push", c, "yellow zone")], closed) for c in ("blue cube", "green cube")]
                    + [([Subtask("stack", "green cube", "blue cube")], closed),
                       ([pick("blue cube", "bowl"), pick("green cube", "basket")], closed)]),
        "scene_e": ([fixed("cabinet", (-0.1, 0.21), "brown", 0.01), cube("yellow", (0.16, -0.04)),
                     can("white", (0.04, -0.12)), fixed("bowl", (0.14, 0.13), "white")],
                    [([open_], closed), ([close], opened), ([Subtask("put_in_drawer", "yellow cube")], opened),
                     ([Subtask("put_in_drawer", "white can")], opened), ([pick("yellow cube", "bowl")], closed),
                     ([pick("white can", "bowl")], closed), ([pick("yellow cube", "bowl"), close], opened)]),
        "scene_f": ([cube("pink", (-0.15, 0.02)), cube("cyan", (0.0, -0.09)), cube("red", (0.15, 0.02)),
                     fixed("plate", (0.0, 0.14), "white"),
                     fixed("zone", (-0.14, -0.15), "purple", 0.015, name="purple zone")],
                    [([pick(c, "plate")], closed) for c in ("pink cube", "cyan cube", "red cube")]
                    + [([Subtask("push", c, "purple zone")], closed) for c in ("pink cube", "cyan cube")]
                    + [([Subtask("stack", "cyan cube", "pink cube")], closed)]),
    }
    tasks = []
    for scene_name, (props, plans) in scenes.items():
        for plan, drawer in plans:
            slug = f"{scene_name}_" + "_then_".join(short_name(s) for s in plan)
            tasks.append(make_task("pretrain", plan, props, slug=slug, drawer_open_init=drawer))
    return tasks


# ---------------------------------------------------------------- 3d: success depends on height and depth
def _3d_suite() -> list[Task]:
    def stands(low_xy, high_xy):   # the same colour: only their height tells them apart
        return [fixed("low_stand", low_xy, "white", 0.015, name="low stand"),
                fixed("high_stand", high_xy, "white", 0.015, name="high stand")]

    def bowls(far_xy, near_xy):    # one behind the other as the agentview camera looks: only depth differs
        return [fixed("bowl", far_xy, "white", 0.012, name="far bowl"),
                fixed("bowl", near_xy, "white", 0.012, name="near bowl")]
    stack = lambda top, bottom: Subtask("stack", top, bottom)
    # Nothing at x ~ 0 behind y ~ 0: the gripper's start hides that part of the agentview image.
    specs = [
        ([stack("red cube", "blue cube"), stack("green cube", "red cube")],
         [cube("red", (-0.15, -0.05)), cube("blue", (0.12, 0.12)), cube("green", (0.12, -0.1))]),
        ([stack("red cube", "white can")],
         [cube("red", (-0.13, -0.07)), can("white", (0.12, 0.12)), cube("blue", (0.14, -0.1))]),
        ([pick("red cube", "high stand")], stands((-0.15, 0.12), (0.15, 0.12)) + [cube("red", (0.0, -0.08))]),
        ([pick("red cube", "low stand")], stands((0.15, 0.12), (-0.15, 0.12)) + [cube("red", (0.0, -0.08))]),
        ([pick("blue can", "high stand")],
         stands((0.15, 0.02), (-0.13, 0.13)) + [can("blue", (0.08, -0.13)), cube("yellow", (-0.15, -0.08))]),
        ([pick("white can", "holder")], [fixed("holder", (0.12, 0.11), "gray"), can("white", (-0.1, -0.07))]),
        ([pick("red cube", "holder")],
         [fixed("holder", (-0.12, 0.11), "white"), cube("red", (0.12, -0.07)), cube("green", (-0.14, -0.09))]),
        ([pick("red cube", "high stand"), pick("blue cube", "low stand")],
         stands((0.15, 0.12), (-0.15, 0.12)) + [cube("red", (-0.12, -0.08)), cube("blue", (0.12, -0.08))]),
        ([pick("red cube", "far bowl")], bowls((0.09, 0.18), (0.09, -0.03)) + [cube("red", (-0.15, -0.07))]),
        ([pick("red cube", "near bowl")], bowls((-0.09, 0.18), (-0.09, -0.03)) + [cube("red", (0.15, -0.07))]),
    ]
    return [make_task("3d", plan, props) for plan, props in specs]


# ---------------------------------------------------------------- assembly: parts fitted within millimetres
def _assembly_suite() -> list[Task]:
    peg = lambda color, xy: Prop(f"{color} peg", "peg", color, xy, 0.02)
    lid = lambda color, xy: Prop(f"{color} lid", "lid", color, xy, 0.015)
    insert = Subtask("pick_place", "red peg", "socket", "insert the red peg into the socket")
    put_lid = Subtask("pick_place", "blue lid", "box", "put the blue lid on the box")
    twist = Subtask("twist", "red peg", "socket")
    socket = fixed("socket", (0.12, 0.12), "gray", 0.015)
    box = fixed("box", (-0.16, 0.13), "brown", 0.015)
    specs = [
        ([insert], [socket, peg("red", (-0.1, -0.08)), peg("green", (0.12, -0.1))]),
        ([put_lid], [box, lid("blue", (0.1, -0.07)), cube("yellow", (-0.15, -0.1))]),
        ([insert, twist], [socket, peg("red", (-0.12, -0.08))]),
        ([insert, put_lid], [socket, box, peg("red", (0.14, -0.09)), lid("blue", (-0.08, -0.08))]),
        ([Subtask("stack", "white can", "red cube"), Subtask("stack", "blue cube", "white can")],
         [cube("red", (0.1, 0.1)), can("white", (-0.14, -0.07)), cube("blue", (0.14, -0.09))]),
    ]
    # Faces start within +-11 degrees of the axes, far from the twist's 45-degree lock.
    return [make_task("assembly", plan, props, cube_yaw_range=0.2,
                      slug="_then_".join(assembly_slug(s) for s in plan)) for plan, props in specs]


def assembly_slug(s: Subtask) -> str:
    return {"socket": "insert_peg", "box": "put_lid_on_box"}[s.target] if s.primitive == "pick_place" else short_name(s)


# ---------------------------------------------------------------- articulated: hinged parts turned by the gripper
def _articulated_suite() -> list[Task]:
    faucet, valve = fixed("faucet", (0.12, 0.08), "white", 0.02), fixed("valve", (-0.13, 0.06), "gray", 0.02)
    cupboard = fixed("cupboard", (0.12, 0.17), "brown", 0.015)
    specs = [
        ([Subtask("turn_faucet", "faucet")], [faucet, cube("red", (-0.14, -0.06))], (0.0, 0.0)),
        ([Subtask("open_door", "cupboard")], [cupboard, cube("blue", (-0.16, -0.1))], (0.0, 0.0)),
        ([Subtask("close_door", "cupboard")], [cupboard, cube("green", (0.17, -0.1))], (1.15, 1.35)),
        ([Subtask("turn_valve", "valve")], [valve, can("white", (0.14, -0.06))], (0.0, 0.0)),
        ([Subtask("turn_faucet", "faucet"), Subtask("turn_valve", "valve")], [faucet, valve], (0.0, 0.0)),
        ([Subtask("open_lid", "laptop")], [fixed("laptop", (-0.1, 0.12), "gray", 0.02), cube("red", (0.16, -0.1))],
         (0.0, 0.0)),
        ([Subtask("lift_handle", "bucket")],
         [fixed("bucket", (0.12, 0.12), "blue", 0.02), can("white", (-0.15, -0.05))], (0.0, 0.0)),
        ([Subtask("open_lid", "toilet")], [fixed("toilet", (0.1, 0.1), "white", 0.02), cube("green", (-0.15, -0.08))],
         (0.0, 0.0)),
    ]
    return [make_task("articulated", plan, props, joint_init=init) for plan, props, init in specs]


# ---------------------------------------------------------------- deformable: a rope and a cloth (flexes)
def _deformable_suite() -> list[Task]:
    rope = lambda xy: Prop("rope", "rope", "orange", xy, 0.02)
    cloth = lambda xy: Prop("cloth", "cloth", "blue", xy, 0.02)
    straighten, bend = Subtask("straighten_rope", "rope"), Subtask("bend_rope", "rope")
    specs = [
        ([straighten], [rope((-0.02, 0.04)), cube("red", (0.18, -0.12))], "curved"),
        ([bend], [rope((0.0, -0.03)), cube("green", (-0.18, 0.17))], "rest"),
        ([Subtask("fold_cloth", "cloth")], [cloth((-0.04, 0.02)), can("white", (0.16, -0.1))], "rest"),
        ([straighten, bend], [rope((0.0, 0.0))], "curved"),
    ]
    return [make_task("deformable", plan, props, flex_init=init) for plan, props, init in specs]


# ---------------------------------------------------------------- dual_arm: two grippers (PerAct2's role)
ARM_NAMES = ("left", "right")


def arm_phrase(arm: int) -> str:
    """How a dual-arm subtask's description names its gripper: "with the left gripper"."""
    return f"with the {ARM_NAMES[arm]} gripper"


def _dual_arm_suite() -> list[Task]:
    """Each gripper works on its own side of the table at the same time, or both on one thing: lift the tray,
    each by its handle (one subtask per arm, both done at the step it is up, so the plan's index never rests on
    the second), hand the bar from the left to the right, which puts it on the plate, hold the chest's lid
    open (it falls shut when let go) while the other puts the can in, or hold the dustpan (it slides away when
    pushed) while the other sweeps the cube in. The language names which gripper does what."""
    def by(arm, sub):
        return replace(sub, description=f"{arm_phrase(arm)}, {sub.description}", arm=arm)
    left_bowl, right_bowl = fixed("bowl", (-0.16, 0.12), "white", name="left bowl"), \
        fixed("bowl", (0.16, 0.12), "white", name="right bowl")
    specs = [
        ([by(0, pick("red cube", "left bowl")), by(1, pick("blue cube", "right bowl"))],
         [left_bowl, right_bowl, cube("red", (-0.12, -0.07)), cube("blue", (0.12, -0.07))]),
        ([by(0, Subtask("stack", "green cube", "red cube")), by(1, pick("white can", "plate"))],
         [cube("red", (-0.17, 0.1)), cube("green", (-0.1, -0.08)), fixed("plate", (0.16, 0.1), "gray"),
          can("white", (0.12, -0.08))]),
        ([by(0, Subtask("turn_faucet", "faucet")), by(1, Subtask("turn_valve", "valve"))],
         [fixed("faucet", (-0.16, 0.08), "white", 0.02), fixed("valve", (0.14, 0.06), "gray", 0.02)]),
        ([by(0, pick("yellow cube", "basket")), by(1, Subtask("push", "purple cube", "green zone"))],
         [fixed("basket", (-0.15, 0.13), "brown", 0.015), cube("yellow", (-0.1, -0.08)),
          fixed("zone", (0.17, 0.14), "green", name="green zone"), cube("purple", (0.1, -0.06))]),
    ]
    parallel = [make_task("dual_arm", plan, props, instruction=" while ".join(s.description for s in plan), arms=2,
                          slug="_and_".join(short_name(s) for s in plan)) for plan, props in specs]
    lift = [by(arm, Subtask("lift_tray", "tray")) for arm in range(2)]
    hand = [by(0, Subtask("hand_over", "green bar")), by(1, pick("green bar", "plate"))]
    chest = [by(0, Subtask("hold_lid", "chest")), by(1, pick("white can", "chest"))]   # PerAct2's fridge
    sweep = [by(0, Subtask("hold_dustpan", "dustpan")), by(1, Subtask("sweep", "red cube", "dustpan"))]
    together = [
        make_task("dual_arm", lift, [Prop("tray", "tray", "orange", (0.0, 0.03), 0.02), cube("blue", (0.17, 0.17))],
                  instruction="lift the tray with both grippers", arms=2, slug="lift_tray_with_both_grippers"),
        make_task("dual_arm", hand, [Prop("green bar", "bar", "green", (-0.14, -0.04), 0.02),
                                     fixed("plate", (0.16, 0.12), "gray"), cube("red", (0.0, 0.18))],
                  instruction="hand the green bar from the left gripper to the right one and put it on the plate",
                  arms=2, cube_yaw_range=0.2, slug="hand_over_green_bar_and_put_it_on_plate"),
        make_task("dual_arm", chest, [fixed("chest", (-0.06, 0.12), "blue", 0.015), can("white", (0.15, -0.07)),
                                      cube("red", (-0.16, -0.1))],
                  instruction="hold the lid of the chest open with the left gripper while the right gripper puts "
                              "the white can in the chest", arms=2, slug="hold_chest_open_and_put_white_can_in_it"),
        make_task("dual_arm", sweep, [Prop("dustpan", "dustpan", "gray", (-0.02, 0.1), 0.015),
                                      cube("red", (0.0, -0.08), 0.015), can("white", (0.17, 0.15))],
                  instruction="hold the dustpan with the left gripper while the right gripper sweeps the red cube "
                              "into it", arms=2, cube_yaw_range=0.2, slug="sweep_red_cube_into_held_dustpan")]
    return together + parallel   # the coordinated ones first: a profile's first tasks per suite include them


_SUITE_BUILDERS = {"spatial": _spatial_suite, "object": _object_suite, "goal": _goal_suite,
                   "long": _long_suite, "pretrain": _pretrain_suite, "3d": _3d_suite, "assembly": _assembly_suite,
                   "articulated": _articulated_suite, "deformable": _deformable_suite, "dual_arm": _dual_arm_suite}
_SUITES: dict[str, list[Task]] = {}


def list_suites() -> list[str]:
    return list(_SUITE_BUILDERS)


def get_suite(name: str) -> list[Task]:
    if name not in _SUITE_BUILDERS:
        close_matches = difflib.get_close_matches(name, list_suites(), n=3)
        hint = f" (did you mean {', '.join(close_matches)}?)" if close_matches else ""
        raise UnknownTaskError(f"unknown suite {name!r}{hint}; valid suites: {', '.join(list_suites())}")
    if name not in _SUITES:
        _SUITES[name] = _SUITE_BUILDERS[name]()
    return list(_SUITES[name])


def all_tasks() -> list[Task]:
    return [t for s in list_suites() for t in get_suite(s)]


def get_task(name: str) -> Task:
    suite = name.split("/", 1)[0] if "/" in name else ""
    if suite not in _SUITE_BUILDERS:
        raise UnknownTaskError(f"unknown task {name!r}: task names are '<suite>/<slug>' with suite one of "
                               f"{', '.join(list_suites())}")
    by_name = {t.name: t for t in get_suite(suite)}
    if name in by_name:
        return by_name[name]
    close_matches = difflib.get_close_matches(name, list(by_name), n=3, cutoff=0.4)
    hint = f"; close matches: {', '.join(close_matches)}" if close_matches else ""
    raise UnknownTaskError(f"unknown task {name!r}{hint}; suite {suite!r} has {len(by_name)} tasks "
                           f"(get_suite({suite!r}) lists them)")
