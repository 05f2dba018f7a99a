"""Subscriber tools: ``watch`` (live terminal view), ``record`` (MCAP or CSV), ``replay`` (re-publish a recording).

All three open a session through ``config`` (router-or-connect on the endpoint, or a client config file for a
deployment router), subscribe to ``pcw/<robot>/telemetry/**`` and count every stream's samples, rate and gaps
(missing sequence numbers), so a drop anywhere between the loop and the tool shows up.

MCAP files hold one channel per key with message encoding ``json`` and the stream's shipped JSON Schema
(schema encoding ``jsonschema``), which Foxglove opens as is; the robot's ``info`` reply is stored as MCAP
metadata ``pcw.info.<robot>``. CSV recording writes one file per stream (``run.state.csv``, ...) with the
signal table's column names (``pose[X]``, ``torque[drive_FL]``).
"""

from __future__ import annotations

import csv
import json
import math
import contextlib
import queue
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..signals import BY_NAME
from . import config as zconfig
from . import wire
from .schemas import TelemetrySchemaError, by_schema_name, schema_text, validate
from .streams import schema_for, schema_name, telemetry_key
from .streams import (
    BY_STREAM,
    DEFAULT_MODULES,
    KEY_PREFIX,
    STREAMS,
    alive_key,
    check_robot_name,
    info_key,
    parse_key,
    parse_schema_name,
)


@dataclass
class StreamStats:
    """Per (robot, stream): samples, gaps in ``seq`` (missing samples, as ranges), reordered samples, rate.

    ``end_run(total)`` (the run's sample count, from its ``run_finished`` event or its ``info``) makes the samples
    after the last one received count as missing too (the tail); a late sample still arriving fills it.
    ``new_run()`` starts counting a new run's ``seq`` from 0.
    """

    count: int = 0
    last_seq: int | None = None
    gap_missing: int = 0
    reordered: int = 0
    first_time: float | None = None
    last_time: float | None = None
    last: dict | None = None
    recent: list = field(default_factory=list)
    gap_list: list = field(default_factory=list)   # [first, last] seq of each missing range (at most MAX_GAPS)
    total: int | None = None       # the current run's sample count, once known
    from_zero: bool = False        # the run's start was seen: its samples are expected from seq 0
    earlier_tails: int = 0         # missing tails of earlier runs

    MAX_GAPS = 50

    def _gap(self, first: int, last: int) -> None:
        self.gap_missing += last - first + 1
        if len(self.gap_list) < self.MAX_GAPS:
            self.gap_list.append([first, last])

    @property
    def tail(self) -> int:
        if self.total is None:
            return 0
        return max(0, self.total - 1 - (-1 if self.last_seq is None else self.last_seq))

    @property
    def missing(self) -> int:
        return self.gap_missing + self.earlier_tails + self.tail

    @property
    def gaps(self) -> list:
        out = list(self.gap_list)
        if self.tail:
            last = -1 if self.last_seq is None else self.last_seq
            out.append([last + 1, self.total - 1])
        return out

    @property
    def run_done(self) -> bool:
        return self.total is not None

    def add(self, payload: dict, now: float, seq_key: str = "seq") -> None:
        seq = payload.get(seq_key)
        if isinstance(seq, int):
            if self.last_seq is None:
                if seq > 0 and self.from_zero:
                    self._gap(0, seq - 1)   # the run's first samples never arrived
            elif seq > self.last_seq + 1:
                self._gap(self.last_seq + 1, seq - 1)
            elif seq <= self.last_seq:
                self.reordered += 1
        if isinstance(seq, int) and (self.last_seq is None or seq > self.last_seq):
            self.last_seq = seq
        self.count += 1
        self.first_time = now if self.first_time is None else self.first_time
        self.last_time = now
        self.last = payload
        self.recent.append(now)
        if len(self.recent) > 2000:
            del self.recent[:1000]

    def new_run(self) -> None:
        self.earlier_tails += self.tail
        self.last_seq = None
        self.total = None
        self.from_zero = True

    def end_run(self, total: int) -> None:
        """The run had ``total`` samples: any after the last one received are missing (the tail)."""
        self.total = int(total)

    def complete(self) -> bool:
        """The run's every sample arrived (its count known and the last one here)."""
        return self.total is not None and self.tail == 0

    def rate(self, now: float, window_s: float = 1.0) -> float:
        recent = [x for x in self.recent[-1000:] if x > now - window_s]
        return len(recent) / window_s


