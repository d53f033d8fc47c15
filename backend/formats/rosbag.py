"""ROS 1 (.bag) and ROS 2 (folder with metadata.yaml, .db3, .mcap) bags via `rosbags`.

No ROS installation needed. Topics of these types become arrays:
PointCloud2 -> 3D scans, LaserScan -> 2D scans (points z = 0), Odometry -> Trajectory,
Imu -> angular velocity, NavSatFix -> GPS fixes. Timestamps are the message header
stamps (the bag's receive time when a header stamp is zero). Static transforms
(/tf_static) move scan points from the sensor frame into the robot (odometry child) frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..algorithms import geometry
from ..algorithms.trajectory import Trajectory
from ..errors import FormatError

LASERSCAN = "sensor_msgs/msg/LaserScan"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
SUPPORTED = (LASERSCAN, POINTCLOUD2, ODOMETRY, IMU, NAVSATFIX)

# sensor_msgs/PointField datatypes
_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass
class LaserScans:
    timestamps: np.ndarray  # (n,) float64
    ranges: list[np.ndarray]  # per message (k,) float32
    angles: list[np.ndarray]  # per message (k,) float32, sensor frame
    range_min: np.ndarray  # (n,)
    range_max: np.ndarray  # (n,)
    frame_id: str = ""

    def __len__(self) -> int:
        return len(self.timestamps)

    def points(self, i: int) -> np.ndarray:
        """(k, 3) float32, z = 0; readings outside [range_min, range_max] or non-finite dropped."""
        r, a = self.ranges[i], self.angles[i]
        ok = np.isfinite(r) & (r >= self.range_min[i]) & (r <= self.range_max[i]) & (r > 0)
        p = np.zeros((int(ok.sum()), 3), np.float32)
        p[:, 0] = r[ok] * np.cos(a[ok])
        p[:, 1] = r[ok] * np.sin(a[ok])
        return p


@dataclass
class PointClouds:
    timestamps: np.ndarray  # (n,) float64
    clouds: list[np.ndarray]  # per message (k, 3) float32, NaN points dropped
    intensity: list[np.ndarray] | None = None
    frame_id: str = ""

    def __len__(self) -> int:
        return len(self.timestamps)


@dataclass
class BagContents:
    path: str
    ros_version: int
    counts: dict[str, int]  # every topic's message count
    msgtypes: dict[str, str]
    start_time: float | None = None
    end_time: float | None = None
    laser: dict[str, LaserScans] = field(default_factory=dict)
    pointclouds: dict[str, PointClouds] = field(default_factory=dict)
    odometry: dict[str, Trajectory] = field(default_factory=dict)
    imu: dict = field(default_factory=dict)  # topic -> dataset.Imu
    gps: dict = field(default_factory=dict)  # topic -> nmea.NmeaFixes
    static_tf: dict[str, tuple[str, np.ndarray]] = field(default_factory=dict)  # child -> (parent, 4x4)
    odom_child_frame: dict[str, str] = field(default_factory=dict)  # odometry topic -> child_frame_id

    def __repr__(self) -> str:  # the default one prints every array
        return f"BagContents({self.path!r}, ros{self.ros_version}, counts={self.counts})"

    def topics_of(self, msgtype: str) -> list[str]:
        return [t for t, m in self.msgtypes.items() if m == msgtype]


def is_bag(path) -> bool:
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix in (".bag", ".db3", ".mcap")


def _reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # ROS 2 bags without embedded definitions need a store of standard message types.
    return AnyReader([path], default_typestore=get_typestore(Stores.LATEST))


def _errors():
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as R1
    from rosbags.rosbag2 import ReaderError as R2
    from rosbags.serde import SerdeError

    return (AnyReaderError, R1, R2, SerdeError, KeyError, ValueError, EOFError, AssertionError)


def _index(r) -> dict:
    counts, types = {}, {}
    for c in r.connections:
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        types[c.topic] = c.msgtype
    start = r.start_time / 1e9 if r.connections else None
    end = r.end_time / 1e9 if r.connections else None
    return {"ros_version": 2 if r.is2 else 1, "counts": counts, "msgtypes": types, "start_time": start,
            "end_time": end}


def describe_bag(path) -> dict:
    """Topics, types and counts from the bag index, without decoding messages."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with _reader(path) as r:
            return _index(r)
    except _errors() as e:
        raise FormatError(path, f"not a readable ROS bag: {type(e).__name__}: {e}") from None


