"""Log readers and the NMEA codec."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facadebot.drivers.nmea import FixAssembler, NmeaFramer, checksum, parse_sentence
from facadebot.errors import InputError
from facadebot.messages import Attitude, FixQuality, GpsFix, ReferencePose, YawRate
from facadebot.runtime.logs import read_log
from facadebot.runtime.replay import replay

from .conftest import require_data


def sentence(body: str) -> bytes:
    return f"${body}*{checksum(body.encode()):02X}\r\n".encode()


GGA = "GNGGA,132819.60,4134.49795459,N,09345.03431408,W,4,10,0.9,278.161,M,-31.442,M,6.6,0133"
RMC = "GNRMC,132819.60,A,4134.49795459,N,09345.03431408,W,0.148,124.888,180320,11.5985,E,D"
GST = "GPGST,132819.60,0.8,0.5,0.3,30.0,0.25,0.35,0.9"


def test_checksums_and_framing_survive_garbage() -> None:
    framer = NmeaFramer()
    good = sentence(GGA)
    bad = sentence(RMC)[:-4] + b"00\r\n"  # wrong checksum
    truncated = sentence(RMC)[:30]  # cut off, then the next sentence starts
    stream = b"\x00\xff\xb5b" + good + bad + truncated + good + b"$GPGGA,no,star\r\n" + good[:10]
    bodies = framer.feed(stream)
    assert bodies == [good[1:-5], good[1:-5]]
    assert framer.bad_checksum == 1
    assert framer.rejected >= 3
    assert framer.feed(good[10:]) == [good[1:-5]]  # the split sentence completes


def test_parse_gga_rmc_vtg_gst() -> None:
    gga = parse_sentence(sentence(GGA)[1:-5])
    assert gga is not None
    assert gga.quality == FixQuality.RTK_FIXED
    assert gga.satellites == 10
    assert gga.lat_deg == pytest.approx(41.574965910, abs=1e-9)
    assert gga.lon_deg == pytest.approx(-93.750571901, abs=1e-9)
    rmc = parse_sentence(sentence(RMC)[1:-5])
    assert rmc is not None
    assert rmc.date == (2020, 3, 18)
    assert rmc.speed_mps == pytest.approx(0.148 * 1852 / 3600)
    vtg = parse_sentence(sentence("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K")[1:-5])
    assert vtg is not None
    assert vtg.course_deg == 54.7
    assert vtg.speed_mps == pytest.approx(5.5 * 1852 / 3600)
    gst = parse_sentence(sentence(GST)[1:-5])
    assert gst is not None
    assert (gst.sigma_lat_m, gst.sigma_lon_m) == (0.25, 0.35)


def test_fix_assembler_merges_an_epoch_and_rolls_over_midnight() -> None:
    asm = FixAssembler()
    for body in (RMC, GST):
        assert asm.push(sentence(body)[1:-5], 0) is None
    fix = asm.push(sentence(GGA)[1:-5], 5)
    assert fix is not None
    assert fix.t_ns == 5
    assert fix.quality == FixQuality.RTK_FIXED
    assert fix.sigma_north_m == 0.25
    assert fix.sigma_east_m == 0.35
    assert fix.course_deg == 124.888
    assert fix.utc_s == pytest.approx(1584538099.6)
    late = GGA.replace("132819.60", "235959.00")
    after = GGA.replace("132819.60", "000001.00")
    first = asm.push(sentence(late)[1:-5], 0)
    second = asm.push(sentence(after)[1:-5], 0)
    assert first is not None
    assert second is not None
    assert second.utc_s == pytest.approx(first.utc_s + 2.0)  # the next day, without an RMC


def test_nmea_log_replays(tmp_path: Path) -> None:
    log = read_log(require_data("logs", "nmea", "nmea-rtk.log"))
    fixes = log.of_type(GpsFix)
    assert len(fixes) > 100
    assert {f.quality for f in fixes} >= {FixQuality.DGPS, FixQuality.RTK_FIXED}
    result = replay(log)
    assert result.counts["gps"]["accepted"] > 100


def test_every_nmea_log_reads_without_an_exception() -> None:
    folder = require_data("logs", "nmea")
    for path in sorted(folder.glob("*.log")):
        data = path.read_bytes()
        if b"$G" not in data:
            continue  # binary-only receiver captures (SiRF, UBX)
        log = read_log(path)
        assert all(isinstance(m, GpsFix) for m in log.messages)


def test_ulog_reader() -> None:
    log = read_log(require_data("logs", "ekf", "pyulog_sample_log_small.ulg"))
    assert log.format == "ulog"
    assert log.counts["GpsFix"] == 32
    assert log.counts["Attitude"] > 1000
    assert log.counts["YawRate"] > 1000
    assert log.counts["ReferencePose"] > 100
    fix = log.of_type(GpsFix)[-1]
    assert fix.lat_deg == pytest.approx(63.417, abs=0.01)
    assert fix.lon_deg == pytest.approx(10.408, abs=0.01)


def test_dataflash_reader() -> None:
    log = read_log(require_data("logs", "ekf", "dronekit_la_log171.bin"))
    assert log.format == "dataflash"
    assert log.reference_name == "ArduPilot EKF1"
    first = log.of_type(Attitude)[0]
    assert math.degrees(first.yaw_rad) == pytest.approx(90.0 - 359.05)  # ATT.Yaw 359.05° NED
    assert log.counts["YawRate"] == 11916
    assert log.counts["GpsFix"] == 1199


def write_tlog(path: Path) -> None:
    """A MAVLink telemetry log as MAVProxy writes one: big-endian µs timestamp + packet."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = []
    t0 = 1_700_000_000.0
    for k in range(20):
        t = t0 + 0.2 * k
        packets.append(
            (
                t,
                link.gps_raw_int_encode(
                    int(t * 1e6),
                    3,
                    int(-353623729 + 10 * k),
                    1491658548,
                    584000,
                    145,
                    200,
                    150,
                    9000,
                    10,
                ),
            )
        )
        packets.append(
            (t, link.attitude_encode(int(k * 200), 0.01, -0.02, math.radians(90.0), 0.0, 0.0, 0.1))
        )
        packets.append(
            (
                t,
                link.global_position_int_encode(
                    int(k * 200),
                    int(-353623729 + 10 * k),
                    1491658548,
                    584000,
                    10000,
                    0,
                    150,
                    0,
                    9000,
                ),
            )
        )
    with path.open("wb") as fh:
        for t, msg in packets:
            fh.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(link))