def decode(sample, lazy: bool = False) -> tuple[str, str, list[dict] | tuple] | None:
    """``(robot, stream, payloads)`` of a telemetry sample, checked; None for keys that are not telemetry.

    A batch message (``application/octet-stream;pcw.telemetry.<stream>.batch.v1``) gives its samples; a JSON
    message one, validated against the schema its encoding names (which fixes the number of modules).
    ``lazy``: a batch comes back checked but unexpanded, as ``(header, columns)`` for ``wire.expand``.
    """
    parsed = parse_key(str(sample.key_expr))
    if parsed is None:
        return None
    robot, stream_name = parsed
    encoding = str(sample.encoding)
    schema = encoding.split(";", 1)[1] if ";" in encoding else ""
    data = sample.payload.to_bytes()
    if wire.by_batch_schema_name(schema) == stream_name:
        return robot, stream_name, (wire.unpack_checked(stream_name, data) if lazy else
                                    wire.decode(stream_name, data))
    named = parse_schema_name(schema)
    n = named[1] if named and named[0] == stream_name else DEFAULT_MODULES
    return robot, stream_name, [validate(stream_name, data, n)]


class SampleQueue(queue.Queue):
    """The receiver's queue: ``get`` returns one ``(receive_time, robot, stream, payload)`` at a time.

    Zenoh's callback only unpacks a batch (a few numpy views) and queues it whole; the samples' dicts are made
    here, on the consumer's thread, so the callback returns at once and the transport never waits for Python.
    """

    def __init__(self):
        super().__init__()
        self._ready: deque = deque()

    def get(self, block: bool = True, timeout: float | None = None):
        if self._ready:
            return self._ready.popleft()
        item = super().get(block, timeout)
        if len(item) == 5 and item[0] == _BATCH:
            _, now, robot, stream_name, unpacked = item
            self._ready.extend((now, robot, stream_name, p) for p in wire.expand(stream_name, *unpacked))
            return self._ready.popleft()
        return item

    def get_nowait(self):
        return self.get(False)

    def empty(self) -> bool:
        return not self._ready and super().empty()


_BATCH = object()


