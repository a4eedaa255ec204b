"""The shared physical world of the simulated rig.

Simulated plugs and simulated cameras usually live in different processes
(the daemon must be killable while a plug keeps its countdown running), so
the light a lamp emits travels through small files in ``world_dir``: a plug
writes the times its relay flips, a camera integrates the resulting LED
output over each exposure. That is the simulator's stand-in for photons: a
camera sees the light even while the plug's network stack is frozen.

Times are ``time.monotonic()`` seconds. On Linux that is CLOCK_MONOTONIC,
shared by every process on the host.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

from luvd.config import LightConfig, RigConfig

#: Transitions kept per lamp; enough to cover several frames of history.
HISTORY = 64


def default_world_dir() -> Path:
    """A per-user directory, used when the rig file leaves ``sim.world_dir`` empty."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / f"luvd-sim-{os.getuid()}"


def lamp_file(world_dir: Path, host: str, port: int, outlet: int | str | None = None) -> Path:
    """Where the plug at ``host:port`` publishes its lamp's output; on a strip, one outlet's (by index or alias)."""
    name = "-".join(str(part) for part in (host, port, outlet) if part is not None)
    return world_dir / f"lamp-{re.sub(r'[^A-Za-z0-9._-]', '_', name)}.json"


def light_lamp(world_dir: Path, light: LightConfig) -> Path:
    """The lamp file of the lamps a light of the rig file switches."""
    return lamp_file(world_dir, light.host, light.port, light.outlet)


@dataclass(frozen=True)
class Transition:
    """The relay reached ``on`` at time ``t`` (relay latency already included)."""

    t: float
    on: bool


@dataclass(frozen=True)
class LampState:
    """A lamp's switching history and how its LEDs ramp."""

    transitions: tuple[Transition, ...]
    ramp_s: float

    def mean_output(self, start: float, end: float) -> float:
        """Mean light output in [0, 1] over an exposure window.

        The LEDs follow a first-order response and reach 95 % of a new level
        ``ramp_s`` after the relay flips. The integral is exact, so a frame
        that straddles a flip gets a partial exposure, as a real one does.
        """
        if end <= start:
            return self.output_at(start)
        total = 0.0
        for t0, level, target, t1 in self._segments():
            a, b = max(start, t0), min(end, t1)
            if b > a:
                total += _integral(level, target, a - t0, b - t0, self._tau)
        return total / (end - start)

    def output_at(self, t: float) -> float:
        for t0, level, target, t1 in self._segments():
            if t0 <= t < t1:
                return _approach(level, target, t - t0, self._tau)
        return 0.0  # before the first known flip the lamp is dark

    @property
    def _tau(self) -> float:
        return self.ramp_s / math.log(20.0) if self.ramp_s > 0 else 0.0

    def _segments(self) -> list[tuple[float, float, float, float]]:
        """(start, output at start, target, end) for each stretch between flips."""
        out: list[tuple[float, float, float, float]] = []
        level = 0.0
        trs = self.transitions
        for i, tr in enumerate(trs):
            if out:
                t0, l0, target, _ = out[-1]
                level = _approach(l0, target, tr.t - t0, self._tau)
            end = trs[i + 1].t if i + 1 < len(trs) else math.inf
            out.append((tr.t, level, 1.0 if tr.on else 0.0, end))
        return out


def _approach(level: float, target: float, dt: float, tau: float) -> float:
    if tau <= 0:
        return target
    return target + (level - target) * math.exp(-dt / tau)


def _integral(l0: float, target: float, a: float, b: float, tau: float) -> float:
    """Integral of the first-order response from ``a`` to ``b`` after a flip."""
    if tau <= 0:
        return target * (b - a)
    return target * (b - a) + (l0 - target) * tau * (math.exp(-a / tau) - math.exp(-b / tau))


class LampWriter:
    """The plug side: record relay flips, keeping a bounded history on disk."""

    def __init__(self, path: Path, ramp_s: float) -> None:
        self.path = path
        self.ramp_s = ramp_s
        self._transitions: list[Transition] = []
        path.parent.mkdir(parents=True, exist_ok=True)

    def record(self, t: float, on: bool) -> float:
        """The relay reaches ``on`` at ``t``, which may lie in the near future.

        A relay cannot flip before the flip it was told to make earlier, so
        ``t`` is clamped to the last one: the last command always wins.
        Returns the time actually recorded.
        """
        if self._transitions:
            last = self._transitions[-1]
            t = max(t, last.t)
            if last.on == on:
                return last.t
        self._transitions.append(Transition(t, on))
        del self._transitions[:-HISTORY]
        self._flush()
        return t

    def _flush(self) -> None:
        body = {"ramp_s": self.ramp_s, "transitions": [[tr.t, tr.on] for tr in self._transitions]}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(body))
        os.replace(tmp, self.path)


class LampReader:
    """The camera side: read a lamp's state, re-parsing only when the file changed."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stamp: tuple[int, int] | None = None
        self._state = LampState((), 0.0)

    def state(self) -> LampState:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return LampState((), 0.0)
        stamp = (st.st_mtime_ns, st.st_ino)
        if stamp != self._stamp:
            try:
                body = json.loads(self.path.read_text())
            except (OSError, ValueError):
                return self._state  # a writer is mid-replace; keep the last good state
            self._state = LampState(
                tuple(Transition(float(t), bool(on)) for t, on in body["transitions"]),
                float(body["ramp_s"]),
            )
            self._stamp = stamp
        return self._state


@dataclass(frozen=True)
class SceneState:
    """Which scene is on the table, and since when (monotonic seconds)."""

    seed: int
    t: float
    task: str | None = None
    painted: bool | None = None


def scene_file(world_dir: Path) -> Path:
    return world_dir / "scene.json"


def camera_fault_file(world_dir: Path, camera: str) -> Path:
    """While this file exists the simulated camera ``camera`` is dead (unplugged)."""
    return world_dir / f"fault-camera-{camera}"


def move_scene(world_dir: Path, seed: int, *, t: float, task: str | None = None, painted: bool | None = None) -> None:
    """A robot moved the objects: from ``t`` on, cameras see scene ``seed``."""
    world_dir.mkdir(parents=True, exist_ok=True)
    path = scene_file(world_dir)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"seed": seed, "t": t, "task": task, "painted": painted}))
    os.replace(tmp, path)


class SceneReader:
    """The camera side of :func:`move_scene`, cached by file identity."""

    def __init__(self, world_dir: Path) -> None:
        self.path = scene_file(world_dir)
        self._stamp: tuple[int, int] | None = None
        self._state: SceneState | None = None

    def state(self) -> SceneState | None:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        stamp = (st.st_mtime_ns, st.st_ino)
        if stamp != self._stamp:
            try:
                body = json.loads(self.path.read_text())
                self._state = SceneState(int(body["seed"]), float(body["t"]), body.get("task"), body.get("painted"))
            except (OSError, ValueError, KeyError, TypeError):
                return self._state
            self._stamp = stamp
        return self._state


def rig_world_dir(rig: RigConfig) -> Path:
    """The world directory of a simulated rig: its ``[sim] world_dir``, or the default one."""
    return Path(rig.sim.world_dir) if rig.sim.world_dir else default_world_dir()
