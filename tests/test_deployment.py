"""The deployed team: the message schema, and runs whose nodes are separate processes on Zenoh
(loopback only, every process cleaned up, every wait bounded).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from mobman.deployment.messages import (
    HEADER_BYTES,
    KINDS,
    SCHEMA_VERSION,
    Message,
    MessageError,
    check_prefix,
    decode,
    encode,
    key,
)

ROOT = Path(__file__).resolve().parent.parent
EXP1 = ROOT / "examples" / "paper_experiment1.toml"


# ---------------------------------------------------------------------------- the schema
def _message() -> Message:
    rng = np.random.default_rng(3)
    return Message("command", 41, 0.41, "robot-1",
                   {"status": "ok", "at_bound1": 2, "ratio1": 0.25, "clearance1": math.inf},
                   {"v_ref1": rng.normal(size=5), "chi_hat1": rng.normal(size=40)},
                   sent_ns=123456789, deliver_t=0.46)


def test_round_trip_keeps_every_bit():
    m = _message()
    back = decode(encode(m))
    assert (back.kind, back.seq, back.t, back.sender) == ("command", 41, 0.41, "robot-1")
    assert back.sent_ns == 123456789 and back.deliver_t == 0.46
    assert back.fields["status"] == "ok" and back.fields["clearance1"] == math.inf
    for k, a in m.arrays.items():
        assert back.arrays[k].tobytes() == a.tobytes()  # bitwise: the runs must match
    assert list(back.arrays) == list(m.arrays)


def test_header_layout_is_the_documented_one():
    import json

    frame = encode(_message())
    magic, version, kind, seq, t, sent, deliver, n_layout, n_fields = struct.unpack_from(
        "<2sBBQdqdII", frame)
    assert HEADER_BYTES == 44 and SCHEMA_VERSION == 4
    assert (magic, version, kind, seq, t, sent, deliver) == (
        b"MM", SCHEMA_VERSION, KINDS["command"], 41, 0.41, 123456789, 0.46)
    layout = json.loads(frame[44: 44 + n_layout])
    assert layout == {"sender": "robot-1", "arrays": [["v_ref1", 5], ["chi_hat1", 40]]}
    start = 44 + n_layout + n_fields
    assert json.loads(frame[44 + n_layout: start])["status"] == "ok"
    assert start % 8 == 0 and len(frame) == start + 8 * (5 + 40)  # the arrays 8-aligned
    assert np.array_equal(np.frombuffer(frame, "<f8", 5, start), _message().arrays["v_ref1"])


def test_kept_layouts_follow_the_arrays_of_each_frame():
    """Both ends keep a sender's layout: a frame with other arrays, other lengths or another
    sender is not read with the layout of the last one."""
    frames = [encode(Message("state", k, 0.0, sender, {"k": k}, arrays))
              for k, (sender, arrays) in enumerate([
                  ("plant", {"q0": np.arange(3.0), "v0": np.arange(2.0)}),
                  ("plant", {"q0": np.arange(4.0), "v0": np.arange(2.0)}),
                  ("plant", {"v0": np.arange(2.0), "q0": np.arange(3.0)}),
                  ("plant2", {"q0": np.arange(3.0), "v0": np.arange(2.0)}),
                  ("plant", {"q0": np.arange(3.0) + 1, "v0": np.arange(2.0)})])]
    for _ in range(2):  # the second time from the kept layouts
        got = [decode(f) for f in frames]
        assert [m.fields["k"] for m in got] == [0, 1, 2, 3, 4]
        assert [list(m.arrays) for m in got] == [["q0", "v0"]] * 2 + [["v0", "q0"]] + [
            ["q0", "v0"]] * 2
        assert [m.sender for m in got] == ["plant"] * 3 + ["plant2", "plant"]
        assert [len(m.arrays["q0"]) for m in got] == [3, 4, 3, 3, 3]
        assert got[4].arrays["q0"].tolist() == [1.0, 2.0, 3.0]
        got[0].arrays["q0"][0] = 7.0  # a decoded array is the receiver's own (writable)
        assert decode(frames[0]).arrays["q0"][0] == 0.0


def test_deliver_time_defaults_to_the_content_time():
    back = decode(encode(Message("state", 0, 1.5, "plant")))
    assert back.deliver_t == 1.5 and back.arrays == {} and back.fields == {}


@pytest.mark.parametrize("mutate, words", [
    (lambda f: f[:10], "shorter than the 44-byte header"),
    (lambda f: f[:50], "truncated: 50 bytes, its JSON blocks end at"),
    (lambda f: b"XX" + f[2:], "not a mobman frame"),
    (lambda f: f[:2] + bytes([SCHEMA_VERSION + 1]) + f[3:], "schema version"),
    (lambda f: f[:3] + bytes([99]) + f[4:], "unknown message kind code 99"),
    (lambda f: f[:-8], "truncated: array 'chi_hat1'"),
    (lambda f: f + b"\0", "bytes after the last array"),
])
def test_bad_frames_are_refused_naming_the_problem(mutate, words):
    with pytest.raises(MessageError, match=words):
        decode(mutate(encode(_message())))


def test_a_bundle_carries_frames_as_they_were_sent():
    from mobman.deployment.messages import bundle, unbundle

    frames = [encode(_message()), encode(Message("state", 3, 0.03, "plant", {"stop": ""},
                                                 {"q0": np.arange(9.0)}, deliver_t=0.05))]
    b = bundle(frames)
    assert struct.unpack_from("<2sBBII", b) == (b"MB", SCHEMA_VERSION, 2, len(frames[0]),
                                                len(frames[1]))
    assert b[12:] == frames[0] + frames[1]
    back = [decode(f) for f in unbundle(b)]
    assert [m.kind for m in back] == ["command", "state"] and back[1].deliver_t == 0.05
    assert unbundle(bundle([])) == []
    for bad, words in ((b[:3], "shorter than its 4-byte header"), (b"MX" + b[2:], "not a "
                       "mobman bundle"), (b[:2] + bytes([9]) + b[3:], "schema version 9"),
                       (b[:6], "truncated in its lengths"), (b[:-1], "bundle truncated"),
                       (b + b"\0", "1 bytes after the last frame")):
        with pytest.raises(MessageError, match=words):
            unbundle(bad)


def test_keys_and_prefixes():
    assert key("mobman/team1", "state") == "mobman/team1/state"
    assert key("mobman", "command", "robot-2") == "mobman/command/robot-2"
    assert check_prefix("lab_A/team-1") == "lab_A/team-1"
    for bad in ("", "a/*", "a//b", "/a", "a/", "a b", "a/**"):
        with pytest.raises(MessageError, match="key_prefix"):
            check_prefix(bad)
    with pytest.raises(MessageError, match="unknown message kind"):
        key("mobman", "telemetry")
    with pytest.raises(MessageError, match="must be 1-D"):
        encode(Message("state", 0, 0.0, "plant", arrays={"q0": np.zeros((2, 2))}))


# ---------------------------------------------------------------------------- the links
class _FakePublisher:
    def __init__(self, sink: list) -> None:
        self.sink = sink

    def put(self, frame: bytes) -> None:
        self.sink.append(frame)

    def undeclare(self) -> None:
        pass


class _FakeSession:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def declare_publisher(self, key_expr: str, **options) -> _FakePublisher:
        return _FakePublisher(self.frames)


def test_heartbeats_only_while_the_node_sends_nothing_else():
    """A node answering every step sends no heartbeat; a quiet one beats every period."""
    import time

    from mobman.deployment.liveness import Liveness

    class _Token:
        def undeclare(self) -> None:
            pass

    class _Live:
        def declare_token(self, key_expr: str) -> _Token:
            return _Token()

    class _Busy:  # a sender that has just put a frame, or (quiet) never did
        quiet = False

        @property
        def last_put(self) -> float:
            return -math.inf if self.quiet else time.perf_counter()

    session, busy = _FakeSession(), _Busy()
    session.liveliness = lambda: _Live()
    live = Liveness(session, "mobman", "robot-0", 0.01, [busy])
    try:
        time.sleep(0.15)
        assert session.frames == []  # busy: its messages say it is alive
        busy.quiet = True
        end = time.perf_counter() + 10.0
        while len(session.frames) < 3 and time.perf_counter() < end:
            time.sleep(0.01)
    finally:
        live.close()
    beats = [decode(f) for f in session.frames]
    assert len(beats) >= 3 and {m.kind for m in beats} == {"heartbeat"}
    assert [m.seq for m in beats] == list(range(len(beats)))


def test_a_waiting_loop_wakes_once_its_messages_are_all_there():
    """The plant waiting for three robot nodes' commands is woken by the third, not by each."""
    import threading

    from mobman.deployment.network import Inbox

    inbox = Inbox()
    wakes = []
    notify = inbox.cond.notify_all
    inbox.cond.notify_all = lambda: (wakes.append(1), notify())[1]
    nodes = ["robot-0", "robot-1", "robot-2"]
    got = []
    waiter = threading.Thread(target=lambda: got.append(inbox.wait(
        lambda: all(inbox.newest_seq("command", n) >= 4 for n in nodes), 10.0)))
    waiter.start()
    while inbox._waiting is None:
        waiter.join(0.001)
    for n in nodes:
        inbox.put(Message("heartbeat", 9, 0.0, n))  # counted, never a wake-up
        inbox.put(Message("command", 4, 0.04, n, deliver_t=0.04))
        if n != nodes[-1]:
            assert wakes == []
    waiter.join(10.0)
    assert got == [True] and wakes == [1] and inbox._waiting is None
    assert inbox.take("command", "robot-1", 0.04, 4).seq == 4
    assert inbox.stats[("heartbeat", "robot-0")].messages == 1