def _stamp(msg, t_ns: int) -> float:
    h = getattr(msg, "header", None)
    if h is not None:
        s = h.stamp.sec + h.stamp.nanosec * 1e-9
        if s > 0:
            return s
    return t_ns * 1e-9


def _pc2_arrays(msg):
    fields = {f.name: f for f in msg.fields}
    if not all(k in fields for k in "xyz"):
        raise ValueError(f"PointCloud2 without x, y, z fields (has {', '.join(fields)})")
    end = ">" if msg.is_bigendian else "<"
    names = ["x", "y", "z"] + (["intensity"] if "intensity" in fields else [])
    for k in names:
        if fields[k].datatype not in _PF_DTYPES:
            raise ValueError(f"PointCloud2 field {k}: unknown datatype {fields[k].datatype}")
    dt = np.dtype({"names": names, "formats": [end + _PF_DTYPES[fields[k].datatype] for k in names],
                   "offsets": [fields[k].offset for k in names], "itemsize": msg.point_step})
    data = np.asarray(msg.data, dtype=np.uint8)
    h, w = int(msg.height), int(msg.width)
    if len(data) < h * msg.row_step or msg.row_step < w * msg.point_step:
        raise ValueError(f"PointCloud2 data is {len(data)} bytes, needs {h} rows of {msg.row_step}")
    rows = data[: h * msg.row_step].reshape(h, msg.row_step)[:, : w * msg.point_step]
    rec = np.ascontiguousarray(rows).view(dt).reshape(-1)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float32)
    ok = np.isfinite(xyz).all(axis=1)
    inten = rec["intensity"].astype(np.float32)[ok] if "intensity" in names else None
    return xyz[ok], inten


