"""``luvd eval-labels``: the shipped label rules against simulated ground truth."""

from __future__ import annotations

import argparse
import json
from functools import cache, lru_cache

import numpy as np
import pytest

from luvd.config import load_rig
from luvd.labelling import Labeller
from luvd.labelling.evaluate import (
    DISTRACTORS,
    TARGETS,
    add_command,
    distractor_pixels,
    evaluate,
    iou,
    match_keypoints,
    render_uv,
    score_scene,
)
from luvd.labelling.threshold import LabelSet
from luvd.sim.scene import PAINTS, TASKS, Scene, generate_scene, render

W, H = 640, 360
#: OpenCV hue bands of the shipped rules, per paint (red wraps).
HUE_BANDS = {"blue": [(110, 130)], "green": [(65, 100)], "yellow": [(22, 42)], "red": [(130, 180), (0, 20)]}


@lru_cache(maxsize=1)
def labeller() -> Labeller:
    return Labeller(load_rig().labels)


@cache
def scene(task: str, seed: int) -> Scene:
    return generate_scene(task, seed, W, H)


def uv_frame(sc: Scene, seed: int = 0, exposure: float = 1.0) -> np.ndarray:
    return render(sc, white=0.0, uv=1.0, ambient=0.02, exposure=exposure, gain=1.0, noise=2.0,
                  rng=np.random.default_rng(seed))


def white_frame(sc: Scene) -> np.ndarray:
    return render(sc, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0,
                  rng=np.random.default_rng(0))


def labelled_on(region: np.ndarray, labels: LabelSet, classes=None) -> dict[str, int]:
    return {
        name: int(np.count_nonzero(region & (c.mask != 0)))
        for name, c in labels.classes.items()
        if classes is None or name in classes
    }


def in_band(h: np.ndarray, paint: str) -> np.ndarray:
    return np.logical_or.reduce([(h >= lo) & (h <= hi) for lo, hi in HUE_BANDS[paint]])


# --------------------------------------------------------------------------- distractors


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", range(3))
def test_a_distractor_with_a_paints_visible_hue_is_not_labelled(task, seed):
    """Red, yellow, green and blue blocks look like the paints' glow under white
    light (the shipped rules would label them there) but do not fluoresce:
    on the UV frame, at any of the rig's exposures, they get no label pixel."""
    import cv2

    sc = scene(task, seed)
    lab = labeller()
    white_labels = lab.label(white_frame(sc))
    hue = cv2.cvtColor(white_frame(sc), cv2.COLOR_BGR2HSV)[..., 0]
    checked = 0
    blocks = (("red_block", "red"), ("yellow_block", "yellow"), ("green_block", "green"), ("blue_block", "blue"))
    for region, paint in blocks:
        where = sc.regions.get(region)
        if where is None or where.sum() < 50:
            continue
        checked += 1
        # a real distractor: its visible hue is the paint's, and under white light it is labelled
        assert in_band(hue[where], paint).mean() > 0.9, region
        cls = next(c for c, p in PAINTS.items() if p == paint)
        assert labelled_on(where, white_labels, {cls})[cls] > 0.5 * where.sum(), region
        for exposure in (1.0, 0.6, 0.2):
            got = labelled_on(where, lab.label(uv_frame(sc, seed, exposure)))
            assert not any(got.values()), (region, exposure, got)
    assert checked >= 3


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", range(3))
def test_a_white_cloth_glowing_blue_is_not_labelled(task, seed):
    """A white cloth's optical brighteners glow in the blue paint's hue band,
    saturated enough: only the towel class's V floor keeps it out."""
    import cv2

    sc = scene(task, seed)
    cloth = sc.regions["white_cloth"]
    assert cloth.sum() > 500
    img = uv_frame(sc, seed)
    h, s, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    assert in_band(h[cloth], "blue").mean() > 0.9 and (s[cloth] >= 80).mean() > 0.9
    assert np.median(v[cloth]) < load_rig().labels.classes["towel_corner"].ranges[0].v[0]
    labels = labeller().label(img)
    assert labelled_on(cloth, labels, {"towel_corner"}) == {"towel_corner": 0}
    assert distractor_pixels(sc, labels)["white_cloth"]["towel_corner"] == 0


