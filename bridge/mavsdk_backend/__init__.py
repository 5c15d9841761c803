"""The MAVSDK bridge backend (issue 6): the planner's Vehicle flown through MAVSDK 4.x.

``connect_mavsdk_vehicle`` takes the arguments of :func:`bridge.vehicle.connect_vehicle` and
returns a :class:`MavsdkVehicle` with the same interface. MAVSDK runs on
a ``raw://`` connection whose bytes travel over our own pymavlink socket
(:class:`MavsdkLink`), so the ``.tlog`` holds both directions and the messages MAVSDK does not
expose (detector, proximity) are read from the same stream; with a signing key the transport
signs what MAVSDK sends (MAVSDK cannot). See docs/BACKENDS.md.
"""

from bridge.mavsdk_backend.link import MavsdkLink, sign_v2_packet, split_packets, to_link_url
from bridge.mavsdk_backend.vehicle import (
    SIGNED_BY_TRANSPORT,
    MavsdkVehicle,
    connect_mavsdk_vehicle,
)

__all__ = [
    "SIGNED_BY_TRANSPORT",
    "MavsdkLink",
    "MavsdkVehicle",
    "connect_mavsdk_vehicle",
    "sign_v2_packet",
    "split_packets",
    "to_link_url",
]
