"""Live SLAM: frames from the sensors (or a bag replayed in real time) -> front end -> incremental mapper.

One frame's path: the driver reads the cycle's last byte (``TimedFrame.received``), the front end
turns the frame into a :class:`~egst_graph.frames.FrontendStep`, the mapper updates (iSAM2) and
returns the pose; the time between the two is the frame's latency. Every pose is handed out as
it comes (:meth:`LiveSession.poses` is an iterator; ``on_pose`` a callback).

With the robot base's odometry coming in (``odometry``: :mod:`egst_graph.hardware.odometry_input`,
on the driver's clock), a frame waits a bounded time after the front end for the lines up to its
stamp, then the mapper takes what its buffers hold (and counts the frames without).

The frames are produced in their own thread (:class:`InThread`), so the ring keeps its firing
schedule whatever a mapping step costs; a slow mapper shows up as latency (and, beyond a bounded
backlog, as dropped frames), never as a slower ring.

The output folder is refreshed every ``refresh_s`` (trajectory.tum, map.pgm/yaml, run.json,
each written atomically) so another program can watch it, also while no frame comes (a lost
port: :class:`InThread` hands out ``None`` when idle, and the status line and run.json say so);
run.json's ``status`` is ``running`` from the start. :meth:`LiveSession.finish` runs the
mapper's final optimisation and writes the final state (plus map.png, and the ``egst/`` bag when
``egst_bag`` is on) with status ``finished`` (the input ended, or ``--duration``),
``interrupted`` (a signal) or ``failed``, and with ``record`` the echoes as a SPEC bag, so the
run can be mapped again offline (``egst map``). Memory per frame stays small: stamps and
latencies as flat arrays, the echoes (when recording) as three flat arrays.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import Field

from egst_graph.config import _Section, build, load_yaml
from egst_graph.frames import FrontEndLike, FrontendStep, RangeStream, Recording
from egst_graph.hardware.driver import DriverConfig, TimedFrame, port_links
from egst_graph.hardware.odometry_input import OdometryInputConfig
from egst_graph.io.bag import write_bag
from egst_graph.io.outputs import (
    FINISHED,
    INTERRUPTED,
    RUN_JSON,
    RUNNING,
    Outputs,
    require_outputs,
    run_metadata,
    write_after_failure,
    write_egst_bag,
    write_run_json,
    write_tum,
)
from egst_graph.signals import Stop
from egst_graph.timing import StageTimer

EVENTS_KEPT = 200  # the back end's latest events in run.json (a long run's list keeps growing)


class LiveConfig(_Section):
    refresh_s: float = Field(
        2.0,
        gt=0.0,
        le=3600.0,
        description="period of the output refresh in --out DIR (run.json always; the "
        "trajectory and map less often once writing them takes over 5 % of it)",
    )
    status_s: float = Field(1.0, gt=0.0, le=60.0, description="period of the status line")
    latency_window: int = Field(
        100, ge=1, le=100_000, description="frames in the status line's latency figures"
    )
    max_backlog: int = Field(
        10,
        ge=1,
        le=10_000,
        description="frames waiting for the mapper before the oldest "
        "is dropped (bounds latency: about 3 s at 3 Hz)",
    )
    window: int = Field(
        1800,
        ge=10,
        le=10_000_000,
        description="frames in the live pose graph (10 min at 3 Hz) "
        "unless the back-end config sets its own: older frames are frozen, so memory stays bounded",
    )
    egst_bag: bool = Field(
        False,
        description="also write the egst/ bag at the end; keeps every frame's "
        "generated scan in memory (about 12 KB a frame), so off for long runs",
    )
    odometry_input: OdometryInputConfig = Field(
        OdometryInputConfig(),
        description="wheel odometry and gyro lines from the robot base (README 'Odometry input "
        "without ROS')",
    )


def live_mapper_config(map_cfg, live_cfg: LiveConfig):
    """The back-end config of a live run: the live window unless the back-end YAML sets one."""
    return (
        map_cfg
        if map_cfg.window is not None
        else map_cfg.model_copy(update={"window": live_cfg.window})
    )


def live_configs(
    path: str | Path | None,
    ports: list[str] = (),
    protocol: str | None = None,
    schedule: str | None = None,
    odometry_input: str | None = None,
) -> tuple[DriverConfig, LiveConfig]:
    """The ``driver:`` and ``live:`` sections of a YAML file (None: defaults) with the command
    line's values on top. One port in UART mode stands for PATH01..PATHNN, as
    ``egst emulate --link PATH`` makes them."""
    data, src = (load_yaml(path), str(path)) if path else ({}, "options")
    live = dict(data.get("live", {}))
    if odometry_input is not None:
        live["odometry_input"] = {**live.get("odometry_input", {}), "url": odometry_input}
    drv = {
        **data.get("driver", {}),
        **{k: v for k, v in dict(protocol=protocol, schedule=schedule).items() if v},
    }
    if ports:
        n = build(DriverConfig, drv, f"{src}[driver]").ring.n_sensors
        drv["ports"] = tuple(port_links(list(ports), drv.get("protocol", "a21-uart"), n))
    return build(DriverConfig, drv, f"{src}[driver]"), build(LiveConfig, live, f"{src}[live]")


class GridLike(Protocol):
    def save(self, directory: str | Path) -> Any: ...  # map.pgm + map.yaml, atomically

    def save_png(
        self, path: str | Path, trajectories: dict[str, np.ndarray] | None = None
    ) -> Any: ...


class MapperLike(Protocol):
    """The incremental mapper (``backend.mapper.Mapper``) as the live loop uses it."""

    grid: GridLike  # the map as integrated so far (cheap to save: no rebuild)
    counters: Any  # a dataclass: how often each constraint was offered and taken
    events: list[str]  # what the back end had to report, in order
    sources: tuple[str, ...]  # the odometry sources it uses

    def step(self, step: FrontendStep) -> Any: ...  # .pose: (3,) the estimate of this frame

    def trajectory(self) -> np.ndarray: ...  # (F, 3) current estimate of every frame so far

    def finish(self) -> np.ndarray: ...  # end of run: final optimisation

    def scan_occupancy(self) -> GridLike: ...  # the scans' map rebuilt at the final estimate


class OdometryLike(Protocol):
    """The base's odometry coming in (``hardware.odometry_input.OdometryReceiver``)."""

    def wait_for(self, stamp: float) -> bool: ...  # bounded wait for odometry up to ``stamp``

    def silent(self) -> list[str]: ...  # the kinds of line that stopped coming

    def summary(self) -> dict[str, Any]: ...  # counters and events for run.json


