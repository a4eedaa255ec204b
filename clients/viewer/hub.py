"""The viewer's Zenoh side: the rig as a browser sees it, kept up to date.

One :class:`ViewerHub` per ``luvd view``. It subscribes to everything a lab
member wants to watch (live frames, predictions, pairs, labels, the
daemon's status, the workers' statuses and liveliness tokens) and turns
each message into a display update (:mod:`luvd_clients.viewer.updates`) for
every browser attached.

**It never slows the rig.** Every subscription is a ring: the newest live
frame or pair replaces a waiting one, and nothing the hub does (or a slow
browser does) pushes back on a publisher. Live frames and predictions are
only turned into pictures while a browser watches, and no faster than
``max_fps`` per camera; previews are shrunk JPEGs made in worker threads.

**The rig may come and go.** The hub starts before the daemon answers
(state ``connecting``), watches the daemon's liveliness token (``online``
/ ``offline``) and the age of its last status (``stale``), and its Zenoh
client session redials a restarted daemon by itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from luvd import __version__, protocol
from luvd.bus import Inbox, Message, client_config, reaching
from luvd.config import RigConfig, ZenohConfig
from luvd.errors import LuvdError
from luvd.runtime.tasks import cancel_all, until_stopped

from . import previews
from .updates import STRIP, Blob, Outbox, pack

log = logging.getLogger(__name__)

KIND = "viewer"
#: Worker kinds whose status the page shows; one that has never been seen shows as "none".
WATCHED_KINDS: tuple[str, ...] = (protocol.LABELLER_KIND, protocol.STORE_KIND, protocol.INFER_KIND)
#: Labels and scores held for one pair that has not arrived (a relabelled pair has a few).
EARLY_PER_PAIR = 4
#: Workers listed at most; past it, those gone longest are forgotten (names may change every run).
MAX_WORKERS = 64
_STATUS_DECODERS: dict[str, Callable[[bytes], Any]] = {
    protocol.LABELLER_KIND: protocol.LabellerStatus.decode,
    protocol.STORE_KIND: protocol.StoreStatus.decode,
    protocol.INFER_KIND: protocol.InferStatus.decode,
}


class ViewerError(LuvdError):
    """The viewer cannot run as asked (bad settings, a port in use)."""


@dataclass(frozen=True, slots=True)
class ViewerSettings:
    """How one viewer runs."""

    #: Its worker name, for its liveliness token.
    name: str = "viewer"
    #: Width in pixels of live and pair previews (never enlarged).
    preview_width: int = 640
    #: Width of the thumbnails in the strip of recent pairs.
    thumb_width: int = 192
    #: Live previews (and predictions) per camera per second, at most.
    max_fps: float = 10.0
    jpeg_quality: int = 80
    #: Recent pairs in the strip.
    strip: int = 12
    #: Seconds without a daemon status before the page calls the rig stale
    #: (default: three status periods, at least 3 s).
    stale_s: float | None = None

    def __post_init__(self) -> None:
        try:
            protocol.validate_name("worker", self.name)
        except LuvdError as exc:
            raise ViewerError(f"viewer name: {exc}") from None
        for key, low in (("preview_width", 16), ("thumb_width", 16), ("strip", 1)):
            if getattr(self, key) < low:
                raise ViewerError(f"{key} must be at least {low}, got {getattr(self, key)}")
        if not 0 < self.max_fps <= 60:
            raise ViewerError(f"max_fps must be above 0 and at most 60, got {self.max_fps}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ViewerError(f"jpeg_quality must be from 1 to 100, got {self.jpeg_quality}")
        if self.stale_s is not None and not self.stale_s > 0:
            raise ViewerError(f"stale_s must be positive, got {self.stale_s}")


@dataclass(slots=True)
class Counters:
    """What the hub did since it started (for logs and tests)."""

    live_previews: int = 0
    preds: int = 0
    pairs: int = 0
    labels: int = 0
    statuses: int = 0
    malformed: int = 0
    #: Messages that decoded but could not be shown (a bug: logged with its traceback).
    failed: int = 0
    #: Live frames and predictions passed over: no browser watching, or sooner than max_fps allows.
    skipped: int = 0


@dataclass(slots=True)
class _Recent:
    """A pair in the strip: its std previews (to lay its labels over) and its strip entry."""

    header: dict[str, Any]
    std: dict[str, np.ndarray]
    thumb: bytes


def _jsonable(value: Any) -> Any:
    """A status map as strict JSON: non-finite floats (never expected, never fatal) become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