class Receiver:
    """A session subscribed to telemetry (and liveliness) whose samples arrive on a queue, in order.

    Samples that fail their schema are counted in ``invalid`` (with the last error) and not delivered.
    """

    def __init__(self, robot: str = "*", *, endpoint: str = zconfig.DEFAULT_ENDPOINT, role: str = "auto",
                 zenoh_config=None, allow_remote: bool = False, raw: bool = False,
                 credentials: zconfig.Credentials | None = None, tls: zconfig.TlsFiles | None = None):
        if robot != "*":
            check_robot_name(robot)
        self.robot = robot
        self.queue: SampleQueue = SampleQueue()
        self.stats: dict[tuple[str, str], StreamStats] = {}
        self.alive: dict[str, bool] = {}
        self.invalid = 0
        self.last_error: str | None = None
        self.raw = raw
        if zenoh_config is not None:
            self.session = zconfig.open_session(zenoh_config, allow_remote=allow_remote, source="zenoh config")
            self.role = "configured"
        else:
            self.session, self.role = zconfig.open_auto(endpoint, role=role, allow_remote=allow_remote,
                                                        credentials=credentials, tls=tls)
        self._sub = self.session.declare_subscriber(f"{KEY_PREFIX}/{robot}/telemetry/**", self._on_sample)
        self._alive = self.session.liveliness().declare_subscriber(alive_key(robot) if robot != "*" else
                                                                   f"{KEY_PREFIX}/*/alive", self._on_alive,
                                                                   history=True)

    def _on_sample(self, sample) -> None:
        now = time.time()
        if self.raw:
            self.queue.put((now, sample.key_expr, sample.encoding, sample.payload.to_bytes(), sample.timestamp))
            return
        try:
            item = decode(sample, lazy=True)
        except TelemetrySchemaError as exc:
            self.invalid += 1
            self.last_error = str(exc)
            return
        if item is not None:
            robot, stream_name, payloads = item
            if isinstance(payloads, tuple):   # an unpacked batch: expanded by the consumer (SampleQueue.get)
                self.queue.put((_BATCH, now, robot, stream_name, payloads))
                return
            for payload in payloads:
                self.queue.put((now, robot, stream_name, payload))

    def _on_alive(self, sample) -> None:
        import zenoh

        robot = str(sample.key_expr).split("/")[1]
        self.alive[robot] = sample.kind == zenoh.SampleKind.PUT

    def account(self, robot: str, stream_name: str, payload: dict, now: float) -> StreamStats:
        """Count one sample; a ``run_started`` event starts a new run's numbering, a ``run_finished`` event
        (which carries the run's sample count) counts the samples missing at the end."""
        st = self.stats.setdefault((robot, stream_name), StreamStats())
        if stream_name == "faults":
            code = payload.get("code")
            if code == "run_started":
                for other in STREAMS:
                    if other.name != "faults":
                        self.stats.setdefault((robot, other.name), StreamStats()).new_run()
            elif code == "run_finished" and isinstance(payload.get("detail", {}).get("samples"), int):
                self.end_run(robot, payload["detail"]["samples"])
        st.add(payload, now, "event_seq" if stream_name == "faults" else "seq")
        return st

    def run_complete(self, robot: str) -> bool:
        """Every stream of ``robot``'s run has all its samples (after its ``run_finished``)."""
        streams = [st for (r, name), st in self.stats.items() if r == robot and name != "faults"]
        return bool(streams) and all(st.complete() for st in streams)

    def end_run(self, robot: str, total: int) -> None:
        for other in STREAMS:
            if other.name != "faults":
                self.stats.setdefault((robot, other.name), StreamStats()).end_run(total)

    def follow(self, on_sample=None, *, runs: int | None = 1, timeout_s: float = 20.0,
               grace_s: float = 1.0) -> dict[str, float]:
        """Take samples off the queue, count them (``account``) and hand each to ``on_sample(robot, stream,
        payload, now)``, until ``runs`` runs have finished (their ``run_finished`` arrived) and each is complete
        or ``grace_s`` passed since its end (samples of other streams may still be on their way), or until
        ``timeout_s``. ``runs=None`` follows every run until the timeout. Returns the wall time (``time.time``)
        each robot's ``run_finished`` arrived."""
        finished: dict[str, float] = {}
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            if runs is not None and len(finished) >= runs and all(
                    self.run_complete(r) or time.time() > t + grace_s for r, t in finished.items()):
                break
            try:
                now, robot, stream_name, payload = self.queue.get(timeout=0.02)
            except queue.Empty:
                continue
            self.account(robot, stream_name, payload, now)
            if on_sample is not None:
                on_sample(robot, stream_name, payload, now)
            if stream_name == "faults" and payload.get("code") == "run_finished":
                finished[robot] = time.time()
        return finished

    def settle(self, timeout_s: float = 1.0) -> None:
        """For robots whose ``run_finished`` never arrived: ask ``info``; a finished run's sample count then
        counts the missing tail (a recorder stopped by --duration, a lost event)."""
        robots = {r for r, _ in self.stats}
        for robot in sorted(robots):
            if all(st.run_done for (r, name), st in self.stats.items() if r == robot and name != "faults"):
                continue
            info = self.info(robot, timeout_s) or {}
            samples = (info.get("telemetry") or {}).get("samples")
            if info.get("status") == "finished" and isinstance(samples, int):
                self.end_run(robot, samples)

    def info(self, robot: str, timeout_s: float = 1.0) -> dict | None:
        """The robot's ``info`` reply (robot description, run settings, schema names), or None."""
        for reply in self.session.get(info_key(robot), timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return json.loads(reply.ok.payload.to_string())
                except json.JSONDecodeError:
                    return None
        return None

    def close(self) -> None:
        try:
            self._sub.undeclare()
            self._alive.undeclare()
        finally:
            self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _fmt(values, scale=1.0, digits=3) -> str:
    if isinstance(values, list):
        return "[" + ", ".join(f"{v * scale:.{digits}f}" for v in values) + "]"
    return f"{values * scale:.{digits}f}" if isinstance(values, (int, float)) else str(values)


def watch_view(receiver: Receiver, now: float) -> str:
    """The text of the watch screen: one line per stream (rate, count, gaps) and the latest values."""
    lines = [f"pcw telemetry watch ({receiver.role}) - {time.strftime('%H:%M:%S')}"]
    robots = sorted({r for r, _ in receiver.stats} | set(receiver.alive))
    if not robots:
        lines.append("waiting for telemetry on pcw/" + receiver.robot + "/telemetry/** ...")
    for robot in robots:
        lines.append(f"robot {robot}: {'alive' if receiver.alive.get(robot) else 'not alive'}")
        lines.append(f"  {'stream':<9}{'rate Hz':>9}{'samples':>9}{'gaps':>7}{'reord':>7}{'last seq':>10}{'t s':>9}")
        for st in STREAMS:
            s = receiver.stats.get((robot, st.name))
            if s is None:
                continue
            t = s.last.get("t", 0.0) if s.last else 0.0
            lines.append(f"  {st.name:<9}{s.rate(now):9.1f}{s.count:9d}{s.missing:7d}{s.reordered:7d}"
                         f"{s.last_seq if s.last_seq is not None else '-':>10}{t:9.3f}")
        state = receiver.stats.get((robot, "state"))
        tracking = receiver.stats.get((robot, "tracking"))
        slip = receiver.stats.get((robot, "slip"))
        faults = receiver.stats.get((robot, "faults"))
        if state and state.last:
            lines.append(f"  pose [m, m, rad] {_fmt(state.last['pose'])}  desired {_fmt(state.last['pose_desired'])}")
        if tracking and tracking.last:
            lines.append(f"  tracking error [mm, mm, mrad] {_fmt(tracking.last['tracking_error'], 1000, 2)}")
        if slip and slip.last:
            lines.append(f"  slip speed [mm/s] {_fmt(slip.last['slip_speed'], 1000, 1)}  slip energy "
                         f"{slip.last['slip_energy']:.4f} J")
        if faults and faults.last:
            lines.append(f"  last event: {faults.last['severity']} {faults.last['code']}: {faults.last['message']}")
    if receiver.invalid:
        lines.append(f"invalid samples: {receiver.invalid} (last: {receiver.last_error})")
    return "\n".join(lines)


FINISH_GRACE_S = 1.0   # after a run_finished, how long --until-finished waits for samples still on their way


def _finished(receiver: Receiver, done_at: dict, runs: int) -> bool:
    """--until-finished N: N runs finished, each with its samples all here (or the grace after its end passed)."""
    now = time.time()
    return runs > 0 and sum(receiver.run_complete(robot) or now > deadline
                            for robot, deadline in done_at.items()) >= runs


def watch_line(receiver: Receiver, now: float) -> str:
    """One line of the watch view, for output that is not a terminal: per robot, liveliness and per stream
    ``name samples/missing``, and the latest sim time."""
    parts = [time.strftime("%H:%M:%S", time.localtime(now))]
    robots = sorted({r for r, _ in receiver.stats} | set(receiver.alive))
    if not robots:
        parts.append("waiting for telemetry")
    for robot in robots:
        streams = [(st.name, receiver.stats.get((robot, st.name))) for st in STREAMS]
        t = max((s.last.get("t", 0.0) for _, s in streams if s and s.last), default=0.0)
        counts = " ".join(f"{name} {s.count}/{s.missing}" for name, s in streams if s)
        parts.append(f"{robot} {'alive' if receiver.alive.get(robot) else 'not alive'} t={t:.3f} "
                     f"(samples/missing) {counts}")
    if receiver.invalid:
        parts.append(f"invalid {receiver.invalid}")
    return " | ".join(parts)


DRAIN_S = 1.0   # after Ctrl-C, how long watch and record may still take what already arrived


class Interrupt(threading.Event):
    """Set by Ctrl-C; ``over()`` once what had arrived by then is taken (the queue ran empty) or DRAIN_S passed."""

    at: float | None = None

    def fire(self) -> None:
        self.at = time.time()
        self.set()

    def over(self) -> bool:
        return self.is_set() and time.time() > (self.at or 0.0) + DRAIN_S


@contextlib.contextmanager
def stop_on_sigint():
    """An ``Interrupt`` set by Ctrl-C (SIGINT) while the block runs, instead of a KeyboardInterrupt that could
    land in the middle of a file write: the loop takes what already arrived, ends, closes its files and reports.
    The caller says it was interrupted (exit code 130). Outside the main thread (no signal handlers there) it
    stays unset and Ctrl-C behaves as usual."""
    stop = Interrupt()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = signal.signal(signal.SIGINT, lambda *_: stop.fire())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def watch(receiver: Receiver, *, duration_s: float | None = None, interval_s: float = 0.5, out=None,
          until_finished: int = 0) -> dict:
    """Print the watch view every ``interval_s`` until ``duration_s``, ``until_finished`` runs have finished
    (True: one) or Ctrl-C; returns the stats."""
    out = out or sys.stdout
    tty = hasattr(out, "isatty") and out.isatty()
    start = time.time()
    done_at: dict[str, float] = {}
    with stop_on_sigint() as interrupted:
        _watch_loop(receiver, out, tty, start, duration_s, interval_s, until_finished, done_at, interrupted)
    result = summary(receiver)
    result["interrupted"] = interrupted.is_set()
    return result


def _watch_loop(receiver, out, tty, start, duration_s, interval_s, until_finished, done_at, interrupted) -> None:
    next_draw = start
    finished = False
    try:
        while not finished and not interrupted.over() and (duration_s is None or time.time() - start < duration_s):
            try:
                now, robot, stream_name, payload = receiver.queue.get(timeout=0.05)
                receiver.account(robot, stream_name, payload, now)
                if until_finished and stream_name == "faults" and payload["code"] == "run_finished":
                    done_at.setdefault(robot, time.time() + FINISH_GRACE_S)
            except queue.Empty:
                if interrupted.is_set():   # everything that had arrived is counted
                    break
            finished = _finished(receiver, done_at, int(until_finished))
            now = time.time()
            if now >= next_draw or finished:
                # a terminal gets the screen, redrawn in place; a pipe or a log file one line per refresh
                out.write("\x1b[H\x1b[2J" + watch_view(receiver, now) + "\n" if tty else watch_line(receiver, now) + "\n")
                out.flush()
                next_draw = now + interval_s
    except KeyboardInterrupt:   # not on the main thread: Ctrl-C as an exception
        interrupted.fire()


def summary(receiver: Receiver) -> dict:
    return {"streams": {f"{r}/{s}": {"samples": st.count, "missing": st.missing, "reordered": st.reordered,
                                     "missing_seq": [list(g) for g in st.gaps]}
                        for (r, s), st in sorted(receiver.stats.items()) if st.count or st.missing},
            "invalid": receiver.invalid}


def missing_lines(result: dict) -> list[str]:
    """One line per stream with missing samples, naming them by sequence number (``seq 1750-2499``)."""
    lines = []
    for key, st in result["streams"].items():
        if st["missing"]:
            ranges = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in st["missing_seq"])
            more = " ..." if sum(b - a + 1 for a, b in st["missing_seq"]) < st["missing"] else ""
            lines.append(f"  {key}: {st['missing']} missing (seq {ranges}{more})")
    return lines


