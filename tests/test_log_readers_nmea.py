"""Log readers and the NMEA codec."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facadebot.drivers.gps_decoder import ReceiverDecoder
from facadebot.drivers.nmea import FixAssembler, NmeaFramer, parse_sentence
from facadebot.drivers.ubx import frame as ubx_frame
from facadebot.drivers.ubx import nav_pvt
from facadebot.errors import InputError
from facadebot.estimation.log_readers import read_log
from facadebot.estimation.replay import replay
from facadebot.messages import Attitude, FixQuality, GpsFix, ReferencePose, YawRate

from .conftest import require_data
from .reference import KNOT_MPS, has_position, nmea_sentence, pynmea2_sentences, seconds_of_day

GGA = "GNGGA,132819.60,4134.49795459,N,09345.03431408,W,4,10,0.9,278.161,M,-31.442,M,6.6,0133"
RMC = "GNRMC,132819.60,A,4134.49795459,N,09345.03431408,W,0.148,124.888,180320,11.5985,E,D"
GST = "GPGST,132819.60,0.8,0.5,0.3,30.0,0.25,0.35,0.9"


def test_checksums_and_framing_survive_garbage() -> None:
    framer = NmeaFramer()
    good = nmea_sentence(GGA)
    bad = nmea_sentence(RMC)[:-4] + b"00\r\n"  # wrong checksum
    truncated = nmea_sentence(RMC)[:30]  # cut off, then the next sentence starts
    stream = b"\x00\xff\xb5b" + good + bad + truncated + good + b"$GPGGA,no,star\r\n" + good[:10]
    bodies = framer.feed(stream)
    assert bodies == [good[1:-5], good[1:-5]]
    assert framer.bad_checksum == 1
    assert framer.rejected >= 3
    assert framer.feed(good[10:]) == [good[1:-5]]  # the split sentence completes


def test_parse_gga_rmc_vtg_gst() -> None:
    gga = parse_sentence(nmea_sentence(GGA)[1:-5])
    assert gga is not None
    assert gga.quality == FixQuality.RTK_FIXED
    assert gga.satellites == 10
    assert gga.lat_deg == pytest.approx(41.574965910, abs=1e-9)
    assert gga.lon_deg == pytest.approx(-93.750571901, abs=1e-9)
    rmc = parse_sentence(nmea_sentence(RMC)[1:-5])
    assert rmc is not None
    assert rmc.date == (2020, 3, 18)
    assert rmc.speed_mps == pytest.approx(0.148 * 1852 / 3600)
    vtg = parse_sentence(nmea_sentence("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K")[1:-5])
    assert vtg is not None
    assert vtg.course_deg == 54.7
    assert vtg.speed_mps == pytest.approx(5.5 * 1852 / 3600)
    gst = parse_sentence(nmea_sentence(GST)[1:-5])
    assert gst is not None
    assert (gst.sigma_lat_m, gst.sigma_lon_m) == (0.25, 0.35)


def bodies(*texts: str) -> list[bytes]:
    return [nmea_sentence(t)[1:-5] for t in texts]


def feed(asm: FixAssembler, *texts: str) -> list[GpsFix]:
    return [fix for body in bodies(*texts) for fix in asm.push(body, 5)]


def test_fix_assembler_merges_an_epoch_and_rolls_over_midnight() -> None:
    asm = FixAssembler()
    assert feed(asm, RMC, GST, GGA) == []  # the epoch is still open
    (fix,) = feed(asm, GGA.replace("132819.60", "132819.70"))  # the next epoch closes it
    assert fix.t_ns == 5
    assert fix.quality == FixQuality.RTK_FIXED
    assert fix.mode == 3
    assert fix.sigma_north_m == 0.25
    assert fix.sigma_east_m == 0.35
    assert fix.course_deg == 124.888
    assert fix.utc_s == pytest.approx(1584538099.6)
    late = GGA.replace("132819.60", "235959.00")
    after = GGA.replace("132819.60", "000001.00")
    # 19.60 and 19.70 both ended with GGA, so GGA is now the cycle ender: each GGA closes its
    # own epoch (and the first also closes 19.70).
    (_, first) = feed(asm, late)
    (second,) = feed(asm, after)
    assert asm.flush() == []
    assert first.utc_s is not None
    assert second.utc_s == pytest.approx(first.utc_s + 2.0)  # the next day, without an RMC
    assert first.speed_mps is None  # motion is per epoch, never carried over


def test_the_cycle_ender_is_learnt_and_closes_the_epoch() -> None:
    asm = FixAssembler()
    zda = "GPZDA,{t},18,03,2020,00,00"
    gga = GGA.replace("GNGGA", "GPGGA")

    def cycle(t: str) -> list[str]:
        return [gga.replace("132819.60", t), RMC.replace("132819.60", t), zda.format(t=t)]

    assert feed(asm, *cycle("132819.00")) == []
    assert len(feed(asm, *cycle("132820.00"))) == 1  # closed by the next epoch's GGA
    assert asm.ender is None
    out = feed(asm, *cycle("132821.00"))  # its GGA closes 20.00; ZDA ended two cycles …
    assert asm.ender == "ZDA"
    assert [f.utc_s for f in out] == [pytest.approx(1584538100.0), pytest.approx(1584538101.0)]
    (fix,) = feed(asm, *cycle("132822.00"))  # … so each epoch is out at its own ZDA
    assert fix.utc_s == pytest.approx(1584538102.0)
    assert asm.flush() == []


def gp(sentence: str, t: str) -> str:
    """One of GGA, RMC (GP talker) at ``t``, or the ZDA of ``t``."""
    if sentence == "ZDA":
        return f"GPZDA,{t},18,03,2020,00,00"
    return {"GGA": GGA, "RMC": RMC}[sentence].replace("GN", "GP", 1).replace("132819.60", t)


def push_all(asm: FixAssembler, texts: list[str]) -> list[tuple[int, GpsFix]]:
    """(index of the sentence whose push gave it, fix) for each fix; t_ns is the index."""
    return [(i, fix) for i, body in enumerate(bodies(*texts)) for fix in asm.push(body, i)]


def test_other_talkers_on_the_port_neither_start_nor_end_an_epoch() -> None:
    """A chartplotter multiplexes its instruments into the GPS stream: SDHDG several times a
    cycle (last before each GGA), WIMWV. Only the receiver's (GNSS talkers') sentences make and
    end epochs: one fix per epoch, started at its GGA, out at its ZDA once ZDA is learnt."""
    hdg, mwv = "SDHDG,231.5,,,1.3,E", "WIMWV,57.5,R,13.0,N,A"
    times = ["132819.00", "132820.00", "132821.00", "132822.00"]
    stream: list[str] = []
    for t in times:
        stream += [gp("GGA", t), hdg, gp("RMC", t), mwv, gp("ZDA", t), hdg, mwv, hdg]
    asm = FixAssembler()
    out = push_all(asm, stream) + [(len(stream), fix) for fix in asm.flush()]
    assert [fix.utc_s for _, fix in out] == [pytest.approx(1584538080.0 + k) for k in range(19, 23)]
    for k, (_, fix) in enumerate(out):
        assert fix.t_ns == 8 * k  # its GGA's arrival, not an SDHDG's before it
        assert (fix.alt_m, fix.speed_mps) == (278.161, pytest.approx(0.148 * KNOT_MPS))
    assert asm.ender == "ZDA"
    assert out[-1][0] == 8 * 3 + 4  # the last epoch is out at its own ZDA
    assert asm.other_talkers == 5 * len(times)


def test_a_learnt_ender_that_stops_ending_the_cycle_is_forgotten() -> None:
    """ZDA ended each cycle; then the GGA lags a second behind the RMC and ZDA after it, so
    each time runs RMC, ZDA, GGA. A new time before the ZDA shows it no longer ends the
    cycle: it is forgotten (not left to cut each epoch after its ZDA) and GGA learnt instead."""
    asm = FixAssembler()
    stream: list[str] = []
    for t in ("132819.00", "132820.00", "132821.00"):
        stream += [gp("GGA", t), gp("RMC", t), gp("ZDA", t)]
    for lag, lead in (("132822.00", "132823.00"), ("132823.00", "132824.00")):
        stream += [gp("GGA", lag), gp("RMC", lead), gp("ZDA", lead)]
    stream += [gp("GGA", "132824.00")]
    fixes = [fix for _, fix in push_all(asm, stream)]
    assert asm.flush() == []  # the last GGA closed its epoch: GGA is the ender now
    assert asm.ender == "GGA"
    assert [f.utc_s for f in fixes] == [pytest.approx(1584538080.0 + k) for k in range(19, 25)]
    assert fixes[3].speed_mps is None  # 22.00: the GGA alone
    for fix in fixes[4:]:  # 23.00 and 24.00: RMC, ZDA and the GGA after them in one fix
        assert (fix.alt_m, fix.speed_mps) == (278.161, pytest.approx(0.148 * KNOT_MPS))


def test_an_epoch_sent_again_gives_no_second_fix() -> None:
    """A chartplotter with no new GPS data sends the last epoch's sentences again: one fix
    for the two. An epoch of the same time with other contents is still a fix of its own."""
    asm = FixAssembler()
    cycle = [gp("GGA", "{t}"), gp("RMC", "{t}"), gp("ZDA", "{t}")]
    stream: list[str] = []
    for t in ("132819.00", "132820.00", "132821.00", "132821.00", "132822.00"):
        stream += [s.format(t=t) for s in cycle]
    fixes = [fix for _, fix in push_all(asm, stream)] + asm.flush()
    assert [f.utc_s for f in fixes] == [pytest.approx(1584538080.0 + k) for k in range(19, 23)]
    assert asm.repeated_epochs == 1
    moved = gp("GGA", "132822.00").replace("4134.49795459", "4134.49795460")
    (again,) = feed(asm, moved, gp("RMC", "132822.00"), gp("ZDA", "132822.00"))
    assert again.utc_s == pytest.approx(1584538102.0)
    assert asm.repeated_epochs == 1


def test_rmc_or_gll_alone_give_a_two_dimensional_fix() -> None:
    asm = FixAssembler()
    feed(asm, "GPRMC,005947.00,A,3339.9810,N,11753.0890,W,0.0,0.0,080710,,,A")
    (fix,) = feed(asm, "GPGLL,3339.9810,N,11753.0890,W,005948.00,A,A")
    assert (fix.mode, fix.quality, fix.alt_m) == (2, FixQuality.AUTONOMOUS, None)
    assert fix.utc_s == pytest.approx(1278550787.0)
    (gll,) = asm.flush()
    assert gll.lat_deg == pytest.approx(33.66635)
    assert gll.utc_s == pytest.approx(1278550788.0)
    feed(asm, "GPGSA,A,3,08,07,11,,,,,,,,,,02.6,01.5,02.1")  # a 3-D fix said by GSA
    feed(asm, "GPGLL,3339.9810,N,11753.0890,W,005949.00,A,A")
    (fix,) = asm.flush()
    assert fix.mode == 3
    feed(asm, "GPRMC,005950.00,V,,,,,,,080710,,,N")
    (nofix,) = asm.flush()
    assert (nofix.mode, nofix.quality) == (1, FixQuality.NONE)
    assert math.isnan(nofix.lat_deg)


def test_zda_dates_the_epoch() -> None:
    asm = FixAssembler()
    feed(asm, GGA.replace("GNGGA", "GPGGA"), "GPZDA,132819.60,18,03,2020,,")
    (fix,) = asm.flush()
    assert fix.utc_s == pytest.approx(1584538099.6)


def ubx_pvt(**kw: int) -> bytes:
    names = [
        "itow",
        "year",
        "month",
        "day",
        "hour",
        "minute",
        "sec",
        "valid",
        "tacc",
        "nano",
        "fix_type",
        "flags",
        "flags2",
        "num_sv",
        "lon",
        "lat",
        "height",
        "hmsl",
        "hacc",
        "vacc",
        "vel_n",
        "vel_e",
        "vel_d",
        "gspeed",
        "head_mot",
        "sacc",
        "headacc",
        "pdop",
    ]
    values = (291019000, 2017, 7, 19, 8, 50, 1, 0x37, 3, -100231, 3, 0x03, 10, 14, 1386081199,
              -349062266, 25378, 28849, 1133, 1603, 16, -4, 11, 16, 3147178, 172, 876409, 145)  # fmt: skip
    fields = dict(zip(names, values, strict=True))
    fields.update(kw)
    payload = struct.pack("<IHBBBBBBIiBBBBiiiiIIiiiiiIIH", *fields.values()) + bytes(14)
    return ubx_frame(0x01, 0x07, payload)


def test_ubx_nav_pvt_decodes_between_nmea_sentences() -> None:
    dec = ReceiverDecoder()
    pvt = ubx_pvt()
    stream = nmea_sentence(RMC) + pvt + b"\xb5\x62\x01\x07\xff\xff" + pvt[:50]
    fixes = dec.feed(stream, 9)
    assert [(f.mode, f.quality) for f in fixes] == [(3, FixQuality.DGPS)]
    (fix,) = fixes
    assert fix.lat_deg == pytest.approx(-34.9062266, abs=1e-12)
    assert fix.lon_deg == pytest.approx(138.6081199, abs=1e-12)
    assert fix.alt_m == pytest.approx(28.849)
    assert fix.utc_s == 1500454201.0  # 08:50:00.9999 on the solution's millisecond grid
    assert fix.sigma_east_m == pytest.approx(1.133)
    (rest,) = dec.feed(pvt[50:], 10)  # the frame split across reads completes
    assert rest.t_ns == 10
    assert dec.ubx.rejected == 1  # the false sync with an absurd length
    good, bad = dec.take_counts()
    assert (good, bad) == (3, 1)
    rtk = nav_pvt(ubx_pvt(flags=0x83)[6:-2], 0)
    assert rtk.quality == FixQuality.RTK_FIXED
    nofix = nav_pvt(ubx_pvt(fix_type=0, flags=0)[6:-2], 0)
    assert (nofix.mode, nofix.quality, math.isnan(nofix.lat_deg)) == (1, FixQuality.NONE, True)
    broken = bytearray(pvt)
    broken[30] ^= 0xFF
    assert dec.feed(bytes(broken), 0) == []
    assert dec.ubx.rejected == 2


def test_nmea_log_replays(tmp_path: Path) -> None:
    log = read_log(require_data("logs", "nmea", "nmea-rtk.log"))
    fixes = log.of_type(GpsFix)
    assert len(fixes) > 100
    assert {f.quality for f in fixes} >= {FixQuality.DGPS, FixQuality.RTK_FIXED}
    result = replay(log)
    assert result.counts["gps"]["accepted"] > 100


def test_every_nmea_log_reads_to_positions_pynmea2_agrees_with() -> None:
    """Every dated fix with a position that the reader makes of a text log holds the position
    of a sentence with that UTC time of day, as pynmea2 decodes it on its own."""
    folder = require_data("logs", "nmea")
    checked = 0
    for path in sorted(folder.glob("*.log")):
        data = path.read_bytes()
        if b"$G" not in data:
            continue  # binary-only receiver captures (SiRF, UBX)
        log = read_log(path)
        assert log.format == "nmea"
        assert log.counts == {"GpsFix": len(log.messages)}, path.name
        said: dict[float, list[tuple[float, float]]] = {}
        for s in pynmea2_sentences(data):
            tod = seconds_of_day(s)
            if tod is not None and has_position(s):
                said.setdefault(round(tod, 3), []).append((s.latitude, s.longitude))
        fixes = [m for m in log.messages if m.quality != FixQuality.NONE and m.utc_s is not None]
        assert fixes, path.name
        for fix in fixes:
            there = said.get(round(fix.utc_s % 86400, 3), [])
            assert any(
                math.isclose(lat, fix.lat_deg, abs_tol=1e-9)
                and math.isclose(lon, fix.lon_deg, abs_tol=1e-9)
                for lat, lon in there
            ), f"{path.name}: {fix}"
        times = [m.utc_s for m in log.messages if m.utc_s is not None]
        assert len(set(times)) == len(times), f"{path.name}: two fixes of one time"
        checked += len(fixes)
    assert checked > 400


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
    path.write_bytes(nmea_sentence("GPGSV,1,1,00"))
    log = read_log(path)
    with pytest.raises(InputError, match="no accel, gps, gyro, heading, wheel messages"):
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
    good = nmea_sentence(GGA)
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


def sirf_mid2(x: int, y: int, z: int, navtype: int, week10: int, tow100: int) -> bytes:
    from facadebot.drivers.sirf import frame

    payload = struct.pack(">BiiihhhBBBHIB", 2, x, y, z, 8, 16, 0, navtype, 12, 0, week10, tow100, 6)
    return frame(payload + bytes(12))


def test_sirf_binary_navigation_data_decodes_with_the_week_resolved() -> None:
    from pyproj import Transformer

    x, y, z = Transformer.from_crs(4979, 4978, always_xy=True).transform(
        7.5674117, 46.4982872, 1390.0
    )
    june_2005 = 1118318400.0  # 2005-06-09T12:00:00Z
    dec = ReceiverDecoder(week_reference_utc_s=june_2005)
    data = sirf_mid2(round(x), round(y), round(z), 0x04, 302, 39810228)
    (fix,) = dec.feed(b"$GPG" + data[:20], 0) + dec.feed(data[20:] + b"\xa0\xa2\x7f\xff", 0)
    assert (fix.mode, fix.quality) == (3, FixQuality.AUTONOMOUS)
    assert fix.lat_deg == pytest.approx(46.4982872, abs=1e-6)
    assert fix.lon_deg == pytest.approx(7.5674117, abs=1e-6)
    assert fix.utc_s == pytest.approx(1118327684.28)  # 2005-06-09T14:34:44.28Z, 18 leap s
    assert fix.speed_mps == pytest.approx(2.063, abs=0.002)  # ECEF (1, 2, 0) m/s less its up part
    assert dec.sirf.rejected == 1  # the false sync with an absurd length
    later = ReceiverDecoder(week_reference_utc_s=june_2005 + 19 * 365.25 * 86400)
    (rolled,) = later.feed(data, 0)
    assert rolled.utc_s == pytest.approx(fix.utc_s + 1024 * 7 * 86400)  # the next rollover period
    dgps_2d = ReceiverDecoder(week_reference_utc_s=june_2005).feed(
        sirf_mid2(round(x), round(y), round(z), 0x85, 302, 39810228), 0
    )
    assert [(f.mode, f.quality, f.hdop) for f in dgps_2d] == [(2, FixQuality.DGPS, 2.4)]
    (nofix,) = ReceiverDecoder().feed(sirf_mid2(0, 0, 6356752, 0x00, 168, 39799328), 0)
    assert (nofix.mode, math.isnan(nofix.lat_deg)) == (1, True)
    broken = bytearray(data)
    broken[10] ^= 0x01
    assert dec.feed(bytes(broken), 0) == []
    assert dec.sirf.rejected == 2


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=120), max_size=8))
def test_receiver_decoder_fuzz_nothing_escapes(chunks: list[bytes]) -> None:
    """Any bytes, with UBX and SiRF sync bytes sprinkled in: counted, never raised."""
    dec = ReceiverDecoder()
    for chunk in chunks:
        dec.feed(chunk.replace(b"\x00\x01", b"\xb5\x62").replace(b"\x02\x03", b"\xa0\xa2"), 0)
    dec.flush()
    good, bad = dec.take_counts()
    assert good >= 0
    assert bad >= 0
