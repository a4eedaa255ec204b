"""Calibration on pooled pairs, judged on held-out scenes against the simulator's ground truth.

Calibration never sees ground truth; every check here labels scenes it
did not calibrate on and scores the labels against the truth.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from luvd_clients.calibrate import add_command, capture_sweep

from luvd.config import LabelConfig, load_rig
from luvd.errors import LuvdError
from luvd.labelling import Labeller
from luvd.labelling.calibrate import (
    Calibration,
    CalibrationError,
    NoGlowError,
    Sweep,
    calibrate,
    labels_section,
    load_pairs,
    load_sweep,
    parse_hints,
    render_report,
    save_sweeps,
    update_rig_text,
    write_labels,
)
from luvd.labelling.hdr import fuse
from luvd.scenes import DEFAULT_PAINTS, generate_scene, render
from luvd.scenes.pairs import write_sim_pairs
from luvd.sim.harness import SimRig

cv2.setNumThreads(1)

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "deploy" / "rigs" / "sim.toml"
W, H = 640, 360
HINTS = ["towel=yellow", "towel_corner=pink:keypoints", "cable=green", "needle=red"]
#: OpenCV hue of each simulated paint's glow.
GLOW_HUE = {"red": 6, "yellow": 30, "green": 78, "pink": 160}


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Three calibration pairs, and eight held-out scenes of every task, of the simulated rig."""
    cal = tmp_path_factory.mktemp("calibration")
    held = tmp_path_factory.mktemp("held-out")
    write_sim_pairs(cal, scenes=3, first_seed=100, tasks=("mixed",), width=W, height=H, workers=1)
    write_sim_pairs(
        held, scenes=8, first_seed=5000, tasks=("mixed", "towel", "cables", "needles"), width=W, height=H, workers=1
    )
    return cal, held


@pytest.fixture(scope="module")
def pooled(folders: tuple[Path, Path]) -> Calibration:
    hints, kinds = parse_hints(HINTS)
    return calibrate(load_pairs(folders[0]), None, hints, kinds=kinds)


@pytest.fixture(scope="module")
def of_rig(folders: tuple[Path, Path]) -> Calibration:
    """A calibration of the sim rig's own classes, as ``--config`` gives them."""
    return calibrate(load_pairs(folders[0]), load_rig(SIM_RIG).labels, leave_one_out=False)


def held_out_iou(labels: LabelConfig, held: Path) -> dict[str, float]:
    """Pooled IoU per class over the held-out pairs, against their ground truth."""
    from luvd.scenes.pairs import GT_IDS

    lab = Labeller(labels, labels.leak_for("cam0"))
    inter = {c: 0 for c in labels.classes}
    union = {c: 0 for c in labels.classes}
    for sweep in load_pairs(held):
        ids = cv2.imread(str(held / f"{sweep.source}_gt.png"), cv2.IMREAD_UNCHANGED)
        got = lab.label(fuse(sweep.uv, [float(e) for e in sweep.exposures], labels.hdr), sweep.std).classes
        for cls in labels.classes:
            truth = (ids == GT_IDS[cls]) | ((ids == GT_IDS["towel_corner"]) if cls == "towel" else False)
            pred = got[cls].mask > 0
            inter[cls] += int((truth & pred).sum())
            union[cls] += int((truth | pred).sum())
    return {c: inter[c] / union[c] for c in labels.classes if union[c]}


def test_pooled_rules_label_scenes_they_never_saw(pooled: Calibration, folders: tuple[Path, Path]) -> None:
    iou = held_out_iou(pooled.labels, folders[1])
    assert iou["towel"] > 0.98 and iou["towel_corner"] > 0.95 and iou["cable"] > 0.93
    assert iou["needle"] > 0.85  # 1-2 pixels wide at 640x360: edges are most of a needle