@pytest.mark.parametrize("task", ["towel", "mixed"])
@pytest.mark.parametrize("seed", range(4))
def test_the_towel_is_labelled_whole_from_its_yellow_glow(task, seed):
    """The towel class covers the cloth: the blue corner dots painted over
    the yellow come back by hole filling where the cloth surrounds them, a
    needle lying on it may too, and nothing off the cloth is taken."""
    sc = scene(task, seed)
    truth, dots = sc.masks["towel"], sc.masks["towel_corner"]
    got = labeller().label(uv_frame(sc, seed)).classes["towel"].mask != 0
    assert iou(got, truth) > 0.95, iou(got, truth)
    enclosed = filled(truth & ~dots)  # the yellow, and what it surrounds
    assert got[truth & ~dots].mean() > 0.999  # the yellow itself, red needle halo and green cables beside it too
    assert np.array_equal(got & dots, enclosed & dots)  # a dot at the cloth's edge is no hole: left out
    assert not (got & ~enclosed).any()  # never off the cloth: not the blocks, not the white cloth's blue glow


def filled(mask: np.ndarray) -> np.ndarray:
    """``mask`` with its holes filled (4-connected background not reached from the border)."""
    import cv2

    pad = np.pad(mask, 1).astype(np.uint8)
    flood = pad.copy()
    cv2.floodFill(flood, np.zeros((pad.shape[0] + 2, pad.shape[1] + 2), np.uint8), (0, 0), 1)
    return (pad | (flood == 0))[1:-1, 1:-1].astype(bool)


def test_distractor_pixels_reports_every_distractor_region():
    sc = scene("mixed", 0)
    labels = labeller().label(uv_frame(sc))
    got = distractor_pixels(sc, labels)
    assert set(DISTRACTORS) >= set(got) >= {"white_cloth", "yellow_block"}
    assert all(set(v) == set(labels.classes) for v in got.values())
    assert all(n == 0 for v in got.values() for n in v.values())


# --------------------------------------------------------------------------- scoring


def test_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    assert iou(a, b) == 1.0
    a[0, :2] = True
    assert iou(a, b) == 0.0
    b[0, 1:3] = True
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(a.astype(np.uint8) * 255, b) == pytest.approx(1 / 3)


def test_keypoints_are_matched_one_to_one_and_strays_counted():
    truth = [(10, 10), (100, 10), (100, 100), (10, 100)]
    pred = [(101, 99), (11, 10), (10, 101), (99, 11)]  # shuffled, each ~1 px off
    m = match_keypoints(pred, truth)
    assert len(m.distances) == 4 and m.missing == 0 and m.extra == 0
    assert max(m.distances) <= np.sqrt(2) + 1e-9
    m = match_keypoints([(11, 10), (100, 11), (300, 300)], truth)
    assert len(m.distances) == 2 and m.missing == 2 and m.extra == 1
    # the matching minimises the total, not each greedy pair
    m = match_keypoints([(0, 0), (0, 3)], [(0, 2), (0, -2)])
    assert sorted(m.distances) == pytest.approx([1.0, 2.0])
    assert match_keypoints([], truth).missing == 4
    assert match_keypoints(pred, []).extra == 4


def test_score_scene_counts_classes_the_scene_lacks_as_stray():
    sc = scene("cables", 0)
    s = score_scene(sc, labeller().label(uv_frame(sc)))
    assert set(s.iou) == {"cable"} and s.keypoints is None
    assert s.stray_px == {}
    s = score_scene(scene("towel", 0), labeller().label(uv_frame(sc)))  # the wrong image on purpose
    assert s.iou["towel"] == s.iou["towel_corner"] == 0.0 and s.stray_px["cable"] > 0
    assert s.keypoints is not None and s.keypoints.missing == 4


# --------------------------------------------------------------------------- the report


@lru_cache(maxsize=1)
def full_size_report() -> dict:
    return evaluate(load_rig(), scenes=2, seed=0, width=1280, height=720, hdr_scenes=False)


def test_report_has_the_promised_fields_and_is_json():
    r = full_size_report()
    for key in ("iou_towel", "iou_towel_corner", "iou_cable", "iou_needle", "kp_err_px"):
        assert isinstance(r[key], float), key
    assert r["threshold_hash"] == load_rig().labels.threshold_hash()
    assert set(r["tasks"]) == set(TASKS)
    for t in r["tasks"].values():
        assert len(t["scenes"]) == 2 and {"iou", "seed", "distractor_px"} <= set(t["scenes"][0])
        assert {"kp_missing", "kp_extra", "kp_matched"} <= set(t)
    assert r["tasks"]["cables"]["iou_towel"] is None and r["tasks"]["cables"]["iou_towel_corner"] is None
    assert r["tasks"]["towel"]["kp_matched"] == 8
    assert r["hdr"]["method"] == load_rig().labels.hdr
    assert r["size"] == [1280, 720] and r["scenes_per_task"] == 2
    assert json.loads(json.dumps(r)) == r