def test_a_loop_reading_its_channel_wakes_for_frames_timeouts_and_notices():
    """On a real Zenoh link: the loop that reads its own FIFO channel takes the frames that
    came, times out when asked (the alarm), and wakes when another thread notifies it.
    """
    import threading
    import time

    from mobman.deployment.network import Inbox, Sender
    from mobman.deployment.transport import free_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(listen=[endpoint], mode="router")
    b = open_session(connect=[endpoint], retry_s=5.0)
    inbox = Inbox()
    try:
        inbox.listen(b, "t27/*", "t27/control")
        out = Sender(a, "t27/state")
        t0 = time.perf_counter()
        assert not inbox.wait(lambda: inbox.newest_seq("state", "plant") >= 0, 0.2)
        waited = time.perf_counter() - t0
        assert 0.2 <= waited < 1.0  # the alarm woke the loop once the timeout passed
        end = time.perf_counter() + 5.0  # the subscription reaches the router
        while time.perf_counter() < end and inbox.newest_seq("state", "plant") < 0:
            out.send(Message("state", 0, 0.0, "plant", arrays={"q0": np.arange(3.0)}))
            inbox.wait(lambda: inbox.newest_seq("state", "plant") >= 0, 0.05)
        got = inbox.take("state", "plant", 0.0, 0)
        assert got is not None and got.arrays["q0"].tolist() == [0.0, 1.0, 2.0]
        flag = []
        threading.Timer(0.1, lambda: (flag.append(1), inbox.notify())).start()
        t0 = time.perf_counter()
        assert inbox.wait(lambda: bool(flag), 10.0)
        assert time.perf_counter() - t0 < 5.0  # woken by the notice, not the timeout
        assert all(kind == "state" for kind, _ in inbox.stats)  # the wake-ups: no frames
    finally:
        inbox.close()
        b.close()
        a.close()