def test_pooling_beats_single_scene_calibration(pooled: Calibration, folders: tuple[Path, Path]) -> None:
    """Rules from three pooled scenes label held-out scenes better than those from one, whichever one."""
    hints, kinds = parse_hints(HINTS)
    pairs = load_pairs(folders[0])
    pooled_iou = held_out_iou(pooled.labels, folders[1])
    singles = []
    for sweep in pairs:
        try:
            single = calibrate(sweep, None, hints, kinds=kinds).labels
        except CalibrationError:
            singles.append(0.0)  # a scene that lacks a paint cannot calibrate it at all
            continue
        singles.append(float(np.mean(list(held_out_iou(single, folders[1]).values()))))
    pooled_mean = float(np.mean(list(pooled_iou.values())))
    assert pooled_mean > float(np.mean(singles))  # than one scene picked at random
    assert pooled_mean > min(singles) + 0.005  # and than the worst by a clear margin


def test_every_rule_is_measured(pooled: Calibration) -> None:
    assert set(pooled.picks) == {"towel", "towel_corner", "cable", "needle"}
    for cls, pick in pooled.picks.items():
        assert abs(pick.peak.hue - GLOW_HUE[DEFAULT_PAINTS[cls]]) <= 3, cls
        assert 0.45 <= pick.cut <= 0.7 and pick.peak_v > pick.brightest_other_v
        assert pick.peak_v < pick.dimmest_part_v
    # thin needles are cut above half their peak: the blur keeps them from their full glow
    assert pooled.picks["needle"].cut > pooled.picks["towel"].cut
    assert pooled.blur_sigma is not None and 0.3 < pooled.blur_sigma < 1.3
    assert pooled.picks["towel_corner"].on == "towel" and pooled.picks["needle"].on is None
    assert pooled.labels.classes["towel_corner"].kind == "keypoints"
    ratio = pooled.leak.ratio
    assert 0.05 < ratio[0] < 0.25 and ratio[1] < ratio[0]  # the lamps leak violet: most in blue
    assert pooled.expected_iou is not None and all(v is not None and v > 0.8 for v in pooled.expected_iou.values())


def test_one_pair_gives_no_leave_one_out_estimate(folders: tuple[Path, Path]) -> None:
    hints, kinds = parse_hints(HINTS)
    cal = calibrate(load_pairs(folders[0])[:1], None, hints, kinds=kinds)
    assert cal.expected_iou is None
    assert not any("expected IoU" in line for line in cal.summary())


def test_a_paint_in_no_pair_is_an_error_naming_the_class(folders: tuple[Path, Path]) -> None:
    hints, kinds = parse_hints([*HINTS, "marker=blue:keypoints"])
    with pytest.raises(CalibrationError, match=r"class 'marker': no blue paint .* Nothing was written"):
        calibrate(load_pairs(folders[0]), None, hints, kinds=kinds)


def test_missing_paint_exits_non_zero_from_the_command(folders: tuple[Path, Path]) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "luvd",
            "calibrate",
            "--dir",
            str(folders[0]),
            "--class",
            "cable=green",
            "--class",
            "marker=blue:keypoints",
            "--no-leave-one-out",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert proc.returncode == 1
    assert "class 'marker'" in proc.stderr and "Traceback" not in proc.stderr
    assert "[labels" not in proc.stdout  # no thresholds it could not measure


def test_without_classes_every_paint_is_named_by_colour_and_brighteners_are_not_paint(
    folders: tuple[Path, Path],
) -> None:
    cal = calibrate(load_pairs(folders[0]), None, leave_one_out=False)
    assert set(cal.picks) == {"red", "yellow", "green", "pink"}
    assert cal.brightener_px > 0 and "brighteners" in "\n".join(cal.summary())
    assert not any("blue" in w or " 11" in w for w in cal.warnings)  # white cloth's blue glow is no unclaimed paint


