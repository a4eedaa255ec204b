"""Light and lens: uneven lamps, the UV lamp's visible leak, blur, vignetting and sensor noise.

A scene is two linear images per unit of lamp output (:func:`expose`):

``white``
    what the camera sees under the white lamps: reflectance times their
    (slightly uneven) light;
``uv``
    what it sees under the UV lamps: the glow of paint and brighteners,
    plus the lamps' visible leak reflected by every surface. 365 nm LEDs
    emit a little violet and blue too, so an inert red block shows up red
    (dimly) under UV, exactly where a threshold on the UV image alone would
    take it for red paint.

Both carry the same optics, because the same lens sees both: UV lamps that
light the table unevenly (a few point sources above it), vignetting, a lens
blur (a Gaussian core plus a faint wide flare) and a frame :func:`render`
adds shot and read noise to. The blur is why a part's edge is a ramp, not
a step: a pixel half covered by paint sits at half of the glow around it.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["SHOT", "K", "Optics", "draw_optics", "expose", "render"]

#: Camera response: digital levels per unit of (lamp output x reflectance)
#: at exposure = gain = 1. A white-lit frame averages ~120 levels and a
#: white cloth (reflectance ~0.9) sits near 215, below clipping.
K = 235.0
#: Shot noise: variance in levels per level of signal at gain 1 (a full
#: well of about 8000 electrons over 255 levels). Gain multiplies it.
SHOT = 0.032

_F32 = np.float32
#: The simulated UV lamps' visible leak (violet, with some blue and red), BGR per unit of UV output.
LEAK = (0.13, 0.045, 0.08)


@dataclass(frozen=True, slots=True)
class Optics:
    """How one scene is lit and seen; drawn per scene by :func:`draw_optics`."""

    #: Gaussian lens blur, standard deviation in pixels.
    psf_sigma: float
    #: Share of the light the lens scatters into a wide flare, and its width in pixels.
    flare: float
    flare_sigma: float
    #: Corner brightness relative to the centre, from vignetting.
    vignette: float
    #: Point lamps above the table: (x, y, height) in pixels, and their relative power.
    uv_lamps: tuple[tuple[float, float, float, float], ...]
    white_lamps: tuple[tuple[float, float, float, float], ...]
    #: Mean lamp output over the frame: scenes lie nearer or further from the lamps.
    uv_power: float
    white_power: float
    #: The UV lamps' visible leak, BGR per unit of UV output (:data:`LEAK`, a little warmer or cooler).
    leak: tuple[float, float, float]


def draw_optics(rng: np.random.Generator, width: int, height: int) -> Optics:
    """A plausible rig for one scene: the lens, the lamps' places, their power and leak."""
    diag = math.hypot(width, height)

    def lamps(n: int, spread: float, height_frac: tuple[float, float]) -> tuple[tuple[float, float, float, float], ...]:
        out = []
        for i in range(n):
            angle = 2 * math.pi * (i + rng.uniform(-0.25, 0.25)) / n
            r = spread * diag * rng.uniform(0.2, 0.6)
            out.append(
                (
                    width / 2 + r * math.cos(angle),
                    height / 2 + r * math.sin(angle),
                    rng.uniform(*height_frac) * diag,
                    rng.uniform(0.7, 1.3),
                )
            )
        return tuple(out)

    # The leak is the lamps' and the camera's: the same for every scene of a rig, give or take warm-up.
    leak = np.array(LEAK) * rng.uniform(0.93, 1.07)
    return Optics(
        psf_sigma=float(rng.uniform(0.4, 0.75)),
        flare=float(rng.uniform(0.01, 0.04)),
        flare_sigma=float(rng.uniform(0.01, 0.025) * diag),
        vignette=float(rng.uniform(0.68, 0.9)),
        uv_lamps=lamps(int(rng.integers(2, 4)), 0.5, (0.35, 0.6)),
        white_lamps=lamps(4, 0.4, (0.8, 1.2)),
        uv_power=float(math.exp(rng.uniform(math.log(0.7), math.log(1.3)))),
        white_power=float(rng.uniform(0.9, 1.1)),
        leak=(float(leak[0]), float(leak[1]), float(leak[2])),
    )


