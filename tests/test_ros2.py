"""ROS 2 standard messages beside ours, in the log and (``--ros2``) under rmw_zenoh's names.

The live-run subscriber below is written from rmw_zenoh's docs/design.md (key expression,
attachment layout, liveliness tokens), with its own Zenoh session and rosbags' typestore; it uses
none of quadflock's key or format helpers.
"""
from __future__ import annotations

import re
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from conftest import QUADFLOCK, ProcGroup, compose_dict, new_team, scenario_dict, write_yaml
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from quadflock.common import ros2

JAZZY = get_typestore(Stores.ROS2_JAZZY)
RERUN = str(Path(sys.executable).parent / "rerun")
# docs/design.md of ros2/rmw_zenoh, verbatim
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER_KEY = "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_TALKER_PUB = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                  "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,7:,:,:,,")


# --------------------------------------------------------------------------- formats
def test_keys_and_tokens_reproduce_the_design_documents_examples():
    assert ros2.topic_key(0, "/chatter", "std_msgs/msg/String") == DOC_CHATTER_KEY
    assert ros2.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "", "listener") == DOC_LISTENER_NODE
    assert ros2.publisher_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "", "talker", "/chatter",
                                "std_msgs/msg/String", qos="::,7:,:,:,,") == DOC_TALKER_PUB
    assert ros2.topic_key(3, "/team_a/tf", ros2.TF).startswith("3/team_a/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_")


def test_attachment_is_what_zenoh_ext_serialises():
    import zenoh
    import zenoh.ext as ze

    gid = bytes(range(16))
    a = ros2.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(a) == 33  # 8 + 8 + 1 + 16 (design.md)
    ref = ze.z_serialize((ze.Int64(7), ze.Int64(1_700_000_000_123_456_789), [ze.UInt8(b) for b in gid]))
    assert a == ref.to_bytes()
    assert ze.z_deserialize(tuple[ze.Int64, ze.Int64, list[ze.UInt8]], zenoh.ZBytes(a)) == \
        (7, 1_700_000_000_123_456_789, list(gid))
    with pytest.raises(ValueError, match="16 bytes"):
        ros2.attachment(1, 0, b"short")


def test_odometry_has_ros_conventions():
    yaw = 0.7
    q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])  # w x y z
    od = ros2.decode(ros2.encode(ros2.odometry(1.234567891, 3, np.array([1.0, 2.0, 0.3]), q,
                                               np.array([np.cos(yaw), np.sin(yaw), 0.0]), np.zeros(3)),
                                 ros2.ODOMETRY), ros2.ODOMETRY)
    assert (od.header.stamp.sec, od.header.stamp.nanosec) == (1, 234567891)
    assert od.header.frame_id == "world" and od.child_frame_id == "robot_3/trunk"
    o = od.pose.pose.orientation
    assert (o.x, o.y, o.z, o.w) == pytest.approx((0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)))
    v = od.twist.twist.linear  # a unit world velocity along the heading is +x in the trunk frame
    assert (v.x, v.y, v.z) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)


def test_foot_wrench_fast_path_is_rosbags_bytes():
    rng = np.random.default_rng(0)
    for k in range(500):
        t = k * 0.001 if k % 2 else float(rng.uniform(0, 1e6))
        i, leg, fz = int(rng.integers(1, 255)), ros2.FOOT_NAMES[k % 4], float(rng.normal() * 100)
        slow = ros2.encode(ros2.foot_wrench(t, i, leg, (0.0, 0.0, fz)), ros2.WRENCH)
        assert ros2.foot_wrench_cdr(t, i, leg, fz) == slow


def test_ros2_options_fail_in_one_line():
    with pytest.raises(ValueError, match=r"^--ros2-domain: .*232"):
        ros2.ros2_config(True, 999)
    with pytest.raises(ValueError, match=r"^--ros2-namespace: '9x'"):
        ros2.ros2_config(True, 0, "9x")
    assert ros2.ros2_config(False, 999) is None
    assert ros2.Ros2Cfg(enabled=True, domain_id=4).argv() == ["--ros2", "--ros2-domain", "4"]
    none = ros2.Ros2Cfg(enabled=True, domain_id=1, namespace="").argv()  # no namespace survives the command line
    assert ros2.ros2_config(True, int(none[2]), none[4]).resolved_namespace("t-1") == ""
    assert ros2.Ros2Cfg(enabled=True).resolved_namespace("t-1.x") == "t_1_x"


def test_a_bad_ros_domain_id_environment_is_one_line(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "seven")
    with pytest.raises(ValueError, match=r"^ROS_DOMAIN_ID: 'seven' is not an integer$"):
        ros2.ros2_config(True)


# --------------------------------------------------------------------------- the log
@pytest.fixture(scope="module")
def std_log(tmp_path_factory):
    from quadflock.common.config import ScenarioConfig, load_robot
    from quadflock.ops.inprocess import run_inprocess

    out = tmp_path_factory.mktemp("std")
    run_inprocess(ScenarioConfig.model_validate(scenario_dict(duration_s=0.5)), load_robot("a1"), out)
    return out / "log.mcap"