class ViewerHub:
    """One rig, watched for any number of browsers; :meth:`run` serves until ``stop`` is set."""

    def __init__(
        self, cfg: RigConfig, settings: ViewerSettings | None = None, zenoh_cfg: ZenohConfig | None = None
    ) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.settings = settings or ViewerSettings()
        self.zenoh_cfg = zenoh_cfg or client_config(cfg.zenoh)
        self.counters = Counters()
        self.palette = previews.Palette(cfg.labels.classes)
        #: The newest update of every slot: what a browser gets on connecting.
        self.snapshot = Outbox(self.settings.strip)
        self.browsers: set[Outbox] = set()
        self.stale_s = self.settings.stale_s or max(3.0, 3 * cfg.publish.status_period_s)
        self._recent: OrderedDict[tuple[str, int], _Recent] = OrderedDict()
        # Labels and scores that overtook their pair (it is still being decoded), held for it.
        self._early: OrderedDict[tuple[str, int], list[protocol.LabelMessage | protocol.PredQuality]] = OrderedDict()
        self._last_preview: dict[str, float] = {}
        self._workers: dict[tuple[str, str], dict[str, Any]] = {}
        self._daemon_alive = False
        self._last_status: float | None = None
        self._rig_state = ""
        self._send(
            "hello",
            "hello",
            {
                "rig": self.rig,
                "version": __version__,
                "strip": self.settings.strip,
                "cameras": [{"name": n, "width": c.width, "height": c.height} for n, c in cfg.cameras.items()],
            },
        )
        self._set_rig("connecting", f"dialling {', '.join(self.zenoh_cfg.connect) or 'the rig'}")
        self._send_workers()

    # -- browsers ------------------------------------------------------------

    def attach(self) -> Outbox:
        """A new browser's outbox, holding the rig as it is now."""
        outbox = Outbox(self.settings.strip, self.snapshot.items())
        self.browsers.add(outbox)
        return outbox

    def detach(self, outbox: Outbox) -> None:
        self.browsers.discard(outbox)

    def _send(self, slot: str, kind: str, header: dict[str, Any], blobs: list[Blob] | tuple[Blob, ...] = ()) -> None:
        data = pack(kind, header, blobs)
        self.snapshot.offer(slot, data)
        for outbox in self.browsers:
            outbox.offer(slot, data)

    # -- lifecycle -----------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        """Watch the rig until ``stop`` is set; waits for the daemon (or router) to answer first."""
        dial = asyncio.create_task(self._serve(stop), name="viewer-bus")
        stopper = asyncio.create_task(stop.wait())
        try:
            await asyncio.wait({dial, stopper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopper.cancel()
            if not dial.done():
                dial.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await dial  # re-raises a crash of the watching tasks

    async def _serve(self, stop: asyncio.Event) -> None:
        async with contextlib.AsyncExitStack() as stack:
            bus = await stack.enter_async_context(reaching(self.zenoh_cfg))
            self._set_rig("offline", "connected to the bus; no daemon token yet")
            tasks: list[asyncio.Task[None]] = []
            for cam in self.cfg.cameras:
                live = bus.subscribe(protocol.live_key(self.rig, cam), capacity=1, policy="ring")
                pred = bus.subscribe(protocol.pred_key(self.rig, cam), capacity=1, policy="ring")
                tasks += [
                    asyncio.create_task(self._take(live, self._on_live, rate=cam), name=f"live-{cam}"),
                    asyncio.create_task(self._take(pred, self._on_pred, rate=f"pred/{cam}"), name=f"pred-{cam}"),
                ]
            # Pairs are megabytes: a short ring, never "block" (the daemon must not wait for a viewer).
            pairs = bus.subscribe(protocol.pairs_selector(self.rig), capacity=2, policy="ring")
            labels = bus.subscribe(protocol.labels_selector(self.rig), capacity=16, policy="ring")
            quality = bus.subscribe(protocol.pred_quality_selector(self.rig), capacity=16, policy="ring")
            status = bus.subscribe(protocol.status_key(self.rig), capacity=1, policy="ring")
            workers = bus.subscribe(f"luv/{self.rig}/worker/*/*/status", capacity=16, policy="ring")
            tokens = bus.liveliness_subscriber(protocol.daemon_token_key(self.rig))
            worker_tokens = bus.liveliness_subscriber(f"luv/{self.rig}/@worker/**")
            tasks += [
                asyncio.create_task(self._take(pairs, self._on_pair), name="pairs"),
                asyncio.create_task(self._take(labels, self._on_label), name="labels"),
                asyncio.create_task(self._take(quality, self._on_quality), name="quality"),
                asyncio.create_task(self._take(status, self._on_status), name="status"),
                asyncio.create_task(self._take(workers, self._on_worker_status), name="worker-status"),
                asyncio.create_task(self._take(tokens, self._on_daemon_token), name="daemon-token"),
                asyncio.create_task(self._take(worker_tokens, self._on_worker_token), name="worker-tokens"),
                asyncio.create_task(self._watch_staleness(), name="staleness"),
            ]
            bus.liveliness_token(protocol.worker_token_key(self.rig, KIND, self.settings.name))
            stack.push_async_callback(cancel_all, tasks)
            await until_stopped(stop, tasks, error=ViewerError, what="viewer")

    async def _take(self, inbox: Inbox[Message], handle: Callable[[Message], Any], *, rate: str | None = None) -> None:
        """Feed each message to ``handle`` (a coroutine or a plain function); a bad message costs only itself.

        With ``rate``, messages are passed over while no browser watches or
        sooner than about ``1 / max_fps`` after the last one shown: 10 %
        early still passes, or a stream at exactly ``max_fps`` would lose
        every other frame to jitter.
        """
        period = 0.9 / self.settings.max_fps
        async for message in inbox:
            if rate is not None:
                now = time.monotonic()
                if not self.browsers or now - self._last_preview.get(rate, -math.inf) < period:
                    self.counters.skipped += 1
                    continue
            try:
                result = handle(message)
                if asyncio.iscoroutine(result):
                    await result
                if rate is not None:
                    self._last_preview[rate] = now  # only a shown message uses up the slot
            except protocol.ProtocolError as exc:
                self.counters.malformed += 1
                log.warning("ignoring a malformed message on %s: %s", message.key_expr, exc)
            except Exception:  # a message that decodes but cannot be shown: a bug, and it costs only itself
                self.counters.failed += 1
                log.exception("cannot show the message on %s", message.key_expr)

    # -- rig state -----------------------------------------------------------

    def _set_rig(self, state: str, why: str) -> None:
        if state == self._rig_state:
            return
        self._rig_state = state
        log.info("rig %r: %s (%s)", self.rig, state, why)
        self._send("rig", "rig", {"state": state, "why": why, "t": time.time()})

    def _on_daemon_token(self, message: Message) -> None:
        self._daemon_alive = message.kind == zenoh.SampleKind.PUT
        if self._daemon_alive:
            self._last_status = time.monotonic()  # its first status is on its way
            self._set_rig("online", "the daemon's liveliness token is up")
        else:
            self._set_rig("offline", "the daemon's liveliness token went away: stopped, crashed or unreachable")

    async def _watch_staleness(self) -> None:
        while True:
            await asyncio.sleep(0.5)  # how often the age of the last status is judged
            if self._daemon_alive and self._last_status is not None:
                age = time.monotonic() - self._last_status
                if age > self.stale_s:
                    self._set_rig("stale", f"no status from the daemon for {age:.0f} s")

    def _on_status(self, message: Message) -> None:
        status = protocol.Status.decode(message.payload.to_bytes())
        if status.rig != self.rig:
            raise protocol.ProtocolError(f"a status of rig {status.rig!r} on {message.key_expr}")
        self.counters.statuses += 1
        self._last_status = time.monotonic()
        if self._daemon_alive:
            self._set_rig("online", "statuses arrive again")
        self._send("status", "status", {"status": _jsonable(status.to_map())})

    # -- workers -------------------------------------------------------------

    def _worker(self, kind: str, name: str) -> dict[str, Any]:
        return self._workers.setdefault(
            (kind, name), {"kind": kind, "name": name, "alive": False, "since": time.time(), "status": None}
        )

    def _on_worker_token(self, message: Message) -> None:
        _, kind, name = protocol.parse_worker_token_key(message.key_expr)
        worker = self._worker(kind, name)
        worker["alive"] = message.kind == zenoh.SampleKind.PUT
        worker["since"] = time.time()
        self._send_workers()

    def _on_worker_status(self, message: Message) -> None:
        parts = message.key_expr.split("/")  # luv/<rig>/worker/<kind>/<name>/status
        kind = parts[3] if len(parts) == 6 else ""
        decode = _STATUS_DECODERS.get(kind)
        if decode is None:
            return  # a kind this page has no panel for
        status = decode(message.payload.to_bytes())
        if status.rig != self.rig or status.worker != parts[4]:
            raise protocol.ProtocolError(f"the status of {status.rig}/{status.worker} on {message.key_expr}")
        self._worker(kind, status.worker)["status"] = _jsonable(status.to_map())
        self._send_workers()

    def _send_workers(self) -> None:
        gone = sorted((w["since"], key) for key, w in self._workers.items() if not w["alive"])
        for _, key in gone[: max(0, len(self._workers) - MAX_WORKERS)]:
            del self._workers[key]
        workers = sorted(self._workers.values(), key=lambda w: (w["kind"], w["name"]))
        self._send("workers", "workers", {"kinds": list(WATCHED_KINDS), "workers": workers})

    # -- live frames and predictions -----------------------------------------

    async def _on_live(self, message: Message) -> None:
        header, blobs = await asyncio.to_thread(self._live_preview, message)
        self.counters.live_previews += 1
        self._send(f"live/{header['camera']}", "live", header, blobs)

    def _live_preview(self, message: Message) -> tuple[dict[str, Any], list[Blob]]:
        frame = protocol.LiveFrame.decode(message.payload.to_bytes())
        if message.key_expr != protocol.live_key(frame.rig, frame.camera) or frame.rig != self.rig:
            raise protocol.ProtocolError(f"a frame of {frame.rig}/{frame.camera} on {message.key_expr}")
        small = previews.fit(frame.image, self.settings.preview_width)
        header = {
            "camera": frame.camera,
            "seq": frame.seq,
            "t": frame.t,
            "exposure": frame.exposure,
            "gain": frame.gain,
            "width": int(frame.image.shape[1]),
            "height": int(frame.image.shape[0]),
        }
        return header, [("frame", "image/jpeg", previews.jpeg(small, self.settings.jpeg_quality))]

    async def _on_pred(self, message: Message) -> None:
        header, blobs = await asyncio.to_thread(self._pred_overlay, message)
        self.counters.preds += 1
        self._send(f"pred/{header['camera']}", "pred", header, blobs)

    def _pred_overlay(self, message: Message) -> tuple[dict[str, Any], list[Blob]]:
        pred = protocol.PredMessage.decode(message.payload.to_bytes())
        if pred.rig != self.rig or message.key_expr != protocol.pred_key(pred.rig, pred.camera):
            raise protocol.ProtocolError(f"a prediction of {pred.rig}/{pred.camera} on {message.key_expr}")
        size = previews.fitted(pred.shape, self.settings.preview_width)
        scale = size[1] / pred.shape[1]
        masks = {name: c.mask() for name, c in pred.classes.items()}
        points = {name: [(x * scale, y * scale) for x, y in c.keypoints] for name, c in pred.classes.items()}
        header = {
            "camera": pred.camera,
            "seq": pred.seq,
            "t": pred.t,
            "latency_ms": 1e3 * (pred.t_pred - pred.t),
            "infer_ms": pred.infer_ms,
            "worker": pred.worker,
            "model": pred.model,
            "task": pred.task,
            "classes": {
                name: {
                    "area": c.area,
                    "score": c.score,
                    "keypoints": len(c.keypoints),
                    "colour": self.palette.css(name),
                }
                for name, c in pred.classes.items()
            },
        }
        return header, [("overlay", "image/png", previews.overlay_png(self.palette, masks, size, points))]

    # -- pairs and labels ----------------------------------------------------

    async def _on_pair(self, message: Message) -> None:
        recent, per_camera = await asyncio.to_thread(self._pair_previews, message)
        self.counters.pairs += 1
        ref = (recent.header["robot"], recent.header["seq"])
        self._recent[ref] = recent
        while len(self._recent) > self.settings.strip:
            self._recent.popitem(last=False)
        for cam, (header, blobs) in per_camera.items():
            self._send(f"pair/{cam}", "pair", header, blobs)
        self._send_strip(recent)
        for early in self._early.pop(ref, []):
            if isinstance(early, protocol.LabelMessage):
                await self._show_label(early)
            else:
                self._show_quality(early)

    def _hold(self, ref: tuple[str, int], message: protocol.LabelMessage | protocol.PredQuality) -> None:
        """Keep a label or score whose pair is not in the strip yet; the oldest go first."""
        held = self._early.setdefault(ref, [])
        held.append(message)
        del held[:-EARLY_PER_PAIR]
        while len(self._early) > self.settings.strip:
            self._early.popitem(last=False)

    def _pair_previews(self, message: Message) -> tuple[_Recent, dict[str, tuple[dict[str, Any], list[Blob]]]]:
        _, robot, seq = protocol.parse_pair_key(message.key_expr)
        pair = protocol.PairMessage.decode(message.payload.to_bytes())
        if (pair.rig, pair.robot, pair.seq) != (self.rig, robot, seq):
            raise protocol.ProtocolError(f"pair {pair.rig}/{pair.robot}/{pair.seq} on the key {message.key_expr}")
        q = self.settings.jpeg_quality
        stds, per_camera = {}, {}
        common = {"robot": pair.robot, "seq": pair.seq, "pair_id": pair.pair_id, "t": pair.t_published}
        for cam, shot in pair.cameras.items():
            std = shot.std if isinstance(shot.std, np.ndarray) else shot.std.decode()
            uv_image = shot.uv_fused if shot.uv_fused is not None else shot.uv[0]
            uv = uv_image if isinstance(uv_image, np.ndarray) else uv_image.decode()
            stds[cam] = previews.fit(std, self.settings.preview_width)
            header = {
                **common,
                "camera": cam,
                "t_std": shot.t_std,
                "uv_exposures": shot.uv_exposures,
                "motion": shot.verify.get("motion"),
            }
            per_camera[cam] = (
                header,
                [
                    ("std", "image/jpeg", previews.jpeg(stds[cam], q)),
                    ("uv", "image/jpeg", previews.jpeg(previews.fit(uv, self.settings.preview_width), q)),
                ],
            )
        first = next(iter(stds))
        thumb = previews.jpeg(previews.fit(stds[first], self.settings.thumb_width), q)
        strip = {**common, "cameras": list(stds), "camera": first, "labelled": False, "classes": {}, "miou": None}
        return _Recent(strip, stds, thumb), per_camera

    def _send_strip(self, recent: _Recent) -> None:
        self._send(
            f"{STRIP}{recent.header['pair_id']}", "strip", recent.header, [("thumb", "image/jpeg", recent.thumb)]
        )

    async def _on_label(self, message: Message) -> None:
        label = protocol.LabelMessage.decode(message.payload.to_bytes())
        if label.rig != self.rig:
            raise protocol.ProtocolError(f"a label of rig {label.rig!r} on {message.key_expr}")
        await self._show_label(label)

    async def _show_label(self, label: protocol.LabelMessage) -> None:
        recent = self._recent.get((label.robot, label.seq))
        if recent is None:
            self._hold((label.robot, label.seq), label)
            return
        if recent.header["pair_id"] != label.pair_id:
            return  # the label of another daemon run's pair with this seq
        out, thumb = await asyncio.to_thread(self._label_overlays, label, recent)
        self.counters.labels += 1
        for cam, (header, blobs) in out.items():
            self._send(f"label/{cam}", "label", header, blobs)
        if thumb is not None:
            recent.thumb = thumb
            recent.header = {**recent.header, "labelled": True, "classes": out[recent.header["camera"]][0]["classes"]}
        self._send_strip(recent)

    def _label_overlays(
        self, label: protocol.LabelMessage, recent: _Recent
    ) -> tuple[dict[str, tuple[dict[str, Any], list[Blob]]], bytes | None]:
        """Each camera's std preview with the label's masks over it, and the strip's new thumbnail.

        Runs in a worker thread, so it only reads ``recent``: the event loop
        applies the result, and nothing else changes it meanwhile.
        """
        q = self.settings.jpeg_quality
        out, thumb = {}, None
        for cam, labels in label.cameras.items():
            std = recent.std.get(cam)
            if std is None:
                continue
            masks = {name: c.mask() for name, c in labels.classes.items()}
            classes = {
                name: {
                    "area": c.area,
                    "kind": c.kind,
                    "keypoints": len(c.keypoints),
                    "count_ok": c.count_ok,
                    "colour": self.palette.css(name),
                }
                for name, c in labels.classes.items()
            }
            header = {
                "robot": label.robot,
                "seq": label.seq,
                "pair_id": label.pair_id,
                "camera": cam,
                "worker": label.worker,
                "label_ms": label.label_ms,
                "classes": classes,
            }
            blended = previews.blend(self.palette, std, masks)
            out[cam] = (header, [("label", "image/jpeg", previews.jpeg(blended, q))])
            if cam == recent.header["camera"]:
                thumb = previews.jpeg(previews.fit(blended, self.settings.thumb_width), q)
        return out, thumb

    def _on_quality(self, message: Message) -> None:
        quality = protocol.PredQuality.decode(message.payload.to_bytes())
        if quality.rig != self.rig:
            raise protocol.ProtocolError(f"a score of rig {quality.rig!r} on {message.key_expr}")
        self._show_quality(quality)

    def _show_quality(self, quality: protocol.PredQuality) -> None:
        recent = self._recent.get((quality.robot, quality.seq))
        if recent is None:
            self._hold((quality.robot, quality.seq), quality)
            return
        if recent.header["pair_id"] != quality.pair_id:
            return
        recent.header = {**recent.header, "miou": quality.miou, "model": quality.model}
        self._send_strip(recent)