def test_shipped_rules_meet_the_targets_at_1280x720():
    r = full_size_report()
    ious = ("iou_towel", "iou_towel_corner", "iou_cable", "iou_needle")
    assert set(TARGETS) == {*ious, "kp_err_px"}
    for key in ious:
        assert r[key] >= TARGETS[key] and r["summary"][f"{key}_min"] >= TARGETS[key], key
    assert r["kp_err_px"] <= TARGETS["kp_err_px"]
    assert r["summary"]["kp_missing"] == 0 and r["summary"]["kp_extra"] == 0
    assert r["summary"]["distractor_px"] == 0 and r["summary"]["stray_px"] == 0
    assert r["ok"] and all(r["met"].values())
    for key in ious:  # fusing the UV set costs nothing here
        assert r["hdr"][key] >= TARGETS[key]


def test_evaluation_is_deterministic_and_rejects_bad_arguments():
    a = evaluate(load_rig(), scenes=1, width=320, height=180, tasks=["towel"], hdr_scenes=False)
    b = evaluate(load_rig(), scenes=1, width=320, height=180, tasks=["towel"], hdr_scenes=False)
    a.pop("elapsed_s"), b.pop("elapsed_s")
    for r in (a, b):
        for t in r["tasks"].values():
            for s in t["scenes"]:
                s.pop("label_ms")
        r.pop("label_ms_p50")
    assert a == b
    with pytest.raises(ValueError, match="scenes must be at least 1"):
        evaluate(load_rig(), scenes=0)
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(load_rig(), tasks=["socks"])


def test_hdr_scenes_section():
    r = evaluate(load_rig(), scenes=1, width=640, height=360, tasks=["mixed"])
    h = r["hdr_scenes"]
    assert len(h["single_mean"]) == len(r["exposures"]) == 5
    assert h["best_mean"] >= h["best_single_mean"] - 0.005
    assert h["mertens_mean"] >= h["best_single_mean"] - 0.005


def test_the_exposure_set_follows_the_rig():
    rig = load_rig()
    r = evaluate(rig, scenes=1, width=320, height=180, tasks=["needles"], hdr_scenes=False)
    cam = next(iter(rig.cameras.values()))
    assert r["exposures"] == pytest.approx([e / cam.uv_exposures[0] for e in cam.uv_exposures])
    frames = render_uv(scene("needles", 0), r["exposures"], np.random.default_rng(0))
    assert len(frames) == len(cam.uv_exposures)


# --------------------------------------------------------------------------- the command


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="luvd")
    add_command(p.add_subparsers())
    return p.parse_args(argv)


def test_the_command_registers_its_options():
    args = parse(["eval-labels"])
    assert args.config is None and args.json is False and args.scenes == 4 and args.seed == 0
    args = parse(["eval-labels", "--json", "--scenes", "2", "--seed", "7", "--config", "rig.toml"])
    assert args.json and args.scenes == 2 and args.seed == 7 and str(args.config) == "rig.toml"
    assert callable(args.run)


async def test_the_command_prints_json(capsys, monkeypatch):
    import luvd.labelling.evaluate as ev

    real = ev.evaluate
    monkeypatch.setattr(
        ev, "evaluate", lambda rig, scenes, seed: real(rig, scenes=scenes, seed=seed, width=320, height=180,
                                                       tasks=["towel"], hdr_scenes=False)
    )
    args = parse(["eval-labels", "--json", "--scenes", "1"])
    rc = await args.run(args)
    out = json.loads(capsys.readouterr().out)
    assert rc in (0, 1) and rc == (0 if out["ok"] else 1)
    assert {"iou_towel", "iou_towel_corner", "iou_cable", "iou_needle", "kp_err_px", "threshold_hash"} <= set(out)
    args = parse(["eval-labels", "--scenes", "1"])
    await args.run(args)
    assert "iou_towel" in capsys.readouterr().out