def test_sender_applies_latency_jitter_and_seeded_loss():
    from mobman.deployment.network import LinkFaults, Sender

    runs = []
    for _ in range(2):
        session = _FakeSession()
        s = Sender(session, "mobman/command/robot-0", LinkFaults(0.02, 0.01, 0.1), seed=7)
        for k in range(1000):
            s.send(Message("command", k, 0.01 * k, "robot-0"))
        runs.append([decode(f) for f in session.frames])
        assert s.sent + s.dropped == 1000 and s.sent == len(session.frames)
        assert 60 < s.dropped < 140  # 10 % of 1000, seeded
    a, b = runs
    assert [m.seq for m in a] == [m.seq for m in b]  # reproducible
    delays = np.array([m.deliver_t - m.t for m in a])
    assert delays.min() >= 0.02 and delays.max() <= 0.03 + 1e-12
    assert 0.024 < delays.mean() < 0.026  # uniform jitter on top of the latency


def test_inbox_uses_the_newest_deliverable_message_and_counts_gaps():
    from mobman.deployment.network import Inbox

    inbox = Inbox()
    for seq in (0, 1, 3, 4):  # seq 2 lost
        inbox.put(Message("reference", seq, 0.01 * seq, "formation",
                          deliver_t=0.01 * seq + 0.015))
    assert inbox.take("reference", "formation", 0.01, 1) is None  # nothing deliverable yet
    m = inbox.take("reference", "formation", 0.04, 4)
    assert m.seq == 1  # 0.015 + 0.01 <= 0.04 < 0.03 + 0.015: seq 1, seq 0 superseded
    assert inbox.take("reference", "formation", 0.05, 4).seq == 3
    assert inbox.take("reference", "formation", 0.05, 4) is None  # taken
    st = inbox.stats[("reference", "formation")].summary()
    assert st["messages"] == 4 and st["lost"] == 1
    assert inbox.stats[("reference", "formation")].summary(expected_last=6)["lost"] == 3