# --- recording ------------------------------------------------------------------------------------------------
def _components(name: str, length: int, info: dict | None) -> list[str]:
    sig = BY_NAME.get(name)
    joints = (info or {}).get("joint_names") or []
    wheels = (info or {}).get("wheel_names") or []
    if sig is None:
        return [str(i) for i in range(length)]
    if sig.shape == "3":
        return sig.components(np.zeros((0, 2)))
    if sig.shape == "2N":
        return joints if len(joints) == length else [str(i) for i in range(length)]
    if sig.shape in ("N", "N,2"):
        names = wheels if len(wheels) * (2 if sig.shape == "N,2" else 1) == length else None
        if sig.shape == "N":
            return names or [str(i) for i in range(length)]
        per = len(wheels) if names else length // 2
        base = names if names else [str(i) for i in range(per)]
        return [f"{c}.{axis}" for c in base for axis in ("x", "y")]
    return [str(i) for i in range(length)]


def flatten(stream_name: str, payload: dict, info: dict | None = None) -> dict:
    """One CSV row: scalars as they are, arrays as ``name[component]`` columns, objects as JSON text."""
    row = {}
    for key, value in payload.items():
        if isinstance(value, list):
            flat = [x for v in value for x in v] if value and isinstance(value[0], list) else value
            for comp, x in zip(_components(key, len(flat), info), flat):
                row[f"{key}[{comp}]"] = x
        elif isinstance(value, dict):
            row[key] = json.dumps(value, separators=(",", ":"))
        else:
            row[key] = "" if value is None else value
    return row