def test_tlog_reader(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    write_tlog(path)
    log = read_log(path)
    assert log.format == "tlog"
    assert log.counts == {"GpsFix": 20, "Attitude": 20, "YawRate": 20, "ReferencePose": 20}
    fix = log.of_type(GpsFix)[0]
    assert fix.quality == FixQuality.AUTONOMOUS
    assert fix.hdop == pytest.approx(1.45)
    assert fix.course_deg == 90.0
    assert fix.lat_deg == pytest.approx(-35.3623729)
    assert fix.speed_mps == pytest.approx(1.5)
    att = log.of_type(Attitude)[0]
    assert att.yaw_rad == pytest.approx(0.0, abs=1e-6)  # 90° NED (east) is ENU yaw 0
    assert log.of_type(YawRate)[0].rate_radps == pytest.approx(-0.1)
    assert log.of_type(ReferencePose)[0].lat_deg == pytest.approx(-35.3623729)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"hello world", "not a log facadebot can read"),
        (b"ULog\x01\x12\x35\x00garbage", "cannot parse"),
    ],
)
def test_bad_logs_give_clear_errors(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.dat"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_log(path)
    with pytest.raises(InputError, match="no such file"):
        read_log(tmp_path / "missing.bag")


def test_a_log_without_usable_messages_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "quiet.nmea"
    path.write_bytes(sentence("GPGSV,1,1,00"))
    log = read_log(path)
    with pytest.raises(InputError, match="no gps, gyro, heading, wheel messages"):
        replay(log)
    assert json.dumps(dict(log.counts)) == "{}"


def test_ros2_bag_reader(tmp_path: Path) -> None:
    """A ROS 2 bag written here with rosbags (no ROS 2 capture is among the shared logs)."""
    import numpy as np
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    fix_type, imu_type, odom_type = (
        "sensor_msgs/msg/NavSatFix",
        "sensor_msgs/msg/Imu",
        "nav_msgs/msg/Odometry",
    )
    path = tmp_path / "drive"
    with Writer(path, version=8) as writer:
        fix_c = writer.add_connection("/fix", fix_type, typestore=store)
        imu_c = writer.add_connection("/imu", imu_type, typestore=store)
        odom_c = writer.add_connection("/odom", odom_type, typestore=store)
        for k in range(10):
            header = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=100 + k, nanosec=0), frame_id="base_link"
            )
            fix = t[fix_type](
                header=header,
                status=t["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                latitude=47.0 + k * 1e-5,
                longitude=8.0,
                altitude=400.0,
                position_covariance=np.array([1.0, 0, 0, 0, 2.25, 0, 0, 0, 4.0]),
                position_covariance_type=2,
            )
            q = t["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(0.25), w=math.cos(0.25)
            )  # yaw 0.5
            v3 = t["geometry_msgs/msg/Vector3"]
            imu = t[imu_type](
                header=header,
                orientation=q,
                orientation_covariance=np.zeros(9),
                angular_velocity=v3(x=0.0, y=0.0, z=0.1),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v3(x=0.0, y=0.0, z=9.8),
                linear_acceleration_covariance=np.zeros(9),
            )
            twist = t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](
                    linear=v3(x=1.2, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)
                ),
                covariance=np.zeros(36),
            )
            pose = t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0), orientation=q
                ),
                covariance=np.zeros(36),
            )
            odom = t[odom_type](header=header, child_frame_id="base_link", pose=pose, twist=twist)
            stamp = (100 + k) * 1_000_000_000
            writer.write(fix_c, stamp, store.serialize_cdr(fix, fix_type))
            writer.write(imu_c, stamp, store.serialize_cdr(imu, imu_type))
            writer.write(odom_c, stamp, store.serialize_cdr(odom, odom_type))
    log = read_log(path)
    assert log.format == "ros"
    assert log.counts == {"GpsFix": 10, "Attitude": 10, "YawRate": 10, "WheelSpeed": 10}
    fix = log.of_type(GpsFix)[0]
    assert (fix.sigma_east_m, fix.sigma_north_m) == (
        1.0,
        1.5,
    )
    assert fix.quality == FixQuality.AUTONOMOUS
    assert log.of_type(Attitude)[0].yaw_rad == pytest.approx(0.5)
    assert log.of_type(YawRate)[0].rate_radps == pytest.approx(0.1)
    result = replay(log)
    assert result.counts["gps"]["accepted"] == 10
    assert result.counts["wheel"]["accepted"] == 10


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=120), max_size=8), st.binary(max_size=40))
def test_nmea_fuzz_nothing_escapes(chunks: list[bytes], tail: bytes) -> None:
    framer, asm = NmeaFramer(), FixAssembler()
    good = sentence(GGA)
    for chunk in [*chunks, good, tail]:
        for body in framer.feed(chunk):
            asm.push(body, 0)  # decoding errors are counted, never raised
    assert framer.sentences >= 1


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="GPNRMCAV0123456789.,-NSEW*$ ", max_size=90))
def test_nmea_fuzz_checksummed_garbage_decodes_or_counts(text: str) -> None:
    asm = FixAssembler()
    body = text.replace("$", "").replace("*", "").encode()
    asm.push(body, 0)
    assert asm.decode_errors in (0, 1)
