"""Planning annotations: loc-token maths, visual-plan text, drawing, and labels from a real replayed demo."""
import re

import numpy as np
import pytest

from vlaos_core.data.annotate import LANGUAGE_KEYS, AnnotationConfig, affordance_bins, move_primitive
from vlaos_core.data.visual_plan import (
    draw_visual_plan,
    format_visual_plan,
    loc_center,
    loc_token,
    loc_tokens,
    parse_visual_plan,
)


@pytest.mark.parametrize("image_size,P", [(64, 16), (32, 8), (224, 32)])
def test_every_bin_centre_maps_back_to_its_bin(image_size, P):
    for i in range(P * P):
        u, v = loc_center(i, image_size, P)
        assert loc_token(u, v, image_size, P) == i


def test_loc_token_is_row_major_from_top_left_and_clips():
    assert loc_token(0, 0, 64, 16) == 0
    assert loc_token(63.9, 0, 64, 16) == 15          # top-right
    assert loc_token(0, 4.0, 64, 16) == 16           # second row starts at v = 64/16
    assert loc_token(63.9, 63.9, 64, 16) == 255
    assert loc_token(-5, 80, 64, 16) == 15 * 16      # off-image points clip to the border bins
    uv = np.array([[0.5, 0.5], [10.0, 20.0]])
    assert loc_tokens(uv, 64, 16).tolist() == [0, 5 * 16 + 2]
    with pytest.raises(ValueError, match="outside the 16x16 grid"):
        loc_center(256, 64, 16)


def test_parse_inverts_format():
    plan = {"bboxes": {"red cube": (17, 34), "bowl": (100, 133), "wooden cabinet": (0, 255)},
            "flow": [5, 5, 21, 37, 37], "affordance": [18, 19, 34, 35]}
    text = format_visual_plan(plan)
    assert text.startswith("VISUAL OBJECT BBOXES: red cube <loc_17><loc_34>, bowl <loc_100><loc_133>")
    assert parse_visual_plan(text, 16) == plan
    empty = {"bboxes": {}, "flow": [], "affordance": []}
    assert parse_visual_plan(format_visual_plan(empty), 16) == empty


def test_parse_rejects_malformed_text_when_strict_and_salvages_when_not():
    with pytest.raises(ValueError, match="must read 'VISUAL OBJECT BBOXES"):
        parse_visual_plan("VISUAL EE FLOW: <loc_1> VISUAL AFFORDANCE: <loc_2>", 16)
    with pytest.raises(ValueError, match="outside the 16x16 grid"):
        parse_visual_plan("VISUAL OBJECT BBOXES: cube <loc_1><loc_300> VISUAL EE FLOW: VISUAL AFFORDANCE:", 16)
    with pytest.raises(ValueError, match="bad box 'cube <loc_1>'"):
        parse_visual_plan("VISUAL OBJECT BBOXES: cube <loc_1> VISUAL EE FLOW: VISUAL AFFORDANCE:", 16)
    with pytest.raises(ValueError, match="only <loc_i> tokens"):
        parse_visual_plan("VISUAL OBJECT BBOXES: VISUAL EE FLOW: <loc_1> left VISUAL AFFORDANCE:", 16)
    generated = "VISUAL OBJECT BBOXES: cube <loc_1><loc_20>, junk VISUAL EE FLOW: <loc_3><loc_999><loc_4>"
    assert parse_visual_plan(generated, 16, strict=False) == {
        "bboxes": {"cube": (1, 20)}, "flow": [3, 4], "affordance": []}


def test_draw_visual_plan_puts_each_element_in_its_channel():
    plan = {"bboxes": {"cube": (loc_token(8, 8, 64, 16), loc_token(23, 15, 64, 16))},
            "flow": [loc_token(40, 40, 64, 16)], "affordance": [loc_token(60, 4, 64, 16)]}
    image = draw_visual_plan(plan, 64, 16)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    red = np.argwhere(image[..., 0] > 0)
    assert red[:, 0].min() == 8 and red[:, 0].max() == 15 and red[:, 1].min() == 8 and red[:, 1].max() == 23
    assert image[12, 12, 0] == 0                      # outline, not filled
    assert image[40:44, 40:44, 1].min() == 255 and image[..., 1].sum() == 16 * 255
    assert image[4:8, 60:64, 2].min() == 255 and image[..., 2].sum() == 16 * 255


def test_config_rejects_a_grid_that_does_not_divide_the_image():
    with pytest.raises(ValueError, match=r"P=10 must divide the image size 64.*valid P: \[2, 4, 8, 16, 32, 64\]"):
        AnnotationConfig(P=10).check(64)
    with pytest.raises(ValueError, match=r"AnnotationConfig has no field\(s\) \['grid'\]"):
        AnnotationConfig.from_dict({"P": 16, "grid": 3})


def test_move_primitive_names_axes_in_the_camera_view():
    cfg = AnnotationConfig()
    right, forward = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    move = lambda delta, dyaw=0.0, g0=-1.0, g1=-1.0: move_primitive(np.array(delta), dyaw, g0, g1, right, forward, cfg)
    assert move([0, 0.05, 0]) == "move left"
    assert move([0.05, 0, -0.03]) == "move forward and down"
    assert move([0.004, 0.004, 0.004]) == "stop"      # below the threshold
    assert move([0, 0, 0], dyaw=-0.5) == "rotate clockwise"
    assert move([0, 0, -0.02], g1=1.0) == "move down, close gripper"
    assert move([0, 0, 0], g0=1.0, g1=-1.0) == "open gripper"