def test_without_config_no_simulator_class_appears(
    folders: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli("--dir", str(folders[0]), "--class", "cable=green", "--no-leave-one-out") == 0
    labels = tomllib.loads(capsys.readouterr().out)["labels"]
    assert set(labels["classes"]) == {"cable"}
    assert set(labels["leak"]) == {"cam0"}


def test_a_hint_declares_a_keypoint_class(folders: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        run_cli("--dir", str(folders[0]), "--class", "corner=pink:keypoints", "--no-leave-one-out", "--camera", "top")
        == 0
    )
    labels = LabelConfig.model_validate(tomllib.loads(capsys.readouterr().out)["labels"])
    assert labels.classes["corner"].kind == "keypoints" and labels.classes["corner"].cleanup.fill_holes
    assert set(labels.leak) == {"top"}


@pytest.mark.parametrize(
    "item,words",
    [
        ("needle", "NAME=COLOUR"),
        ("needle=", "NAME=COLOUR"),
        ("=red", "NAME=COLOUR"),
        ("bad name=red", "valid class name"),
        ("needle=chartreuse", "one of"),
        ("needle=200", "OpenCV hue"),
        ("needle=red:blob", "mask or keypoints"),
    ],
)
def test_bad_hints_say_what_is_wrong(item: str, words: str) -> None:
    with pytest.raises(CalibrationError, match=words):
        parse_hints([item])


def test_pairs_taken_with_other_exposures_are_not_pooled(folders: tuple[Path, Path]) -> None:
    pairs = load_pairs(folders[0])
    other = Sweep(pairs[1].std, pairs[1].uv[:2], (100.0, 80.0), source="other")
    with pytest.raises(CalibrationError, match="differ"):
        calibrate([pairs[0], other])


# -- the rig file ----------------------------------------------------------------


def comment_lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if line.strip().startswith("#")]


def test_written_config_loads_and_keeps_everything_else(tmp_path: Path, of_rig: Calibration) -> None:
    path = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, path)
    before = path.read_text()
    write_labels(path, of_rig)
    after = path.read_text()
    rig = load_rig(path)
    for name in of_rig.picks:
        assert rig.labels.classes[name] == of_rig.labels.classes[name]
    assert rig.labels.leak["cam0"] == of_rig.leak
    assert set(comment_lines(before)) <= set(comment_lines(after)), "a comment was lost"
    old, new = tomllib.loads(before), tomllib.loads(after)
    assert {k: v for k, v in old.items() if k != "labels"} == {k: v for k, v in new.items() if k != "labels"}
    write_labels(path, of_rig)  # calibrating again rewrites the same lines, not new ones
    assert path.read_text() == after


def test_a_rig_without_labels_gets_whole_classes(tmp_path: Path, pooled: Calibration) -> None:
    text = SIM_RIG.read_text()
    bare = text[: text.index("# Colour rules")]
    path = tmp_path / "rig.toml"
    path.write_text(bare)
    write_labels(path, pooled)
    assert load_rig(path).labels.classes == pooled.labels.classes
    assert path.read_text().startswith(bare.rstrip("\n"))


def test_symlinked_rig_file_is_edited_where_it_lives(tmp_path: Path, of_rig: Calibration) -> None:
    real = tmp_path / "real.toml"
    shutil.copy(SIM_RIG, real)
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    write_labels(link, of_rig)
    assert link.is_symlink() and load_rig(real).labels.leak["cam0"] == of_rig.leak


def test_labels_section_is_the_section_alone(of_rig: Calibration) -> None:
    for text in (SIM_RIG.read_text(), ""):
        data = tomllib.loads(labels_section(text, of_rig))
        assert set(data) == {"labels"}
        got = LabelConfig.model_validate(data["labels"])
        assert {n: got.classes[n] for n in of_rig.picks} == {n: of_rig.labels.classes[n] for n in of_rig.picks}


def test_a_config_from_another_file_is_refused(folders: tuple[Path, Path]) -> None:
    base = load_rig(SIM_RIG).labels
    cal = calibrate(load_pairs(folders[0]), base, leave_one_out=False)
    text = SIM_RIG.read_text().replace("expected_count = 4", "expected_count = 5")
    with pytest.raises(CalibrationError, match="towel_corner"):
        update_rig_text(text, cal)


# -- files and the command -----------------------------------------------------