def _field(lamps: tuple[tuple[float, float, float, float], ...], width: int, height: int) -> np.ndarray:
    """Irradiance of point lamps on the table (cos/r^2), normalised to a mean of 1; H x W float32.

    Smooth, so computed on a coarse grid and interpolated.
    """
    step = 8
    gw, gh = max(2, width // step + 2), max(2, height // step + 2)
    xs = (np.arange(gw, dtype=np.float64) * width / (gw - 1))[None, :]
    ys = (np.arange(gh, dtype=np.float64) * height / (gh - 1))[:, None]
    e = np.zeros((gh, gw))
    for x, y, h, power in lamps:
        e += power * h / ((xs - x) ** 2 + (ys - y) ** 2 + h * h) ** 1.5
    e /= e.mean()
    return cv2.resize(e.astype(_F32), (width, height), interpolation=cv2.INTER_LINEAR)


def _vignette(strength: float, width: int, height: int) -> np.ndarray:
    """Natural vignetting, cos^4 of the field angle, scaled so the corners get ``strength``."""
    x = (np.arange(width, dtype=_F32) - (width - 1) / 2) / (width / 2)
    y = (np.arange(height, dtype=_F32) - (height - 1) / 2) / (height / 2)
    r2 = (x[None, :] ** 2 + y[:, None] ** 2) / 2  # 1 at the corners
    # cos^4(atan(t r)) = 1 / (1 + t^2 r^2)^2, with t chosen so the corners get ``strength``
    t2 = 1.0 / math.sqrt(strength) - 1.0
    return (1.0 / (1.0 + t2 * r2) ** 2).astype(_F32)


def _blur(image: np.ndarray, optics: Optics) -> np.ndarray:
    """The lens: a Gaussian core plus a faint wide flare (computed at quarter size)."""
    core = cv2.GaussianBlur(image, (0, 0), optics.psf_sigma)
    if optics.flare <= 0:
        return core
    h, w = image.shape[:2]
    small = cv2.resize(image, (max(1, w // 4), max(1, h // 4)), interpolation=cv2.INTER_AREA)
    wide = cv2.resize(cv2.GaussianBlur(small, (0, 0), optics.flare_sigma / 4), (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.addWeighted(core, 1.0 - optics.flare, wide, optics.flare, 0.0)


def expose(reflectance: np.ndarray, glow: np.ndarray, optics: Optics) -> tuple[np.ndarray, np.ndarray]:
    """The ``white`` and ``uv`` layers of a scene from its surfaces (both H x W x 3 float32).

    ``reflectance`` and ``glow`` are what the surfaces do, before any light
    or lens: the lamps' fields and leak are applied, then vignetting and the
    blur. Returned read-write; :class:`~.model.Scene` freezes them.
    """
    h, w = reflectance.shape[:2]
    vig = _vignette(optics.vignette, w, h)
    e_white = cv2.cvtColor(_field(optics.white_lamps, w, h) * (optics.white_power * vig), cv2.COLOR_GRAY2BGR)
    e_uv = cv2.cvtColor(_field(optics.uv_lamps, w, h) * (optics.uv_power * vig), cv2.COLOR_GRAY2BGR)
    white = _blur(cv2.multiply(reflectance, e_white), optics)
    lit = cv2.add(glow, cv2.multiply(reflectance, (*optics.leak, 0.0)))
    uv = _blur(cv2.multiply(lit, e_uv), optics)
    return white, uv


# --------------------------------------------------------------------------- frames

_NOISE_BANKS: dict[int, np.ndarray] = {}
_NOISE_LOCK = threading.Lock()


def _noise_bank(n: int) -> np.ndarray:
    """Twice ``n`` standard normal values, made once per frame size.

    A frame takes a random contiguous window of it: as good as fresh noise
    for a camera model, and free compared with drawing ~700k normals a frame.
    """
    bank = _NOISE_BANKS.get(n)
    if bank is None:
        with _NOISE_LOCK:
            bank = _NOISE_BANKS.get(n)
            if bank is None:
                bank = np.random.default_rng(0x1F5EED).standard_normal(2 * n, dtype=_F32)
                bank.flags.writeable = False
                _NOISE_BANKS[n] = bank
    return bank


def render(
    scene: object,
    *,
    white: float,
    uv: float,
    ambient: float,
    exposure: float,
    gain: float,
    noise: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """One camera frame of ``scene`` (anything with ``white`` and ``uv`` layers): H x W x 3 uint8 BGR.

    ``white`` and ``uv`` are the lamps' mean output over the exposure (0-1),
    ``ambient`` the room light that leaks in (a fraction of the white lamp,
    always present), ``exposure`` and ``gain`` linear factors (1 = nominal),
    ``noise`` the read-noise standard deviation in levels at gain 1. Shot
    noise comes on top (:data:`SHOT`), so bright pixels are noisier, and
    both grow with gain. Pixels saturate at 0 and 255::

        signal = exposure*gain*K*((white + ambient)*scene.white + uv*scene.uv)
        pixel  = signal + N(0, (noise*gain)^2 + SHOT*gain*signal)
    """
    params = {"white": white, "uv": uv, "ambient": ambient, "exposure": exposure, "gain": gain, "noise": noise}
    for name, value in params.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"render: {name} must be finite and >= 0, got {value!r}")
    layer_w: np.ndarray = scene.white  # type: ignore[attr-defined]
    layer_uv: np.ndarray = scene.uv  # type: ignore[attr-defined]
    scale = exposure * gain * K
    a = scale * (white + ambient)
    b = scale * uv
    if noise <= 0:
        return cv2.addWeighted(layer_w, a, layer_uv, b, 0.0, dtype=cv2.CV_8U)
    signal = cv2.addWeighted(layer_w, a, layer_uv, b, 0.0)
    bank = _noise_bank(layer_w.size)
    off = int(rng.integers(0, bank.size - layer_w.size + 1))
    nz = bank[off : off + layer_w.size].reshape(layer_w.shape)
    # addWeighted's constant reaches every channel (a scalar operand would reach only the first)
    sigma = cv2.sqrt(cv2.addWeighted(signal, SHOT * gain, signal, 0.0, (noise * gain) ** 2))
    return cv2.addWeighted(signal, 1.0, cv2.multiply(nz, sigma), 1.0, 0.0, dtype=cv2.CV_8U)
