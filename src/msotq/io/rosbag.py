"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP), read with rosbags' `AnyReader`; our sim recordings.

Stamps become float seconds here, at the edge; topics are found by message type unless given.
A PointCloud2's per-point time (`t`, `time`, `timestamp`, `offset_time`, `time_offset`; s..ns,
relative or absolute) is detected once per topic (`msotq.io.point_time`) or given; without one,
the cloud is read with a warning.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from msotq.calibration import Calibration
from msotq.errors import DataError
from msotq.io.base import Dataset, Event, MonotonicFilter, new_stats, record_imu_gaps, time_ordered
from msotq.io.mcap_salvage import McapSalvage
from msotq.io.point_time import NO_TIME, TIME_FIELD_NAMES, TimeEncoding
from msotq.io.ros_messages import (camera_info_from_msg, cloud_array,
                                   detect_time_encoding, image_pixels, resolve_tf, scan_from_cloud, stamp_to_s,
                                   tf_to_matrix)
from msotq.io.tum import read_tum
from msotq.types import (CameraInfo, DepthImage, Image, ImuBatch, ImuSample, LidarScan, RgbdFrame, StereoPair,
                         Trajectory)

log = logging.getLogger(__name__)

_PAIR_TOL_S = 1e-3  # left/right and colour/depth images of one instant carry the same stamp
_BASE_FRAMES = ("base", "base_link", "trunk", "base_footprint", "body")

_T_POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
_T_IMU = "sensor_msgs/msg/Imu"
_T_IMAGE = "sensor_msgs/msg/Image"
_T_CAMINFO = "sensor_msgs/msg/CameraInfo"
_T_TF = "tf2_msgs/msg/TFMessage"