def run_cli(*argv: str) -> int:
    """The command as luvd's CLI runs it (``asyncio.run(args.run(args))``)."""
    import asyncio

    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["calibrate", *argv])
    return int(asyncio.run(args.run(args)) or 0)


def test_file_names_with_numbers_are_not_exposures(tmp_path: Path, folders: tuple[Path, Path]) -> None:
    pairs = load_pairs(folders[0])
    for name in ("0000", "scene_12", "7"):
        shutil.copy(folders[0] / f"{pairs[0].source}_std.png", tmp_path / f"{name}_std.png")
        shutil.copy(folders[0] / f"{pairs[0].source}_uv_100.png", tmp_path / f"{name}_uv.png")
    for e in (100, 80, 60):
        shutil.copy(folders[0] / f"{pairs[1].source}_uv_{e}.png", tmp_path / f"take_3_uv_{e}.png")
    shutil.copy(folders[0] / f"{pairs[1].source}_std.png", tmp_path / "take_3_std.png")
    (tmp_path / "notes_2.txt").write_text("ignored")
    got = {s.source: s.exposures for s in load_pairs(tmp_path)}
    assert got == {"0000": (None,), "7": (None,), "scene_12": (None,), "take_3": (100.0, 80.0, 60.0)}


def test_an_incomplete_pair_folder_says_what_is_missing(tmp_path: Path, folders: tuple[Path, Path]) -> None:
    shutil.copy(next(folders[0].glob("*_std.png")), tmp_path / "a_std.png")
    shutil.copy(next(folders[0].glob("*_uv_100.png")), tmp_path / "b_uv.png")
    with pytest.raises(CalibrationError) as err:
        load_pairs(tmp_path)
    assert "'a' has a_std.png but no a_uv.png" in str(err.value) and "'b' has UV images but no b_std.png" in str(
        err.value
    )


def test_saved_pairs_round_trip(tmp_path: Path, folders: tuple[Path, Path]) -> None:
    pairs = load_pairs(folders[0])
    save_sweeps(pairs, tmp_path)
    again = load_pairs(tmp_path)
    assert [s.exposures for s in again] == [s.exposures for s in pairs]
    assert all(np.array_equal(a.std, b.std) for a, b in zip(again, pairs))


def test_command_prints_toml_and_saves_a_report(
    tmp_path: Path, folders: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "report.png"
    rig = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, rig)
    assert run_cli("--config", str(rig), "--dir", str(folders[0]), "--report", str(report), "--no-leave-one-out") == 0
    out = capsys.readouterr().out
    labels = LabelConfig.model_validate(tomllib.loads(out)["labels"])
    assert set(labels.classes) == {"towel", "towel_corner", "cable", "needle"}
    assert "<- picked" in out and "lens blur" in out
    image = cv2.imread(str(report))
    assert image is not None and image.shape == (2 * H, 2 * W, 3)
    assert rig.read_text() == SIM_RIG.read_text()  # without --write, nothing is written


def test_command_writes_the_config_in_place(tmp_path: Path, folders: tuple[Path, Path]) -> None:
    path = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, path)
    assert (
        run_cli(
            "--config", str(path), "--dir", str(folders[0]), "--write", "--class", "needle=red", "--no-leave-one-out"
        )
        == 0
    )
    needle = load_rig(path).labels.classes["needle"]
    assert needle.ranges[0].h[0] > 170 and needle.cut is not None  # red alone: not the pink dots' peak beside it


def test_pairs_from_files_need_a_live_rig_for_pairs(folders: tuple[Path, Path]) -> None:
    with pytest.raises(CalibrationError, match="--pairs asks a live rig"):
        run_cli("--dir", str(folders[0]), "--pairs", "3", "--class", "cable=green")


