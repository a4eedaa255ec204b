"""Automatic exposure and threshold picking, against the simulator's ground truth.

The yardstick is the hand-tuned ``[labels]`` of deploy/rigs/sim.toml: on
simulated scenes of every task, labels from the thresholds calibration picks
must be as good as labels from the hand-tuned ones (within 0.02 IoU, mean
per class), both measured against the scenes' ground-truth masks.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from luvd.config import LabelConfig, load_rig
from luvd.errors import LuvdError
from luvd.labelling import Labeller
from luvd.labelling.calibrate import (
    Calibration,
    CalibrationError,
    NoGlowError,
    Sweep,
    add_command,
    calibrate,
    capture_sweep,
    labels_section,
    load_sweep,
    load_sweep_dir,
    parse_hints,
    render_report,
    save_sweep,
    update_rig_text,
    write_labels,
)
from luvd.labelling.hdr import fuse
from luvd.sim.harness import SimRig
from luvd.sim.scene import PAINTS, Scene, generate_scene, render

cv2.setNumThreads(1)

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "deploy" / "rigs" / "sim.toml"
EXPOSURES = (100.0, 80.0, 60.0, 40.0, 20.0)  # the sim rig's uv_exposures; the sim camera maps 100 to 1.0
TASKS = ("towel", "cables", "needles", "mixed")
SEEDS = (0, 1, 2)
W, H = 640, 360
#: OpenCV hue of each simulated paint's glow (see luvd.sim.scene.PAINT_GLOW).
GLOW_HUE = {"red": 4, "yellow": 30, "green": 79, "blue": 121}


def sweep_of(scene: Scene, *, exposures: tuple[float, ...] = EXPOSURES, gain: float = 1.0, uv: float = 1.0) -> Sweep:
    rng = np.random.default_rng(scene.seed)
    std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    frames = tuple(
        render(scene, white=0.0, uv=uv, ambient=0.02, exposure=e / 100, gain=gain, noise=2.0, rng=rng) for e in exposures
    )
    return Sweep(std, frames, exposures, source=f"{scene.task}/{scene.seed}")


def iou(mask: np.ndarray, truth: np.ndarray) -> float:
    got = mask > 0
    union = int((got | truth).sum())
    return int((got & truth).sum()) / union if union else 1.0


@pytest.fixture(scope="module")
def hand() -> LabelConfig:
    return load_rig(SIM_RIG).labels


@pytest.fixture(scope="module")
def mixed(hand: LabelConfig) -> Calibration:
    return calibrate(sweep_of(generate_scene("mixed", 0, W, H)), hand)


@pytest.fixture(scope="module", params=["labeller", "picked"])
def ious(request: pytest.FixtureRequest, hand: LabelConfig) -> dict[str, list[tuple[float, float]]]:
    """class -> (auto IoU, hand IoU) per scene, each scene calibrated from its own sweep.

    Both rule sets label the image the thresholds were picked on: the sweep
    fused as the sim rig's labeller fuses it (``hdr = "best"``), or the
    picked exposure alone.
    """
    out: dict[str, list[tuple[float, float]]] = {}
    hand_labeller = Labeller(hand)
    for task in TASKS:
        for seed in SEEDS:
            scene = generate_scene(task, seed, W, H)
            cal = calibrate(sweep_of(scene), hand, on=request.param)
            auto = Labeller(cal.labels).label(cal.uv).classes
            ref = hand_labeller.label(cal.uv).classes
            for cls, truth in scene.masks.items():
                out.setdefault(cls, []).append((iou(auto[cls].mask, truth), iou(ref[cls].mask, truth)))
    return out


# -- accuracy ------------------------------------------------------------------


@pytest.mark.parametrize("cls", sorted(PAINTS))
def test_auto_thresholds_label_as_well_as_the_hand_tuned_ones(cls: str, ious: dict[str, list[tuple[float, float]]]) -> None:
    pairs = np.array(ious[cls])
    auto, ref = pairs[:, 0].mean(), pairs[:, 1].mean()
    assert len(pairs) >= 2 * len(SEEDS)  # its own task and mixed
    assert auto >= ref - 0.02, f"{cls}: auto IoU {auto:.4f} vs hand-tuned {ref:.4f}"
    assert auto >= 0.95, f"{cls}: auto IoU {auto:.4f}"


def test_one_calibration_fits_every_scene(mixed: Calibration, hand: LabelConfig) -> None:
    """The rig runs one label config for every scene: the one picked on a mixed scene."""
    auto, ref = Labeller(mixed.labels), Labeller(hand)
    got: dict[str, list[float]] = {}
    for task in TASKS:
        scene = generate_scene(task, 7, W, H)
        sweep = sweep_of(scene)
        uv = fuse(sweep.uv, [float(e) for e in EXPOSURES], hand.hdr)
        a, r = auto.label(uv).classes, ref.label(uv).classes
        for cls, truth in scene.masks.items():
            got.setdefault(cls, []).append(iou(a[cls].mask, truth) - iou(r[cls].mask, truth))
    for cls, diffs in got.items():
        assert np.mean(diffs) >= -0.02, f"{cls}: {diffs}"


def test_each_paint_is_matched_to_its_class_and_hue(mixed: Calibration, hand: LabelConfig) -> None:
    assert set(mixed.picks) == set(hand.classes)
    for cls, pick in mixed.picks.items():
        assert pick.matched_by == "config"
        assert abs(pick.peak.hue - GLOW_HUE[PAINTS[cls]]) <= 2
    needle = mixed.picks["needle"]
    assert needle.h[0] > needle.h[1], "red must wrap through 180"
    # Kind, expected count and cleanup come from the existing config.
    for cls, old in hand.classes.items():
        new = mixed.labels.classes[cls]
        assert (new.kind, new.expected_count, new.cleanup, new.roi) == (old.kind, old.expected_count, old.cleanup, old.roi)
    assert mixed.labels.hdr == hand.hdr
    assert not mixed.warnings


def test_lookalike_blocks_and_white_cloth_are_not_labelled(hand: LabelConfig) -> None:
    """Blocks coloured like a glow do not fluoresce; white cloth glows blue but dim."""
    for seed in SEEDS:
        scene = generate_scene("mixed", seed, W, H)
        cal = calibrate(sweep_of(scene), hand)
        labels = Labeller(cal.labels).label(cal.uv).classes
        anything = np.zeros((H, W), bool)
        for label in labels.values():
            anything |= label.mask > 0
        for region in ("red_block", "yellow_block", "green_block", "blue_block", "white_cloth", "dark_object"):
            pixels = scene.regions[region]
            if pixels.any():
                assert (anything & pixels).sum() <= 0.002 * pixels.sum(), f"seed {seed}: {region} labelled"


# -- exposure ------------------------------------------------------------------


def test_exposure_pick_prefers_the_brightest_unclipped_frame(mixed: Calibration) -> None:
    best = mixed.exposure
    assert best.exposure in (100.0, 80.0)
    assert best.saturated <= 0.05
    for s in mixed.scores:
        if s.exposure is not None and s.exposure < best.exposure:
            assert s.gap < best.gap and s.score < best.score


def test_thresholds_are_picked_on_what_the_labeller_sees(hand: LabelConfig) -> None:
    sweep = sweep_of(generate_scene("mixed", 0, W, H))
    fused = calibrate(sweep, hand)
    assert np.array_equal(fused.uv, fuse(sweep.uv, list(EXPOSURES), "best"))
    assert "best fusion" in fused.uv_described
    picked = calibrate(sweep, hand, on="picked")
    assert picked.uv is sweep.uv[picked.exposure.index]
    short_first = sweep_of(generate_scene("mixed", 0, W, H), exposures=(40.0, 100.0, 80.0))
    first = calibrate(short_first, hand.model_copy(update={"hdr": "first"}))
    assert first.uv is short_first.uv[0]
    assert first.exposure.exposure != 40.0  # so the labeller's first exposure is not the best one
    assert any('hdr = "first"' in w and "put it first" in w for w in first.warnings)


def test_an_overexposed_frame_is_not_picked(hand: LabelConfig) -> None:
    scene = generate_scene("towel", 0, W, H)
    # At gain 2 the 100 and 80 frames clip the blue paint badly.
    cal = calibrate(sweep_of(scene, gain=2.0, exposures=(100.0, 80.0, 40.0)), hand)
    clipped = {s.exposure: s.saturated for s in cal.scores}
    assert clipped[100.0] > 0.2
    assert cal.exposure.exposure == 40.0
    assert iou(Labeller(cal.labels).label(cal.uv).classes["towel_corner"].mask, scene.masks["towel_corner"]) > 0.95


def test_a_short_sweep_still_calibrates_where_hand_thresholds_fail(hand: LabelConfig) -> None:
    scene = generate_scene("towel", 1, W, H)
    cal = calibrate(sweep_of(scene, exposures=(40.0, 20.0)), hand)
    truth = scene.masks["towel_corner"]
    assert iou(Labeller(cal.labels).label(cal.uv).classes["towel_corner"].mask, truth) > 0.95
    assert iou(Labeller(hand).label(cal.uv).classes["towel_corner"].mask, truth) < 0.5  # V >= 150 is too high here
    assert any("longest exposure" in w for w in cal.warnings)


# -- classes -------------------------------------------------------------------


def test_without_classes_peaks_are_named_by_colour() -> None:
    cal = calibrate(sweep_of(generate_scene("mixed", 1, W, H)), LabelConfig())
    assert set(cal.picks) == {"red", "yellow", "green", "blue"}
    assert all(p.matched_by == "new" for p in cal.picks.values())
    assert all(c.kind == "mask" for c in cal.labels.classes.values())


def test_hints_name_classes_and_win_over_nearest_hue(hand: LabelConfig) -> None:
    sweep = sweep_of(generate_scene("mixed", 2, W, H))
    cal = calibrate(sweep, LabelConfig(), parse_hints(["pin=red", "wire=79"]))
    hues = {n: p.peak.hue for n, p in cal.picks.items()}
    assert set(hues) == {"pin", "wire"} and abs(hues["pin"] - GLOW_HUE["red"]) <= 2 and hues["wire"] == 79
    assert any(re.search(r"glow at hue 12[0-3] \(blue, \d+ px\) matches no class", w) for w in cal.warnings)
    # A hint overrides the config's own hue for a class it names: cable on the blue paint.
    cal = calibrate(sweep, hand, {"cable": 118.0})
    assert abs(cal.picks["cable"].peak.hue - GLOW_HUE["blue"]) <= 2 and cal.picks["cable"].matched_by == "hint"


def test_a_class_with_no_paint_in_view_keeps_its_thresholds(hand: LabelConfig) -> None:
    cal = calibrate(sweep_of(generate_scene("cables", 0, W, H)), hand)
    assert set(cal.picks) == {"cable"}
    for cls in ("towel", "towel_corner", "needle"):
        assert cal.labels.classes[cls] == hand.classes[cls]
        assert any(cls in w and "kept its thresholds" in w for w in cal.warnings)


@pytest.mark.parametrize(
    ("item", "words"),
    [("needle", "NAME=COLOUR"), ("needle=mauve", "OpenCV hue"), ("bad name=red", "not a valid class name"), ("x=200", "0-180")],
)
def test_bad_hints_say_what_is_wrong(item: str, words: str) -> None:
    with pytest.raises(CalibrationError, match=words):
        parse_hints([item])


# -- TOML ----------------------------------------------------------------------


def comment_lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if line.strip().startswith("#")]


def test_written_config_loads_and_keeps_everything_else(tmp_path: Path, mixed: Calibration) -> None:
    path = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, path)
    before = path.read_text()
    write_labels(path, mixed)
    after = path.read_text()
    rig = load_rig(path)
    assert rig.labels == mixed.labels
    assert set(comment_lines(before)) <= set(comment_lines(after)), "a comment was lost"
    old, new = tomllib.loads(before), tomllib.loads(after)
    assert {k: v for k, v in old.items() if k != "labels"} == {k: v for k, v in new.items() if k != "labels"}
    # Only the ranges lines of the calibrated classes changed.
    changed = [line for line in after.splitlines() if line not in before.splitlines()]
    assert len(changed) == len(mixed.picks) and all(line.startswith("ranges = ") for line in changed)
    # Calibrating again rewrites the same lines, not new ones.
    write_labels(path, mixed)
    assert path.read_text() == after


def test_a_rig_without_labels_gets_whole_classes(tmp_path: Path, mixed: Calibration) -> None:
    text = SIM_RIG.read_text()
    bare = text[: text.index("[labels]")]
    path = tmp_path / "rig.toml"
    path.write_text(bare)
    write_labels(path, mixed)
    assert load_rig(path).labels.classes == mixed.labels.classes
    assert path.read_text().startswith(bare.rstrip("\n"))


def test_symlinked_rig_file_is_edited_where_it_lives(tmp_path: Path, mixed: Calibration) -> None:
    real = tmp_path / "real.toml"
    shutil.copy(SIM_RIG, real)
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    write_labels(link, mixed)
    assert link.is_symlink() and load_rig(real).labels == mixed.labels


def test_labels_section_is_the_section_alone(mixed: Calibration) -> None:
    text = labels_section(SIM_RIG.read_text(), mixed)
    data = tomllib.loads(text)
    assert set(data) == {"labels"}
    assert LabelConfig.model_validate(data["labels"]) == mixed.labels


def test_a_config_from_another_file_is_refused(mixed: Calibration) -> None:
    text = SIM_RIG.read_text().replace("expected_count = 4", "expected_count = 5")
    with pytest.raises(CalibrationError, match="towel_corner"):
        update_rig_text(text, mixed)


# -- files and the command -----------------------------------------------------


def run_cli(*argv: str) -> int:
    """The command as luvd's CLI runs it (``asyncio.run(args.run(args))``)."""
    import asyncio

    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["calibrate", *argv])
    return int(asyncio.run(args.run(args)) or 0)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("sweep")
    save_sweep(sweep_of(generate_scene("mixed", 0, W, H), exposures=(100.0, 80.0, 60.0)), directory)
    return directory