STATE_TOPICS = ("/robot_1/joint_states", "/robot_2/joint_states", "/robot_1/odometry", "/robot_2/odometry", "/tf",
                *(f"/robot_{i}/foot_wrench/{leg}" for i in (1, 2) for leg in ros2.FOOT_NAMES))


def test_log_has_the_standard_topics_on_one_sim_clock(std_log):
    seen = defaultdict(list)
    with open(std_log, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages():
            assert m.publish_time == m.log_time, channel.topic
            if channel.topic.startswith("/"):
                assert schema.name == ros2.topic_type(channel.topic)
                msg = JAZZY.deserialize_cdr(m.data, schema.name)
                stamps = [t.header.stamp for t in msg.transforms] if schema.name == ros2.TF else \
                    [mk.header.stamp for mk in msg.markers] if schema.name == ros2.MARKERS else [msg.header.stamp]
                seen[channel.topic].append((m.log_time, [s.sec * 10**9 + s.nanosec for s in stamps]))
    for topic in STATE_TOPICS:
        rows = seen[topic]
        assert [t for t, _ in rows] == [k * 10_000_000 for k in range(50)], topic  # 100 Hz, sim time
        assert all(set(st) == {t} for t, st in rows), f"{topic}: header stamps differ from log_time"
    assert len(seen["/world/obstacle_markers"]) >= 1
    assert {len(seen[f"/robot_{i}/planned_path"]) for i in (1, 2)} == {5}  # every 10th of 50 plans
    tf = JAZZY.deserialize_cdr(next(iter(_raw(std_log, "/tf"))), ros2.TF)
    assert [t.child_frame_id for t in tf.transforms][::5] == ["robot_1/trunk", "robot_2/trunk"]


def _raw(path: Path, topic: str):
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(topics=[topic]):
            yield m.data


def test_rerun_check_finds_no_timeline_issues(std_log):
    out = subprocess.run([RERUN, "mcap", "check", "--full", str(std_log)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [ln for ln in out.stdout.splitlines() if re.match(r"^\w+\s+\d+\s+\d+\s+\S", ln)]
    assert rows and all(ln.split()[0] == "ok" for ln in rows), out.stdout[-3000:]
    assert "ros2_timestamp" in out.stdout  # the header stamps were decoded and checked too


def test_rerun_importer_makes_trunk_transforms_and_joint_scalars(std_log, tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "log.rrd"
    out = subprocess.run([RERUN, "mcap", "convert", str(std_log), "-o", str(rrd)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    children, scalars = set(), defaultdict(int)
    for ch in RrdReader(str(rrd)).stream():
        rb = ch.to_record_batch()
        if "Transform3D:child_frame" in rb.schema.names:
            children.update(v for row in rb.column("Transform3D:child_frame").to_pylist() for v in (row or []))
        if "Scalars:scalars" in rb.schema.names and not ch.is_static:
            scalars[ch.entity_path.lstrip("/")] += ch.num_rows
    assert {"robot_1/trunk", "robot_2/trunk"} <= children, children
    assert {"robot_1/FL_foot", "robot_2/RR_foot"} <= children
    for i in (1, 2):
        for field in ("position", "velocity", "effort"):
            assert scalars[f"robot_{i}/joint_states/{field}"] == 50, dict(scalars)


# --------------------------------------------------------------------------- --ros2, live
class Ros2Listener:
    """A subscriber to one domain and namespace, from rmw_zenoh's design document alone."""

    def __init__(self, domain: int, namespace: str):
        import zenoh

        self.domain, self.ns = domain, namespace
        self.samples: dict[str, list[tuple[bytes, bytes | None]]] = defaultdict(list)
        self.tokens: set[str] = set()
        self._lock = threading.Lock()
        self.session = zenoh.open(zenoh.Config())
        self._sub = self.session.declare_subscriber(f"{domain}/{namespace}/**", self._on)
        self._lv = self.session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", self._on_token, history=True)

    def _on(self, s) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self._lock:
            self.samples[str(s.key_expr)].append((s.payload.to_bytes(), att))

    def _on_token(self, s) -> None:
        import zenoh

        if s.kind == zenoh.SampleKind.PUT:
            with self._lock:
                self.tokens.add(str(s.key_expr))

    def close(self) -> None:
        self._sub.undeclare()
        self._lv.undeclare()
        self.session.close()


@pytest.mark.zenoh
def test_ros2_mode_is_heard_by_a_subscriber_written_from_rmw_zenohs_design(tmp_path):
    team, ns, domain = new_team(), f"qf_{new_team()}", 0
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=1.0))
    comp = write_yaml(tmp_path / "compose.yaml", compose_dict(team, scn.name, lockstep_timeout_ms=2000,
                                                               ros2={"enabled": True, "domain_id": domain,
                                                                     "namespace": ns}))
    lis = Ros2Listener(domain, ns)
    t_start = time.time_ns()
    p = ProcGroup([QUADFLOCK, "up", str(comp), "--runs", str(tmp_path / "runs"), "--quiet"], cwd=tmp_path)
    try:
        rc = p.wait(180)
    finally:
        p.kill()
        time.sleep(0.2)
        lis.close()
    assert rc == 0, p.output[-3000:]
    by_topic: dict[str, str] = {}
    for key, rows in lis.samples.items():
        # <domain_id>/<fully_qualified_name>/<type_name>/<type_hash>
        parts = key.split("/")
        assert parts[0] == str(domain) and parts[1] == ns, key
        m = re.fullmatch(r"(\w+)::msg::dds_::(\w+)_", parts[-2])
        assert m, key
        typ = f"{m.group(1)}/msg/{m.group(2)}"
        assert parts[-1] == JAZZY.hash_rihs01(typ), key
        topic = "/" + "/".join(parts[2:-2])
        by_topic[topic] = typ
        gids = set()
        for k, (payload, att) in enumerate(rows):
            JAZZY.deserialize_cdr(payload, typ)  # decodes as the standard type
            # 8 bytes sequence number, 8 bytes timestamp (ns since the epoch), 1 byte length (16), 16 bytes gid
            assert att is not None and len(att) == 33, key
            seq, ts, n = struct.unpack_from("<qqB", att)
            assert n == 16 and seq == k + 1, (key, seq, k)
            assert t_start - 10**9 <= ts <= time.time_ns(), key
            gids.add(att[17:])
        assert len(gids) == 1, key
    expected = {"/robot_1/joint_states": "sensor_msgs/msg/JointState", "/robot_2/odometry": "nav_msgs/msg/Odometry",
                "/tf": "tf2_msgs/msg/TFMessage", "/robot_1/foot_wrench/FL": "geometry_msgs/msg/WrenchStamped",
                "/world/obstacle_markers": "visualization_msgs/msg/MarkerArray",
                "/robot_1/planned_path": "visualization_msgs/msg/MarkerArray",
                "/robot_2/planned_path": "visualization_msgs/msg/MarkerArray"}
    for topic, typ in expected.items():
        assert by_topic.get(topic) == typ, (topic, sorted(by_topic))
    js = [JAZZY.deserialize_cdr(b, "sensor_msgs/msg/JointState") for k, rows in lis.samples.items()
          if "/robot_1/joint_states/" in k for b, _ in rows]
    assert len(js) >= 90 and js[0].name[0] == "FL_hip_joint" and len(js[0].position) == 12
    # liveliness: @ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]
    nodes, pubs = {}, {}
    for tok in lis.tokens:
        parts = tok.split("/")
        if parts[7] != "%" + ns:
            continue  # another run's graph
        assert parts[0] == "@ros2_lv" and parts[1] == str(domain) and re.fullmatch(r"[0-9a-f]+", parts[2]), tok
        assert parts[6] == "%", tok
        if parts[5] == "NN":
            assert len(parts) == 9 and parts[3] == parts[4], tok
            nodes[parts[8]] = parts[2]
        elif parts[5] == "MP":
            assert len(parts) == 13 and len(parts[12].split(":")) == 6, tok
            topic = parts[9].replace("%", "/")
            assert topic.startswith(f"/{ns}/"), tok
            pubs[topic[len(ns) + 1:]] = (parts[8], parts[10], parts[11])
    assert {"quadflock_simhost", "quadflock_agent_1", "quadflock_agent_2"} <= set(nodes), sorted(nodes)
    for topic, typ in by_topic.items():
        node, dds, rihs = pubs[topic]
        assert dds == ros2_dds(typ) and rihs == JAZZY.hash_rihs01(typ), topic
    assert pubs["/robot_2/planned_path"][0] == "quadflock_agent_2" and pubs["/tf"][0] == "quadflock_simhost"


def ros2_dds(typ: str) -> str:
    pkg, kind, name = typ.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def test_cli_rejects_a_bad_ros2_domain_in_one_line(tmp_path):
    scn = write_yaml(tmp_path / "scenario.yaml", scenario_dict(duration_s=0.1))
    out = subprocess.run([sys.executable, "-m", "quadflock.ops.simhost_main", "--scenario", str(scn), "--ros2",
                          "--ros2-domain", "500"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == ["quadflock-simhost: --ros2-domain: Input should be less than or equal "
                                               "to 232"], out.stderr


def test_standard_topics_can_be_turned_off(tmp_path):
    from quadflock.common.config import ScenarioConfig, load_robot
    from quadflock.simhost.sim import SimHost, SimOptions
    from quadflock.common.keys import Keys
    from quadflock.common.transport import InprocBus, InprocTransport

    scn = ScenarioConfig.model_validate(scenario_dict(duration_s=0.05))
    sim = SimHost(scn, load_robot("a1"), InprocTransport(InprocBus()), Keys("off"),
                  SimOptions(wait_for_agents=False, std_every=0, final_status_timeout_s=0.0), out_dir=tmp_path)
    sim.run()
    sim.close()
    with open(tmp_path / "log.mcap", "rb") as f:
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    assert topics and not any(t.startswith("/") for t in topics), topics
