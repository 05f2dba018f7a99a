"""Telemetry tools and configs: record (MCAP, CSV), replay, watch, and the network-safety rules of every config."""

from __future__ import annotations

import csv
import io
import json
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from telemetry_helpers import ROOT, endpoint, record_run

from pcwmodel import Robot
from pcwmodel.telemetry import config as zconfig
from pcwmodel.telemetry import feed, tools
from pcwmodel.telemetry.publisher import TelemetryPublisher
from pcwmodel.telemetry.schemas import TelemetrySchemaError
from pcwmodel.telemetry.streams import STREAMS

INFO = {"robot": Robot.default().to_dict(), "scenario": "synthetic-circle", "controller": "none"}


def _record(out: Path, count_s: float = 0.4) -> dict:
    return record_run(out, count_s, INFO)


def test_record_mcap_has_one_json_schema_channel_per_stream_and_replays_in_order(tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "run.mcap"
    result = _record(out)
    n = result["sent"]
    assert all(s["missing"] == 0 for s in result["streams"].values())
    with open(out, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        topics = {c.topic: c for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        meta = [m.name for m in reader.iter_metadata()]
    json_topics = {f"pcw/r1/telemetry/{st.name}" for st in STREAMS}
    assert json_topics <= set(topics)   # beside them the Foxglove channels (tests/test_telemetry_foxglove.py)
    assert {t for t in topics if t not in json_topics} <= {f"/pcw/r1/{x}" for x in ("pose", "pose_odometry", "tf", "scene")}
    for topic, chan in ((t, topics[t]) for t in json_topics):
        assert chan.message_encoding == "json"
        schema = schemas[chan.schema_id]
        assert schema.encoding == "jsonschema" and json.loads(schema.data)["title"] == schema.name
        expected = 2 if topic.endswith("faults") else n
        assert counts[chan.id] == expected, topic
    assert "pcw.info.r1" in meta

    # replay into a fresh subscriber: same samples, same order
    ep = endpoint()
    rx = tools.Receiver("*", endpoint=ep, role="router")
    try:
        replayed = tools.replay(out, endpoint=ep, role="client", speed=0)
        seqs = {}
        while not rx.queue.empty() or len(seqs.get("bus", [])) < n:
            _, _, stream_name, payload = rx.queue.get(timeout=5)
            seqs.setdefault(stream_name, []).append(payload.get("seq"))
    finally:
        rx.close()
    assert replayed["messages"] == 5 * n + 2
    assert seqs["state"] == list(range(n)) and seqs["bus"] == list(range(n))
    assert replayed["sim_seconds"] == pytest.approx((n - 1) * 0.004)


def test_replay_is_paced_by_the_recorded_sim_time_and_says_it_is_a_replay(tmp_path):
    """A recording made of a burst (the C engine's way: 100 samples of 0.4 s sim time arrive at once) replays
    over 0.4 s / speed, not at the pace it arrived; its bus samples and info say "replay"."""
    import time

    out = tmp_path / "burst.mcap"
    ep = endpoint()
    rx = tools.Receiver("*", endpoint=ep, role="router")
    result = {}
    thread = threading.Thread(target=lambda: result.update(tools.record(rx, out, duration_s=15, until_finished=True)))
    thread.start()
    try:
        pub = TelemetryPublisher("r1", endpoint=ep, role="client", linger_s=0)
        pub.start(INFO)
        rows = list(feed.synthetic_rows(100))
        pub.samples({k: np.stack([r[k] for r in rows]) for k in rows[0]})   # one burst, as simulate_c hands it
        pub.finish({})
        thread.join(15)
    finally:
        rx.close()
    assert result["messages"] == 5 * 100 + 2
    from mcap.reader import make_reader

    with open(out, "rb") as handle:   # the richer recording: replay must leave its Foxglove channels alone
        encodings = {c.topic: c.message_encoding for c in make_reader(handle).get_summary().channels.values()}
    if result.get("foxglove_messages"):
        assert encodings["/pcw/r1/scene"] == "protobuf" and encodings["/pcw/r1/pose"] == "protobuf"
    ep = endpoint()
    rx = tools.Receiver("*", endpoint=ep, role="router")
    try:
        asked = {}

        def ask_while_it_runs(sent, total):
            # Asked from the replay's own loop once its first message is out, so the replay is running whatever
            # the machine's load; a get that reaches the router before the queryable's declaration has no
            # reply, so it is asked again until answered or 10 s have passed.
            if sent != 1:
                return
            deadline = time.perf_counter() + 10.0
            while "info" not in asked and time.perf_counter() < deadline:
                reply = rx.info("r1", 1.0)
                if reply is not None:
                    asked["info"] = reply
                else:
                    time.sleep(0.05)

        t0 = time.perf_counter()
        replayed = {}
        player = threading.Thread(target=lambda: replayed.update(tools.replay(out, endpoint=ep, role="client",
                                                                              speed=1.0,
                                                                              progress=ask_while_it_runs)))
        player.start()
        player.join(30)
        info = asked.get("info")
        took = time.perf_counter() - t0
        got = []
        while len(got) < 100:
            _, _, stream_name, payload = rx.queue.get(timeout=5)
            if stream_name == "bus":
                got.append(payload)
    finally:
        rx.close()
    sim = 99 * 0.004
    assert replayed["sim_seconds"] == pytest.approx(sim)
    assert took >= sim, f"replay took {took:.3f} s for {sim:.3f} s of sim time at 1 x"
    assert {p["source"] for p in got} == {"replay"}
    assert info is not None and info["status"] == "replay" and info["source"] == "replay"


def test_replay_of_a_file_that_is_not_a_recording_is_one_line_exit_2(tmp_path):
    import subprocess
    import sys

    cases = {"empty.mcap": b"", "text.mcap": b"not an mcap file\n"}
    good = tmp_path / "good.mcap"
    _record(good, 0.1)
    cases["truncated.mcap"] = good.read_bytes()[: len(good.read_bytes()) // 2]
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        proc = subprocess.run([sys.executable, "-m", "pcwmodel.cli", "telemetry", "replay", str(path), "--speed", "0",
                               "--endpoint", endpoint()], capture_output=True, text=True, timeout=60, cwd=str(ROOT))
        assert proc.returncode == 2, (name, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and name in lines[0] and "Traceback" not in proc.stderr, (name, proc.stderr)


def test_record_csv_uses_the_signal_table_column_names(tmp_path):
    out = tmp_path / "run.csv"
    result = _record(out, 0.2)
    files = {Path(f).name for f in result["files"]}
    assert {"run.state.csv", "run.joints.csv", "run.slip.csv", "run.faults.csv"} <= files
    with open(tmp_path / "run.joints.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == result["sent"]
    assert "torque[drive_FL]" in rows[0] and "joint_rate[steer_RR]" in rows[0]
    assert [int(r["seq"]) for r in rows] == list(range(result["sent"]))
    with open(tmp_path / "run.state.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert {"pose[X]", "pose[Y]", "pose[Theta]", "twist[omega]"} <= set(header)
    with open(tmp_path / "run.slip.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert "slip[FL.x]" in header and "contact_force[RR.y]" in header


def test_replay_refuses_a_recording_with_an_invalid_message(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as handle:
        w = Writer(handle)
        w.start()
        chan = w.register_channel("pcw/r1/telemetry/state", "json", 0,
                                  {"zenoh_encoding": "application/json;pcw.telemetry.state.v1"})
        w.add_message(chan, log_time=1, publish_time=1, data=b'{"seq": 0, "t": 0.0, "pose": [1, 2]}')
        w.finish()
    with pytest.raises(TelemetrySchemaError, match=r"message 0 on pcw/r1/telemetry/state: telemetry state: 'pose_desired' is a required property"):
        tools.replay(path, endpoint=endpoint(), speed=0)


def test_watch_shows_rates_and_counts_gaps():
    ep = endpoint()
    rx = tools.Receiver("r1", endpoint=ep, role="router")
    out = io.StringIO()
    stats = {}
    thread = threading.Thread(target=lambda: stats.update(tools.watch(rx, duration_s=15, interval_s=0.1, out=out,
                                                                      until_finished=True)))
    thread.start()
    try:
        pub = TelemetryPublisher("r1", endpoint=ep, role="client")
        rows = feed.synthetic_rows(60)
        pub.start(INFO)
        for k, row in enumerate(rows):
            if k in (20, 21, 22):       # the loop skips three samples: the watcher must count three missing
                pub._seq += 1
                continue
            pub.sample(row)
            time.sleep(0.005)           # 0.3 s of run: the watcher refreshes (every 0.1 s) while it is live
        pub.finish({})
        thread.join(15)
    finally:
        rx.close()
    lines = out.getvalue().splitlines()   # not a terminal: one line per refresh
    assert len(lines) >= 2 and all(line.count(" | ") >= 1 for line in lines)
    assert any("r1 alive" in line for line in lines)   # while it ran (the token goes with the run)
    assert "state 57/3" in lines[-1]
    assert stats["streams"]["r1/state"] == {"samples": 57, "missing": 3, "reordered": 0, "missing_seq": [[20, 22]]}
    assert "tracking error" in tools.watch_view(rx, 0.0)


# --- network safety -----------------------------------------------------------------------------------------
def test_every_shipped_config_is_loopback_without_scouting():
    shipped = zconfig.shipped_configs()
    assert {p.name for p in shipped} >= {"router-deploy.json5", "client-dashboard.json5", "client-robot.json5"}
    for path in shipped:
        zcfg = zconfig.check(path, source=path.name)   # raises if scouting is on or an endpoint is not loopback
        assert json.loads(zcfg.get_json("scouting/multicast/enabled")) is False
        assert json.loads(zcfg.get_json("scouting/gossip/enabled")) is False


def test_every_config_built_by_the_package_is_checked_before_it_opens():
    # every session goes through config.open_session: no other zenoh.open in the project's code
    opened = []
    for folder in ("pcwmodel", "hil", "bench", "tests", "ci"):
        for path in sorted((ROOT / folder).rglob("*.py")) if (ROOT / folder).is_dir() else []:
            text = path.read_text(encoding="utf-8")
            if re.search(r"zenoh\.open\(", text):
                opened.append(path.relative_to(ROOT).as_posix())
    assert opened == ["pcwmodel/telemetry/config.py"]
    for mode, kw in (("router", {"listen": [zconfig.DEFAULT_ENDPOINT]}), ("client", {"connect": ["tcp/[::1]:7000"]})):
        zconfig.check(zconfig.build(mode, **kw))


@pytest.mark.parametrize("cfg, match", [
    ({"mode": "router", "listen": {"endpoints": ["tcp/127.0.0.1:7000"]}}, "multicast.enabled must be false"),
    ({"mode": "peer", "scouting": {"multicast": {"enabled": False}}, "listen": {"endpoints": ["tcp/127.0.0.1:1"]}},
     "gossip.enabled must be false"),
    (zconfig.build("router", listen=["tcp/0.0.0.0:7447"]), "host must be loopback"),
    (zconfig.build("client", connect=["tcp/192.168.1.10:7447"]), "host must be loopback"),
    (zconfig.build("client", connect=["udp/127.0.0.1:7447"]), "protocol must be one of"),
    ({"mode": "router", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}},
     r"listen.endpoints\[0\]: host must be loopback .* got 'tcp/\[::\]:7447'"),  # zenoh's default listen
])
def test_unsafe_configs_are_refused(cfg, match):
    with pytest.raises(zconfig.TelemetryConfigError, match=match):
        zconfig.open_session(cfg)


def test_remote_endpoints_need_an_explicit_allow():
    cfg = zconfig.build("client", connect=["tcp/192.168.1.10:7447"])
    zconfig.check(cfg, allow_remote=True)


def test_until_finished_waits_for_as_many_finished_runs_as_asked():
    """--until-finished N: N runs finished, each complete (all its samples in) or past the grace after its end."""

    class Receiver:
        def __init__(self, complete):
            self.complete = complete

        def run_complete(self, robot):
            return robot in self.complete

    later = time.time() + 60
    finished = {"r1": later, "r2": later}
    assert not tools._finished(Receiver({"r1"}), finished, 2)
    assert tools._finished(Receiver({"r1", "r2"}), finished, 2)
    assert tools._finished(Receiver({"r1"}), finished, 1)
    assert not tools._finished(Receiver({"r1", "r2"}), finished, 0)  # not asked for: never over
    assert tools._finished(Receiver(set()), {"r1": time.time() - 1}, 1)  # complete or not, the grace is over