class McapSink:
    """MCAP file: one ``json`` channel per key with the stream's JSON Schema; info replies as metadata; and the
    Foxglove channels of the live bridge.

    Every sample is one message (batches are written as their samples), so Foxglove and PlotJuggler read the
    file as they read any JSON channel. ``log_time`` follows the sim time (the receive time of the run's first
    sample plus ``t``), so a run that arrived in bursts plays back at its own pace; ``publish_time`` is the
    receive time.

    With foxglove-sdk installed, the file also holds per robot ``/pcw/<robot>/pose``, ``/pose_odometry``
    (``foxglove.PoseInFrame``), ``/tf`` (``foxglove.FrameTransform``) and ``/scene`` (``foxglove.SceneUpdate``),
    protobuf with the SDK's own schemas: the messages ``foxglove.FoxgloveFrames`` builds for the live bridge,
    stamped and logged on the same sim time as the JSON sample they come from.
    """

    def __init__(self, path: Path, foxglove_frames: bool | None = None):
        import importlib.util

        from mcap.writer import Writer

        self._file = open(path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="pcw-omnibase telemetry")
        self._schemas: dict[tuple[str, int], int] = {}
        self._channels: dict[str, int] = {}
        self._modules: dict[str, int] = {}
        self._anchor: dict[str, int] = {}
        self._frames: dict[str, object] = {}
        self._geometry: dict[str, dict] = {}
        self.foxglove = importlib.util.find_spec("foxglove") is not None if foxglove_frames is None else foxglove_frames
        self.count = 0
        self.frame_count = 0

    def info(self, robot: str, info: dict) -> None:
        self._writer.add_metadata(f"pcw.info.{robot}", {"json": json.dumps(info)})
        wheels = info.get("wheel_names") or []
        if wheels:
            self._modules[robot] = len(wheels)
        geometry = (info.get("description") or {}).get("geometry")
        if geometry:
            self._geometry[robot] = geometry
            if robot in self._frames:
                self._frames[robot].geometry = geometry

    def write_payload(self, robot: str, stream_name: str, payload: dict, receive_time: float) -> None:
        key = telemetry_key(robot, stream_name)
        n = self._modules.get(robot, DEFAULT_MODULES)
        chan = self._channels.get(key)
        if chan is None:
            schema_id = self._schemas.get((stream_name, n))
            if schema_id is None:
                text = schema_text(stream_name) if n == DEFAULT_MODULES else json.dumps(schema_for(stream_name, n))
                schema_id = self._writer.register_schema(schema_name(stream_name, n), "jsonschema", text.encode())
                self._schemas[(stream_name, n)] = schema_id
            chan = self._writer.register_channel(key, "json", schema_id,
                                                 {"zenoh_encoding": f"application/json;{schema_name(stream_name, n)}"})
            self._channels[key] = chan
        receive_ns = int(receive_time * 1e9)
        t_ns = int(round(float(payload.get("t", 0.0)) * 1e9))
        if stream_name == "faults" and payload.get("code") == "run_started" or robot not in self._anchor:
            self._anchor[robot] = max(receive_ns - t_ns, self._anchor.get(robot, 0))
        log_ns = self._anchor[robot] + t_ns
        self._writer.add_message(chan, log_time=log_ns, data=_json_bytes(payload), publish_time=receive_ns,
                                 sequence=payload.get("event_seq" if stream_name == "faults" else "seq", 0) & 0xFFFFFFFF)
        self.count += 1
        if self.foxglove:
            self._write_frames(robot, stream_name, payload, log_ns, receive_ns)

    def _write_frames(self, robot: str, stream_name: str, payload: dict, log_ns: int, receive_ns: int) -> None:
        from .foxglove import FoxgloveFrames, topic

        frames = self._frames.get(robot)
        if frames is None:
            frames = self._frames[robot] = FoxgloveFrames(robot, self._geometry.get(robot))
        for name, message in frames.messages(stream_name, payload, log_ns):
            key = topic(robot, name)
            chan = self._channels.get(key)
            if chan is None:
                schema = type(message).get_schema()
                schema_id = self._schemas.get((schema.name, 0))
                if schema_id is None:
                    schema_id = self._writer.register_schema(schema.name, schema.encoding, bytes(schema.data))
                    self._schemas[(schema.name, 0)] = schema_id
                chan = self._channels[key] = self._writer.register_channel(key, schema.encoding, schema_id)
            self._writer.add_message(chan, log_time=log_ns, data=message.encode(), publish_time=receive_ns,
                                     sequence=payload.get("seq", 0) & 0xFFFFFFFF)
            self.frame_count += 1

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