# ---------------------------------------------------------------------------- the keys
@pytest.mark.parametrize("key_, value, words", [
    ("deployment.mode", '"grpc"', "unknown mode 'grpc'"),
    ("deployment.robots_per_process", "0", "robots_per_process"),
    ("deployment.key_prefix", '"a/*"', "not a key prefix"),
    ("deployment.listen", '"localhost:7447"', "not a Zenoh endpoint"),
    ("deployment.heartbeat_s", "5.0", "shorter than deployment.lost_after_s"),
    ("network.loss", "1.0", "must be in \\[0, 1\\)"),
    ("network.latency_s", "-0.01", ">= 0"),
])
def test_bad_deployment_keys_are_refused_naming_the_field(key_, value, words):
    from mobman.errors import ScenarioError
    from mobman.experiments.scenario import load_scenario

    with pytest.raises(ScenarioError, match=words) as info:
        load_scenario(EXP1, [f"{key_}={value}"])
    assert info.value.field == key_


# ---------------------------------------------------------------------------- deployed runs
# Every run is a `mobman run` subprocess with a timeout (killed, its nodes end by themselves:
# they watch their launcher), on loopback, under its own key prefix.
RUN_TIMEOUT_S = 150


def _node_pids(parent: int) -> dict[int, str]:
    """The node processes ``parent`` launched (pid -> command line)."""
    import os

    from mobman.deployment.node import PARENT_ENV

    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if f"{PARENT_ENV}={parent}".encode() in env and int(d.name) != os.getpid():
            out[int(d.name)] = cmd
    return out


def _mobman_run(out: Path, scenario: Path, *sets: str, popen: bool = False):
    import subprocess
    import sys

    args = [sys.executable, "-m", "mobman", "run", str(scenario), "--out", str(out),
            "--no-replay", "--no-plots", "--quiet", "--allow-incomplete",  # runs of 1 s
            "--set", 'deployment.mode="zenoh"',
            "--set", f'deployment.key_prefix="test{out.name}"']
    for s in sets:
        args += ["--set", s]
    if popen:
        return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    return p.returncode, p.stdout + p.stderr


def _summary(out: Path) -> dict:
    import json

    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def exp1_one_second(tmp_path_factory) -> Path:
    """The single-process run of 1 s of experiment 1 (its folder)."""
    from mobman.experiments.runner import run_scenario
    from mobman.experiments.scenario import load_scenario

    out = tmp_path_factory.mktemp("exp1") / "one"
    run_scenario(load_scenario(EXP1, ["duration=1.0"]), out, replay=False, plots=False)
    return out


