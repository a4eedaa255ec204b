"""``luvd eval-labels``: the shipped label rules against simulated ground truth."""

from __future__ import annotations

import argparse
import json
from functools import cache, lru_cache

import cv2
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
    match_keypoints,
    render_uv,
    score_scene,
)
from luvd.labelling.threshold import LabelSet
from luvd.metrics import iou
from luvd.scenes import TASKS, Scene, generate_scene, render

W, H = 640, 360


@lru_cache(maxsize=1)
def labeller() -> Labeller:
    rig = load_rig()
    return Labeller(rig.labels, rig.labels.leak_for("cam0"))


@cache
def scene(task: str, seed: int) -> Scene:
    return generate_scene(task, seed, W, H)


def frames(sc: Scene, seed: int = 0, exposure: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The std frame and a UV frame at ``exposure``, as the rig's camera takes them."""
    rng = np.random.default_rng(seed)
    std = render(sc, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    uv = render(sc, white=0.0, uv=1.0, ambient=0.02, exposure=exposure, gain=1.0, noise=2.0, rng=rng)
    return std, uv


def labels_of(sc: Scene, seed: int = 0, exposure: float = 1.0) -> LabelSet:
    std, uv = frames(sc, seed, exposure)
    return labeller().label(uv, std)


def labelled_on(region: np.ndarray, labels: LabelSet, classes=None) -> dict[str, int]:
    return {
        name: int(np.count_nonzero(region & (c.mask != 0)))
        for name, c in labels.classes.items()
        if classes is None or name in classes
    }


def inside(region: np.ndarray, px: int = 2) -> np.ndarray:
    """A region less its rim: what the blur of a neighbouring part cannot reach."""
    return cv2.erode(region.astype(np.uint8), np.ones((2 * px + 1,) * 2, np.uint8)) > 0


# --------------------------------------------------------------------------- what is not paint


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", range(3))
def test_lookalikes_are_not_labelled(task, seed):
    """Blocks and balls in each paint's colour glow nothing, but under the lamps' leak they show their
    colour under UV too: from the UV image alone they pass for paint; less the leak, they are gone."""
    sc = scene(task, seed)
    std, uv = frames(sc, seed)
    rig = load_rig()
    bare = Labeller(rig.labels.model_copy(update={"leak": {}})).label(uv)  # the UV image alone
    checked = fooled = 0
    for region in ("lookalike_block", "lookalike_ball"):
        where = inside(sc.regions.get(region, np.zeros((H, W), bool)))
        if where.sum() < 50:
            continue
        checked += 1
        fooled += int(sum(labelled_on(where, bare).values()) > 0)
        for exposure in (1.0, 0.6):
            got = labelled_on(where, labeller().label(frames(sc, seed, exposure)[1], std))
            assert not any(got.values()), (region, exposure, got)
    assert checked >= 1
    if task == "mixed" and seed == 0:
        assert fooled  # the trap is real


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", range(3))
def test_brighteners_are_not_labelled(task, seed):
    """White cloth and paper glow blue under UV (optical brighteners): real glow, just no paint's."""
    sc = scene(task, seed)
    labels = labels_of(sc, seed)
    for region in ("white_cloth", "paper"):
        where = sc.regions.get(region)
        if where is None or where.sum() < 50:
            continue
        h = cv2.cvtColor(frames(sc, seed)[1], cv2.COLOR_BGR2HSV)[..., 0]
        assert 100 <= np.median(h[inside(where)]) <= 130, region
        assert not any(labelled_on(inside(where), labels).values()), region


def test_dim_paint_on_dark_surfaces_is_labelled_whole():
    """Paint on a black cable or a charcoal towel glows at a third of the same coat on white: the local
    cut takes each part at half its own glow, so the dim parts come out as whole as the bright ones."""
    ious = {"dim": [], "bright": []}
    for seed in range(12):
        sc = scene("cables", seed)
        got = labels_of(sc, seed).classes["cable"].mask > 0
        v = sc.uv.max(axis=2)
        n, parts = cv2.connectedComponents(sc.masks["cable"].astype(np.uint8))
        for i in range(1, n):
            part = parts == i
            if part.sum() < 100:
                continue
            near = cv2.dilate(part.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            peak = float(np.percentile(v[part], 90))
            ious["dim" if peak < 0.45 else "bright"].append(iou(got & near, part))
    assert len(ious["dim"]) >= 2 and len(ious["bright"]) >= 2
    assert min(ious["dim"]) > 0.85 and np.mean(ious["dim"]) > np.mean(ious["bright"]) - 0.05


@pytest.mark.parametrize("task", ["towel", "mixed"])
@pytest.mark.parametrize("seed", range(3))
def test_the_towel_is_labelled_whole_with_its_corner_dots(task, seed):
    """The towel class covers the cloth: the pink dots painted on it are part of it (their class is
    painted ``on`` the towel), and nothing off the cloth is taken."""
    sc = scene(task, seed)
    got = labels_of(sc, seed).classes
    towel, dots = got["towel"].mask != 0, got["towel_corner"].mask != 0
    assert iou(towel, sc.masks["towel"]) > 0.97
    assert (dots <= towel).all()
    assert not (towel & inside(~sc.regions["towel"], 2)).any()
    assert got["towel_corner"].count_ok


def test_distractor_pixels_reports_every_distractor_region():
    sc = scene("mixed", 0)
    labels = labels_of(sc)
    got = distractor_pixels(sc, labels)
    assert set(DISTRACTORS) >= set(got) >= {"white_cloth", "lookalike_block"}
    assert all(set(v) == set(labels.classes) for v in got.values())
    assert sum(n for v in got.values() for n in v.values()) <= 10  # a blurred rim at most


# --------------------------------------------------------------------------- scoring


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
    s = score_scene(sc, labels_of(sc))
    assert set(s.iou) == {"cable"} and s.keypoints is None
    assert s.stray_px == {}
    s = score_scene(scene("towel", 0), labels_of(sc))  # the wrong image on purpose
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
    for key in ious:  # every scene within a little of the target: thin needles vary with their width
        assert r[key] >= TARGETS[key] and r["summary"][f"{key}_min"] >= TARGETS[key] - 0.05, key
    assert r["kp_err_px"] <= TARGETS["kp_err_px"]
    assert r["summary"]["kp_missing"] == 0 and r["summary"]["kp_extra"] == 0
    assert r["summary"]["distractor_px"] <= 100 and r["summary"]["stray_px"] == 0  # blurred rims, at most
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
    assert h["best_mean"] >= h["best_single_mean"] - 0.03
    assert h["best_mean"] > h["single_mean"][0]


def test_the_exposure_set_follows_the_rig():
    rig = load_rig()
    r = evaluate(rig, scenes=1, width=320, height=180, tasks=["needles"], hdr_scenes=False)
    cam = next(iter(rig.cameras.values()))
    assert r["exposures"] == pytest.approx([e / cam.uv_exposures[0] for e in cam.uv_exposures])
    std, uvs = render_uv(scene("needles", 0), r["exposures"], np.random.default_rng(0))
    assert len(uvs) == len(cam.uv_exposures) and std.shape == uvs[0].shape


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
        ev,
        "evaluate",
        lambda rig, scenes, seed: real(
            rig, scenes=scenes, seed=seed, width=320, height=180, tasks=["towel"], hdr_scenes=False
        ),
    )
    args = parse(["eval-labels", "--json", "--scenes", "1"])
    rc = await args.run(args)
    out = json.loads(capsys.readouterr().out)
    assert rc in (0, 1) and rc == (0 if out["ok"] else 1)
    assert {"iou_towel", "iou_towel_corner", "iou_cable", "iou_needle", "kp_err_px", "threshold_hash"} <= set(out)
    args = parse(["eval-labels", "--scenes", "1"])
    await args.run(args)
    assert "iou_towel" in capsys.readouterr().out
