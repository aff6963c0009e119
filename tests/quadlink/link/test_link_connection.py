"""Connection-string parsing and the serial line-rate check."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadlink.link import (
    PORT_ARDUPILOT_JSON,
    PORT_GCS,
    PORT_OFFBOARD,
    PORT_PX4_SIM,
    ConnSpec,
    LineRateError,
    check_line_rate,
    max_rate_hz,
    parse_connection,
)
from quadlink.link.linerate import HIL_SENSOR_FRAME_BYTES


def test_ports():
    assert (PORT_GCS, PORT_OFFBOARD, PORT_PX4_SIM, PORT_ARDUPILOT_JSON) == (14550, 14540, 4560, 9002)


@pytest.mark.parametrize("conn, spec", [
    ("udpin:0.0.0.0:14550", ConnSpec("udpin", "0.0.0.0", 14550)),
    ("udp:127.0.0.1:14540", ConnSpec("udpin", "127.0.0.1", 14540)),
    ("udp::14550", ConnSpec("udpin", "0.0.0.0", 14550)),
    ("udpout:10.0.0.2:14550", ConnSpec("udpout", "10.0.0.2", 14550)),
    ("tcp:localhost:5760", ConnSpec("tcp", "localhost", 5760)),
    ("tcpin:0.0.0.0:4560", ConnSpec("tcpin", "0.0.0.0", 4560)),
    ("udpin:[::1]:14550", ConnSpec("udpin", "::1", 14550)),
    ("/dev/ttyUSB0,921600", ConnSpec("serial", device="/dev/ttyUSB0", baud=921600)),
    ("serial:/dev/ttyS1:115200", ConnSpec("serial", device="/dev/ttyS1", baud=115200)),
])
def test_parse(conn, spec):
    assert parse_connection(conn) == spec


def test_serial_baud_argument():
    assert parse_connection("/dev/ttyACM0", baud=921600) == ConnSpec("serial", device="/dev/ttyACM0", baud=921600)
    assert parse_connection("/dev/ttyACM0").baud == 57600


@pytest.mark.parametrize("conn, words", [
    ("", "empty"),
    ("udpin:0.0.0.0", "HOST:PORT"),
    ("udpin:0.0.0.0:abc", "not a number"),
    ("udpout:1.2.3.4:70000", "out of range"),
    ("udpout::14550", "needs a host"),
    ("tcp:host:0", "port 0"),
    ("/dev/ttyUSB0,fast", "baud"),
    ("/dev/ttyUSB0,0", "baud"),
    ("http://x", "unknown form"),
    ("bogus", "unknown form"),
])
def test_parse_errors(conn, words):
    with pytest.raises(ValueError, match=words):
        parse_connection(conn)


hosts = st.one_of(st.ip_addresses(v=4).map(str), st.sampled_from(["localhost", "example.org", "::1", "fe80::1"]))


@given(kind=st.sampled_from(["udpin", "udpout", "tcp", "tcpin"]), host=hosts, port=st.integers(1, 65535))
def test_socket_round_trip(kind, host, port):
    spec = ConnSpec(kind, host, port)
    assert parse_connection(spec.to_string()) == spec


@given(dev=st.from_regex(r"/dev/tty[A-Za-z0-9]{1,8}", fullmatch=True), baud=st.integers(1, 4_000_000))
def test_serial_round_trip(dev, baud):
    spec = ConnSpec("serial", device=dev, baud=baud)
    assert parse_connection(spec.to_string()) == spec


def test_line_rate_figures():
    assert HIL_SENSOR_FRAME_BYTES == 77
    assert round(max_rate_hz(921600, 77)) == 1197
    assert int(max_rate_hz(115200, 77)) == 149
    assert check_line_rate(921600, 77, 1000) is None
    with pytest.raises(LineRateError, match="115200 baud carries at most 149"):
        check_line_rate(115200, 77, 250)
    reason = check_line_rate(115200, 77, 250, raise_error=False)
    assert "250 Hz" in reason
    with pytest.raises(ValueError):
        check_line_rate(0, 77, 10)