def test_affordance_stays_inside_the_target_mask():
    cfg = AnnotationConfig(P=16, sigma_px=3.0, threshold=0.5)
    mask = np.zeros((64, 64), bool)
    mask[20:28, 30:38] = True                          # the target occupies bins rows 5-6, cols 7-9
    bins = affordance_bins(mask, np.array([34.0, 24.0]), cfg)
    rows, cols = np.nonzero(bins)
    assert len(rows) > 0 and rows.min() >= 5 and rows.max() <= 6 and cols.min() >= 7 and cols.max() <= 9
    hidden = affordance_bins(np.zeros((64, 64), bool), np.array([34.0, 24.0]), cfg)
    assert np.flatnonzero(hidden).tolist() == [loc_token(34, 24, 64, 16)]


# ----------------------------------------------------------------------------- on a real replayed demo

@pytest.fixture(scope="module")
def replayed():
    """One real expert demo of a pick-and-place task at 32 px, annotated by replaying its states."""
    from vlaos_core.data.annotate import annotate_demo
    from vlaos_core.data.collect import record_demo
    from vlaos_core.sim import EnvConfig, ScriptedExpert, get_suite, make_env

    task = get_suite("spatial")[0]
    env = make_env(task, EnvConfig(image_size=32))
    demo = record_demo(env, ScriptedExpert(env), seed=3)
    assert demo is not None, "the expert should solve this task"
    cfg = AnnotationConfig(P=8, K=4)
    return env, demo, cfg, annotate_demo(env, demo, 3, cfg)


def test_projected_object_centre_lies_in_its_bbox(replayed):
    env, demo, cfg, ann = replayed
    boxes = ann["bboxes_px"]
    area = (boxes[..., 2] - boxes[..., 0] + 1) * (boxes[..., 3] - boxes[..., 1] + 1)
    checked = 0
    for t in range(0, len(demo["states"]), 5):
        env.set_state(demo["states"][t])
        objects = env.privileged()["objects"]
        for j, name in enumerate(env.object_names):
            if boxes[t, j, 0] < 0 or area[t, j] < 0.8 * area[0, j]:
                continue  # hidden or partly hidden (behind the gripper): the true centre may lie outside
            x1, y1, x2, y2 = boxes[t, j]
            u, v = env.project(objects[name]["pos"][None], cfg.camera)[0]
            assert x1 <= u < x2 + 1 and y1 <= v < y2 + 1, (t, name, (u, v), (x1, y1, x2, y2))
            checked += 1
    assert checked >= 2 * len(env.object_names)


def test_first_flow_point_is_the_projected_gripper(replayed):
    env, demo, cfg, ann = replayed
    T = len(demo["states"])
    projected = env.project(demo["obs"]["ee_pos"].astype(np.float64), cfg.camera)
    np.testing.assert_allclose(ann["flow_px"][:, 0], projected, atol=1e-4)
    np.testing.assert_allclose(ann["flow_px"][-1], np.repeat(projected[-1:], 16, 0), atol=1e-4)  # clipped at end
    assert ann["foresight_index"].tolist() == np.minimum(np.arange(T) + 4, T - 1).tolist()
    first = re.search(r"GRIPPER POSITION: \[(\d+), (\d+),", ann["language"][0])
    assert (int(first[1]), int(first[2])) == tuple(np.floor(projected[0]).astype(int))


def test_language_and_visual_text_follow_the_formats(replayed):
    env, demo, cfg, ann = replayed
    pattern = "".join(f"{re.escape(key)}: (.+?) " for key in LANGUAGE_KEYS[:-1]) + r"GRIPPER POSITION: \[(.+)\]"
    plan = f"1. {env.task.plan[0].description[:1].upper()}"
    moves = set()
    for t, text in enumerate(ann["language"]):
        fields = re.fullmatch(pattern, text)
        assert fields, text
        assert fields[2].startswith(plan) and fields[2].endswith(f"{len(env.task.plan) + 1}. Stop.")
        assert len(fields[8].split(", ")) == 32
        moves.add(fields[7])
        parsed = parse_visual_plan(ann["visual"][t], cfg.P)
        assert len(parsed["flow"]) == 16 and parsed["affordance"]
        assert np.flatnonzero(ann["affordance_mask"][t]).tolist() == parsed["affordance"]
    assert "close gripper" in " ".join(moves) and "open gripper" in " ".join(moves)
    assert any(m.startswith("move ") for m in moves)


def test_annotations_are_deterministic_for_a_seed(replayed):
    from vlaos_core.data.annotate import annotate_demo
    env, demo, cfg, ann = replayed
    again = annotate_demo(env, demo, 3, cfg)
    assert again["language"] == ann["language"] and again["visual"] == ann["visual"]
    for key in ("bboxes_px", "flow_px", "affordance_mask", "foresight_index"):
        np.testing.assert_array_equal(again[key], ann[key])
    reworded = annotate_demo(env, demo, 3, AnnotationConfig(P=8, K=4, seed=1))
    assert reworded["language"] != ann["language"] and reworded["visual"] == ann["visual"]


def test_move_axes_follow_the_camera_image(replayed):
    from vlaos_core.data.annotate import camera_axes
    env, demo, cfg, _ = replayed
    env.set_state(demo["states"][0])
    point = demo["obs"]["ee_pos"][0].astype(np.float64)
    right, forward = camera_axes(env, cfg.camera, point)
    base, to_right, ahead = env.project(np.stack([point, point + 0.05 * right, point + 0.05 * forward]), cfg.camera)
    assert to_right[0] - base[0] > 1.0 and abs(to_right[1] - base[1]) < 0.5   # right: along the image rows
    assert ahead[1] - base[1] < -1.0                                          # forward: up the picture
    assert abs(right @ forward) < 1e-9 and right[2] == forward[2] == 0.0
