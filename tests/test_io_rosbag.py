"""ROS 2 / ROS 1 / RealSense bags: synthetic bags written with rosbags, read back."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image as PILImage
from scipy.spatial.transform import Rotation

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import make_transform
from assetmap.io.open import detect_format, open_source
from assetmap.io.rosbag import RosbagSource, register_depth

W, H = 32, 24
K = CameraIntrinsics(W, H, 30.0, 30.0, 15.5, 11.5)
# Optical frame (z forward, x right, y down) of a camera looking along the body's +x.
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BASE_OPTICAL = make_transform(R_BASE_OPTICAL, [0.1, 0.0, 0.3])


def body_pose(t: float) -> np.ndarray:
    """T_odom_base: drives along x at 0.5 m/s while turning at 0.2 rad/s."""
    return make_transform(Rotation.from_euler("z", 0.2 * t).as_matrix(), [0.5 * t, 0.1 * t, 0.0])


def _time(ts, t: float):
    T = ts.types["builtin_interfaces/msg/Time"]
    sec = int(np.floor(t))
    return T(sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _header(ts, t: float, frame: str, ros1: bool):
    Hd = ts.types["std_msgs/msg/Header"]
    if ros1:
        return Hd(seq=0, stamp=_time(ts, t), frame_id=frame)
    return Hd(stamp=_time(ts, t), frame_id=frame)


def _tfs(ts, t: float, parent: str, child: str, T: np.ndarray, ros1: bool):
    G = ts.types
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return G["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t, parent, ros1), child_frame_id=child,
        transform=G["geometry_msgs/msg/Transform"](
            translation=G["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            rotation=G["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def _png(arr: np.ndarray) -> np.ndarray:
    buf = io.BytesIO()
    PILImage.fromarray(arr).save(buf, format="PNG")
    return np.frombuffer(buf.getvalue(), dtype=np.uint8)


def rgb_image(k: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = k
    img[..., 1] = np.arange(W, dtype=np.uint8)[None, :]
    img[..., 2] = 200
    return img


def depth_m(k: int) -> np.ndarray:
    d = np.full((H, W), 1.0 + 0.1 * k, np.float32)
    d[0, 0] = 0.0
    return d


def write_bag(
    path: Path, *, ros1: bool = False, n: int = 8, fps: float = 5.0, rgb: str = "rgb8",
    depth: str = "16UC1", depth_offset: float = 0.004, poses: str = "tf", realsense: bool = False,
    depth_units: float = 0.001, info: bool = True, half_depth: bool = False, storage: str = "sqlite3",
    depth_fn=None,
) -> Path:
    """A small bag: colour + depth at ``fps``, camera info, TF tree map->odom->base->optical.

    ``storage``: the ROS 2 storage plugin, ``"sqlite3"`` (.db3) or ``"mcap"``.
    ``depth_fn(k, t_rel)``: (H, W) metres of depth message ``k`` at ``t_rel`` seconds
    after the start (default: a plane at 1 + 0.1 k m).
    """
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1 and "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    G = ts.types
    if ros1:
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer, ser = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    cam = "camera_color_optical_frame"
    if realsense:
        rgb_t, depth_t = "/device_0/sensor_1/Color_0/image/data", "/device_0/sensor_0/Depth_0/image/data"
        info_t = "/device_0/sensor_1/Color_0/info/camera_info"
        cam = ""
    else:
        rgb_t = "/camera/color/image_raw" + ("/compressed" if rgb in ("jpeg", "png") else "")
        depth_t = "/camera/aligned_depth_to_color/image_raw" + ("/compressedDepth" if depth == "compressedDepth" else "")
        info_t = "/camera/color/camera_info"
    dcam, Kd = cam, K
    if half_depth:  # an unaligned depth camera: half resolution, its own optical frame
        depth_t, dcam, Kd = "/camera/depth/image_rect_raw", "camera_depth_optical_frame", K.scaled(0.5)
    with writer:
        c_rgb = writer.add_connection(rgb_t, G["sensor_msgs/msg/CompressedImage" if rgb in ("jpeg", "png") else "sensor_msgs/msg/Image"].__msgtype__, typestore=ts)
        c_depth = writer.add_connection(depth_t, G["sensor_msgs/msg/CompressedImage" if depth == "compressedDepth" else "sensor_msgs/msg/Image"].__msgtype__, typestore=ts)
        c_info = writer.add_connection(info_t, "sensor_msgs/msg/CameraInfo", typestore=ts) if info else None
        c_dinfo = writer.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts) if half_depth else None
        c_tf = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts) if poses == "tf" else None
        c_tfs = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts) if poses in ("tf", "odom") else None
        c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts) if poses == "odom" else None
        c_units = None
        if realsense:
            c_units = writer.add_connection("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32", typestore=ts)
        t0 = 100.0

        def w(conn, t, msg):
            writer.write(conn, int(round(t * 1e9)), ser(msg, conn.msgtype))

        if c_units is not None:
            w(c_units, t0, G["std_msgs/msg/Float32"](data=depth_units))
        if c_tfs is not None:
            tfm = G["tf2_msgs/msg/TFMessage"]
            w(c_tfs, t0, tfm(transforms=[
                _tfs(ts, t0, "map", "odom", make_transform(None, [1.0, 2.0, 0.0]), ros1),
                _tfs(ts, t0, "base_link", "camera_color_optical_frame", T_BASE_OPTICAL, ros1),
                _tfs(ts, t0, "camera_color_optical_frame", "camera_depth_optical_frame", make_transform(None, [-0.015, 0, 0]), ros1),
            ]))
        for conn, Ki, frame in ((c_info, K, cam), (c_dinfo, Kd, dcam)):
            if conn is None:
                continue
            kk = [Ki.fx, 0, Ki.cx, 0, Ki.fy, Ki.cy, 0, 0, 1]
            pp = [Ki.fx, 0, Ki.cx, 0, 0, Ki.fy, Ki.cy, 0, 0, 0, 1, 0]
            roi = G["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
            arrays = {"D": np.zeros(5), "K": np.array(kk, float), "R": np.eye(3).ravel(), "P": np.array(pp, float)}
            if not ros1:
                arrays = {k.lower(): v for k, v in arrays.items()}
            ci = G["sensor_msgs/msg/CameraInfo"](header=_header(ts, t0, frame, ros1), height=Ki.height, width=Ki.width,
                                                 distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays)
            w(conn, t0, ci)
        # Body poses at 50 Hz over the whole recording.
        for m in range(int((n + 1) / fps * 50) + 1):
            t = t0 + m / 50.0
            T = body_pose(t - t0)
            if c_tf is not None:
                w(c_tf, t, G["tf2_msgs/msg/TFMessage"](transforms=[_tfs(ts, t, "odom", "base_link", T, ros1)]))
            if c_odom is not None:
                q = Rotation.from_matrix(T[:3, :3]).as_quat()
                pose = G["geometry_msgs/msg/Pose"](position=G["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                                  orientation=G["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
                cov = np.zeros(36)
                tw = G["geometry_msgs/msg/Twist"](linear=G["geometry_msgs/msg/Vector3"](x=0, y=0, z=0), angular=G["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
                w(c_odom, t, G["nav_msgs/msg/Odometry"](header=_header(ts, t, "odom", ros1), child_frame_id="base_link",
                                                        pose=G["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                                                        twist=G["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=cov)))
        for k in range(n):
            t = t0 + 0.1 + k / fps
            img = rgb_image(k)
            if rgb == "jpeg" or rgb == "png":
                buf = io.BytesIO()
                PILImage.fromarray(img).save(buf, format="JPEG" if rgb == "jpeg" else "PNG", quality=95)
                msg = G["sensor_msgs/msg/CompressedImage"](header=_header(ts, t, cam, ros1), format=f"rgb8; {rgb} compressed bgr8",
                                                           data=np.frombuffer(buf.getvalue(), np.uint8))
            else:
                data = img[:, :, ::-1] if rgb == "bgr8" else img
                msg = G["sensor_msgs/msg/Image"](header=_header(ts, t, cam, ros1), height=H, width=W, encoding=rgb, is_bigendian=0,
                                                 step=W * 3, data=np.ascontiguousarray(data).ravel())
            w(c_rgb, t, msg)
            td = t + depth_offset
            dm = depth_m(k) if depth_fn is None else depth_fn(k, td - t0)
            if half_depth:
                dm = np.full((Kd.height, Kd.width), 1.0 + 0.1 * k, np.float32)
            if depth == "16UC1":
                raw = np.round(dm / depth_units).astype("<u2")
                msg = G["sensor_msgs/msg/Image"](header=_header(ts, td, dcam, ros1), height=dm.shape[0], width=dm.shape[1], encoding="16UC1",
                                                 is_bigendian=0, step=dm.shape[1] * 2, data=raw.view(np.uint8).ravel())
            elif depth == "32FC1":
                msg = G["sensor_msgs/msg/Image"](header=_header(ts, td, cam, ros1), height=H, width=W, encoding="32FC1", is_bigendian=0,
                                                 step=W * 4, data=dm.astype("<f4").view(np.uint8).ravel())
            else:  # compressedDepth, 16UC1 in millimetres
                payload = struct.pack("<iff", 0, 0.0, 0.0) + _png(np.round(dm * 1000).astype(np.uint16)).tobytes()
                msg = G["sensor_msgs/msg/CompressedImage"](header=_header(ts, td, cam, ros1), format="16UC1; compressedDepth png",
                                                           data=np.frombuffer(payload, np.uint8))
            w(c_depth, td, msg)
    return path


def expected_T_world_cam(t_rel: float) -> np.ndarray:
    return make_transform(None, [1.0, 2.0, 0.0]) @ body_pose(t_rel) @ T_BASE_OPTICAL


def test_ros2_bag_roundtrip_tf_poses(tmp_path):
    bag = write_bag(tmp_path / "b2")
    src = RosbagSource(bag)
    assert len(src) == 8 and src.intrinsics == K
    assert src.world_frame == "map" and src.camera_frame == "camera_color_optical_frame"
    frames = list(src)
    for k, f in enumerate(frames):
        assert f.rgb[0, 5, 0] == k and f.rgb[0, 5, 1] == 5  # paired with the right colour image
        np.testing.assert_allclose(f.depth_m[5, 5], 1.0 + 0.1 * k, atol=1e-3)  # and the right depth
        assert f.depth_m[0, 0] == 0.0
        np.testing.assert_allclose(f.stamp, 100.1 + k / 5.0, atol=1e-6)
        # Pose interpolated at the colour stamp (between 50 Hz TF samples), chained map->optical.
        np.testing.assert_allclose(f.T_world_cam, expected_T_world_cam(f.stamp - 100.0), atol=2e-3)


def test_stride_max_frames_and_bgr_32fc1(tmp_path):
    bag = write_bag(tmp_path / "b", rgb="bgr8", depth="32FC1")
    src = RosbagSource(bag, stride=3, max_frames=2)
    frames = list(src)
    assert [int(f.rgb[0, 0, 0]) for f in frames] == [0, 3]
    np.testing.assert_allclose(frames[1].depth_m[3, 3], 1.3, atol=1e-6)
    assert frames[0].rgb[0, 0, 2] == 200  # bgr8 swapped back to RGB


def test_compressed_colour_and_compressed_depth(tmp_path):
    bag = write_bag(tmp_path / "c", rgb="png", depth="compressedDepth")
    frames = list(RosbagSource(bag))
    assert len(frames) == 8
    np.testing.assert_array_equal(frames[2].rgb, rgb_image(2))
    np.testing.assert_allclose(frames[2].depth_m[4, 4], 1.2, atol=1e-3)


def test_odometry_poses_chain_to_camera(tmp_path):
    bag = write_bag(tmp_path / "o", poses="odom")
    src = RosbagSource(bag)
    assert src.poses == "topic" and src.pose_topic == "/odom" and src.world_frame == "odom"
    f = list(src)[3]
    np.testing.assert_allclose(f.T_world_cam, body_pose(f.stamp - 100.0) @ T_BASE_OPTICAL, atol=2e-3)


def test_realsense_ros1_layout_and_depth_units(tmp_path):
    bag = write_bag(tmp_path / "rs.bag", ros1=True, realsense=True, poses="none", depth_units=0.0001)
    assert detect_format(bag) == "realsense"
    with pytest.raises(ValueError, match="no camera poses"):
        open_source(bag)
    src = open_source(bag, poses="none")
    assert src.layout == "realsense" and src.depth_scale == pytest.approx(1e-4)
    frames = list(src)
    assert len(frames) == 8
    np.testing.assert_allclose(frames[4].depth_m[2, 2], 1.4, atol=1e-3)  # units read from the option topic
    np.testing.assert_array_equal(frames[4].T_world_cam, np.eye(4))


def test_ros1_bag_with_tf(tmp_path):
    bag = write_bag(tmp_path / "r1.bag", ros1=True)
    assert detect_format(bag) == "rosbag"
    f = list(open_source(bag, format="rosbag"))[5]
    np.testing.assert_allclose(f.T_world_cam, expected_T_world_cam(f.stamp - 100.0), atol=2e-3)


def test_missing_topic_is_a_clear_error(tmp_path):
    bag = write_bag(tmp_path / "m")
    with pytest.raises(ValueError, match=r"topic /nope not in the bag\. Topics: .*/camera/color/image_raw"):
        RosbagSource(bag, depth_topic="/nope")
    with pytest.raises(ValueError, match="pass poses='none'"):
        RosbagSource(write_bag(tmp_path / "np", poses="none"))
    with pytest.raises(ValueError, match="no CameraInfo"):
        RosbagSource(write_bag(tmp_path / "ni", info=False))


def test_unsynchronised_streams(tmp_path):
    bag = write_bag(tmp_path / "u", depth_offset=0.07)
    with pytest.raises(ValueError, match=r"not synchronised: the nearest depth is 0\.070 s away"):
        RosbagSource(bag)
    assert len(RosbagSource(bag, max_dt=0.08)) == 8


def test_truncated_bags(tmp_path):
    bag1 = write_bag(tmp_path / "t.bag", ros1=True)
    data = bag1.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"cut\.bag"):
        list(RosbagSource(cut))
    bag2 = write_bag(tmp_path / "t2")
    db = next(bag2.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:3000])
    with pytest.raises(ValueError, match="t2"):
        list(RosbagSource(bag2))


def test_depth_in_wrong_units(tmp_path):
    # 16-bit millimetres declared as metres: median 1000+ "m".
    bag = write_bag(tmp_path / "w")
    with pytest.raises(ValueError, match="looks like millimetres"):
        list(RosbagSource(bag, depth_scale=1.0))


def test_register_depth_moves_a_plane_into_the_colour_camera():
    Kd = CameraIntrinsics(40, 30, 35.0, 35.0, 19.5, 14.5)
    depth = np.full((30, 40), 2.0, np.float32)
    T = make_transform(None, [0.05, 0.0, 0.0])  # colour camera 5 cm to the left: points shift +x
    out = register_depth(depth, Kd, K, T)
    assert out.shape == K.shape
    valid = out > 0
    assert valid.mean() > 0.8
    np.testing.assert_allclose(out[valid], 2.0, atol=1e-5)  # pure translation keeps z
    # Direction: a colour camera 0.1 m to the depth camera's right sees points 0.1 m further
    # left (x - 0.1), i.e. fx * 0.1 / z = 1.75 px to the left at 2 m; columns past the shift are empty.
    same = register_depth(depth, Kd, Kd, make_transform(None, [-0.1, 0.0, 0.0]))
    assert (same[:, :37] > 0).all() and not (same[:, 39:] > 0).any()


def test_unaligned_depth_is_reprojected_into_the_colour_camera(tmp_path):
    bag = write_bag(tmp_path / "h", half_depth=True)
    src = RosbagSource(bag)
    assert src.depth_topic == "/camera/depth/image_rect_raw" and src.depth_frame == "camera_depth_optical_frame"
    np.testing.assert_allclose(src._T_color_depth[:3, 3], [-0.015, 0, 0], atol=1e-9)  # from /tf_static
    f = list(src)[2]
    assert f.depth_m.shape == (H, W)
    valid = f.depth_m > 0
    assert valid.mean() > 0.85  # splatted: no holes from the 2x upsampling
    np.testing.assert_allclose(f.depth_m[valid], 1.2, atol=1e-5)


def test_bad_image_messages():
    from types import SimpleNamespace

    from assetmap.io.rosbag import decode_color, decode_depth

    msg = SimpleNamespace(height=4, width=4, step=12, encoding="rgb8", is_bigendian=0, data=np.zeros(20, np.uint8))
    with pytest.raises(ValueError, match="holds 20 bytes, expected 4 rows of 12"):
        decode_color(msg, "sensor_msgs/msg/Image", "bag /c message 3")
    msg.encoding = "yuv422"
    with pytest.raises(ValueError, match="colour encoding 'yuv422' not supported"):
        decode_color(msg, "sensor_msgs/msg/Image", "bag /c message 3")
    msg.encoding = "8UC1"
    with pytest.raises(ValueError, match="depth encoding '8UC1' not supported"):
        decode_depth(msg, "sensor_msgs/msg/Image", "bag /d message 0", 0.001)
    big = SimpleNamespace(height=2, width=2, step=4, encoding="16UC1", is_bigendian=1,
                          data=np.array([3, 232, 0, 0, 7, 208, 0, 1], np.uint8))
    np.testing.assert_allclose(decode_depth(big, "sensor_msgs/msg/Image", "x", 0.001), [[1.0, 0.0], [2.0, 0.001]])