def test_experiment1_deployed_by_hand_matches_the_single_process_run_bit_for_bit(
        tmp_path, exp1_one_second):
    """`mobman node plant|formation|robot`, started one by one as on separate machines."""
    import subprocess
    import sys

    from mobman.deployment.transport import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # a deadline no step misses on a loaded machine (nodes compiling their kernels while other
    # tests run): a late message holds the last one by design, and this test compares layers
    common = ["--set", "duration=1.0", "--set", 'deployment.key_prefix="testhand"',
              "--set", "deployment.deadline_s=30.0"]
    node = [sys.executable, "-m", "mobman", "node"]
    plant = subprocess.Popen([*node, "plant", str(EXP1), "--out", str(tmp_path / "zen"),
                              "--listen", endpoint, "--quiet", "--allow-incomplete", *common],
                             cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    others = [subprocess.Popen([*node, *role, str(EXP1), "--connect", endpoint, *common],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
              for role in (["formation"], ["robot", "--robot", "0"], ["robot", "--robot", "1"],
                           ["robot", "--robot", "2"])]
    try:
        log = plant.communicate(timeout=RUN_TIMEOUT_S)[0]
        codes = [p.wait(timeout=30) for p in others]
    finally:
        for p in (plant, *others):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert plant.returncode == 0, log
    assert codes == [0, 0, 0, 0], [p.communicate()[0] for p in others]
    a = np.load(exp1_one_second / "timeseries.npz")
    b = np.load(tmp_path / "zen" / "timeseries.npz")
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k  # the same numbers: the same layers, lossless
    s1, s2 = _summary(exp1_one_second), _summary(tmp_path / "zen")
    assert s2["formation_error"] == s1["formation_error"]
    assert s2["adaptation"] == s1["adaptation"]
    assert s2["kinematic_fallbacks"] == s1["kinematic_fallbacks"]
    net = s2["network"]
    assert "network" not in s1 and net["mode"] == "zenoh" and net["lost_nodes"] == []
    assert set(net["nodes"]) == {"plant", "formation", "robot-0", "robot-1", "robot-2"}
    for name in ("state plant -> robot-1", "reference formation -> robot-1",
                 "command robot-1 -> plant", "reference formation -> plant"):
        link = net["links"][name]
        assert link["messages"] == 101 and link["lost"] == 0, (name, link)
        assert 0 < link["latency_ms"]["median"] <= link["latency_ms"]["max"]
    assert net["reports_missing"] == []


def test_late_and_lost_messages_are_counted_and_the_last_one_held(tmp_path):
    out = tmp_path / "late"
    rc, log = _mobman_run(out, EXP1, "duration=1.0", "network.latency_s=0.025",
                          "network.loss=0.1", "deployment.deadline_s=0.05")
    assert rc == 0, log
    s = _summary(out)
    net = s["network"]
    cmd = net["links"]["command robot-0 -> plant"]
    dropped = net["senders"]["testlate/command/robot-0"]["dropped"]
    # lost: what the loss model dropped, and the steps whose state robot-0 never got
    sent = net["senders"]["testlate/command/robot-0"]["sent"]
    assert cmd["lost"] == 101 - sent and cmd["lost"] >= dropped > 0
    assert cmd["messages"] == sent
    # 25 ms of latency: every step's command is deliverable 3 steps later, so every step
    # holds an older one (a lost one for longer)
    assert cmd["late"] == 101 and net["held_commands"]["R1"] == 101
    ref = net["links"]["reference formation -> robot-0"]
    assert ref["late"] >= 70 and ref["lost"] > 0
    assert s["completed"] and np.isfinite(list(s["formation_error"]["rms"].values())).all()


def test_a_plant_waiting_out_lost_frames_is_heard_by_every_node(tmp_path):
    """Lost state frames leave the formation node without a frame for two deadlines in a row
    (the plant waits out the references, then the commands): longer than the silence after
    which a node counts the plant as lost. The plant's heartbeats reach every node, so no node
    is lost and the run completes."""
    out = tmp_path / "silent"
    rc, log = _mobman_run(out, EXP1, "duration=0.5", "network.loss=0.3",
                          "deployment.deadline_s=0.2", "deployment.lost_after_s=0.3")
    s = _summary(out)
    net = s["network"]
    assert net["senders"]["testsilent/state/formation"]["dropped"] > 5  # the case is real
    assert rc == 0 and net["lost_nodes"] == [], (log, net["lost_nodes"])
    assert s["completed"]


def test_killed_robot_node_stops_the_team_within_the_documented_time(tmp_path):
    import signal
    import time

    import zenoh

    from mobman.deployment.messages import decode as decode_frame
    from mobman.deployment.transport import free_port, session_config

    out = tmp_path / "kill"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _mobman_run(out, EXP1, "duration=6.0", f'deployment.listen="{endpoint}"',
                       popen=True)
    seen = {"t": -1.0}
    session = None
    try:
        end = time.time() + RUN_TIMEOUT_S
        while session is None and time.time() < end and proc.poll() is None:
            try:
                session = zenoh.open(session_config(connect=[endpoint]))
            except Exception:  # noqa: BLE001 - the plant node is not listening yet
                time.sleep(0.2)
        assert session is not None, proc.communicate()[0]
        session.declare_subscriber(
            "testkill/state/formation", lambda s: seen.__setitem__("t", decode_frame(
                s.payload.to_bytes()).t))
        while seen["t"] < 1.0 and time.time() < end and proc.poll() is None:
            time.sleep(0.01)
        victims = [p for p, cmd in _node_pids(proc.pid).items() if "--robot 1 " in cmd + " "]
        assert len(victims) == 1, _node_pids(proc.pid)
        import os

        os.kill(victims[0], signal.SIGKILL)
        t_kill = time.time()
        log = proc.communicate(timeout=RUN_TIMEOUT_S)[0]
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 3, log  # a lost node: the run stopped early
    s = _summary(out)
    lost = s["network"]["lost_nodes"]
    assert [n["node"] for n in lost] == ["robot-1"] and lost[0]["robots"] == ["R2"]
    detection_s = lost[0]["detected_unix_s"] - t_kill
    print(f"lost node detected {1000 * detection_s:.0f} ms after the kill")
    assert 0 <= detection_s < 0.5, detection_s  # docs/deployment.md: within 0.5 s here
    assert "node robot-1 (R2) lost" in s["stop_reason"] and not s["completed"]
    assert s["envelope"]["status"] == "stopped" and s["envelope"]["quantity"] == "requested"
    # the others were brought to rest by the envelope supervisor's stop, within its limits
    ts = np.load(out / "timeseries.npz")
    assert 1.0 <= s["envelope"]["t_trip"] < 2.5 and ts["t"][-1] < 6.0
    from mobman import load_robot

    limit = load_robot("paper").velocity_limit
    for i in (0, 2):
        v_end = ts[f"robot{i}_v"][-1]
        assert np.all(np.abs(v_end) <= 0.02 * limit + 1e-9), (i, v_end)
        assert s["envelope"]["stop_steps"][f"R{i + 1}"] > 0
    for f in ("scenario.toml", "scene.json", "timeseries.npz", "summary.json"):
        assert (out / f).is_file(), f
    time.sleep(0.5)
    assert _node_pids(proc.pid) == {}  # every node ended


@pytest.mark.parametrize("later", [
    "robot", pytest.param("formation", marks=pytest.mark.slow)])
def test_ten_robot_deployment_two_robots_per_process(tmp_path, later):
    """Ten robots, two per robot node; each later prism's controller (eq. 7, Remark 6) on its
    robot's node (``robot``: the formation node sends the first prism's references only) or
    every prism's on the formation node: the single-process run bit for bit."""
    from mobman.experiments.runner import run_scenario
    from mobman.experiments.scenario import load_scenario

    ten = ROOT / "examples" / "ten_robots.toml"
    run_scenario(load_scenario(ten, ["duration=0.5"]), tmp_path / "one", replay=False,
                 plots=False)
    rc, log = _mobman_run(tmp_path / "ten", ten, "duration=0.5",
                          "deployment.robots_per_process=2", f'deployment.later_prisms="{later}"')
    assert rc == 0, log
    s = _summary(tmp_path / "ten")
    net = s["network"]
    assert net["nodes"]["robot-4"] == ["R9-ur5-unicycle", "R10-paper"]
    assert len(net["nodes"]) == 7 and net["lost_nodes"] == []
    assert set(net["held_commands"].values()) == {0} and net["later_prisms"] == later
    a = np.load(tmp_path / "one" / "timeseries.npz")
    b = np.load(tmp_path / "ten" / "timeseries.npz")
    for k in a.files:  # h_desired: the later robots' references as their nodes computed them
        assert np.array_equal(a[k], b[k]), k
    # one frame in and one out per step: a robot node's threads wake about six times a step
    # (its loop, Zenoh's receiving, sending and application threads; measured 6-7; with a
    # frame per link and a Python thread per subscriber: 14-19)
    cost = net["cost_ms_per_round"]["nodes"]
    switches = [c["switches"] for n, c in cost.items() if n.startswith("robot-")]
    assert len(switches) == 5 and max(switches) < 12, switches


SQUEEZED = ["shape.p=[1.75, 0.5]", "shape.q=[1.2, 0.5]", "shape.times=[0.0, 2.0]",
            "avoidance.enabled=false", "safety.governor=false"]


def test_safety_filter_acts_on_every_robot_node(tmp_path):
    """Experiment 1 squeezed to a prism the footprints cannot take, without avoidance and
    governor, one robot per node: every node's decentralised filter keeps its share of the
    barriers, the team never touches."""
    rc, log = _mobman_run(tmp_path / "filt", EXP1, "duration=1.5", *SQUEEZED)
    assert rc == 0, log
    s = _summary(tmp_path / "filt")
    filt = s["safety"]["filter"]
    assert filt["active_s"] > 0.5 and filt["fallbacks"] == 0, filt
    assert filt["min_barrier_m"] > 0.0
    assert s["safety"]["collisions"] == [] and s["safety"]["min_clearance_m"]["robots"] > 0.05
    assert s["network"]["lost_nodes"] == [] and set(s["network"]["held_commands"].values()) == {0}


@pytest.mark.slow
def test_safety_filter_on_one_robot_node_is_the_single_process_filter(tmp_path):
    """The squeezed experiment 1 with every robot on one node (the team-level filter): the same
    numbers as the single process, bit for bit, while the filter acts."""
    from mobman.experiments.runner import run_scenario
    from mobman.experiments.scenario import load_scenario

    run_scenario(load_scenario(EXP1, ["duration=2.0", *SQUEEZED]), tmp_path / "one",
                 replay=False, plots=False)
    rc, log = _mobman_run(tmp_path / "all", EXP1, "duration=2.0", *SQUEEZED,
                          "deployment.robots_per_process=3")
    assert rc == 0, log
    s1, s2 = _summary(tmp_path / "one"), _summary(tmp_path / "all")
    assert s2["safety"]["filter"] == s1["safety"]["filter"]
    assert s1["safety"]["filter"]["active_s"] > 1.0
    a = np.load(tmp_path / "one" / "timeseries.npz")
    b = np.load(tmp_path / "all" / "timeseries.npz")
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k


def test_wall_time_deployment_keeps_pace_and_holds_late_commands(tmp_path, exp1_one_second):
    """`deployment.clock = "wall"`: the reduced plant node paced by the wall clock, the robot
    nodes stepping on their own timers from the newest measurement; the run takes its
    simulated time in wall time, almost every step gets a new command, and the team follows
    the lock-step run closely (the commands at most about a period older)."""
    rc, log = _mobman_run(tmp_path / "wall", EXP1, "duration=1.0", 'deployment.clock="wall"')
    assert rc == 0, log
    s = _summary(tmp_path / "wall")
    net = s["network"]
    clock = net["clock"]
    assert clock["mode"] == "wall" and net["lost_nodes"] == []
    assert s["real_time_factor"] <= 1.02  # paced: never faster than the wall clock
    steps = 101
    for node, ticks in clock["node_ticks"].items():
        assert ticks >= 0.9 * steps, (node, ticks)  # a step every period, on its own clock
    held = net["held_commands"]
    assert sum(held.values()) <= 0.3 * 3 * steps, held  # a new command in most periods
    a = np.load(exp1_one_second / "timeseries.npz")
    b = np.load(tmp_path / "wall" / "timeseries.npz")
    assert a["r_tilde"].shape == b["r_tilde"].shape
    gap = float(np.max(np.abs(a["r_tilde"] - b["r_tilde"])))
    print(f"wall time against lock-step: {gap:.4f} (m or rad)")
    assert gap < 0.05  # the transient's errors are up to 0.9 m: within 5 cm of lock-step
