"""Bus-traffic capture: pcapng writer and reader, link-type records, transport taps, inspection.

One pcapng file per session, one interface (IDB) per bus or port::

    I2C     -> LINKTYPE_I2C_LINUX 209        (one record per i2c_msg)
    CAN     -> LINKTYPE_CAN_SOCKETCAN 227    (one record per frame)
    serial  -> LINKTYPE_RTAC_SERIAL 250      (one record per read/write chunk)
    events  -> LINKTYPE_WIRESHARK_UPPER_PDU 252 carrying JSON (ticks, bus/driver events)

Times are integer nanoseconds since the epoch (``if_tsresol`` 9), directions
are in ``epb_flags``. Wireshark/tshark open the files as they are;
``tools/p2os.lua`` decodes the P2OS frames inside the serial records.
"""

from firmware_bridge.capture.reader import CaptureRecord, read_capture
from firmware_bridge.capture.writer import CaptureWriter

__all__ = ["CaptureRecord", "CaptureWriter", "read_capture"]
