"""Benchmark figures: real renders written as PNGs of the size the layout promises, atomically."""
import re

import numpy as np
import pytest
from PIL import Image

from vlaos_core.report import benchmark_figures, viz
from vlaos_core.sim import PERTURBATIONS, get_suite, perturbation_sets


def png_size(path):
    with Image.open(path) as im:
        im.load()
        return im.size, np.asarray(im.convert("RGB"))


def test_contact_sheet_shows_each_task(tmp_path):
    tasks = get_suite("spatial")[:2] + get_suite("long")[:1]
    out = viz.contact_sheet(tasks, tmp_path / "sheet.png", image_size=32)
    width, height = viz.contact_sheet_size(3)
    (w, h), pixels = png_size(out)
    assert (w, h) == (round(width * viz.DPI), round(height * viz.DPI))
    assert pixels.std() > 10                      # frames were drawn, not a blank canvas
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]   # no temp file left behind
    assert viz.contact_sheet_layout(10) == (2, 5) and viz.contact_sheet_layout(45) == (6, 8)


def test_rollout_strip_and_cli(tmp_path):
    task = get_suite("spatial")[0]
    out = viz.rollout_strip(task, 0, tmp_path / "strip.png", n_frames=3, image_size=32)
    (w, h), pixels = png_size(out)
    assert (w, h) == (round(1.6 * 3 * viz.DPI), round(4.0 * viz.DPI)) and pixels.std() > 10

    assert benchmark_figures.main(["--out", str(tmp_path / "figs"), "--image-size", "32", "--suites", "goal"]) == 0
    written = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert written == ["annotation_overlay.png", "contact_sheet_goal.png", "expert_rollout.png", "perturbations.png"]
    assert all((tmp_path / "figs" / name).stat().st_size > 10_000 for name in written)


def test_cli_never_replaces_figures_silently_and_checks_its_out_path(tmp_path, capsys):
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "expert_rollout.png").write_bytes(b"my figure")
    argv = ["--out", str(figs), "--image-size", "32", "--suites", "goal"]
    assert benchmark_figures.main(argv) == 2
    assert capsys.readouterr().err == (f"error: --out {figs} already holds ['expert_rollout.png']; use another "
                                       "--out, or --overwrite to replace them\n")
    assert [p.name for p in figs.iterdir()] == ["expert_rollout.png"]
    assert (figs / "expert_rollout.png").read_bytes() == b"my figure"
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, message in ((a_file, f"--out {a_file} is a file; expected a folder"),
                         ("/proc/x", "--out /proc/x: cannot write in /proc")):
        assert benchmark_figures.main(["--out", str(out), "--suites", "goal"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {message}") and err.count("\n") == 1
    assert benchmark_figures.main(argv + ["--overwrite"]) == 0
    assert (figs / "expert_rollout.png").read_bytes()[:4] == b"\x89PNG"


def test_annotation_overlay_draws_the_annotations(tmp_path):
    task = get_suite("long")[0]
    out = viz.annotation_overlay(task, 0, 5, tmp_path / "overlay.png", image_size=32)
    (w, h), pixels = png_size(out)
    assert (w, h) == (1500, 490) and pixels.std() > 10
    with pytest.raises(ValueError, match=r"step must be in \[0, \d+\)"):
        viz.annotation_overlay(task, 0, 10_000, tmp_path / "bad.png", image_size=32)
    assert not (tmp_path / "bad.png").exists()


def test_wrap_tokens_never_cuts_a_token():
    text = "VISUAL EE FLOW: " + "".join(f"<loc_{i}>" for i in range(40))
    wrapped = viz.wrap_tokens(text, 30, max_lines=100)
    assert wrapped.replace("\n", "").replace(" ", "") == text.replace(" ", "")
    assert all(re.fullmatch(r"(<loc_\d+>|[A-Z :])*", line) for line in wrapped.splitlines())
    assert all(len(line) <= 30 for line in wrapped.splitlines())


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    for argv, message in ((["--suites", "nope"], "unknown suite(s) ['nope']"),
                          (["--image-size", "8"], "--image-size must be at least 16")):
        with pytest.raises(SystemExit) as exit_info:
            benchmark_figures.main(argv + ["--out", str(tmp_path)])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_perturbation_sheet_has_one_panel_per_factor_plus_none_and_all():
    sets = perturbation_sets()
    assert list(sets)[0] == "none" and list(sets)[-1] == "all" and len(sets) == len(PERTURBATIONS) + 2
    assert all(sets[f] == {f: 1.0} for f in PERTURBATIONS) and sets["all"] == {f: 1.0 for f in PERTURBATIONS}
    fig = viz.perturbation_figure(get_suite("goal")[0], {k: sets[k] for k in ("none", "table_texture")}, image_size=32)
    left, right = (ax.get_images()[0].get_array() for ax in fig.axes[:2])
    assert not np.array_equal(left, right)
