"""ROS 1 and ROS 2 bags written here with rosbags, then read back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from backend.errors import FormatError
from backend.formats import rosbag
from backend.formats.rosbag import bag_to_dataset, describe_bag, read_bag


class _Msgs:
    def __init__(self, ros: int):
        self.ros = ros
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # the noetic store lacks tf2_msgs
            from rosbags.typesys import get_types_from_msg

            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.T = self.ts.types

    def header(self, t, frame):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t % 1) * 1e9))
        if self.ros == 1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def serialize(self, msg, typ):
        return self.ts.serialize_ros1(msg, typ) if self.ros == 1 else self.ts.serialize_cdr(msg, typ)

    def scan(self, t, ranges):
        return self.T[rosbag.LASERSCAN](
            header=self.header(t, "laser"), angle_min=-math.pi / 2, angle_max=math.pi / 2,
            angle_increment=math.pi / (len(ranges) - 1), time_increment=0.0, scan_time=0.1, range_min=0.1,
            range_max=10.0, ranges=np.array(ranges, np.float32), intensities=np.zeros(0, np.float32))

    def cloud(self, t, xyz, intensity):
        pf = self.T["sensor_msgs/msg/PointField"]
        rec = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("pad", "<f4"), ("i", "<f4")])
        rec["x"], rec["y"], rec["z"], rec["i"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], intensity
        fields = [pf(name=n, offset=o, datatype=7, count=1) for n, o in (("x", 0), ("y", 4), ("z", 8),
                                                                            ("intensity", 16))]
        return self.T[rosbag.POINTCLOUD2](header=self.header(t, "velodyne"), height=1, width=len(xyz),
                                          fields=fields, is_bigendian=False, point_step=20, row_step=20 * len(xyz),
                                          data=rec.view(np.uint8).reshape(-1), is_dense=True)

    def odom(self, t, x, y, yaw):
        G = self.T
        pose = G["geometry_msgs/msg/Pose"](position=G["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                           orientation=G["geometry_msgs/msg/Quaternion"](
                                               x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        pwc = G["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        v3 = G["geometry_msgs/msg/Vector3"]
        tw = G["geometry_msgs/msg/TwistWithCovariance"](
            twist=G["geometry_msgs/msg/Twist"](linear=v3(x=0.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        return G[rosbag.ODOMETRY](header=self.header(t, "odom"), child_frame_id="base_link", pose=pwc, twist=tw)

    def imu(self, t, wz):
        G = self.T
        v3 = G["geometry_msgs/msg/Vector3"]
        return G[rosbag.IMU](header=self.header(t, "imu"),
                             orientation=G["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                             orientation_covariance=np.zeros(9), angular_velocity=v3(x=0.0, y=0.1, z=wz),
                             angular_velocity_covariance=np.zeros(9), linear_acceleration=v3(x=0.0, y=0.0, z=9.8),
                             linear_acceleration_covariance=np.zeros(9))

    def fix(self, t, lat, lon, status):
        G = self.T
        return G[rosbag.NAVSATFIX](header=self.header(t, "gps"),
                                   status=G["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
                                   latitude=lat, longitude=lon, altitude=60.0, position_covariance=np.zeros(9),
                                   position_covariance_type=0)

    def static_tf(self, t, parent, child, xyz):
        G = self.T
        tr = G["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child,
            transform=G["geometry_msgs/msg/Transform"](
                translation=G["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=G["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
        return G[rosbag.TFMESSAGE](transforms=[tr])


def _write_bag(path, ros: int, with_cloud=True, mcap=False):
    m = _Msgs(ros)
    msgs = []
    for k in range(3):
        t = 100.0 + k * 0.1
        msgs.append(("/scan", rosbag.LASERSCAN, t, m.scan(t, [1.0, 2.0, float("inf"), 20.0, 0.05])))
        msgs.append(("/odom", rosbag.ODOMETRY, t + 0.01, m.odom(t + 0.01, 0.5 * k, 0.0, 0.1 * k)))
        msgs.append(("/imu", rosbag.IMU, t + 0.02, m.imu(t + 0.02, 0.3)))
        msgs.append(("/fix", rosbag.NAVSATFIX, t + 0.03, m.fix(t + 0.03, 52.3888 + 1e-5 * k, 9.7113, -1 if k == 2 else 0)))
        if with_cloud:
            xyz = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0], [4.0, 5.0, 6.0 + k]], np.float32)
            msgs.append(("/points", rosbag.POINTCLOUD2, t + 0.04, m.cloud(t + 0.04, xyz, [10.0, 20.0, 30.0])))
    msgs.append(("/tf_static", rosbag.TFMESSAGE, 99.0, m.static_tf(99.0, "base_link", "laser", (0.2, 0.0, 0.3))))
    msgs.sort(key=lambda x: x[2])
    if ros == 1:
        from rosbags.rosbag1 import Writer
        w = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        w = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
    with w:
        conns = {}
        for topic, typ, t, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=m.ts)
            w.write(conns[topic], int(t * 1e9), m.serialize(msg, typ))
    return path


# Module scope: rosbags generates its decoders on every open (~0.5 s), so bags are
# written and decoded once per variant.
@pytest.fixture(scope="module", params=["ros1", "ros2", "ros2-mcap"])
def bag(request, tmp_path_factory):
    ros = 1 if request.param == "ros1" else 2
    p = tmp_path_factory.mktemp(request.param) / ("test.bag" if ros == 1 else "test_ros2")
    return _write_bag(p, ros, mcap=request.param.endswith("mcap")), ros


@pytest.fixture(scope="module")
def contents(bag):
    return read_bag(bag[0])


def test_describe_counts_without_decoding(bag):
    path, ros = bag
    d = describe_bag(path)
    assert d["ros_version"] == ros
    assert d["counts"] == {"/scan": 3, "/odom": 3, "/imu": 3, "/fix": 3, "/points": 3, "/tf_static": 1}
    assert d["msgtypes"]["/scan"] == rosbag.LASERSCAN


def test_read_bag_decodes_every_kind(contents):
    c = contents
    s = c.laser["/scan"]
    assert len(s) == 3 and s.timestamps[1] == pytest.approx(100.1)
    pts = s.points(0)  # inf, 20 m > range_max and 0.05 < range_min are dropped
    assert pts.shape == (2, 3) and np.allclose(pts[0], [0, -1, 0], atol=1e-6) and np.all(pts[:, 2] == 0)
    pc = c.pointclouds["/points"]
    assert len(pc) == 3 and pc.clouds[2].shape == (2, 3)  # NaN point dropped
    assert np.allclose(pc.clouds[2], [[1, 2, 3], [4, 5, 8]]) and np.allclose(pc.intensity[0], [10, 30])
    o = c.odometry["/odom"]
    assert len(o) == 3 and o.poses[2, 0] == pytest.approx(1.0) and o.poses[2, 5] == pytest.approx(0.2)
    assert np.allclose(c.imu["/imu"].angular_velocity, [[0, 0.1, 0.3]] * 3)
    g = c.gps["/fix"]
    assert g.quality.tolist() == [1, 1, 0] and np.isnan(g.latlon[2]).all()
    assert c.static_tf["laser"][0] == "base_link"


def test_read_bag_topic_selection(bag):
    path, _ = bag
    c = read_bag(path, topics=["/odom"])
    assert list(c.odometry) == ["/odom"] and not c.laser and c.counts["/scan"] == 3
    with pytest.raises(FormatError, match="/nope"):
        read_bag(path, topics=["/nope"])


def test_bag_to_dataset_3d_and_2d(contents):
    c = contents
    ds = bag_to_dataset(c, "b3")  # PointCloud2 first
    assert ds.manifest.scan_kind == "3d" and ds.manifest.n_scans == 3
    assert ds.manifest.crs == "EPSG:31467"  # GPS in Hannover -> the paper's frame
    assert set(ds.present_parts()) == {"scans", "odometry", "imu", "gps"}
    assert np.abs(ds.gps.xy[0]).max() < 5 and np.isnan(ds.gps.xy[2]).all()
    ds2 = bag_to_dataset(c, "b2", scan_topic="/scan")
    assert ds2.manifest.scan_kind == "2d" and len(ds2.scans[0]) == 2
    # laser -> base_link static transform (0.2, 0, 0.3) applied
    assert np.allclose(ds2.scans[0][0], [0.2, -1.0, 0.3], atol=1e-6)
    assert ds2.manifest.extra["moved_into_frame"] == "base_link"
    with pytest.raises(FormatError, match="not a"):
        bag_to_dataset(c, "x", odom_topic="/imu")


def test_garbage_bag(tmp_path):
    p = tmp_path / "junk.bag"
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    with pytest.raises(FormatError) as e:
        describe_bag(p)
    assert str(p) in str(e.value)


def test_truncated_bag(tmp_path):
    p = _write_bag(tmp_path / "full.bag", 1)
    data = p.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as e:
        read_bag(cut)
    assert str(cut) in str(e.value)


def test_empty_bag_file(tmp_path):
    p = tmp_path / "empty.bag"
    p.write_bytes(b"")
    with pytest.raises(FormatError):
        describe_bag(p)


def test_import_bag_decodes_only_what_it_uses(bag):
    path, ros = bag
    if ros == 1:  # the default choice: PointCloud2 before LaserScan
        ds = rosbag.import_bag(path, "imp")
        assert ds.manifest.scan_kind == "3d" and ds.manifest.extra["topics"]["scans"] == "/points"
    ds2 = rosbag.import_bag(path, "imp2", scan_topic="/scan", gps_topic="/fix")
    assert ds2.manifest.scan_kind == "2d" and ds2.gps is not None and len(ds2.odometry) == 3
    with pytest.raises(FormatError, match="/nope"):
        rosbag.import_bag(path, "x", scan_topic="/nope")


def test_mcap_file_on_its_own(tmp_path):
    folder = _write_bag(tmp_path / "m", 2, mcap=True)
    (f,) = folder.glob("*.mcap")
    assert rosbag.is_bag(f) and describe_bag(f)["counts"]["/scan"] == 3