@dataclass(frozen=True)
class LivePose:
    index: int
    stamp: float
    pose: np.ndarray  # (3,) the mapper's estimate right after this frame
    latency_s: float  # last byte of the cycle -> this pose


def replay_frames(
    rec: Recording, rate: float = 1.0, stop: Callable[[], bool] | None = None
) -> Iterator[TimedFrame]:
    """A recording's frames at ``rate`` times real time (0: as fast as they can be taken)."""
    frames = rec.frames()
    if not frames:
        return
    us = rec.ultrasonic
    t_bag, t_wall = frames[0].stamp, time.perf_counter()
    lo = 0
    stopped = stop or (lambda: False)
    for f in frames:
        due = t_wall + (f.stamp - t_bag) / rate if rate > 0 else 0.0
        while (wait := due - time.perf_counter()) > 0 and not stopped():
            time.sleep(min(wait, 0.1))  # in small steps: a gap in the bag must not delay Ctrl-C
        if stopped():
            return
        hi = int(np.searchsorted(us.stamps, f.stamp, side="right"))
        echoes = RangeStream(us.stamps[lo:hi], us.sensor[lo:hi], us.ranges[lo:hi])
        lo = hi
        yield TimedFrame(f, time.perf_counter(), echoes)


class InThread:
    """Produce ``frames`` in a background thread and iterate them here, until they end or ``stop``.

    The ring never waits for the mapper. Should mapping fall behind by ``maxsize`` frames, the
    oldest waiting frame is dropped (and counted in ``dropped``): latency and memory stay bounded,
    and the mapper sees a gap, which it knows how to bridge. With ``idle_s``, ``None`` comes
    after every ``idle_s`` without a frame, so the consumer can show that nothing arrives.
    """

    def __init__(
        self,
        frames: Iterable[TimedFrame],
        stop: threading.Event,
        maxsize: int = 10,
        idle_s: float | None = None,
    ) -> None:
        self.frames, self.stop, self.idle_s = frames, stop, idle_s
        self.dropped = 0
        self._q: queue.Queue = queue.Queue(maxsize)
        self._failure: list[BaseException] = []

    def _produce(self) -> None:
        try:
            for tf in self.frames:
                self._put(tf)
                if self.stop.is_set():
                    break
        except BaseException as err:  # re-raised in the consumer: a driver error must not vanish
            self._failure.append(err)
        finally:
            self._put(_DONE)

    def _put(self, item) -> None:
        while True:
            try:
                self._q.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass  # the consumer took one meanwhile: there is room now

    def __iter__(self) -> Iterator[TimedFrame | None]:
        worker = threading.Thread(target=self._produce, name="frames", daemon=True)
        worker.start()
        last = time.monotonic()
        while True:
            try:
                item = self._q.get(timeout=0.1)
            except queue.Empty:
                if self.stop.is_set():
                    break
                if self.idle_s is not None and time.monotonic() - last >= self.idle_s:
                    last = time.monotonic()
                    yield None
                continue
            if item is _DONE:
                break
            last = time.monotonic()
            yield item
        self.stop.set()
        worker.join(timeout=2.0)
        if self._failure:
            raise self._failure[0]