class RosbagDataset(Dataset):
    """A ROS 1 `.bag` file or a ROS 2 bag folder (sqlite3 or MCAP storage)."""

    format_name = "rosbag"

    def __init__(self, path: str | Path, *, lidar_topic: str | None = None, imu_topic: str | None = None,
                 left_topic: str | None = None, right_topic: str | None = None,
                 rgb_topic: str | None = None, depth_topic: str | None = None,
                 time_field: str | None = None, time_unit: str | None = None, deskew: bool = True,
                 calibration: Calibration | None = None) -> None:
        self._bag_path = Path(path)
        self.stats = new_stats()  # filled while probing; Dataset.__init__ starts it afresh
        self._time_field, self._time_unit, self._deskew = time_field, time_unit, deskew
        # Opening costs about a second (metadata and message definitions are parsed), so one
        # reader stays open for the dataset's life; a second, concurrent stream opens its own.
        self._shared_reader = self._reader()
        self._shared_busy = False
        conns = list(self._shared_reader.connections)
        self._topics = {c.topic: c.msgtype for c in conns}
        self._counts: dict[str, int] = {}
        for c in conns:
            self._counts[c.topic] = self._counts.get(c.topic, 0) + int(c.msgcount)
        self.lidar_topic = self._pick(lidar_topic, _T_POINTCLOUD2, "lidar_topic", ("points", "lidar", "velodyne"))
        self.imu_topic = self._pick(imu_topic, _T_IMU, "imu_topic", ("imu",))
        images = [t for t, m in self._topics.items() if m == _T_IMAGE]
        self.left_topic = self._pick_image(left_topic, images, "left_topic", "left")
        self.right_topic = self._pick_image(right_topic, images, "right_topic", "right")
        if (self.left_topic is None) != (self.right_topic is None):
            raise DataError(f"{self._bag_path}: stereo needs a left and a right image topic, found only "
                            f"{self.left_topic or self.right_topic}; give left_topic and right_topic")
        self.depth_topic = self._pick_image(depth_topic, images, "depth_topic", "depth")
        rgb_candidates = [t for t in images if t not in (self.left_topic, self.right_topic, self.depth_topic)]
        self.rgb_topic = rgb_topic if rgb_topic is not None else (
            next((t for t in rgb_candidates if "color" in t or "rgb" in t), None) if self.depth_topic else None)
        if rgb_topic is not None and rgb_topic not in images:
            raise DataError(f"{self._bag_path}: rgb_topic '{rgb_topic}' is not an Image topic in the bag")
        sensors = set()
        if self.lidar_topic:
            sensors.add("lidar")
        if self.imu_topic:
            sensors.add("imu")
        if self.left_topic:
            sensors.add("stereo")
        if self.rgb_topic and self.depth_topic:
            sensors.add("rgbd")
        self._lidar_enc: TimeEncoding | None = None
        self._imu_cache: ImuBatch | None = None
        self._rgbd_info: CameraInfo | None = None
        cal = calibration if calibration is not None else self._calibration_from_bag()
        super().__init__(self._bag_path, cal, sensors)
        if self.lidar_topic:
            self._lidar_enc = self._probe_time_encoding()
        self._accel_scale = self._probe_accel_scale() if self.imu_topic else 1.0

    # --- opening and topics ---------------------------------------------------------------
    def _reader(self):  # noqa: ANN202 - rosbags' AnyReader, imported lazily
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        is_ros1 = self._bag_path.suffix == ".bag"
        if getattr(self, "_salvage", None) is not None:
            return self._salvage
        store = get_typestore(Stores.ROS1_NOETIC if is_ros1 else Stores.ROS2_HUMBLE)
        try:
            reader = AnyReader([self._bag_path], default_typestore=store)
            reader.open()
        except Exception as e:  # rosbags raises several unrelated types for damaged files
            salvage = None if is_ros1 else self._try_salvage()
            if salvage is not None:
                return salvage
            raise DataError(f"{self._bag_path}: cannot open as a ROS {'1' if is_ros1 else '2'} bag "
                            f"({type(e).__name__}: {e})") from e
        return reader

    def _try_salvage(self):  # noqa: ANN202 - McapSalvage or None
        """A cut-short MCAP recording (no footer, maybe no metadata.yaml): read its intact records."""
        files = sorted(self._bag_path.glob("*.mcap")) if self._bag_path.is_dir() else []
        if len(files) != 1:
            return None
        try:
            salvage = McapSalvage(files[0])
        except (OSError, ValueError):
            return None
        if salvage.n_messages == 0:
            return None
        self._salvage = salvage
        if salvage.stopped_at is not None:
            self._truncation_note = (
                f"{files[0]}: bag is truncated or corrupt at byte {salvage.stopped_at}; {salvage.n_messages} "
                f"messages up to log time {salvage.last_log_ns * 1e-9:.3f} s were read, then reading stopped")
        return salvage

    def _pick(self, given: str | None, msgtype: str, option: str, hints: tuple[str, ...]) -> str | None:
        if given is not None:
            if self._topics.get(given) != msgtype:
                have = ", ".join(t for t, m in self._topics.items() if m == msgtype) or "none"
                raise DataError(f"{self._bag_path}: {option} '{given}' is not a {msgtype} topic (those: {have})")
            return given
        cands = [t for t, m in self._topics.items() if m == msgtype]
        if len(cands) <= 1:
            return cands[0] if cands else None
        hinted = [t for t in cands if any(h in t for h in hints)]
        pool = hinted or cands
        return max(pool, key=lambda t: self._counts.get(t, 0))

    def _pick_image(self, given: str | None, images: list[str], option: str, word: str) -> str | None:
        if given is not None:
            if given not in images:
                raise DataError(f"{self._bag_path}: {option} '{given}' is not an Image topic in the bag")
            return given
        cands = [t for t in images if word in t.lower()]
        return sorted(cands, key=lambda t: ("image_raw" not in t, "rect" not in t, t))[0] if cands else None

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """Topic name -> (message type, message count), for every topic in the bag."""
        return {t: (m, self._counts.get(t, 0)) for t, m in self._topics.items()}

    def messages(self, topics: list[str]) -> Iterator[tuple[str, object]]:
        """(topic, message) of any type in log order; a DataError where the bag is damaged."""
        return self._messages(topics)

    def _messages(self, topics: list[str], raise_at_damage: bool = True) -> Iterator[tuple[str, object]]:
        """(topic, message) in log order; a damaged bag stops with a DataError naming it (after the
        messages before the damage, so a caller can keep what it computed)."""
        use_shared = not self._shared_busy and self._shared_reader is not None
        reader = self._shared_reader if use_shared else self._reader()
        if use_shared:
            self._shared_busy = True
        try:
            conns = [c for c in reader.connections if c.topic in topics]
            if not conns:
                return
            it = reader.messages(connections=conns)
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    note = getattr(self, "_truncation_note", None)
                    if note is not None:
                        self.stats["corrupt"] = note
                        if raise_at_damage:
                            raise DataError(note) from None
                    return
                except Exception as e:  # truncated chunk, bad CRC, sqlite error...
                    self.stats["corrupt"] = f"{self._bag_path}: {type(e).__name__}: {e}"
                    raise DataError(f"{self._bag_path}: bag is truncated or corrupt; reading stopped "
                                    f"({type(e).__name__}: {e})") from e
                conn, _log_ns, raw = item
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:
                    self.stats["corrupt"] = f"{self._bag_path}: topic {conn.topic}: {e}"
                    raise DataError(f"{self._bag_path}: topic {conn.topic}: message cannot be decoded "
                                    f"({type(e).__name__}: {e})") from e
                yield conn.topic, msg
        finally:
            if use_shared:
                self._shared_busy = False
            else:
                reader.close()

    def close(self) -> None:
        """Close the bag (also done when the dataset is garbage-collected)."""
        if getattr(self, "_shared_reader", None) is not None:
            self._shared_reader.close()
            self._shared_reader = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: the reader may be half torn down
            pass

    def _first(self, topic: str) -> object | None:
        return self._firsts([topic]).get(topic)

    def _firsts(self, topics: list[str]) -> dict[str, object]:
        """The first message of each topic, in one pass that stops when all are found."""
        out: dict[str, object] = {}
        want = {t for t in topics if t}
        if not want:
            return out
        gen = self._messages(sorted(want), raise_at_damage=False)
        for topic, msg in gen:
            out.setdefault(topic, msg)
            if len(out) == len(want):
                break
        gen.close()
        return out

    # --- calibration ------------------------------------------------------------------------
    def _calibration_from_bag(self) -> Calibration:
        """calibration.yaml beside the bag if present, else /tf_static and CameraInfo messages."""
        for cand in (self._bag_path.parent / "calibration.yaml",
                     self._bag_path / "calibration.yaml" if self._bag_path.is_dir() else None):
            if cand is not None and cand.is_file():
                return Calibration.load_yaml(cand)
        kwargs: dict = {}
        tf_topics = [t for t, m in self._topics.items() if m == _T_TF and "static" in t]
        edges: dict[tuple[str, str], np.ndarray] = {}
        for _, msg in self._messages(tf_topics, raise_at_damage=False):
            for tf in msg.transforms:  # type: ignore[attr-defined]
                edges[(tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/"))] = tf_to_matrix(tf)
        frames = {f for e in edges for f in e}
        base = next((b for b in _BASE_FRAMES if b in frames), None)
        sensor_frames = {}
        sensor_topics = (("lidar", self.lidar_topic), ("imu", self.imu_topic), ("cam_left", self.left_topic),
                         ("cam_right", self.right_topic), ("cam_rgbd", self.rgb_topic))
        info_topics = [self._info_topic(t) for t in (self.left_topic, self.right_topic, self.rgb_topic) if t]
        firsts = self._firsts([t for _, t in sensor_topics if t] + [t for t in info_topics if t])
        for key, topic in sensor_topics:
            msg = firsts.get(topic) if topic else None
            if msg is not None:
                sensor_frames[key] = msg.header.frame_id.lstrip("/")  # type: ignore[attr-defined]
        if base is None and "imu" in sensor_frames:
            base = sensor_frames["imu"]  # no base frame: the IMU is the body, as in FAST-LIO
        if base is not None:
            for key, frame in sensor_frames.items():
                T = resolve_tf(edges, base, frame)
                if T is not None:
                    kwargs[f"T_base_{key}"] = T
        if self.left_topic and self.right_topic:
            left_info = self._camera_info_for(self.left_topic, "cam_left", firsts)
            right_info = self._camera_info_for(self.right_topic, "cam_right", firsts)
            if left_info is not None:
                kwargs["cam_left"] = left_info[0]
                if right_info is not None and abs(right_info[1][0, 0]) > 0:
                    # rectified right projection: P[0,3] = -fx * baseline
                    kwargs["stereo_baseline_m"] = float(-right_info[1][0, 3] / right_info[1][0, 0])
        if self.rgb_topic:
            info = self._camera_info_for(self.rgb_topic, "cam_rgbd", firsts)
            if info is not None:
                kwargs["cam_rgbd"] = info[0]
        return Calibration(**kwargs)

    def _info_topic(self, image_topic: str) -> str | None:
        """The CameraInfo topic in the image topic's namespace (`/ns/image_raw` -> `/ns/camera_info`)."""
        ns = image_topic.rsplit("/", 1)[0]
        infos = [t for t, m in self._topics.items() if m == _T_CAMINFO and t.rsplit("/", 1)[0] == ns]
        return infos[0] if infos else None

    def _camera_info_for(self, image_topic: str, frame: str,
                         firsts: dict[str, object]) -> tuple[CameraInfo, np.ndarray] | None:
        info_topic = self._info_topic(image_topic)
        msg = firsts.get(info_topic) if info_topic else None
        return None if msg is None else camera_info_from_msg(msg, frame)

    def _rgbd_info_from_bag(self) -> CameraInfo | None:
        if self._rgbd_info is None and self.rgb_topic:
            info_topic = self._info_topic(self.rgb_topic)
            got = self._camera_info_for(self.rgb_topic, "cam_rgbd", self._firsts([info_topic] if info_topic else []))
            self._rgbd_info = got[0] if got else None
        return self._rgbd_info

    def _probe_accel_scale(self) -> float:
        """9.80665 if the IMU reports specific force in g (as Livox's does), else 1: the median norm of the
        first 100 samples is about 1 in g and 9.8 in m/s^2 whatever the motion."""
        gen = self._messages([self.imu_topic], raise_at_damage=False)  # type: ignore[list-item]
        norms = []
        for _, msg in itertools.islice(gen, 100):
            a = msg.linear_acceleration  # type: ignore[attr-defined]
            norms.append(float(np.sqrt(a.x * a.x + a.y * a.y + a.z * a.z)))
        gen.close()
        in_g = bool(norms) and 0.5 < float(np.median(norms)) < 2.0
        self.stats["imu_accel_unit"] = "g" if in_g else "m/s^2"
        return 9.80665 if in_g else 1.0

    def _probe_time_encoding(self) -> TimeEncoding:
        """Decide the time encoding on the first sweep stamped at least 1 s from the clock's zero
        (near zero, absolute and relative times cannot be told apart), or on the last one."""
        enc = None
        where = f"{self._bag_path}: topic {self.lidar_topic}"
        gen = self._messages([self.lidar_topic], raise_at_damage=False)  # type: ignore[list-item]
        for _, msg in itertools.islice(gen, 50):
            header_s = stamp_to_s(msg.header.stamp)  # type: ignore[attr-defined]
            enc = detect_time_encoding(cloud_array(msg, where), header_s, time_field=self._time_field,
                                       time_unit=self._time_unit, where=where)
            if header_s >= 1.0:
                break
        gen.close()
        if enc is None:
            return NO_TIME
        if enc.field is None and self._deskew:
            log.warning(f"{where}: PointCloud2 has no per-point time field (looked for {', '.join(TIME_FIELD_NAMES)}); "
                        f"every point is taken at the header stamp and nothing is de-skewed. Give time_field if "
                        f"the time has another name, or --no-deskew to silence this")
        self.stats["lidar_time"] = enc.as_stats()
        return enc

    # --- streams ------------------------------------------------------------------------------
    def __len__(self) -> int:
        if self.lidar_topic:
            return self._counts.get(self.lidar_topic, 0)
        return self._counts.get(self.left_topic, 0) if self.left_topic else 0

    def _convert(self, topic: str, msg: object, mono: MonotonicFilter, pending: dict) -> list[Event]:
        """Turn one message into zero or more events (images wait in `pending` for their pair)."""
        where = f"{self._bag_path}: topic {topic}"
        stamp = stamp_to_s(msg.header.stamp)  # type: ignore[attr-defined]
        if topic == self.lidar_topic:
            if not mono.accept(topic, stamp):
                return []
            assert self._lidar_enc is not None
            scan, dropped = scan_from_cloud(msg, self._lidar_enc, where)
            self.stats["nan_points_dropped"] += dropped
            return [scan]
        if topic == self.imu_topic:
            if not mono.accept(topic, stamp):
                return []
            w, a = msg.angular_velocity, msg.linear_acceleration  # type: ignore[attr-defined]
            accel = np.array([a.x, a.y, a.z]) * self._accel_scale
            return [ImuSample(stamp, np.array([w.x, w.y, w.z]), accel)]
        if not mono.accept(topic, stamp):
            return []
        pixels = image_pixels(msg, where)
        pair = (self.left_topic, self.right_topic) if topic in (self.left_topic, self.right_topic) \
            else (self.rgb_topic, self.depth_topic)
        other = pair[1] if topic == pair[0] else pair[0]
        waiting = pending.setdefault(other, [])
        match = next((k for k, (t, _) in enumerate(waiting) if abs(t - stamp) <= _PAIR_TOL_S), None)
        if match is None:
            pending.setdefault(topic, []).append((stamp, pixels))
            # An image whose partner never came is dropped once it is well out of date.
            for tp in pair:
                lst = pending.get(tp, [])
                stale = [x for x in lst if x[0] < stamp - 1.0]
                if stale:
                    self.stats["unpaired_images"] = self.stats.get("unpaired_images", 0) + len(stale)
                    pending[tp] = [x for x in lst if x[0] >= stamp - 1.0]
            return []
        t_other, px_other = waiting.pop(match)
        mine_first = topic == pair[0]
        first, second = (pixels, px_other) if mine_first else (px_other, pixels)
        t0 = stamp if mine_first else t_other
        if pair[0] == self.left_topic:
            return [StereoPair(t0, _as_uint8(first, where), _as_uint8(second, where))]
        info = self.calibration.cam_rgbd or self._rgbd_info_from_bag()
        if info is None:
            raise DataError(f"{self._bag_path}: RGB-D frames need camera intrinsics; expected a CameraInfo "
                            f"beside {self.rgb_topic} or cam_rgbd in calibration.yaml")
        return [RgbdFrame(Image(t0, _as_uint8(first, where), "cam_rgbd"),
                          DepthImage(t0, second, "cam_rgbd"), info)]

    def _stream(self, topics: list[str | None]) -> Iterator[Event]:
        wanted = [t for t in topics if t]
        mono = MonotonicFilter(self.stats)
        pending: dict = {}
        for topic, msg in self._messages(wanted):
            yield from self._convert(topic, msg, mono, pending)

    def lidar_scans(self) -> Iterator[LidarScan]:
        yield from self._stream([self.lidar_topic])  # type: ignore[misc]

    def imu(self) -> ImuBatch:
        if self._imu_cache is None:
            samples = list(self._stream([self.imu_topic]))
            self._imu_cache = ImuBatch.from_samples(samples)  # type: ignore[arg-type]
            record_imu_gaps(self.stats, self._imu_cache.stamp_s)
        return self._imu_cache

    def stereo_frames(self) -> Iterator[StereoPair]:
        yield from self._stream([self.left_topic, self.right_topic])  # type: ignore[misc]

    def rgbd_frames(self) -> Iterator[RgbdFrame]:
        if "rgbd" in self.sensors:
            yield from self._stream([self.rgb_topic, self.depth_topic])  # type: ignore[misc]

    def events(self) -> Iterator[Event]:
        """One pass through the bag; re-ordered by event time within a 1 s horizon."""
        topics = [self.lidar_topic, self.imu_topic, self.left_topic, self.right_topic]
        if "rgbd" in self.sensors:
            topics += [self.rgb_topic, self.depth_topic]
        imu_stamps: list[float] = []
        try:
            for ev in time_ordered(self._stream(topics), horizon_s=1.0):
                if isinstance(ev, ImuSample):
                    imu_stamps.append(ev.stamp_s)
                yield ev
        finally:
            if self._imu_cache is None:  # imu() has not reported the gaps already
                record_imu_gaps(self.stats, np.asarray(imu_stamps))


def _as_uint8(px: np.ndarray, where: str) -> np.ndarray:
    if px.dtype != np.uint8:
        raise DataError(f"{where}: expected an 8-bit image (mono8, rgb8, bgr8), got {px.dtype}")
    return px


class SimRecording(RosbagDataset):
    """Our recording layout: `bag/` (ROS 2, MCAP), `calibration.yaml`, and `gt_base.tum` from the
    simulator (a recording from a real robot in this layout simply has no ground truth)."""

    format_name = "sim"

    def __init__(self, path: str | Path, **kwargs: object) -> None:
        root = Path(path)
        self.root = root
        for need in ("bag", "calibration.yaml"):
            if not (root / need).exists():
                raise DataError(f"{root}: not a sim recording: '{need}' is missing "
                                f"(expected bag/, calibration.yaml and, for evaluation, gt_base.tum)")
        cal = Calibration.load_yaml(root / "calibration.yaml")
        super().__init__(root / "bag", calibration=cal, **kwargs)  # type: ignore[arg-type]
        self.path = root

    def ground_truth(self) -> Trajectory | None:
        """`gt_base.tum` (T_world_base from the simulator), or None. EVALUATION ONLY."""
        gt = self.root / "gt_base.tum"
        return read_tum(gt) if gt.is_file() else None