def test_report_shows_every_panel(pooled: Calibration) -> None:
    image = render_report(pooled)
    assert image.shape == (2 * H, 2 * W, 3)
    hist = image[H:, :W]
    for hue in GLOW_HUE.values():  # a bar in each paint's colour
        colour = cv2.cvtColor(np.array([[[hue, 255, 255]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
        assert (np.abs(hist.astype(int) - colour).sum(axis=2) < 30).any()


# -- bad input -----------------------------------------------------------------


def dark_sweep() -> Sweep:
    scene = generate_scene("mixed", 0, W, H)
    rng = np.random.default_rng(0)
    std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    uv = render(scene, white=0.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    return Sweep(std, (uv,), (100.0,))


def test_no_glow_at_all_is_a_clear_error() -> None:
    with pytest.raises(NoGlowError, match="UV lamp on"):
        calibrate(dark_sweep())  # the UV lamp never came on


def test_frames_of_different_sizes_are_refused() -> None:
    std = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(CalibrationError, match="320x180 but the std frame is 640x360"):
        Sweep(std, (np.zeros((180, 320, 3), np.uint8),), (100.0,))
    with pytest.raises(CalibrationError, match="8-bit BGR"):
        Sweep(std, (np.zeros((H, W), np.uint8),), (100.0,))


def test_unreadable_files_are_clear_errors(tmp_path: Path, folders: tuple[Path, Path]) -> None:
    std = next(folders[0].glob("*_std.png"))
    junk = tmp_path / "uv_100.png"
    junk.write_bytes(b"not a png at all")
    with pytest.raises(CalibrationError, match="not an image"):
        load_sweep(std, [junk])
    with pytest.raises(CalibrationError, match="no such file"):
        load_sweep(tmp_path / "missing.png", [junk])
    with pytest.raises(CalibrationError, match="one per file"):
        load_sweep(std, [junk], [100.0, 80.0])
    with pytest.raises(CalibrationError, match="no such directory"):
        load_pairs(tmp_path / "nowhere")


def test_a_dark_std_frame_is_a_clear_error(folders: tuple[Path, Path]) -> None:
    sweep = load_pairs(folders[0])[0]
    with pytest.raises(CalibrationError, match="std frame is too dark"):
        calibrate(Sweep(np.zeros_like(sweep.std), sweep.uv, sweep.exposures))


def test_write_needs_a_config_file(folders: tuple[Path, Path]) -> None:
    with pytest.raises(CalibrationError, match="--write needs --config"):
        run_cli("--dir", str(folders[0]), "--write")


def test_errors_reach_the_user_as_one_line_not_a_traceback(tmp_path: Path) -> None:
    junk = tmp_path / "std.png"
    junk.write_bytes(b"\x89PNG garbage")
    proc = subprocess.run(
        [sys.executable, "-m", "luvd", "calibrate", "--std", str(junk), "--uv", str(junk)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"luvd: {junk}: not an image")


def test_errors_are_luvd_errors() -> None:
    assert issubclass(NoGlowError, CalibrationError) and issubclass(CalibrationError, LuvdError)


# -- live rig ------------------------------------------------------------------


async def test_live_rig_produces_a_config(tmp_path: Path) -> None:
    """Real Zenoh on loopback, real simulated plugs, the daemon in this process."""
    async with SimRig(daemon="task") as rig:
        sweeps = await capture_sweep(rig.cfg, timeout=10.0, pairs=2)
        assert len(sweeps) == 2 and sweeps[0].exposures == tuple(rig.cfg.cameras["cam0"].uv_exposures)
        path = tmp_path / "rig.toml"
        shutil.copy(rig.config_path, path)
        hints = [x for h in HINTS for x in ("--class", h)]
        code = await asyncio_run_cli(
            "--config",
            str(path),
            "--write",
            "--pairs",
            "2",
            "--save",
            str(tmp_path / "pairs"),
            "--no-leave-one-out",
            *hints,
        )
        assert code == 0
    written = load_rig(path)
    assert set(written.labels.classes) == set(rig.cfg.labels.classes)
    assert "cam0" in written.labels.leak
    assert len(load_pairs(tmp_path / "pairs")) == 2


async def asyncio_run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["calibrate", *argv])
    return int(await args.run(args) or 0)