_DONE = object()  # end of the frames


class _Recorder:
    """The echoes of a run, kept compactly (three flat arrays) until written as a bag."""

    def __init__(self) -> None:
        self.stamps, self.sensor, self.ranges = array("d"), array("q"), array("d")

    def add(self, echoes: RangeStream) -> None:
        self.stamps.extend(echoes.stamps.tolist())
        self.sensor.extend(echoes.sensor.tolist())
        self.ranges.extend(echoes.ranges.tolist())

    def stream(self) -> RangeStream:
        """The echoes in stamp order (a bag's topic must be monotonic; a sensor whose answer beats
        its own echo time would break that). Copies (np.array), never views: a live view of an
        array's buffer would forbid it to grow."""
        t = np.array(self.stamps, float)
        order = np.argsort(t, kind="stable")
        return RangeStream(
            t[order], np.array(self.sensor, np.int64)[order], np.array(self.ranges, float)[order]
        )


class LiveSession:
    """Front end + mapper + a refreshed output folder, one frame at a time."""

    def __init__(
        self,
        frontend: FrontEndLike,
        mapper: MapperLike,
        out_dir: str | Path,
        cfg: LiveConfig = LiveConfig(),
        record: str | Path | None = None,
        errors: Callable[[], dict[str, Any]] | None = None,
        meta: dict[str, Any] | None = None,
        odometry: OdometryLike | None = None,
    ) -> None:
        self.frontend, self.mapper, self.cfg = frontend, mapper, cfg
        self.odometry = odometry
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.record = Path(record) if record is not None else None
        self._recorder = _Recorder() if record is not None else None
        self._errors = errors or dict
        self.meta = dict(meta or {})
        self.stamps = array("d")
        self.latency_ms = array(
            "d"
        )  # every frame's, for run.json and the flatness check (8 bytes a frame)
        self._recent: deque[tuple[float, float]] = deque(
            maxlen=cfg.latency_window
        )  # (wall time, latency ms)
        self.timer = StageTimer()
        self._kept: list[tuple[FrontendStep, Any]] | None = [] if cfg.egst_bag else None
        self._t_start = time.time()
        self._last_refresh = self._last_json = self._last_status = time.perf_counter()
        self._refresh_every = cfg.refresh_s
        self._refreshed_frames = 0
        self._status_open = False  # a status line shown in place, not yet ended
        self.write_status(RUNNING)

    # --- per frame ---------------------------------------------------------------------------

    def step(self, tf: TimedFrame) -> LivePose:
        with self.timer.stage("frontend"):
            step = self.frontend.step(tf.frame)
        if self.odometry is not None:  # its lines up to the frame's stamp may still be in flight
            with self.timer.stage("odometry_wait"):
                self.odometry.wait_for(tf.frame.stamp)
        with self.timer.stage("mapper"):
            out = self.mapper.step(step)
        pose = np.asarray(out.pose, float)
        if self._kept is not None:
            self._kept.append((out.step, out))
        latency = time.perf_counter() - tf.received
        self.stamps.append(tf.frame.stamp)
        self.latency_ms.append(latency * 1e3)
        self._recent.append((time.perf_counter(), latency * 1e3))
        if self._recorder is not None:
            self._recorder.add(tf.readings)
        return LivePose(tf.frame.index, tf.frame.stamp, pose, latency)

    def poses(
        self,
        frames: Iterable[TimedFrame | None],
        on_pose: Callable[[LivePose], None] | None = None,
        status: bool = False,
    ) -> Iterator[LivePose]:
        """Map ``frames`` one by one, yielding each pose; refresh the outputs (and status line) on
        the way, also on the ``None`` an idle source hands out."""
        for tf in frames:
            if tf is not None:
                p = self.step(tf)
                if on_pose is not None:
                    on_pose(p)
                yield p
            self._housekeeping(status)

    def _housekeeping(self, status: bool) -> None:
        now = time.perf_counter()
        new_frames = len(self.stamps) > self._refreshed_frames
        if new_frames and now - self._last_refresh >= self._refresh_every:
            self.refresh()
            self._last_refresh = self._last_json = time.perf_counter()
            # rewriting a long trajectory takes a while: <= 5 % of the time
            self._refresh_every = max(self.cfg.refresh_s, 20.0 * (self._last_refresh - now))
        elif now - self._last_json >= self.cfg.refresh_s:
            # run.json alone is cheap, and most worth reading while the rest waits (a lost port)
            write_run_json(self.out_dir / RUN_JSON, self.summary())
            self._last_json = time.perf_counter()
        if status and now - self._last_status >= self.cfg.status_s:
            self._print_status()
            self._last_status = now

    # --- outputs -------------------------------------------------------------------------------

    def refresh(self) -> None:
        """Write trajectory.tum, the map (when new frames came) and run.json as they stand now
        (each atomically)."""
        if len(self.stamps) > self._refreshed_frames:
            with self.timer.stage("refresh"):  # it grows with the trajectory's length
                self._write_trajectory(self._trajectory())
                self.mapper.grid.save(self.out_dir)
            self._refreshed_frames = len(self.stamps)
        write_run_json(self.out_dir / RUN_JSON, self.summary())

    def write_status(self, status: str, reason: str | None = None) -> dict[str, Any]:
        """run.json alone (at the start, or when nothing else can be written)."""
        return Outputs(self.out_dir).finish(self.summary(status, reason))

    def finish(self, status: str = FINISHED, reason: str | None = None) -> dict[str, Any]:
        """Final optimisation and outputs (and the recording, if asked for), each written even if
        another fails; returns the run summary (run.json: what failed is in ``output_errors``)."""
        out = Outputs(self.out_dir)
        if self._recorder is not None and len(self._recorder.stamps):
            out.write(str(self.record), self._write_record)
        if len(self.stamps):
            self.mapper.finish()
            traj = self._trajectory()
            out.write("trajectory.tum", lambda: self._write_trajectory(traj))
            # the scans' map, whatever grid.evidence says: the echoes' forward-model solve costs
            # about 0.4 s of CPU per second of recording (README "Mapping evidence"), too long
            # to wait for at Ctrl-C; `egst map` of the --record bag gives it
            grid = self.mapper.scan_occupancy()
            out.write(("map.pgm", "map.yaml"), lambda: grid.save(self.out_dir))
            out.write(
                "map.png", lambda: grid.save_png(self.out_dir / "map.png", {"estimate": traj})
            )
            if self._kept:
                out.write("egst/", lambda: self._write_egst_bag(traj))
        return out.finish(self.summary(status, reason))

    def _write_record(self) -> None:
        ring = self.frontend.geometry
        write_bag(
            self.record,
            Recording(ring=ring, ultrasonic=self._recorder.stream(), source="egst live"),
        )

    def _trajectory(self) -> np.ndarray:
        return np.asarray(self.mapper.trajectory(), float)

    def _write_trajectory(self, traj: np.ndarray) -> None:
        write_tum(self.out_dir / "trajectory.tum", np.array(self.stamps, float)[: len(traj)], traj)

    def _write_egst_bag(self, traj: np.ndarray) -> None:
        steps = [s for s, _ in self._kept]
        odom = (
            np.array([m.odom_pose for _, m in self._kept]),
            np.array([m.odom_cov for _, m in self._kept]),
        )
        write_egst_bag(self.out_dir, steps, *odom, traj, np.array([m.cov for _, m in self._kept]))

    def summary(self, status: str = RUNNING, reason: str | None = None) -> dict[str, Any]:
        lat = np.array(self.latency_ms, float)
        n = len(lat)
        duration = self.stamps[-1] - self.stamps[0] if n > 1 else 0.0
        out = run_metadata(
            "egst live",
            self._t_start,
            self.timer.summary(),
            status,
            reason,
            **self.meta,
            started=self._t_start,
            frames=n,
            rate_hz=(n - 1) / duration if duration > 0 else None,
            latency_ms=latency_figures(lat),
            errors=self._errors(),
            odometry_sources=list(self.mapper.sources),
            counters=vars(self.mapper.counters),
            events=self.mapper.events[-EVENTS_KEPT:],
        )
        if self.odometry is not None:
            out["odometry_input"] = self.odometry.summary()
        if self.record is not None:
            out["record"] = str(self.record)
        return out

    def status_line(self) -> str:
        """Frames, rate and latency (or that none came yet), the error counters, dead sensors and
        ports lost right now."""
        e = self._errors()
        dead = ",".join(e.get("dead_sensors", [])) or "none"
        faults = (
            f"timeouts {e.get('timeouts', 0)}  checksum {e.get('checksum_errors', 0)}  "
            f"reconnects {e.get('reconnects', 0)}  dead {dead}"
        )
        if e.get("lost_ports"):
            faults += f"  LOST {','.join(e['lost_ports'])} (reconnecting)"
        if self.odometry is not None and self.odometry.silent():
            faults += f"  NO {','.join(self.odometry.silent())}"
        if not self._recent:
            return f"waiting for frames  {faults}"
        t, ms = np.array(self._recent).T
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
        return (
            f"{len(self.stamps)} frames  {rate:4.1f} Hz  latency {np.median(ms):5.1f} ms "
            f"(p95 {np.percentile(ms, 95):5.1f})  {faults}"
        )

    def _print_status(self) -> None:
        end = "\r" if sys.stderr.isatty() else "\n"
        sys.stderr.write(self.status_line().ljust(110) + end)
        sys.stderr.flush()
        self._status_open = end == "\r"

    def end_status_line(self) -> None:
        """Move past a status line that a terminal shows in place (it ends in ``\\r``)."""
        if self._status_open:
            sys.stderr.write("\n")
            self._status_open = False