def _json_bytes(payload: dict) -> bytes:
    return json.dumps(payload, separators=(",", ":")).encode()


class CsvSink:
    """One CSV per stream beside ``path``: ``run.csv`` -> ``run.state.csv``, ``run.joints.csv``, ..."""

    def __init__(self, path: Path):
        self.path = path
        self._files: dict[tuple[str, str], tuple] = {}
        self._infos: dict[str, dict] = {}
        self.count = 0
        self.written: list[Path] = []

    def info(self, robot: str, info: dict) -> None:
        self._infos[robot] = info

    def write_payload(self, robot: str, stream_name: str, payload: dict, receive_time: float) -> None:
        row = {"receive_time": receive_time, **flatten(stream_name, payload, self._infos.get(robot))}
        entry = self._files.get((robot, stream_name))
        if entry is None:
            multi = len({r for r, _ in self._files} | {robot}) > 1
            name = f"{self.path.stem}.{robot + '.' if multi else ''}{stream_name}{self.path.suffix or '.csv'}"
            target = self.path.with_name(name)
            handle = open(target, "w", newline="", encoding="utf-8")
            writer = csv.DictWriter(handle, fieldnames=list(row), extrasaction="ignore")
            writer.writeheader()
            entry = self._files[(robot, stream_name)] = (handle, writer)
            self.written.append(target)
        entry[1].writerow(row)
        self.count += 1

    def close(self) -> None:
        for handle, _ in self._files.values():
            handle.close()


