"""Calibration as a whole: from pairs to a camera's leak model and every class's rules.

The steps (:mod:`.exposure`, :mod:`.glow`, :mod:`.peaks`, :mod:`.picks`)
know nothing of files, rigs or TOML; :func:`calibrate` runs them over the
pooled pairs and returns a :class:`Calibration`, with the evidence the
report draws and a leave-one-out estimate of the IoU the rules will get.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from luvd.config import LabelClass, LabelConfig, LeakModel
from luvd.labelling.calibrate.blur import best_cut, sigma_from_slopes
from luvd.labelling.calibrate.errors import CalibrationError, NoGlowError
from luvd.labelling.calibrate.exposure import ExposureScore, score_exposures
from luvd.labelling.calibrate.glow import GlowModel, analyse
from luvd.labelling.calibrate.hues import HUE_BINS
from luvd.labelling.calibrate.peaks import HuePeak, assign, colour_name, hue_peaks
from luvd.labelling.calibrate.picks import ClassPick, min_area_of, pick_class
from luvd.labelling.calibrate.sweep import Sweep
from luvd.labelling.hdr import fuse
from luvd.labelling.threshold import Labeller, unmixing

__all__ = ["Calibration", "ClassPick", "ExposureScore", "HuePeak", "Target", "calibrate"]

#: What the thresholds are picked on: what the labeller sees, or the picked exposure alone.
Target = Literal["labeller", "picked"]

#: A class is painted ``on`` another when the cloth around most of its parts is that class's paint.
ON_SHARE = 0.6
ON_PARTS = 0.75


@dataclass(frozen=True, slots=True, eq=False)
class Calibration:
    """Everything ``calibrate`` decided, and the evidence for the report."""

    labels: LabelConfig
    picks: dict[str, ClassPick]
    camera: str
    leak: LeakModel
    exposure: ExposureScore
    scores: tuple[ExposureScore, ...]
    peaks: tuple[HuePeak, ...]
    hue_hist: np.ndarray  # saturated paint pixels per OpenCV hue
    #: Fluorescent pixels that are not paint (brighteners, weak glow) per hue: what the rules keep out.
    dim_hist: np.ndarray
    warnings: tuple[str, ...]
    pairs: tuple[str, ...]
    std: np.ndarray
    #: The image the thresholds were picked on, of the first pair (see ``on`` of :func:`calibrate`).
    uv: np.ndarray
    uv_described: str
    #: Leave-one-out IoU per class (labels from the other pairs' rules against these rules'), or None.
    expected_iou: dict[str, float | None] | None
    brightener_px: int
    explained_px: int
    #: The lens blur read from the wide parts' edges (Gaussian sigma, pixels), or None with too few.
    blur_sigma: float | None
    ms: float

    def summary(self) -> list[str]:
        """Human-readable lines: the sweep's scores, the leak, each class's rules and its expected IoU."""
        lines = [f"calibrated on {len(self.pairs)} pair(s): {', '.join(self.pairs)}"]
        if len(self.scores) > 1:
            lines.append("exposure sweep (gap = paint p5 V - brightest non-paint V; clipped = paint at 255):")
            for s in self.scores:
                mark = "  <- picked" if s is self.exposure else ""
                score = "no paint" if s.score == -math.inf else f"score {s.score:+.3f}"
                lines.append(
                    f"  exposure {_fmt_exposure(s.exposure)}: gap {s.gap:5.0f}, clipped {100 * s.saturated:4.1f} %, "
                    f"paint {s.paint_px} px, {score}{mark}"
                )
        lines.append(f"thresholds picked on: {self.uv_described}")
        b, g, r = self.leak.ratio
        lines.append(
            f"leak model of camera {self.camera}: UV shows {b:.3f} B, {g:.3f} G, {r:.3f} R of the std image "
            f"on inert surfaces ({self.explained_px} px of paint-coloured look-alike glow explained)"
        )
        if self.blur_sigma is None:
            lines.append("lens blur: too few wide edges to read it; every class is cut at half its local peak")
        else:
            lines.append(
                f"lens blur: sigma {self.blur_sigma:.2f} px from the wide parts' edges; thin parts are cut higher"
            )
        if self.brightener_px:
            lines.append(f"optical brighteners: {self.brightener_px} px of white material glowing blue, left out")
        for name, p in self.picks.items():
            on = f", painted on {p.on}" if p.on else ""
            lines.append(
                f"class {name} ({p.kind}, {p.matched_by}{on}): peak H {p.peak.hue} ({colour_name(p.peak.hue)}), "
                f"h = [{p.h[0]}, {p.h[1]}], s >= {p.s_floor}, cut {p.cut:.2f} of the local peak, peak_v {p.peak_v} "
                f"(dimmest part {p.dimmest_part_v:.0f}, other glow {p.brightest_other_v:.0f}), {p.parts} parts"
            )
        if self.expected_iou is not None:
            for name, value in self.expected_iou.items():
                text = "n/a (its paint is in one pair only)" if value is None else f"{value:.3f}"
                lines.append(f"expected IoU of {name} (leave one pair out): {text}")
        return lines


def _fmt_exposure(e: float | None) -> str:
    return "?" if e is None else f"{e:g}"


@dataclass(frozen=True, slots=True, eq=False)
class _Fit:
    labels: LabelConfig
    picks: dict[str, ClassPick]
    model: GlowModel
    peaks: list[HuePeak]
    hist: np.ndarray
    warnings: list[str]
    sigma: float | None


@dataclass(frozen=True, slots=True, eq=False)
class _Pooled:
    """The pairs one fit pools (a source name, the std and the UV image each), and what it is asked for."""

    names: Sequence[str]
    stds: Sequence[np.ndarray]
    images: Sequence[np.ndarray]
    base: LabelConfig
    hints: dict[str, float]
    kinds: dict[str, str]
    camera: str

    def without(self, i: int) -> _Pooled:
        def rest(items: Sequence[Any]) -> list[Any]:
            return [item for j, item in enumerate(items) if j != i]

        return dataclasses.replace(self, names=rest(self.names), stds=rest(self.stds), images=rest(self.images))


def calibrate(
    sweeps: Sweep | Sequence[Sweep],
    base: LabelConfig | None = None,
    hints: Mapping[str, float] | None = None,
    *,
    kinds: Mapping[str, str] | None = None,
    on: Target = "labeller",
    camera: str = "cam0",
    leave_one_out: bool = True,
) -> Calibration:
    """Pick the UV exposure of the pairs in ``sweeps``, the camera's leak model, then each paint's rules.

    Every pair is pooled. Thresholds are picked on the image they will be
    applied to: with ``on = "labeller"`` the one the labeller makes of a
    pair under ``base.hdr``; with ``on = "picked"`` the picked exposure
    alone. ``hints`` (class name to OpenCV hue) ask for those classes;
    without hints the classes of ``base`` are asked for; without either,
    every paint becomes a class named after its colour. ``kinds`` gives
    new classes their kind (``mask`` by default). A class asked for whose
    paint no pair shows is an error: nothing is written for it.
    """
    t0 = time.perf_counter()
    pairs = [sweeps] if isinstance(sweeps, Sweep) else list(sweeps)
    if not pairs:
        raise CalibrationError("no calibration pairs")
    exposures = pairs[0].exposures
    for sw in pairs[1:]:
        if sw.exposures != exposures:
            raise CalibrationError(
                f"{sw.source}: UV exposures {list(sw.exposures)} differ from {pairs[0].source}'s {list(exposures)}; "
                "calibrate pairs taken with the same exposures together"
            )
    base = base or LabelConfig()
    best, scores = score_exposures(pairs)
    images, described = zip(*(_target_image(sw, best, base.hdr, on) for sw in pairs))
    names = [sw.source for sw in pairs]
    pooled = _Pooled(names, [sw.std for sw in pairs], list(images), base, dict(hints or {}), dict(kinds or {}), camera)
    fit = _fit(pooled)
    warnings = list(fit.warnings) + _exposure_warnings(best, scores)
    if on == "labeller" and base.hdr == "first" and best.index != 0:
        warnings.append(
            f'the labeller sees the first exposure alone (hdr = "first"), {_fmt_exposure(exposures[0])}, '
            f"but {_fmt_exposure(best.exposure)} separates paint better: put it first in uv_exposures and calibrate again"
        )
    expected = None
    if leave_one_out and len(pairs) > 1:
        expected = _leave_one_out(pooled, fit.labels, list(fit.picks))
    return Calibration(
        labels=fit.labels,
        picks=fit.picks,
        camera=camera,
        leak=fit.model.leak,
        exposure=best,
        scores=scores,
        peaks=tuple(fit.peaks),
        hue_hist=fit.hist,
        dim_hist=_dim_hist(fit.model),
        warnings=tuple(warnings),
        pairs=tuple(names),
        std=pairs[0].std,
        uv=images[0],
        uv_described=described[0],
        expected_iou=expected,
        brightener_px=fit.model.brightener_px,
        explained_px=fit.model.explained_px,
        blur_sigma=fit.sigma,
        ms=(time.perf_counter() - t0) * 1e3,
    )


def _fit(pooled: _Pooled) -> _Fit:
    names, base, hints, kinds, camera = pooled.names, pooled.base, pooled.hints, pooled.kinds, pooled.camera
    model = analyse(list(zip(names, pooled.stds, pooled.images)))
    hues = np.concatenate([p.h[p.paint] for p in model.pairs])
    values = np.concatenate([p.v[p.paint] for p in model.pairs])
    peaks, hist = hue_peaks(hues, values)
    if not peaks:
        raise NoGlowError(
            f"{_where(names)}: no paint glows with a clear colour (no hue peak); is the paint in view, lit and saturated?"
        )
    match_base = base if not hints else LabelConfig(classes={n: c for n, c in base.classes.items() if n in hints})
    asg = assign(peaks, match_base, hints)
    if asg.missing:
        lines = [
            f"class {name!r}: no {colour_name(hue)} paint (hue {hue:.0f}) glows in any of the {len(names)} "
            "calibration pair(s)"
            for name, hue in asg.missing.items()
        ]
        raise CalibrationError(
            "; ".join(lines) + ". Nothing was written: put the paint in view and lit, or leave the class out"
        )
    warnings = [
        f"glow at hue {p.hue} ({colour_name(p.hue)}, {p.pixels} px) matches no class; "
        f"name it with --class NAME={p.hue} if it is paint"
        for p in asg.unclaimed
    ]
    picks: dict[str, ClassPick] = {}
    masks: dict[str, list[np.ndarray]] = {}
    for name, (own, how) in asg.classes.items():
        kind = kinds.get(name) or (base.classes[name].kind if name in base.classes else "mask")
        pick, m, more = pick_class(name, kind, how, own, peaks, model)
        picks[name], masks[name] = pick, m
        warnings += more
    markers = {n: m for n, m in masks.items() if picks[n].kind == "keypoints"}
    for name, partner in _painted_on(markers, masks).items():
        own, how = asg.classes[name]
        unmix = unmixing(picks[name].glow, picks[partner].glow)
        pick, m, more = pick_class(name, picks[name].kind, how, own, peaks, model, unmix=unmix, on=partner)
        picks[name], masks[name] = pick, m
        warnings += more
    sigma = sigma_from_slopes(np.concatenate([p.slopes for p in picks.values()]))
    picks = {n: dataclasses.replace(p, cut=best_cut(p.widths, p.lengths, sigma)) for n, p in picks.items()}
    kept = [n for n in base.classes if n not in picks]
    if kept and not base.leak_for(camera):
        warnings.append(
            f"class(es) {', '.join(kept)} were not calibrated now; with camera {camera}'s new leak model they "
            "see the UV image less the leak: calibrate them too"
        )
    classes: dict[str, LabelClass] = dict(base.classes)
    for name, pick in picks.items():
        classes[name] = pick.label_class(base.classes.get(name), min_area_of(masks[name], pick.kind))
    labels = LabelConfig.model_validate(
        {
            "hdr": base.hdr,
            "classes": {n: c.model_dump() for n, c in classes.items()},
            "leak": {**{k: v.model_dump() for k, v in base.leak.items()}, camera: model.leak.model_dump()},
        }
    )
    return _Fit(labels, picks, model, peaks, hist, warnings, sigma)


def _where(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else f"{len(names)} pairs"


def _painted_on(markers: Mapping[str, list[np.ndarray]], masks: Mapping[str, list[np.ndarray]]) -> dict[str, str]:
    """Marker classes painted on another class's paint: what glows a few pixels around them is that paint.

    A corner dot has the table on one side and the painted towel on the
    other, so only the glowing part of the ring around each part counts.
    Only markers (keypoint classes) are painted on a part; a needle lying on
    the towel is not, and would take a partner from whichever pairs showed it.
    """
    out: dict[str, str] = {}
    inner, outer = np.ones((5, 5), np.uint8), np.ones((11, 11), np.uint8)
    pairs = len(next(iter(masks.values()), []))
    glowing = [np.logical_or.reduce([ms[i] for ms in masks.values()]) for i in range(pairs)]
    for name, ms in markers.items():
        best: tuple[float, str] | None = None
        for other, oms in masks.items():
            if other == name:
                continue
            on, total = 0, 0
            for m, om, lit in zip(ms, oms, glowing):
                n, labels, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
                areas = stats[1:, cv2.CC_STAT_AREA]
                big = max(8.0, 0.2 * float(np.median(areas[areas >= 4]))) if (areas >= 4).any() else 8.0
                for i in range(1, n):
                    if areas[i - 1] < big:
                        continue  # specks say nothing about what a part lies on
                    part = (labels == i).view(np.uint8)
                    ring = (cv2.dilate(part, outer) != 0) & (cv2.dilate(part, inner) == 0)
                    lit_ring = int(np.count_nonzero(ring & lit))
                    if lit_ring < 0.25 * np.count_nonzero(ring):
                        total += 1  # on a surface that does not glow
                        continue
                    total += 1
                    on += int(np.count_nonzero(ring & om) >= ON_SHARE * lit_ring)
            if total and on >= ON_PARTS * total and (best is None or on / total > best[0]):
                best = (on / total, other)
        if best is not None:
            out[name] = best[1]
    return {n: p for n, p in out.items() if out.get(p) != n}  # two classes cannot each lie on the other


def _leave_one_out(pooled: _Pooled, full: LabelConfig, picked: Sequence[str]) -> dict[str, float | None]:
    """Per class, the pooled IoU on each pair of the rules fitted without it against the rules fitted with all.

    No ground truth is needed: it measures how much the rules depend on
    which pairs they saw, which is what a new scene will do to them.
    """
    inter: dict[str, int] = {n: 0 for n in picked}
    union: dict[str, int] = {n: 0 for n in picked}
    seen: dict[str, bool] = {n: False for n in picked}
    camera, images, stds = pooled.camera, pooled.images, pooled.stds
    reference = Labeller(full, full.leak_for(camera))
    for i in range(len(pooled.names)):
        try:
            fit = _fit(pooled.without(i))
        except CalibrationError:
            continue  # some paint is only in pair i
        held = Labeller(fit.labels, fit.labels.leak_for(camera)).label(images[i], stds[i]).classes
        ref = reference.label(images[i], stds[i]).classes
        for name in picked:
            if name not in held or name not in fit.picks:
                continue
            a, b = held[name].mask != 0, ref[name].mask != 0
            inter[name] += int(np.count_nonzero(a & b))
            union[name] += int(np.count_nonzero(a | b))
            seen[name] = True
    return {n: (round(inter[n] / union[n], 4) if union[n] else (1.0 if seen[n] else None)) for n in picked}


def _target_image(sweep: Sweep, best: ExposureScore, hdr: str, on: Target) -> tuple[np.ndarray, str]:
    """The image thresholds are picked on, and how to say what it is."""
    if on == "picked" or len(sweep.uv) == 1:
        return sweep.uv[best.index], f"exposure {_fmt_exposure(best.exposure)}"
    if hdr == "first":
        return sweep.uv[0], f"exposure {_fmt_exposure(sweep.exposures[0])} (hdr = first)"
    exposures = [float(e) for e in sweep.exposures if e is not None]
    if len(exposures) != len(sweep.uv) or min(exposures) <= 0:
        raise CalibrationError(f"{sweep.source}: fusing the sweep (hdr = {hdr}) needs every exposure, all above 0")
    return fuse(sweep.uv, exposures, hdr), f"{hdr} fusion of {', '.join(f'{e:g}' for e in exposures)}"


def _dim_hist(model: GlowModel) -> np.ndarray:
    hist = np.zeros(HUE_BINS, np.float64)
    for p in model.pairs:
        dim = p.fluorescent & ~p.paint & (p.s >= 64)
        hist += np.bincount(p.h[dim].astype(np.int64), minlength=HUE_BINS)[:HUE_BINS]
    return hist


def _exposure_warnings(best: ExposureScore, scores: Sequence[ExposureScore]) -> list[str]:
    out = []
    if best.saturated > 0.05:
        out.append(
            f"{100 * best.saturated:.0f} % of the paint is clipped even at the best exposure; sweep shorter ones"
        )
    known = [s.exposure for s in scores if s.exposure is not None]
    if known and len(known) > 1 and best.exposure == max(known) and best.paint_v < 128:
        out.append(
            f"the longest exposure was best and the paint still uses half the range at most (V from {best.paint_v:.0f}): "
            "a longer exposure or more UV gain would separate it better"
        )
    return out