def read_bag(path, topics=None, progress=None) -> BagContents:
    """Decode the supported topics (all of them, or those in `topics`).

    progress: optional callable(n) called with the number of messages decoded since the last call.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    want = set(topics) if topics is not None else None
    acc: dict[str, dict] = {}
    topic, k = "", 0
    try:
        with _reader(path) as r:  # opened once: rosbags builds its decoders per open
            info = _index(r)
            if want is not None and (missing := want - set(info["counts"])):
                raise FormatError(path, f"no topic(s) {', '.join(sorted(missing))} in the bag "
                                        f"(has {', '.join(sorted(info['counts']))})")
            out = BagContents(str(path), info["ros_version"], info["counts"], info["msgtypes"],
                              info["start_time"], info["end_time"])
            conns = [c for c in r.connections
                     if (c.msgtype in SUPPORTED and (want is None or c.topic in want))
                     or (c.msgtype == TFMESSAGE and "static" in c.topic)]
            index: dict[str, int] = {}
            for c, t_ns, raw in r.messages(connections=conns):
                topic = c.topic
                k = index.get(topic, 0)
                index[topic] = k + 1
                msg = r.deserialize(raw, c.msgtype)
                if c.msgtype == TFMESSAGE:
                    for tr in msg.transforms:
                        q = tr.transform.rotation
                        T = np.eye(4)
                        T[:3, :3] = geometry.rot_from_quat([q.x, q.y, q.z, q.w])
                        v = tr.transform.translation
                        T[:3, 3] = (v.x, v.y, v.z)
                        out.static_tf[tr.child_frame_id.lstrip("/")] = (tr.header.frame_id.lstrip("/"), T)
                    continue
                a = acc.setdefault(topic, {"t": [], "v": [], "w": [], "x": [], "frame": ""})
                a["t"].append(_stamp(msg, t_ns))
                if c.msgtype == LASERSCAN:
                    rg = np.asarray(msg.ranges, np.float32)
                    ang = (msg.angle_min + np.arange(len(rg)) * msg.angle_increment).astype(np.float32)
                    a["v"].append(rg)
                    a["w"].append(ang)
                    a["x"].append((msg.range_min, msg.range_max))
                    a["frame"] = msg.header.frame_id
                elif c.msgtype == POINTCLOUD2:
                    xyz, inten = _pc2_arrays(msg)
                    a["v"].append(xyz)
                    a["w"].append(inten)
                    a["frame"] = msg.header.frame_id
                elif c.msgtype == ODOMETRY:
                    p, q = msg.pose.pose.position, msg.pose.pose.orientation
                    a["v"].append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
                    a["frame"] = msg.child_frame_id
                elif c.msgtype == IMU:
                    w = msg.angular_velocity
                    a["v"].append((w.x, w.y, w.z))
                elif c.msgtype == NAVSATFIX:
                    a["v"].append((msg.latitude, msg.longitude, msg.altitude, msg.status.status))
                if progress is not None:
                    progress(1)
    except _errors() as e:
        if not topic:
            raise FormatError(path, f"not a readable ROS bag: {type(e).__name__}: {e}") from None
        raise FormatError(path, f"cannot decode message: {type(e).__name__}: {e}",
                          field=f"{topic} message {k}") from None

    for topic, a in acc.items():
        typ = out.msgtypes[topic]
        t = np.array(a["t"], float)
        o = np.argsort(t, kind="stable")
        t = t[o]
        where = f"{topic}"
        if typ == LASERSCAN:
            mm = np.array(a["x"], float).reshape(-1, 2)[o]
            out.laser[topic] = LaserScans(t, [a["v"][i] for i in o], [a["w"][i] for i in o], mm[:, 0], mm[:, 1],
                                          a["frame"].lstrip("/"))
        elif typ == POINTCLOUD2:
            inten = [a["w"][i] for i in o]
            out.pointclouds[topic] = PointClouds(t, [a["v"][i] for i in o],
                                                 inten if all(x is not None for x in inten) else None,
                                                 a["frame"].lstrip("/"))
        elif typ == ODOMETRY:
            v = np.array(a["v"], float).reshape(-1, 7)[o]
            _finite(path, v, where)
            poses = np.zeros((len(v), 6))
            poses[:, :3] = v[:, :3]
            if len(v):
                poses[:, 3:] = np.stack(geometry.euler_from_rot(geometry.rot_from_quat(v[:, 3:7])), axis=-1)
            out.odometry[topic] = Trajectory(t, poses, name=topic, meta={"source": str(path), "topic": topic})
            out.odom_child_frame[topic] = a["frame"].lstrip("/")
        elif typ == IMU:
            from ..dataset import Imu

            v = np.array(a["v"], float).reshape(-1, 3)[o]
            _finite(path, v, where)
            out.imu[topic] = Imu(t, v)
        elif typ == NAVSATFIX:
            from .nmea import NmeaFixes

            v = np.array(a["v"], float).reshape(-1, 4)[o]
            status = v[:, 3].astype(int)
            # NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS -> NMEA-like 0 / 1 / 2.
            quality = np.where(status < 0, 0, np.where(status == 0, 1, 2)).astype(np.int8)
            ll = v[:, 0:2].copy()
            ll[quality == 0] = np.nan
            out.gps[topic] = NmeaFixes(t, ll, v[:, 2].copy(), quality, np.full(len(t), np.nan), True)
    return out


def _finite(path, v, where):
    if v.size and not np.isfinite(v).all():
        i = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise FormatError(path, "non-finite value", field=f"{where} message {i} (in time order)")


def static_transform(contents: BagContents, child: str, parent: str) -> np.ndarray | None:
    """4x4 taking points of frame `child` into frame `parent` from /tf_static, None if unknown."""
    child, parent = child.lstrip("/"), parent.lstrip("/")
    T = np.eye(4)
    f, seen = child, set()
    while f != parent:
        if f in seen or f not in contents.static_tf:
            return None
        seen.add(f)
        p, Tp = contents.static_tf[f]
        T = Tp @ T
        f = p
    return T


def bag_to_dataset(contents: BagContents, name: str, scan_topic: str | None = None, odom_topic: str | None = None,
                   imu_topic: str | None = None, gps_topic: str | None = None, crs: str | None = None,
                   offset=None, provenance: dict | None = None):
    """A Dataset from decoded bag contents: one scan per PointCloud2 (or LaserScan) message.

    Defaults pick the first topic of each kind (PointCloud2 before LaserScan). Scan points go
    into the odometry's child frame when /tf_static links the two frames.
    """
    from ..dataset import PAPER_CRS, PAPER_OFFSET, Dataset, Manifest, Scans

    path = contents.path

    def pick(topic, options, what):
        if topic is not None:
            if topic not in options:
                raise FormatError(path, f"topic {topic} is not a {what} topic of this bag "
                                        f"({', '.join(options) or 'there is none'})")
            return topic
        return options[0] if options else None

    pcs, lss = list(contents.pointclouds), list(contents.laser)
    if scan_topic is None:
        scan_topic = pcs[0] if pcs else (lss[0] if lss else None)
    if scan_topic is None:
        raise FormatError(path, "no PointCloud2 or LaserScan topic to make scans of")
    odom_topic = pick(odom_topic, list(contents.odometry), "Odometry")
    imu_topic = pick(imu_topic, list(contents.imu), "Imu")
    gps_topic = pick(gps_topic, list(contents.gps), "NavSatFix")
    if scan_topic in contents.pointclouds:
        src = contents.pointclouds[scan_topic]
        clouds, inten, kind = list(src.clouds), src.intensity, "3d"
    elif scan_topic in contents.laser:
        src = contents.laser[scan_topic]
        clouds, inten, kind = [src.points(i) for i in range(len(src))], None, "2d"
    else:
        raise FormatError(path, f"topic {scan_topic} is not a PointCloud2 or LaserScan topic of this bag")
    base = contents.odom_child_frame.get(odom_topic, "") if odom_topic else ""
    T = static_transform(contents, src.frame_id, base) if base and src.frame_id else None
    if T is not None and not np.allclose(T, np.eye(4)):
        clouds = [geometry.transform_points(T, c) for c in clouds]
    sensors = ["scans"]
    odo = contents.odometry.get(odom_topic) if odom_topic else None
    imu = contents.imu.get(imu_topic) if imu_topic else None
    gps = None
    crs_out, off_out = crs or "local", tuple(offset) if offset is not None else (0.0, 0.0)
    if gps_topic:
        fixes = contents.gps[gps_topic]
        ok = np.isfinite(fixes.latlon).all(axis=1)
        if ok.any():
            from .crs import default_frame

            crs_out, off_out = default_frame(float(np.median(fixes.latlon[ok, 1])),
                                             float(np.median(fixes.latlon[ok, 0])), crs, offset)
        gps = fixes.to_gps(crs_out if crs_out != "local" else PAPER_CRS, off_out if crs_out != "local" else PAPER_OFFSET)
    for part, v in (("odometry", odo), ("imu", imu), ("gps", gps)):
        if v is not None:
            sensors.append(part)
    man = Manifest(name=name, n_scans=len(clouds), crs=crs_out, offset=off_out, sensors=sensors,
                   provenance={"source": path, "format": f"rosbag{contents.ros_version}", **(provenance or {})},
                   scan_kind=kind, extra={"topics": {"scans": scan_topic, "odometry": odom_topic, "imu": imu_topic,
                                                     "gps": gps_topic}, "scan_frame": src.frame_id,
                                          "moved_into_frame": base if T is not None else None})
    ds = Dataset(man, src.timestamps.astype(np.float64), scans=Scans.from_list(clouds, intensity=inten),
                 odometry=odo, imu=imu, gps=gps)
    ds.validate()
    return ds


def import_bag(path, name: str, scan_topic: str | None = None, odom_topic: str | None = None,
               imu_topic: str | None = None, gps_topic: str | None = None, crs: str | None = None, offset=None,
               progress=None, provenance: dict | None = None):
    """read_bag + bag_to_dataset, decoding only the topics the dataset uses.

    progress: optional callable(n) called per decoded message.
    """
    types = describe_bag(path)["msgtypes"]

    def first(kind):
        return next(iter(sorted(t for t, m in types.items() if m == kind)), None)

    scan_topic = scan_topic or first(POINTCLOUD2) or first(LASERSCAN)
    odom_topic = odom_topic or first(ODOMETRY)
    imu_topic = imu_topic or first(IMU)
    gps_topic = gps_topic or first(NAVSATFIX)
    chosen = {t for t in (scan_topic, odom_topic, imu_topic, gps_topic) if t is not None}
    if scan_topic is None:
        raise FormatError(path, "no PointCloud2 or LaserScan topic to make scans of")
    contents = read_bag(path, topics=sorted(chosen), progress=progress)  # FormatError names unknown topics
    return bag_to_dataset(contents, name, scan_topic, odom_topic, imu_topic, gps_topic, crs, offset, provenance)


def points_per_scan(contents: BagContents, topic: str) -> list[int]:
    if topic in contents.pointclouds:
        return [len(c) for c in contents.pointclouds[topic].clouds]
    s = contents.laser[topic]
    return [len(r) for r in s.ranges]