def record(receiver: Receiver, out: Path, *, duration_s: float | None = None, until_finished: int = 0,
           progress=None) -> dict:
    """Record telemetry to ``out`` (``.mcap``, or ``.csv`` for per-stream CSV files) until ``duration_s``,
    ``until_finished`` runs have finished (True: one) or Ctrl-C; the stats.

    The receiver decodes (batches become samples). At the end, a run whose ``run_finished`` never arrived has
    its sample count asked from ``info``, so a missing tail is counted (``missing_seq`` names the samples).
    """
    out = Path(out)
    mcap = out.suffix.lower() == ".mcap"
    if out.suffix.lower() not in (".mcap", ".csv"):
        raise InputError(f"record --out: must end in .mcap or .csv, got {str(out)!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    sink = McapSink(out) if mcap else CsvSink(out)
    infos: dict[str, dict] = {}
    start = time.time()
    done_at: dict[str, float] = {}
    with contextlib.ExitStack() as stack:
        interrupted = stack.enter_context(stop_on_sigint())
        try:
            _record_loop(receiver, sink, infos, start, duration_s, until_finished, done_at, progress, interrupted)
        finally:
            sink.close()
    receiver.settle()
    result = summary(receiver)
    result["messages"] = sink.count
    result["interrupted"] = interrupted.is_set()
    if mcap:
        result["foxglove_messages"] = sink.frame_count
    result["files"] = [str(out)] if mcap else [str(p) for p in sink.written]
    return result


def _record_loop(receiver, sink, infos, start, duration_s, until_finished, done_at, progress, interrupted) -> None:
    finished = False
    try:
        while not finished and not interrupted.over() and (duration_s is None or time.time() - start < duration_s):
            try:
                item = receiver.queue.get(timeout=0.05)
            except queue.Empty:
                if interrupted.is_set():   # everything that had arrived is written
                    break
                finished = _finished(receiver, done_at, int(until_finished))
                continue
            now, robot, stream_name, payload = item
            if robot not in infos:
                infos[robot] = receiver.info(robot, 0.5) or {}
                if infos[robot]:
                    sink.info(robot, infos[robot])
            receiver.account(robot, stream_name, payload, now)
            sink.write_payload(robot, stream_name, payload, now)
            if until_finished and stream_name == "faults" and payload["code"] == "run_finished":
                done_at.setdefault(robot, time.time() + FINISH_GRACE_S)
            finished = _finished(receiver, done_at, int(until_finished))
            if progress:
                progress(sink.count)
    except KeyboardInterrupt:   # not on the main thread: Ctrl-C as an exception
        interrupted.fire()


# --- replay -----------------------------------------------------------------------------------------------------
def read_mcap(path: Path):
    """``(infos, messages)``: the recorded info replies by robot and ``(key, encoding, data, log_time_ns)``.

    A file that is not MCAP, is truncated or holds nothing is refused with one line (InputError).
    """
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise InputError(f"replay: no such file {str(path)!r}")
    if path.stat().st_size == 0:
        raise InputError(f"replay {str(path)!r}: the file is empty (not an MCAP recording)")
    infos, messages = {}, []
    try:
        with open(path, "rb") as handle:
            reader = make_reader(handle)
            for record in reader.iter_metadata():
                if record.name.startswith("pcw.info."):
                    infos[record.name[len("pcw.info."):]] = json.loads(record.metadata.get("json", "{}"))
        with open(path, "rb") as handle:
            reader = make_reader(handle)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if channel.message_encoding != "json":   # the Foxglove channels (protobuf): not telemetry
                    continue
                encoding = channel.metadata.get("zenoh_encoding") or (
                    f"application/json;{schema.name}" if schema is not None else "application/json")
                messages.append((channel.topic, encoding, bytes(message.data), message.log_time))
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises many kinds (bad magic, end of file, bad record)
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"replay {str(path)!r}: not a complete MCAP recording ({reason})") from None
    if not messages:
        raise InputError(f"replay {str(path)!r}: the recording holds no message")
    return infos, messages


