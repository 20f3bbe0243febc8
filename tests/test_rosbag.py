"""ROS bags in: rosbag1, rosbag2 (sqlite3 folder) and MCAP written with rosbags itself."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from stableds.app.cli import main  # noqa: E402
from stableds.data import load_demos, read_raw  # noqa: E402
from stableds.data.pose import make_pose_dataset  # noqa: E402
from stableds.exceptions import DataError  # noqa: E402
from stableds.io import load  # noqa: E402
from stableds.pose import PoseDemonstrations  # noqa: E402

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # header stamps of a real recording: seconds since 1970


@pytest.fixture(scope="module")
def poses():
    """Three pose demos (60 samples, 2.4 s each) to one attractor pose."""
    return make_pose_dataset(n_demos=3, n_samples=60)


def _stamp(ts, ns):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(ns // NS), nanosec=int(ns % NS))


def _header(ts, ns, frame="world"):
    H = ts.types["std_msgs/msg/Header"]
    if ts is ROS1:
        return H(seq=0, stamp=_stamp(ts, ns), frame_id=frame)
    return H(stamp=_stamp(ts, ns), frame_id=frame)


def _pose(ts, p, q):
    G = ts.types
    return G["geometry_msgs/msg/Pose"](
        position=G["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=G["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))


def _transform(ts, ns, p, q, child):
    G = ts.types
    tf = G["geometry_msgs/msg/Transform"](
        translation=G["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
        rotation=G["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))
    return G["geometry_msgs/msg/TransformStamped"](header=_header(ts, ns), child_frame_id=child,
                                                   transform=tf)


def message(ts, msgtype, ns, p, q, *, child="ee"):
    """One message of ``msgtype`` carrying position p (3,) and quaternion q (w, x, y, z)."""
    G = ts.types
    if msgtype == "geometry_msgs/msg/PoseStamped":
        return G[msgtype](header=_header(ts, ns), pose=_pose(ts, p, q))
    if msgtype == "geometry_msgs/msg/TransformStamped":
        return _transform(ts, ns, p, q, child)
    if msgtype == "tf2_msgs/msg/TFMessage":
        other = _transform(ts, ns, -np.asarray(p), q, "camera")  # a second frame to filter out
        return G[msgtype](transforms=[other, _transform(ts, ns, p, q, child)])
    if msgtype == "nav_msgs/msg/Odometry":
        cov = G["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(ts, p, q),
                                                        covariance=np.zeros(36))
        V = G["geometry_msgs/msg/Vector3"]
        twist = G["geometry_msgs/msg/TwistWithCovariance"](
            twist=G["geometry_msgs/msg/Twist"](linear=V(x=0.0, y=0.0, z=0.0),
                                               angular=V(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return G[msgtype](header=_header(ts, ns), child_frame_id=child, pose=cov, twist=twist)
    raise ValueError(msgtype)


def write_bag(path, storage, messages):
    """Write ``messages`` [(topic, msgtype, bag_ns, msg)] as a rosbag1 file ("ros1"), a rosbag2
    sqlite3 folder ("sqlite3") or a rosbag2 MCAP folder ("mcap"); returns the path."""
    ts = ROS1 if storage == "ros1" else ROS2
    if storage == "ros1":
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        conns = {}
        for topic, msgtype, ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            data = (ts.serialize_ros1(msg, msgtype) if storage == "ros1"
                    else ts.serialize_cdr(msg, msgtype))
            writer.write(conns[topic], ns, data)
    return path


def pose_messages(ts, demos, msgtype, *, topic="/ee_pose", pause=2.0, flip=True, lag=3000):
    """The demos one after the other, ``pause`` seconds apart; every other quaternion sign
    flipped (the same rotation); bag time ``lag`` ns after the header stamp."""
    out, start = [], T0
    for p, q, t in zip(demos.positions, demos.quaternions, demos.times, strict=True):
        for j in range(len(t)):
            ns = start + int(round(t[j] * NS))
            qj = -q[j] if flip and j % 2 else q[j]
            out.append((topic, msgtype, ns + lag, message(ts, msgtype, ns, p[j], qj)))
        start = ns + int(pause * NS)
    return out


def _same_poses(loaded, demos):
    assert loaded.n_demos == demos.n_demos
    for i in range(demos.n_demos):
        np.testing.assert_allclose(loaded.positions[i], demos.positions[i], atol=1e-12)
        # (w, x, y, z) again, signs made continuous again: the original quaternions (which
        # are continuous), up to one sign for the whole demo
        q, ref = loaded.quaternions[i], demos.quaternions[i]
        sign = np.sign(np.sum(q[0] * ref[0]))
        np.testing.assert_allclose(sign * q, ref, atol=1e-12)
        np.testing.assert_allclose(loaded.times[i], demos.times[i] - demos.times[i][0],
                                   atol=1e-9)


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_one_bag_split_at_the_pauses_in_every_storage(storage, poses, tmp_path):
    ts = ROS1 if storage == "ros1" else ROS2
    name = "demos.bag" if storage == "ros1" else "demos"
    bag = write_bag(tmp_path / name, storage,
                    pose_messages(ts, poses, "geometry_msgs/msg/PoseStamped"))
    loaded = load_demos(bag, topic="/ee_pose", kind="pose")
    assert isinstance(loaded, PoseDemonstrations)
    _same_poses(loaded, poses)
    pos = load_demos(bag, topic="/ee_pose")  # kind="position": x, y, z only
    assert pos.n_dims == 3 and pos.n_demos == 3
    assert pos.metadata["time_source"] == "header" and pos.metadata["layout"] == "rosbag"
    np.testing.assert_allclose(pos.positions[1], poses.positions[1], atol=1e-12)
    # velocities are the project's finite differences of the header-stamped positions
    t, x = pos.times[0], pos.positions[0]
    np.testing.assert_allclose(pos.velocities[0][:-1], np.diff(x, axis=0) / np.diff(t)[:, None],
                               rtol=1e-6)
    assert load_demos(bag, topic="/ee_pose", gap=None).n_demos == 1
    assert load_demos(bag, topic="/ee_pose", gap=5.0).n_demos == 1    # pauses are 2 s
    assert load_demos(bag, topic="/ee_pose", gap=1.0).n_demos == 3


def test_bare_mcap_file_and_fit_from_the_cli(poses, tmp_path, capsys):
    folder = write_bag(tmp_path / "rec", "mcap",
                       pose_messages(ROS2, poses, "geometry_msgs/msg/PoseStamped"))
    (mcap,) = folder.glob("*.mcap")
    _same_poses(load_demos(mcap, topic="/ee_pose", kind="pose"), poses)
    out = tmp_path / "pose.json"
    code = main(["fit", str(mcap), "--topic", "/ee_pose", "--kind", "pose", "-o", str(out)])
    assert code in (0, None) and "wrote" in capsys.readouterr().out
    model = load(out)
    assert json.loads(out.read_text())["class"] == type(model).__name__
    # the fitted pose DS drives a demo start towards the recorded attractor pose
    start = poses.positions[0][0]
    assert np.dot(model.position_.predict(start), poses.attractor_position - start) > 0
    np.testing.assert_allclose(model.attractor_[:3], poses.attractor_position, atol=1e-9)
    assert model.stability_certificate().holds
    out2 = tmp_path / "pos.json"
    assert main(["fit", str(mcap), "--topic", "/ee_pose", "--method", "lpvds-qlf", "-o",
                 str(out2)]) in (0, None)
    assert load(out2).n_dims_ == 3
    capsys.readouterr()


def test_one_demo_per_bag_from_a_folder_or_a_list(poses, tmp_path):
    folder = tmp_path / "bags"
    folder.mkdir()
    paths = []
    for i in range(poses.n_demos):
        one = PoseDemonstrations.from_arrays([poses.positions[i]], [poses.quaternions[i]],
                                             times=[poses.times[i]])
        storage = ["ros1", "sqlite3", "mcap"][i % 2]  # rosbag1 files + rosbag2 folders
        name = f"demo{i}.bag" if storage == "ros1" else f"demo{i}"
        ts = ROS1 if storage == "ros1" else ROS2
        paths.append(write_bag(folder / name, storage,
                               pose_messages(ts, one, "geometry_msgs/msg/PoseStamped")))
    (folder / "notes.txt").write_text("not a bag")
    _same_poses(load_demos(folder, kind="pose"), poses)          # only topic: found alone
    _same_poses(load_demos(paths, topic="/ee_pose", kind="pose"), poses)
    raw = read_raw(paths, topic="/ee_pose")
    assert raw.format == "rosbag" and list(np.unique(raw.fields["bag"])) == [0, 1, 2]
    assert raw.fields["orientation"].shape == (3 * 60, 4)


@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/TransformStamped",
                                     "tf2_msgs/msg/TFMessage", "nav_msgs/msg/Odometry"])
def test_transform_tf_and_odometry(msgtype, poses, tmp_path):
    topic = "/tf" if "TF" in msgtype else "/odom"
    if msgtype.startswith("tf2"):  # not in rosbags' ROS 1 type store: a rosbag2 MCAP
        bag = write_bag(tmp_path / "tf", "mcap", pose_messages(ROS2, poses, msgtype, topic=topic))
    else:
        bag = write_bag(tmp_path / "x.bag", "ros1",
                        pose_messages(ROS1, poses, msgtype, topic=topic))
    if msgtype.startswith("tf2"):
        with pytest.raises(DataError, match=r"several child frames \(camera, ee\); pass "
                                            r"child_frame="):
            load_demos(bag, topic=topic, kind="pose")
        loaded = load_demos(bag, topic=topic, kind="pose", child_frame="ee")
    else:
        loaded = load_demos(bag, topic=topic, kind="pose")
    _same_poses(loaded, poses)
    with pytest.raises(DataError, match="no message of child frame 'base'"):
        load_demos(bag, topic=topic, child_frame="base")


def test_joint_states_are_positions_in_the_first_order(tmp_path):
    JS = ROS2.types["sensor_msgs/msg/JointState"]
    t = np.linspace(0, 2, 50)
    q = np.column_stack([np.cos(t), np.sin(t), t ** 2])
    msgs = []
    for j, tj in enumerate(t):
        ns = T0 + int(tj * NS)
        names, row = ["a", "b", "c"], q[j]
        if j % 3 == 1:  # some drivers publish the joints in another order
            names, row = ["c", "a", "b"], q[j][[2, 0, 1]]
        msgs.append(("/joint_states", "sensor_msgs/msg/JointState", ns,
                     JS(header=_header(ROS2, ns), name=names, position=np.array(row),
                        velocity=np.zeros(3), effort=np.zeros(0))))
    bag = write_bag(tmp_path / "joints", "sqlite3", msgs)
    demos = load_demos(bag, topic="/joint_states")
    assert demos.n_demos == 1 and demos.metadata["joint_names"] == ["a", "b", "c"]
    np.testing.assert_allclose(demos.positions[0], q, atol=1e-12)
    with pytest.raises(DataError, match="joint positions.*kind='position'"):
        load_demos(bag, topic="/joint_states", kind="pose")


def test_bag_time_when_header_stamps_are_unset(poses, tmp_path):
    msgs = pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped", lag=0)
    zeroed = [(tp, mt, ns, message(ROS1, mt, 0, [m.pose.position.x, m.pose.position.y,
                                                  m.pose.position.z],
                                   [1.0, 0.0, 0.0, 0.0])) for tp, mt, ns, m in msgs]
    demos = load_demos(write_bag(tmp_path / "z.bag", "ros1", zeroed))
    assert demos.metadata["time_source"] == "bag" and demos.n_demos == 3
    np.testing.assert_allclose(demos.times[2], poses.times[2] - poses.times[2][0], atol=1e-9)


def test_clear_errors(poses, tmp_path):
    msgs = pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped")
    S = ROS1.types["std_msgs/msg/String"]
    msgs.append(("/chatter", "std_msgs/msg/String", T0, S(data="hello")))
    bag = write_bag(tmp_path / "x.bag", "ros1", msgs)
    with pytest.raises(DataError, match=r"no topic '/pose' in the bag; its topics are "
                                        r"/chatter \(std_msgs/String\), /ee_pose "
                                        r"\(geometry_msgs/PoseStamped\)"):
        load_demos(bag, topic="/pose")
    with pytest.raises(DataError, match=r"std_msgs/String, which is not supported; supported "
                                        r"are geometry_msgs/PoseStamped"):
        load_demos(bag, topic="/chatter")
    with pytest.raises(ValueError, match="gap must be 'auto', a positive number"):
        load_demos(bag, gap=-1.0)
    # an empty topic: a connection without messages
    with Writer2(tmp_path / "empty", version=9) as writer:
        writer.add_connection("/ee_pose", "geometry_msgs/msg/PoseStamped", typestore=ROS2)
    with pytest.raises(DataError, match=r"topic /ee_pose \(geometry_msgs/PoseStamped\) has no "
                                        "messages"):
        load_demos(tmp_path / "empty")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    with pytest.raises(DataError, match="cannot be read as a ROS bag"):
        load_demos(broken)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_demos(tmp_path / "missing.mcap")
    empty = tmp_path / "nothing"
    empty.mkdir()
    with pytest.raises(IsADirectoryError):  # a folder without bags is still a folder
        load_demos(empty)


def test_cli_reports_a_missing_topic_in_one_line(poses, tmp_path, capsys):
    bag = write_bag(tmp_path / "x.bag", "ros1",
                    pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped"))
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", str(bag), "--topic", "/nope", "-o", str(tmp_path / "m.json")])
    code = exit_info.value.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "its topics are /ee_pose" in err[0]
    assert main(["datasets"]) in (0, None)
    assert "ROS bags" in capsys.readouterr().out


def test_without_rosbags_the_error_gives_the_install_command(poses, tmp_path, monkeypatch,
                                                            capsys):
    bag = write_bag(tmp_path / "x.bag", "ros1",
                    pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped"))
    monkeypatch.setitem(__import__("sys").modules, "rosbags.highlevel", None)
    with pytest.raises(ImportError, match=r"pip install 'stableds\[ros\]'"):
        load_demos(bag)
    with pytest.raises(SystemExit):
        main(["fit", str(bag), "-o", str(tmp_path / "m.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stableds[ros]" in err[0]


def test_cli_gap_option(poses, tmp_path, capsys):
    bag = write_bag(tmp_path / "x.bag", "ros1",
                    pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped"))
    with pytest.raises(SystemExit):
        main(["fit", str(bag), "--gap", "soon", "-o", str(tmp_path / "m.json")])
    assert "--gap must be auto, none or a number of seconds" in capsys.readouterr().err
    out = tmp_path / "m.json"
    assert main(["fit", str(bag), "--gap", "none", "--method", "lpvds-qlf", "-o",
                 str(out)]) in (0, None)
    assert load(out).n_dims_ == 3
    capsys.readouterr()


def test_short_pieces_between_pauses_are_dropped_with_a_warning(poses, tmp_path):
    msgs = pose_messages(ROS1, poses, "geometry_msgs/msg/PoseStamped")
    last = msgs[-1][2]
    for j in range(2):  # two stray messages 5 s after the recording
        ns = last + 5 * NS + j * 40_000_000
        msgs.append(("/ee_pose", "geometry_msgs/msg/PoseStamped", ns,
                     message(ROS1, "geometry_msgs/msg/PoseStamped", ns, [1.0, 1.0, 1.0],
                             [1.0, 0.0, 0.0, 0.0])))
    bag = write_bag(tmp_path / "x.bag", "ros1", msgs)
    with pytest.warns(UserWarning, match=r"dropped 1 piece\(s\) of fewer than 3 samples"):
        demos = load_demos(bag, kind="pose")
    _same_poses(demos, poses)
