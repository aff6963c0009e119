"""MAVLink 2 link layer: connections, block framing, statistics, signing, discovery.

Public API: :func:`open_link`, :class:`Link`, :func:`parse_connection`, :class:`ConnSpec`,
:class:`LinkStats`, :class:`VehicleInfo`, :func:`check_line_rate`, :class:`LineRateError`,
:func:`load_signing_key`, the port constants, and ``mavlink`` (pymavlink's v2.0 common dialect).
"""

from pymavlink.dialects.v20 import common as mavlink  # noqa: F401

from quadlink.link.connection import (  # noqa: F401
    PORT_ARDUPILOT_JSON,
    PORT_GCS,
    PORT_OFFBOARD,
    PORT_PX4_SIM,
    ConnSpec,
    parse_connection,
)
from quadlink.link.linerate import HIL_SENSOR_FRAME_BYTES, LineRateError, check_line_rate, max_rate_hz  # noqa: F401
from quadlink.link.link import Link, VehicleInfo, open_link  # noqa: F401
from quadlink.link.signing import ENV_VAR as SIGNING_ENV_VAR  # noqa: F401
from quadlink.link.signing import key_from_text, load_signing_key  # noqa: F401
from quadlink.link.stats import LinkStats, SourceStats  # noqa: F401