def replay(path: Path, *, endpoint: str = zconfig.DEFAULT_ENDPOINT, role: str = "auto", zenoh_config=None,
           speed: float = 1.0, allow_remote: bool = False, credentials: zconfig.Credentials | None = None,
           tls: zconfig.TlsFiles | None = None, progress=None) -> dict:
    """Re-publish a recording on its keys, paced by its recorded sim time ``t`` / ``speed`` (0: at once).

    Every message is validated against the schema its encoding names before anything goes out; a recording that
    holds an invalid message is refused. Replayed samples say so: ``bus.source`` is ``"replay"``, and the
    robots' ``info`` (answered while the replay runs) has ``status`` and ``source`` ``"replay"``.
    """
    import zenoh

    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed >= 0):
        raise InputError(f"replay --speed: must be >= 0 (0: as fast as possible), got {speed!r}")
    infos, messages = read_mcap(path)
    out = []   # (key, encoding, payload, pace_s)
    first: dict[str, tuple[float, float]] = {}   # robot -> (log time s of its first message, its t)
    for i, (key, encoding, data, log_ns) in enumerate(messages):
        parsed = parse_key(key)
        if parsed is None:
            continue
        robot, stream_name = parsed
        name = encoding.split(";", 1)[1] if ";" in encoding else ""
        named = parse_schema_name(name)
        n = named[1] if named else DEFAULT_MODULES
        try:
            payload = validate(by_schema_name(name) or stream_name, data, n)
        except TelemetrySchemaError as exc:
            raise TelemetrySchemaError(f"replay {str(path)!r}: message {i} on {key}: {exc}") from None
        if stream_name == "bus":
            payload["source"] = "replay"
        t = float(payload.get("t", 0.0))
        log_s = log_ns / 1e9
        if robot not in first or (stream_name == "faults" and payload.get("code") == "run_started"):
            first[robot] = (log_s, t)
        origin_log, origin_t = first[robot]
        out.append((key, encoding, payload, origin_log + (t - origin_t)))   # sim time, placed where the run began
    out.sort(key=lambda x: x[3])
    if zenoh_config is not None:
        session = zconfig.open_session(zenoh_config, allow_remote=allow_remote, source="zenoh config")
    else:
        session, _ = zconfig.open_auto(endpoint, role=role, allow_remote=allow_remote, credentials=credentials,
                                       tls=tls)
    robots = sorted({parse_key(k)[0] for k, *_ in messages if parse_key(k)} | set(infos))
    tokens = [session.liveliness().declare_token(alive_key(r)) for r in robots]
    queryables = []
    for robot in robots:
        text = json.dumps(dict(infos.get(robot, {"robot": robot}), status="replay", source="replay",
                               replay_of=str(path)))
        queryables.append(session.declare_queryable(
            info_key(robot), lambda q, text=text, robot=robot: q.reply(info_key(robot), text,
                                                                        encoding=zenoh.Encoding.APPLICATION_JSON)))
    pubs = {}
    sent = 0
    try:
        time.sleep(0.1)  # let subscribers' declarations reach us when we are the router
        origin_wall = time.perf_counter()
        origin = out[0][3] if out else 0.0
        for key, encoding, payload, pace in out:
            if speed > 0:
                wait = origin_wall + (pace - origin) / speed - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher(key, encoding=zenoh.Encoding(encoding),
                                                            congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(_json_bytes(payload))
            sent += 1
            if progress:
                progress(sent, len(out))
        time.sleep(0.1)
    finally:
        for x in [*pubs.values(), *tokens, *queryables]:
            x.undeclare()
        session.close()
    return {"messages": sent, "robots": robots,
            "sim_seconds": (out[-1][3] - out[0][3]) if out else 0.0}