def latency_figures(ms: np.ndarray, windows: int = 4) -> dict[str, Any]:
    """Median / p95 / max in ms overall, and the median of each successive quarter (flat = no growth)."""
    if len(ms) == 0:
        return {}
    parts = np.array_split(ms, min(windows, len(ms)))
    return {
        "median": float(np.median(ms)),
        "p95": float(np.percentile(ms, 95)),
        "max": float(ms.max()),
        "median_by_quarter": [float(np.median(p)) for p in parts],
    }


def run(
    session: LiveSession,
    frames: Iterable[TimedFrame | None],
    stop: Stop,
    duration: float | None = None,
    on_pose: Callable[[LivePose], None] | None = None,
    status: bool = True,
) -> dict[str, Any]:
    """Map ``frames`` until they end, ``stop`` is set or ``duration`` s have passed, then finish
    the outputs: status ``finished``, or ``interrupted`` when a signal set ``stop`` (its
    ``reason``); an ``OutputError`` if one could not be written. Also when something fails on the
    way the outputs are written (``failed``), and then the error is raised."""
    timer = threading.Timer(duration, stop.set) if duration is not None else None
    if timer is not None:
        timer.daemon = True
        timer.start()
    try:
        for _ in session.poses(frames, on_pose=on_pose, status=status):
            if stop.is_set():
                break
    except BaseException as err:
        write_after_failure(err, session.finish, session.write_status)
        raise
    finally:
        if timer is not None:
            timer.cancel()
        if status:
            session.end_status_line()
    summary = session.finish(INTERRUPTED if stop.reason else FINISHED, stop.reason)
    return require_outputs(summary, session.out_dir)