def test_saved_sweep_round_trips(saved: Path, mixed: Calibration) -> None:
    sweep = load_sweep_dir(saved)
    assert sweep.exposures == (100.0, 80.0, 60.0)
    cal = calibrate(sweep, load_rig(SIM_RIG).labels)
    assert cal.labels == mixed.labels


def test_command_from_files_prints_toml_and_saves_a_report(
    saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "report.png"
    rig = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, rig)
    uv = [str(saved / f"uv_{e}.png") for e in (100, 80, 60)]
    argv = ["--config", str(rig), "--std", str(saved / "std.png"), "--report", str(report)]
    assert run_cli(*argv, *(x for u in uv for x in ("--uv", u))) == 0
    out = capsys.readouterr().out
    labels = LabelConfig.model_validate(tomllib.loads(out)["labels"])
    assert set(labels.classes) == {"towel", "towel_corner", "cable", "needle"}
    assert "<- picked" in out
    image = cv2.imread(str(report))
    assert image is not None and image.shape == (2 * H, 2 * W, 3)
    assert rig.read_text() == SIM_RIG.read_text()  # without --write, nothing is written


def test_command_writes_the_config_in_place(saved: Path, tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    shutil.copy(SIM_RIG, path)
    assert run_cli("--config", str(path), "--dir", str(saved), "--write", "--class", "needle=red") == 0
    assert load_rig(path).labels.classes["needle"].ranges[0].h[0] > 150


def test_report_shows_every_panel(mixed: Calibration) -> None:
    image = render_report(mixed)
    assert image.shape == (2 * H, 2 * W, 3)
    hist = image[H:, :W]
    for hue in GLOW_HUE.values():  # a bar in each paint's colour
        colour = cv2.cvtColor(np.array([[[hue, 255, 255]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
        assert (np.abs(hist.astype(int) - colour).sum(axis=2) < 30).any()


# -- bad input -----------------------------------------------------------------


def test_no_glow_at_all_is_a_clear_error(hand: LabelConfig) -> None:
    scene = generate_scene("mixed", 0, W, H)
    with pytest.raises(NoGlowError, match="UV lamp on"):
        calibrate(sweep_of(scene, uv=0.0), hand)  # the UV lamp never came on


def test_frames_of_different_sizes_are_refused() -> None:
    std = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(CalibrationError, match="320x180 but the std frame is 640x360"):
        Sweep(std, (np.zeros((180, 320, 3), np.uint8),), (100.0,))
    with pytest.raises(CalibrationError, match="8-bit BGR"):
        Sweep(std, (np.zeros((H, W), np.uint8),), (100.0,))


def test_unreadable_files_are_clear_errors(tmp_path: Path, saved: Path) -> None:
    junk = tmp_path / "uv_100.png"
    junk.write_bytes(b"not a png at all")
    with pytest.raises(CalibrationError, match="not an image"):
        load_sweep(saved / "std.png", [junk])
    with pytest.raises(CalibrationError, match="no such file"):
        load_sweep(tmp_path / "missing.png", [junk])
    with pytest.raises(CalibrationError, match="one per file"):
        load_sweep(saved / "std.png", [saved / "uv_100.png"], [100.0, 80.0])
    nameless = tmp_path / "frame.png"
    shutil.copy(saved / "uv_80.png", nameless)
    with pytest.raises(CalibrationError, match="no exposure in the name"):
        load_sweep(saved / "std.png", [saved / "uv_100.png", nameless])
    with pytest.raises(CalibrationError, match="no such directory"):
        load_sweep_dir(tmp_path / "nowhere")


def test_a_dark_std_frame_is_a_clear_error(saved: Path) -> None:
    sweep = load_sweep_dir(saved)
    with pytest.raises(CalibrationError, match="std frame is too dark"):
        calibrate(Sweep(np.zeros_like(sweep.std), sweep.uv, sweep.exposures))


def test_write_needs_a_config_file(saved: Path) -> None:
    with pytest.raises(CalibrationError, match="--write needs --config"):
        run_cli("--dir", str(saved), "--write")


def test_errors_reach_the_user_as_one_line_not_a_traceback(tmp_path: Path) -> None:
    junk = tmp_path / "std.png"
    junk.write_bytes(b"\x89PNG garbage")
    proc = subprocess.run(
        [sys.executable, "-m", "luvd", "calibrate", "--std", str(junk), "--uv", str(junk)],
        check=False, capture_output=True, text=True, timeout=60, cwd=REPO,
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
        sweep = await capture_sweep(rig.cfg, timeout=10.0)
        assert sweep.exposures == tuple(rig.cfg.cameras["cam0"].uv_exposures)
        cal = calibrate(sweep, rig.cfg.labels)
        assert set(cal.picks) == set(rig.cfg.labels.classes)
        # Through the command, pooling two pairs, written into the rig file.
        path = tmp_path / "rig.toml"
        shutil.copy(rig.config_path, path)
        code = await asyncio_run_cli("--config", str(path), "--write", "--pairs", "2", "--save", str(tmp_path / "sweep"))
        assert code == 0
    written = load_rig(path)
    assert set(written.labels.classes) == set(rig.cfg.labels.classes)
    for cls, pick in cal.picks.items():
        assert abs(pick.peak.hue - GLOW_HUE[PAINTS[cls]]) <= 2
        assert written.labels.classes[cls].ranges[0].h == pick.h
    assert load_sweep_dir(tmp_path / "sweep").std.shape == (2 * H, W, 3)  # two pairs, stacked


async def asyncio_run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["calibrate", *argv])
    return int(await args.run(args) or 0)
