"""Links: one thread per transport, each only stamping bytes and pushing
:class:`~groundstation.packets.RawPacket` onto the core loop's queue (DESIGN 1).

- :class:`~groundstation.links.radio.RadioLink`: CRTP through cflib (``radio://``, ``udp://``,
  ``usb://``), capturing every packet in and out.
- :class:`~groundstation.links.wifi.WifiLink`: CPX over TCP to the NINA.
- :class:`~groundstation.links.serial.SerialLink`: a console on any pyserial URL.
"""

from groundstation.links.base import LinkStats, PacketSink

__all__ = ["LinkStats", "PacketSink"]
